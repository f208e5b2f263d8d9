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
//! W = τ/4. Within a window the residual r(t) = (p(t) − p(t₀)) − ∫_{t₀}^t v dt (the integral by the
//! trapezoid rule) of a source whose velocity reads b too high falls as −b (t − t₀); its slope,
//! fitted by least squares over every fix of the window, is the window's disagreement g:
//!
//! ```text
//! g = −slope of r(t) over the window's N fixes
//! b ← b + (W / τ) (g − b)                     per NED axis, |b| ≤ b_max
//! ```
//!
//! zero for a consistent source at any motion; the fused velocity is v − b. z counts too: its
//! differences do not depend on the EKF's depth origin. The fit, not the two end fixes, is what
//! makes white position noise average out: σ_g = σ_p √(12 / N) / W against √2 σ_p / W, i.e. 0.8 cm/s
//! instead of 1.9 cm/s for the built-in plant's 5 cm fixes at 10 Hz over a 3.75 s window; the end
//! fixes' false offset, low-passed over τ, made the bench's held positions wander ±4 cm over 20 s.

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

/// The window in progress: where and when it started, ∫ v dt so far, the last sample, and the sums
/// of the least-squares line through its residuals (the start counts as the sample (0, 0)).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Window {
    t0_s: f64,
    p0_m: Vector3<f64>,
    travel_m: Vector3<f64>,
    t_last_s: f64,
    v_last_m_s: Vector3<f64>,
    /// N, Σ τ, Σ τ², Σ r, Σ τ r with τ = t − t₀ (s) and r the residual (m).
    n: f64,
    sum_t: f64,
    sum_tt: f64,
    sum_r: Vector3<f64>,
    sum_tr: Vector3<f64>,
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
                w.add(span, (p - w.p0_m) - w.travel_m);
                if span >= WINDOW_FRACTION * tau {
                    let gap = -w.slope();
                    if gap.iter().all(|g| g.is_finite() && g.abs() <= MAX_GAP_M_S) {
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
            n: 1.0,
            sum_t: 0.0,
            sum_tt: 0.0,
            sum_r: Vector3::zeros(),
            sum_tr: Vector3::zeros(),
        }
    }

    /// One residual `r_m` at `tau_s` after the window's start.
    fn add(&mut self, tau_s: f64, r_m: Vector3<f64>) {
        self.n += 1.0;
        self.sum_t += tau_s;
        self.sum_tt += tau_s * tau_s;
        self.sum_r += r_m;
        self.sum_tr += r_m * tau_s;
    }

    /// The least-squares slope of the residuals (m/s); with the start and one sample, the chord.
    fn slope(&self) -> Vector3<f64> {
        let det = self.n * self.sum_tt - self.sum_t * self.sum_t;
        (self.sum_tr * self.n - self.sum_r * self.sum_t) / det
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

    /// White position noise on a source standing still (σ 5 cm at 10 Hz, as the built-in plant sends,
    /// consistent velocity 0): the windows' fitted slopes scatter by σ_p / √(Σ (τ − τ̄)²) and the
    /// low-pass over τ keeps √(α / (2 − α)) of that (α = W / τ, independent windows), 2.7 mm/s for a
    /// 3.8 s window of 39 fixes at τ = 15 s, where the two end fixes alone give √2 σ_p / W, 7.1 mm/s.
    #[test]
    fn white_position_noise_averages_out_over_the_window() {
        use rand::{rngs::StdRng, SeedableRng};
        use rand_distr::{Distribution, Normal};
        let (tau, dt, sigma) = (15.0, 0.1, 0.05);
        let mut rng = StdRng::seed_from_u64(7);
        let noise = Normal::new(0.0, sigma).expect("σ");
        let mut b = VelocityBias::new(tau, 0.1);
        let mut samples = Vec::new();
        let mut last = 0.0;
        for k in 0..40_000 {
            let p = [noise.sample(&mut rng), 0.0, 0.0];
            b.correct(k as f64 * dt, &p, &[0.0; 3]);
            let bx = b.bias_m_s().x;
            if bx != last && k as f64 * dt > 4.0 * tau {
                samples.push(bx);
            }
            last = bx;
        }
        let n = samples.len() as f64;
        let mean = samples.iter().sum::<f64>() / n;
        let std = (samples.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
        let fixes = 39.0_f64;
        let spread = dt * dt * fixes * (fixes * fixes - 1.0) / 12.0;
        let alpha = (fixes - 1.0) * dt / tau;
        let keep = (alpha / (2.0 - alpha)).sqrt();
        let theory = sigma / spread.sqrt() * keep;
        let end_fixes = 2f64.sqrt() * sigma / ((fixes - 1.0) * dt) * keep;
        assert!(
            (std / theory - 1.0).abs() < 0.2,
            "std {std:.5} m/s against {theory:.5} (end fixes {end_fixes:.5}), {n} windows"
        );
        assert!(std < 0.5 * end_fixes, "{std} against {end_fixes}");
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
