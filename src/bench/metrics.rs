//! Metrics of one closed-loop run, computed from its trace.
//!
//! - Tracking errors are against the reference at the same instant, from the true plant state (not the
//!   noisy one the controller saw): e_p = ‖p − p_ref‖, e_ψ = wrap(ψ − ψ_ref).
//! - `iae` = ∫ e_p dt (m s); `iae_yaw_deg_s` = ∫ |e_ψ| dt (deg s).
//! - `settle_s`: the time after which the vehicle stays within `settle_position_m` of the plan's final goal
//!   and `settle_yaw_deg` of its yaw (`None` if it is outside at the end).
//! - `overshoot_pct` (step scenarios only): how far the vehicle went past the goal along the move, as a
//!   percentage of the move, translation and yaw each, the larger reported.
//! - Step scenarios, per DOF that moves (x, y, z, yaw; `step_dofs`): `overshoot_pct` = the largest
//!   excursion past the goal in the direction of the step, in % of the step (0 if it never passes);
//!   `settle_2pct_s` = the time after which the DOF stays within 2 % of its step size of the goal
//!   (`None` if outside at the end). Combined: `overshoot_max_pct` = the largest of the DOFs',
//!   `settle_2pct_s` = the latest of the DOFs' (`None` if any does not settle). Times from the start
//!   of the run, when the step is commanded.
//! - `pwm_variation_us_s`, `reversals_per_s`: see [`super::smoothness`] (the PWMs sent each cycle).
//! - `limit_cycle`: [`super::limit_cycle`] over the last half of the run on each position error
//!   component, the yaw error and each thruster's commanded force; `limit_cycle_signal` names the first
//!   signal found (e.g. `yaw`, `z`, `f3`) and `limit_cycle_period_s` its period.
//! - `energy_j`: electrical energy drawn by the eight thrusters, ∫ Σ V·I(PWM_i) dt with I from the T200
//!   current column at the bench's battery voltage (the T200 power column is that same V·I).
//! - `saturated_s`: time during which at least one commanded thruster force sat at its limit.

use nalgebra::{Vector3, Vector6};

use super::limit_cycle::{detect, LimitCycleSettings, Oscillation};
use super::smoothness::smoothness;
use crate::actuation::{Vector8, N_THRUSTERS};
use crate::control::Setpoint;
use crate::model::wrap_pi;

/// One sample per control cycle.
#[derive(Debug, Clone, Default)]
pub struct Trace {
    pub t_s: Vec<f64>,
    /// True plant pose.
    pub eta: Vec<Vector6<f64>>,
    /// Reference pose.
    pub eta_ref: Vec<Vector6<f64>>,
    /// Commanded thruster forces (N).
    pub forces_n: Vec<Vector8>,
    /// Pulses sent to the thrusters (µs).
    pub pwm_us: Vec<[u16; N_THRUSTERS]>,
    /// Electrical power of the thrusters (W).
    pub power_w: Vec<f64>,
    pub saturated: Vec<bool>,
    /// MPC solve times (ms), one per MPC cycle.
    pub solve_ms: Vec<f64>,
    pub fallbacks: usize,
    /// The plant state went non-finite; the run stopped there.
    pub diverged: bool,
}

impl Trace {
    /// The first `n` samples (all of them when there are fewer).
    pub fn head(&self, n: usize) -> Trace {
        fn first<T: Clone>(v: &[T], n: usize) -> Vec<T> {
            v[..n.min(v.len())].to_vec()
        }
        Trace {
            t_s: first(&self.t_s, n),
            eta: first(&self.eta, n),
            eta_ref: first(&self.eta_ref, n),
            forces_n: first(&self.forces_n, n),
            pwm_us: first(&self.pwm_us, n),
            power_w: first(&self.power_w, n),
            saturated: first(&self.saturated, n),
            solve_ms: first(&self.solve_ms, n),
            fallbacks: self.fallbacks,
            diverged: self.diverged,
        }
    }

    pub fn with_capacity(n: usize) -> Self {
        Self {
            t_s: Vec::with_capacity(n),
            eta: Vec::with_capacity(n),
            eta_ref: Vec::with_capacity(n),
            forces_n: Vec::with_capacity(n),
            pwm_us: Vec::with_capacity(n),
            power_w: Vec::with_capacity(n),
            saturated: Vec::with_capacity(n),
            solve_ms: Vec::with_capacity(n),
            fallbacks: 0,
            diverged: false,
        }
    }

    /// ‖p − p_ref‖ at sample k (m).
    pub fn position_error_m(&self, k: usize) -> f64 {
        (self.eta[k].fixed_rows::<3>(0) - self.eta_ref[k].fixed_rows::<3>(0)).norm()
    }

    /// wrap(ψ − ψ_ref) at sample k (rad).
    pub fn yaw_error_rad(&self, k: usize) -> f64 {
        wrap_pi(self.eta[k][5] - self.eta_ref[k][5])
    }
}

/// The numbers reported per scenario × controller (field names as in `--json`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Metrics {
    pub rms_pos_m: f64,
    pub max_pos_m: f64,
    pub rms_yaw_deg: f64,
    pub iae: f64,
    pub iae_yaw_deg_s: f64,
    pub settle_s: Option<f64>,
    pub overshoot_pct: Option<f64>,
    /// Step scenarios: the latest 2 % settling time over the DOFs that move (s).
    pub settle_2pct_s: Option<f64>,
    /// Step scenarios: the largest overshoot over the DOFs that move (%).
    pub overshoot_max_pct: Option<f64>,
    /// Step scenarios: each moving DOF's figures.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub step_dofs: Option<Vec<DofStep>>,
    pub pwm_variation_us_s: f64,
    pub reversals_per_s: f64,
    pub limit_cycle: bool,
    pub limit_cycle_signal: Option<String>,
    pub limit_cycle_period_s: Option<f64>,
    pub energy_j: f64,
    pub saturated_s: f64,
    pub solve_ms_median: Option<f64>,
    pub solve_ms_p99: Option<f64>,
    pub solve_ms_max: Option<f64>,
    pub fallbacks: usize,
    pub diverged: bool,
}

/// Thresholds for [`metrics`].
#[derive(Debug, Clone, Copy)]
pub struct MetricInputs {
    pub dt_s: f64,
    pub start: Setpoint,
    pub goal: Setpoint,
    pub is_step: bool,
    pub settle_position_m: f64,
    pub settle_yaw_rad: f64,
    pub limit_cycle: LimitCycleInputs,
    /// Samples every figure but the limit-cycle flag is computed over (the first ones; the rest is a
    /// hold for the detector, which looks at the last half of the whole trace).
    pub judged_samples: usize,
}

/// The limit-cycle detector's settings and each signal's noise floor (amplitude).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LimitCycleInputs {
    pub settings: LimitCycleSettings,
    pub floor_position_m: f64,
    pub floor_yaw_rad: f64,
    pub floor_force_n: f64,
}

/// One DOF of a step.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DofStep {
    /// "x", "y", "z" or "yaw".
    pub dof: &'static str,
    /// Goal − start (m, or deg for yaw).
    pub step: f64,
    pub overshoot_pct: f64,
    pub settle_2pct_s: Option<f64>,
}

/// Computes the metrics of `trace` (see the module doc).
pub fn metrics(full: &Trace, m: &MetricInputs) -> Metrics {
    let judged = full.head(m.judged_samples);
    let trace = &judged;
    let n = trace.t_s.len();
    let dt = m.dt_s;
    let (mut sum_p2, mut max_p, mut sum_y2, mut iae) = (0.0, 0.0_f64, 0.0, 0.0);
    let mut iae_yaw = 0.0;
    for k in 0..n {
        let ep = trace.position_error_m(k);
        let ey = trace.yaw_error_rad(k);
        sum_p2 += ep * ep;
        sum_y2 += ey * ey;
        max_p = max_p.max(ep);
        iae += ep * dt;
        iae_yaw += ey.abs() * dt;
    }
    let count = n.max(1) as f64;
    let goal_p = Vector3::new(m.goal.x_m, m.goal.y_m, m.goal.z_m);
    let in_band = |k: usize| {
        let p = trace.eta[k].fixed_rows::<3>(0).into_owned();
        (p - goal_p).norm() <= m.settle_position_m
            && wrap_pi(trace.eta[k][5] - m.goal.yaw_rad).abs() <= m.settle_yaw_rad
    };
    let settle_s = if n > 0 && !trace.diverged && in_band(n - 1) {
        let last_out = (0..n).rev().find(|&k| !in_band(k));
        Some(last_out.map_or(0.0, |k| trace.t_s[k] + dt))
    } else {
        None
    };
    let overshoot_pct = (m.is_step && n > 0).then(|| overshoot_pct(trace, &m.start, &m.goal));
    let energy_j = trace.power_w.iter().sum::<f64>() * dt;
    let saturated_s = trace.saturated.iter().filter(|s| **s).count() as f64 * dt;
    let (median, p99, max) = percentiles(&trace.solve_ms);
    let step_dofs = (m.is_step && n > 0).then(|| step_dofs(trace, m));
    let smooth = smoothness(&trace.t_s, &trace.pwm_us);
    let cycle = limit_cycle(full, m);
    Metrics {
        rms_pos_m: (sum_p2 / count).sqrt(),
        max_pos_m: max_p,
        rms_yaw_deg: (sum_y2 / count).sqrt().to_degrees(),
        iae,
        iae_yaw_deg_s: iae_yaw.to_degrees(),
        settle_s,
        overshoot_pct,
        settle_2pct_s: step_dofs
            .as_ref()
            .and_then(|d| combined_settle(d, trace.diverged)),
        overshoot_max_pct: step_dofs
            .as_ref()
            .map(|d| d.iter().map(|s| s.overshoot_pct).fold(0.0, f64::max)),
        step_dofs,
        pwm_variation_us_s: smooth.pwm_variation_us_s,
        reversals_per_s: smooth.reversals_per_s,
        limit_cycle: cycle.is_some(),
        limit_cycle_signal: cycle.as_ref().map(|(name, _)| name.clone()),
        limit_cycle_period_s: cycle.map(|(_, o)| o.period_s),
        energy_j,
        saturated_s,
        solve_ms_median: median,
        solve_ms_p99: p99,
        solve_ms_max: max,
        fallbacks: trace.fallbacks,
        diverged: trace.diverged,
    }
}

/// The latest settling time over the DOFs; `None` if one does not settle (or the run diverged).
fn combined_settle(dofs: &[DofStep], diverged: bool) -> Option<f64> {
    if diverged {
        return None;
    }
    dofs.iter()
        .try_fold(0.0_f64, |acc, d| d.settle_2pct_s.map(|s| acc.max(s)))
}

/// Overshoot and 2 % settling of each DOF that the step moves.
fn step_dofs(trace: &Trace, m: &MetricInputs) -> Vec<DofStep> {
    let dofs: [(&'static str, usize, f64, f64); 4] = [
        ("x", 0, m.start.x_m, m.goal.x_m),
        ("y", 1, m.start.y_m, m.goal.y_m),
        ("z", 2, m.start.z_m, m.goal.z_m),
        ("yaw", 5, m.start.yaw_rad, m.goal.yaw_rad),
    ];
    let mut out = Vec::with_capacity(4);
    for (name, i, a, b) in dofs {
        let is_yaw = i == 5;
        let step = if is_yaw { wrap_pi(b - a) } else { b - a };
        if step.abs() < 1e-6 {
            continue;
        }
        // Signed distance past the goal, in the step's direction (yaw on the circle).
        let past = |k: usize| {
            let d = trace.eta[k][i] - b;
            (if is_yaw { wrap_pi(d) } else { d }) * step.signum()
        };
        let n = trace.eta.len();
        let over = (0..n).map(past).fold(0.0_f64, f64::max) / step.abs() * 100.0;
        let band = 0.02 * step.abs();
        let inside = |k: usize| past(k).abs() <= band;
        // The time of the first sample of the last run inside the band (k + 1 exists: the last sample
        // is inside). Read off the trace's own clock, k Δt, not t_k + Δt: that sum carries the
        // float error of two roundings (240 × 0.05 is 12.0, 239 × 0.05 + 0.05 is 12.000000000000002).
        let settle = (n > 0 && inside(n - 1)).then(|| {
            (0..n)
                .rev()
                .find(|&k| !inside(k))
                .map_or(0.0, |k| trace.t_s[k + 1])
        });
        out.push(DofStep {
            dof: name,
            step: if is_yaw { step.to_degrees() } else { step },
            overshoot_pct: over,
            settle_2pct_s: settle,
        });
    }
    out
}

/// The first oscillating signal over the last half of the run: (name, oscillation).
fn limit_cycle(trace: &Trace, m: &MetricInputs) -> Option<(String, Oscillation)> {
    let n = trace.t_s.len();
    if n < 8 || trace.diverged {
        return None;
    }
    let half = n / 2;
    let lc = &m.limit_cycle;
    let test = |x: Vec<f64>, floor: f64| detect(&x, m.dt_s, floor, &lc.settings);
    for (name, i) in [("x", 0), ("y", 1), ("z", 2)] {
        let e: Vec<f64> = (half..n)
            .map(|k| trace.eta[k][i] - trace.eta_ref[k][i])
            .collect();
        if let Some(o) = test(e, lc.floor_position_m) {
            return Some((name.to_owned(), o));
        }
    }
    let yaw: Vec<f64> = (half..n).map(|k| trace.yaw_error_rad(k)).collect();
    if let Some(o) = test(yaw, lc.floor_yaw_rad) {
        return Some(("yaw".to_owned(), o));
    }
    for j in 0..N_THRUSTERS {
        let f: Vec<f64> = trace.forces_n[half.min(trace.forces_n.len())..]
            .iter()
            .map(|f| f[j])
            .collect();
        if let Some(o) = test(f, lc.floor_force_n) {
            return Some((format!("f{}", j + 1), o));
        }
    }
    None
}

/// Largest excursion past the goal along the move, translation and yaw, in % of the move.
fn overshoot_pct(trace: &Trace, start: &Setpoint, goal: &Setpoint) -> f64 {
    let p0 = Vector3::new(start.x_m, start.y_m, start.z_m);
    let delta = Vector3::new(goal.x_m, goal.y_m, goal.z_m) - p0;
    let length = delta.norm();
    let turn = wrap_pi(goal.yaw_rad - start.yaw_rad);
    let mut worst: f64 = 0.0;
    if length > 1e-6 {
        let d = delta / length;
        for eta in &trace.eta {
            let along = (eta.fixed_rows::<3>(0) - p0).dot(&d);
            worst = worst.max((along - length) / length * 100.0);
        }
    }
    if turn.abs() > 1e-6 {
        for eta in &trace.eta {
            // Progress of the turn, on the circle, measured from the goal so ±π is never an issue.
            let past = wrap_pi(eta[5] - goal.yaw_rad) * turn.signum();
            worst = worst.max(past / turn.abs() * 100.0);
        }
    }
    worst
}

/// (median, p99, max) of `values` (ms); `None` when empty.
pub fn percentiles(values: &[f64]) -> (Option<f64>, Option<f64>, Option<f64>) {
    if values.is_empty() {
        return (None, None, None);
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((q * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)];
    (Some(at(0.5)), Some(at(0.99)), v.last().copied())
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMIT_CYCLE: LimitCycleInputs = LimitCycleInputs {
        settings: LimitCycleSettings {
            min_correlation: 0.5,
            min_lag_s: 0.3,
            max_lag_s: 10.0,
        },
        floor_position_m: 0.005,
        floor_yaw_rad: 0.003,
        floor_force_n: 0.5,
    };

    fn sp(x: f64, yaw: f64) -> Setpoint {
        Setpoint {
            x_m: x,
            y_m: 0.0,
            z_m: 0.0,
            yaw_rad: yaw,
        }
    }

    #[test]
    fn overshoot_and_settling_of_a_known_trace() {
        // x goes 0 → 1.2 → 1.0: 20 % overshoot, back in the 0.1 m band from t = 3 s.
        let xs = [0.0, 0.5, 1.2, 1.05, 1.0, 1.0];
        let mut t = Trace::with_capacity(xs.len());
        for (k, x) in xs.iter().enumerate() {
            t.t_s.push(k as f64);
            t.eta.push(Vector6::new(*x, 0.0, 0.0, 0.0, 0.0, 0.0));
            t.eta_ref.push(Vector6::new(1.0, 0.0, 0.0, 0.0, 0.0, 0.0));
            t.power_w.push(10.0);
            t.saturated.push(k < 2);
        }
        let m = metrics(
            &t,
            &MetricInputs {
                dt_s: 1.0,
                start: sp(0.0, 0.0),
                goal: sp(1.0, 0.0),
                is_step: true,
                settle_position_m: 0.1,
                settle_yaw_rad: 0.1,
                limit_cycle: LIMIT_CYCLE,
                judged_samples: usize::MAX,
            },
        );
        assert!((m.overshoot_pct.unwrap() - 20.0).abs() < 1e-9);
        assert_eq!(m.settle_s, Some(3.0));
        assert_eq!(m.max_pos_m, 1.0);
        assert_eq!(m.energy_j, 60.0);
        assert_eq!(m.saturated_s, 2.0);
        // IAE: 1 + 0.5 + 0.2 + 0.05 = 1.75 m s.
        assert!((m.iae - 1.75).abs() < 1e-12);
    }

    /// A run judged over its first 40 s and held 40 s more: the figures come from the first part only
    /// (a constant 0.1 m error there: RMS 0.1 m, IAE 4 m s), the limit-cycle flag from the last half of
    /// the whole run, where x swings ±2 cm with a 4 s period.
    #[test]
    fn a_hold_feeds_the_limit_cycle_detector_only() {
        let dt = 0.05;
        let mut t = Trace::default();
        for k in 0..1600 {
            let time = k as f64 * dt;
            let x = if k < 800 {
                0.9
            } else {
                1.0 + 0.02 * (2.0 * std::f64::consts::PI * time / 4.0).sin()
            };
            t.t_s.push(time);
            t.eta.push(Vector6::new(x, 0.0, 0.0, 0.0, 0.0, 0.0));
            t.eta_ref.push(Vector6::new(1.0, 0.0, 0.0, 0.0, 0.0, 0.0));
            t.power_w.push(0.0);
            t.saturated.push(false);
        }
        let inputs = |judged_samples| MetricInputs {
            dt_s: dt,
            start: sp(1.0, 0.0),
            goal: sp(1.0, 0.0),
            is_step: false,
            settle_position_m: 0.05,
            settle_yaw_rad: 0.1,
            limit_cycle: LIMIT_CYCLE,
            judged_samples,
        };
        let m = metrics(&t, &inputs(800));
        assert!((m.rms_pos_m - 0.1).abs() < 1e-9, "{}", m.rms_pos_m);
        assert!((m.iae - 4.0).abs() < 1e-9, "{}", m.iae);
        assert!(m.limit_cycle, "the hold's 4 s swing");
        assert!((m.limit_cycle_period_s.unwrap() - 4.0).abs() < 0.2);
        let whole = metrics(&t, &inputs(usize::MAX));
        assert!(whole.rms_pos_m < 0.08, "{}", whole.rms_pos_m);
    }

    #[test]
    fn yaw_overshoot_across_pi() {
        // Turn from 170° to −170° (20° the short way), reaching −165°: 5° past = 25 %.
        let mut t = Trace::default();
        for yaw_deg in [170.0_f64, 180.0, -165.0, -170.0] {
            t.t_s.push(0.0);
            t.eta
                .push(Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, yaw_deg.to_radians()));
        }
        let pct = overshoot_pct(
            &t,
            &sp(0.0, 170f64.to_radians()),
            &sp(0.0, -170f64.to_radians()),
        );
        assert!((pct - 25.0).abs() < 1e-9, "{pct}");
    }
}
