//! The bench's `sensors = "ardusub"` mode: the controller gets its state from rovctl's own estimator,
//! fed with what ArduSub sends at the rates the daemon asks for, instead of the truth plus white noise.
//!
//! Reused, not copied:
//! - the messages are made by the built-in plant's sensor models ([`crate::sim::sensors::Sensors`],
//!   noise from `sim.toml [noise]`: attitude 0.002 rad, rates 0.003 rad/s, the barometer's 20 Pa = 2 mm
//!   of depth, the "EKF"'s 0.05 m position and 0.01 m/s velocity), as MAVLink payloads (f32 fields);
//! - they go through the daemon's decoder ([`crate::link::telemetry::decode`], its plausibility
//!   checks) and the same telemetry → estimator mapping as `daemon::core` (ATTITUDE → attitude,
//!   SCALED_PRESSURE2 hPa × 100 → depth pressure, LOCAL_POSITION_NED → local position), stamped with
//!   the time they were sent (no link latency);
//! - into [`crate::estimate::Estimator`] with the daemon's settings (`rovctl.toml [estimate]`), the
//!   controller reading `predict_to(t)` then `estimate(t).x` at each control instant, as the daemon's
//!   tick does;
//! - at the daemon's requested rates (`rovctl.toml [streams]`: ATTITUDE 50 Hz, SCALED_PRESSURE2 20 Hz,
//!   LOCAL_POSITION_NED 10 Hz). ArduSub SITL has no DVL, so VISION_POSITION_DELTA is not sent.
//!
//! The surface pressure p₀ is given to the estimator (the sim's air pressure), as if it had calibrated
//! at the surface before the dive: the scenarios start at depth. Before t = 0 the estimator gets
//! `WARM_UP_S` of samples of the vehicle at rest at its start pose, so every DOF is valid at t = 0.

use mavlink::dialects::ardupilotmega::MavMessage;

use crate::config::daemon::StreamRates;
use crate::config::sim::SimConfig;
use crate::estimate::{Estimator, EstimatorSettings, Measurement};
use crate::link::telemetry::{self, Plausibility};
use crate::model::{self, State};
use crate::sim::sensors::{Sensors, Truth};

/// Samples of the vehicle at rest before t = 0 (s).
pub const WARM_UP_S: f64 = 2.0;

/// What the mode needs, loaded once per bench run.
#[derive(Debug, Clone)]
pub struct ArdusubSetup {
    /// The built-in plant's configuration: its `[noise]` and `[environment]` (pressure, density).
    pub sim: SimConfig,
    /// The daemon's stream rates.
    pub streams: StreamRates,
    /// The daemon's estimator settings (p₀ filled in from `sim`).
    pub estimator: EstimatorSettings,
}

impl ArdusubSetup {
    /// The embedded `sim.toml` and `rovctl.toml`.
    pub fn builtin() -> anyhow::Result<Self> {
        let sim = crate::config::sim::load(None)?;
        let daemon = crate::config::daemon::load(None, &Default::default())?;
        let mut estimator = daemon.estimate.clone();
        estimator.surface_pressure_pa = Some(sim.environment.air_pressure_pa);
        estimator
            .validate()
            .map_err(|e| anyhow::anyhow!("estimator settings: {e}"))?;
        Ok(Self {
            sim,
            streams: daemon.streams,
            estimator,
        })
    }
}

/// One message stream: its period and when it is next due.
#[derive(Debug, Clone, Copy)]
struct Stream {
    kind: Kind,
    period_s: f64,
    next_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Attitude,
    Pressure2,
    LocalPosition,
}

/// The sensors, the decoder and the estimator of one run.
pub struct ArdusubSensors {
    sensors: Sensors,
    estimator: Estimator,
    limits: Plausibility,
    streams: Vec<Stream>,
    /// Measurements the estimator refused (counted, as the daemon logs them).
    pub refused: u64,
}

impl ArdusubSensors {
    /// Sensors on a vehicle at `x0`, the estimator warmed up on it until t = 0.
    pub fn new(setup: &ArdusubSetup, seed: u64, x0: &State) -> Self {
        let t0 = -WARM_UP_S;
        let r = &setup.streams;
        let streams = [
            (Kind::Attitude, r.attitude_hz),
            (Kind::Pressure2, r.depth_sensor_hz),
            (Kind::LocalPosition, r.local_position_ned_hz),
        ]
        .into_iter()
        .filter(|(_, hz)| *hz > 0.0)
        .map(|(kind, hz)| Stream {
            kind,
            period_s: 1.0 / hz,
            next_s: t0,
        })
        .collect();
        let mut s = Self {
            sensors: Sensors::at(&setup.sim, seed, &model::eta(x0)),
            estimator: Estimator::new(setup.estimator.clone()),
            limits: Plausibility::default(),
            streams,
            refused: 0,
        };
        let dt = 1e-3;
        let mut t = t0;
        while t < 0.0 {
            s.sample(x0, t);
            t += dt;
        }
        s
    }

    /// Sends (and fuses) every message due at `t_s` from the true state `x`.
    pub fn sample(&mut self, x: &State, t_s: f64) {
        let truth = Truth::of_state(x);
        // Time since a made-up boot 10 s before the warm-up (only the messages' stamp).
        let boot_ms = ((t_s + WARM_UP_S + 10.0) * 1e3) as u32;
        for k in 0..self.streams.len() {
            if t_s + 1e-9 < self.streams[k].next_s {
                continue;
            }
            let st = &mut self.streams[k];
            st.next_s += st.period_s;
            if st.next_s <= t_s {
                st.next_s = t_s + st.period_s;
            }
            let msg = match st.kind {
                Kind::Attitude => MavMessage::ATTITUDE(self.sensors.attitude_of(&truth, boot_ms)),
                Kind::Pressure2 => {
                    MavMessage::SCALED_PRESSURE2(self.sensors.scaled_pressure2_of(&truth, boot_ms))
                }
                Kind::LocalPosition => MavMessage::LOCAL_POSITION_NED(
                    self.sensors.local_position_ned_of(&truth, boot_ms),
                ),
            };
            self.feed(&msg, t_s);
        }
    }

    fn feed(&mut self, msg: &MavMessage, t_s: f64) {
        let Some(Ok(decoded)) = telemetry::decode(msg, &self.limits) else {
            self.refused += 1;
            return;
        };
        if let Some(m) = to_estimator(&decoded, t_s) {
            if self.estimator.update(&m).is_err() {
                self.refused += 1;
            }
        }
    }

    /// The state the controller sees at `t_s`.
    pub fn state(&mut self, t_s: f64) -> State {
        self.estimator.predict_to(t_s);
        let mut x = self.estimator.estimate(t_s).x;
        x[11] = model::wrap_pi(x[11]);
        x
    }

    /// The estimator (tests: its validity, resets).
    pub fn estimator(&self) -> &Estimator {
        &self.estimator
    }
}

/// The daemon's mapping (`daemon::core`, `on_autopilot`) of ArduSub's telemetry onto the estimator's
/// measurements, for the messages this mode sends.
fn to_estimator(m: &telemetry::Measurement, t_s: f64) -> Option<Measurement> {
    use telemetry::Measurement as T;
    match m {
        T::Attitude(a) => Some(Measurement::Attitude {
            t_s,
            rpy_rad: [a.roll_rad, a.pitch_rad, a.yaw_rad],
            pqr_rad_s: [a.p_rad_s, a.q_rad_s, a.r_rad_s],
        }),
        T::Pressure(p) if p.sensor == 2 => Some(Measurement::Depth {
            t_s,
            pressure_pa: p.press_abs_hpa * 100.0,
        }),
        T::LocalPosition(p) => Some(Measurement::LocalPosition {
            t_s,
            pos_ned_m: [p.north_m, p.east_m, p.down_m],
            vel_ned_m_s: [p.v_north_m_s, p.v_east_m_s, p.v_down_m_s],
        }),
        _ => None,
    }
}
