//! The actuation chain τ → f → f_sat → PWM[8] (the design note's Table 1, done properly).
//!
//! Thruster geometry (position r_i, unit direction d_i, ArduSub output channel) comes from `config/`;
//! the thruster configuration matrix B (6×8) is computed from it as columns [d_i; r_i × d_i]
//! ([`geometry`]). Internal thruster order is output-channel order: index k drives ArduSub output
//! channel k + 1. [`allocate`] turns a wrench into eight forces within the thrusters' present limits,
//! [`t200`] turns forces into pulse widths (and back, for the plant) from Blue Robotics' published
//! curves at the measured battery voltage. [`bias`] adds a preload in B's null space that keeps each
//! thruster off its dead band while its group is quiet. [`Actuation::command`] is the whole chain in
//! one call.

pub mod allocate;
pub mod bias;
pub mod geometry;
pub mod t200;

pub use allocate::{Allocation, Allocator, ConstrainedSettings, Strategy};
pub use bias::{BiasSettings, ThrustBias};
pub use geometry::{thruster_matrix, Thruster, ThrusterGeometry};
pub use t200::{CurvesAt, T200Curves, T200Table};

use nalgebra::{SMatrix, SVector, Vector6};

pub type Matrix6x8 = SMatrix<f64, 6, 8>;
pub type Matrix8x6 = SMatrix<f64, 8, 6>;
/// B's null-space basis N (8×2), one direction per column.
pub type Matrix8x2 = SMatrix<f64, 8, 2>;
pub type Vector8 = SVector<f64, 8>;

/// Number of thrusters on the Heavy.
pub const N_THRUSTERS: usize = 8;
/// Neutral pulse width: zero thrust (µs).
pub const NEUTRAL_PWM_US: u16 = 1500;
/// Output range of the ESCs (µs).
pub const PWM_MIN_US: u16 = 1100;
pub const PWM_MAX_US: u16 = 1900;

/// Eight neutral pulses.
pub const ALL_NEUTRAL_US: [u16; N_THRUSTERS] = [NEUTRAL_PWM_US; N_THRUSTERS];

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

/// One pass of the chain: τ → forces within the limits at `voltage_v` → eight PWMs (channel order).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// The forces that produce the wrench (what controllers account for).
    pub allocation: Allocation,
    /// Those forces plus the null-space bias: what the thrusters are asked for (B of both is equal).
    /// The bias keeps state (each thruster's side), so the chain is `&mut` and one per set of thrusters.
    pub applied_n: Vector8,
    pub pwm_us: [u16; N_THRUSTERS],
}

impl Command {
    /// All thrusters neutral, flagged saturated (nothing of the request was produced).
    pub fn neutral() -> Self {
        Self {
            allocation: Allocation {
                forces_n: Vector8::zeros(),
                achieved_wrench: Vector6::zeros(),
                saturated: true,
            },
            applied_n: Vector8::zeros(),
            pwm_us: ALL_NEUTRAL_US,
        }
    }
}

/// The whole actuation stage: allocator, null-space bias and T200 curves.
#[derive(Debug, Clone)]
pub struct Actuation {
    pub allocator: Allocator,
    pub bias: ThrustBias,
    pub curves: T200Curves,
}

impl Actuation {
    /// τ → f → f_sat → PWM[8] at the measured battery voltage: the limits at that voltage bound the
    /// allocation, the same curve turns the forces into pulses. A non-finite τ or voltage gives
    /// [`Command::neutral`], never a NaN on the wire.
    pub fn command(&mut self, tau: &Vector6<f64>, voltage_v: f64) -> Command {
        if !voltage_v.is_finite() || !tau.iter().all(|x| x.is_finite()) {
            self.bias.reset();
            return Command::neutral();
        }
        let curves = self.curves.at_voltage(voltage_v);
        let limits = curves.limits();
        let allocation = self.allocator.allocate(tau, &limits);
        let applied_n = self.bias.apply(&allocation.forces_n, &limits);
        Command {
            allocation,
            applied_n,
            pwm_us: pwm_for(&curves, &applied_n),
        }
    }

    /// Forces already within limits (e.g. from the MPC) → bias → eight PWMs. Forces beyond the limits
    /// give the extreme PWM; a non-finite force or voltage makes all eight neutral.
    pub fn pwm_for_forces(&mut self, forces_n: &Vector8, voltage_v: f64) -> [u16; N_THRUSTERS] {
        if !voltage_v.is_finite() || !forces_n.iter().all(|f| f.is_finite()) {
            self.bias.reset();
            return ALL_NEUTRAL_US;
        }
        let curves = self.curves.at_voltage(voltage_v);
        pwm_for(&curves, &self.bias.apply(forces_n, &curves.limits()))
    }

    /// The thrust limits at `voltage_v` (what the allocation and the MPC must respect).
    pub fn limits(&self, voltage_v: f64) -> ThrustLimits {
        self.curves.limits(voltage_v)
    }
}

fn pwm_for(curves: &CurvesAt<'_>, forces_n: &Vector8) -> [u16; N_THRUSTERS] {
    std::array::from_fn(|k| curves.pwm_us(forces_n[k]))
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ActuationError {
    #[error("thruster matrix B has rank {rank} < 6: the geometry cannot produce every wrench")]
    RankDeficient { rank: usize },
    #[error("{count} thrusters given, need exactly {N_THRUSTERS} (one per output channel 1..8)")]
    ThrusterCount { count: usize },
    #[error("thruster {name}: channel {channel} is outside 1..{N_THRUSTERS}")]
    ChannelOutOfRange { name: String, channel: u8 },
    #[error("thrusters {first} and {second} both use channel {channel}")]
    DuplicateChannel {
        channel: u8,
        first: String,
        second: String,
    },
    #[error("thruster {name}: position is not finite or effectiveness is not > 0")]
    NotFinite { name: String },
    #[error("thruster {name}: direction has norm {norm}, must be a unit vector")]
    NotUnitDirection { name: String, norm: f64 },
    #[error("allocation settings out of range: weights and regularisation must be finite and > 0, iterations ≥ 1")]
    BadSettings,
    #[error("T200 table at {voltage_v} V: {message}")]
    BadT200Table { voltage_v: f64, message: String },
}
