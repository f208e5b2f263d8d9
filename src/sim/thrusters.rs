//! Plant-side thruster models: what force a thruster really gives at a pulse width, which need not be
//! what the controller believes (the T200 tables it inverts).
//!
//! - [`ThrusterModel::T200`]: Blue Robotics' published T200 tables at the battery voltage (the
//!   controller's own curve: a matched plant).
//! - [`ThrusterModel::Quadratic`]: ArduSub SITL's curve (libraries/SITL/SIM_Submarine.cpp, figures as
//!   published there): F = F_max · s·|s| with s = (pwm − 1500)/full_scale, and no thrust inside the
//!   ESC dead zone 1500 ± dead_zone (inclusive at its edges, as SITL tests `pwm < 1475 || pwm > 1525`)
//!   nor outside SITL's valid pulse range (1000, 2000) µs. SITL's figures: F_max = 51.48 N,
//!   full_scale = 400 µs, dead_zone = 25 µs. It does not depend on the battery voltage.
//!
//! [`PlantThrusters`] multiplies either curve by an actuator effectiveness (a thruster that pushes
//! harder or weaker than its table: another propeller, a fouled duct, a payload's thrusters): plant
//! thrust = effectiveness × curve force. The electrical current stays the T200 table's at that pulse
//! (the energy figure is the same whatever the plant's curve).

use crate::actuation::{Matrix6x8, T200Curves};

/// SITL's moment arm of every thruster (SIM_Submarine: `thruster_mount_radius`, m).
pub const SITL_MOMENT_ARM_M: f64 = 0.25;
/// Entries of the design B smaller than this (N/N or N m/N) are the small couplings SITL's factor
/// table does not have (the horizontals' 0.06 m roll and pitch arms from their z offset).
const SITL_FACTOR_MIN: f64 = 0.1;

/// SITL's pulse range: a pulse at or beyond these is no valid ESC command there (no thrust).
const SITL_PWM_VALID_US: (f64, f64) = (1000.0, 2000.0);
/// Neutral pulse (µs).
const NEUTRAL_US: f64 = 1500.0;

/// The force-versus-pulse curve of a plant's thrusters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ThrusterModel {
    /// The T200 tables (voltage dependent).
    T200,
    /// F = max_thrust_n · s·|s|, s = (pwm − 1500)/full_scale_us, 0 within 1500 ± dead_zone_us.
    Quadratic {
        max_thrust_n: f64,
        full_scale_us: f64,
        dead_zone_us: f64,
    },
}

impl ThrusterModel {
    /// ArduSub SITL's figures (SIM_Submarine: thrust 51.48 N, (pwm − 1500)/400, dead zone 1475..1525).
    pub const SITL: ThrusterModel = ThrusterModel::Quadratic {
        max_thrust_n: 51.48,
        full_scale_us: 400.0,
        dead_zone_us: 25.0,
    };

    /// The name `sim.toml` and `bench.toml` spell it with.
    pub fn name(&self) -> &'static str {
        match self {
            ThrusterModel::T200 => "t200",
            ThrusterModel::Quadratic { .. } => "quadratic",
        }
    }

    /// Force (N) at `pwm_us` and `voltage_v` (the T200 tables need `curves`).
    pub fn force_n(&self, curves: &T200Curves, pwm_us: f64, voltage_v: f64) -> f64 {
        match *self {
            ThrusterModel::T200 => curves.force_n(pwm_us, voltage_v),
            ThrusterModel::Quadratic {
                max_thrust_n,
                full_scale_us,
                dead_zone_us,
            } => quadratic_force_n(pwm_us, max_thrust_n, full_scale_us, dead_zone_us),
        }
    }
}

/// SITL's quadratic curve with its dead zone and valid range.
pub fn quadratic_force_n(
    pwm_us: f64,
    max_thrust_n: f64,
    full_scale_us: f64,
    dead_zone_us: f64,
) -> f64 {
    let (lo, hi) = SITL_PWM_VALID_US;
    if !(pwm_us > lo && pwm_us < hi) || (pwm_us - NEUTRAL_US).abs() <= dead_zone_us {
        return 0.0;
    }
    let s = (pwm_us - NEUTRAL_US) / full_scale_us;
    max_thrust_n * s * s.abs()
}

/// ArduSub SITL's thruster matrix from the design one: SIM_Submarine pushes each thruster's thrust
/// along its factor vector (forward, lateral, −throttle) with unit factors and turns it into moments
/// with unit roll/pitch/yaw factors × [`SITL_MOMENT_ARM_M`]. rovctl's B is derived from the same factor
/// table (config/thrusters.toml), so SITL's is sign(B) with force entries 1 and moment entries 0.25,
/// the small couplings dropped.
pub fn sitl_thruster_matrix(design: &Matrix6x8) -> Matrix6x8 {
    let mut b = Matrix6x8::zeros();
    for r in 0..6 {
        let scale = if r < 3 { 1.0 } else { SITL_MOMENT_ARM_M };
        for c in 0..8 {
            let v = design[(r, c)];
            if v.abs() >= SITL_FACTOR_MIN {
                b[(r, c)] = v.signum() * scale;
            }
        }
    }
    b
}

/// A plant's thrusters: a curve and an effectiveness factor on it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantThrusters {
    pub model: ThrusterModel,
    /// Plant thrust = effectiveness × curve force (1 = as the curve says).
    pub effectiveness: f64,
}

impl Default for PlantThrusters {
    fn default() -> Self {
        Self {
            model: ThrusterModel::T200,
            effectiveness: 1.0,
        }
    }
}

impl PlantThrusters {
    /// Delivered (steady) force at `pwm_us` (N).
    pub fn force_n(&self, curves: &T200Curves, pwm_us: f64, voltage_v: f64) -> f64 {
        self.effectiveness * self.model.force_n(curves, pwm_us, voltage_v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sitl(pwm: f64) -> f64 {
        quadratic_force_n(pwm, 51.48, 400.0, 25.0)
    }

    #[test]
    fn sitl_formula_values() {
        // s = 100/400 = 0.25: 51.48 · 0.0625.
        assert!((sitl(1600.0) - 3.2175).abs() < 1e-12);
        assert!((sitl(1400.0) + 3.2175).abs() < 1e-12);
        // s = 0.5: 51.48 / 4.
        assert!((sitl(1700.0) - 12.87).abs() < 1e-12);
        assert_eq!(sitl(1510.0), 0.0);
        assert_eq!(sitl(1525.0), 0.0);
        assert_eq!(sitl(1475.0), 0.0);
        // Just outside the dead zone: s = 26/400.
        assert!((sitl(1526.0) - 51.48 * 0.065 * 0.065).abs() < 1e-12);
        assert_eq!(sitl(2000.0), 0.0);
    }
}
