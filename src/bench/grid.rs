//! The robustness grid: every named plant of `[grid]` in bench.toml × controller (`pid`, `mpc`) ×
//! scenario (station keeping in its 0.3 m/s current, the coupled step, the survey), then the worst
//! case per controller and metric over the grid, with the targets (`[targets]`) beside it.
//!
//! Worst cases, per controller:
//! - station keeping: PWM variation, reversals/s, RMS position, RMS yaw (targets), a limit cycle at any
//!   point (target: none);
//! - coupled step: PWM variation, 2 % settling time (a DOF that never settles counts as ∞), largest DOF
//!   overshoot (targets), a limit cycle (none), reversals/s (no target);
//! - survey: PWM variation, RMS position (no targets);
//! - any run that diverged (target: none);
//! - the MPC only, at each grid point against the PID there: IAE ratio MPC/PID on the coupled step and
//!   the survey (target ≤ 1 − `mpc_iae_reduction`), energy ratio (target ≤ `mpc_energy_ratio`).

use std::fmt::Write as _;

use super::metrics::Metrics;
use super::scenario::ScenarioName;
use super::{BenchInputs, ControllerName, PlantCase, Run};
use crate::config::bench::{GridPoint, Targets};

/// The scenarios of a grid run.
pub const SCENARIOS: [ScenarioName; 3] = [
    ScenarioName::StationKeeping,
    ScenarioName::CoupledStep,
    ScenarioName::Survey,
];
/// The controllers of a grid run.
pub const CONTROLLERS: [ControllerName; 2] = [ControllerName::Pid, ControllerName::Mpc];

/// The grid points named in `names` (point names or set names, in that order, each point once);
/// every point when `names` is empty. An unknown name is an error that lists the known ones.
pub fn select<'a>(inputs: &'a BenchInputs, names: &[String]) -> anyhow::Result<Vec<&'a GridPoint>> {
    let grid = &inputs.bench.grid;
    if names.is_empty() {
        return Ok(grid.points.iter().collect());
    }
    let mut out: Vec<&GridPoint> = Vec::new();
    let mut add = |p: &'a GridPoint| {
        if !out.iter().any(|q| q.name == p.name) {
            out.push(p);
        }
    };
    for name in names {
        if let Some(p) = grid.points.iter().find(|p| &p.name == name) {
            add(p);
        } else if let Some((_, members)) = grid.sets.iter().find(|(s, _)| s == name) {
            for m in members {
                if let Some(p) = grid.points.iter().find(|p| &p.name == m) {
                    add(p);
                }
            }
        } else {
            let known: Vec<&str> = grid
                .points
                .iter()
                .map(|p| p.name.as_str())
                .chain(grid.sets.iter().map(|(s, _)| s.as_str()))
                .collect();
            anyhow::bail!(
                "--grid-points: no grid point or set \"{name}\" (known: {})",
                known.join(", ")
            );
        }
    }
    Ok(out)
}

/// The plant cases of the selected points.
pub fn cases(inputs: &BenchInputs, names: &[String]) -> anyhow::Result<Vec<PlantCase>> {
    select(inputs, names)?
        .into_iter()
        .map(|p| PlantCase::grid(inputs, p))
        .collect()
}

/// The worst case of one metric for one controller.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Worst {
    pub controller: &'static str,
    pub scenario: &'static str,
    pub metric: &'static str,
    /// The worst value (∞: never settled; limit cycle and divergence: 1 = yes, 0 = no).
    #[serde(serialize_with = "finite_or_null")]
    pub value: f64,
    /// Where it happened (the first point with that value).
    pub grid_point: String,
    /// The target (value ≤ target passes); `None`: reported only.
    pub target: Option<f64>,
    pub pass: Option<bool>,
}

fn finite_or_null<S: serde::Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    if v.is_finite() {
        s.serialize_f64(*v)
    } else {
        s.serialize_none()
    }
}

type Extract = fn(&Metrics) -> f64;

fn flag(b: bool) -> f64 {
    if b {
        1.0
    } else {
        0.0
    }
}

/// (scenario, metric name, value (higher is worse), target).
fn per_run_metrics(t: &Targets) -> Vec<(ScenarioName, &'static str, Extract, Option<f64>)> {
    use ScenarioName::*;
    vec![
        (
            StationKeeping,
            "pwm_variation_us_s",
            |m| m.pwm_variation_us_s,
            Some(t.station_pwm_variation_us_s),
        ),
        (
            StationKeeping,
            "reversals_per_s",
            |m| m.reversals_per_s,
            Some(t.station_reversals_per_s),
        ),
        (
            StationKeeping,
            "rms_pos_m",
            |m| m.rms_pos_m,
            Some(t.station_rms_pos_m),
        ),
        (
            StationKeeping,
            "rms_yaw_deg",
            |m| m.rms_yaw_deg,
            Some(t.station_rms_yaw_deg),
        ),
        (
            StationKeeping,
            "limit_cycle",
            |m| flag(m.limit_cycle),
            Some(0.0),
        ),
        (
            CoupledStep,
            "pwm_variation_us_s",
            |m| m.pwm_variation_us_s,
            Some(t.step_pwm_variation_us_s),
        ),
        (
            CoupledStep,
            "settle_2pct_s",
            |m| m.settle_2pct_s.unwrap_or(f64::INFINITY),
            Some(t.step_settle_2pct_s),
        ),
        (
            CoupledStep,
            "overshoot_max_pct",
            |m| m.overshoot_max_pct.unwrap_or(f64::INFINITY),
            Some(t.step_overshoot_pct),
        ),
        (
            CoupledStep,
            "limit_cycle",
            |m| flag(m.limit_cycle),
            Some(0.0),
        ),
        (CoupledStep, "reversals_per_s", |m| m.reversals_per_s, None),
        (CoupledStep, "iae", |m| m.iae, None),
        (Survey, "pwm_variation_us_s", |m| m.pwm_variation_us_s, None),
        (Survey, "rms_pos_m", |m| m.rms_pos_m, None),
    ]
}

/// The worst case per controller and metric over `runs` (a grid run).
pub fn worst_cases(runs: &[Run], t: &Targets) -> Vec<Worst> {
    let mut out = Vec::new();
    for c in CONTROLLERS {
        for (scenario, metric, f, target) in per_run_metrics(t) {
            let values = runs
                .iter()
                .filter(|r| r.controller == c && r.scenario == scenario)
                .map(|r| (r.grid_point.clone().unwrap_or_default(), f(&r.metrics)));
            if let Some(w) = worst(c.as_str(), scenario.as_str(), metric, values, target) {
                out.push(w);
            }
        }
        let diverged = runs.iter().filter(|r| r.controller == c).map(|r| {
            (
                r.grid_point.clone().unwrap_or_default(),
                flag(r.metrics.diverged),
            )
        });
        if let Some(w) = worst(c.as_str(), "any", "diverged", diverged, Some(0.0)) {
            out.push(w);
        }
    }
    out.extend(mpc_against_pid(runs, t));
    out
}

/// The largest value (NaN counts as worst) and where it happened.
fn worst(
    controller: &'static str,
    scenario: &'static str,
    metric: &'static str,
    values: impl Iterator<Item = (String, f64)>,
    target: Option<f64>,
) -> Option<Worst> {
    let mut best: Option<(String, f64)> = None;
    for (point, v) in values {
        let v = if v.is_nan() { f64::INFINITY } else { v };
        if best.as_ref().map_or(true, |(_, w)| v > *w) {
            best = Some((point, v));
        }
    }
    best.map(|(grid_point, value)| Worst {
        controller,
        scenario,
        metric,
        value,
        grid_point,
        target,
        pass: target.map(|t| value <= t),
    })
}

/// MPC/PID ratios of IAE and energy at each point, coupled step and survey: the worst of each.
fn mpc_against_pid(runs: &[Run], t: &Targets) -> Vec<Worst> {
    let mut out = Vec::new();
    for scenario in [ScenarioName::CoupledStep, ScenarioName::Survey] {
        let pairs: Vec<(String, &Metrics, &Metrics)> = runs
            .iter()
            .filter(|r| r.controller == ControllerName::Mpc && r.scenario == scenario)
            .filter_map(|m| {
                runs.iter()
                    .find(|p| {
                        p.controller == ControllerName::Pid
                            && p.scenario == scenario
                            && p.grid_point == m.grid_point
                    })
                    .map(|p| {
                        (
                            m.grid_point.clone().unwrap_or_default(),
                            &m.metrics,
                            &p.metrics,
                        )
                    })
            })
            .collect();
        let ratio = |a: f64, b: f64| if b > 0.0 { a / b } else { f64::INFINITY };
        let iae = pairs
            .iter()
            .map(|(n, m, p)| (n.clone(), ratio(m.iae, p.iae)));
        out.extend(worst(
            "mpc",
            scenario.as_str(),
            "iae_ratio_to_pid",
            iae,
            Some(1.0 - t.mpc_iae_reduction),
        ));
        let energy = pairs
            .iter()
            .map(|(n, m, p)| (n.clone(), ratio(m.energy_j, p.energy_j)));
        out.extend(worst(
            "mpc",
            scenario.as_str(),
            "energy_ratio_to_pid",
            energy,
            Some(t.mpc_energy_ratio),
        ));
    }
    out
}

/// The worst cases as a table.
pub fn worst_table(worst: &[Worst]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<6} {:<16} {:<20} {:>10} {:>10} {:<5} grid point",
        "ctrl", "scenario", "metric", "worst", "target", ""
    );
    for w in worst {
        let value = if w.metric == "limit_cycle" || w.metric == "diverged" {
            (if w.value > 0.0 { "yes" } else { "no" }).to_owned()
        } else if w.value.is_finite() {
            format!("{:.3}", w.value)
        } else {
            "never".to_owned()
        };
        let target = match w.target {
            Some(_) if w.metric == "limit_cycle" || w.metric == "diverged" => "no".to_owned(),
            Some(t) => format!("≤ {t}"),
            None => "-".to_owned(),
        };
        let verdict = match w.pass {
            Some(true) => "PASS",
            Some(false) => "FAIL",
            None => "",
        };
        let _ = writeln!(
            s,
            "{:<6} {:<16} {:<20} {:>10} {:>10} {:<5} {}",
            w.controller, w.scenario, w.metric, value, target, verdict, w.grid_point
        );
    }
    s
}
