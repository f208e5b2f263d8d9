//! Blue Robotics T200 thrust and current versus PWM, from the published bollard-thrust tables
//! (one per supply voltage, 201 rows at 1100..1900 µs in 4 µs steps; see `config/t200/`).
//!
//! Both directions use one curve per voltage, made monotone once at load:
//!
//! * **Monotone rule.** The published thrust has dips of 0.01..0.02 kgf (0.1..0.2 N) where it falls
//!   as PWM rises. Each table is replaced by its running maximum from neutral towards 1900 µs and its
//!   running minimum from neutral towards 1100 µs: every dip becomes a short flat stretch at the
//!   height already reached, and curves without dips are unchanged. A weighted mean of two monotone
//!   curves is monotone, so the voltage blend below stays invertible.
//! * **Voltage.** A battery voltage V between two tabulated voltages blends their curves point by
//!   point, F = (1 − t) F_lo + t F_hi with t = (V − V_lo)/(V_hi − V_lo). Outside the tabulated range
//!   V is clamped to the nearest table (never extrapolated) with a rate-limited `warn!`.
//! * **PWM → force** interpolates the blended curve linearly between grid points.
//! * **Force → PWM** inverts it with a binary search over the grid (the blend is computed on the fly
//!   at each probe, so nothing is allocated) and linear interpolation inside the bracket. Ties on a
//!   flat stretch go to the PWM nearest neutral (least current for the same thrust). Zero force gives
//!   exactly 1500 µs. Forces at or beyond a limit give the extreme PWM, 1100 or 1900 µs, even where
//!   the row next to it published a hair more thrust (12 V reverse, 14 V forward): the extreme rows
//!   are the mean of five runs, their neighbours single runs, so the dip there is noise in the
//!   neighbour and full throttle is the honest way to ask for full thrust.
//! * **Dead band.** The tables read zero thrust over roughly ±30 µs around neutral (partly the ESC,
//!   partly the source's "below 300 RPM set to zero"). A requested non-zero force is mapped just
//!   outside the band (at least 1 µs beyond its last zero row, rounding away from neutral there)
//!   rather than to 1500: a controller asking for a small force must get a small force, otherwise the
//!   band is a dead zone inside the loop (integrator wind-up, then a jump: a limit cycle around the
//!   set point). Forces of at most [`ZERO_FORCE_N`] are round-off, not requests, and give 1500.

use super::{ThrustLimits, NEUTRAL_PWM_US, PWM_MAX_US, PWM_MIN_US};
use crate::actuation::ActuationError;
use std::sync::atomic::{AtomicU64, Ordering};

/// Rows per table: 1100..1900 µs in 4 µs steps.
pub const GRID_LEN: usize = 201;
/// PWM spacing of the table rows (µs).
pub const GRID_STEP_US: f64 = 4.0;
/// Index of the 1500 µs row.
const NEUTRAL_INDEX: usize = 100;
/// Forces of at most this magnitude are allocator round-off and map to neutral (N). The smallest
/// non-zero thrust in the tables is 0.03 kgf ≈ 0.3 N.
pub const ZERO_FORCE_N: f64 = 1e-6;
/// A voltage-clamp warning is logged on the first out-of-range call and then once every this many.
pub const CLAMP_WARNING_EVERY: u64 = 4096;

/// One published table: thrust and supply current at 1100 + 4 k µs, k = 0..200, at one voltage.
#[derive(Debug, Clone, PartialEq)]
pub struct T200Table {
    pub voltage_v: f64,
    /// Bollard thrust (N), signed: negative below 1500 µs. As published (dips included).
    pub thrust_n: [f64; GRID_LEN],
    /// Supply current (A).
    pub current_a: [f64; GRID_LEN],
}

/// PWM of grid row `k` (µs).
pub fn grid_pwm_us(k: usize) -> f64 {
    f64::from(PWM_MIN_US) + GRID_STEP_US * k as f64
}

/// Blue Robotics' published T200 thrust curves (bollard thrust vs PWM at 10..20 V), in newtons.
#[derive(Debug)]
pub struct T200Curves {
    /// Tabulated voltages, ascending (V).
    voltages_v: Vec<f64>,
    /// Monotone thrust envelope per voltage (N).
    thrust_n: Vec<[f64; GRID_LEN]>,
    /// Supply current per voltage (A).
    current_a: Vec<[f64; GRID_LEN]>,
    /// Out-of-range voltage calls so far (rate-limits the warning).
    clamped_calls: AtomicU64,
}

impl Clone for T200Curves {
    fn clone(&self) -> Self {
        Self {
            voltages_v: self.voltages_v.clone(),
            thrust_n: self.thrust_n.clone(),
            current_a: self.current_a.clone(),
            clamped_calls: AtomicU64::new(self.clamped_calls.load(Ordering::Relaxed)),
        }
    }
}

/// The curves evaluated at one battery voltage: two tables and a blend weight.
#[derive(Debug, Clone, Copy)]
pub struct CurvesAt<'a> {
    curves: &'a T200Curves,
    lo: usize,
    hi: usize,
    t: f64,
}

impl T200Curves {
    /// Builds the curves from one or more tables. Fails unless every value is finite, the voltages are
    /// distinct and positive, thrust is exactly 0 at 1500 µs, ≤ 0 below, ≥ 0 above, with a non-zero
    /// maximum each way, and currents are ≥ 0.
    pub fn from_tables(mut tables: Vec<T200Table>) -> Result<Self, ActuationError> {
        if tables.is_empty() {
            return Err(bad_table(f64::NAN, "no T200 table given"));
        }
        for table in &tables {
            check_table(table)?;
        }
        tables.sort_by(|a, b| a.voltage_v.total_cmp(&b.voltage_v));
        for pair in tables.windows(2) {
            if pair[0].voltage_v == pair[1].voltage_v {
                return Err(bad_table(pair[0].voltage_v, "two tables for one voltage"));
            }
        }
        Ok(Self {
            voltages_v: tables.iter().map(|t| t.voltage_v).collect(),
            thrust_n: tables
                .iter()
                .map(|t| monotone_envelope(&t.thrust_n))
                .collect(),
            current_a: tables.iter().map(|t| t.current_a).collect(),
            clamped_calls: AtomicU64::new(0),
        })
    }

    /// The tabulated voltages, ascending (V).
    pub fn voltages_v(&self) -> &[f64] {
        &self.voltages_v
    }

    /// The curves at battery voltage `voltage_v`, clamped to the tabulated range (warns when it clamps;
    /// a non-finite voltage is treated as the lowest table). Evaluate once per cycle and reuse.
    pub fn at_voltage(&self, voltage_v: f64) -> CurvesAt<'_> {
        let n = self.voltages_v.len();
        let (v_min, v_max) = (self.voltages_v[0], self.voltages_v[n - 1]);
        let v = if voltage_v.is_finite() {
            voltage_v.clamp(v_min, v_max)
        } else {
            v_min
        };
        if v != voltage_v {
            self.warn_clamped(voltage_v, v);
        }
        if n == 1 {
            return CurvesAt {
                curves: self,
                lo: 0,
                hi: 0,
                t: 0.0,
            };
        }
        let lo = self.voltages_v[..n - 1]
            .iter()
            .rposition(|&vk| vk <= v)
            .unwrap_or(0);
        let hi = lo + 1;
        let t = (v - self.voltages_v[lo]) / (self.voltages_v[hi] - self.voltages_v[lo]);
        CurvesAt {
            curves: self,
            lo,
            hi,
            t,
        }
    }

    /// Thrust (N) at `pwm_us` and battery `voltage_v` (clamped to the tabulated 10..20 V).
    pub fn force_n(&self, pwm_us: f64, voltage_v: f64) -> f64 {
        self.at_voltage(voltage_v).force_n(pwm_us)
    }

    /// PWM (µs, 1100..1900) that gives `force_n` at `voltage_v`; exactly 1500 for zero force.
    pub fn pwm_us(&self, force_n: f64, voltage_v: f64) -> u16 {
        self.at_voltage(voltage_v).pwm_us(force_n)
    }

    /// Supply current (A) at `pwm_us` and `voltage_v` (the tables' current column).
    pub fn current_a(&self, pwm_us: f64, voltage_v: f64) -> f64 {
        self.at_voltage(voltage_v).current_a(pwm_us)
    }

    /// Max forward and max reverse thrust at `voltage_v`.
    pub fn limits(&self, voltage_v: f64) -> ThrustLimits {
        self.at_voltage(voltage_v).limits()
    }

    fn warn_clamped(&self, requested_v: f64, used_v: f64) {
        let n = self.clamped_calls.fetch_add(1, Ordering::Relaxed);
        if n % CLAMP_WARNING_EVERY == 0 {
            tracing::warn!(
                requested_v,
                used_v,
                occurrences = n + 1,
                "battery voltage outside the T200 tables ({}..{} V): using the {} V curve, no \
                 extrapolation (this warning repeats every {} such calls)",
                self.voltages_v[0],
                self.voltages_v[self.voltages_v.len() - 1],
                used_v,
                CLAMP_WARNING_EVERY
            );
        }
    }
}

impl CurvesAt<'_> {
    /// Blended thrust at grid row k (N).
    fn thrust_row(&self, k: usize) -> f64 {
        let c = self.curves;
        (1.0 - self.t) * c.thrust_n[self.lo][k] + self.t * c.thrust_n[self.hi][k]
    }

    fn current_row(&self, k: usize) -> f64 {
        let c = self.curves;
        (1.0 - self.t) * c.current_a[self.lo][k] + self.t * c.current_a[self.hi][k]
    }

    /// Thrust (N) at `pwm_us` (clamped to 1100..1900; a non-finite PWM gives 0).
    pub fn force_n(&self, pwm_us: f64) -> f64 {
        interpolate_rows(pwm_us, |k| self.thrust_row(k))
    }

    /// Supply current (A) at `pwm_us` (clamped to 1100..1900; a non-finite PWM gives 0).
    pub fn current_a(&self, pwm_us: f64) -> f64 {
        interpolate_rows(pwm_us, |k| self.current_row(k))
    }

    /// Max forward (at 1900 µs) and max reverse (at 1100 µs) thrust: the monotone curve's extremes.
    pub fn limits(&self) -> ThrustLimits {
        ThrustLimits {
            max_forward_n: self.thrust_row(GRID_LEN - 1),
            max_reverse_n: self.thrust_row(0),
        }
    }

    /// The exact (unrounded) PWM for `force_n`, see the module doc; 1500 for |f| ≤ [`ZERO_FORCE_N`] or
    /// a non-finite force.
    pub fn pwm_exact_us(&self, force_n: f64) -> f64 {
        self.invert(force_n).0
    }

    /// PWM (µs, 1100..1900) for `force_n`: [`Self::pwm_exact_us`] rounded to the nearest µs, except
    /// next to the dead band, where it rounds away from neutral so a non-zero force never lands on a
    /// zero-thrust row.
    pub fn pwm_us(&self, force_n: f64) -> u16 {
        let (pwm, rounding) = self.invert(force_n);
        // A hair of slack so a PWM that is exactly a grid value does not round up by one µs.
        let rounded = match rounding {
            Rounding::Nearest => pwm.round(),
            Rounding::Up => (pwm - 1e-6).ceil(),
            Rounding::Down => (pwm + 1e-6).floor(),
        };
        rounded.clamp(f64::from(PWM_MIN_US), f64::from(PWM_MAX_US)) as u16
    }

    /// Force → (exact PWM, how to round it).
    fn invert(&self, force_n: f64) -> (f64, Rounding) {
        let neutral = f64::from(NEUTRAL_PWM_US);
        if !force_n.is_finite() || force_n.abs() <= ZERO_FORCE_N {
            return (neutral, Rounding::Nearest);
        }
        let last = GRID_LEN - 1;
        if force_n > 0.0 {
            if force_n >= self.thrust_row(last) {
                return (f64::from(PWM_MAX_US), Rounding::Nearest);
            }
            // Smallest k with F(k) ≥ f: invariant F(lo) < f ≤ F(hi).
            let (mut lo, mut hi) = (NEUTRAL_INDEX, last);
            while hi - lo > 1 {
                let mid = (lo + hi) / 2;
                if self.thrust_row(mid) >= force_n {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            let f_lo = self.thrust_row(lo);
            let rounding = if f_lo == 0.0 {
                Rounding::Up
            } else {
                Rounding::Nearest
            };
            (
                segment_pwm(lo, f_lo, self.thrust_row(hi), force_n),
                rounding,
            )
        } else {
            if force_n <= self.thrust_row(0) {
                return (f64::from(PWM_MIN_US), Rounding::Nearest);
            }
            // Largest k with F(k) ≤ f: invariant F(lo) ≤ f < F(hi).
            let (mut lo, mut hi) = (0, NEUTRAL_INDEX);
            while hi - lo > 1 {
                let mid = (lo + hi) / 2;
                if self.thrust_row(mid) <= force_n {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            let f_hi = self.thrust_row(hi);
            let rounding = if f_hi == 0.0 {
                Rounding::Down
            } else {
                Rounding::Nearest
            };
            (
                segment_pwm(lo, self.thrust_row(lo), f_hi, force_n),
                rounding,
            )
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Rounding {
    Nearest,
    /// Forward side next to the dead band.
    Up,
    /// Reverse side next to the dead band.
    Down,
}

/// PWM at which the straight segment from row `lo` (thrust `f_lo`) to row lo + 1 (`f_hi` > `f_lo`)
/// reaches `force_n`.
fn segment_pwm(lo: usize, f_lo: f64, f_hi: f64, force_n: f64) -> f64 {
    grid_pwm_us(lo) + GRID_STEP_US * (force_n - f_lo) / (f_hi - f_lo)
}

/// Linear interpolation between grid rows of `row(k)` at `pwm_us`.
fn interpolate_rows(pwm_us: f64, row: impl Fn(usize) -> f64) -> f64 {
    if !pwm_us.is_finite() {
        return 0.0;
    }
    let pwm = pwm_us.clamp(f64::from(PWM_MIN_US), f64::from(PWM_MAX_US));
    let x = (pwm - f64::from(PWM_MIN_US)) / GRID_STEP_US;
    let k = (x.floor() as usize).min(GRID_LEN - 2);
    let s = x - k as f64;
    let (a, b) = (row(k), row(k + 1));
    a + s * (b - a)
}

/// Running max from neutral up, running min from neutral down (the monotone rule of the module doc).
fn monotone_envelope(thrust_n: &[f64; GRID_LEN]) -> [f64; GRID_LEN] {
    let mut m = *thrust_n;
    for k in NEUTRAL_INDEX + 1..GRID_LEN {
        m[k] = m[k].max(m[k - 1]);
    }
    for k in (0..NEUTRAL_INDEX).rev() {
        m[k] = m[k].min(m[k + 1]);
    }
    m
}

fn check_table(table: &T200Table) -> Result<(), ActuationError> {
    let v = table.voltage_v;
    if !(v.is_finite() && v > 0.0) {
        return Err(bad_table(v, "voltage must be finite and > 0"));
    }
    let f = &table.thrust_n;
    if !f
        .iter()
        .chain(table.current_a.iter())
        .all(|x| x.is_finite())
    {
        return Err(bad_table(v, "non-finite value"));
    }
    if f[NEUTRAL_INDEX] != 0.0 {
        return Err(bad_table(v, "thrust at 1500 µs must be exactly 0"));
    }
    if f[..NEUTRAL_INDEX].iter().any(|x| *x > 0.0) || f[NEUTRAL_INDEX..].iter().any(|x| *x < 0.0) {
        return Err(bad_table(
            v,
            "thrust must be ≤ 0 below 1500 µs and ≥ 0 above",
        ));
    }
    if !(f[0] < 0.0 && f[GRID_LEN - 1] > 0.0) {
        return Err(bad_table(v, "thrust at 1100 and 1900 µs must be non-zero"));
    }
    if table.current_a.iter().any(|x| *x < 0.0) {
        return Err(bad_table(v, "current must be ≥ 0"));
    }
    Ok(())
}

fn bad_table(voltage_v: f64, message: &str) -> ActuationError {
    ActuationError::BadT200Table {
        voltage_v,
        message: message.to_owned(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A synthetic table: zero within ±`band_us` of neutral, then linear with `slope` N/µs (reverse at
    /// 3/4 of it), so its inverse is known in closed form.
    fn linear_table(voltage_v: f64, band_us: f64, slope: f64) -> T200Table {
        let mut thrust_n = [0.0; GRID_LEN];
        for (k, f) in thrust_n.iter_mut().enumerate() {
            let d = grid_pwm_us(k) - 1500.0;
            *f = if d > band_us {
                slope * (d - band_us)
            } else if d < -band_us {
                0.75 * slope * (d + band_us)
            } else {
                0.0
            };
        }
        T200Table {
            voltage_v,
            thrust_n,
            current_a: [1.0; GRID_LEN],
        }
    }

    #[test]
    fn envelope_flattens_dips_outwards_from_neutral() {
        let mut t = linear_table(16.0, 20.0, 0.1);
        t.thrust_n[150] = t.thrust_n[149] - 0.05; // forward dip
        t.thrust_n[20] = t.thrust_n[21] + 0.05; // reverse dip
        let m = monotone_envelope(&t.thrust_n);
        assert_eq!(m[150], t.thrust_n[149]);
        assert_eq!(m[20], t.thrust_n[21]);
        assert!(m.windows(2).all(|w| w[0] <= w[1]));
        // Untouched elsewhere.
        assert_eq!(m[151], t.thrust_n[151]);
        assert_eq!(m[19], t.thrust_n[19]);
    }

    #[test]
    fn inverse_of_a_linear_curve_is_exact() {
        let curves = T200Curves::from_tables(vec![linear_table(16.0, 20.0, 0.1)]).unwrap();
        let at = curves.at_voltage(16.0);
        // Forward: F = 0.1 (p − 1520) ⇒ p = 1520 + 10 F.
        for f in [0.5, 1.0, 12.34, 30.0] {
            assert!((at.pwm_exact_us(f) - (1520.0 + 10.0 * f)).abs() < 1e-9);
            assert!((at.force_n(at.pwm_exact_us(f)) - f).abs() < 1e-9);
        }
        // Reverse: F = 0.075 (p − 1480) ⇒ p = 1480 + F / 0.075.
        for f in [-0.5, -7.5, -20.0] {
            assert!((at.pwm_exact_us(f) - (1480.0 + f / 0.075)).abs() < 1e-9);
        }
        // Just outside the band, rounding goes away from neutral.
        assert_eq!(at.pwm_us(0.001), 1521);
        assert_eq!(at.pwm_us(-0.001), 1479);
        assert_eq!(at.pwm_us(0.0), 1500);
    }

    #[test]
    fn voltage_blend_weights_and_clamping() {
        let curves = T200Curves::from_tables(vec![
            linear_table(20.0, 20.0, 0.2),
            linear_table(10.0, 20.0, 0.1),
        ])
        .unwrap();
        assert_eq!(curves.voltages_v(), &[10.0, 20.0]);
        // 12.5 V is a quarter of the way: slope 0.125.
        assert!((curves.force_n(1600.0, 12.5) - 0.125 * 80.0).abs() < 1e-12);
        assert_eq!(curves.force_n(1600.0, 5.0), curves.force_n(1600.0, 10.0));
        assert_eq!(
            curves.force_n(1600.0, f64::NAN),
            curves.force_n(1600.0, 10.0)
        );
        assert_eq!(curves.force_n(1600.0, 99.0), curves.force_n(1600.0, 20.0));
    }

    #[test]
    fn tables_that_break_the_rules_are_rejected() {
        let mut t = linear_table(16.0, 20.0, 0.1);
        t.thrust_n[100] = 0.01;
        assert!(T200Curves::from_tables(vec![t]).is_err());
        let mut t = linear_table(16.0, 20.0, 0.1);
        t.thrust_n[180] = -1.0;
        assert!(T200Curves::from_tables(vec![t]).is_err());
        let mut t = linear_table(16.0, 20.0, 0.1);
        t.current_a[3] = f64::NAN;
        assert!(T200Curves::from_tables(vec![t]).is_err());
        let twice = vec![linear_table(16.0, 20.0, 0.1), linear_table(16.0, 20.0, 0.2)];
        assert!(T200Curves::from_tables(twice).is_err());
        assert!(T200Curves::from_tables(vec![]).is_err());
    }
}
