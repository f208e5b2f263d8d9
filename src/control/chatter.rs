//! A loop that chatters backs off: the oscillation guard of the thrust chain.
//!
//! A loop whose plant answers far harder than its design model (thrust ×3 on half the mass without
//! added mass is ×6-14 of the acceleration per newton the model expects: the robustness grid's
//! `worst-corner`) has lost its gain margin, and in the thrusters' lag and the link's delay it falls
//! into a fast limit cycle: on that plant the PID's roll loop alternates its vertical thrusters at about
//! 3 Hz (520 µs/s of PWM variation) and its yaw loop at 2 Hz. The effectiveness estimate cannot see it
//! coming: holding a setpoint teaches it nothing, and roll and pitch have no factor at all. A fast
//! oscillation of the commanded wrench is itself the measurement: whatever its cause, the loop's gain
//! is too high at its phase crossover.
//!
//! The detector is a loop-performance monitor in the spirit of Hägglund (1995, "A control-loop
//! performance monitor", Control Eng. Practice 3(11)), on the commanded wrench per DOF rather than the
//! control error (a chattering loop can hold its error to millimetres while it shakes its thrusters):
//!
//! ```text
//! h   = w − LP(w)                      first-order high-pass, `highpass_s`: the slow part drops out
//! a half-period: h crosses from beyond +band to beyond −band (or back) within `half_period_max_s`
//! s  ← s e^{−Δt/decay_s} + 1 per half-period          a leaky count
//! s ≥ trip_count  →  c ← min(c · backoff, max_factor), s ← 0
//! ```
//!
//! c ≥ 1 is that DOF's *chatter factor*: the thrust chain treats the DOF as c times as effective
//! (`Effectiveness::per_dof`), i.e. divides what reaches the thrusters in it by c, the whole loop's gain
//! (feedback, observer and feed-forward alike) in that DOF. Between trips ln c relaxes towards 0 with
//! time constant `recovery_s`, so a transient trip (a knock, a snag) does not soften the loop for good;
//! a plant that is really that strong trips again, briefly, as c comes back down. The band sits above
//! what sensor noise makes the PID's commanded wrench do on every plant of the grid (the bench's white
//! noise, ArduSub's telemetry); the MPC's heave wrench jitters beyond it on the noise while moving, and
//! trips (mpc.toml `[chatter]`).
//!
//! Nothing here allocates; a few operations per DOF per step.

use nalgebra::Vector6;

/// Settings of the guard (mpc.toml `[chatter]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChatterSettings {
    pub enabled: bool,
    /// Least swing of the high-passed wrench either side of zero that counts, per DOF (N, N m).
    pub band: Vector6<f64>,
    /// Longest half-period that counts (s): only oscillations faster than 1 / (2 × this) Hz.
    pub half_period_max_s: f64,
    /// Time constant of the high-pass (s).
    pub highpass_s: f64,
    /// Time constant of the leaky count (s).
    pub decay_s: f64,
    /// Count at which the DOF trips.
    pub trip_count: f64,
    /// Factor c is multiplied by at a trip (> 1).
    pub backoff: f64,
    /// Largest c.
    pub max_factor: f64,
    /// Time constant of ln c's return to 0 (s).
    pub recovery_s: f64,
}

impl Default for ChatterSettings {
    fn default() -> Self {
        Self {
            enabled: true,
            band: Vector6::new(1.0, 1.0, 1.0, 0.2, 0.2, 0.1),
            half_period_max_s: 0.5,
            highpass_s: 1.0,
            decay_s: 2.0,
            trip_count: 6.0,
            backoff: 1.6,
            max_factor: 16.0,
            recovery_s: 600.0,
        }
    }
}

/// One trip: which DOF, its factor now, and the oscillation's frequency (Hz, from the mean
/// half-period that tripped it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trip {
    pub dof: usize,
    pub factor: f64,
    pub frequency_hz: f64,
}

/// The guard's state, one per thrust chain.
#[derive(Debug, Clone)]
pub struct Chatter {
    settings: ChatterSettings,
    low: Option<Vector6<f64>>,
    /// Last side of the band (−1, +1; 0: not yet out of it).
    side: [i8; 6],
    since_s: [f64; 6],
    score: [f64; 6],
    /// Sum of the counted half-periods since the last trip (s), and their number.
    period_sum_s: [f64; 6],
    periods: [u32; 6],
    factor: Vector6<f64>,
    trip: Option<Trip>,
}

impl Chatter {
    pub fn new(settings: ChatterSettings) -> Self {
        Self {
            settings,
            low: None,
            side: [0; 6],
            since_s: [0.0; 6],
            score: [0.0; 6],
            period_sum_s: [0.0; 6],
            periods: [0; 6],
            factor: Vector6::repeat(1.0),
            trip: None,
        }
    }

    /// The chatter factor c of each DOF (1: no chatter seen).
    pub fn factor(&self) -> &Vector6<f64> {
        &self.factor
    }

    /// The last trip since this was last called.
    pub fn take_trip(&mut self) -> Option<Trip> {
        self.trip.take()
    }

    /// One control step with the wrench `wrench` commanded to the thrusters over `dt_s`. Non-finite
    /// input changes nothing.
    pub fn observe(&mut self, wrench: &Vector6<f64>, dt_s: f64) {
        let s = self.settings;
        let usable = s.enabled && dt_s.is_finite() && dt_s > 0.0;
        if !(usable && wrench.iter().all(|v| v.is_finite())) {
            return;
        }
        let beta = (dt_s / s.highpass_s).min(1.0);
        let low = self.low.get_or_insert(*wrench);
        *low += (wrench - *low) * beta;
        let high = wrench - *low;
        let decay = (-dt_s / s.decay_s).exp();
        let relax = (-dt_s / s.recovery_s).exp();
        for i in 0..6 {
            self.since_s[i] += dt_s;
            self.score[i] *= decay;
            if self.factor[i] > 1.0 {
                self.factor[i] = self.factor[i].powf(relax).max(1.0);
            }
            let side = if high[i] > s.band[i] {
                1
            } else if high[i] < -s.band[i] {
                -1
            } else {
                0
            };
            if side == 0 || side == self.side[i] {
                continue;
            }
            if self.side[i] != 0 && self.since_s[i] <= s.half_period_max_s {
                self.score[i] += 1.0;
                self.period_sum_s[i] += self.since_s[i];
                self.periods[i] += 1;
            }
            self.side[i] = side;
            self.since_s[i] = 0.0;
            if self.score[i] >= s.trip_count {
                self.trip_dof(i);
            }
        }
    }

    fn trip_dof(&mut self, i: usize) {
        let s = &self.settings;
        self.factor[i] = (self.factor[i] * s.backoff).min(s.max_factor);
        let half = self.period_sum_s[i] / f64::from(self.periods[i].max(1));
        self.trip = Some(Trip {
            dof: i,
            factor: self.factor[i],
            frequency_hz: 0.5 / half.max(1e-3),
        });
        self.score[i] = 0.0;
        self.period_sum_s[i] = 0.0;
        self.periods[i] = 0;
    }
}

/// Factors below this count as no back-off in [`backoff_summary`] (ln c relaxes towards 0 and never
/// quite reaches it).
const SHOWN_ABOVE: f64 = 1.005;

/// The DOFs the guard has backed off, for the daemon's status line: " roll ÷1.60 yaw ÷1.23" (each
/// DOF's thrust is divided by its factor), or `None` while every factor is 1.
pub fn backoff_summary(factor: &Vector6<f64>) -> Option<String> {
    let mut out = String::new();
    for (name, c) in crate::control::gains::DOF_NAMES.iter().zip(factor.iter()) {
        if *c > SHOWN_ABOVE {
            out.push_str(&format!(" {name} ÷{c:.2}"));
        }
    }
    (!out.is_empty()).then_some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.05;

    fn run(chatter: &mut Chatter, seconds: f64, w: impl Fn(f64) -> Vector6<f64>) {
        let n = (seconds / DT).round() as usize;
        for k in 0..n {
            chatter.observe(&w(k as f64 * DT), DT);
        }
    }

    /// The status line names the DOFs a 3 Hz roll chatter backed off, with the factor their thrust is
    /// divided by (the guard's own backoff, 1.6 per trip), and nothing before any trip.
    #[test]
    fn the_status_summary_names_what_a_trip_backed_off() {
        let mut c = Chatter::new(ChatterSettings::default());
        assert_eq!(backoff_summary(c.factor()), None);
        let roll = |t: f64| {
            let mut w = Vector6::zeros();
            w[3] = (2.0 * std::f64::consts::PI * 3.0 * t).sin();
            w
        };
        run(&mut c, 1.5, roll);
        let f = c.factor()[3];
        // one trip, relaxing since by ln c e^(-t / 600 s)
        assert!((f - ChatterSettings::default().backoff).abs() < 0.01, "{f}");
        let shown = backoff_summary(c.factor()).expect("roll backed off");
        assert_eq!(shown, format!(" roll ÷{f:.2}"));
        // A factor that has relaxed to within 0.5 % of 1 is no longer shown.
        let relaxed = Vector6::new(1.0, 1.0, 1.004, 1.0, 1.0, 1.0);
        assert_eq!(backoff_summary(&relaxed), None);
        let two = Vector6::new(1.0, 1.0, 1.6, 1.0, 1.0, 2.56);
        assert_eq!(
            backoff_summary(&two).as_deref(),
            Some(" heave ÷1.60 yaw ÷2.56")
        );
    }

    /// A 3 Hz roll moment of ±1 N m (the worst-corner's roll cycle) trips roll within a second and a
    /// half, and again while it goes on; a frequency of 3 Hz is reported; the other DOFs stay at 1.
    #[test]
    fn a_fast_oscillation_trips_its_dof_and_reports_its_frequency() {
        let mut c = Chatter::new(ChatterSettings::default());
        let roll = |t: f64| {
            Vector6::new(
                0.0,
                0.0,
                0.0,
                (2.0 * std::f64::consts::PI * 3.0 * t + 0.3).sin(),
                0.0,
                0.0,
            )
        };
        run(&mut c, 1.5, roll);
        let trip = c.take_trip().expect("tripped");
        assert_eq!(trip.dof, 3);
        assert!((trip.factor - 1.6).abs() < 1e-12, "{trip:?}");
        // sampled at 20 Hz the half-periods are 3 or 4 samples: 3.3 Hz or 2.5 Hz
        assert!((2.4..3.4).contains(&trip.frequency_hz), "{trip:?}");
        run(&mut c, 3.0, roll);
        assert!(c.factor()[3] > 2.5, "{}", c.factor());
        for i in [0, 1, 2, 4, 5] {
            assert_eq!(c.factor()[i], 1.0);
        }
    }

    /// What must not trip: a slow oscillation (0.4 Hz, half-periods of 1.25 s), a fast one inside the
    /// band, and a step of the wrench (a move starting).
    #[test]
    fn slow_small_or_single_swings_do_not_trip() {
        let mut c = Chatter::new(ChatterSettings::default());
        run(&mut c, 60.0, |t| {
            let slow = 20.0 * (2.0 * std::f64::consts::PI * 0.4 * t).sin();
            let small = 0.15 * (2.0 * std::f64::consts::PI * 4.0 * t).sin();
            let step = if t > 10.0 { 50.0 } else { 0.0 };
            Vector6::new(slow, step, 0.0, small, 0.0, 0.0)
        });
        assert!(c.take_trip().is_none());
        assert_eq!(*c.factor(), Vector6::repeat(1.0));
    }

    /// After a trip ln c returns towards 0 with `recovery_s`: c = 1.6 is 1.6^(1/e) one time constant
    /// later; non-finite input changes nothing.
    #[test]
    fn the_factor_relaxes_back_and_bad_input_is_ignored() {
        let s = ChatterSettings {
            recovery_s: 10.0,
            ..ChatterSettings::default()
        };
        let mut c = Chatter::new(s);
        run(&mut c, 3.0, |t| {
            Vector6::new(
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.5 * (2.0 * std::f64::consts::PI * 2.0 * t + 0.3).sin(),
            )
        });
        assert!(c.take_trip().is_some());
        let c0 = c.factor()[5];
        run(&mut c, 10.0, |_| Vector6::zeros());
        let want = c0.powf((-1.0_f64).exp());
        assert!(
            (c.factor()[5] - want).abs() < 0.01 * want,
            "{} vs {want}",
            c.factor()[5]
        );
        let before = c.factor()[5];
        c.observe(&Vector6::repeat(f64::NAN), DT);
        c.observe(&Vector6::zeros(), f64::NAN);
        assert_eq!(c.factor()[5], before);
    }
}
