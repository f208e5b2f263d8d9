//! How smooth the thruster commands are: PWM total variation and thrust sign reversals. The one place
//! these are defined; `rovctl bench` and the `rovctl demo` summary both call it.
//!
//! - **PWM variation** (µs/s per thruster): Σ_k Σ_i |pwm_i[k] − pwm_i[k−1]| / T / 8, T the time
//!   spanned by the samples (last − first), i.e. each thruster's total variation per second, averaged
//!   over the eight. A thruster swinging ±A µs as a square wave of frequency f scores 4·A·f.
//! - **Reversal**: a thruster's thrust sign is the sign of its PWM relative to 1500 µs with a ±25 µs
//!   band: +1 above 1525, −1 below 1475, and inside 1475..=1525 it keeps the last sign (no sign before
//!   the first pulse outside the band). A reversal is a change of that sign (+1 → −1 or −1 → +1);
//!   wandering inside the band is none. **Reversals per second** per thruster: the count over all
//!   eight / T / 8. The band is the ESC's dead zone (ArduSub SITL's 1475..1525 µs), so a reversal is
//!   a real change of the propeller's direction, not noise around neutral.
//!
//! Samples with a pulse of 0 (no output) are skipped for the sign and count as no change of PWM.

use crate::actuation::N_THRUSTERS;

/// Neutral pulse (µs).
pub const NEUTRAL_US: i32 = 1500;
/// Half-width of the band around neutral within which a thruster keeps its last sign (µs).
pub const REVERSAL_BAND_US: i32 = 25;

/// PWM variation and reversals of a sequence of pulse sets.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Smoothness {
    /// Σ|ΔPWM| / T / 8 (µs/s per thruster).
    pub pwm_variation_us_s: f64,
    /// Sign reversals / T / 8 (per second per thruster).
    pub reversals_per_s: f64,
}

/// The sign of one pulse with the band: `Some(±1)` outside it, `None` inside (keep the last one).
pub fn pwm_sign(pwm_us: u16) -> Option<i8> {
    let d = i32::from(pwm_us) - NEUTRAL_US;
    if pwm_us == 0 {
        None
    } else if d > REVERSAL_BAND_US {
        Some(1)
    } else if d < -REVERSAL_BAND_US {
        Some(-1)
    } else {
        None
    }
}

/// Counts sign reversals and sums |ΔPWM| per thruster as samples come in.
#[derive(Debug, Clone, Default)]
pub struct SmoothnessCounter {
    last_pwm: [Option<u16>; N_THRUSTERS],
    sign: [Option<i8>; N_THRUSTERS],
    pub variation_us: f64,
    pub reversals: u64,
}

impl SmoothnessCounter {
    /// Takes the next sample of the eight pulses.
    pub fn push(&mut self, pwm_us: &[u16; N_THRUSTERS]) {
        for (i, &p) in pwm_us.iter().enumerate() {
            if p == 0 {
                continue;
            }
            if let Some(last) = self.last_pwm[i] {
                self.variation_us += f64::from((i32::from(p) - i32::from(last)).unsigned_abs());
            }
            self.last_pwm[i] = Some(p);
            if let Some(s) = pwm_sign(p) {
                if self.sign[i].is_some_and(|old| old != s) {
                    self.reversals += 1;
                }
                self.sign[i] = Some(s);
            }
        }
    }

    /// The figures over `duration_s` (0 when no time passed).
    pub fn result(&self, duration_s: f64) -> Smoothness {
        let per = |x: f64| {
            if duration_s > 0.0 {
                x / duration_s / N_THRUSTERS as f64
            } else {
                0.0
            }
        };
        Smoothness {
            pwm_variation_us_s: per(self.variation_us),
            reversals_per_s: per(self.reversals as f64),
        }
    }
}

/// Smoothness of `pwm_us[k]` sampled at `t_s[k]` (T = last − first time).
pub fn smoothness(t_s: &[f64], pwm_us: &[[u16; N_THRUSTERS]]) -> Smoothness {
    let mut c = SmoothnessCounter::default();
    for p in pwm_us {
        c.push(p);
    }
    let duration_s = match (t_s.first(), t_s.last()) {
        (Some(a), Some(b)) => b - a,
        _ => 0.0,
    };
    c.result(duration_s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sign_band_keeps_the_last_sign() {
        assert_eq!(pwm_sign(1526), Some(1));
        assert_eq!(pwm_sign(1525), None);
        assert_eq!(pwm_sign(1475), None);
        assert_eq!(pwm_sign(1474), Some(-1));
        assert_eq!(pwm_sign(0), None);
        // +, band, +, band, −: one reversal; the band excursions are none.
        let mut c = SmoothnessCounter::default();
        for p in [1600u16, 1500, 1600, 1490, 1400] {
            c.push(&[p; 8]);
        }
        assert_eq!(c.reversals, 8);
    }
}
