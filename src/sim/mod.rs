//! `sim`: the built-in plant, a simulated BlueROV2 Heavy that speaks ArduSub's MAVLink.
//!
//! Every later test, dry run and demo exercises the real wire protocol against it, so it behaves like
//! ArduSub on the wire, including the behaviour that makes direct thruster control dangerous.
//!
//! ```text
//!            ┌──────────────────────────── Sim (simulated time, no sockets) ───────────────────────────┐
//!  MAVLink ─►│ Persona: params, RC input + overrides, arming, modes, failsafes, streams, reboot       │
//!            │    │ SERVOn_FUNCTION: Motor (Vectored_6DOF mixer) · RCIN passthrough · Script (deadman)  │
//!            │    ▼ 16 PWM                                                                             │
//!            │ Plant: T200 tables at the battery voltage → lag → τ = B f → Fossen 6-DOF, RK4 ≥ 200 Hz  │
//!            │    │ truth                                                                              │
//!            │    ▼                                                                                    │
//!  MAVLink ◄─│ Sensors: ATTITUDE, SCALED_PRESSURE2, DVL, "EKF" positions, battery (truth + noise)     │
//!            └─────────────────────────────────────────────────────────────────────────────────────────┘
//!                  ▲ server: tokio, steps the Sim in real time × `--speed`, UDP or TCP
//! ```
//!
//! - [`Sim`] ties a [`plant::Plant`], a [`persona::Persona`] and [`sensors::Sensors`] together and
//!   advances them one physics step at a time; tests drive it directly, without sockets or clocks.
//! - [`server`] runs a `Sim` in real time on a socket.
//!
//! ## On the wire
//! MAVLink 2 out, MAVLink 1 or 2 in, unsigned (ArduPilot accepts unsigned messages on its channel 0),
//! system id 1, component id 1. Default address `udpin:127.0.0.1:14660`. The UDP server is our own socket,
//! not the mavlink crate's `udpin` (which answers only the last sender): every peer heard from in the last
//! `peer_timeout_s` (10 s) receives every frame, as ArduPilot and MAVProxy serve several ground stations, so
//! the daemon, an operator tool and pymavlink can share one plant. `tcpin:` serves TCP clients alike.
//! Stream rates are one table for every client, as on an ArduPilot link.
//!
//! ## The passthrough hazard, reproduced
//! An output whose SERVOn_FUNCTION is RCINk copies RC input k raw, armed or not. The plant has no RC
//! receiver (like a ROV), so when overrides stop — the sender dies, the tether is cut — or a channel is
//! released, the RC input keeps the last override and the thruster keeps its last PWM indefinitely,
//! well past RC_OVERRIDE_TIME. Disarming and the GCS failsafe do not stop it. The pilot-input failsafe
//! (FS_PILOT_INPUT, compiled out of ArduSub SITL; set it to 0 to match SITL) recentres RC channels 1..6
//! after FS_PILOT_TIMEOUT, so outputs fed from RCIN1..6 drop to 1500 after ~3 s while RCIN7..16 keep going.
//! A companion must send neutral itself on every exit path. See `rc` and `outputs`. SIM_RC_FAIL = 0 adds
//! a receiver (sticks centred) to show the contrast.
//!
//! ## The deadman
//! With SERVO1..8_FUNCTION = Script1..8 (94..101) and scripting on (SCR_ENABLE = 1 at boot, the default
//! here; ArduSub's own default is 0), each override from (MAV_GCS_SYSID, daemon component 191) holds the
//! outputs for 250 ms, after which they return to SERVOn_TRIM; neutral while disarmed; 1100..1900 clamp.
//! With SCR_ENABLE = 0 those outputs emit no pulse (SERVO_OUTPUT_RAW reads 0). See `outputs`.
//!
//! Module map: `params` (ArduSub parameter table), `rc` (RC input and overrides), `outputs` (servo
//! functions, mixer, deadman script), `streams` (message intervals), `persona` (the autopilot), `plant`
//! (physics), `battery`, `sensors` (noisy measurements), `wire` (frame encoding), `server` (tokio).

pub mod battery;
pub mod outputs;
pub mod params;
pub mod persona;
pub mod plant;
pub mod rc;
pub mod sensors;
pub mod server;
pub mod streams;
pub mod thrusters;
pub mod wire;

use crate::config::sim::SimConfig;
use crate::config::ConfigError;
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::MavHeader;
use persona::{Outbox, Persona, World};
use plant::{Plant, PlantModel};
use sensors::Sensors;
use std::path::Path;

/// Reason a plant could not be built.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("plant vehicle: {0}")]
    Model(#[from] crate::model::ModelError),
}

/// Prefix naming an embedded vehicle instead of a file: `builtin:bluerov2-heavy-wu2018.toml`.
pub const BUILTIN_PREFIX: &str = "builtin:";

/// Loads the plant's vehicle (`vehicle` overrides `physics.vehicle`; a path `builtin:NAME` names an
/// embedded vehicle file) and its thrusters from `cfg`.
pub fn load_model(cfg: &SimConfig, vehicle: Option<&Path>) -> Result<PlantModel, SimError> {
    let vehicle_path = vehicle.or(cfg.physics.vehicle.as_deref());
    let builtin = vehicle_path
        .and_then(|p| p.to_str())
        .and_then(|s| s.strip_prefix(BUILTIN_PREFIX));
    let vehicle = match builtin {
        Some(name) => crate::model::Vehicle::new(crate::config::vehicle::load_builtin(name)?)?,
        None => crate::config::vehicle::load_vehicle(vehicle_path)?,
    };
    let actuation = crate::config::actuation::load(cfg.physics.thrusters.as_deref())?;
    Ok(PlantModel {
        vehicle,
        geometry: actuation.geometry,
        curves: actuation.curves,
    })
}

/// The plant and its autopilot, stepped in simulated time.
#[derive(Debug, Clone)]
pub struct Sim {
    plant: Plant,
    persona: Persona,
    sensors: Sensors,
    outbox: Outbox,
    dvl_component_id: u8,
    now_us: u64,
    dt_us: u64,
}

impl Sim {
    /// A plant at the start pose, its autopilot just booted. `seed` makes the noise and the random part
    /// of the current reproducible.
    pub fn new(cfg: &SimConfig, model: PlantModel, seed: u64) -> Result<Self, ConfigError> {
        let plant = Plant::new(cfg, model, seed);
        let mut persona = Persona::new(cfg)?;
        let mut sensors = Sensors::new(cfg, seed.wrapping_add(1), &plant);
        let mut outbox = Outbox::new(cfg.link.system_id);
        persona.boot(0, &mut outbox);
        persona.calibrate_baro(sensors.baro_pressures_pa(&plant));
        sensors.scale = persona.noise_scale();
        sensors.depth_reference = persona.depth_reference();
        Ok(Sim {
            plant,
            persona,
            sensors,
            outbox,
            dvl_component_id: cfg.dvl.component_id,
            now_us: 0,
            dt_us: (1e6 / cfg.physics.rate_hz).round() as u64,
        })
    }

    /// Simulated time since start (µs).
    pub fn now_us(&self) -> u64 {
        self.now_us
    }
    /// Physics step (µs).
    pub fn dt_us(&self) -> u64 {
        self.dt_us
    }
    pub fn plant(&self) -> &Plant {
        &self.plant
    }
    pub fn plant_mut(&mut self) -> &mut Plant {
        &mut self.plant
    }
    pub fn persona(&self) -> &Persona {
        &self.persona
    }
    pub fn persona_mut(&mut self) -> &mut Persona {
        &mut self.persona
    }
    /// Frames waiting to be sent.
    pub fn outbox(&mut self) -> &mut Outbox {
        &mut self.outbox
    }

    /// One physics step: the autopilot's outputs for now, the plant over dt, then what is due.
    pub fn step(&mut self) {
        self.persona.update(self.now_us, &mut self.outbox);
        if self.persona.baro_calibration_due() {
            let now_pa = self.sensors.baro_pressures_pa(&self.plant);
            self.persona.calibrate_baro(now_pa);
        }
        self.sensors.depth_reference = self.persona.depth_reference();
        let knobs = self.persona.knobs();
        let dt_s = self.dt_us as f64 * 1e-6;
        self.plant.step(self.persona.servo_pwm_us(), &knobs, dt_s);
        self.now_us += self.dt_us;
        self.sensors.scale = self.persona.noise_scale();
        self.sensors.accumulate(&self.plant, dt_s);
        let mut w = World {
            now_us: self.now_us,
            plant: &self.plant,
            sensors: &mut self.sensors,
            out: &mut self.outbox,
        };
        self.persona.emit_streams(&mut w);
        if self.persona.dvl_enabled() {
            let rate_hz = self.persona.dvl_rate_hz();
            if let Some((vpd, distance)) =
                self.sensors
                    .dvl_due(&self.plant, self.now_us, rate_hz, knobs.seabed_depth_m)
            {
                let c = self.dvl_component_id;
                self.outbox.push(c, MavMessage::VISION_POSITION_DELTA(vpd));
                self.outbox.push(c, MavMessage::DISTANCE_SENSOR(distance));
            }
        }
    }

    /// Steps until simulated time reaches `t_us`.
    pub fn run_until(&mut self, t_us: u64) {
        while self.now_us < t_us {
            self.step();
        }
    }

    /// Steps for `duration_s` of simulated time.
    pub fn run_for(&mut self, duration_s: f64) {
        let t = self.now_us + (duration_s.max(0.0) * 1e6).round() as u64;
        self.run_until(t);
    }

    /// One incoming message, handled at the present simulated time.
    pub fn handle(&mut self, header: &MavHeader, msg: &MavMessage) {
        let mut w = World {
            now_us: self.now_us,
            plant: &self.plant,
            sensors: &mut self.sensors,
            out: &mut self.outbox,
        };
        self.persona.handle(header, msg, &mut w);
    }

    /// Test hook: reboot the autopilot now (armed or not), optionally with every parameter reset.
    pub fn reboot(&mut self, reset_params: bool) {
        self.persona.start_reboot(self.now_us, reset_params);
    }
}
