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
//! The offset is what the velocity says beyond the position's own displacement, over windows of
//! W = τ/4 (long enough that the position's noise, √2 σ_p / W, averages out: 5 cm of white noise on
//! each fix, as the built-in plant sends, is 0.9 cm/s over a 7.5 s window):
//!
//! ```text
//! g = (∫ v dt − (p_end − p_start)) / W        over each window, the integral by the trapezoid rule
//! b ← b + (W / τ) (g − b)                     per NED axis, |b| ≤ b_max
//! ```
//!
//! zero for a consistent source at any motion; the fused velocity is v − b. z counts too: its
//! differences do not depend on the EKF's depth origin.

use nalgebra::Vector3;

/// Largest disagreement of one window that is believed (m/s): beyond it the window is a glitch.
const MAX_GAP_M_S: f64 = 0.5;
/// The window over which the velocity is compared with the displacement, as a fraction of τ.
const WINDOW_FRACTION: f64 = 0.25;
/// A gap between samples longer than this fraction of τ ends the window without teaching.
const MAX_INTERVAL_FRACTION: f64 = 0.1;

/// A running estimate of the velocity's offset from the position's rate of change.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VelocityBias {
    /// τ (s); 0: off (the velocity is fused as it is).
    time_constant_s: f64,
    /// |b| per axis is kept within this (m/s).
    max_m_s: f64,
    bias_m_s: Vector3<f64>,
    window: Option<Window>,
}

/// The window in progress: where and when it started, ∫ v dt so far, the last sample.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Window {
    t0_s: f64,
    p0_m: Vector3<f64>,
    travel_m: Vector3<f64>,
    t_last_s: f64,
    v_last_m_s: Vector3<f64>,
}

impl VelocityBias {
    pub fn new(time_constant_s: f64, max_m_s: f64) -> Self {
        Self {
            time_constant_s,
            max_m_s,
            bias_m_s: Vector3::zeros(),
            window: None,
        }
    }

    /// The present estimate b (NED, m/s).
    pub fn bias_m_s(&self) -> &Vector3<f64> {
        &self.bias_m_s
    }

    /// The source went silent or re-anchored: the next sample starts a new window (b is kept).
    pub fn restart(&mut self) {
        self.window = None;
    }

    /// Takes a sample at `t_s` and returns its velocity less the bias. A window with an interval
    /// that is not positive or longer than τ/10, or a gap beyond [`MAX_GAP_M_S`], teaches nothing.
    pub fn correct(&mut self, t_s: f64, pos_ned_m: &[f64; 3], vel_ned_m_s: &[f64; 3]) -> [f64; 3] {
        let v = Vector3::from(*vel_ned_m_s);
        if self.time_constant_s <= 0.0 {
            return *vel_ned_m_s;
        }
        let p = Vector3::from(*pos_ned_m);
        let tau = self.time_constant_s;
        self.window = match self.window {
            Some(mut w) if t_s > w.t_last_s && t_s - w.t_last_s <= MAX_INTERVAL_FRACTION * tau => {
                w.travel_m += (v + w.v_last_m_s) * (0.5 * (t_s - w.t_last_s));
                w.t_last_s = t_s;
                w.v_last_m_s = v;
                let span = t_s - w.t0_s;
                if span >= WINDOW_FRACTION * tau {
                    let gap = (w.travel_m - (p - w.p0_m)) / span;
                    if gap.iter().all(|g| g.abs() <= MAX_GAP_M_S) {
                        let b = self.bias_m_s + (gap - self.bias_m_s) * (span / tau);
                        self.bias_m_s = b.map(|x| x.clamp(-self.max_m_s, self.max_m_s));
                    }
                    Some(Window::start(t_s, p, v))
                } else {
                    Some(w)
                }
            }
            _ => Some(Window::start(t_s, p, v)),
        };
        let out = v - self.bias_m_s;
        [out.x, out.y, out.z]
    }
}

impl Window {
    fn start(t_s: f64, p: Vector3<f64>, v: Vector3<f64>) -> Self {
        Self {
            t0_s: t_s,
            p0_m: p,
            travel_m: Vector3::zeros(),
            t_last_s: t_s,
            v_last_m_s: v,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A source whose velocity reads 3 cm/s north while its position stands still, at 10 Hz: after
    /// 5 τ the corrected velocity is within 1.5 % of the truth ((3/4)^20 = 0.3 % of the offset is
    /// left after 20 windows of τ/4), and a consistent moving source (position the integral of its
    /// velocity) learns no bias.
    #[test]
    fn learns_an_offset_the_position_does_not_show_and_none_from_motion() {
        let tau = 10.0;
        let mut b = VelocityBias::new(tau, 0.1);
        let mut out = [0.0; 3];
        for k in 0..=500 {
            out = b.correct(k as f64 * 0.1, &[1.0, 2.0, 3.0], &[0.03, 0.0, 0.0]);
        }
        assert!(out[0].abs() < 0.03 * 0.015, "{out:?}");
        assert!((b.bias_m_s().x - 0.03).abs() < 0.03 * 0.015);

        let mut b = VelocityBias::new(tau, 0.1);
        for k in 0..=500 {
            let t = k as f64 * 0.1;
            // x = sin t, v = cos t: the trapezoid integral of v equals the displacement to O(Δt²).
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
