//! Thruster geometry and the thruster configuration matrix B (Fossen 2011, §11.2.1).
//!
//! A thruster at r_i (body frame, from the CO) pushing with force f_i along the unit vector d_i adds the
//! wrench f_i [d_i; r_i × d_i] to τ, so τ = B f with B's column i equal to [d_i; r_i × d_i]. B is built
//! from the configured positions and directions, never typed in. Columns are in ArduSub output-channel
//! order: column k is the thruster wired to output k + 1. A thruster's `effectiveness` η scales its column:
//! f_i is then the T200 tables' force at the PWM, and η f_i what the water returns (τ = B diag(η) f), so
//! the allocation, the MPC and the plant all see the same corrected B.

use super::{ActuationError, Matrix6x8, N_THRUSTERS};
use nalgebra::{Vector3, Vector6};

/// Tolerance on |‖d‖ − 1| for a thruster direction to count as a unit vector.
pub const UNIT_DIRECTION_TOLERANCE: f64 = 1e-6;

/// Singular values of B below this fraction of the largest count as zero when finding its rank.
pub const RANK_TOLERANCE: f64 = 1e-6;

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
    /// Delivered thrust over the T200 tables' thrust at the same PWM and voltage (1 = as published).
    /// A fouled or guarded propeller, a different thruster or a plant like ArduSub SITL differ;
    /// `rovctl identify` fits it per thruster group.
    pub effectiveness: f64,
}

impl Thruster {
    /// This thruster's column of B: the wrench of one newton of *table* thrust, η [d; r × d].
    pub fn unit_wrench(&self) -> Vector6<f64> {
        let d = self.direction;
        let m = self.position_m.cross(&d);
        Vector6::new(d.x, d.y, d.z, m.x, m.y, m.z) * self.effectiveness
    }
}

/// The eight thrusters, sorted by output channel.
#[derive(Debug, Clone, PartialEq)]
pub struct ThrusterGeometry {
    pub thrusters: Vec<Thruster>,
}

impl ThrusterGeometry {
    /// Checks the set (exactly eight, channels 1..8 each used once, finite positions, unit directions)
    /// and sorts it by channel, so index k is output channel k + 1.
    pub fn new(mut thrusters: Vec<Thruster>) -> Result<Self, ActuationError> {
        if thrusters.len() != N_THRUSTERS {
            return Err(ActuationError::ThrusterCount {
                count: thrusters.len(),
            });
        }
        for t in &thrusters {
            if !(1..=N_THRUSTERS as u8).contains(&t.channel) {
                return Err(ActuationError::ChannelOutOfRange {
                    name: t.name.clone(),
                    channel: t.channel,
                });
            }
            if !t.position_m.iter().all(|x| x.is_finite())
                || !t.effectiveness.is_finite()
                || t.effectiveness <= 0.0
            {
                return Err(ActuationError::NotFinite {
                    name: t.name.clone(),
                });
            }
            let norm = t.direction.norm();
            if !norm.is_finite() || (norm - 1.0).abs() > UNIT_DIRECTION_TOLERANCE {
                return Err(ActuationError::NotUnitDirection {
                    name: t.name.clone(),
                    norm,
                });
            }
        }
        thrusters.sort_by_key(|t| t.channel);
        for pair in thrusters.windows(2) {
            if pair[0].channel == pair[1].channel {
                return Err(ActuationError::DuplicateChannel {
                    channel: pair[0].channel,
                    first: pair[0].name.clone(),
                    second: pair[1].name.clone(),
                });
            }
        }
        let geometry = Self { thrusters };
        let rank = rank(&thruster_matrix(&geometry));
        if rank < 6 {
            return Err(ActuationError::RankDeficient { rank });
        }
        Ok(geometry)
    }
}

/// B = [d_i; r_i × d_i] column by column (6×8), columns in channel order.
pub fn thruster_matrix(geometry: &ThrusterGeometry) -> Matrix6x8 {
    let mut b = Matrix6x8::zeros();
    for (k, t) in geometry.thrusters.iter().take(N_THRUSTERS).enumerate() {
        b.set_column(k, &t.unit_wrench());
    }
    b
}

/// Numerical rank of B: singular values above [`RANK_TOLERANCE`] × the largest.
pub fn rank(b: &Matrix6x8) -> usize {
    let sigma = b.singular_values();
    let sigma_max = sigma.max();
    if sigma_max.is_nan() || sigma_max <= 0.0 {
        return 0;
    }
    sigma
        .iter()
        .filter(|s| **s > RANK_TOLERANCE * sigma_max)
        .count()
}
