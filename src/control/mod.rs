//! Controllers: a reference generator, a PID bank and a real-time-iteration MPC. Both controllers
//! take the state estimate and a reference and return a desired body wrench τ_des (the MPC also its
//! feasible thruster forces); both then go through the one actuation chain.
//!
//! - [`reference`]: setpoint or waypoints → a smooth, feasible trajectory, sampled at any time.
//! - [`gains`]: PID gains, fixed or placed on the linearised model.
//! - [`robust`]: the natural frequency per DOF that keeps an uncertainty set of plants damped.
//! - [`pid`]: the PID bank with allocation-driven anti-windup.
//! - [`disturbance`]: the disturbance observer both controllers use (offset-free action).
//! - [`mpc`]: the real-time-iteration MPC on clarabel.
//! - [`effectiveness`]: the online estimate of thrust per newton the MPC's forces are scaled by.
//! - [`chatter`]: the oscillation guard: a DOF whose commanded wrench chatters is taken as stronger.

pub mod chatter;
pub mod disturbance;
pub mod effectiveness;
pub mod gains;
pub mod mpc;
pub mod pid;
pub mod reference;
pub mod robust;

use nalgebra::{Vector3, Vector6};

use crate::actuation::Vector8;

/// A pose setpoint in NED: position and yaw; roll and pitch are held level.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    pub x_m: f64,
    pub y_m: f64,
    pub z_m: f64,
    pub yaw_rad: f64,
}

/// One sample of the reference trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RefPoint {
    /// Desired pose η_ref = [x y z φ θ ψ] (NED, rad); ψ unwrapped along a trajectory is allowed,
    /// every consumer compares yaw on the circle.
    pub eta: Vector6<f64>,
    /// Desired body velocity ν_ref (feed-forward; zero when holding).
    pub nu: Vector6<f64>,
}

impl RefPoint {
    /// The reference's linear velocity in NED, R(η_ref) ν_ref (m/s).
    pub fn velocity_ned(&self) -> Vector3<f64> {
        let e = &self.eta;
        crate::model::rotation_zyx(e[3], e[4], e[5]) * self.nu.fixed_rows::<3>(0)
    }
}

/// What a controller hands to the actuation chain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOutput {
    /// Desired body wrench τ_des (N, N m).
    pub tau: Vector6<f64>,
    /// Thruster forces (N) when the controller already chose feasible ones (the MPC); `None` → allocate τ.
    pub forces_n: Option<Vector8>,
}
