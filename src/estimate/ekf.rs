//! The extended Kalman filter over x = [ν; η] with the kinematic process model
//!
//! ```text
//! ν̇ = w,   w ~ white, E[w wᵀ] = diag(q_lin I₃, q_ang I₃) δ(t)      (body-velocity random walk)
//! η̇ = J(η) ν = [R_zyx(Θ) v; T_zyx(φ, θ) ω]                          (exact kinematics)
//! ```
//!
//! The mean is advanced by RK4 on η̇ = J(η)ν with ν held (the random walk's mean is constant); the
//! covariance by the second-order transition Φ ≈ I + F h + (F h)²/2 of the Jacobian
//! F = ∂f/∂x = [[0, 0], [J(η), ∂(J(η)ν)/∂η]] and the discretised noise
//! Q_d = Q h + (F Q + Q Fᵀ) h²/2 + F Q Fᵀ h³/3 (Van Loan to third order), so position
//! uncertainty grows as q t³/3 when only velocity is known. Corrections use the Joseph form, which
//! keeps P symmetric positive semi-definite under rounding. Everything is static-size: no heap.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3, Vector6};

use crate::model::kinematics::{self, EulerTrig};
use crate::model::{self, Matrix12, State};

/// Index of each state in x = [u v w p q r x y z φ θ ψ].
pub mod idx {
    pub const U: usize = 0;
    pub const V: usize = 1;
    pub const W: usize = 2;
    pub const P: usize = 3;
    pub const Q: usize = 4;
    pub const R: usize = 5;
    pub const X: usize = 6;
    pub const Y: usize = 7;
    pub const Z: usize = 8;
    pub const PHI: usize = 9;
    pub const THETA: usize = 10;
    pub const PSI: usize = 11;
}

/// Largest variance kept for a position (m²): an unobserved x, y or z stops growing here, so a later
/// first measurement meets a large but well-conditioned P (gain ≈ 1 without cancellation to garbage).
pub const POSITION_VARIANCE_MAX_M2: f64 = 1.0e6;
/// Largest variance kept for an angle (rad²): beyond π² an angle is simply unknown.
pub const ANGLE_VARIANCE_MAX_RAD2: f64 = std::f64::consts::PI * std::f64::consts::PI;

/// Longest internal prediction step (s); longer intervals are split.
const STEP_MAX_S: f64 = 0.05;
/// Most sub-steps in one prediction; a long silence is crossed in coarser steps (everything is
/// then stale and invalid anyway) rather than with unbounded work.
const STEPS_MAX: usize = 40;

/// Filter mean and covariance, and the variance bound of each state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ekf {
    pub x: State,
    pub p: Matrix12,
    /// Bound on each variance: what "unknown" means for that state. For the velocities it is the
    /// square of the sanity speed limit, so an unobserved u cannot leak an absurd variance into z
    /// through a small pitch (ż = −sin θ u + …).
    pub var_max: State,
}

/// Variance bounds for speeds up to `speed_max_m_s` and rates up to `rate_max_rad_s`.
pub fn variance_bounds(speed_max_m_s: f64, rate_max_rad_s: f64) -> State {
    let mut b = State::zeros();
    for i in 0..3 {
        b[idx::U + i] = speed_max_m_s * speed_max_m_s;
        b[idx::P + i] = rate_max_rad_s * rate_max_rad_s;
        b[idx::X + i] = POSITION_VARIANCE_MAX_M2;
        b[idx::PHI + i] = ANGLE_VARIANCE_MAX_RAD2;
    }
    b
}

/// ∂R_zyx/∂φ, ∂R_zyx/∂θ, ∂R_zyx/∂ψ. With R = R_z(ψ) R_y(θ) R_x(φ) and d/dα R_k(α) = [e_k]× R_k(α):
/// ∂R/∂φ = R [e₁]×, ∂R/∂θ = R_z [e₂]× R_zᵀ R, ∂R/∂ψ = [e₃]× R.
pub fn rotation_zyx_partials(phi: f64, theta: f64, psi: f64) -> [Matrix3<f64>; 3] {
    let r = model::rotation_zyx(phi, theta, psi);
    let r_z = model::rotation_zyx(0.0, 0.0, psi);
    [
        r * model::smtrx(&Vector3::x()),
        r_z * model::smtrx(&Vector3::y()) * r_z.transpose() * r,
        model::smtrx(&Vector3::z()) * r,
    ]
}

/// η̇ = J(η) ν.
fn eta_dot(eta: &Vector6<f64>, nu: &Vector6<f64>) -> Vector6<f64> {
    model::j(eta) * nu
}

/// ∂(J(η) ν)/∂η (6×6): only the angle columns are non-zero. This is the vehicle model's own derivative
/// (with its guard on cos θ near ±90°), so the filter linearises exactly the kinematics it integrates.
pub fn kinematics_jacobian_eta(eta: &Vector6<f64>, nu: &Vector6<f64>) -> SMatrix<f64, 6, 6> {
    kinematics::eta_dot_jacobian_eta(&EulerTrig::of(eta), nu)
}

/// F = ∂f/∂x of the kinematic process model.
fn process_jacobian(x: &State) -> Matrix12 {
    let nu = model::nu(x);
    let eta = model::eta(x);
    let mut f = Matrix12::zeros();
    f.fixed_view_mut::<6, 6>(6, 0).copy_from(&model::j(&eta));
    f.fixed_view_mut::<6, 6>(6, 6)
        .copy_from(&kinematics_jacobian_eta(&eta, &nu));
    f
}

/// One RK4 step of η̇ = J(η)ν with ν constant.
fn eta_rk4(eta: &Vector6<f64>, nu: &Vector6<f64>, h: f64) -> Vector6<f64> {
    let k1 = eta_dot(eta, nu);
    let k2 = eta_dot(&(eta + k1 * (h / 2.0)), nu);
    let k3 = eta_dot(&(eta + k2 * (h / 2.0)), nu);
    let k4 = eta_dot(&(eta + k3 * h), nu);
    eta + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0)
}

/// Wraps φ, θ, ψ of a state onto (−π, π].
pub fn wrap_angles(x: &mut State) {
    for i in idx::PHI..=idx::PSI {
        x[i] = model::wrap_pi(x[i]);
    }
}

impl Ekf {
    /// Mean zero, every variance at its bound: nothing known.
    pub fn unknown(var_max: State) -> Self {
        Self {
            x: State::zeros(),
            p: Matrix12::from_diagonal(&var_max),
            var_max,
        }
    }

    /// Both mean and covariance finite.
    pub fn is_finite(&self) -> bool {
        self.x.iter().all(|v| v.is_finite()) && self.p.iter().all(|v| v.is_finite())
    }

    /// Advances by `dt_s` under the process model; `q_nu` holds the spectral densities of ν̇.
    pub fn predict(&mut self, dt_s: f64, q_nu: &Vector6<f64>) {
        if dt_s.is_nan() || dt_s <= 0.0 {
            return;
        }
        let steps = ((dt_s / STEP_MAX_S).ceil() as usize).clamp(1, STEPS_MAX);
        let h = dt_s / steps as f64;
        for _ in 0..steps {
            self.predict_step(h, q_nu);
        }
    }

    fn predict_step(&mut self, h: f64, q_nu: &Vector6<f64>) {
        let f = process_jacobian(&self.x);
        let fh = f * h;
        let phi = Matrix12::identity() + fh + fh * fh * 0.5;

        let mut q = Matrix12::zeros();
        for i in 0..6 {
            q[(i, i)] = q_nu[i];
        }
        let fq = f * q;
        let q_d =
            q * h + (fq + fq.transpose()) * (h * h / 2.0) + fq * f.transpose() * (h * h * h / 3.0);

        let nu = model::nu(&self.x);
        let eta = eta_rk4(&model::eta(&self.x), &nu, h);
        self.x.fixed_rows_mut::<6>(6).copy_from(&eta);
        wrap_angles(&mut self.x);

        self.p = phi * self.p * phi.transpose() + q_d;
        self.condition_covariance();
    }

    /// Symmetrises P and caps each variance at its bound by the congruence D P D (D diagonal),
    /// which keeps P positive semi-definite and its correlations unchanged.
    fn condition_covariance(&mut self) {
        self.p = (self.p + self.p.transpose()) * 0.5;
        for i in 0..12 {
            let var = self.p[(i, i)];
            let var_max = self.var_max[i];
            if var > var_max {
                let s = (var_max / var).sqrt();
                for k in 0..12 {
                    self.p[(i, k)] *= s;
                    self.p[(k, i)] *= s;
                }
            }
        }
    }

    /// Kalman correction with innovation `y = z − h(x)`, Jacobian `h = ∂h/∂x` and independent
    /// measurement noise variances `r_var`. Returns `false` (and changes nothing) when the innovation
    /// covariance is not positive definite or the result would not be finite.
    pub fn correct<const M: usize>(
        &mut self,
        y: &SVector<f64, M>,
        h: &SMatrix<f64, M, 12>,
        r_var: &SVector<f64, M>,
    ) -> bool {
        let r = SMatrix::<f64, M, M>::from_diagonal(r_var);
        let p_ht = self.p * h.transpose();
        let s = h * p_ht + r;
        let Some(chol) = s.cholesky() else {
            return false;
        };
        // K = P Hᵀ S⁻¹ = (S⁻¹ H P)ᵀ, P and S symmetric.
        let k = chol.solve(&p_ht.transpose()).transpose();
        let mut x = self.x + k * y;
        wrap_angles(&mut x);
        let i_kh = Matrix12::identity() - k * h;
        let p = i_kh * self.p * i_kh.transpose() + k * r * k.transpose();
        let next = Ekf { x, p, ..*self };
        if !next.is_finite() {
            return false;
        }
        *self = next;
        self.condition_covariance();
        true
    }

    /// Normalised innovation squared yᵀ S⁻¹ y, S = H P Hᵀ + R: χ² with M degrees of freedom when
    /// the filter is consistent; `None` when S is not positive definite.
    pub fn nis<const M: usize>(
        &self,
        y: &SVector<f64, M>,
        h: &SMatrix<f64, M, 12>,
        r_var: &SVector<f64, M>,
    ) -> Option<f64> {
        let s = h * self.p * h.transpose() + SMatrix::<f64, M, M>::from_diagonal(r_var);
        let chol = s.cholesky()?;
        let d2 = y.dot(&chol.solve(y));
        d2.is_finite().then(|| d2.max(0.0))
    }

    /// Mahalanobis distance √(yᵀ S⁻¹ y) of an innovation; `None` when S is not positive definite.
    pub fn mahalanobis<const M: usize>(
        &self,
        y: &SVector<f64, M>,
        h: &SMatrix<f64, M, 12>,
        r_var: &SVector<f64, M>,
    ) -> Option<f64> {
        self.nis(y, h, r_var).map(f64::sqrt)
    }

    /// Sets states `i..i+n` to `values` with variance `var`, uncorrelated with everything else: a
    /// fresh start of those states (e.g. the horizontal position on a new reference frame).
    pub fn reinitialise(&mut self, i: usize, values: &[f64], var: f64) {
        for (k, &v) in values.iter().enumerate() {
            let s = i + k;
            self.x[s] = v;
            for c in 0..12 {
                self.p[(s, c)] = 0.0;
                self.p[(c, s)] = 0.0;
            }
            self.p[(s, s)] = var;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Central difference of a matrix-valued function of one angle.
    fn numeric(f: impl Fn(f64) -> Matrix3<f64>, a: f64) -> Matrix3<f64> {
        let h = 1e-6;
        (f(a + h) - f(a - h)) / (2.0 * h)
    }

    #[test]
    fn rotation_partials_match_finite_differences() {
        let (phi, theta, psi) = (0.3, -0.4, 2.5);
        let d = rotation_zyx_partials(phi, theta, psi);
        let n = [
            numeric(|a| model::rotation_zyx(a, theta, psi), phi),
            numeric(|a| model::rotation_zyx(phi, a, psi), theta),
            numeric(|a| model::rotation_zyx(phi, theta, a), psi),
        ];
        for k in 0..3 {
            assert!((d[k] - n[k]).amax() < 1e-8, "k={k}: {} vs {}", d[k], n[k]);
        }
    }

    /// Central differences of η ↦ J(η) ν.
    fn numeric_kinematics_jacobian(eta: &Vector6<f64>, nu: &Vector6<f64>) -> SMatrix<f64, 6, 6> {
        let h = 1e-7;
        SMatrix::<f64, 6, 6>::from_fn(|r, c| {
            let (mut ep, mut em) = (*eta, *eta);
            ep[c] += h;
            em[c] -= h;
            (eta_dot(&ep, nu)[r] - eta_dot(&em, nu)[r]) / (2.0 * h)
        })
    }

    #[test]
    fn kinematics_jacobian_matches_finite_differences() {
        let nu = Vector6::new(0.4, -0.3, 0.2, 0.5, -0.6, 0.7);
        let eta = Vector6::new(1.0, 2.0, 3.0, -0.7, 0.5, 2.5);
        let (d, n) = (
            kinematics_jacobian_eta(&eta, &nu),
            numeric_kinematics_jacobian(&eta, &nu),
        );
        assert!((d - n).amax() < 1e-7, "{d} vs {n}");
    }

    #[test]
    fn kinematics_jacobian_matches_inside_the_gimbal_guard() {
        // 0.02° from vertical: T is evaluated with the clamped cos θ; its derivative must match.
        let nu = Vector6::new(0.4, -0.3, 0.2, 0.5, -0.6, 0.7);
        let eta = Vector6::new(
            0.0,
            0.0,
            0.0,
            0.4,
            std::f64::consts::FRAC_PI_2 - 3.5e-4,
            1.0,
        );
        let (d, n) = (
            kinematics_jacobian_eta(&eta, &nu),
            numeric_kinematics_jacobian(&eta, &nu),
        );
        assert!((d - n).amax() < 1e-3 * n.amax().max(1.0), "{d} vs {n}");
    }

    #[test]
    fn correction_is_a_weighted_mean() {
        // Scalar case: prior N(0, 4), measurement 3 with variance 1 → posterior mean 2.4, variance 0.8.
        let mut ekf = Ekf::unknown(State::repeat(100.0));
        ekf.p = Matrix12::identity() * 4.0;
        let mut h = SMatrix::<f64, 1, 12>::zeros();
        h[idx::Z] = 1.0;
        assert!(ekf.correct(
            &SVector::<f64, 1>::new(3.0),
            &h,
            &SVector::<f64, 1>::new(1.0)
        ));
        assert!((ekf.x[idx::Z] - 2.4).abs() < 1e-12);
        assert!((ekf.p[(idx::Z, idx::Z)] - 0.8).abs() < 1e-12);
    }

    #[test]
    fn constant_velocity_variance_grows_as_t_cubed() {
        // Level, ψ = 0: x = ∫u, u a random walk with density q: var(x) = q t³/3 from a known start.
        let mut ekf = Ekf {
            x: State::zeros(),
            p: Matrix12::zeros(),
            var_max: State::repeat(1e9),
        };
        let q = 0.2;
        let mut q_nu = Vector6::zeros();
        q_nu[idx::U] = q;
        let t = 2.0;
        ekf.predict(t, &q_nu);
        let expected = q * t * t * t / 3.0;
        assert!((ekf.p[(idx::X, idx::X)] - expected).abs() < 1e-9 * expected.max(1.0));
        assert!((ekf.p[(idx::U, idx::U)] - q * t).abs() < 1e-12);
    }
}
