//! What `identify` writes: the vehicle file (the layout of `config/bluerov2-heavy.toml`, checked by the
//! loader before it is returned), the thruster file with the effectiveness, and the report (a table of
//! estimates, intervals and residuals, and PNG plots of the hold-out validation).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use nalgebra::Vector3;

use super::fit::{DofFit, Identified, Parameter, Status, STANDARD_GRAVITY_M_S2};
use super::{Dof, IdentifyError};
use crate::actuation::ThrusterGeometry;
use crate::config::{Document, Origin};
use crate::model::VehicleParams;

fn value(dofs: &[DofFit], dof: Dof, name: &str) -> Option<f64> {
    dofs.iter()
        .find(|d| d.dof == dof)
        .and_then(|d| d.parameter(name))
        // Identified, or fixed within the data's interval (a prior the data ruled out is not written).
        .filter(|p| p.identified() || p.fixed.is_some())
        .map(Parameter::value)
}

fn param<'a>(dofs: &'a [DofFit], dof: Dof, name: &str) -> Option<&'a Parameter> {
    dofs.iter()
        .find(|d| d.dof == dof)
        .and_then(|d| d.parameter(name))
}

/// The identified vehicle: the prior with every identified number replaced, M split into rigid-body
/// and added mass with `mass_kg`, then checked (and normalised) by the vehicle loader.
pub fn vehicle_params(
    prior: &VehicleParams,
    dofs: &[DofFit],
    mass_kg: f64,
) -> Result<VehicleParams, IdentifyError> {
    let mut v = prior.clone();
    v.name = format!(
        "{} (identified by rovctl identify)",
        prior
            .name
            .trim_end_matches(" (identified by rovctl identify)")
    );
    v.mass_kg = mass_kg;
    for dof in Dof::ALL {
        let i = dof.index();
        if let Some(m_total) = value(dofs, dof, "mass") {
            split_mass(&mut v, prior, dofs, dof, m_total, mass_kg)?;
            let _ = i;
        }
        if let Some(d) = value(dofs, dof, "linear damping") {
            v.d_lin[i] = d.max(0.0);
        }
        if let Some(d) = value(dofs, dof, "quadratic damping") {
            v.d_quad[i] = d.max(0.0);
        }
    }
    let net_n = value(dofs, Dof::Heave, "W - B").unwrap_or(prior.weight_n - prior.buoyancy_n);
    v.weight_n = mass_kg * STANDARD_GRAVITY_M_S2;
    v.buoyancy_n = v.weight_n - net_n;
    v.r_g_m = centre_of_gravity(prior, dofs, v.weight_n, v.buoyancy_n);
    let doc = Document {
        origin: Origin::Builtin("identified vehicle"),
        text: vehicle_toml(&v),
    };
    Ok(crate::config::vehicle::from_document(&doc)?)
}

fn split_mass(
    v: &mut VehicleParams,
    prior: &VehicleParams,
    dofs: &[DofFit],
    dof: Dof,
    m_total: f64,
    mass_kg: f64,
) -> Result<(), IdentifyError> {
    let i = dof.index();
    if dof.is_translation() {
        let added = m_total - mass_kg;
        if added < 0.0 {
            let hw = param(dofs, dof, "mass").map_or(0.0, |p| p.half_width);
            if m_total + hw < mass_kg {
                return Err(IdentifyError::NonPhysical {
                    dof: dof.name(),
                    parameter: format!("added_mass.diagonal[{i}] (M − m)"),
                    value: added,
                    lo: added - hw,
                    hi: added + hw,
                    why: format!(
                        "the fitted total mass is below the rigid-body mass {mass_kg} kg: check --mass-kg and the payload figures"
                    ),
                });
            }
        }
        v.added_mass[(i, i)] = added.max(0.0);
    } else {
        // The prior's split between rigid-body and added inertia, scaled to the fitted total.
        let j = i - 3;
        let (ip, ap) = (prior.inertia_kg_m2[(j, j)], prior.added_mass[(i, i)]);
        let share = ip / (ip + ap);
        v.inertia_kg_m2[(j, j)] = m_total * share;
        v.added_mass[(i, i)] = m_total * (1.0 - share);
    }
    Ok(())
}

/// r_g from the metacentric term (roll and pitch, inverse-variance mean) and the trim moments, with the
/// prior's r_b: z_g = (c + z_b B)/W and likewise x_g, y_g.
fn centre_of_gravity(prior: &VehicleParams, dofs: &[DofFit], w: f64, b: f64) -> Vector3<f64> {
    let mut r = prior.r_g_m;
    let rb = prior.r_b_m;
    let (mut num, mut den) = (0.0, 0.0);
    for dof in [Dof::Roll, Dof::Pitch] {
        if let Some(p) = param(dofs, dof, "z_g W - z_b B").filter(|p| p.identified()) {
            let wgt = 1.0 / p.half_width.max(1e-12).powi(2);
            num += p.value() * wgt;
            den += wgt;
        }
    }
    if den > 0.0 {
        r.z = (num / den + rb.z * b) / w;
    }
    if let Some(c) = value(dofs, Dof::Pitch, "x_g W - x_b B") {
        r.x = (c + rb.x * b) / w;
    }
    if let Some(c) = value(dofs, Dof::Roll, "y_g W - y_b B") {
        r.y = (c + rb.y * b) / w;
    }
    r
}

fn list(v: impl Iterator<Item = f64>) -> String {
    let items: Vec<String> = v.map(|x| format!("{x}")).collect();
    format!("[{}]", items.join(", "))
}

/// The vehicle file text (weight and buoyancy given directly; M_A written in full when it is not
/// diagonal).
pub fn vehicle_toml(v: &VehicleParams) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Written by `rovctl identify`; the layout of config/bluerov2-heavy.toml (SI units,"
    );
    let _ = writeln!(s, "# hydrodynamic derivatives as positive magnitudes, [surge, sway, heave, roll, pitch, yaw]).");
    let _ = writeln!(s, "name = {:?}\n", v.name);
    let _ = writeln!(s, "[rigid_body]\nmass_kg = {}", v.mass_kg);
    let i = &v.inertia_kg_m2;
    let is_diag =
        |m: &[f64], n: usize| (0..n).all(|r| (0..n).all(|c| r == c || m[r * n + c] == 0.0));
    let inertia: Vec<f64> = (0..9).map(|k| i[(k / 3, k % 3)]).collect();
    if is_diag(&inertia, 3) {
        let _ = writeln!(
            s,
            "inertia_diag_kg_m2 = {}",
            list((0..3).map(|k| i[(k, k)]))
        );
    } else {
        let rows: Vec<String> = (0..3).map(|r| list((0..3).map(|c| i[(r, c)]))).collect();
        let _ = writeln!(s, "inertia_kg_m2 = [{}]", rows.join(", "));
    }
    let _ = writeln!(s, "r_g_m = {}\n", list(v.r_g_m.iter().copied()));
    let _ = writeln!(
        s,
        "[hydrostatics]\nr_b_m = {}",
        list(v.r_b_m.iter().copied())
    );
    let _ = writeln!(
        s,
        "weight_n = {}\nbuoyancy_n = {}\n",
        v.weight_n, v.buoyancy_n
    );
    let a = &v.added_mass;
    let added: Vec<f64> = (0..36).map(|k| a[(k / 6, k % 6)]).collect();
    if is_diag(&added, 6) {
        let _ = writeln!(
            s,
            "[added_mass]\ndiagonal = {}\n",
            list((0..6).map(|k| a[(k, k)]))
        );
    } else {
        let rows: Vec<String> = (0..6).map(|r| list((0..6).map(|c| a[(r, c)]))).collect();
        let _ = writeln!(s, "[added_mass]\nfull = [{}]\n", rows.join(", "));
    }
    let _ = writeln!(s, "[damping]\nlinear = {}", list(v.d_lin.iter().copied()));
    let _ = writeln!(s, "quadratic = {}", list(v.d_quad.iter().copied()));
    s
}

/// The thruster file `source` with each thruster's `effectiveness` set from `geometry`; T200 table paths
/// are made absolute (or `builtin:`) so the file works from any directory.
pub fn thrusters_toml(
    source: &Document,
    geometry: &ThrusterGeometry,
) -> Result<String, IdentifyError> {
    let bad = |message: String| IdentifyError::Read {
        source_name: source.origin.to_string(),
        message,
    };
    let mut doc: toml::Table = source
        .text
        .parse()
        .map_err(|e: toml::de::Error| bad(e.to_string()))?;
    if let Some(toml::Value::Array(ts)) = doc.get_mut("thrusters") {
        for t in ts.iter_mut() {
            let Some(table) = t.as_table_mut() else {
                continue;
            };
            let channel = table.get("channel").and_then(toml::Value::as_integer);
            if let Some(th) = geometry
                .thrusters
                .iter()
                .find(|th| Some(i64::from(th.channel)) == channel)
            {
                table.insert(
                    "effectiveness".to_owned(),
                    toml::Value::Float(th.effectiveness),
                );
            }
        }
    }
    let base: Option<PathBuf> = match &source.origin {
        Origin::File(p) => Some(p.parent().map(Path::to_path_buf).unwrap_or_default()),
        Origin::Builtin(_) => None,
    };
    let tables = doc
        .get_mut("t200")
        .and_then(|t| t.get_mut("tables"))
        .and_then(|t| t.as_array_mut());
    if let Some(tables) = tables {
        for t in tables.iter_mut() {
            let Some(file) = t
                .get("file")
                .and_then(toml::Value::as_str)
                .map(str::to_owned)
            else {
                continue;
            };
            if file.starts_with("builtin:") || Path::new(&file).is_absolute() {
                continue;
            }
            let resolved = match &base {
                // A source named relative to the working directory ("thrusters.toml") has the
                // parent "": absolute() makes the table's path independent of where the output is read.
                Some(dir) => {
                    let joined = dir.join(&file);
                    std::path::absolute(&joined)
                        .unwrap_or(joined)
                        .display()
                        .to_string()
                }
                None => format!("builtin:{file}"),
            };
            if let Some(tab) = t.as_table_mut() {
                tab.insert("file".to_owned(), toml::Value::String(resolved));
            }
        }
    }
    let body = toml::to_string(&doc).map_err(|e| bad(e.to_string()))?;
    Ok(format!(
        "# Written by `rovctl identify` from {}: the thrusters with the identified effectiveness.\n\n{body}",
        source.origin
    ))
}

/// The MPC file `source` with `[model] damping_scale` at 1 in every DOF, comments kept. The shipped 0.5
/// in translation derates the published sets' damping, which over-rates the water's braking 2-3× (the
/// Wu 2018 set, ArduSub SITL); an identified file's damping is measured and is flown as it is (on
/// ArduSub SITL, the MPC's depth step on the identified file: 6.8 s / 7.1 % at 0.5, 5.6-5.9 s / 2.7-3.8 %
/// at 1, set A 6.0-6.1 s / 4.7-5.2 %; README, identification on ArduSub SITL).
pub fn mpc_toml(source: &Document) -> Result<String, IdentifyError> {
    let bad = |message: String| IdentifyError::Read {
        source_name: source.origin.to_string(),
        message,
    };
    let mut in_model = false;
    let mut replaced = false;
    let mut out = format!(
        "# Written by `rovctl identify` from {}: the MPC settings with the identified vehicle's damping\n\
         # flown as measured ([model] damping_scale 1 in every DOF).\n\n",
        source.origin
    );
    for line in source.text.lines() {
        let trimmed = line.trim_start();
        if trimmed.starts_with('[') {
            in_model = trimmed.starts_with("[model]");
        }
        if in_model && !replaced && trimmed.starts_with("damping_scale") {
            out.push_str(
                "damping_scale = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]   # rovctl identify: measured damping, as it is\n",
            );
            replaced = true;
        } else {
            out.push_str(line);
            out.push('\n');
        }
    }
    if !replaced {
        return Err(bad("no `damping_scale` in its [model] table".to_owned()));
    }
    Ok(out)
}

fn status_text(s: &Status) -> String {
    match s {
        Status::Identified => "identified".to_owned(),
        Status::NotIdentifiable(why) => format!("not identifiable ({why}): prior kept"),
    }
}

fn param_row(out: &mut String, dof: &str, p: &Parameter) {
    let est = p.estimate.map_or("-".to_owned(), |e| format!("{e:.4}"));
    let interval = match p.estimate {
        Some(e) if p.half_width.is_finite() => {
            format!("[{:.4}, {:.4}]", e - p.half_width, e + p.half_width)
        }
        _ => "-".to_owned(),
    };
    let _ = writeln!(
        out,
        "| {dof} | {} | {} | {est} | {interval} | {:.4} | {:.4} | {} |",
        p.name,
        p.unit,
        p.prior,
        p.value(),
        match (&p.status, p.fixed) {
            (Status::NotIdentifiable(why), Some(_)) => format!("not identifiable ({why})"),
            (s, _) => status_text(s),
        }
    );
}

/// The report as Markdown: effectiveness, then per DOF its parameters, residual and hold-out fit.
pub fn markdown(id: &Identified) -> String {
    let mut s = String::from("# rovctl identify: report\n\n");
    let _ = writeln!(s, "Rigid-body mass used to split M: {} kg.\n", id.mass_kg);
    let _ = writeln!(
        s,
        "| DOF | parameter | unit | estimate | 95 % interval | prior | written | status |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
    for p in &id.effectiveness {
        param_row(&mut s, "thrusters", p);
    }
    for d in &id.dofs {
        for p in d.parameters.iter().filter(|p| !p.nuisance) {
            param_row(&mut s, d.dof.name(), p);
        }
    }
    let _ = writeln!(
        s,
        "\nEach DOF's regression also fits nuisance terms (a bias, the Coriolis products and CG couplings \
         with the other DOFs); they are not written to the vehicle file.\n"
    );
    let _ = writeln!(
        s,
        "| DOF | status | samples | residual RMS | R² | hold-out fit |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    for d in &id.dofs {
        let unit = if d.dof.is_translation() { "N" } else { "N m" };
        let hold = d
            .validation
            .as_ref()
            .map_or("-".to_owned(), |v| format!("{:.1} %", v.fit_percent));
        let _ = writeln!(
            s,
            "| {} | {} | {} | {:.4} {unit} | {:.4} | {hold} |",
            d.dof.name(),
            status_text(&d.status),
            d.samples,
            d.residual_rms,
            d.r_squared
        );
    }
    s
}

/// Writes `report.md` and, with the `plots` feature, one hold-out PNG per validated DOF into `dir`.
pub fn write_report(dir: &Path, id: &Identified) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir)?;
    let md = dir.join("report.md");
    std::fs::write(&md, markdown(id))?;
    #[allow(unused_mut)]
    let mut files = vec![md];
    #[cfg(feature = "plots")]
    files.extend(plots(dir, id)?);
    Ok(files)
}

#[cfg(feature = "plots")]
fn plots(dir: &Path, id: &Identified) -> anyhow::Result<Vec<PathBuf>> {
    use crate::plot::{canvas, present, register_font, titled, Curve, Panel};
    use plotters::style::RGBColor;
    register_font()?;
    let mut out = Vec::new();
    for d in &id.dofs {
        let Some(v) = &d.validation else { continue };
        let path = dir.join(format!("holdout-{}.png", d.dof.name()));
        let root = canvas(&path, (900, 420))?;
        let title = format!(
            "{}: held-out blocks, fit {:.1} %",
            d.dof.name(),
            v.fit_percent
        );
        let area = titled(&root, &title, 22)?;
        let unit = if d.dof.is_translation() {
            "m/s"
        } else {
            "rad/s"
        };
        let y_desc = format!("{} ({unit})", d.dof.velocity_name());
        let pts = |y: &[f64]| {
            v.t_s
                .iter()
                .copied()
                .zip(y.iter().copied())
                .collect::<Vec<_>>()
        };
        Panel::new(
            "measured vs simulated with the identified model",
            "t (s)",
            &y_desc,
        )
        .draw(
            &area,
            &[
                Curve::line("measured", RGBColor(30, 30, 30), pts(&v.measured)),
                Curve::line("simulated", RGBColor(200, 40, 40), pts(&v.simulated)),
            ],
        )?;
        present(&root, &path)?;
        out.push(path.clone());
    }
    Ok(out)
}
