//! The benchmark's scenarios: where the vehicle starts, what it is asked to do (a plan for the reference
//! generator), the current it meets and how long it runs.

use nalgebra::{Vector3, Vector6};

use crate::config::bench::{BenchConfig, Current, Step};
use crate::control::reference::{ReferenceError, ReferenceGenerator, ReferenceSettings};
use crate::control::Setpoint;

/// Scenario names as the command line and the JSON spell them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ScenarioName {
    /// Hold the start pose in a 0.3 m/s current.
    StationKeeping,
    /// 2 m in x, y and z and 90° of yaw at once.
    CoupledStep,
    /// Lawn-mower survey at 0.5 m/s with depth changes.
    Survey,
    /// A demand the thrusters cannot meet.
    Saturation,
}

impl ScenarioName {
    pub const ALL: [ScenarioName; 4] = [
        ScenarioName::StationKeeping,
        ScenarioName::CoupledStep,
        ScenarioName::Survey,
        ScenarioName::Saturation,
    ];

    pub fn as_str(&self) -> &'static str {
        match self {
            ScenarioName::StationKeeping => "station-keeping",
            ScenarioName::CoupledStep => "coupled-step",
            ScenarioName::Survey => "survey",
            ScenarioName::Saturation => "saturation",
        }
    }
}

/// One scenario, ready to run.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub name: ScenarioName,
    pub duration_s: f64,
    pub start: Setpoint,
    /// The plan: waypoints visited in order from the start (empty: hold the start).
    pub waypoints: Vec<Setpoint>,
    /// Limits of the reference generator in this scenario.
    pub reference: ReferenceSettings,
    pub current: Current,
    /// Step scenarios report overshoot of the single move start → goal.
    pub is_step: bool,
    /// Held after `duration_s` for the limit-cycle detector only (s).
    pub limit_cycle_hold_s: f64,
}

impl Scenario {
    /// Builds scenario `name` from the bench configuration and the controller's reference limits.
    /// `current_m_s` and `duration_s` override the configured values when given.
    pub fn new(
        name: ScenarioName,
        bench: &BenchConfig,
        reference: &ReferenceSettings,
        current_m_s: Option<f64>,
        duration_s: Option<f64>,
    ) -> Self {
        let mut s = match name {
            ScenarioName::StationKeeping => {
                let c = &bench.station_keeping;
                Scenario {
                    name,
                    duration_s: c.duration_s,
                    start: c.start,
                    waypoints: Vec::new(),
                    reference: *reference,
                    current: c.current,
                    is_step: false,
                    limit_cycle_hold_s: c.limit_cycle_hold_s,
                }
            }
            ScenarioName::CoupledStep => step(name, &bench.coupled_step, reference),
            ScenarioName::Saturation => step(name, &bench.saturation, reference),
            ScenarioName::Survey => {
                let c = &bench.survey;
                let mut r = *reference;
                r.speed_m_s = c.speed_m_s;
                r.horizontal_speed_m_s = c.speed_m_s;
                r.max_waypoints = r.max_waypoints.max(4 * c.legs + 2);
                Scenario {
                    name,
                    duration_s: c.duration_s,
                    start: c.start,
                    waypoints: lawn_mower(
                        &c.start,
                        c.legs,
                        c.leg_length_m,
                        c.leg_spacing_m,
                        &c.depths_m,
                    ),
                    reference: r,
                    current: c.current,
                    is_step: false,
                    limit_cycle_hold_s: 0.0,
                }
            }
        };
        if let Some(v) = current_m_s {
            s.current.speed_m_s = v;
        }
        if let Some(d) = duration_s {
            s.duration_s = d;
        }
        s
    }

    /// η of the start pose (level, at rest).
    pub fn start_eta(&self) -> Vector6<f64> {
        Vector6::new(
            self.start.x_m,
            self.start.y_m,
            self.start.z_m,
            0.0,
            0.0,
            self.start.yaw_rad,
        )
    }

    /// A reference generator loaded with this scenario's plan at t = 0.
    pub fn reference_generator(&self) -> Result<ReferenceGenerator, ReferenceError> {
        let mut g = ReferenceGenerator::new(self.reference, &self.start_eta(), 0.0);
        if !self.waypoints.is_empty() {
            g.follow(&self.waypoints, 0.0)?;
        }
        Ok(g)
    }

    /// The current in NED (m/s).
    pub fn current_ned(&self) -> Vector3<f64> {
        let (s, c) = self.current.toward_rad.sin_cos();
        Vector3::new(c, s, 0.0) * self.current.speed_m_s
    }
}

fn step(name: ScenarioName, c: &Step, reference: &ReferenceSettings) -> Scenario {
    let k = c.reference_scale;
    let mut r = *reference;
    r.speed_m_s *= k;
    r.accel_m_s2 *= k;
    r.horizontal_speed_m_s *= k;
    r.vertical_speed_m_s *= k;
    r.horizontal_accel_m_s2 *= k;
    r.vertical_accel_m_s2 *= k;
    r.yaw_rate_rad_s *= k;
    r.yaw_accel_rad_s2 *= k;
    Scenario {
        name,
        duration_s: c.duration_s,
        start: c.start,
        waypoints: vec![c.goal],
        reference: r,
        current: c.current,
        is_step: true,
        limit_cycle_hold_s: c.limit_cycle_hold_s,
    }
}

/// Lawn-mower waypoints: legs alternately north and south (facing along the leg), stepping west by
/// `spacing` between legs with a turn in place before and after each crossing; leg k runs at
/// `depths[k % depths.len()]`, the depth changing on the crossing.
pub fn lawn_mower(
    start: &Setpoint,
    legs: usize,
    length: f64,
    spacing: f64,
    depths: &[f64],
) -> Vec<Setpoint> {
    use std::f64::consts::{FRAC_PI_2, PI};
    let mut w = Vec::with_capacity(4 * legs + 1);
    let depth = |k: usize| {
        depths
            .get(k % depths.len().max(1))
            .copied()
            .unwrap_or(start.z_m)
    };
    let (mut x, mut y) = (start.x_m, start.y_m);
    // Face north at the first leg's depth.
    w.push(Setpoint {
        x_m: x,
        y_m: y,
        z_m: depth(0),
        yaw_rad: 0.0,
    });
    for k in 0..legs {
        let heading = if k % 2 == 0 { 0.0 } else { PI };
        if k > 0 {
            // Turn west, cross to the next leg (changing depth), turn to the new leg's heading.
            w.push(Setpoint {
                x_m: x,
                y_m: y,
                z_m: depth(k - 1),
                yaw_rad: -FRAC_PI_2,
            });
            y -= spacing;
            w.push(Setpoint {
                x_m: x,
                y_m: y,
                z_m: depth(k),
                yaw_rad: -FRAC_PI_2,
            });
            w.push(Setpoint {
                x_m: x,
                y_m: y,
                z_m: depth(k),
                yaw_rad: heading,
            });
        }
        x += if k % 2 == 0 { length } else { -length };
        w.push(Setpoint {
            x_m: x,
            y_m: y,
            z_m: depth(k),
            yaw_rad: heading,
        });
    }
    w
}
