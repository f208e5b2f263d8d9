//! PNG plots of the bench runs (feature `plots`): per scenario the plan view, depth, position and yaw
//! errors of every controller against the reference; per run the eight thruster forces.
//!
//! Text is rendered in pure Rust (plotters' `ab_glyph` backend) with the bundled DejaVu Sans, so no system
//! font libraries are needed.

use std::path::{Path, PathBuf};
use std::sync::Once;

use anyhow::anyhow;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::scenario::ScenarioName;
use super::{ControllerName, Run};

static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";

fn register_font() -> anyhow::Result<()> {
    static ONCE: Once = Once::new();
    let mut result = Ok(());
    ONCE.call_once(|| {
        result = plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).map_err(|_| {
            anyhow!("the bundled font assets/fonts/DejaVuSans.ttf is not a valid font")
        });
    });
    result
}

fn colour(c: ControllerName) -> RGBColor {
    match c {
        ControllerName::PidDesignNote => RGBColor(200, 40, 40),
        ControllerName::Pid => RGBColor(30, 90, 200),
        ControllerName::Mpc => RGBColor(20, 150, 60),
        ControllerName::MpcNoObserver => RGBColor(230, 150, 0),
    }
}

const THRUSTER_COLOURS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

/// One curve of a panel.
struct Curve {
    label: String,
    colour: RGBColor,
    points: Vec<(f64, f64)>,
}

/// Writes `<scenario>.png` for every scenario and `<scenario>-<controller>-thrusters.png` for every run
/// into `dir`; returns the files written.
pub fn write_all(dir: &Path, runs: &[Run]) -> anyhow::Result<Vec<PathBuf>> {
    register_font()?;
    std::fs::create_dir_all(dir).map_err(|e| anyhow!("cannot create {}: {e}", dir.display()))?;
    let mut written = Vec::new();
    let mut scenarios: Vec<ScenarioName> = Vec::new();
    for r in runs {
        if !scenarios.contains(&r.scenario) {
            scenarios.push(r.scenario);
        }
    }
    for s in scenarios {
        let these: Vec<&Run> = runs.iter().filter(|r| r.scenario == s).collect();
        let path = dir.join(format!("{}.png", s.as_str()));
        scenario_figure(&path, s, &these)?;
        written.push(path);
        for r in these {
            let path = dir.join(format!(
                "{}-{}-thrusters.png",
                s.as_str(),
                r.controller.as_str()
            ));
            thruster_figure(&path, r)?;
            written.push(path);
        }
    }
    Ok(written)
}

fn scenario_figure(path: &Path, s: ScenarioName, runs: &[&Run]) -> anyhow::Result<()> {
    let root = BitMapBackend::new(path, (1400, 1000)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let root = root
        .titled(
            &format!("rovctl bench: {}", s.as_str()),
            (FAMILY, 26).into_font(),
        )
        .map_err(|e| anyhow!("{e}"))?;
    let panels = root.split_evenly((2, 2));
    let black = RGBColor(0, 0, 0);
    let Some(first) = runs.first() else {
        return Ok(());
    };

    // Plan view: east on the horizontal axis, north up.
    let mut plan = vec![Curve {
        label: "reference".into(),
        colour: black,
        points: first.trace.eta_ref.iter().map(|e| (e[1], e[0])).collect(),
    }];
    let mut depth = vec![Curve {
        label: "reference".into(),
        colour: black,
        points: first
            .trace
            .t_s
            .iter()
            .zip(&first.trace.eta_ref)
            .map(|(t, e)| (*t, e[2]))
            .collect(),
    }];
    let mut pos_err = Vec::new();
    let mut yaw_err = Vec::new();
    for r in runs {
        let tr = &r.trace;
        let label = r.controller.as_str().to_owned();
        let c = colour(r.controller);
        plan.push(Curve {
            label: label.clone(),
            colour: c,
            points: tr.eta.iter().map(|e| (e[1], e[0])).collect(),
        });
        depth.push(Curve {
            label: label.clone(),
            colour: c,
            points: tr
                .t_s
                .iter()
                .zip(&tr.eta)
                .map(|(t, e)| (*t, e[2]))
                .collect(),
        });
        pos_err.push(Curve {
            label: label.clone(),
            colour: c,
            points: (0..tr.t_s.len())
                .map(|k| (tr.t_s[k], tr.position_error_m(k)))
                .collect(),
        });
        yaw_err.push(Curve {
            label,
            colour: c,
            points: (0..tr.t_s.len())
                .map(|k| (tr.t_s[k], tr.yaw_error_rad(k).to_degrees()))
                .collect(),
        });
    }
    panel(
        &panels[0],
        "plan view",
        "east y (m)",
        "north x (m)",
        &plan,
        true,
    )?;
    panel(&panels[1], "depth", "t (s)", "z (m, down)", &depth, false)?;
    panel(
        &panels[2],
        "position error ‖p − p_ref‖",
        "t (s)",
        "m",
        &pos_err,
        false,
    )?;
    panel(
        &panels[3],
        "yaw error wrap(ψ − ψ_ref)",
        "t (s)",
        "deg",
        &yaw_err,
        false,
    )?;
    root.present()
        .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    Ok(())
}

fn thruster_figure(path: &Path, r: &Run) -> anyhow::Result<()> {
    let root = BitMapBackend::new(path, (1400, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let tr = &r.trace;
    let curves: Vec<Curve> = (0..8)
        .map(|i| Curve {
            label: format!("T{} (ch {})", i + 1, i + 1),
            colour: THRUSTER_COLOURS[i],
            points: tr
                .t_s
                .iter()
                .zip(&tr.forces_n)
                .map(|(t, f)| (*t, f[i]))
                .collect(),
        })
        .collect();
    panel(
        &root,
        &format!(
            "commanded thruster forces: {} × {}",
            r.scenario.as_str(),
            r.controller.as_str()
        ),
        "t (s)",
        "N",
        &curves,
        false,
    )?;
    root.present()
        .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    Ok(())
}

/// Finite data range of all curves, padded; `equal` pads the smaller axis so both have the same span.
fn ranges(curves: &[Curve], equal: bool) -> ((f64, f64), (f64, f64)) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in curves.iter().flat_map(|c| c.points.iter()) {
        if x.is_finite() && y.is_finite() {
            x0 = x0.min(*x);
            x1 = x1.max(*x);
            y0 = y0.min(*y);
            y1 = y1.max(*y);
        }
    }
    if x0 > x1 {
        return ((0.0, 1.0), (0.0, 1.0));
    }
    let pad = |a: f64, b: f64| {
        let span = (b - a).max(1e-3);
        (a - 0.05 * span, b + 0.05 * span)
    };
    let (mut xr, mut yr) = (pad(x0, x1), pad(y0, y1));
    if equal {
        let half = 0.5 * (xr.1 - xr.0).max(yr.1 - yr.0);
        let (cx, cy) = (0.5 * (xr.0 + xr.1), 0.5 * (yr.0 + yr.1));
        xr = (cx - half, cx + half);
        yr = (cy - half, cy + half);
    }
    (xr, yr)
}

fn panel(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    caption: &str,
    x_desc: &str,
    y_desc: &str,
    curves: &[Curve],
    equal: bool,
) -> anyhow::Result<()> {
    let ((x0, x1), (y0, y1)) = ranges(curves, equal);
    let mut chart = ChartBuilder::on(area)
        .caption(caption, (FAMILY, 20).into_font())
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style((FAMILY, 14).into_font())
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    for c in curves {
        // Width 1: a wider stroke is drawn as a polygon with mitred joins, which spike far out of the
        // panel where a noisy or wrapping signal reverses sharply.
        let colour = c.colour;
        let finite = c
            .points
            .iter()
            .copied()
            .filter(|(x, y)| x.is_finite() && y.is_finite());
        chart
            .draw_series(LineSeries::new(finite, colour.stroke_width(1)))
            .map_err(|e| anyhow!("{e}"))?
            .label(c.label.clone())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .label_font((FAMILY, 14).into_font())
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    Ok(())
}
