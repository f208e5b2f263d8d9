//! The end-of-run summary: per leg time, path error (RMS, max), error over the final hold, energy, PWM
//! variation and thrust reversals (`crate::bench::smoothness`, the bench's definitions, on the plant's
//! SERVO_OUTPUT_RAW as sampled with each LOCAL_POSITION_NED), MPC solve time p99 and failsafe events;
//! printed as a table and written as `summary.json` and `summary.txt`.

use super::mission::{Leg, LegStatus, Pose};
use super::record::{percentile, rms, Sample};
use crate::bench::smoothness::SmoothnessCounter;
use serde::Serialize;
use std::fmt::Write as _;

/// Who reported an event.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Source {
    Plant,
    Daemon,
    Demo,
}

/// How serious an event is. A failsafe (or a fault of the demo's own) makes the run fail.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Severity {
    Info,
    Warning,
    Failsafe,
}

/// Something that happened during the run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Event {
    /// Plant clock (s).
    pub t_s: f64,
    /// 1-based leg during which it happened (0: outside a leg).
    pub leg: usize,
    pub source: Source,
    pub severity: Severity,
    pub text: String,
}

/// How a leg ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LegResult {
    Reached,
    TimedOut,
    /// The run stopped during the leg (fault, Ctrl-C, --duration).
    Aborted,
    NotFlown,
}

impl LegResult {
    pub fn name(self) -> &'static str {
        match self {
            LegResult::Reached => "reached",
            LegResult::TimedOut => "timed out",
            LegResult::Aborted => "aborted",
            LegResult::NotFlown => "not flown",
        }
    }
}

/// One leg's figures, as in `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LegSummary {
    pub index: usize,
    pub name: String,
    /// Target north, east, down (m) and yaw (deg).
    pub target: [f64; 4],
    /// From the setpoint to the start of the hold that reached it (s); to the end of the leg
    /// otherwise.
    pub time_s: Option<f64>,
    /// Distance from the straight path between the waypoints: RMS and max over the leg (m).
    pub path_rms_m: Option<f64>,
    pub path_max_m: Option<f64>,
    /// Mean position error and largest heading error over the final hold (m, deg).
    pub hold_err_m: Option<f64>,
    pub hold_yaw_err_deg: Option<f64>,
    /// ∫ V·I dt over the leg (J).
    pub energy_j: f64,
    /// Σ|ΔPWM| / time / 8 over the leg (µs/s per thruster); `None` with fewer than two samples.
    pub pwm_variation_us_s: Option<f64>,
    /// Thrust sign reversals / time / 8 over the leg (per second per thruster).
    pub reversals_per_s: Option<f64>,
    /// p99 of the daemon's reported MPC solve times during the leg (ms); `None` without MPC solves.
    pub solve_p99_ms: Option<f64>,
    /// p99 of the daemon's reported control-step times (ms).
    pub loop_p99_ms: Option<f64>,
    pub failsafes: usize,
    pub result: LegResult,
}

/// A leg being flown (or flown): its accumulators.
#[derive(Debug, Clone)]
pub struct LegRecord {
    pub leg: Leg,
    pub index: usize,
    /// Plant time its setpoint went out (s); `None` if it never started.
    pub started_s: Option<f64>,
    pub ended_s: Option<f64>,
    /// Start of the hold that reached it.
    pub arrived_s: Option<f64>,
    pub status: Option<LegStatus>,
    pub aborted: bool,
    pub path_err_m: Vec<f64>,
    /// (t, position error, yaw error) for the hold window statistics.
    pub errors: Vec<(f64, f64, f64)>,
    pub energy_j: f64,
    /// PWM variation and reversals over the leg's samples, and the samples' time span.
    pub smooth: SmoothnessCounter,
    pub sample_span_s: Option<(f64, f64)>,
    pub solve_ms: Vec<f64>,
    pub loop_ms: Vec<f64>,
    pub failsafes: usize,
}

impl LegRecord {
    pub fn new(index: usize, leg: Leg) -> Self {
        LegRecord {
            leg,
            index,
            started_s: None,
            ended_s: None,
            arrived_s: None,
            status: None,
            aborted: false,
            path_err_m: Vec::new(),
            errors: Vec::new(),
            energy_j: 0.0,
            smooth: SmoothnessCounter::default(),
            sample_span_s: None,
            solve_ms: Vec::new(),
            loop_ms: Vec::new(),
            failsafes: 0,
        }
    }

    /// Records one sample taken during the leg.
    pub fn add_sample(&mut self, s: &Sample) {
        self.path_err_m.push(s.path_err_m);
        self.errors.push((s.t_s, s.pos_err_m, s.yaw_err_rad));
        self.smooth.push(&s.pwm_us);
        self.sample_span_s = Some(
            self.sample_span_s
                .map_or((s.t_s, s.t_s), |(a, _)| (a, s.t_s)),
        );
    }

    /// Time spanned by the leg's samples (s).
    pub fn sample_time_s(&self) -> f64 {
        self.sample_span_s.map_or(0.0, |(a, b)| b - a)
    }

    pub fn result(&self) -> LegResult {
        match self.status {
            Some(LegStatus::Reached { .. }) => LegResult::Reached,
            Some(LegStatus::TimedOut) => LegResult::TimedOut,
            _ if self.started_s.is_some() => LegResult::Aborted,
            _ => LegResult::NotFlown,
        }
    }

    pub fn summary(&self) -> LegSummary {
        let to: &Pose = &self.leg.to;
        let time_s = match (self.started_s, self.arrived_s, self.ended_s) {
            (Some(t0), Some(t1), _) => Some(t1 - t0),
            (Some(t0), None, Some(t1)) => Some(t1 - t0),
            _ => None,
        };
        let hold: Vec<&(f64, f64, f64)> = match (self.arrived_s, self.ended_s) {
            (Some(a), Some(e)) => self
                .errors
                .iter()
                .filter(|(t, _, _)| *t >= a && *t <= e)
                .collect(),
            _ => Vec::new(),
        };
        let hold_err_m =
            (!hold.is_empty()).then(|| hold.iter().map(|x| x.1).sum::<f64>() / hold.len() as f64);
        let hold_yaw_err_deg = hold
            .iter()
            .map(|x| x.2.to_degrees())
            .fold(None, |m: Option<f64>, v| Some(m.map_or(v, |m| m.max(v))));
        let path_max_m = self
            .path_err_m
            .iter()
            .copied()
            .filter(|v| v.is_finite())
            .fold(None, |m: Option<f64>, v| Some(m.map_or(v, |m| m.max(v))));
        // PID steps report a solve time of 0: only real solves count.
        let solves: Vec<f64> = self.solve_ms.iter().copied().filter(|v| *v > 0.0).collect();
        let span_s = self.sample_time_s();
        let smooth = (span_s > 0.0).then(|| self.smooth.result(span_s));
        LegSummary {
            index: self.index,
            name: self.leg.name.clone(),
            target: [to.north_m, to.east_m, to.down_m, to.yaw_rad.to_degrees()],
            time_s,
            path_rms_m: rms(self.path_err_m.iter().copied()),
            path_max_m,
            hold_err_m,
            hold_yaw_err_deg,
            energy_j: self.energy_j,
            pwm_variation_us_s: smooth.map(|m| m.pwm_variation_us_s),
            reversals_per_s: smooth.map(|m| m.reversals_per_s),
            solve_p99_ms: percentile(&solves, 0.99),
            loop_p99_ms: percentile(&self.loop_ms, 0.99),
            failsafes: self.failsafes,
            result: self.result(),
        }
    }
}

/// The plant's outputs and parameters after the daemon was stopped.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FinalCheck {
    /// SERVO_OUTPUT_RAW outputs 1..8 after the daemon exited.
    pub servo_pwm_us: Option<[u16; 8]>,
    /// Every output at the neutral pulse.
    pub neutral: bool,
    /// SERVO1..8_FUNCTION before the daemon started and after it stopped.
    pub functions_before: Vec<f32>,
    pub functions_after: Vec<f32>,
    pub restored: bool,
    /// How the daemon ended: "exit 0 after SIGTERM", "killed after …".
    pub daemon_exit: String,
}

/// The whole run, as in `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Every waypoint reached, no failsafe, no fault, and the plant left neutral with its parameters.
    pub ok: bool,
    pub mission: String,
    pub controller: String,
    pub plant_vehicle: String,
    /// Water current (north, east, m/s).
    pub current_m_s: [f64; 2],
    pub reached: usize,
    pub waypoints: usize,
    /// The hold that counts as reached (s).
    pub hold_s: f64,
    pub legs: Vec<LegSummary>,
    /// Plant time from the first setpoint to the end of the last leg (s).
    pub mission_s: Option<f64>,
    /// ∫ V·I dt over the legs (J) and the battery's own counter over the same span (J, 100 J steps).
    pub energy_j: f64,
    pub battery_energy_j: Option<f64>,
    /// Over every leg's samples: Σ|ΔPWM| / time / 8 (µs/s per thruster) and reversals / time / 8 (/s).
    pub pwm_variation_us_s: Option<f64>,
    pub reversals_per_s: Option<f64>,
    pub solve_p99_ms: Option<f64>,
    pub loop_p99_ms: Option<f64>,
    pub events: Vec<Event>,
    /// Why the run failed (empty when ok).
    pub faults: Vec<String>,
    pub final_check: Option<FinalCheck>,
    /// `--mission soak`: memory, timing drift and telemetry rotation.
    pub soak: Option<super::soak::SoakReport>,
    pub out_dir: String,
}

fn opt(v: Option<f64>, decimals: usize) -> String {
    v.map_or_else(|| "-".to_owned(), |v| format!("{v:.decimals$}"))
}

/// `v` rounded to `decimals`, without a "-0.00".
fn tidy(v: f64, decimals: i32) -> f64 {
    let k = 10f64.powi(decimals);
    (v * k).round() / k + 0.0
}

/// A heading in whole degrees in (−180, 180].
fn tidy_deg(v: f64) -> f64 {
    let d = tidy(v, 0);
    if d <= -180.0 {
        d + 360.0
    } else {
        d
    }
}

fn opt_ms(v: Option<f64>) -> String {
    v.map_or_else(|| "-".to_owned(), |v| format!("{v:.2} ms"))
}

impl Summary {
    /// The table and the lines after it, as printed at the end of a run.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "rovctl demo: mission {}, controller {}, plant {}, current ({:.2}, {:.2}) m/s N, E",
            self.mission,
            self.controller,
            self.plant_vehicle,
            self.current_m_s[0],
            self.current_m_s[1]
        );
        let _ = writeln!(
            s,
            "{:>2}  {:<8} {:>6} {:>6} {:>5} {:>5}  {:>6}  {:>6} {:>6}  {:>6} {:>6}  {:>8}  {:>7} {:>5}  {:>9}  {:>3}  result",
            "#", "leg", "N m", "E m", "D m", "yaw°", "time s", "RMS m", "max m", "hold m", "yaw°",
            "energy J", "pwm µs/s", "rev/s", "solve p99", "fs"
        );
        for l in &self.legs {
            let _ = writeln!(
                s,
                "{:>2}  {:<8} {:>6.2} {:>6.2} {:>5.2} {:>5.0}  {:>6}  {:>6} {:>6}  {:>6} {:>6}  {:>8.0}  {:>7} {:>5}  {:>9}  {:>3}  {}",
                l.index,
                l.name,
                tidy(l.target[0], 2),
                tidy(l.target[1], 2),
                tidy(l.target[2], 2),
                tidy_deg(l.target[3]),
                opt(l.time_s, 1),
                opt(l.path_rms_m, 3),
                opt(l.path_max_m, 3),
                opt(l.hold_err_m, 3),
                opt(l.hold_yaw_err_deg, 1),
                l.energy_j,
                opt(l.pwm_variation_us_s, 1),
                opt(l.reversals_per_s, 2),
                opt_ms(l.solve_p99_ms),
                l.failsafes,
                l.result.name()
            );
        }
        let _ = writeln!(
            s,
            "    {:<30}  {:>6}  {:>36}  {:>8.0}  {:>7} {:>5}  {:>9}  {:>3}",
            format!("total: {} of {} reached", self.reached, self.waypoints),
            opt(self.mission_s, 1),
            "",
            self.energy_j,
            opt(self.pwm_variation_us_s, 1),
            opt(self.reversals_per_s, 2),
            opt(self.solve_p99_ms, 2)
                + if self.solve_p99_ms.is_some() {
                    " ms"
                } else {
                    ""
                },
            self.legs.iter().map(|l| l.failsafes).sum::<usize>(),
        );
        let _ = writeln!(
            s,
            "time: setpoint to arrival (start of the {:.0} s hold); RMS/max: distance from the straight path; \
             hold: mean error over the final hold; fs: failsafe events",
            self.hold_s
        );
        let _ = writeln!(
            s,
            "pwm: Σ|ΔPWM| / time / 8 (µs/s per thruster); rev: thrust sign reversals (±25 µs band about 1500) \
             per second per thruster; both from SERVO_OUTPUT_RAW"
        );
        let _ = writeln!(
            s,
            "energy: {:.0} J = ∫ V·I dt of SYS_STATUS; the battery's own counter: {}",
            self.energy_j,
            self.battery_energy_j.map_or_else(
                || "not reported".to_owned(),
                |e| format!("{e:.0} J (100 J steps)")
            )
        );
        let _ = writeln!(
            s,
            "daemon loop step p99: {}",
            opt(self.loop_p99_ms, 2)
                + if self.loop_p99_ms.is_some() {
                    " ms"
                } else {
                    ""
                }
        );
        if let Some(f) = &self.final_check {
            let pwm = f.servo_pwm_us.map_or_else(
                || "no SERVO_OUTPUT_RAW".to_owned(),
                |p| p.iter().map(u16::to_string).collect::<Vec<_>>().join(" "),
            );
            let funcs = |v: &[f32]| {
                v.iter()
                    .map(|x| format!("{x:.0}"))
                    .collect::<Vec<_>>()
                    .join(" ")
            };
            let _ = writeln!(
                s,
                "after the daemon stopped ({}): SERVO_OUTPUT_RAW 1..8 = {pwm} ({}); SERVO1..8_FUNCTION = {} ({})",
                f.daemon_exit,
                if f.neutral { "neutral" } else { "NOT neutral" },
                funcs(&f.functions_after),
                if f.restored {
                    "restored".to_owned()
                } else {
                    format!("NOT restored: before {}", funcs(&f.functions_before))
                }
            );
        }
        let notable: Vec<&Event> = self
            .events
            .iter()
            .filter(|e| e.severity != Severity::Info)
            .collect();
        if !notable.is_empty() {
            let _ = writeln!(s, "events:");
            for e in notable {
                let _ = writeln!(
                    s,
                    "  {:>7.1} s  leg {:>2}  {:?} {:?}: {}",
                    e.t_s, e.leg, e.source, e.severity, e.text
                );
            }
        }
        if let Some(k) = &self.soak {
            s.push_str(&k.table());
        }
        if self.ok && self.soak.is_some() {
            let _ = writeln!(
                s,
                "result: OK, soak: the daemon's memory, timing and telemetry stayed bounded, no fault \
                 ({} of {} legs reached; a soak goes on past a timed-out leg)",
                self.reached, self.waypoints
            );
        } else if self.ok {
            let _ = writeln!(
                s,
                "result: OK, every waypoint reached within tolerance, no fault"
            );
        } else {
            let _ = writeln!(s, "result: FAILED");
            for f in &self.faults {
                let _ = writeln!(s, "  - {f}");
            }
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn leg() -> Leg {
        Leg {
            name: "side 1".into(),
            from: Pose::ORIGIN,
            to: Pose {
                north_m: 4.0,
                east_m: 0.0,
                down_m: 2.0,
                yaw_rad: 0.0,
            },
            timeout_s: 60.0,
        }
    }

    #[test]
    fn leg_summary_splits_travel_and_hold() {
        let mut r = LegRecord::new(2, leg());
        r.started_s = Some(10.0);
        for k in 0..=40 {
            let t = 10.0 + 0.5 * k as f64;
            // Path error 0.1 throughout; position error 0.05 from t = 28 on, 1 before.
            r.path_err_m.push(0.1);
            let e = if t >= 28.0 { 0.05 } else { 1.0 };
            r.errors.push((t, e, 0.01));
        }
        r.arrived_s = Some(28.0);
        r.ended_s = Some(30.0);
        r.status = Some(LegStatus::Reached { at_s: 30.0 });
        r.solve_ms = vec![0.0, 2.0, 3.0];
        let s = r.summary();
        assert_eq!(s.result, LegResult::Reached);
        assert_eq!(s.time_s, Some(18.0));
        assert!((s.path_rms_m.unwrap() - 0.1).abs() < 1e-12);
        assert!((s.hold_err_m.unwrap() - 0.05).abs() < 1e-12);
        assert!((s.hold_yaw_err_deg.unwrap() - 0.01f64.to_degrees()).abs() < 1e-12);
        // The PID's zero solve times are not solves.
        assert_eq!(s.solve_p99_ms, Some(3.0));
        assert_eq!(s.target, [4.0, 0.0, 2.0, 0.0]);
    }

    #[test]
    fn table_numbers_have_no_negative_zero_and_headings_end_at_180() {
        assert_eq!(format!("{:.2}", tidy(-0.001, 2)), "0.00");
        assert_eq!(format!("{:.0}", tidy_deg(-179.9)), "180");
        assert_eq!(format!("{:.0}", tidy_deg(-0.3)), "0");
        assert_eq!(format!("{:.0}", tidy_deg(-90.2)), "-90");
    }

    #[test]
    fn unflown_and_aborted_legs() {
        let r = LegRecord::new(1, leg());
        assert_eq!(r.result(), LegResult::NotFlown);
        let mut r = LegRecord::new(1, leg());
        r.started_s = Some(1.0);
        assert_eq!(r.result(), LegResult::Aborted);
        assert_eq!(r.summary().time_s, None);
    }
}
