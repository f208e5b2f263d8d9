//! What the demo records: one [`Sample`] per plant position report (with the latest of every other
//! stream), the per-leg accumulators behind the summary, and `samples.csv`.
//!
//! Energy is ∫ V·I dt over the plant's battery telemetry (SYS_STATUS voltage and current), by the
//! trapezoidal rule on the plant's clock; the battery's own counter (BATTERY_STATUS.energy_consumed,
//! 100 J steps) is kept beside it as an independent check.

use super::mission::{path_error_m, Leg, Pose};
use std::io::Write;
use std::path::Path;

/// One row of `samples.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Plant clock (s since its boot).
    pub t_s: f64,
    /// 1-based leg being flown; 0 before the first setpoint and after the last leg.
    pub leg: usize,
    pub target: Option<Pose>,
    pub pose: Pose,
    pub roll_rad: f64,
    pub pitch_rad: f64,
    /// ‖p − p_target‖ (m), NaN without a target.
    pub pos_err_m: f64,
    /// |wrap(ψ − ψ_target)| (rad), NaN without a target.
    pub yaw_err_rad: f64,
    /// Distance from the leg's straight path (m), NaN outside a leg.
    pub path_err_m: f64,
    pub voltage_v: f64,
    pub current_a: f64,
    /// SERVO_OUTPUT_RAW outputs 1..8 (µs; 0 = no pulse or not seen yet).
    pub pwm_us: [u16; 8],
    pub armed: bool,
    pub daemon_state: &'static str,
    /// The daemon's latest NAMED_VALUE_FLOATs (NaN until seen).
    pub loop_ms: f64,
    pub solve_ms: f64,
    pub err_m: f64,
}

impl Sample {
    /// Fills the error columns against `leg` (or NaN when none is active).
    pub fn judge_against(&mut self, leg: Option<&Leg>) {
        match leg {
            Some(leg) => {
                self.target = Some(leg.to);
                self.pos_err_m = self.pose.distance_m(&leg.to);
                self.yaw_err_rad = self.pose.yaw_error_rad(&leg.to);
                self.path_err_m = path_error_m(&self.pose, &leg.from, &leg.to);
            }
            None => {
                self.target = None;
                self.pos_err_m = f64::NAN;
                self.yaw_err_rad = f64::NAN;
                self.path_err_m = f64::NAN;
            }
        }
    }
}

/// Column names of `samples.csv`, in order.
pub const CSV_HEADER: &str = "t_s,leg,target_north_m,target_east_m,target_down_m,target_yaw_deg,\
north_m,east_m,down_m,roll_deg,pitch_deg,yaw_deg,pos_err_m,yaw_err_deg,path_err_m,voltage_v,current_a,\
pwm1_us,pwm2_us,pwm3_us,pwm4_us,pwm5_us,pwm6_us,pwm7_us,pwm8_us,armed,daemon_state,loop_ms,solve_ms,err_m";

/// A number for the CSV: empty when not finite (never "NaN" in a file a spreadsheet reads).
fn num(v: f64, decimals: usize) -> String {
    if v.is_finite() {
        format!("{v:.decimals$}")
    } else {
        String::new()
    }
}

/// One CSV line (no newline).
pub fn csv_row(s: &Sample) -> String {
    let t = s.target;
    let tv = |f: fn(&Pose) -> f64| t.as_ref().map_or(f64::NAN, f);
    let mut cols = vec![
        num(s.t_s, 3),
        s.leg.to_string(),
        num(tv(|p| p.north_m), 3),
        num(tv(|p| p.east_m), 3),
        num(tv(|p| p.down_m), 3),
        num(tv(|p| p.yaw_rad.to_degrees()), 2),
        num(s.pose.north_m, 3),
        num(s.pose.east_m, 3),
        num(s.pose.down_m, 3),
        num(s.roll_rad.to_degrees(), 2),
        num(s.pitch_rad.to_degrees(), 2),
        num(s.pose.yaw_rad.to_degrees(), 2),
        num(s.pos_err_m, 3),
        num(s.yaw_err_rad.to_degrees(), 2),
        num(s.path_err_m, 3),
        num(s.voltage_v, 3),
        num(s.current_a, 2),
    ];
    cols.extend(s.pwm_us.iter().map(u16::to_string));
    cols.push(u8::from(s.armed).to_string());
    cols.push(s.daemon_state.to_owned());
    cols.push(num(s.loop_ms, 3));
    cols.push(num(s.solve_ms, 3));
    cols.push(num(s.err_m, 3));
    cols.join(",")
}

/// Writes `samples` as CSV to `path`.
pub fn write_csv(path: &Path, samples: &[Sample]) -> std::io::Result<()> {
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(w, "{CSV_HEADER}")?;
    for s in samples {
        writeln!(w, "{}", csv_row(s))?;
    }
    w.flush()
}

/// ∫ V·I dt by the trapezoidal rule, fed one (t, V, I) reading at a time.
#[derive(Debug, Clone, Default)]
pub struct EnergyMeter {
    last: Option<(f64, f64)>,
    total_j: f64,
}

impl EnergyMeter {
    /// Adds a reading at time `t_s`; returns the energy of the interval since the previous one (J).
    /// A reading that goes back in time restarts the integration without adding anything.
    pub fn add(&mut self, t_s: f64, voltage_v: f64, current_a: f64) -> f64 {
        let p = voltage_v * current_a;
        if !(t_s.is_finite() && p.is_finite()) {
            return 0.0;
        }
        let de = match self.last {
            Some((t0, p0)) if t_s >= t0 => 0.5 * (p0 + p) * (t_s - t0),
            _ => 0.0,
        };
        self.last = Some((t_s, p));
        self.total_j += de;
        de
    }

    pub fn total_j(&self) -> f64 {
        self.total_j
    }
}

/// Nearest-rank percentile `p` (0..1) of `values` (non-finite values ignored); `None` when empty.
pub fn percentile(values: &[f64], p: f64) -> Option<f64> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_unstable_by(f64::total_cmp);
    let n = v.len();
    let rank = ((p * n as f64).ceil() as usize).clamp(1, n);
    Some(v[rank - 1])
}

/// Root mean square of the finite values; `None` when there are none.
pub fn rms(values: impl IntoIterator<Item = f64>) -> Option<f64> {
    let (mut sum, mut n) = (0.0, 0usize);
    for v in values.into_iter().filter(|v| v.is_finite()) {
        sum += v * v;
        n += 1;
    }
    (n > 0).then(|| (sum / n as f64).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trapezoid_is_exact_for_a_linear_power_ramp() {
        // P(t) = 15 V × (2 + t) A over 0..10 s: ∫ = 15 (2·10 + 10²/2) = 1050 J.
        let mut m = EnergyMeter::default();
        for k in 0..=20 {
            let t = 0.5 * k as f64;
            m.add(t, 15.0, 2.0 + t);
        }
        assert!((m.total_j() - 1050.0).abs() < 1e-9, "{}", m.total_j());
    }

    #[test]
    fn energy_ignores_non_finite_and_restarts_on_a_clock_jump_back() {
        let mut m = EnergyMeter::default();
        m.add(0.0, 10.0, 1.0);
        assert_eq!(m.add(1.0, f64::NAN, 1.0), 0.0);
        assert!((m.add(2.0, 10.0, 1.0) - 20.0).abs() < 1e-12);
        // A reboot: the clock restarts; nothing is added for the jump.
        assert_eq!(m.add(0.5, 10.0, 1.0), 0.0);
        assert!((m.add(1.5, 10.0, 1.0) - 10.0).abs() < 1e-12);
        assert!((m.total_j() - 30.0).abs() < 1e-12);
    }

    #[test]
    fn nearest_rank_percentiles() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile(&v, 0.99), Some(99.0));
        assert_eq!(percentile(&v, 0.5), Some(50.0));
        assert_eq!(percentile(&v, 1.0), Some(100.0));
        assert_eq!(percentile(&[3.0, f64::NAN], 0.99), Some(3.0));
        assert_eq!(percentile(&[], 0.99), None);
    }

    #[test]
    fn rms_of_a_known_set() {
        assert_eq!(rms([3.0, 4.0, f64::NAN]), Some((12.5f64).sqrt()));
        assert_eq!(rms([]), None);
    }

    #[test]
    fn csv_rows_have_one_column_per_header_and_no_nan() {
        let mut s = Sample {
            t_s: 1.0,
            leg: 0,
            target: None,
            pose: Pose::ORIGIN,
            roll_rad: 0.0,
            pitch_rad: 0.0,
            pos_err_m: 0.0,
            yaw_err_rad: 0.0,
            path_err_m: 0.0,
            voltage_v: f64::NAN,
            current_a: 1.0,
            pwm_us: [1500; 8],
            armed: true,
            daemon_state: "idle",
            loop_ms: f64::NAN,
            solve_ms: 1.0,
            err_m: 0.0,
        };
        s.judge_against(None);
        let row = csv_row(&s);
        assert_eq!(row.split(',').count(), CSV_HEADER.split(',').count());
        assert!(!row.to_lowercase().contains("nan"), "{row}");
        let leg = Leg {
            name: "x".into(),
            from: Pose::ORIGIN,
            to: Pose {
                north_m: 3.0,
                east_m: 4.0,
                down_m: 0.0,
                yaw_rad: 0.0,
            },
            timeout_s: 1.0,
        };
        s.judge_against(Some(&leg));
        assert_eq!(s.pos_err_m, 5.0);
        assert_eq!(s.path_err_m, 0.0);
    }
}
