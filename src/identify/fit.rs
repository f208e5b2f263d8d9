//! The fit itself: recordings → per-DOF regressions → the effectiveness, the parameters with their
//! intervals, the hold-out validation and the identified vehicle and thruster geometry.

use nalgebra::{DMatrix, DVector, Matrix6, Vector6};

use super::recording::Recording;
use super::regress::{least_squares, LsFit};
use super::signals;
use super::{Dof, Group, IdentifyError};
use crate::actuation::{T200Curves, ThrusterGeometry, N_THRUSTERS};
use crate::config::identify::FitSettings;
use crate::model::VehicleParams;

/// Standard gravity (m/s²): W = m g for the weight written to the vehicle file.
pub const STANDARD_GRAVITY_M_S2: f64 = 9.80665;

/// A dense payload of known mass and wet weight, fixed at the CO for the payload runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Payload {
    pub mass_kg: f64,
    pub wet_weight_n: f64,
}

/// What the fit works from.
pub struct FitInputs<'a> {
    /// Runs of the vehicle as it is.
    pub bare: &'a [Recording],
    /// Runs with the payload on (empty: the effectiveness keeps the prior).
    pub loaded: &'a [Recording],
    pub payload: Option<Payload>,
    /// The prior: the vehicle file the excitation was flown with.
    pub prior: &'a VehicleParams,
    /// The thrusters as configured (their effectiveness is the prior).
    pub geometry: &'a ThrusterGeometry,
    pub curves: &'a T200Curves,
    /// Rigid-body mass (weighed in air); `None`: the prior's.
    pub mass_kg: Option<f64>,
    pub settings: &'a FitSettings,
    /// Velocity amplitude the excitation aimed at per DOF (the yardstick of "no excitation").
    pub velocity_amplitude: [f64; 6],
    /// DOFs to fit; the others keep the prior.
    pub dofs: Vec<Dof>,
}

/// Whether a value came from the data.
#[derive(Debug, Clone, PartialEq)]
pub enum Status {
    Identified,
    /// Kept the prior; why.
    NotIdentifiable(String),
}

/// One parameter: the estimate with its 95 % interval (when fitted), the prior and the value used.
#[derive(Debug, Clone, PartialEq)]
pub struct Parameter {
    pub name: &'static str,
    pub unit: &'static str,
    pub estimate: Option<f64>,
    pub half_width: f64,
    pub prior: f64,
    pub status: Status,
    /// A coupling or bias term: fitted so it does not bias the others, never written out.
    pub nuisance: bool,
    /// A term too uncertain to fit whose prior lay outside the data's 95 % interval is fixed to the
    /// interval's nearest end instead (`None`: fixed to the prior, or fitted).
    pub fixed: Option<f64>,
}

impl Parameter {
    fn prior(name: &'static str, unit: &'static str, prior: f64, why: &str) -> Self {
        Self {
            name,
            unit,
            estimate: None,
            half_width: f64::INFINITY,
            prior,
            status: Status::NotIdentifiable(why.to_owned()),
            nuisance: false,
            fixed: None,
        }
    }

    /// The estimate when identified, else the value it was fixed to (the prior, or the prior moved
    /// into the data's interval).
    pub fn value(&self) -> f64 {
        match (&self.status, self.estimate) {
            (Status::Identified, Some(v)) => v,
            _ => self.fixed.unwrap_or(self.prior),
        }
    }

    pub fn identified(&self) -> bool {
        self.status == Status::Identified
    }
}

/// Measured against simulated velocity on the held-out blocks.
#[derive(Debug, Clone, Default)]
pub struct Validation {
    pub t_s: Vec<f64>,
    pub measured: Vec<f64>,
    pub simulated: Vec<f64>,
    /// 100 (1 − ‖sim − meas‖ / ‖meas − mean‖), %.
    pub fit_percent: f64,
}

/// One DOF's result.
#[derive(Debug, Clone)]
pub struct DofFit {
    pub dof: Dof,
    pub status: Status,
    /// [M, d, d², restoring...].
    pub parameters: Vec<Parameter>,
    /// RMS equation residual (N or N m) and R².
    pub residual_rms: f64,
    pub r_squared: f64,
    pub samples: usize,
    pub validation: Option<Validation>,
}

impl DofFit {
    pub fn parameter(&self, name: &str) -> Option<&Parameter> {
        self.parameters.iter().find(|p| p.name == name)
    }
}

/// Everything identified.
#[derive(Debug, Clone)]
pub struct Identified {
    pub dofs: Vec<DofFit>,
    /// Horizontal, vertical.
    pub effectiveness: [Parameter; 2],
    pub vehicle: VehicleParams,
    pub geometry: ThrusterGeometry,
    /// Rigid-body mass used to split M into m + added mass (kg).
    pub mass_kg: f64,
}

impl Identified {
    pub fn dof(&self, dof: Dof) -> Option<&DofFit> {
        self.dofs.iter().find(|d| d.dof == dof)
    }

    pub fn effectiveness(&self, group: Group) -> &Parameter {
        match group {
            Group::Horizontal => &self.effectiveness[0],
            Group::Vertical => &self.effectiveness[1],
        }
    }
}

// ------------------------------------------------------------------------------------------------------
// Prepared signals

/// One recording conditioned for the fit: filtered, differentiated, edges dropped.
struct Series {
    loaded: bool,
    t_s: Vec<f64>,
    hold: Vec<bool>,
    /// Table-thrust wrench per group at unit effectiveness.
    tau_h: Vec<Vector6<f64>>,
    tau_v: Vec<Vector6<f64>>,
    nu: Vec<Vector6<f64>>,
    nu_abs: Vec<Vector6<f64>>,
    nu_dot: Vec<Vector6<f64>>,
    /// cos θ cos φ, cos θ sin φ, sin θ.
    trig: Vec<[f64; 3]>,
    /// Sample rate (Hz) and the filter's correlation length in samples.
    sample_hz: f64,
}

fn unit_columns(
    geometry: &ThrusterGeometry,
) -> ([Vector6<f64>; N_THRUSTERS], [Group; N_THRUSTERS]) {
    let mut cols = [Vector6::zeros(); N_THRUSTERS];
    let mut groups = [Group::Horizontal; N_THRUSTERS];
    for (k, t) in geometry.thrusters.iter().take(N_THRUSTERS).enumerate() {
        let d = t.direction;
        let m = t.position_m.cross(&d);
        cols[k] = Vector6::new(d.x, d.y, d.z, m.x, m.y, m.z);
        groups[k] = Group::of_direction(d.z);
    }
    (cols, groups)
}

fn prepare(
    rec: &Recording,
    loaded: bool,
    inp: &FitInputs<'_>,
    out: &mut Vec<Series>,
) -> Result<(), IdentifyError> {
    let s = inp.settings;
    let (cols, groups) = unit_columns(inp.geometry);
    let t_origin = rec.t_s.first().copied().unwrap_or(0.0);
    let submerged = |j: usize| !rec.available.depth || rec.eta[j][2] >= s.min_depth_m;
    let ranges = signals::stretches(&rec.t_s, s.max_gap_s)
        .into_iter()
        .flat_map(|r| signals::split_where(r, submerged));
    for range in ranges {
        let t = &rec.t_s[range.clone()];
        let Some(dt) = signals::median_dt_s(t) else {
            continue;
        };
        let fs = 1.0 / dt;
        if s.filter_cutoff_hz >= 0.5 * fs {
            return Err(IdentifyError::Input {
                field: "fit.filter_cutoff_hz".to_owned(),
                message: format!(
                    "{} Hz is not below the Nyquist rate {:.2} Hz of {}",
                    s.filter_cutoff_hz,
                    0.5 * fs,
                    rec.name
                ),
            });
        }
        let edge = (s.edge_s * fs).ceil() as usize;
        if range.len() <= 2 * edge + 3 {
            continue;
        }
        let filt = |x: Vec<f64>| signals::filtfilt(&x, s.filter_cutoff_hz, fs);
        // Thrust per thruster at the recorded PWM and voltage, through the lag.
        let mut tau_h = vec![Vector6::zeros(); range.len()];
        let mut tau_v = vec![Vector6::zeros(); range.len()];
        for k in 0..N_THRUSTERS {
            let f: Vec<f64> = range
                .clone()
                .map(|j| inp.curves.force_n(rec.pwm_us[j][k], rec.voltage_v[j]))
                .collect();
            let f = signals::lag(&f, t, s.thruster_time_constant_s);
            for (j, fj) in f.iter().enumerate() {
                match groups[k] {
                    Group::Horizontal => tau_h[j] += cols[k] * *fj,
                    Group::Vertical => tau_v[j] += cols[k] * *fj,
                }
            }
        }
        let filt6 = |v: &[Vector6<f64>]| -> Vec<Vector6<f64>> {
            let chans: Vec<Vec<f64>> = (0..6)
                .map(|i| filt(v.iter().map(|x| x[i]).collect()))
                .collect();
            (0..v.len())
                .map(|j| Vector6::from_fn(|i, _| chans[i][j]))
                .collect()
        };
        let nu_raw: Vec<Vector6<f64>> = range.clone().map(|j| rec.nu[j]).collect();
        let nu_abs_raw: Vec<Vector6<f64>> = nu_raw.iter().map(|n| n.map(|x| x * x.abs())).collect();
        let nu = filt6(&nu_raw);
        let nu_dot: Vec<Vector6<f64>> = {
            let chans: Vec<Vec<f64>> = (0..6)
                .map(|i| signals::derivative(&nu.iter().map(|x| x[i]).collect::<Vec<_>>(), t))
                .collect();
            (0..nu.len())
                .map(|j| Vector6::from_fn(|i, _| chans[i][j]))
                .collect()
        };
        let trig_raw: Vec<[f64; 3]> = range
            .clone()
            .map(|j| {
                let (phi, th) = (rec.eta[j][3], rec.eta[j][4]);
                [th.cos() * phi.cos(), th.cos() * phi.sin(), th.sin()]
            })
            .collect();
        let trig_ch: Vec<Vec<f64>> = (0..3)
            .map(|i| filt(trig_raw.iter().map(|x| x[i]).collect()))
            .collect();
        let keep = edge..range.len() - edge;
        let block = |tk: f64| ((tk - t_origin) / s.holdout_block_s).floor() as usize;
        out.push(Series {
            loaded,
            t_s: t[keep.clone()].to_vec(),
            hold: t[keep.clone()]
                .iter()
                .map(|&tk| block(tk) % s.holdout_every == s.holdout_every - 1)
                .collect(),
            tau_h: filt6(&tau_h)[keep.clone()].to_vec(),
            tau_v: filt6(&tau_v)[keep.clone()].to_vec(),
            nu: nu[keep.clone()].to_vec(),
            nu_abs: filt6(&nu_abs_raw)[keep.clone()].to_vec(),
            nu_dot: nu_dot[keep.clone()].to_vec(),
            trig: keep
                .clone()
                .map(|j| [trig_ch[0][j], trig_ch[1][j], trig_ch[2][j]])
                .collect(),
            sample_hz: fs,
        });
    }
    Ok(())
}

// ------------------------------------------------------------------------------------------------------
// Regressors per DOF

/// One term of a DOF's equation: its name, unit, prior value, whether it must be ≥ 0, whether it is a
/// nuisance (fitted, never written, never fixed to a prior), and its column.
struct Term {
    name: &'static str,
    unit: &'static str,
    prior: f64,
    positive: bool,
    nuisance: bool,
    column: fn(&Series, usize, usize) -> f64,
}

fn term(
    name: &'static str,
    unit: &'static str,
    prior: f64,
    positive: bool,
    column: fn(&Series, usize, usize) -> f64,
) -> Term {
    Term {
        name,
        unit,
        prior,
        positive,
        nuisance: false,
        column,
    }
}

fn nuisance(name: &'static str, column: fn(&Series, usize, usize) -> f64) -> Term {
    Term {
        name,
        unit: "(SI)",
        prior: 0.0,
        positive: false,
        nuisance: true,
        column,
    }
}

fn terms(dof: Dof, prior: &VehicleParams) -> Vec<Term> {
    let i = dof.index();
    let m = prior_inertia(prior);
    let (mu, lin, quad, force) = if dof.is_translation() {
        ("kg", "N s/m", "N s²/m²", "N")
    } else {
        ("kg m²", "N m s/rad", "N m s²/rad²", "N m")
    };
    let mut t = vec![
        term("mass", mu, m[i], true, |s, k, i| s.nu_dot[k][i]),
        term("linear damping", lin, prior.d_lin[i], true, |s, k, i| {
            s.nu[k][i]
        }),
        term(
            "quadratic damping",
            quad,
            prior.d_quad[i],
            true,
            |s, k, i| s.nu_abs[k][i],
        ),
    ];
    let (w, b, rg, rb) = (prior.weight_n, prior.buoyancy_n, prior.r_g_m, prior.r_b_m);
    let metacentric = rg.z * w - rb.z * b;
    match dof {
        Dof::Heave => t.push(term("W - B", force, w - b, false, |s, k, _| -s.trig[k][0])),
        Dof::Roll => {
            t.push(term(
                "z_g W - z_b B",
                force,
                metacentric,
                true,
                |s, k, _| s.trig[k][1],
            ));
            t.push(term(
                "y_g W - y_b B",
                force,
                rg.y * w - rb.y * b,
                false,
                |s, k, _| -s.trig[k][0],
            ));
        }
        Dof::Pitch => {
            t.push(term(
                "z_g W - z_b B",
                force,
                metacentric,
                true,
                |s, k, _| s.trig[k][2],
            ));
            t.push(term(
                "x_g W - x_b B",
                force,
                rg.x * w - rb.x * b,
                false,
                |s, k, _| s.trig[k][0],
            ));
        }
        // A constant force the model does not have (tether, trim, asymmetry).
        _ => t.push(nuisance("bias", |_, _, _| 1.0)),
    }
    t.extend(couplings(dof));
    t
}

/// The other DOFs' share of this DOF's equation, as free nuisance terms: the Coriolis and centripetal
/// products of C_RB + C_A for a diagonal M (their coefficients are other DOFs' masses), the CG offset's
/// inertial coupling (m z_g) and, in surge and sway, the restoring force's tilt components. Without them a
/// controller that lets yaw swing during a surge chirp (Munk moment) biases the surge mass by 20 %.
fn couplings(dof: Dof) -> Vec<Term> {
    match dof {
        Dof::Surge => vec![
            nuisance("coupling v r", |s, k, _| s.nu[k][1] * s.nu[k][5]),
            nuisance("coupling w q", |s, k, _| s.nu[k][2] * s.nu[k][4]),
            nuisance("coupling q dot", |s, k, _| s.nu_dot[k][4]),
            nuisance("restoring sin theta", |s, k, _| s.trig[k][2]),
        ],
        Dof::Sway => vec![
            nuisance("coupling u r", |s, k, _| s.nu[k][0] * s.nu[k][5]),
            nuisance("coupling w p", |s, k, _| s.nu[k][2] * s.nu[k][3]),
            nuisance("coupling p dot", |s, k, _| s.nu_dot[k][3]),
            nuisance("restoring cos theta sin phi", |s, k, _| s.trig[k][1]),
        ],
        Dof::Heave => vec![
            nuisance("coupling u q", |s, k, _| s.nu[k][0] * s.nu[k][4]),
            nuisance("coupling v p", |s, k, _| s.nu[k][1] * s.nu[k][3]),
        ],
        Dof::Roll => vec![
            nuisance("coupling v w", |s, k, _| s.nu[k][1] * s.nu[k][2]),
            nuisance("coupling q r", |s, k, _| s.nu[k][4] * s.nu[k][5]),
            nuisance("coupling v dot", |s, k, _| s.nu_dot[k][1]),
        ],
        Dof::Pitch => vec![
            nuisance("coupling u w", |s, k, _| s.nu[k][0] * s.nu[k][2]),
            nuisance("coupling p r", |s, k, _| s.nu[k][3] * s.nu[k][5]),
            nuisance("coupling u dot", |s, k, _| s.nu_dot[k][0]),
        ],
        Dof::Yaw => vec![
            nuisance("coupling u v", |s, k, _| s.nu[k][0] * s.nu[k][1]),
            nuisance("coupling p q", |s, k, _| s.nu[k][3] * s.nu[k][4]),
        ],
    }
}

/// Diagonal of M = M_RB + M_A of the prior.
fn prior_inertia(p: &VehicleParams) -> Vector6<f64> {
    let m_rb = crate::model::m_rb(p.mass_kg, &p.inertia_kg_m2, &p.r_g_m);
    (m_rb + p.added_mass).diagonal()
}

/// The payload's known contribution to DOF `i` at sample k (what the thrust spent on it).
///
/// A point mass m_p at the CO moves with the body's origin: its share of M_RB ν̇ + C_RB(ν) ν is
/// m_p (u̇ − v r + w q, v̇ − w p + u r, ẇ − u q + v p) (Fossen 2011, ch. 3: M_RB, C_RB at r_g = 0). The
/// Coriolis part matters: the coupling nuisances are shared by the runs with and without the payload,
/// so leaving m_p's share of them out biased the horizontal effectiveness by 13 % (a surge chirp
/// swings v r and w q in phase with u̇).
fn payload_term(s: &Series, k: usize, dof: Dof, payload: Option<Payload>) -> f64 {
    let (Some(p), true) = (payload, s.loaded) else {
        return 0.0;
    };
    let (n, nd) = (&s.nu[k], &s.nu_dot[k]);
    let (u, v, w, pr, q, r) = (n[0], n[1], n[2], n[3], n[4], n[5]);
    // Its inertia, and its wet weight as g(η) has it: W_p [sin θ, −cos θ sin φ, −cos θ cos φ].
    match dof {
        Dof::Surge => p.mass_kg * (nd[0] - v * r + w * q) + p.wet_weight_n * s.trig[k][2],
        Dof::Sway => p.mass_kg * (nd[1] - w * pr + u * r) - p.wet_weight_n * s.trig[k][1],
        Dof::Heave => p.mass_kg * (nd[2] - u * q + v * pr) - p.wet_weight_n * s.trig[k][0],
        _ => 0.0,
    }
}

/// Rows a DOF may use: payload runs only in surge, sway and heave (the payload's rotational inertia is
/// not known), and never the held-out blocks.
fn rows(series: &[Series], dof: Dof, hold: bool) -> Vec<(usize, usize)> {
    let loaded_ok = dof.is_translation();
    series
        .iter()
        .enumerate()
        .filter(|(_, s)| !s.loaded || loaded_ok)
        .flat_map(|(si, s)| {
            (0..s.t_s.len())
                .filter(move |&k| s.hold[k] == hold)
                .map(move |k| (si, k))
        })
        .collect()
}

fn inflation(series: &[Series], settings: &FitSettings) -> f64 {
    let fs = series.first().map_or(1.0, |s| s.sample_hz);
    (fs / (2.0 * settings.filter_cutoff_hz)).max(1.0)
}

// ------------------------------------------------------------------------------------------------------
// Effectiveness

/// η_g from one DOF with the payload as the absolute reference. Divided by η the equation reads
/// τ_g = (1/η) f_p + (M/η) ν̇ + (d/η) ν + …, with f_p the payload's known force (zero in the runs without
/// it): an ordinary regression with the thrust as the observed side (errors where they are, so no
/// shrinkage), whose coefficient on f_p is 1/η. The other group gives no force in surge, sway or heave.
fn effectiveness_from(series: &[Series], dof: Dof, inp: &FitInputs<'_>) -> Option<(f64, f64)> {
    let i = dof.index();
    let rs = rows(series, dof, false);
    let ts = terms(dof, inp.prior);
    let x = DMatrix::from_fn(rs.len(), ts.len() + 1, |r, j| {
        let (si, k) = rs[r];
        let s = &series[si];
        if j == 0 {
            payload_term(s, k, dof, inp.payload)
        } else {
            (ts[j - 1].column)(s, k, i)
        }
    });
    let y = DVector::from_fn(rs.len(), |r, _| {
        let (si, k) = rs[r];
        group_tau(&series[si], k, dof.group())[i]
    });
    let fit = least_squares(&x, &y, inflation(series, inp.settings))?;
    let inv = fit.theta[0];
    (inv > 0.0).then(|| (1.0 / inv, fit.half_width(0) / (inv * inv)))
}

fn group_tau(s: &Series, k: usize, g: Group) -> &Vector6<f64> {
    match g {
        Group::Horizontal => &s.tau_h[k],
        Group::Vertical => &s.tau_v[k],
    }
}

fn prior_effectiveness(geometry: &ThrusterGeometry, g: Group) -> f64 {
    let v: Vec<f64> = geometry
        .thrusters
        .iter()
        .filter(|t| Group::of_direction(t.direction.z) == g)
        .map(|t| t.effectiveness)
        .collect();
    if v.is_empty() {
        1.0
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

fn effectiveness(series: &[Series], inp: &FitInputs<'_>) -> Result<[Parameter; 2], IdentifyError> {
    let prior_h = prior_effectiveness(inp.geometry, Group::Horizontal);
    let prior_v = prior_effectiveness(inp.geometry, Group::Vertical);
    let name = |g: Group| match g {
        Group::Horizontal => "effectiveness (horizontal)",
        Group::Vertical => "effectiveness (vertical)",
    };
    let has_loaded = series.iter().any(|s| s.loaded) && inp.payload.is_some();
    let one = |g: Group, prior: f64, from: &[Dof]| -> Parameter {
        if !has_loaded {
            return Parameter::prior(
                name(g),
                "",
                prior,
                "no payload run: the absolute scale is not observable from free motion",
            );
        }
        // Inverse-variance mean over the DOFs of the group that carry the payload's inertia.
        let (mut num, mut den) = (0.0, 0.0);
        for &d in from.iter().filter(|d| inp.dofs.contains(d)) {
            if let Some((e, hw)) = effectiveness_from(series, d, inp) {
                if hw.is_finite() && hw > 0.0 {
                    num += e / (hw * hw);
                    den += 1.0 / (hw * hw);
                }
            }
        }
        if den == 0.0 {
            return Parameter::prior(
                name(g),
                "",
                prior,
                "the payload runs do not excite this group",
            );
        }
        let (est, hw) = (num / den, den.sqrt().recip());
        let status = if est > 0.0 && hw / est <= inp.settings.max_relative_half_width {
            Status::Identified
        } else {
            Status::NotIdentifiable(format!("95 % interval ±{hw:.3} too wide"))
        };
        Parameter {
            name: name(g),
            unit: "",
            estimate: Some(est),
            half_width: hw,
            prior,
            status,
            nuisance: false,
            fixed: None,
        }
    };
    let h = one(Group::Horizontal, prior_h, &[Dof::Surge, Dof::Sway]);
    let v = one(Group::Vertical, prior_v, &[Dof::Heave]);
    for p in [&h, &v] {
        if let (Some(e), true) = (p.estimate, p.identified()) {
            if e <= 0.0 {
                return Err(IdentifyError::NonPhysical {
                    dof: "-",
                    parameter: p.name.to_owned(),
                    value: e,
                    lo: e - p.half_width,
                    hi: e + p.half_width,
                    why: "a thruster cannot push the wrong way".to_owned(),
                });
            }
        }
    }
    Ok([h, v])
}

// ------------------------------------------------------------------------------------------------------
// Per-DOF fit

fn fit_dof(
    series: &[Series],
    dof: Dof,
    inp: &FitInputs<'_>,
    eta: &[Parameter; 2],
) -> Result<DofFit, IdentifyError> {
    let i = dof.index();
    let ts = terms(dof, inp.prior);
    let prior_all = |why: &str| DofFit {
        dof,
        status: Status::NotIdentifiable(why.to_owned()),
        parameters: ts
            .iter()
            .map(|t| Parameter {
                nuisance: t.nuisance,
                ..Parameter::prior(t.name, t.unit, t.prior, why)
            })
            .collect(),
        residual_rms: f64::NAN,
        r_squared: f64::NAN,
        samples: 0,
        validation: None,
    };
    if !inp.dofs.contains(&dof) {
        return Ok(prior_all("not asked for (--dof)"));
    }
    let rs = rows(series, dof, false);
    let std = std_dev(rs.iter().map(|&(si, k)| series[si].nu[k][i]));
    let need = inp.settings.min_excitation_fraction * inp.velocity_amplitude[i];
    if rs.len() < 10 || std < need {
        return Ok(prior_all(&format!(
            "no excitation: std({}) = {std:.4} below {need:.4}",
            dof.velocity_name()
        )));
    }
    let (eh, ev) = (eta[0].value(), eta[1].value());
    let rel_eta = |g: Group| {
        let p = &eta[if g == Group::Horizontal { 0 } else { 1 }];
        if p.identified() {
            p.half_width / p.value()
        } else {
            0.0
        }
    };
    let y0: Vec<f64> = rs
        .iter()
        .map(|&(si, k)| {
            let s = &series[si];
            eh * s.tau_h[k][i] + ev * s.tau_v[k][i] - payload_term(s, k, dof, inp.payload)
        })
        .collect();
    let mut free = vec![true; ts.len()];
    // What a term no longer free is fixed to: its prior, moved into the data's 95 % interval when the
    // data rule the prior out (a linear damping the data put near zero must not become the prior's
    // 13.7 N s/m because its relative interval is wide).
    let mut fixed_at: Vec<f64> = ts.iter().map(|t| t.prior).collect();
    let infl = inflation(series, inp.settings);
    loop {
        let idx: Vec<usize> = (0..ts.len()).filter(|&j| free[j]).collect();
        let x = DMatrix::from_fn(rs.len(), idx.len(), |r, c| {
            let (si, k) = rs[r];
            (ts[idx[c]].column)(&series[si], k, i)
        });
        let y = DVector::from_fn(rs.len(), |r, _| {
            let (si, k) = rs[r];
            let fixed: f64 = (0..ts.len())
                .filter(|&j| !free[j])
                .map(|j| fixed_at[j] * (ts[j].column)(&series[si], k, i))
                .sum();
            y0[r] - fixed
        });
        let Some(fit) = least_squares(&x, &y, infl) else {
            return Ok(prior_all("the regressors are collinear (rank deficient)"));
        };
        let rel = rel_eta(dof.group());
        let params = parameters(&ts, &free, &idx, &fit, rel, &fixed_at);
        match worst(&params, &ts, inp.settings.max_relative_half_width, dof)? {
            Some(0) => {
                return Ok(prior_all(&format!(
                    "mass 95 % interval ±{:.3} too wide",
                    params[0].half_width
                )))
            }
            Some(j) => {
                fixed_at[j] = within_interval(ts[j].prior, &params[j], ts[j].positive);
                free[j] = false;
            }
            None => {
                let validation = validate(series, dof, inp, eta, &params);
                return Ok(DofFit {
                    dof,
                    status: Status::Identified,
                    parameters: params,
                    residual_rms: fit.residual_rms,
                    r_squared: fit.r_squared,
                    samples: fit.samples,
                    validation,
                });
            }
        }
    }
}

/// `prior` clamped into the 95 % interval of `p`'s estimate (at or above 0 for a term that must be).
fn within_interval(prior: f64, p: &Parameter, positive: bool) -> f64 {
    let Some(est) = p.estimate else {
        return prior;
    };
    let hi = est + p.half_width;
    let lo = if positive {
        (est - p.half_width).max(0.0)
    } else {
        est - p.half_width
    };
    if lo <= hi && hi.is_finite() {
        prior.clamp(lo, hi)
    } else {
        prior
    }
}

fn parameters(
    ts: &[Term],
    free: &[bool],
    idx: &[usize],
    fit: &LsFit,
    rel_eta: f64,
    fixed_at: &[f64],
) -> Vec<Parameter> {
    ts.iter()
        .enumerate()
        .map(|(j, t)| match idx.iter().position(|&c| c == j) {
            Some(c) if free[j] => {
                let est = fit.theta[c];
                let hw = fit.half_width(c).hypot(est.abs() * rel_eta);
                Parameter {
                    name: t.name,
                    unit: t.unit,
                    estimate: Some(est),
                    half_width: hw,
                    prior: t.prior,
                    status: Status::Identified,
                    nuisance: t.nuisance,
                    fixed: None,
                }
            }
            _ if fixed_at[j] != t.prior => Parameter {
                nuisance: t.nuisance,
                fixed: Some(fixed_at[j]),
                ..Parameter::prior(
                    t.name,
                    t.unit,
                    t.prior,
                    "interval too wide, the prior outside it: fixed to its nearest end",
                )
            },
            _ => Parameter {
                nuisance: t.nuisance,
                ..Parameter::prior(t.name, t.unit, t.prior, "interval too wide: kept the prior")
            },
        })
        .collect()
}

/// The free parameter to fix next (the least certain one beyond the threshold), `None` when all are
/// certain enough; a confidently non-physical one is an error.
fn worst(
    params: &[Parameter],
    ts: &[Term],
    max_rel: f64,
    dof: Dof,
) -> Result<Option<usize>, IdentifyError> {
    let mut worst: Option<(usize, f64)> = None;
    for (j, p) in params.iter().enumerate() {
        let Some(est) = p.estimate.filter(|_| p.identified()) else {
            continue;
        };
        let hw = p.half_width;
        if ts[j].nuisance {
            continue;
        }
        if ts[j].positive && est + hw < 0.0 || j == 0 && est + hw <= 0.0 {
            return Err(IdentifyError::NonPhysical {
                dof: dof.name(),
                parameter: p.name.to_owned(),
                value: est,
                lo: est - hw,
                hi: est + hw,
                why: if j == 0 {
                    "a mass or inertia must be positive".to_owned()
                } else {
                    "must not be negative (energy would be created)".to_owned()
                },
            });
        }
        let rel = if ts[j].positive && est < 0.0 {
            f64::INFINITY
        } else {
            hw / est.abs().max(1e-300)
        };
        if rel > max_rel && worst.map_or(true, |(_, r)| rel > r) {
            worst = Some((j, rel));
        }
    }
    Ok(worst.map(|(j, _)| j))
}

fn std_dev(values: impl Iterator<Item = f64>) -> f64 {
    let v: Vec<f64> = values.collect();
    if v.len() < 2 {
        return 0.0;
    }
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
}

// ------------------------------------------------------------------------------------------------------
// Hold-out validation

/// Simulates the DOF's velocity with the identified parameters over every held-out block of the bare
/// runs, each block started from the measured velocity.
fn validate(
    series: &[Series],
    dof: Dof,
    inp: &FitInputs<'_>,
    eta: &[Parameter; 2],
    params: &[Parameter],
) -> Option<Validation> {
    let i = dof.index();
    let ts = terms(dof, inp.prior);
    let value: Vec<f64> = params.iter().map(Parameter::value).collect();
    let (eh, ev) = (eta[0].value(), eta[1].value());
    let mut out = Validation::default();
    for s in series.iter().filter(|s| !s.loaded) {
        let mut sim = None::<f64>;
        for k in 0..s.t_s.len() {
            if !s.hold[k] {
                sim = None;
                continue;
            }
            let v = match sim {
                None => s.nu[k][i],
                Some(v_prev) => {
                    let kp = k - 1;
                    let dt = s.t_s[k] - s.t_s[kp];
                    let accel = |v: f64| {
                        let tau = eh * s.tau_h[kp][i] + ev * s.tau_v[kp][i];
                        let rest: f64 = (3..ts.len())
                            .map(|j| value[j] * (ts[j].column)(s, kp, i))
                            .sum();
                        (tau - value[1] * v - value[2] * v * v.abs() - rest) / value[0]
                    };
                    // Heun (RK2): the damping time constants are far longer than a sample interval.
                    let a1 = accel(v_prev);
                    let a2 = accel(v_prev + dt * a1);
                    v_prev + 0.5 * dt * (a1 + a2)
                }
            };
            sim = Some(v);
            out.t_s.push(s.t_s[k]);
            out.measured.push(s.nu[k][i]);
            out.simulated.push(v);
        }
    }
    if out.t_s.len() < 10 {
        return None;
    }
    let mean = out.measured.iter().sum::<f64>() / out.measured.len() as f64;
    let err: f64 = out
        .measured
        .iter()
        .zip(&out.simulated)
        .map(|(m, s)| (m - s).powi(2))
        .sum::<f64>()
        .sqrt();
    let spread: f64 = out
        .measured
        .iter()
        .map(|m| (m - mean).powi(2))
        .sum::<f64>()
        .sqrt();
    out.fit_percent = if spread > 0.0 {
        100.0 * (1.0 - err / spread)
    } else {
        f64::NAN
    };
    Some(out)
}

// ------------------------------------------------------------------------------------------------------
// Entry point

/// Fits every DOF and assembles the identified vehicle (checked by the vehicle loader's rules).
pub fn identify(inp: &FitInputs<'_>) -> Result<Identified, IdentifyError> {
    if inp.bare.is_empty() {
        return Err(IdentifyError::Input {
            field: "--from".to_owned(),
            message: "no recording given".to_owned(),
        });
    }
    if !inp.loaded.is_empty() && inp.payload.is_none() {
        return Err(IdentifyError::Input {
            field: "--from-payload".to_owned(),
            message: "payload runs need --payload-kg and --payload-wet-weight-n".to_owned(),
        });
    }
    for &dof in &inp.dofs {
        for rec in inp.bare {
            rec.require(dof)?;
        }
        if dof.is_translation() {
            for rec in inp.loaded {
                rec.require(dof)?;
            }
        }
    }
    let mut series = Vec::new();
    for rec in inp.bare {
        prepare(rec, false, inp, &mut series)?;
    }
    for rec in inp.loaded {
        prepare(rec, true, inp, &mut series)?;
    }
    if series.is_empty() {
        return Err(IdentifyError::Input {
            field: "--from".to_owned(),
            message: "the recordings hold no stretch long enough to filter (engaged rows, no gaps)"
                .to_owned(),
        });
    }
    let eta = effectiveness(&series, inp)?;
    let mut dofs = Vec::new();
    for dof in Dof::ALL {
        dofs.push(fit_dof(&series, dof, inp, &eta)?);
    }
    let mass_kg = inp.mass_kg.unwrap_or(inp.prior.mass_kg);
    let vehicle = super::report::vehicle_params(inp.prior, &dofs, mass_kg)?;
    let geometry = with_effectiveness(inp.geometry, &eta);
    Ok(Identified {
        dofs,
        effectiveness: eta,
        vehicle,
        geometry,
        mass_kg,
    })
}

/// The thrusters with each group's effectiveness.
fn with_effectiveness(geometry: &ThrusterGeometry, eta: &[Parameter; 2]) -> ThrusterGeometry {
    let mut g = geometry.clone();
    for t in &mut g.thrusters {
        t.effectiveness = match Group::of_direction(t.direction.z) {
            Group::Horizontal => eta[0].value(),
            Group::Vertical => eta[1].value(),
        };
    }
    g
}

/// M's diagonal used: identified totals where fitted, else the prior's (for reports).
pub fn mass_diagonal(dofs: &[DofFit]) -> Matrix6<f64> {
    Matrix6::from_diagonal(&Vector6::from_fn(|i, _| {
        dofs.get(i)
            .and_then(|d| d.parameters.first())
            .map_or(f64::NAN, Parameter::value)
    }))
}
