//! The bias of LOCAL_POSITION_NED's velocity against its own position.
//!
//! ArduSub's EKF reports a position and a velocity that need not agree: on ArduSub SITL its velocity
//! carries a slowly varying offset of 1-4 cm/s while its position stands still (the two recordings in
//! tests/data/ardusub-sitl: the mean of vx, vy over 10 s windows against the slope of x, y over the
//! same windows). Fused as it is, that offset is a velocity the filter must reconcile with a
//! position that does not move: its position estimate runs ahead of the fixes by b Δt / K (8 cm on
//! SITL at the shipped noise figures), and a controller holding the estimate holds the vehicle that
//! far from where ArduSub says it is.
//!
//! The offset is what the velocity says beyond the position's own rate of change:
//!
//! ```text
//! b ← b + (Δt / τ) ((v_k + v_{k−1})/2 − (p_k − p_{k−1})/Δt − b)       per NED axis, |b| ≤ b_max
//! ```
//!
//! the mean velocity over the interval against the displacement over it (equal for a consistent
//! source at any motion), low-passed over τ so that the position's noise averages out; the fused
//! velocity is v − b. z counts too: its differences do not depend on the EKF's depth origin.

use nalgebra::Vector3;

/// Largest disagreement of one interval that is believed (m/s): beyond it the sample is a glitch.
const MAX_STEP_M_S: f64 = 0.5;

/// A running estimate of the velocity's offset from the position's rate of change.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VelocityBias {
    /// τ (s); 0: off (the velocity is fused as it is).
    time_constant_s: f64,
    /// |b| per axis is kept within this (m/s).
    max_m_s: f64,
    bias_m_s: Vector3<f64>,
    /// The previous sample (t, position, velocity).
    last: Option<(f64, Vector3<f64>, Vector3<f64>)>,
}

impl VelocityBias {
    pub fn new(time_constant_s: f64, max_m_s: f64) -> Self {
        Self {
            time_constant_s,
            max_m_s,
            bias_m_s: Vector3::zeros(),
            last: None,
        }
    }

    /// The present estimate b (NED, m/s).
    pub fn bias_m_s(&self) -> &Vector3<f64> {
        &self.bias_m_s
    }

    /// The source went silent or re-anchored: the next sample starts a new interval (b is kept).
    pub fn restart(&mut self) {
        self.last = None;
    }

    /// Takes a sample at `t_s` and returns its velocity less the bias. Intervals that are not
    /// positive, longer than τ, or disagree by more than [`MAX_STEP_M_S`] teach nothing.
    pub fn correct(&mut self, t_s: f64, pos_ned_m: &[f64; 3], vel_ned_m_s: &[f64; 3]) -> [f64; 3] {
        let v = Vector3::from(*vel_ned_m_s);
        if self.time_constant_s <= 0.0 {
            return *vel_ned_m_s;
        }
        let p = Vector3::from(*pos_ned_m);
        if let Some((t0, p0, v0)) = self.last {
            let dt = t_s - t0;
            if dt > 0.0 && dt <= self.time_constant_s {
                let gap = (v + v0) * 0.5 - (p - p0) / dt;
                if gap.iter().all(|g| g.abs() <= MAX_STEP_M_S) {
                    let k = dt / self.time_constant_s;
                    let b = self.bias_m_s + (gap - self.bias_m_s) * k;
                    self.bias_m_s = b.map(|x| x.clamp(-self.max_m_s, self.max_m_s));
                }
            }
        }
        self.last = Some((t_s, p, v));
        let out = v - self.bias_m_s;
        [out.x, out.y, out.z]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A source whose velocity reads 3 cm/s north while its position stands still, at 10 Hz: after
    /// 5 τ the corrected velocity is within 1 % of the truth (e^{−5} of the offset is left), and a
    /// consistent moving source (position the integral of its velocity) learns no bias.
    #[test]
    fn learns_an_offset_the_position_does_not_show_and_none_from_motion() {
        let tau = 10.0;
        let mut b = VelocityBias::new(tau, 0.1);
        let mut out = [0.0; 3];
        for k in 0..=500 {
            out = b.correct(k as f64 * 0.1, &[1.0, 2.0, 3.0], &[0.03, 0.0, 0.0]);
        }
        assert!(out[0].abs() < 0.03 * 0.01, "{out:?}");
        assert!((b.bias_m_s().x - 0.03).abs() < 0.03 * 0.01);

        let mut b = VelocityBias::new(tau, 0.1);
        for k in 0..=500 {
            let t = k as f64 * 0.1;
            // x = sin t, v = cos t: the mean of v over each interval equals the displacement's rate
            // to O(Δt²).
            let out = b.correct(t, &[t.sin(), 0.0, 0.0], &[t.cos(), 0.0, 0.0]);
            assert!((out[0] - t.cos()).abs() < 1e-3, "t {t}: {out:?}");
        }
    }

    /// Off, the velocity passes as it is; a glitch (a 1 m jump) teaches nothing; the bound holds.
    #[test]
    fn off_glitches_and_bound() {
        let mut off = VelocityBias::new(0.0, 0.1);
        assert_eq!(
            off.correct(0.0, &[0.0; 3], &[0.5, 0.0, 0.0]),
            [0.5, 0.0, 0.0]
        );
        let mut b = VelocityBias::new(1.0, 0.02);
        b.correct(0.0, &[0.0; 3], &[0.0; 3]);
        b.correct(0.1, &[1.0, 0.0, 0.0], &[0.0; 3]);
        assert_eq!(*b.bias_m_s(), Vector3::zeros());
        for k in 2..200 {
            b.correct(k as f64 * 0.1, &[1.0, 0.0, 0.0], &[0.3, 0.0, 0.0]);
        }
        assert_eq!(b.bias_m_s().x, 0.02);
    }
}
