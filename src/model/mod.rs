//! Fossen 6-DOF equations of motion of the BlueROV2 Heavy (T. I. Fossen, Handbook of Marine Craft
//! Hydrodynamics and Motion Control, Wiley 2011, ch. 2–4, 6 and 8).
//!
//! State x = [ν; η] ∈ R¹²: ν = [u v w p q r] in the body frame (x forward, y starboard, z down),
//! η = [x y z φ θ ψ] in NED with zyx Euler angles. The equations of motion are
//!
//! ```text
//! M_RB ν̇ + C_RB(ν) ν + M_A ν̇_r + C_A(ν_r) ν_r + D(ν_r) ν_r + g(η) = τ + τ_ext,    η̇ = J(η) ν,
//! M = M_RB + M_A,  ν_r = ν − ν_c,  ν̇_c = [ν_c1 × ω; 0]
//! ```
//!
//! ν_c is the current in the body frame of a current that is constant and irrotational in NED
//! (ν_c = [Rᵀ v_c; 0], [`current_body`]); it is held fixed over one step, but its body-frame rate from
//! the vehicle's own rotation is kept (Fossen 2011, §8.3), so a vehicle drifting with the water stays at
//! rest relative to it while it turns. Solved for the acceleration:
//! ν̇ = M⁻¹ (τ + τ_ext − C_RB(ν)ν − C_A(ν_r)ν_r − D(ν_r)ν_r − g(η) + M_A ν̇_c).
//!
//! Layout: [`kinematics`] (R_zyx, T_zyx, J, S), [`kinetics`] (M_RB, C_RB, C_A, D, g, one short function
//! per symbol), `dynamics` (f(x, τ) and its analytic Jacobians), `integrate` (Euler and RK4 steps and
//! the exact Jacobians of those discrete maps). Everything the control loop calls works on static
//! nalgebra matrices and never allocates. Angles in η are not wrapped by a step (the map stays smooth
//! for the MPC's linearisation); use [`wrap_pi`] where a bounded angle is needed.

mod dynamics;
mod integrate;
pub mod kinematics;
pub mod kinetics;

pub use kinematics::{current_body, j, nu_c_dot, rotation_zyx, smtrx, t_zyx, COS_THETA_MIN};
pub use kinetics::{
    c_a, c_rb, coriolis_jacobian, coriolis_wrench, d, damping_jacobian, damping_wrench, g,
    g_jacobian, m2c, m_rb, potential_energy_j,
};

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

/// Everything outside the vehicle that enters f(x, τ), held constant over one step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Environment {
    /// Current velocity ν_c = [v_c; 0] in the body frame (m/s) of a current constant in NED: compute it
    /// with [`current_body`] from the present η at every step. A water current is irrotational (Fossen
    /// 2011, §8.3): only the linear part enters ν_r = ν − ν_c and has the body-frame rate
    /// ν̇_c = [ν_c1 × ω; 0]; an angular part is ignored (the command line refuses one).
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

/// Why a parameter set cannot make a [`Vehicle`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    #[error("mass matrix M = M_RB + M_A is not symmetric positive definite")]
    MassNotPositiveDefinite,
    #[error("{0} is not symmetric")]
    NotSymmetric(&'static str),
    #[error("{field}: {message}")]
    InvalidParameter {
        field: &'static str,
        message: &'static str,
    },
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

/// Wraps an angle to (−π, π].
pub fn wrap_pi(angle_rad: f64) -> f64 {
    let a = (angle_rad + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU);
    if a == 0.0 {
        std::f64::consts::PI
    } else {
        a - std::f64::consts::PI
    }
}

#[cfg(test)]
mod tests {
    use super::wrap_pi;
    use std::f64::consts::PI;

    #[test]
    fn wrap_pi_maps_into_the_half_open_interval() {
        assert_eq!(wrap_pi(PI), PI);
        assert_eq!(wrap_pi(-PI), PI);
        assert!((wrap_pi(1.5 * PI) + 0.5 * PI).abs() < 1e-15);
        assert!((wrap_pi(-7.0 * PI + 0.25) - (PI + 0.25 - 2.0 * PI)).abs() < 1e-12);
        assert!((wrap_pi(0.3) - 0.3).abs() < 1e-15);
    }
}
