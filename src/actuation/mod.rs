//! The actuation chain τ → f → f_sat → PWM[8] (the design note's Table 1, done properly).
//!
//! Thruster geometry (position r_i, unit direction d_i, ArduSub output channel) comes from `config/`;
//! the thruster configuration matrix B (6×8) is computed from it as columns [d_i; r_i × d_i]. Internal
//! thruster order is output-channel order: index k drives ArduSub output channel k + 1.
//! (API contract: bodies being written.)

use nalgebra::{SMatrix, SVector, Vector3, Vector6};

pub type Matrix6x8 = SMatrix<f64, 6, 8>;
pub type Matrix8x6 = SMatrix<f64, 8, 6>;
pub type Vector8 = SVector<f64, 8>;

/// Number of thrusters on the Heavy.
pub const N_THRUSTERS: usize = 8;
/// Neutral pulse width: zero thrust (µs).
pub const NEUTRAL_PWM_US: u16 = 1500;
/// Output range of the ESCs (µs).
pub const PWM_MIN_US: u16 = 1100;
pub const PWM_MAX_US: u16 = 1900;

/// One thruster as mounted.
#[derive(Debug, Clone, PartialEq)]
pub struct Thruster {
    pub name: String,
    /// Position relative to the CO, body frame (m).
    pub position_m: Vector3<f64>,
    /// Unit direction of positive thrust, body frame.
    pub direction: Vector3<f64>,
    /// ArduSub output channel 1..8.
    pub channel: u8,
}

/// The eight thrusters, sorted by output channel.
#[derive(Debug, Clone, PartialEq)]
pub struct ThrusterGeometry {
    pub thrusters: Vec<Thruster>,
}

/// Thrust a T200 can give at the present voltage: `max_forward_n` > 0, `max_reverse_n` < 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThrustLimits {
    pub max_forward_n: f64,
    pub max_reverse_n: f64,
}

impl ThrustLimits {
    /// Per-thruster lower bound vector (N).
    pub fn lower(&self) -> Vector8 {
        Vector8::from_element(self.max_reverse_n)
    }
    /// Per-thruster upper bound vector (N).
    pub fn upper(&self) -> Vector8 {
        Vector8::from_element(self.max_forward_n)
    }
}

/// B = [d_i; r_i × d_i] column by column (6×8).
pub fn thruster_matrix(geometry: &ThrusterGeometry) -> Matrix6x8 {
    let _ = geometry;
    todo!()
}

/// Allocation strategy (config `allocation.strategy`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Strategy {
    /// f = Bᵀ(BBᵀ)⁻¹τ, then clip to the limits (the design note's chain).
    PseudoInverse,
    /// The f within the limits that best achieves τ (box-constrained weighted least squares).
    Constrained,
}

/// Result of one allocation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Allocation {
    /// Thruster forces within the limits (N), channel order.
    pub forces_n: Vector8,
    /// B f: the wrench these forces actually produce (N, N m).
    pub achieved_wrench: Vector6<f64>,
    /// True when any limit was active (the requested τ could not be produced exactly).
    pub saturated: bool,
}

/// Allocates body wrenches to thruster forces. Holds B and its pseudo-inverse; no allocation per call.
#[derive(Debug, Clone)]
pub struct Allocator {
    pub b: Matrix6x8,
    pub b_pinv: Matrix8x6,
    pub strategy: Strategy,
}

impl Allocator {
    /// Fails when B has rank < 6.
    pub fn new(geometry: &ThrusterGeometry, strategy: Strategy) -> Result<Self, ActuationError> {
        let _ = (geometry, strategy);
        todo!()
    }

    /// Thruster forces for the wrench `tau` within `limits`.
    pub fn allocate(&self, tau: &Vector6<f64>, limits: &ThrustLimits) -> Allocation {
        let _ = (tau, limits);
        todo!()
    }
}

/// Blue Robotics' published T200 thrust curves (bollard thrust vs PWM at 10..20 V), in newtons.
#[derive(Debug, Clone)]
pub struct T200Curves {
    _private: (),
}

impl T200Curves {
    /// Thrust (N) at `pwm_us` and battery `voltage_v` (clamped to the tabulated 10..20 V).
    pub fn force_n(&self, pwm_us: f64, voltage_v: f64) -> f64 {
        let _ = (pwm_us, voltage_v);
        todo!()
    }

    /// PWM (µs, 1100..1900) that gives `force_n` at `voltage_v`; exactly 1500 for zero force.
    pub fn pwm_us(&self, force_n: f64, voltage_v: f64) -> u16 {
        let _ = (force_n, voltage_v);
        todo!()
    }

    /// Supply current (A) at `pwm_us` and `voltage_v` (the tables' current column).
    pub fn current_a(&self, pwm_us: f64, voltage_v: f64) -> f64 {
        let _ = (pwm_us, voltage_v);
        todo!()
    }

    /// Max forward and max reverse thrust at `voltage_v`.
    pub fn limits(&self, voltage_v: f64) -> ThrustLimits {
        let _ = voltage_v;
        todo!()
    }
}

/// One pass of the chain: τ → forces within the limits at `voltage_v` → eight PWMs (channel order).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    pub allocation: Allocation,
    pub pwm_us: [u16; N_THRUSTERS],
}

/// The whole actuation stage: allocator plus T200 curves.
#[derive(Debug, Clone)]
pub struct Actuation {
    pub allocator: Allocator,
    pub curves: T200Curves,
}

impl Actuation {
    /// τ → f → f_sat → PWM[8] at the measured battery voltage.
    pub fn command(&self, tau: &Vector6<f64>, voltage_v: f64) -> Command {
        let _ = (tau, voltage_v);
        todo!()
    }

    /// Forces already within limits (e.g. from the MPC) → eight PWMs.
    pub fn pwm_for_forces(&self, forces_n: &Vector8, voltage_v: f64) -> [u16; N_THRUSTERS] {
        let _ = (forces_n, voltage_v);
        todo!()
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ActuationError {
    #[error("thruster matrix B has rank {rank} < 6: the geometry cannot produce every wrench")]
    RankDeficient { rank: usize },
}
