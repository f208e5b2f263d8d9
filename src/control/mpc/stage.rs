//! The stage model the QP sees: the vehicle's discrete dynamics, the input map G and, optionally,
//! the thrusters' first-order lag.
//!
//! A T200 does not deliver a new thrust instantly: propeller spin-up makes the delivered force a
//! first-order lag of the command, time constant T. The lag is the same for every thruster and the
//! map from forces to wrench is linear, so the delivered body wrench w obeys the same lag,
//! ẇ = (G u − w) / T, with G u the commanded wrench (G = B for thruster forces, I for the wrench
//! variant). Over one step Δt with u held, exactly,
//!
//! ```text
//! w_{k+1} = a w_k + (1 − a) G u_k,                 a = e^{−Δt/T}
//! w̄_k    = β w_k + (1 − β) G u_k  (mean over the step), β = (T/Δt)(1 − a)  (→ 1 for long lags)
//! x_{k+1} = F(x_k, w̄_k)
//! ```
//!
//! so the stage state becomes x̃ = [x; w] ∈ R¹⁸ and, linearised at (x̄_k, w̄_k, ū_k) with
//! (A, B^τ) = ∂F/∂(x, τ),
//!
//! ```text
//! Ã = [ A   β B^τ ]     B̃ = [ (1 − β) B^τ G ]
//!     [ 0   a I   ]         [ (1 − a) G     ]
//! ```
//!
//! Without the lag (T = 0) the stage state is x alone: Ã = A, B̃ = B^τ G. Ignoring a lag of a few
//! control periods makes an MPC tuned for instantaneous thrust oscillate at the sampling rate; with
//! it in the model the plan respects how fast the thrust can follow.
//!
//! **Truncated lag.** The 6 lag states cost ~40 % of the cycle when carried over the whole horizon,
//! yet only the first few steps of the plan need them: the far plan is re-planned every cycle and
//! after ~3 time constants the delivered thrust has all but followed the command. So the stage
//! state carries w only for k ≤ L (`MpcSettings::thruster_lag_stages`):
//!
//! ```text
//! k < L   [x; w] → [x; w]   as above                                 (StageKind::Lag)
//! k = L   [x; w] → x        x_{L+1} = F(x_L, w̄_L), the lag row dropped (StageKind::LagToBody)
//! k > L   x → x             x_{k+1} = F(x_k, G u_k): instantaneous   (StageKind::Body)
//! ```
//!
//! With β = 1 the input u_L of the junction stage drives only the dropped w_{L+1}: it has no
//! effect on the prediction and the QP sets it to its holding value (it is never applied unless
//! the solution is shifted L cycles). L ≥ N is the full model, terminal state included.

use nalgebra::Vector6;

use crate::model::{Matrix12, Matrix12x6};

/// Size of x = [ν; η].
pub const NX_BODY: usize = 12;

/// β at or above which the mean wrench over a step is taken as the wrench at its start (β → 1).
///
/// The command's effect within its own step, (1 − β) of the change (15 % at T = 3Δt), is then
/// deferred to the next step, a small extra delay next to T itself. It keeps u_k out of the body
/// state's rows of B̃ (only the lag rows remain): measured 16 % off the cycle time at N = 20 with
/// unchanged closed-loop tracking. For short lags (T ≲ 2Δt) the exact mean is kept.
const MEAN_AS_START_ABOVE: f64 = 0.8;

fn mean_weight(beta: f64) -> f64 {
    if beta >= MEAN_AS_START_ABOVE {
        1.0
    } else {
        beta
    }
}

/// The discretised first-order lag of the delivered wrench.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lag {
    /// a = e^{−Δt/T}: how much of the old wrench remains after one step.
    pub a: f64,
    /// β = (T/Δt)(1 − a): weight of the old wrench in the mean over the step (1 when it is at
    /// least `MEAN_AS_START_ABOVE`).
    pub beta: f64,
}

impl Lag {
    /// `None` for T = 0 (thrust follows the command at once).
    pub fn new(time_constant_s: f64, dt_s: f64) -> Option<Self> {
        (time_constant_s > 0.0).then(|| {
            let a = (-dt_s / time_constant_s).exp();
            Self {
                a,
                beta: mean_weight(time_constant_s / dt_s * (1.0 - a)),
            }
        })
    }
    /// The delivered wrench one step later.
    pub fn next(&self, w: &Vector6<f64>, cmd: &Vector6<f64>) -> Vector6<f64> {
        self.a * w + (1.0 - self.a) * cmd
    }
    /// The mean delivered wrench over the step.
    pub fn mean(&self, w: &Vector6<f64>, cmd: &Vector6<f64>) -> Vector6<f64> {
        self.beta * w + (1.0 - self.beta) * cmd
    }
}

/// Which states a stage maps between: with the lag truncated after L stages (see the module doc),
/// stages k < L map [x; w] → [x; w], stage L maps [x; w] → x, and stages beyond map x → x.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StageKind {
    /// x̃ = [x; w] on both sides (the lag integrated).
    Lag,
    /// [x; w] → x: the stage acts with the delivered wrench, its successor drops it.
    LagToBody,
    /// x → x: the commanded wrench acts at once (no lag, or beyond the lag stages).
    Body,
}

impl StageKind {
    fn lag_in(self) -> bool {
        matches!(self, Self::Lag | Self::LagToBody)
    }
    fn lag_out(self) -> bool {
        matches!(self, Self::Lag)
    }
}

/// Composes the QP's stage matrices from the vehicle's Jacobians.
#[derive(Debug, Clone)]
pub struct StageModel {
    pub lag: Option<Lag>,
    /// G (6×nu, column-major): commanded wrench per unit input.
    g: Vec<f64>,
    pub nu: usize,
    /// L: stage states x̃_k with k ≤ L carry w (≥ N: all of them). Unused without lag.
    lag_stages: usize,
}

impl StageModel {
    pub fn new(lag: Option<Lag>, g_col_major: &[f64], nu: usize, lag_stages: usize) -> Self {
        debug_assert_eq!(g_col_major.len(), 6 * nu);
        Self {
            lag,
            g: g_col_major.to_vec(),
            nu,
            lag_stages,
        }
    }

    /// Largest stage state size: 12, or 18 with the lag state.
    pub fn nx(&self) -> usize {
        if self.lag.is_some() {
            NX_BODY + 6
        } else {
            NX_BODY
        }
    }

    /// Size of the stage state x̃_k (k = 0..=N).
    pub fn nx_at(&self, k: usize) -> usize {
        if self.lag.is_some() && k <= self.lag_stages {
            NX_BODY + 6
        } else {
            NX_BODY
        }
    }

    /// What stage k (x̃_k → x̃_{k+1}) maps between.
    pub fn kind(&self, k: usize) -> StageKind {
        match (self.lag.is_some(), k.cmp(&self.lag_stages)) {
            (false, _) | (true, std::cmp::Ordering::Greater) => StageKind::Body,
            (true, std::cmp::Ordering::Equal) => StageKind::LagToBody,
            (true, std::cmp::Ordering::Less) => StageKind::Lag,
        }
    }

    /// G u: the wrench an input commands.
    pub fn command_wrench(&self, u: &[f64]) -> Vector6<f64> {
        let mut w = Vector6::zeros();
        for (c, uc) in u.iter().enumerate().take(self.nu) {
            for r in 0..6 {
                w[r] += self.g[r + 6 * c] * uc;
            }
        }
        w
    }

    /// The wrench acting over a step (the lag's mean, or the command itself).
    pub fn acting_wrench(&self, w: &Vector6<f64>, cmd: &Vector6<f64>) -> Vector6<f64> {
        match &self.lag {
            Some(l) => l.mean(w, cmd),
            None => *cmd,
        }
    }

    /// The wrench acting over stage `kind` (the lag's mean while the stage carries w).
    pub fn acting_wrench_of(
        &self,
        kind: StageKind,
        w: &Vector6<f64>,
        cmd: &Vector6<f64>,
    ) -> Vector6<f64> {
        if kind.lag_in() {
            self.acting_wrench(w, cmd)
        } else {
            *cmd
        }
    }

    /// Writes Ã (nx_out×nx_in) and B̃ (nx_out×nu), column-major with leading dimension nx_out,
    /// from A (12×12) and B^τ (12×6), for a stage of `kind`.
    pub fn compose(
        &self,
        kind: StageKind,
        a: &Matrix12,
        b_tau: &Matrix12x6,
        a_out: &mut [f64],
        b_out: &mut [f64],
    ) {
        let (nx_in, nx_out) = self.sizes(kind);
        let nu = self.nu;
        debug_assert!(a_out.len() >= nx_out * nx_in && b_out.len() >= nx_out * nu);
        a_out[..nx_out * nx_in].fill(0.0);
        for c in 0..NX_BODY {
            for r in 0..NX_BODY {
                a_out[r + nx_out * c] = a[(r, c)];
            }
        }
        let lag = self.lag.filter(|_| kind.lag_in());
        let gain_u = lag.map_or(1.0, |l| 1.0 - l.beta);
        if let Some(l) = lag {
            for c in 0..6 {
                for r in 0..NX_BODY {
                    a_out[r + nx_out * (NX_BODY + c)] = l.beta * b_tau[(r, c)];
                }
                if kind.lag_out() {
                    a_out[(NX_BODY + c) + nx_out * (NX_BODY + c)] = l.a;
                }
            }
        }
        for c in 0..nu {
            for r in 0..NX_BODY {
                let mut v = 0.0;
                for j in 0..6 {
                    v += b_tau[(r, j)] * self.g[j + 6 * c];
                }
                b_out[r + nx_out * c] = gain_u * v;
            }
            if let (Some(l), true) = (lag, kind.lag_out()) {
                for j in 0..6 {
                    b_out[(NX_BODY + j) + nx_out * c] = (1.0 - l.a) * self.g[j + 6 * c];
                }
            }
        }
    }

    /// (nx_in, nx_out) of a stage of `kind`.
    pub fn sizes(&self, kind: StageKind) -> (usize, usize) {
        let full = NX_BODY + 6;
        match kind {
            StageKind::Lag => (full, full),
            StageKind::LagToBody => (full, NX_BODY),
            StageKind::Body => (NX_BODY, NX_BODY),
        }
    }

    /// Structural masks of Ã and B̃ (as laid out by `compose`) from those of A and B^τ.
    pub fn masks(
        &self,
        kind: StageKind,
        a_mask: &[bool],
        b_tau_mask: &[bool],
    ) -> (Vec<bool>, Vec<bool>) {
        let (nx_in, nx_out) = self.sizes(kind);
        let nu = self.nu;
        let mut am = vec![false; nx_out * nx_in];
        let mut bm = vec![false; nx_out * nu];
        for c in 0..NX_BODY {
            for r in 0..NX_BODY {
                am[r + nx_out * c] = a_mask[r + NX_BODY * c];
            }
        }
        let lag = self.lag.filter(|_| kind.lag_in());
        if lag.is_some() {
            for c in 0..6 {
                for r in 0..NX_BODY {
                    am[r + nx_out * (NX_BODY + c)] = b_tau_mask[r + NX_BODY * c];
                }
                if kind.lag_out() {
                    am[(NX_BODY + c) + nx_out * (NX_BODY + c)] = true;
                }
            }
        }
        let direct = lag.map_or(true, |l| l.beta < 1.0);
        for c in 0..nu {
            for r in 0..NX_BODY {
                bm[r + nx_out * c] = direct
                    && (0..6).any(|j| b_tau_mask[r + NX_BODY * j] && self.g[j + 6 * c] != 0.0);
            }
            if lag.is_some() && kind.lag_out() {
                for j in 0..6 {
                    bm[(NX_BODY + j) + nx_out * c] = self.g[j + 6 * c] != 0.0;
                }
            }
        }
        (am, bm)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The discrete lag against the exact solution of ẇ = (c − w)/T: w(Δt) = c + (w₀ − c)e^{−Δt/T}
    /// and its mean over the step, (1/Δt)∫ = c + (w₀ − c)(T/Δt)(1 − e^{−Δt/T}).
    #[test]
    fn lag_matches_the_first_order_solution() {
        // a short lag (T = Δt, β ≈ 0.63) keeps the exact mean
        let (t, dt) = (0.05, 0.05);
        let l = Lag::new(t, dt).expect("lag");
        let w0 = Vector6::from_element(2.0);
        let c = Vector6::from_element(-1.0);
        // integrate finely
        let steps = 100_000;
        let h = dt / steps as f64;
        let mut w = w0;
        let mut integral = Vector6::zeros();
        for _ in 0..steps {
            let w_mid = w + 0.5 * h * (c - w) / t;
            integral += h * w_mid;
            w += h * (c - w_mid) / t;
        }
        assert!((l.next(&w0, &c) - w).amax() < 1e-9);
        assert!((l.mean(&w0, &c) - integral / dt).amax() < 1e-9);
        assert!(Lag::new(0.0, dt).is_none());
        // a long one (T = 3Δt, β ≈ 0.85) takes the mean as the start value
        let long = Lag::new(0.15, dt).expect("lag");
        assert_eq!(long.beta, 1.0);
        assert!((long.a - (-1.0_f64 / 3.0).exp()).abs() < 1e-15);
    }

    /// The junction stage is the lag stage with the lag rows dropped; a stage beyond is the
    /// instantaneous-thrust model (Ã = A, B̃ = B^τ G), whatever the lag.
    #[test]
    fn truncated_stages_are_the_full_stage_without_the_lag_rows() {
        let nu = 2;
        let g: Vec<f64> = (0..6 * nu).map(|i| 0.1 * i as f64 - 0.3).collect();
        let model = StageModel::new(Lag::new(0.05, 0.05), &g, nu, 3);
        let a = Matrix12::from_fn(|r, c| 1.0 + r as f64 + 0.01 * c as f64);
        let b_tau = Matrix12x6::from_fn(|r, c| 0.5 - 0.1 * r as f64 + c as f64);
        let (mut a_full, mut b_full) = (vec![0.0; 18 * 18], vec![0.0; 18 * nu]);
        model.compose(StageKind::Lag, &a, &b_tau, &mut a_full, &mut b_full);
        let (mut a_j, mut b_j) = (vec![0.0; 12 * 18], vec![0.0; 12 * nu]);
        model.compose(StageKind::LagToBody, &a, &b_tau, &mut a_j, &mut b_j);
        for c in 0..18 {
            for r in 0..12 {
                assert_eq!(a_j[r + 12 * c], a_full[r + 18 * c]);
            }
        }
        for c in 0..nu {
            for r in 0..12 {
                assert_eq!(b_j[r + 12 * c], b_full[r + 18 * c]);
            }
        }
        let (mut a_b, mut b_b) = (vec![0.0; 12 * 12], vec![0.0; 12 * nu]);
        model.compose(StageKind::Body, &a, &b_tau, &mut a_b, &mut b_b);
        assert_eq!(a_b.as_slice(), a.as_slice());
        let gm = nalgebra::DMatrix::from_column_slice(6, nu, &g);
        let bg = nalgebra::DMatrix::from_fn(12, 6, |r, c| b_tau[(r, c)]) * gm;
        for (x, y) in b_b.iter().zip(bg.iter()) {
            assert!((x - y).abs() < 1e-12);
        }
        assert_eq!(
            (0..6).map(|k| model.nx_at(k)).collect::<Vec<_>>(),
            vec![18, 18, 18, 18, 12, 12]
        );
        assert_eq!(
            (0..5).map(|k| model.kind(k)).collect::<Vec<_>>(),
            vec![
                StageKind::Lag,
                StageKind::Lag,
                StageKind::Lag,
                StageKind::LagToBody,
                StageKind::Body
            ]
        );
    }
}
