//! PID gains: fixed (the design note's Table 2) or placed on the linearised model at start-up.
//!
//! Each DOF i is treated as the decoupled, linearised second-order plant
//!
//! ```text
//! m_i ÿ + d_i ẏ + k_i y = τ_i
//! m_i = (M_RB + M_A)_ii                      rigid-body plus added inertia
//! d_i = D_L,ii + 2 D_NL,ii |v_i*|            tangent of d_l v + d_q |v| v at the linearisation speed v_i*
//! k_i = ∂g_i/∂η_i at level                  roll, pitch: z_g W − z_b B (0 when g(η) is fed forward)
//! k_ψ = −|a_y − a_x| U²                     yaw: the Munk moment in a flow of relative speed U
//! ```
//!
//! The Munk moment: for a diagonal added mass (a_x, a_y) the yaw row of C_A(ν_r) ν_r is (a_y − a_x) u_r v_r
//! (Fossen 2011, ch. 6), so a vehicle turned by δ from a flow of speed U feels a moment (a_y − a_x) U² δ
//! that turns it further when the flow comes from ahead (a_y > a_x), and the other way from the side: a
//! negative spring of |a_y − a_x| U² in the worst direction. In a 0.3 m/s current it is 0.65 N m/rad on
//! the Wu 2018 set (a_x 5.5, a_y 12.7 kg), more than a yaw loop placed at 1.2 rad/s on its 0.28 kg m²
//! of inertia (0.40 N m/rad). The placement adds it back at the design flow speed `munk_flow_speed_m_s`.
//!
//! Under the PID τ = K_p e + K_i ∫e − K_d ẏ (derivative on the measured velocity) and a constant reference
//! the closed loop has the characteristic polynomial
//!
//! ```text
//! m s³ + (d + K_d) s² + (k + K_p) s + K_i
//! ```
//!
//! Pole placement puts its roots at a damped pair and one real integral pole,
//! (s² + 2ζω_n s + ω_n²)(s + p) with p = α ω_n (α = `integral_pole_fraction`, 0 = no integral action).
//! Matching coefficients (the classic rule of thumb keeps the integral pole about a decade below the pair,
//! α ≈ 0.1, so integral action removes offsets without eating the phase margin):
//!
//! ```text
//! K_p = m (ω_n² + 2ζω_n p) − k
//! K_d = m (2ζω_n + p) − d
//! K_i = m ω_n² p                      (= m ω_n³ α)
//! ```
//!
//! d is the linear damping plus the quadratic damping's tangent at the linearisation speed v*,
//! 2 d₂ |v*|. Quadratic drag damps only while the vehicle moves: at rest only the linear term acts, so
//! K_d is at least what keeps the dominant pair's damping ratio at `rest_damping_ratio` ζ_r there,
//! K_d ≥ m (2ζ_r ω_n + p) − d_lin. Without that floor a vehicle the water brakes hard (ArduSub SITL's yaw:
//! 2 d₂ v* = 1.5 N m s/rad against the 1.0 its loop asks) gets a negative K_d, positive velocity feedback
//! that leaves its hold at rest undamped. K_d and K_p are never negative: where the vehicle's own damping
//! or righting stiffness exceeds what is asked, the gain is 0 and those poles sit deeper than asked.

use nalgebra::{Complex, Matrix3, Vector6};

use crate::model::Vehicle;

/// Names of the six DOFs, for messages and tables.
pub const DOF_NAMES: [&str; 6] = ["surge", "sway", "heave", "roll", "pitch", "yaw"];

/// Gains of the six loops (body DOFs surge, sway, heave, roll, pitch, yaw).
/// Units: K_p N/m or N m/rad, K_i N/(m s) or N m/(rad s), K_d N s/m or N m s/rad.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PidGains {
    pub kp: Vector6<f64>,
    pub ki: Vector6<f64>,
    pub kd: Vector6<f64>,
}

/// Requested closed-loop dynamics per DOF for [`pole_placement`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PolePlacement {
    /// ω_n of the dominant pair (rad/s).
    pub natural_frequency_rad_s: Vector6<f64>,
    /// ζ of the dominant pair.
    pub damping_ratio: Vector6<f64>,
    /// α: the integral pole sits at s = −α ω_n; 0 disables integral action in that DOF.
    pub integral_pole_fraction: Vector6<f64>,
    /// Speed v* at which the quadratic damping is linearised (m/s, rad/s).
    pub linearisation_speed: Vector6<f64>,
    /// ζ_r: the damping ratio the dominant pair keeps at rest, where only the linear damping acts.
    pub rest_damping_ratio: f64,
    /// Relative water speed U (current plus the vehicle's own) at which yaw must keep the requested poles
    /// against the Munk moment's negative stiffness (m/s; 0 leaves it out).
    pub munk_flow_speed_m_s: f64,
}

/// The linearised single-DOF plant m ÿ + d ẏ + k y = τ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DofPlant {
    pub m: f64,
    pub d: f64,
    pub k: f64,
    /// The part of d that acts at rest (the linear damping).
    pub d_rest: f64,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GainError {
    #[error("{dof}: {gain} is not finite: check the vehicle file's mass and damping")]
    NotFinite {
        dof: &'static str,
        gain: &'static str,
    },
}

/// The six linearised DOF plants of `vehicle` (see the module doc). `restoring_fed_forward` removes the
/// restoring stiffness, which the feed-forward g(η) cancels; `munk_flow_speed_m_s` is the flow speed U
/// of yaw's Munk stiffness.
pub fn dof_plants(
    vehicle: &Vehicle,
    linearisation_speed: &Vector6<f64>,
    munk_flow_speed_m_s: f64,
    restoring_fed_forward: bool,
) -> [DofPlant; 6] {
    let p = &vehicle.params;
    // ∂g_4/∂φ = ∂g_5/∂θ = z_g W − z_b B at level (Fossen 2011, eq. 4.6); translation has none.
    let righting = p.r_g_m.z * p.weight_n - p.r_b_m.z * p.buoyancy_n;
    std::array::from_fn(|i| DofPlant {
        m: vehicle.m[(i, i)],
        d: p.d_lin[i] + 2.0 * p.d_quad[i] * linearisation_speed[i].abs(),
        k: match i {
            3 | 4 if !restoring_fed_forward => righting,
            5 => -munk_stiffness(p, munk_flow_speed_m_s),
            _ => 0.0,
        },
        d_rest: p.d_lin[i],
    })
}

/// |a_y − a_x| U²: the Munk moment's negative yaw stiffness in the worst flow direction (N m/rad).
pub fn munk_stiffness(p: &crate::model::VehicleParams, flow_speed_m_s: f64) -> f64 {
    (p.added_mass[(1, 1)] - p.added_mass[(0, 0)]).abs() * flow_speed_m_s * flow_speed_m_s
}

/// Gains that put each DOF's closed-loop poles at the requested places (formula in the module doc).
pub fn pole_placement(plants: &[DofPlant; 6], spec: &PolePlacement) -> Result<PidGains, GainError> {
    let mut gains = PidGains {
        kp: Vector6::zeros(),
        ki: Vector6::zeros(),
        kd: Vector6::zeros(),
    };
    for (i, plant) in plants.iter().enumerate() {
        let omega = spec.natural_frequency_rad_s[i];
        let zeta = spec.damping_ratio[i];
        let p = spec.integral_pole_fraction[i] * omega;
        // The righting stiffness k alone may already be stiffer than asked: no spring is then added.
        let kp = (plant.m * (omega * omega + 2.0 * zeta * omega * p) - plant.k).max(0.0);
        let on_tangent = plant.m * (2.0 * zeta * omega + p) - plant.d;
        let at_rest = plant.m * (2.0 * spec.rest_damping_ratio * omega + p) - plant.d_rest;
        let kd = on_tangent.max(at_rest).max(0.0);
        let ki = plant.m * omega * omega * p;
        for (gain, value) in [("K_p", kp), ("K_d", kd)] {
            if !value.is_finite() {
                return Err(GainError::NotFinite {
                    dof: DOF_NAMES[i],
                    gain,
                });
            }
        }
        gains.kp[i] = kp;
        gains.kd[i] = kd;
        gains.ki[i] = ki;
    }
    Ok(gains)
}

/// Roots of the closed-loop characteristic polynomial m s³ + (d + K_d) s² + (k + K_p) s + K_i of one DOF,
/// as eigenvalues of its companion matrix (independent of how the gains were chosen).
pub fn closed_loop_poles(plant: &DofPlant, kp: f64, ki: f64, kd: f64) -> [Complex<f64>; 3] {
    let a2 = (plant.d + kd) / plant.m;
    let a1 = (plant.k + kp) / plant.m;
    let a0 = ki / plant.m;
    let companion = Matrix3::new(0.0, 1.0, 0.0, 0.0, 0.0, 1.0, -a0, -a1, -a2);
    let ev = companion.complex_eigenvalues();
    [ev[0], ev[1], ev[2]]
}
