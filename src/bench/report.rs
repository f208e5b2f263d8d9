//! The bench's outputs: the metrics table, the JSON document and the linear analysis that shows why the
//! design note's Table 2 gains are too weak for this vehicle.

use std::fmt::Write as _;

use nalgebra::Vector6;

use super::grid::Worst;
use super::metrics::Metrics;
use super::Run;
use crate::control::gains::{closed_loop_poles, dof_plants, DOF_NAMES};
use crate::control::pid::{PidConfig, PresetName, Tuning};
use crate::model::Vehicle;

#[derive(serde::Serialize)]
struct JsonRun<'a> {
    #[serde(skip_serializing_if = "Option::is_none")]
    grid_point: Option<&'a str>,
    scenario: &'a str,
    controller: &'a str,
    #[serde(flatten)]
    metrics: &'a Metrics,
}

#[derive(serde::Serialize)]
struct JsonReport<'a> {
    runs: Vec<JsonRun<'a>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    worst: Option<&'a [Worst]>,
}

/// `{"runs":[{"scenario", "controller", metrics…}]}`; absent values (e.g. a PID's solve time) are null.
/// A grid run adds each run's `grid_point` and `"worst": [...]` (see [`super::grid`]).
pub fn json(runs: &[Run], worst: Option<&[Worst]>) -> anyhow::Result<String> {
    let report = JsonReport {
        worst,
        runs: runs
            .iter()
            .map(|r| JsonRun {
                grid_point: r.grid_point.as_deref(),
                scenario: r.scenario.as_str(),
                controller: r.controller.as_str(),
                metrics: &r.metrics,
            })
            .collect(),
    };
    Ok(serde_json::to_string_pretty(&report)?)
}

fn opt(v: Option<f64>, width: usize, prec: usize) -> String {
    match v {
        Some(x) => format!("{x:>width$.prec$}"),
        None => format!("{:>width$}", "-"),
    }
}

/// The metrics as a fixed-width table (a grid point column when the runs have one).
pub fn table(runs: &[Run]) -> String {
    let point_w = runs
        .iter()
        .filter_map(|r| r.grid_point.as_deref().map(str::len))
        .max()
        .map(|w| w.max(5) + 1);
    let mut s = String::new();
    let head = |s: &mut String, cols: [&str; 19]| {
        if let Some(w) = point_w {
            let _ = write!(
                s,
                "{:<w$}",
                if cols[0] == "scenario" { "point" } else { "" }
            );
        }
        let _ = writeln!(
            s,
            "{:<16} {:<16} {:>7} {:>7} {:>7} {:>7} {:>8} {:>6} {:>6} {:>6} {:>6} {:>7} {:>6} {:>4} {:>7} {:>6} {:>18} {:>4} {}",
            cols[0], cols[1], cols[2], cols[3], cols[4], cols[5], cols[6], cols[7], cols[8], cols[9],
            cols[10], cols[11], cols[12], cols[13], cols[14], cols[15], cols[16], cols[17], cols[18]
        );
    };
    head(
        &mut s,
        [
            "scenario",
            "controller",
            "rms_pos",
            "max_pos",
            "rms_yaw",
            "iae",
            "iae_yaw",
            "settle",
            "set2%",
            "ovs",
            "ovs_max",
            "pwm_var",
            "rev",
            "LC",
            "energy",
            "sat",
            "solve med/p99/max",
            "fb",
            "",
        ],
    );
    head(
        &mut s,
        [
            "", "", "m", "m", "deg", "m s", "deg s", "s", "s", "%", "%", "us/s", "1/s", "", "kJ",
            "s", "ms", "", "",
        ],
    );
    for r in runs {
        row(&mut s, r, point_w);
    }
    s
}

fn row(s: &mut String, r: &Run, point_w: Option<usize>) {
    let m = &r.metrics;
    let solve = match (m.solve_ms_median, m.solve_ms_p99, m.solve_ms_max) {
        (Some(a), Some(b), Some(c)) => format!("{a:.2}/{b:.2}/{c:.2}"),
        _ => "-".to_owned(),
    };
    if let Some(w) = point_w {
        let _ = write!(s, "{:<w$}", r.grid_point.as_deref().unwrap_or(""));
    }
    let lc = match (&m.limit_cycle_signal, m.limit_cycle_period_s) {
        (Some(sig), Some(p)) => format!("  limit cycle: {sig} {p:.1} s"),
        _ => String::new(),
    };
    let _ = writeln!(
        s,
        "{:<16} {:<16} {:>7.3} {:>7.3} {:>7.2} {:>7.2} {:>8.1} {} {} {} {} {:>7.1} {:>6.2} {:>4} {:>7.2} {:>6.2} {:>18} {:>4}{}{}",
        r.scenario.as_str(),
        r.controller.as_str(),
        m.rms_pos_m,
        m.max_pos_m,
        m.rms_yaw_deg,
        m.iae,
        m.iae_yaw_deg_s,
        opt(m.settle_s, 6, 1),
        opt(m.settle_2pct_s, 6, 1),
        opt(m.overshoot_pct, 6, 1),
        opt(m.overshoot_max_pct, 6, 1),
        m.pwm_variation_us_s,
        m.reversals_per_s,
        if m.limit_cycle { "yes" } else { "no" },
        m.energy_j / 1000.0,
        m.saturated_s,
        solve,
        m.fallbacks,
        if m.diverged { "  DIVERGED" } else { "" },
        lc
    );
}

/// Closed-loop poles of each linearised DOF of `vehicle` under both presets, the slowest time constant,
/// and the position error at which K_p alone balances a `current_m_s` current's drag (surge, sway) or the
/// net weight (heave): the numbers behind "Table 2 is too weak".
pub fn gain_analysis(pid: &PidConfig, vehicle: &Vehicle, current_m_s: f64) -> String {
    let mut s = String::new();
    let p = &vehicle.params;
    let _ = writeln!(
        s,
        "Linearised closed loop per DOF on '{}' (m ÿ + d ẏ + k y = τ; poles of m s³ + (d+K_d) s² + (k+K_p) s + K_i):",
        p.name
    );
    let _ = writeln!(
        s,
        "{:<6} {:<15} {:>8} {:>8} {:>8}  {:<40} {:>10} {:>12}",
        "dof", "preset", "K_p", "K_i", "K_d", "poles (1/s)", "slowest τ", "P-only error"
    );
    for preset in [PresetName::DesignNote, PresetName::PolePlacement] {
        let Ok(settings) = pid.settings(preset, vehicle) else {
            let _ = writeln!(
                s,
                "{:<6} {:<15} (gains not computable)",
                "-",
                preset.as_str()
            );
            continue;
        };
        let (speed, flow) = match pid.pole_placement.tuning {
            Tuning::PolePlacement(spec) => (spec.linearisation_speed, spec.munk_flow_speed_m_s),
            Tuning::Fixed(_) => (Vector6::zeros(), 0.0),
        };
        let plants = dof_plants(vehicle, &speed, flow, settings.restoring_feedforward);
        let g = &settings.gains;
        for i in 0..6 {
            let poles = closed_loop_poles(&plants[i], g.kp[i], g.ki[i], g.kd[i]);
            // Without integral action one root is the absent integrator at s = 0: drop it.
            let shown: Vec<_> = poles
                .iter()
                .filter(|z| g.ki[i] > 0.0 || z.norm() > 1e-12)
                .collect();
            let text = shown
                .iter()
                .map(|z| {
                    if z.im.abs() < 1e-9 {
                        format!("{:.4}", z.re)
                    } else {
                        format!("{:.3}{:+.3}i", z.re, z.im)
                    }
                })
                .collect::<Vec<_>>()
                .join(", ");
            let slowest = shown.iter().map(|z| -z.re).fold(f64::INFINITY, f64::min);
            let tau = if slowest > 0.0 {
                format!("{:.1} s", 1.0 / slowest)
            } else {
                "unstable".to_owned()
            };
            // The steady load K_p must carry before the integrator (if any) takes over.
            let load = match i {
                0 | 1 => (p.d_lin[i] + p.d_quad[i] * current_m_s) * current_m_s,
                2 if !settings.restoring_feedforward => (p.weight_n - p.buoyancy_n).abs(),
                _ => 0.0,
            };
            let offset = if load > 0.0 && g.kp[i] > 0.0 {
                format!("{:.2} m", load / g.kp[i])
            } else {
                "-".to_owned()
            };
            let _ = writeln!(
                s,
                "{:<6} {:<15} {:>8.3} {:>8.3} {:>8.3}  {:<40} {:>10} {:>12}",
                DOF_NAMES[i],
                preset.as_str(),
                g.kp[i],
                g.ki[i],
                g.kd[i],
                text,
                tau,
                offset
            );
        }
    }
    let _ = writeln!(
        s,
        "P-only error: surge/sway: drag of a {current_m_s} m/s current ÷ K_p; heave: |W − B| ÷ K_p (no feed-forward)."
    );
    s
}
