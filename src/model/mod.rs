//! Fossen 6-DOF equations of motion of the BlueROV2 Heavy (Handbook of Marine Craft Hydrodynamics and
//! Motion Control, 2011, ch. 3, 6, 7).
//!
//! State x = [ν; η] ∈ R¹²: ν = [u v w p q r] in the body frame (x forward, y starboard, z down),
//! η = [x y z φ θ ψ] in NED with zyx Euler angles. The equations of motion are
//!
//! ```text
//! M ν̇ + C_RB(ν) ν + C_A(ν_r) ν_r + D(ν_r) ν_r + g(η) = τ + τ_ext,    η̇ = J(η) ν,
//! M = M_RB + M_A,  ν_r = ν − ν_c  (ν_c: current in the body frame, ν̇_c ≈ 0)
//! ```
//!
//! One short function per matrix, named after its symbol. (API contract: bodies being written.)

use nalgebra::{Matrix3, Matrix6, SMatrix, SVector, Vector3, Vector6};

/// x = [ν; η].
pub type State = SVector<f64, 12>;
/// ∂f/∂x (12×12).
pub type Matrix12 = SMatrix<f64, 12, 12>;
/// ∂f/∂τ (12×6).
pub type Matrix12x6 = SMatrix<f64, 12, 6>;

/// Physical parameters of one vehicle, as resolved from a vehicle TOML by `config::vehicle`.
/// Hydrodynamic derivatives are stored as the positive magnitudes the matrices are built from.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleParams {
    pub name: String,
    pub mass_kg: f64,
    /// Inertia about the CO, body axes (kg m²), symmetric positive definite.
    pub inertia_kg_m2: Matrix3<f64>,
    /// Centre of gravity relative to the CO, body frame (m).
    pub r_g_m: Vector3<f64>,
    /// Centre of buoyancy relative to the CO, body frame (m).
    pub r_b_m: Vector3<f64>,
    /// Weight W = m g (N).
    pub weight_n: f64,
    /// Buoyancy B = ρ g ∇ (N).
    pub buoyancy_n: f64,
    /// Added-mass matrix M_A = −[X_u̇ …] (symmetric, positive semi-definite).
    pub added_mass: Matrix6<f64>,
    /// Linear damping magnitudes: D_L = diag(d_lin).
    pub d_lin: Vector6<f64>,
    /// Quadratic damping magnitudes: D_NL(ν_r) = diag(d_quad ∘ |ν_r|).
    pub d_quad: Vector6<f64>,
}

/// Everything outside the vehicle that enters f(x, τ).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Environment {
    /// Current velocity ν_c in the body frame (m/s, rad/s); see [`current_body`].
    pub nu_c: Vector6<f64>,
    /// External wrench τ_ext (tether, contact, modelling error) in the body frame (N, N m).
    pub tau_ext: Vector6<f64>,
}

/// Integration scheme for one step of ẋ = f(x, τ).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Integrator {
    Euler,
    Rk4,
}

/// A vehicle ready to evaluate: parameters plus the constant matrices M_RB, M_A, M and M⁻¹.
#[derive(Debug, Clone)]
pub struct Vehicle {
    pub params: VehicleParams,
    pub m_rb: Matrix6<f64>,
    pub m_a: Matrix6<f64>,
    pub m: Matrix6<f64>,
    pub m_inv: Matrix6<f64>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    #[error("mass matrix M = M_RB + M_A is not symmetric positive definite")]
    MassNotPositiveDefinite,
}

impl Vehicle {
    /// Builds the constant matrices; fails when M is not symmetric positive definite.
    pub fn new(params: VehicleParams) -> Result<Self, ModelError> {
        let _ = params;
        todo!()
    }

    /// ẋ = f(x, τ) = [M⁻¹(τ + τ_ext − C_RB(ν)ν − C_A(ν_r)ν_r − D(ν_r)ν_r − g(η)); J(η)ν].
    pub fn xdot(&self, x: &State, tau: &Vector6<f64>, env: &Environment) -> State {
        let _ = (x, tau, env);
        todo!()
    }

    /// One step of length `dt_s` with τ held constant over the step.
    pub fn step(
        &self,
        x: &State,
        tau: &Vector6<f64>,
        env: &Environment,
        dt_s: f64,
        method: Integrator,
    ) -> State {
        let _ = (x, tau, env, dt_s, method);
        todo!()
    }

    /// Analytic Jacobians of the continuous dynamics at (x, τ): (∂f/∂x, ∂f/∂τ).
    pub fn jacobians(
        &self,
        x: &State,
        tau: &Vector6<f64>,
        env: &Environment,
    ) -> (Matrix12, Matrix12x6) {
        let _ = (x, tau, env);
        todo!()
    }

    /// Jacobians of the discrete map x⁺ = step(x, τ): (A = ∂x⁺/∂x, B = ∂x⁺/∂τ), exact for the chosen
    /// integrator (chain rule through the RK4 stages).
    pub fn discrete_jacobians(
        &self,
        x: &State,
        tau: &Vector6<f64>,
        env: &Environment,
        dt_s: f64,
        method: Integrator,
    ) -> (Matrix12, Matrix12x6) {
        let _ = (x, tau, env, dt_s, method);
        todo!()
    }

    /// Restoring wrench g(η) of this vehicle.
    pub fn g(&self, eta: &Vector6<f64>) -> Vector6<f64> {
        g(
            self.params.weight_n,
            self.params.buoyancy_n,
            &self.params.r_g_m,
            &self.params.r_b_m,
            eta,
        )
    }

    /// Kinetic energy ½ νᵀ M ν (J).
    pub fn kinetic_energy_j(&self, nu: &Vector6<f64>) -> f64 {
        0.5 * nu.dot(&(self.m * nu))
    }
}

/// ν of a state.
pub fn nu(x: &State) -> Vector6<f64> {
    x.fixed_rows::<6>(0).into_owned()
}

/// η of a state.
pub fn eta(x: &State) -> Vector6<f64> {
    x.fixed_rows::<6>(6).into_owned()
}

/// x = [ν; η].
pub fn state(nu: &Vector6<f64>, eta: &Vector6<f64>) -> State {
    let mut x = State::zeros();
    x.fixed_rows_mut::<6>(0).copy_from(nu);
    x.fixed_rows_mut::<6>(6).copy_from(eta);
    x
}

/// Body-frame current ν_c = [Rᵀ v_c; 0] for a current `v_c_ned` (m/s) given in NED.
pub fn current_body(eta: &Vector6<f64>, v_c_ned: &Vector3<f64>) -> Vector6<f64> {
    let _ = (eta, v_c_ned);
    todo!()
}

/// Restoring forces and moments g(η) (Fossen 2011, eq. 4.6), full nonlinear form.
pub fn g(
    weight_n: f64,
    buoyancy_n: f64,
    r_g: &Vector3<f64>,
    r_b: &Vector3<f64>,
    eta: &Vector6<f64>,
) -> Vector6<f64> {
    let _ = (weight_n, buoyancy_n, r_g, r_b, eta);
    todo!()
}

/// Rotation matrix R_zyx(φ, θ, ψ): body → NED.
pub fn rotation_zyx(phi: f64, theta: f64, psi: f64) -> Matrix3<f64> {
    let _ = (phi, theta, psi);
    todo!()
}

/// Euler-rate transform T_zyx(φ, θ): Θ̇ = T ω, guarded near θ = ±90°.
pub fn t_zyx(phi: f64, theta: f64) -> Matrix3<f64> {
    let _ = (phi, theta);
    todo!()
}

/// J(η) = diag(R_zyx, T_zyx).
pub fn j(eta: &Vector6<f64>) -> Matrix6<f64> {
    let _ = eta;
    todo!()
}

/// Wraps an angle to (−π, π].
pub fn wrap_pi(angle_rad: f64) -> f64 {
    let a = (angle_rad + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::TAU / 2.0);
    if a == 0.0 {
        std::f64::consts::PI
    } else {
        a - std::f64::consts::PI
    }
}
