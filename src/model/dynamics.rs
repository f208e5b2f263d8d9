//! The continuous dynamics ẋ = f(x, τ) of a [`Vehicle`] and its analytic Jacobians ∂f/∂x, ∂f/∂τ.
//!
//! f(x, τ) = [M⁻¹ (τ + τ_ext − C_RB(ν)ν − C_A(ν_r)ν_r − D(ν_r)ν_r − g(η) + M_A ν̇_c); J(η) ν]
//! (Fossen 2011, §2.2.1 and §8.3; the design note's eq. 18 with the current's body-frame rate kept).
//!
//! The Jacobian is assembled from the partial derivative of each term, term by term:
//!
//! ```text
//! ∂ν̇/∂ν = −M⁻¹ (∂(C_RB ν)/∂ν + ∂(C_A ν_r)/∂ν_r + diag(d_lin + 2 d_quad∘|ν_r|) − M_A ∂ν̇_c/∂ν)
//! ∂ν̇/∂η = −M⁻¹ ∂g/∂η,   ∂η̇/∂ν = J(η),   ∂η̇/∂η = ∂(J(η)ν)/∂η,   ∂ν̇/∂τ = M⁻¹
//! ```
//!
//! ν_c is an input (held over the step), so nothing differentiates through it.

use nalgebra::{SMatrix, Vector6};

use super::kinematics::{eta_dot_jacobian_eta, nu_c_dot, smtrx, EulerTrig};
use super::kinetics::{self, split};
use super::{
    eta, nu, Environment, Matrix12, Matrix12x6, ModelError, State, Vehicle, VehicleParams,
};

/// The current as the model takes it: irrotational (Fossen 2011, §8.3), so only its linear part
/// [v_c; 0] enters ν_r; an angular part in [`Environment::nu_c`] is ignored, as documented there.
fn irrotational(nu_c: &Vector6<f64>) -> Vector6<f64> {
    Vector6::new(nu_c[0], nu_c[1], nu_c[2], 0.0, 0.0, 0.0)
}

/// Relative tolerance for the symmetry of the inertia and added-mass matrices.
const SYMMETRY_RTOL: f64 = 1e-9;

impl Vehicle {
    /// Builds the constant matrices M_RB, M_A, M and M⁻¹. Fails when a parameter is non-finite or
    /// negative where it must not be, when the inertia or M_A is not symmetric (to 1e-9 relative;
    /// they are then symmetrised exactly), or when M = M_RB + M_A is not positive definite.
    pub fn new(mut params: VehicleParams) -> Result<Self, ModelError> {
        check_params(&params)?;
        params.inertia_kg_m2 = symmetric_part(&params.inertia_kg_m2, "inertia_kg_m2")?;
        params.added_mass = symmetric_part(&params.added_mass, "added_mass")?;
        let m_rb = kinetics::m_rb(params.mass_kg, &params.inertia_kg_m2, &params.r_g_m);
        let m_a = params.added_mass;
        let m = m_rb + m_a;
        let m_inv = m
            .cholesky()
            .ok_or(ModelError::MassNotPositiveDefinite)?
            .inverse();
        if !m_inv.iter().all(|v| v.is_finite()) {
            return Err(ModelError::MassNotPositiveDefinite);
        }
        Ok(Self {
            params,
            m_rb,
            m_a,
            m,
            m_inv,
        })
    }

    /// The same vehicle with each DOF's linear and quadratic damping multiplied by `scale` (> 0): a
    /// controller's design model that deliberately assumes less damping than the published set.
    pub fn with_damping_scaled(&self, scale: &Vector6<f64>) -> Result<Self, ModelError> {
        let mut params = self.params.clone();
        params.d_lin.component_mul_assign(scale);
        params.d_quad.component_mul_assign(scale);
        Self::new(params)
    }

    /// The generalised force M ν̇ must balance: τ + τ_ext − C_RB(ν)ν − C_A(ν_r)ν_r − D(ν_r)ν_r − g(η)
    /// + M_A ν̇_c.
    fn net_wrench(
        &self,
        nu: &Vector6<f64>,
        trig: &EulerTrig,
        tau: &Vector6<f64>,
        env: &Environment,
    ) -> Vector6<f64> {
        let p = &self.params;
        let nu_r = nu - irrotational(&env.nu_c);
        tau + env.tau_ext
            - kinetics::coriolis_wrench(&self.m_rb, nu)
            - kinetics::coriolis_wrench(&self.m_a, &nu_r)
            - kinetics::damping_wrench(&p.d_lin, &p.d_quad, &nu_r)
            - kinetics::restoring(p.weight_n, p.buoyancy_n, &p.r_g_m, &p.r_b_m, trig)
            + self.m_a * nu_c_dot(&env.nu_c, nu)
    }

    /// ν̇ = M⁻¹ (τ + τ_ext − C_RB(ν)ν − C_A(ν_r)ν_r − D(ν_r)ν_r − g(η) + M_A ν̇_c).
    pub fn nu_dot(
        &self,
        nu: &Vector6<f64>,
        eta: &Vector6<f64>,
        tau: &Vector6<f64>,
        env: &Environment,
    ) -> Vector6<f64> {
        self.m_inv * self.net_wrench(nu, &EulerTrig::of(eta), tau, env)
    }

    /// ẋ = f(x, τ) = [M⁻¹(τ + τ_ext − C_RB(ν)ν − C_A(ν_r)ν_r − D(ν_r)ν_r − g(η) + M_A ν̇_c); J(η)ν].
    pub fn xdot(&self, x: &State, tau: &Vector6<f64>, env: &Environment) -> State {
        let (nu, eta) = (nu(x), eta(x));
        let trig = EulerTrig::of(&eta);
        let nu_dot = self.m_inv * self.net_wrench(&nu, &trig, tau, env);
        let (nu1, nu2) = split(&nu);
        let p_dot = trig.rotation() * nu1;
        let theta_dot = trig.euler_rate_transform() * nu2;
        let mut xd = State::zeros();
        xd.fixed_rows_mut::<6>(0).copy_from(&nu_dot);
        xd.fixed_rows_mut::<3>(6).copy_from(&p_dot);
        xd.fixed_rows_mut::<3>(9).copy_from(&theta_dot);
        xd
    }

    /// Analytic Jacobians of the continuous dynamics at (x, τ): (∂f/∂x, ∂f/∂τ).
    pub fn jacobians(
        &self,
        x: &State,
        tau: &Vector6<f64>,
        env: &Environment,
    ) -> (Matrix12, Matrix12x6) {
        let _ = tau; // f is affine in τ: ∂f/∂x does not depend on it.
        (self.state_jacobian(x, env), self.input_jacobian())
    }

    /// ∂f/∂x (12×12) at x; see the module doc for the blocks.
    pub fn state_jacobian(&self, x: &State, env: &Environment) -> Matrix12 {
        let (nu, eta) = (nu(x), eta(x));
        let p = &self.params;
        let nu_r = nu - irrotational(&env.nu_c);

        // ∂(net wrench)/∂ν, negated terms first.
        let mut dw_dnu = -(kinetics::coriolis_jacobian(&self.m_rb, &nu)
            + kinetics::coriolis_jacobian(&self.m_a, &nu_r)
            + kinetics::damping_jacobian(&p.d_lin, &p.d_quad, &nu_r));
        // + M_A ∂ν̇_c/∂ν: ν̇_c = [ν_c1 × ω; 0] = [S(ν_c1) ω; 0].
        let s_c = smtrx(&split(&env.nu_c).0);
        let mut dw_domega = dw_dnu.fixed_columns_mut::<3>(3);
        dw_domega += self.m_a.fixed_columns::<3>(0) * s_c;
        let dw_deta = -kinetics::g_jacobian(p.weight_n, p.buoyancy_n, &p.r_g_m, &p.r_b_m, &eta);

        let mut jac = Matrix12::zeros();
        jac.fixed_view_mut::<6, 6>(0, 0)
            .copy_from(&(self.m_inv * dw_dnu));
        jac.fixed_view_mut::<6, 6>(0, 6)
            .copy_from(&(self.m_inv * dw_deta));
        let trig = EulerTrig::of(&eta);
        jac.fixed_view_mut::<6, 6>(6, 0).copy_from(&trig.j());
        jac.fixed_view_mut::<6, 6>(6, 6)
            .copy_from(&eta_dot_jacobian_eta(&trig, &nu));
        jac
    }

    /// ∂f/∂τ = [M⁻¹; 0] (12×6), constant.
    pub fn input_jacobian(&self) -> Matrix12x6 {
        let mut b = Matrix12x6::zeros();
        b.fixed_view_mut::<6, 6>(0, 0).copy_from(&self.m_inv);
        b
    }

    /// Restoring wrench g(η) of this vehicle (Fossen 2011, eq. 4.6).
    pub fn g(&self, eta: &Vector6<f64>) -> Vector6<f64> {
        kinetics::g(
            self.params.weight_n,
            self.params.buoyancy_n,
            &self.params.r_g_m,
            &self.params.r_b_m,
            eta,
        )
    }

    /// The wrench τ that holds the vehicle still at pose η in still water: τ = g(η).
    pub fn trim_wrench(&self, eta: &Vector6<f64>) -> Vector6<f64> {
        self.g(eta)
    }

    /// Inverse dynamics: the τ that gives acceleration `nu_dot` at state x,
    /// τ = M ν̇ + C_RB(ν)ν + C_A(ν_r)ν_r + D(ν_r)ν_r + g(η) − τ_ext − M_A ν̇_c. With ν̇ = 0 it is the
    /// feed-forward that holds a velocity (or, with ν = 0, a pose) against the current and the restoring
    /// forces.
    pub fn inverse_dynamics(
        &self,
        x: &State,
        nu_dot: &Vector6<f64>,
        env: &Environment,
    ) -> Vector6<f64> {
        let (nu, eta) = (nu(x), eta(x));
        self.m * nu_dot - self.net_wrench(&nu, &EulerTrig::of(&eta), &Vector6::zeros(), env)
    }

    /// Kinetic energy ½ νᵀ M ν (J).
    pub fn kinetic_energy_j(&self, nu: &Vector6<f64>) -> f64 {
        0.5 * nu.dot(&(self.m * nu))
    }

    /// Potential energy of weight and buoyancy V(η) (J); see [`kinetics::potential_energy_j`].
    pub fn potential_energy_j(&self, eta: &Vector6<f64>) -> f64 {
        let p = &self.params;
        kinetics::potential_energy_j(p.weight_n, p.buoyancy_n, &p.r_g_m, &p.r_b_m, eta)
    }
}

fn check_params(p: &VehicleParams) -> Result<(), ModelError> {
    let invalid = |field, message| Err(ModelError::InvalidParameter { field, message });
    if !(p.mass_kg.is_finite() && p.mass_kg > 0.0) {
        return invalid("mass_kg", "must be finite and > 0");
    }
    if !p.inertia_kg_m2.iter().all(|v| v.is_finite()) {
        return invalid("inertia_kg_m2", "must be finite");
    }
    if !(p.r_g_m.iter().chain(p.r_b_m.iter()).all(|v| v.is_finite())) {
        return invalid("r_g_m / r_b_m", "must be finite");
    }
    for (field, v) in [("weight_n", p.weight_n), ("buoyancy_n", p.buoyancy_n)] {
        if !(v.is_finite() && v >= 0.0) {
            return invalid(field, "must be finite and >= 0");
        }
    }
    if !p.added_mass.iter().all(|v| v.is_finite()) {
        return invalid("added_mass", "must be finite");
    }
    // Negative damping would feed energy in: D must be dissipative.
    for (field, v) in [("d_lin", &p.d_lin), ("d_quad", &p.d_quad)] {
        if !v.iter().all(|d| d.is_finite() && *d >= 0.0) {
            return invalid(field, "must be finite and >= 0 (D must be dissipative)");
        }
    }
    Ok(())
}

fn is_symmetric<const N: usize>(a: &SMatrix<f64, N, N>) -> bool {
    let scale = a.amax().max(f64::MIN_POSITIVE);
    (a - a.transpose()).amax() <= SYMMETRY_RTOL * scale
}

fn symmetric_part<const N: usize>(
    a: &SMatrix<f64, N, N>,
    name: &'static str,
) -> Result<SMatrix<f64, N, N>, ModelError> {
    if is_symmetric(a) {
        Ok((a + a.transpose()) * 0.5)
    } else {
        Err(ModelError::NotSymmetric(name))
    }
}
