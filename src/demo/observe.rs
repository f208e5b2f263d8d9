//! What the demo sees: the plant's telemetry (as a ground station on the plant's link) and the
//! daemon's status (on its operator link), folded into the latest value of everything, a [`Sample`]
//! per plant position report, and [`Event`]s for every status text, state change and failsafe.
//!
//! Classification (what makes the run fail):
//! - plant: STATUSTEXT of severity CRITICAL or worse (ArduSub's failsafes: "Lost manual control",
//!   "GCS Failsafe"), a heartbeat turning CRITICAL, or a disarm the demo did not ask for;
//! - daemon: STATUSTEXT of severity ERROR or worse, a WARNING that reports a failsafe (operator lost,
//!   stale telemetry, neutral), or its heartbeat entering the Fault or HandedOver state.
//!
//! Other WARNINGs are listed but do not fail the run.

use super::mission::Pose;
use super::record::Sample;
use super::summary::{Event, Severity, Source};
use crate::link::dialect::{MavSeverity, MavState, MavType};
use crate::link::status::DaemonState;
use crate::link::telemetry::{decode, Measurement, Plausibility, StatusText, TextAssembler};
use crate::link::{Frame, Ident, MavMessage};

/// Words in a daemon WARNING that mean a failsafe acted.
const DAEMON_FAILSAFE_WORDS: [&str; 5] = ["operator lost", "failsafe", "stale", "neutral", "fault"];

/// The daemon's states by heartbeat custom_mode (see [`DaemonState`]).
const DAEMON_STATES: [DaemonState; 6] = [
    DaemonState::Starting,
    DaemonState::Idle,
    DaemonState::Engaged,
    DaemonState::HandedOver,
    DaemonState::Fault,
    DaemonState::Stopping,
];

fn daemon_state(custom_mode: u32) -> Option<DaemonState> {
    DAEMON_STATES.into_iter().find(|s| *s as u32 == custom_mode)
}

/// The latest of everything.
#[derive(Debug, Clone)]
pub struct Observer {
    pub autopilot: Ident,
    pub daemon: Ident,
    /// Plant clock (s): the newest time_boot_ms seen.
    pub plant_t_s: Option<f64>,
    pub plant_armed: Option<bool>,
    pub plant_status: Option<MavState>,
    pub attitude: Option<(f64, f64, f64)>,
    pub position: Option<(f64, f64, f64)>,
    pub voltage_v: Option<f64>,
    pub current_a: Option<f64>,
    /// BATTERY_STATUS.energy_consumed (J; the field counts hJ).
    pub battery_energy_j: Option<f64>,
    pub pwm_us: Option<[u16; 8]>,
    /// Number of SERVO_OUTPUT_RAW seen (to wait for a fresh one).
    pub pwm_count: u64,
    pub daemon_state: Option<DaemonState>,
    pub daemon_seen: bool,
    pub loop_ms: Option<f64>,
    pub solve_ms: Option<f64>,
    pub err_m: Option<f64>,
    /// The daemon's active setpoint (POSITION_TARGET_LOCAL_NED).
    pub daemon_target: Option<Pose>,
    /// Plant disarms are expected (the demo disarmed it).
    pub disarm_expected: bool,
    texts: TextAssembler,
    limits: Plausibility,
}

/// What one frame changed.
#[derive(Debug, Default)]
pub struct Update {
    /// A plant position report: a new sample.
    pub sample: Option<Sample>,
    /// New SYS_STATUS power reading at the plant clock: (t, V, I).
    pub power: Option<(f64, f64, f64)>,
    /// New daemon step and solve times (ms).
    pub loop_ms: Option<f64>,
    pub solve_ms: Option<f64>,
    pub events: Vec<Event>,
}

impl Observer {
    pub fn new(autopilot: Ident, daemon: Ident) -> Self {
        Observer {
            autopilot,
            daemon,
            plant_t_s: None,
            plant_armed: None,
            plant_status: None,
            attitude: None,
            position: None,
            voltage_v: None,
            current_a: None,
            battery_energy_j: None,
            pwm_us: None,
            pwm_count: 0,
            daemon_state: None,
            daemon_seen: false,
            loop_ms: None,
            solve_ms: None,
            err_m: None,
            daemon_target: None,
            disarm_expected: true,
            texts: TextAssembler::default(),
            limits: Plausibility::default(),
        }
    }

    /// The plant's pose, once both position and attitude were seen.
    pub fn pose(&self) -> Option<Pose> {
        let (n, e, d) = self.position?;
        let (_, _, yaw) = self.attitude?;
        Some(Pose {
            north_m: n,
            east_m: e,
            down_m: d,
            yaw_rad: yaw,
        })
    }

    fn now(&self) -> f64 {
        self.plant_t_s.unwrap_or(0.0)
    }

    fn clock(&mut self, time_boot_ms: u32) -> f64 {
        let t = f64::from(time_boot_ms) / 1000.0;
        self.plant_t_s = Some(t);
        t
    }

    fn event(&self, source: Source, severity: Severity, text: String) -> Event {
        Event {
            t_s: self.now(),
            leg: 0,
            source,
            severity,
            text,
        }
    }

    /// One frame from the plant's link.
    pub fn plant_frame(&mut self, f: &Frame) -> Update {
        let mut u = Update::default();
        if f.source().system_id != self.autopilot.system_id {
            return u;
        }
        if let MavMessage::BATTERY_STATUS(d) = &f.msg {
            if d.energy_consumed >= 0 {
                self.battery_energy_j = Some(f64::from(d.energy_consumed) * 100.0);
            }
        }
        if let MavMessage::STATUSTEXT(d) = &f.msg {
            if let Some(t) = self.texts.push(f.source(), d) {
                u.events.push(self.plant_text(&t));
            }
            return u;
        }
        let Some(Ok(m)) = decode(&f.msg, &self.limits) else {
            return u;
        };
        match m {
            Measurement::Heartbeat(h) if h.is_ardusub() && f.source() == self.autopilot => {
                if self.plant_armed == Some(true) && !h.armed && !self.disarm_expected {
                    u.events.push(self.event(
                        Source::Plant,
                        Severity::Failsafe,
                        "the plant disarmed (not asked by the demo)".into(),
                    ));
                }
                if h.armed
                    && h.system_status == MavState::MAV_STATE_CRITICAL
                    && self.plant_status != Some(MavState::MAV_STATE_CRITICAL)
                {
                    u.events.push(self.event(
                        Source::Plant,
                        Severity::Failsafe,
                        "the plant reports a failsafe (heartbeat CRITICAL)".into(),
                    ));
                }
                self.plant_armed = Some(h.armed);
                self.plant_status = Some(h.system_status);
            }
            Measurement::Attitude(a) => {
                self.clock(a.time_boot_ms);
                self.attitude = Some((a.roll_rad, a.pitch_rad, a.yaw_rad));
            }
            Measurement::LocalPosition(p) => {
                let t = self.clock(p.time_boot_ms);
                self.position = Some((p.north_m, p.east_m, p.down_m));
                u.sample = self.sample(t);
            }
            Measurement::Power(p) => {
                self.voltage_v = p.voltage_v;
                self.current_a = p.current_a;
                if let (Some(t), Some(v), Some(i)) = (self.plant_t_s, p.voltage_v, p.current_a) {
                    u.power = Some((t, v, i));
                }
            }
            Measurement::ServoOutputs(s) if s.port == 0 => {
                self.pwm_us = Some(s.pwm_us);
                self.pwm_count += 1;
            }
            _ => {}
        }
        u
    }

    fn plant_text(&self, t: &StatusText) -> Event {
        let severity = if t.severity as u8 <= MavSeverity::MAV_SEVERITY_CRITICAL as u8 {
            Severity::Failsafe
        } else if t.severity == MavSeverity::MAV_SEVERITY_WARNING
            || t.severity == MavSeverity::MAV_SEVERITY_ERROR
        {
            Severity::Warning
        } else {
            Severity::Info
        };
        self.event(Source::Plant, severity, t.text.clone())
    }

    fn daemon_text(&self, t: &StatusText) -> Event {
        let lower = t.text.to_lowercase();
        let severity = if t.severity as u8 <= MavSeverity::MAV_SEVERITY_ERROR as u8 {
            Severity::Failsafe
        } else if t.severity == MavSeverity::MAV_SEVERITY_WARNING {
            if DAEMON_FAILSAFE_WORDS.iter().any(|w| lower.contains(w)) {
                Severity::Failsafe
            } else {
                Severity::Warning
            }
        } else {
            Severity::Info
        };
        self.event(Source::Daemon, severity, t.text.clone())
    }

    /// One frame from the daemon's operator link.
    pub fn daemon_frame(&mut self, f: &Frame) -> Update {
        let mut u = Update::default();
        if f.source() != self.daemon {
            return u;
        }
        match &f.msg {
            MavMessage::HEARTBEAT(d) if d.mavtype == MavType::MAV_TYPE_ONBOARD_CONTROLLER => {
                self.daemon_seen = true;
                let state = daemon_state(d.custom_mode);
                if state != self.daemon_state {
                    if let Some(s) = state {
                        let severity = match s {
                            DaemonState::Fault | DaemonState::HandedOver => Severity::Failsafe,
                            _ => Severity::Info,
                        };
                        u.events.push(self.event(
                            Source::Daemon,
                            severity,
                            format!("state {}", s.name()),
                        ));
                    }
                }
                self.daemon_state = state;
            }
            MavMessage::STATUSTEXT(d) => {
                if let Some(t) = self.texts.push(f.source(), d) {
                    u.events.push(self.daemon_text(&t));
                }
            }
            MavMessage::NAMED_VALUE_FLOAT(d) => {
                let n = d.name.iter().position(|&b| b == 0).unwrap_or(d.name.len());
                let value = f64::from(d.value);
                if !value.is_finite() {
                    return u;
                }
                match &d.name[..n] {
                    b"loop_ms" => {
                        self.loop_ms = Some(value);
                        u.loop_ms = Some(value);
                    }
                    b"solve_ms" => {
                        self.solve_ms = Some(value);
                        u.solve_ms = Some(value);
                    }
                    b"err_m" => self.err_m = Some(value),
                    _ => {}
                }
            }
            MavMessage::POSITION_TARGET_LOCAL_NED(d) => {
                self.daemon_target = Some(Pose {
                    north_m: d.x.into(),
                    east_m: d.y.into(),
                    down_m: d.z.into(),
                    yaw_rad: d.yaw.into(),
                });
            }
            _ => {}
        }
        u
    }

    fn sample(&self, t_s: f64) -> Option<Sample> {
        let pose = self.pose()?;
        let (roll, pitch, _) = self.attitude?;
        Some(Sample {
            t_s,
            leg: 0,
            target: None,
            pose,
            roll_rad: roll,
            pitch_rad: pitch,
            pos_err_m: f64::NAN,
            yaw_err_rad: f64::NAN,
            path_err_m: f64::NAN,
            voltage_v: self.voltage_v.unwrap_or(f64::NAN),
            current_a: self.current_a.unwrap_or(f64::NAN),
            pwm_us: self.pwm_us.unwrap_or([0; 8]),
            armed: self.plant_armed.unwrap_or(false),
            daemon_state: self.daemon_state.map_or("unknown", DaemonState::name),
            loop_ms: self.loop_ms.unwrap_or(f64::NAN),
            solve_ms: self.solve_ms.unwrap_or(f64::NAN),
            err_m: self.err_m.unwrap_or(f64::NAN),
        })
    }
}
