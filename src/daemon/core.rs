//! The running daemon as a synchronous state machine: frames in, ticks in, overrides and replies out.
//!
//! [`Core`] owns the estimator, the controllers, the supervisor, the operator state and rovctl's
//! parameter table. It never touches a socket or a clock: the driver ([`super::run`]) hands it every
//! received frame ([`Core::on_frame`]) and a tick per control period ([`Core::tick`]) with the monotonic
//! time, sends what it leaves in the outbox, sends the eight PWMs the tick returns as
//! RC_CHANNELS_OVERRIDE, and runs the parameter jobs it asks for ([`Job`]) off the loop.
//!
//! Who may drive the thrusters, tick by tick, is the [`Supervisor`]'s decision; the core only gathers
//! its observation. The outputs' ownership is a second, slower state ([`Outputs`]): the thruster
//! outputs carry rovctl's functions (Script1..8 or RCIN1..8), or a parameter job is changing them, or
//! they are back on the motor functions because the pilot took over. Overrides are sent in the first
//! two states (neutral unless the supervisor drives) and not at all in the third, so they never fight
//! the pilot's joystick.

use std::borrow::Cow;
use std::f64::consts::PI;

use super::battery::MedianFilter;
use super::control::{ControllerKind, Controllers, StepOutput, Used};
use super::stats::LoopStats;
use super::supervisor::{Mode, Observation, OperatorIntent, Supervisor};
use super::surface::{self, SurfaceRef};
use crate::actuation::ALL_NEUTRAL_US;
use crate::config::daemon::{DaemonConfig, OutputMode};
use crate::control::reference::ReferenceError;
use crate::control::Setpoint;
use crate::estimate::{Estimate, Estimator, Measurement};
use crate::link::dialect::{MavSeverity, MavType};
use crate::link::operator::{
    self, check_envelope, resolve, OperatorInput, OperatorRequest, Rates, Refusal, RefusalReason,
    TargetNed,
};
use crate::link::params::{ParamAction, ParamSpec, ParamTable};
use crate::link::signing::{Auth, OperatorGate};
use crate::link::status::{self, DaemonState};
use crate::link::telemetry::{self, Plausibility};
use crate::link::{Frame, Ident, LinkError, MavMessage, OutputCheck, OutputMonitor};
use crate::model;

/// Which link a frame came in on or a reply goes out on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkId {
    Autopilot,
    Operator,
}

/// Where an outgoing message goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dest {
    /// Back on the link the request came in on.
    Reply(LinkId),
    /// Status for everyone: the autopilot link (a router forwards it to ground stations) and the
    /// operator link.
    Everyone,
}

/// A message for the driver to send as rovctl (vehicle system id, 191).
#[derive(Debug, Clone)]
pub struct Outgoing {
    pub dest: Dest,
    pub msg: MavMessage,
}

/// A parameter job the driver runs off the loop (each takes a few request/response round trips).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Job {
    /// Put the saved original SERVOn_FUNCTION values back (hand-over to the pilot).
    RestoreMotorFunctions,
    /// Set the thruster outputs to the output mode's functions again (re-engage after a hand-over).
    ApplyOutputMode,
    /// The autopilot came back from a reboot or a link gap: read the GCS system id again, re-apply
    /// the output mode when `apply_outputs`, request the streams again.
    Restart { apply_outputs: bool },
}

/// What a finished job found.
#[derive(Debug, Clone, PartialEq)]
pub enum JobResult {
    Done,
    /// A restart read this GCS system id.
    Restarted {
        gcs_sysid: u8,
    },
    Failed(String),
}

/// Who the thruster outputs belong to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outputs {
    /// rovctl's functions: overrides every cycle.
    Ours,
    /// A job is changing the output functions: neutral overrides meanwhile.
    Changing(Job),
    /// Back on the motor functions (the pilot has them): no overrides at all.
    Pilot,
}

/// An engagement waiting for the output functions to be re-applied: a target, and a streamed
/// setpoint's velocity when it has one.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Pending {
    Goto(TargetNed, Option<Rates>),
}

/// What the autopilot told us.
#[derive(Debug, Clone, Copy, Default)]
struct Autopilot {
    last_heartbeat_s: Option<f64>,
    armed: bool,
    /// ATTITUDE.time_boot_ms of the newest sample on the autopilot's present timeline.
    boot_ms: Option<u32>,
    /// A run of ATTITUDE samples on a new, earlier timeline: (its latest time_boot_ms, how many). Enough
    /// of them in a row is a reboot; one sample back on the old timeline ends the run (a stray frame).
    rewound: Option<(u32, u32)>,
    /// SYS_STATUS battery voltage (V), preferred; BATTERY_STATUS as a fallback: each the median of
    /// its last reports.
    sys_voltage_v: Option<f64>,
    battery_voltage_v: Option<f64>,
    sys_voltage_filter: MedianFilter,
    battery_voltage_filter: MedianFilter,
    /// Last SERVO_OUTPUT_RAW outputs 1..8 and when it came.
    servo: Option<(f64, [u16; 8])>,
    /// The deadman script's start-up STATUSTEXT since the autopilot's last boot.
    announced: bool,
    /// The EKF origin (GPS_GLOBAL_ORIGIN), for global setpoints.
    origin: Option<telemetry::GeoOrigin>,
}

/// The battery voltage the T200 curves are evaluated at, and where it came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatteryVoltage {
    pub voltage_v: f64,
    pub source: VoltageSource,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum VoltageSource {
    /// A plausible report (SYS_STATUS, else BATTERY_STATUS).
    Reported,
    /// Nothing reported yet: the assumed voltage.
    NoReport,
    /// Only implausible reports (non-finite or outside the T200 tables, e.g. SYS_STATUS's 0 V without a
    /// power module): the assumed voltage. The tables would clamp such a value to their end, and a low
    /// end gives more thrust per µs than asked for if the battery is fuller.
    Implausible { reported_v: f64 },
}

/// The voltage for the T200 curves: the first of `reports` (SYS_STATUS, BATTERY_STATUS) that is finite
/// and within the tables' `range_v`, else `assumed_v`.
pub fn battery_voltage(
    reports: [Option<f64>; 2],
    range_v: (f64, f64),
    assumed_v: f64,
) -> BatteryVoltage {
    let plausible = |v: &f64| v.is_finite() && (range_v.0..=range_v.1).contains(v);
    if let Some(v) = reports.iter().flatten().copied().find(plausible) {
        return BatteryVoltage {
            voltage_v: v,
            source: VoltageSource::Reported,
        };
    }
    BatteryVoltage {
        voltage_v: assumed_v,
        source: match reports.iter().flatten().next() {
            Some(&reported_v) => VoltageSource::Implausible { reported_v },
            None => VoltageSource::NoReport,
        },
    }
}

/// The surface reference from the config: the configured p₀ if any, the agreement bounds.
fn surface_ref(cfg: &DaemonConfig) -> SurfaceRef {
    let e = &cfg.estimate;
    let physics = surface::Physics {
        rho_g: e.water_density_kg_m3 * e.gravity_m_s2,
        atmospheric_pa: (e.surface_pressure_min_pa, e.surface_pressure_max_pa),
        samples: e.surface_calibration_samples.max(1),
    };
    let agreement = surface::Agreement {
        min_m: cfg.surface.agree_min_m,
        fraction: cfg.surface.agree_fraction,
        autopilot_depth_wait_s: cfg.surface.autopilot_depth_wait_s,
    };
    SurfaceRef::new(physics, agreement, e.surface_pressure_pa)
}

/// ATTITUDE samples in a row on an earlier timeline that make a reboot (at 50 Hz: 60 ms; at SITL's
/// unrequested 8 Hz: under 0.4 s). The heartbeat's gap is the other, independent evidence.
const REWOUND_SAMPLES_FOR_REBOOT: u32 = 3;

/// SERVO_OUTPUT_RAW older than this says nothing about the deadman script (s).
const SERVO_REPORT_MAX_AGE_S: f64 = 2.0;

/// The daemon's state between frames and ticks.
pub struct Core {
    cfg: DaemonConfig,
    us: Ident,
    autopilot: Ident,
    gcs_sysid: u8,
    estimator: Estimator,
    controllers: Controllers,
    supervisor: Supervisor,
    plausibility: Plausibility,
    ap: Autopilot,
    outputs: Outputs,
    /// A restart is due once the running job ends.
    restart_due: bool,
    restart_retry_at_s: Option<f64>,
    monitor: OutputMonitor,
    gate: OperatorGate,
    operator_last_s: Option<f64>,
    pilot_seen: bool,
    intent: Option<OperatorIntent>,
    pending: Option<Pending>,
    /// The active setpoint (absolute, local NED), while engaged.
    target: Option<TargetNed>,
    /// Envelope centre (N, E): where the daemon first engaged with a horizontal position.
    center: Option<(f64, f64)>,
    envelope: crate::config::daemon::Envelope,
    params: ParamTable,
    text_id: u16,
    outbox: Vec<Outgoing>,
    jobs: Vec<Job>,
    pub stats: LoopStats,
    last_step: Option<StepOutput>,
    horizontal_valid: bool,
    xy_resets: u32,
    start_s: f64,
    last_tick_s: Option<f64>,
    next_heartbeat_s: f64,
    next_status_s: f64,
    deadman_reported: Option<bool>,
    rejected_telemetry: u64,
    /// MANUAL_CONTROL frames that were not the pilot's ground station addressing the autopilot.
    ignored_manual_control: u64,
    /// ATTITUDE samples older than the newest (out of order, or a reboot not yet confirmed): not fused.
    stale_attitude: u64,
    /// The T200 tables' voltage range and the voltage assumed when none plausible is reported (V).
    voltage_range_v: (f64, f64),
    assumed_voltage_v: f64,
    battery: BatteryVoltage,
    /// p₀ for depth: its sources and their agreement; depth samples reach the estimator once it is known.
    surface: SurfaceRef,
    /// A p₀ decided from a fresh source, for the driver to save for the next run.
    surface_to_save: Option<surface::Candidate>,
}

/// Names of rovctl's parameters (component 191).
pub mod param {
    pub const CONTROLLER: &str = "ROV_CONTROLLER";
    pub const MAX_DEPTH: &str = "ROV_MAX_DEPTH";
    pub const MIN_DEPTH: &str = "ROV_MIN_DEPTH";
    pub const MAX_RADIUS: &str = "ROV_MAX_RADIUS";
    pub const OP_TIMEOUT: &str = "ROV_FS_OP_TMO";
    pub const OP_HOLD: &str = "ROV_FS_OP_HOLD";
    /// PID gains: `PID_KP_X` … `PID_KD_YAW`.
    pub const DOF: [&str; 6] = ["X", "Y", "Z", "ROLL", "PITCH", "YAW"];
}

fn pid_param_name(kind: &str, dof: usize) -> String {
    format!("PID_{kind}_{}", param::DOF[dof])
}

/// rovctl's tunables as a parameter table with the config's values and ranges.
fn param_table(cfg: &DaemonConfig, controllers: &Controllers) -> Result<ParamTable, LinkError> {
    let e = &cfg.envelope;
    let f = &cfg.failsafe;
    let mut specs = vec![
        ParamSpec::integer(
            param::CONTROLLER,
            0.0,
            1.0,
            controller_code(controllers.active()),
        ),
        ParamSpec::real(param::MAX_DEPTH, 0.0, 300.0, e.max_depth_m as f32),
        ParamSpec::real(param::MIN_DEPTH, 0.0, 300.0, e.min_depth_m as f32),
        ParamSpec::real(param::MAX_RADIUS, 0.0, 10_000.0, e.max_radius_m as f32),
        ParamSpec::real(param::OP_TIMEOUT, 0.5, 600.0, f.operator_timeout_s as f32),
        ParamSpec::real(param::OP_HOLD, 0.0, 3600.0, f.operator_lost_hold_s as f32),
    ];
    let g = controllers.pid_settings().gains;
    for (kind, v) in [("KP", g.kp), ("KI", g.ki), ("KD", g.kd)] {
        for dof in 0..6 {
            // Up to ten times the start-up gain (at least 1 in the gain's unit): room to tune, not to
            // type a gain a thousand times too large.
            let max = (10.0 * v[dof]).max(1.0) as f32;
            specs.push(ParamSpec::real(
                &pid_param_name(kind, dof),
                0.0,
                max,
                v[dof] as f32,
            ));
        }
    }
    ParamTable::new(specs)
}

fn controller_code(kind: ControllerKind) -> f32 {
    match kind {
        ControllerKind::Pid => 0.0,
        ControllerKind::Mpc => 1.0,
    }
}

fn controller_of(kind: operator::ControllerKind) -> ControllerKind {
    match kind {
        operator::ControllerKind::Pid => ControllerKind::Pid,
        operator::ControllerKind::Mpc => ControllerKind::Mpc,
    }
}

impl Core {
    /// A core for the autopilot `autopilot` whose overrides are accepted from `gcs_sysid`, started at
    /// `start_s`.
    pub fn new(
        cfg: DaemonConfig,
        controllers: Controllers,
        autopilot: Ident,
        gcs_sysid: u8,
        start_s: f64,
    ) -> Result<Self, LinkError> {
        let us = Ident::new(cfg.link.system_id, cfg.link.component_id);
        let params = param_table(&cfg, &controllers)?;
        let voltage_range_v = controllers.voltage_range_v();
        // Unknown voltage: the configured nominal, else the highest table (least thrust per µs).
        let assumed_voltage_v = cfg.output.nominal_battery_v.unwrap_or(voltage_range_v.1);
        tracing::info!(
            "battery voltage: T200 curves at {assumed_voltage_v:.1} V until the autopilot reports one"
        );
        let surface = surface_ref(&cfg);
        Ok(Self {
            surface,
            surface_to_save: None,
            us,
            autopilot,
            gcs_sysid,
            estimator: Estimator::new(cfg.estimate.clone()),
            supervisor: Supervisor::new(cfg.failsafe),
            plausibility: Plausibility::default(),
            ap: Autopilot::default(),
            outputs: Outputs::Ours,
            restart_due: false,
            restart_retry_at_s: None,
            monitor: OutputMonitor::new(cfg.output.servo_tolerance_us),
            gate: OperatorGate::new(cfg.link.signing_key_file.is_some()),
            operator_last_s: None,
            pilot_seen: false,
            intent: None,
            pending: None,
            target: None,
            center: None,
            envelope: cfg.envelope,
            params,
            text_id: 0,
            outbox: Vec::with_capacity(256),
            jobs: Vec::with_capacity(4),
            stats: LoopStats::default(),
            last_step: None,
            horizontal_valid: false,
            xy_resets: 0,
            start_s,
            last_tick_s: None,
            next_heartbeat_s: start_s,
            next_status_s: start_s,
            deadman_reported: None,
            rejected_telemetry: 0,
            ignored_manual_control: 0,
            stale_attitude: 0,
            voltage_range_v,
            assumed_voltage_v,
            battery: battery_voltage([None, None], voltage_range_v, assumed_voltage_v),
            controllers,
            cfg,
        })
    }

    pub fn us(&self) -> Ident {
        self.us
    }

    /// A surface-pressure source known before the first sample (the autopilot's, the saved one).
    pub fn add_surface_candidate(&mut self, c: surface::Candidate) {
        self.surface.add(c);
    }

    /// A p₀ to save for the next run (taken once).
    pub fn take_surface_to_save(&mut self) -> Option<surface::Candidate> {
        self.surface_to_save.take()
    }

    pub fn gcs_sysid(&self) -> u8 {
        self.gcs_sysid
    }

    pub fn mode(&self) -> Mode {
        self.supervisor.mode()
    }

    pub fn outputs(&self) -> Outputs {
        self.outputs
    }

    pub fn target(&self) -> Option<TargetNed> {
        self.target
    }

    pub fn estimate(&self, now_s: f64) -> Estimate {
        self.estimator.estimate(now_s)
    }

    /// The estimator, read-only (its refusals, restarts and innovation statistics).
    pub fn estimator(&self) -> &Estimator {
        &self.estimator
    }

    /// Telemetry messages from the autopilot refused as corrupt or implausible since start.
    pub fn rejected_telemetry(&self) -> u64 {
        self.rejected_telemetry
    }

    pub fn last_step(&self) -> Option<&StepOutput> {
        self.last_step.as_ref()
    }

    pub fn controller(&self) -> ControllerKind {
        self.controllers.active()
    }

    pub fn auth_counters(&self) -> crate::link::signing::AuthCounters {
        self.gate.counters()
    }

    /// Messages to send; the driver drains it after every call.
    pub fn outbox(&mut self) -> std::vec::Drain<'_, Outgoing> {
        self.outbox.drain(..)
    }

    /// Jobs to start; the driver drains it after every call.
    pub fn jobs(&mut self) -> std::vec::Drain<'_, Job> {
        self.jobs.drain(..)
    }

    /// rovctl's state as its heartbeat reports it.
    pub fn daemon_state(&self) -> DaemonState {
        match self.supervisor.mode() {
            Mode::Idle => DaemonState::Idle,
            Mode::Engaged | Mode::OperatorLost { .. } => DaemonState::Engaged,
            Mode::Yielded => DaemonState::HandedOver,
            Mode::Faulted(_) => DaemonState::Fault,
        }
    }

    fn time_boot_ms(&self, now_s: f64) -> u32 {
        ((now_s - self.start_s).max(0.0) * 1e3).min(f64::from(u32::MAX)) as u32
    }

    /// Queue a STATUSTEXT for everyone (and log it).
    fn say(&mut self, severity: MavSeverity, text: &str) {
        self.say_to(Dest::Everyone, severity, text);
    }

    fn say_to(&mut self, dest: Dest, severity: MavSeverity, text: &str) {
        self.text_id = self.text_id.wrapping_add(1).max(1);
        for msg in status::statustext(severity, text, self.text_id) {
            self.outbox.push(Outgoing { dest, msg });
        }
    }

    fn send(&mut self, dest: Dest, msg: MavMessage) {
        self.outbox.push(Outgoing { dest, msg });
    }

    // ---------------------------------------------------------------- frames in

    /// One received frame, at `now_s`.
    pub fn on_frame(&mut self, link: LinkId, frame: &Frame, now_s: f64) {
        let source = frame.source();
        if source == self.us {
            return;
        }
        if source.system_id == self.autopilot.system_id
            && source.component_id != self.us.component_id
        {
            self.on_autopilot(frame, now_s);
        }
        match &frame.msg {
            MavMessage::HEARTBEAT(d) if d.mavtype == MavType::MAV_TYPE_GCS => {
                let signed_ok = !self.gate.signing_required() || frame.auth == Auth::Verified;
                if signed_ok {
                    self.operator_last_s = Some(now_s);
                }
            }
            MavMessage::MANUAL_CONTROL(d) => self.on_manual_control(d, source),
            _ => {}
        }
        self.on_operator(link, frame, now_s);
    }

    /// The pilot takes over only from the ground station ArduSub takes overrides from (MAV_GCS_SYSID)
    /// and only with MANUAL_CONTROL addressed to the autopilot; anything else is counted and ignored.
    fn on_manual_control(&mut self, d: &crate::link::dialect::MANUAL_CONTROL_DATA, source: Ident) {
        let pilot = source.system_id == self.gcs_sysid && d.target == self.autopilot.system_id;
        if !pilot {
            self.ignored_manual_control += 1;
            if self.ignored_manual_control == 1 {
                tracing::warn!(
                    "MANUAL_CONTROL from {source} to system {} ignored: only the pilot's ground station                      (system {}) addressing the autopilot (system {}) takes over; further ones are counted",
                    d.target,
                    self.gcs_sysid,
                    self.autopilot.system_id
                );
            }
            return;
        }
        if self.stick_active(d.x, d.y, d.z, d.r) {
            self.pilot_seen = true;
        }
    }

    fn stick_active(&self, x: i16, y: i16, z: i16, r: i16) -> bool {
        let db = self.cfg.pilot_stick_deadband;
        let beyond = |v: i16, centre: f64, half: f64| ((f64::from(v) - centre) / half).abs() > db;
        beyond(x, 0.0, 1000.0)
            || beyond(y, 0.0, 1000.0)
            || beyond(r, 0.0, 1000.0)
            || beyond(z, 500.0, 500.0)
    }

    /// Telemetry from the autopilot's system (ArduSub and the DVL extension beside it).
    fn on_autopilot(&mut self, frame: &Frame, now_s: f64) {
        let Some(decoded) = telemetry::decode(&frame.msg, &self.plausibility) else {
            return;
        };
        let m = match decoded {
            Ok(m) => m,
            Err(rejected) => {
                self.rejected_telemetry += 1;
                tracing::debug!("telemetry refused: {rejected}");
                return;
            }
        };
        use telemetry::Measurement as T;
        let from_autopilot = frame.source() == self.autopilot;
        match m {
            T::Heartbeat(h) if from_autopilot && h.is_ardusub() => {
                self.on_heartbeat(h.armed, now_s)
            }
            T::Attitude(a) if from_autopilot => {
                if !self.attitude_in_order(a.time_boot_ms, now_s) {
                    return;
                }
                self.fuse(Measurement::Attitude {
                    t_s: now_s,
                    rpy_rad: [a.roll_rad, a.pitch_rad, a.yaw_rad],
                    pqr_rad_s: [a.p_rad_s, a.q_rad_s, a.r_rad_s],
                });
            }
            T::Pressure(p)
                if from_autopilot && p.sensor == self.cfg.streams.depth_sensor.index() =>
            {
                self.on_depth_pressure(p.press_abs_hpa * 100.0, now_s)
            }
            T::LocalPosition(p) if from_autopilot => {
                self.surface.on_autopilot_depth(
                    surface::AutopilotDepth {
                        message: "LOCAL_POSITION_NED z",
                        depth_m: p.down_m,
                    },
                    now_s,
                );
                self.fuse(Measurement::LocalPosition {
                    t_s: now_s,
                    pos_ned_m: [p.north_m, p.east_m, p.down_m],
                    vel_ned_m_s: [p.v_north_m_s, p.v_east_m_s, p.v_down_m_s],
                })
            }
            T::AutopilotDepth(d) if from_autopilot => self.surface.on_autopilot_depth(
                surface::AutopilotDepth {
                    message: d.source,
                    depth_m: d.depth_m,
                },
                now_s,
            ),
            T::VisionDelta(v) => self.fuse(Measurement::DvlDelta {
                t_s: now_s,
                dt_s: v.dt_s,
                delta_body_m: v.delta_body_m,
                confidence: v.confidence_pct.round().clamp(0.0, 100.0) as u8,
            }),
            T::Distance(d) if d.pointing_down() => self.fuse(Measurement::Altitude {
                t_s: now_s,
                altitude_m: d.distance_m,
            }),
            T::Power(p) if from_autopilot => {
                self.ap.sys_voltage_v = self.ap.sys_voltage_filter.push(p.voltage_v);
                self.update_battery();
            }
            T::Battery(b) if from_autopilot && b.id == 0 => {
                self.ap.battery_voltage_v = self.ap.battery_voltage_filter.push(b.voltage_v);
                self.update_battery();
            }
            T::ServoOutputs(s) if from_autopilot && s.port == 0 => self.on_servo(&s.pwm_us, now_s),
            T::GlobalOrigin(g) if from_autopilot => self.ap.origin = Some(g),
            T::StatusText(t) if from_autopilot && t.is_deadman_announcement() => {
                self.ap.announced = true;
                tracing::info!("autopilot: {}", t.text);
            }
            _ => {}
        }
    }

    /// A depth-sensor sample: it decides p₀ until that is known, then it is a depth.
    fn on_depth_pressure(&mut self, pressure_pa: f64, now_s: f64) {
        if self.surface.known_pa().is_none() {
            match self.surface.on_pressure(pressure_pa, now_s) {
                Some(surface::Change::Known(c, note)) => {
                    let depth_m = (pressure_pa - c.p0_pa) / self.surface_rho_g();
                    tracing::info!(
                        "surface pressure p0 {:.0} Pa from {} ({note}): depth now {depth_m:.2} m",
                        c.p0_pa,
                        c.source
                    );
                    self.estimator.set_surface_pressure_pa(c.p0_pa);
                    if !matches!(c.source, surface::Source::Saved { .. }) {
                        self.surface_to_save = Some(c);
                    }
                }
                Some(surface::Change::Refused(why)) => {
                    tracing::error!("depth refused: {why}");
                    self.say(
                        MavSeverity::MAV_SEVERITY_ERROR,
                        "rovctl: no depth: surface pressure sources disagree (see the log)",
                    );
                }
                None => {}
            }
            if self.surface.known_pa().is_none() {
                return;
            }
        }
        self.fuse(Measurement::Depth {
            t_s: now_s,
            pressure_pa,
        });
    }

    fn surface_rho_g(&self) -> f64 {
        self.cfg.estimate.water_density_kg_m3 * self.cfg.estimate.gravity_m_s2
    }

    /// Whether an ATTITUDE sample continues the autopilot's timeline (fuse it). A sample more than 1 s
    /// older than the newest is out of order, or the first of a rebooted autopilot's: it is not fused,
    /// and only [`REWOUND_SAMPLES_FOR_REBOOT`] such samples in a row, each newer than the one before,
    /// make a reboot (a single stray or replayed frame must not redo the start-up).
    fn attitude_in_order(&mut self, t_ms: u32, now_s: f64) -> bool {
        let Some(newest) = self.ap.boot_ms else {
            self.ap.boot_ms = Some(t_ms);
            return true;
        };
        if t_ms.saturating_add(1000) >= newest {
            self.ap.rewound = None;
            self.ap.boot_ms = Some(newest.max(t_ms));
            return true;
        }
        self.stale_attitude += 1;
        let run = match self.ap.rewound {
            Some((last, n)) if t_ms > last => n + 1,
            _ => 1,
        };
        self.ap.rewound = Some((t_ms, run));
        if run < REWOUND_SAMPLES_FOR_REBOOT {
            tracing::debug!(
                "ATTITUDE time_boot_ms {t_ms} behind {newest}: not fused ({run} in a row)"
            );
            return false;
        }
        self.autopilot_restarted(
            &format!(
                "ATTITUDE.time_boot_ms restarted: {run} samples in a row at {t_ms} ms, behind {newest} ms"
            ),
            now_s,
        );
        self.ap.boot_ms = Some(t_ms);
        true
    }

    fn fuse(&mut self, m: Measurement) {
        if let Err(r) = self.estimator.update(&m) {
            tracing::debug!("estimate: {r}");
        }
    }

    fn on_heartbeat(&mut self, armed: bool, now_s: f64) {
        let gap = self
            .ap
            .last_heartbeat_s
            .map(|last| now_s - last)
            .filter(|gap| *gap > self.cfg.failsafe.autopilot_timeout_s);
        if let Some(gap) = gap {
            self.autopilot_restarted(&format!("heartbeat back after {gap:.1} s"), now_s);
        }
        if self.ap.armed != armed && self.ap.last_heartbeat_s.is_some() {
            tracing::info!("autopilot {}", if armed { "armed" } else { "disarmed" });
        }
        self.ap.armed = armed;
        self.ap.last_heartbeat_s = Some(now_s);
    }

    /// The autopilot rebooted or the link had a gap: its parameters and stream rates may be back at
    /// their defaults. The supervisor has gone (or goes) neutral on its own; redo the start-up.
    fn autopilot_restarted(&mut self, why: &str, _now_s: f64) {
        tracing::warn!("autopilot restarted or link gap ({why}): redoing start-up");
        self.ap.announced = false;
        self.ap.servo = None;
        self.ap.boot_ms = None;
        self.ap.rewound = None;
        self.monitor.reset();
        self.restart_due = true;
        self.say(
            MavSeverity::MAV_SEVERITY_WARNING,
            "rovctl: autopilot restarted: neutral, redoing start-up",
        );
        self.start_jobs_if_idle();
    }

    fn on_servo(&mut self, pwm_us: &[u16; 8], now_s: f64) {
        self.ap.servo = Some((now_s, *pwm_us));
        if self.outputs != Outputs::Ours {
            return;
        }
        match self.monitor.check(pwm_us) {
            OutputCheck::Match | OutputCheck::NothingSent => {}
            other => {
                let n = self.monitor.consecutive_mismatches();
                if n == 1 || n == self.cfg.output.servo_mismatch_limit {
                    tracing::warn!("SERVO_OUTPUT_RAW: {other:?} ({n} in a row)");
                }
            }
        }
    }

    /// Whether the deadman script is evidently running (always true in passthrough mode).
    pub fn deadman_alive(&self, now_s: f64) -> bool {
        self.deadman_verdict(now_s) == Some(true)
    }

    /// What the autopilot shows of the deadman script: a recent SERVO_OUTPUT_RAW with pulses on all
    /// eight thruster outputs (alive) or a 0 (the script is not driving them); without a recent report,
    /// its start-up STATUSTEXT since the last boot; `None` when there is no evidence either way.
    fn deadman_verdict(&self, now_s: f64) -> Option<bool> {
        if self.cfg.output.mode == OutputMode::Passthrough {
            return Some(true);
        }
        match self.ap.servo {
            Some((t, pwm)) if now_s - t <= SERVO_REPORT_MAX_AGE_S => {
                Some(pwm.iter().all(|&p| p != 0))
            }
            _ => self.ap.announced.then_some(true),
        }
    }

    // ---------------------------------------------------------------- operator

    fn on_operator(&mut self, link: LinkId, frame: &Frame, now_s: f64) {
        let msg = &frame.msg;
        let dest = Dest::Reply(link);
        let is_param = matches!(
            msg,
            MavMessage::PARAM_REQUEST_LIST(_)
                | MavMessage::PARAM_REQUEST_READ(_)
                | MavMessage::PARAM_SET(_)
        );
        let is_operator = operator::is_operator_message(msg, self.us);
        if !is_param && !is_operator {
            return;
        }
        if is_operator {
            if let Err(why) = self.gate.admit(frame.auth) {
                let refusal = Refusal::new("signing", RefusalReason::NotAuthenticated(why));
                tracing::warn!("operator {} refused: {refusal}", frame.source());
                match operator::decode(msg, frame.source(), self.us, None) {
                    Some(input) => self.answer(dest, &input, Err(&refusal)),
                    None => self.say_to(
                        dest,
                        MavSeverity::MAV_SEVERITY_WARNING,
                        &format!("{} {refusal}", operator::TEXT_REFUSED),
                    ),
                }
                return;
            }
        }
        if is_param {
            self.on_param(dest, msg);
            return;
        }
        // Global targets are converted from the EKF origin into ArduSub's local frame, which is the
        // estimate's only while it is anchored to LOCAL_POSITION_NED.
        let est = self.estimator.estimate(now_s);
        let origin = self
            .ap
            .origin
            .filter(|_| est.horizontal_frame == crate::estimate::HorizontalFrame::LocalPosition);
        let Some(input) = operator::decode(msg, frame.source(), self.us, origin.as_ref()) else {
            return;
        };
        self.operator_last_s = Some(now_s);
        let outcome = match &input.request {
            Ok(request) => self.decide(request, now_s),
            Err(refusal) => Err(refusal.clone()),
        };
        match &outcome {
            Ok(target) => {
                tracing::info!("operator {}: {:?} accepted", input.source, input.request);
                self.answer(dest, &input, Ok(target.as_ref()));
            }
            Err(refusal) => {
                tracing::warn!("operator {}: refused: {refusal}", input.source);
                self.answer(dest, &input, Err(refusal));
            }
        }
    }

    fn answer(
        &mut self,
        dest: Dest,
        input: &OperatorInput,
        outcome: Result<Option<&TargetNed>, &Refusal>,
    ) {
        let reply = operator::reply(input, outcome);
        // The text first: a client returns on the COMMAND_ACK and shows the text it has by then.
        self.say_to(dest, reply.severity, &reply.text);
        if let Some(ack) = reply.ack {
            self.send(dest, ack);
        }
        if let Ok(Some(t)) = outcome {
            if let Ok(msg) = status::position_target(self.time_boot_ms_now(), t) {
                self.send(dest, msg);
            }
        }
    }

    fn time_boot_ms_now(&self) -> u32 {
        self.time_boot_ms(self.last_tick_s.unwrap_or(self.start_s))
    }

    /// The present pose as a target (local NED).
    fn pose_now(est: &Estimate) -> TargetNed {
        let eta = est.eta();
        TargetNed {
            north_m: eta[0],
            east_m: eta[1],
            down_m: eta[2],
            yaw_rad: model::wrap_pi(eta[5]),
        }
    }

    /// Why the thrusters cannot be engaged now, if they cannot.
    fn engage_blocked(&self, est: &Estimate, now_s: f64) -> Option<Cow<'static, str>> {
        if let Outputs::Changing(Job::Restart { .. }) = self.outputs {
            return Some("autopilot restart in progress".into());
        }
        if self.restart_due {
            return Some("autopilot restart pending".into());
        }
        match self.deadman_verdict(now_s) {
            Some(true) => {}
            Some(false) => {
                return Some(
                    "deadman script not running (outputs emit no pulse): install \
                     config/ardusub/rovctl_deadman.lua, set SCR_ENABLE=1, reboot (hil/README.md)"
                        .into(),
                )
            }
            None => {
                return Some(
                    "no SERVO_OUTPUT_RAW from the autopilot: cannot see the deadman script run"
                        .into(),
                )
            }
        }
        if !self.ap.armed {
            return Some("autopilot disarmed: arm it first".into());
        }
        if let surface::Verdict::Refused(why) = self.surface.verdict() {
            return Some(format!("no depth: {why}").into());
        }
        if !(est.valid.depth() && est.valid.attitude()) {
            return Some("no depth and attitude estimate yet".into());
        }
        None
    }

    /// Decide an operator request: `Ok(target)` (the resolved target of a goto or hold) or the refusal.
    fn decide(
        &mut self,
        request: &OperatorRequest,
        now_s: f64,
    ) -> Result<Option<TargetNed>, Refusal> {
        let est = self.estimator.estimate(now_s);
        match request {
            OperatorRequest::Release => {
                self.intent = Some(OperatorIntent::Release);
                self.pending = None;
                self.target = None;
                Ok(None)
            }
            OperatorRequest::SelectController(kind) => {
                let kind = controller_of(*kind);
                self.controllers.select(kind);
                let _ = self.params.set(param::CONTROLLER, controller_code(kind));
                self.say(
                    MavSeverity::MAV_SEVERITY_INFO,
                    &format!("rovctl: controller {}", controller_name(kind)),
                );
                Ok(None)
            }
            OperatorRequest::Identification => {
                self.controllers.select_for_identification();
                let _ = self
                    .params
                    .set(param::CONTROLLER, controller_code(ControllerKind::Pid));
                let text = "rovctl: identification run: PID without its disturbance observer";
                tracing::info!("{text}");
                self.say(MavSeverity::MAV_SEVERITY_INFO, text);
                Ok(None)
            }
            OperatorRequest::Hold => {
                let not_now =
                    |why: Cow<'static, str>| Refusal::new("hold", RefusalReason::NotNow(why));
                if let Some(why) = self.engage_blocked(&est, now_s) {
                    return Err(not_now(why));
                }
                let mut target = Self::pose_now(&est);
                target.down_m = target
                    .down_m
                    .clamp(self.envelope.min_depth_m, self.envelope.max_depth_m);
                self.check_target(&target, &est)?;
                self.engage(Pending::Goto(target, None), &est, now_s);
                Ok(Some(target))
            }
            OperatorRequest::Goto(goto) => {
                if let Some(why) = self.engage_blocked(&est, now_s) {
                    return Err(Refusal::new("goto", RefusalReason::NotNow(why)));
                }
                let moves_horizontally = goto.x_m.is_some() || goto.y_m.is_some();
                if moves_horizontally && !est.valid.horizontal_position() {
                    return Err(Refusal::new(
                        "position",
                        RefusalReason::NotNow(
                            "no horizontal position (no DVL or LOCAL_POSITION_NED): only depth and yaw"
                                .into(),
                        ),
                    ));
                }
                let now = Self::pose_now(&est);
                let active = if self.supervisor.mode().drives_thrusters() {
                    self.target
                } else {
                    None
                };
                let target = resolve(goto, &now, active.as_ref());
                self.check_target(&target, &est)?;
                if let Some(r) = &goto.rates {
                    if let Err(ReferenceError::TooFast {
                        what,
                        value,
                        max,
                        limit,
                    }) = self.controllers.check_stream(r)
                    {
                        return Err(Refusal::new(
                            what,
                            RefusalReason::AboveMax { value, max, limit },
                        ));
                    }
                }
                self.engage(Pending::Goto(target, goto.rates), &est, now_s);
                Ok(Some(target))
            }
        }
    }

    /// The envelope check; the centre is where the daemon first engaged with a horizontal position.
    fn check_target(&self, target: &TargetNed, est: &Estimate) -> Result<(), Refusal> {
        let (center_north_m, center_east_m, max_radius_m) = if est.valid.horizontal_position() {
            let (n, e) = self.center.unwrap_or((est.eta()[0], est.eta()[1]));
            (n, e, self.envelope.max_radius_m)
        } else {
            // No horizontal frame: only depth and yaw are checked (x, y follow the estimate).
            (target.north_m, target.east_m, f64::INFINITY)
        };
        let envelope = operator::Envelope {
            min_depth_m: self.envelope.min_depth_m,
            max_depth_m: self.envelope.max_depth_m,
            max_radius_m,
            center_north_m,
            center_east_m,
        };
        check_envelope(&envelope, target)
    }

    /// Hand the thrusters to the controllers with `what` (re-applying the output functions first if
    /// the pilot has them).
    fn engage(&mut self, what: Pending, est: &Estimate, now_s: f64) {
        if est.valid.horizontal_position() && self.center.is_none() {
            self.center = Some((est.eta()[0], est.eta()[1]));
        }
        match self.outputs {
            Outputs::Ours => self.engage_now(what, est, now_s),
            Outputs::Pilot => {
                self.pending = Some(what);
                self.outputs = Outputs::Changing(Job::ApplyOutputMode);
                self.jobs.push(Job::ApplyOutputMode);
                self.say(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "rovctl: re-applying thruster output functions",
                );
            }
            Outputs::Changing(_) => self.pending = Some(what),
        }
    }

    fn engage_now(&mut self, what: Pending, est: &Estimate, now_s: f64) {
        if !self.supervisor.mode().drives_thrusters() {
            self.controllers.engage(&est.eta(), now_s);
        }
        let Pending::Goto(target, rates) = what;
        let sp = Setpoint {
            x_m: target.north_m,
            y_m: target.east_m,
            z_m: target.down_m,
            yaw_rad: target.yaw_rad,
        };
        let planned = match &rates {
            Some(r) => self.controllers.stream(&sp, r, now_s),
            None => self.controllers.goto(&sp, now_s),
        };
        if let Err(e) = planned {
            tracing::error!("reference: {e}");
            return;
        }
        self.target = Some(target);
        self.intent = Some(OperatorIntent::Engage);
    }

    fn on_param(&mut self, dest: Dest, msg: &MavMessage) {
        let Some(action) = self.params.handle(msg, self.us) else {
            return;
        };
        match action {
            ParamAction::SendAll => {
                for i in 0..self.params.len() {
                    if let Some(m) = self.params.param_value(i) {
                        self.send(dest, m);
                    }
                }
            }
            ParamAction::Send(i) => {
                if let Some(m) = self.params.param_value(i) {
                    self.send(dest, m);
                }
            }
            ParamAction::Changed { index, old, new } => {
                if let Err(why) = self.apply_param(index, new) {
                    if let Some(spec) = self.params.spec(index) {
                        let name = spec.name.clone();
                        let _ = self.params.set(&name, old);
                        self.say_to(
                            dest,
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &format!("{} {name}: {why}", operator::TEXT_REFUSED),
                        );
                    }
                }
                if let Some(m) = self.params.param_value(index) {
                    self.send(dest, m);
                }
            }
            ParamAction::Refused { index, refusal } => {
                if let Some(m) = self.params.param_value(index) {
                    self.send(dest, m);
                }
                self.say_to(
                    dest,
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("{} {refusal}", operator::TEXT_REFUSED),
                );
            }
            ParamAction::Unknown(name) => tracing::debug!("parameter {name}: not ours"),
        }
    }

    /// Apply a changed parameter; an error reverts it.
    fn apply_param(&mut self, index: usize, value: f32) -> Result<(), String> {
        let Some(name) = self.params.spec(index).map(|s| s.name.clone()) else {
            return Ok(());
        };
        let v = f64::from(value);
        match name.as_str() {
            param::CONTROLLER => {
                let kind = if value >= 0.5 {
                    ControllerKind::Mpc
                } else {
                    ControllerKind::Pid
                };
                self.controllers.select(kind);
            }
            param::MAX_DEPTH | param::MIN_DEPTH => {
                let (min, max) = if name == param::MAX_DEPTH {
                    (self.envelope.min_depth_m, v)
                } else {
                    (v, self.envelope.max_depth_m)
                };
                if min > max {
                    return Err(format!(
                        "{} {min} would be deeper than {} {max}",
                        param::MIN_DEPTH,
                        param::MAX_DEPTH
                    ));
                }
                self.envelope.min_depth_m = min;
                self.envelope.max_depth_m = max;
            }
            param::MAX_RADIUS => self.envelope.max_radius_m = v,
            param::OP_TIMEOUT => self.supervisor.limits.operator_timeout_s = v,
            param::OP_HOLD => self.supervisor.limits.operator_lost_hold_s = v,
            _ => {
                let mut settings = *self.controllers.pid_settings();
                for dof in 0..6 {
                    if name == pid_param_name("KP", dof) {
                        settings.gains.kp[dof] = v;
                    } else if name == pid_param_name("KI", dof) {
                        settings.gains.ki[dof] = v;
                    } else if name == pid_param_name("KD", dof) {
                        settings.gains.kd[dof] = v;
                    }
                }
                self.controllers.set_pid(settings);
            }
        }
        tracing::info!("parameter {name} = {value}");
        Ok(())
    }

    // ---------------------------------------------------------------- jobs

    fn start_jobs_if_idle(&mut self) {
        if matches!(self.outputs, Outputs::Changing(_)) {
            return;
        }
        if self.restart_due {
            self.restart_due = false;
            let apply_outputs = self.outputs != Outputs::Pilot;
            let job = Job::Restart { apply_outputs };
            if apply_outputs {
                self.outputs = Outputs::Changing(job);
            }
            self.jobs.push(job);
        }
    }

    /// A job finished.
    pub fn on_job_done(&mut self, job: Job, result: JobResult, now_s: f64) {
        let failed = match &result {
            JobResult::Failed(why) => Some(why.clone()),
            _ => None,
        };
        if let JobResult::Restarted { gcs_sysid } = result {
            if gcs_sysid != self.gcs_sysid {
                tracing::warn!("GCS system id changed {} → {gcs_sysid}", self.gcs_sysid);
                self.gcs_sysid = gcs_sysid;
            }
        }
        match (job, failed) {
            (Job::RestoreMotorFunctions, None) => {
                self.outputs = Outputs::Pilot;
                self.say(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "rovctl: motor functions restored: the pilot has the thrusters",
                );
                if self.pending.is_some() {
                    // An operator asked to engage while the functions were being restored.
                    self.outputs = Outputs::Changing(Job::ApplyOutputMode);
                    self.jobs.push(Job::ApplyOutputMode);
                }
            }
            (Job::ApplyOutputMode, None) => {
                self.outputs = Outputs::Ours;
                self.monitor.reset();
                self.say(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "rovctl: thruster outputs are rovctl's again",
                );
                if let Some(what) = self.pending.take() {
                    let est = self.estimator.estimate(now_s);
                    if let Some(why) = self.engage_blocked(&est, now_s) {
                        self.say(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &format!("rovctl: not engaging: {why}"),
                        );
                    } else {
                        self.engage_now(what, &est, now_s);
                    }
                }
            }
            (Job::Restart { apply_outputs }, None) => {
                self.restart_retry_at_s = None;
                if apply_outputs {
                    self.outputs = Outputs::Ours;
                    self.monitor.reset();
                }
                self.say(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "rovctl: start-up redone after the autopilot restart",
                );
            }
            (job, Some(why)) => {
                tracing::error!("{job:?} failed: {why}");
                self.pending = None;
                // Whatever state the outputs were left in, overrides continue and stay neutral until an
                // operator engages again; a failed restart is retried.
                self.outputs = Outputs::Ours;
                if let Job::Restart { .. } = job {
                    self.restart_retry_at_s = Some(now_s + 5.0);
                    self.outputs = Outputs::Changing(job);
                }
                self.say(
                    MavSeverity::MAV_SEVERITY_ERROR,
                    &format!("rovctl: {} failed: {why}", job_name(job)),
                );
            }
        }
        self.start_jobs_if_idle();
    }

    // ---------------------------------------------------------------- tick

    /// One control period at `now_s`: the PWMs to send as RC_CHANNELS_OVERRIDE, or `None` when the
    /// outputs are the pilot's and nothing may be sent.
    pub fn tick(&mut self, now_s: f64) -> Option<[u16; 8]> {
        if let Some(last) = self.last_tick_s {
            self.stats.period_ms.push((now_s - last) * 1e3);
        }
        self.last_tick_s = Some(now_s);
        if self.restart_retry_at_s.is_some_and(|t| now_s >= t) {
            self.restart_retry_at_s = None;
            if let Outputs::Changing(job @ Job::Restart { .. }) = self.outputs {
                self.jobs.push(job);
            }
        }
        self.estimator.predict_to(now_s);
        let est = self.estimator.estimate(now_s);
        self.watch_validity(&est, now_s);

        let intent = self.intent.take();
        let pilot_active = std::mem::take(&mut self.pilot_seen);
        let wants =
            self.supervisor.mode().drives_thrusters() || intent == Some(OperatorIntent::Engage);
        let step = (wants && self.outputs == Outputs::Ours)
            .then(|| self.controllers.step(&est, now_s, self.voltage_v()));
        let age = |a: Option<f64>| a.unwrap_or(f64::INFINITY);
        let obs = Observation {
            now_s,
            autopilot_age_s: self
                .ap
                .last_heartbeat_s
                .map_or(f64::INFINITY, |t| now_s - t),
            armed: self.ap.armed,
            attitude_age_s: age(est.age_s.attitude),
            depth_age_s: age(est.age_s.depth),
            estimate_finite: est.x.iter().all(|v| v.is_finite())
                && est.valid.attitude()
                && est.valid.depth(),
            operator_age_s: self.operator_last_s.map_or(f64::INFINITY, |t| now_s - t),
            intent,
            pilot_active,
            control_finite: step.as_ref().map_or(true, |s| s.finite),
            servo_mismatches: if self.outputs == Outputs::Ours {
                self.monitor.consecutive_mismatches()
            } else {
                0
            },
            roll_rad: est.eta()[3],
            pitch_rad: est.eta()[4],
        };
        let before = self.supervisor.mode();
        if let Some(after) = self.supervisor.tick(&obs) {
            self.on_mode_change(before, after, now_s);
        }
        let drives = self.supervisor.mode().drives_thrusters() && self.outputs == Outputs::Ours;
        if !drives {
            self.controllers.idle();
        }
        self.last_step = step;
        let pwm = match self.outputs {
            Outputs::Pilot => None,
            Outputs::Changing(_) => Some(ALL_NEUTRAL_US),
            Outputs::Ours => Some(match (&step, drives) {
                (Some(s), true) => s.pwm_us,
                _ => ALL_NEUTRAL_US,
            }),
        };
        if let Some(p) = &pwm {
            self.monitor.record_sent(p);
        }
        if let Some(s) = &step {
            if let Some(ms) = s.solve_ms {
                self.stats.solve_ms.push(ms);
            }
        }
        self.periodic(now_s, &est);
        pwm
    }

    fn voltage_v(&self) -> f64 {
        self.battery.voltage_v
    }

    /// Re-resolves the battery voltage after a report; logs when its source changes (not per report).
    fn update_battery(&mut self) {
        let next = battery_voltage(
            [self.ap.sys_voltage_v, self.ap.battery_voltage_v],
            self.voltage_range_v,
            self.assumed_voltage_v,
        );
        let (was, now) = (self.battery.source, next.source);
        let changed = std::mem::discriminant(&was) != std::mem::discriminant(&now);
        self.battery = next;
        if !changed {
            return;
        }
        let (lo, hi) = self.voltage_range_v;
        match now {
            VoltageSource::Implausible { reported_v } => tracing::warn!(
                "battery voltage: {reported_v:.2} V reported, outside the T200 tables' {lo}..{hi} V: \
                 treated as unknown, T200 curves at {:.1} V (the safe side: least thrust per µs \
                 unless output.nominal_battery_v says otherwise)",
                next.voltage_v
            ),
            VoltageSource::Reported => tracing::info!(
                "battery voltage: {:.2} V reported; T200 curves follow it",
                next.voltage_v
            ),
            VoltageSource::NoReport => {}
        }
    }

    /// Horizontal validity and frame changes while engaged.
    fn watch_validity(&mut self, est: &Estimate, now_s: f64) {
        let valid = est.valid.horizontal_position();
        let engaged = self.supervisor.mode().drives_thrusters();
        if valid != self.horizontal_valid && engaged {
            let text = if valid {
                "rovctl: horizontal position valid again: holding it here"
            } else {
                "rovctl: no horizontal position: holding depth and heading only"
            };
            self.say(MavSeverity::MAV_SEVERITY_WARNING, text);
        }
        let reanchored = est.xy_resets != self.xy_resets;
        if engaged && valid && (!self.horizontal_valid || reanchored) {
            // The horizontal frame (re)appeared: hold x, y where the vehicle is now in it, instead of
            // lunging at a setpoint expressed in the old frame.
            if let Some(mut t) = self.target {
                let eta = est.eta();
                t.north_m = eta[0];
                t.east_m = eta[1];
                self.center = Some((eta[0], eta[1]));
                let sp = Setpoint {
                    x_m: t.north_m,
                    y_m: t.east_m,
                    z_m: t.down_m,
                    yaw_rad: t.yaw_rad,
                };
                if self.controllers.goto(&sp, now_s).is_ok() {
                    self.target = Some(t);
                }
            }
        }
        self.horizontal_valid = valid;
        self.xy_resets = est.xy_resets;
    }

    fn on_mode_change(&mut self, before: Mode, after: Mode, now_s: f64) {
        let severity = match after {
            Mode::Faulted(_) => MavSeverity::MAV_SEVERITY_CRITICAL,
            Mode::OperatorLost { .. } | Mode::Yielded => MavSeverity::MAV_SEVERITY_WARNING,
            _ => MavSeverity::MAV_SEVERITY_INFO,
        };
        let text = match after {
            Mode::Engaged => format!(
                "rovctl: engaged ({})",
                controller_name(self.controllers.active())
            ),
            Mode::OperatorLost { .. } => format!(
                "rovctl: operator lost: holding {:.0} s, then neutral",
                self.supervisor.limits.operator_lost_hold_s
            ),
            other => format!("rovctl: {other}"),
        };
        match after {
            Mode::Faulted(_) => tracing::error!("{text} (was {before})"),
            Mode::Yielded | Mode::OperatorLost { .. } => tracing::warn!("{text} (was {before})"),
            _ => tracing::info!("{text} (was {before})"),
        }
        self.say(severity, &text);
        if !after.drives_thrusters() {
            self.target = None;
            if self.controllers.end_identification() {
                let text = "rovctl: identification run ended: the PID's disturbance observer as configured";
                tracing::info!("{text}");
                self.say(MavSeverity::MAV_SEVERITY_INFO, text);
            }
        }
        if after == Mode::Yielded {
            self.pending = None;
            match self.outputs {
                Outputs::Ours => {
                    self.outputs = Outputs::Changing(Job::RestoreMotorFunctions);
                    self.jobs.push(Job::RestoreMotorFunctions);
                }
                Outputs::Changing(_) | Outputs::Pilot => {}
            }
        }
        let _ = now_s;
    }

    /// Heartbeat, status values, the deadman report.
    fn periodic(&mut self, now_s: f64, est: &Estimate) {
        if now_s >= self.next_heartbeat_s {
            self.next_heartbeat_s = now_s + 1.0;
            self.send(Dest::Everyone, status::heartbeat(self.daemon_state()));
        }
        if now_s >= self.next_status_s {
            self.next_status_s = now_s + 1.0 / self.cfg.status_rate_hz;
            self.status_values(now_s, est);
        }
        if self.cfg.output.mode == OutputMode::Deadman
            && now_s - self.start_s >= self.cfg.output.deadman_check_s
        {
            let verdict = self.deadman_verdict(now_s);
            let autopilot_up = self
                .ap
                .last_heartbeat_s
                .is_some_and(|t| now_s - t <= self.cfg.failsafe.autopilot_timeout_s);
            if let (Some(alive), true, Outputs::Ours) = (verdict, autopilot_up, self.outputs) {
                if self.deadman_reported == Some(alive) {
                    return;
                }
                self.deadman_reported = Some(alive);
                if alive {
                    tracing::info!("deadman script alive (thruster outputs pulse)");
                } else {
                    let text = "rovctl: deadman script not running: engage refused. Install \
                                config/ardusub/rovctl_deadman.lua, set SCR_ENABLE=1, reboot (hil/README.md)";
                    tracing::error!("{text}");
                    self.say(MavSeverity::MAV_SEVERITY_ERROR, text);
                }
            }
        }
    }

    fn status_values(&mut self, now_s: f64, est: &Estimate) {
        let t_ms = self.time_boot_ms(now_s);
        let loop_ms = self.stats.step_ms.last().unwrap_or(0.0);
        let solve_ms = self.last_step.and_then(|s| s.solve_ms).unwrap_or(0.0);
        let err_m = self.last_step.map_or(0.0, |s| s.err_m);
        for (name, value) in [
            ("loop_ms", loop_ms),
            ("solve_ms", solve_ms),
            ("err_m", err_m),
        ] {
            if let Ok(m) = status::named_value_float(t_ms, name, value) {
                self.send(Dest::Everyone, m);
            }
        }
        if let Some(t) = self.target {
            if let Ok(m) = status::position_target(t_ms, &t) {
                self.send(Dest::Everyone, m);
            }
            // How far the estimate is from the target, for `rovctl goto --wait`'s progress line.
            let (dist_m, heading_err_deg) = target_error(&t, est);
            for (name, value) in [
                (status::VALUE_DIST_M, dist_m),
                (status::VALUE_HEADING_ERR_DEG, heading_err_deg),
            ] {
                if let Ok(m) = status::named_value_float(t_ms, name, value) {
                    self.send(Dest::Everyone, m);
                }
            }
        }
    }

    /// A line for the log: what the loop is doing.
    pub fn describe(&self, now_s: f64) -> String {
        let est = self.estimator.estimate(now_s);
        let eta = est.eta();
        let used = match self.last_step.map(|s| s.used) {
            Some(Used::Mpc) => "mpc",
            Some(Used::MpcShifted) => "mpc (shifted)",
            Some(Used::PidFallback) => "pid (mpc fallback)",
            Some(Used::Pid) => "pid",
            None => controller_name(self.controllers.active()),
        };
        let mut line = format!(
            "{} | {used} | N{:.2} E{:.2} D{:.2} Y{:.0}° | {} V{:.1}",
            self.supervisor.mode(),
            eta[0],
            eta[1],
            eta[2],
            eta[5] * 180.0 / PI,
            if self.ap.armed { "armed" } else { "disarmed" },
            self.voltage_v(),
        );
        if let Some(d) = self
            .last_step
            .and_then(|s| self.controllers.disturbance(s.used))
        {
            // What the model does not explain, in the body: a current, a tether, a buoyancy error.
            line.push_str(&format!(
                " | disturbance: surge {:+.1} sway {:+.1} heave {:+.1} N",
                d[0], d[1], d[2]
            ));
        }
        let m = self.controllers.mpc().stats();
        if m.cycles > 0 {
            line.push_str(&format!(
                " | mpc {} cycles: {} fresh, {} shifted, {} fallback ({} late, {} not converged)",
                m.cycles, m.fresh, m.shifted, m.fallbacks, m.late, m.not_converged
            ));
            if let Some([xy, z, yaw]) = self.controllers.effectiveness() {
                line.push_str(&format!(
                    " | thrust per N: surge/sway ×{xy:.2} heave ×{z:.2} yaw ×{yaw:.2}"
                ));
            }
        }
        if self.gate.signing_required() {
            let c = self.gate.counters();
            line.push_str(&format!(
                " | signing: {} ok, {} unsigned, {} bad, {} replayed",
                c.accepted, c.unsigned, c.bad_signature, c.replayed
            ));
        }
        if self.rejected_telemetry > 0 {
            line.push_str(&format!(
                " | {} telemetry messages refused",
                self.rejected_telemetry
            ));
        }
        if self.stale_attitude > 0 {
            line.push_str(&format!(
                " | {} out-of-order ATTITUDE not fused",
                self.stale_attitude
            ));
        }
        if self.ignored_manual_control > 0 {
            line.push_str(&format!(
                " | {} MANUAL_CONTROL ignored (not the pilot's)",
                self.ignored_manual_control
            ));
        }
        line
    }

    /// A row for the CSV recorder.
    pub fn csv_row(&self, now_s: f64) -> [f64; CSV_COLUMNS.len()] {
        let est = self.estimator.estimate(now_s);
        let mut row = [f64::NAN; CSV_COLUMNS.len()];
        row[0] = now_s - self.start_s;
        row[1] = mode_code(self.supervisor.mode());
        for i in 0..12 {
            row[2 + i] = est.x[i];
        }
        if let Some(s) = &self.last_step {
            for i in 0..6 {
                row[14 + i] = s.reference.eta[i];
                row[20 + i] = s.tau[i];
            }
            for k in 0..8 {
                row[26 + k] = s.forces_n[k];
                row[34 + k] = f64::from(s.pwm_us[k]);
            }
            row[42] = s.solve_ms.unwrap_or(f64::NAN);
            row[43] = match s.used {
                Used::Pid => 0.0,
                Used::Mpc => 1.0,
                Used::MpcShifted => 2.0,
                Used::PidFallback => 3.0,
            };
        }
        row[44] = self.voltage_v();
        row[45] = self.stats.step_ms.last().unwrap_or(f64::NAN);
        row
    }

    /// Everything is neutral and the outputs are rovctl's (for shutdown: the last ticks).
    pub fn force_neutral(&mut self) {
        self.intent = Some(OperatorIntent::Release);
        self.target = None;
    }
}

/// Distance from the estimate to `t` (m) and the heading error, target minus estimate, in −180..180°.
pub fn target_error(t: &TargetNed, est: &Estimate) -> (f64, f64) {
    let eta = est.eta();
    let d = [t.north_m - eta[0], t.east_m - eta[1], t.down_m - eta[2]];
    let dist_m = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    (dist_m, model::wrap_pi(t.yaw_rad - eta[5]).to_degrees())
}

/// Columns of the controller CSV.
pub const CSV_COLUMNS: [&str; 46] = [
    "t_s",
    "mode",
    "u",
    "v",
    "w",
    "p",
    "q",
    "r",
    "x",
    "y",
    "z",
    "phi",
    "theta",
    "psi",
    "x_ref",
    "y_ref",
    "z_ref",
    "phi_ref",
    "theta_ref",
    "psi_ref",
    "tau_x",
    "tau_y",
    "tau_z",
    "tau_k",
    "tau_m",
    "tau_n",
    "f1",
    "f2",
    "f3",
    "f4",
    "f5",
    "f6",
    "f7",
    "f8",
    "pwm1",
    "pwm2",
    "pwm3",
    "pwm4",
    "pwm5",
    "pwm6",
    "pwm7",
    "pwm8",
    "solve_ms",
    "controller",
    "battery_v",
    "step_ms",
];

fn mode_code(mode: Mode) -> f64 {
    match mode {
        Mode::Idle => 0.0,
        Mode::Engaged => 1.0,
        Mode::OperatorLost { .. } => 2.0,
        Mode::Yielded => 3.0,
        Mode::Faulted(_) => 4.0,
    }
}

pub fn controller_name(kind: ControllerKind) -> &'static str {
    match kind {
        ControllerKind::Pid => "pid",
        ControllerKind::Mpc => "mpc",
    }
}

fn job_name(job: Job) -> &'static str {
    match job {
        Job::RestoreMotorFunctions => "restoring the motor functions",
        Job::ApplyOutputMode => "re-applying the output functions",
        Job::Restart { .. } => "start-up after the autopilot restart",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::daemon::{self as daemon_config, Overrides};
    use crate::link::dialect::{self as d, MavModeFlag, MavState};
    use crate::link::Auth;
    use mavlink::{MavHeader, MavlinkVersion};

    const AP: Ident = Ident::new(1, 1);
    const GCS: Ident = Ident::new(255, 190);

    fn config(extra: &str) -> DaemonConfig {
        let text = format!("[estimate]\nsurface_pressure_pa = 101325.0\n{extra}");
        let doc = crate::config::Document {
            origin: crate::config::Origin::Builtin("test.toml"),
            text,
        };
        daemon_config::resolve(
            doc.parse().unwrap(),
            &doc.origin,
            std::path::Path::new(""),
            &Overrides::default(),
        )
        .unwrap()
    }

    fn core(extra: &str) -> Core {
        let cfg = config(extra);
        let stack = super::super::stack::build(&cfg).unwrap();
        let controllers = Controllers::new(stack, ControllerKind::Pid, 1.0 / cfg.rate_hz);
        Core::new(cfg, controllers, AP, 255, 0.0).unwrap()
    }

    fn frame(from: Ident, msg: MavMessage) -> Frame {
        Frame {
            header: MavHeader {
                system_id: from.system_id.into(),
                component_id: from.component_id,
                sequence: 0,
            },
            msg,
            version: MavlinkVersion::V2,
            auth: Auth::Unsigned,
        }
    }

    fn heartbeat(armed: bool) -> MavMessage {
        let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if armed {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        MavMessage::HEARTBEAT(d::HEARTBEAT_DATA {
            custom_mode: 19,
            mavtype: MavType::MAV_TYPE_SUBMARINE,
            autopilot: d::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn gcs_heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(d::HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: d::MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn attitude(t_ms: u32) -> MavMessage {
        MavMessage::ATTITUDE(d::ATTITUDE_DATA {
            time_boot_ms: t_ms,
            ..d::ATTITUDE_DATA::DEFAULT
        })
    }

    /// SCALED_PRESSURE2 at `depth_m` of fresh water below 101 325 Pa.
    fn pressure(t_ms: u32, depth_m: f64) -> MavMessage {
        let pa = 101_325.0 + 997.0 * 9.80665 * depth_m;
        MavMessage::SCALED_PRESSURE2(d::SCALED_PRESSURE2_DATA {
            time_boot_ms: t_ms,
            press_abs: (pa / 100.0) as f32,
            ..d::SCALED_PRESSURE2_DATA::DEFAULT
        })
    }

    fn servo(pwm: [u16; 8]) -> MavMessage {
        MavMessage::SERVO_OUTPUT_RAW(d::SERVO_OUTPUT_RAW_DATA {
            servo1_raw: pwm[0],
            servo2_raw: pwm[1],
            servo3_raw: pwm[2],
            servo4_raw: pwm[3],
            servo5_raw: pwm[4],
            servo6_raw: pwm[5],
            servo7_raw: pwm[6],
            servo8_raw: pwm[7],
            ..d::SERVO_OUTPUT_RAW_DATA::DEFAULT
        })
    }

    fn setpoint(n: f32, e: f32, z: f32) -> MavMessage {
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(d::SET_POSITION_TARGET_LOCAL_NED_DATA {
            x: n,
            y: e,
            z,
            type_mask: status::position_yaw_mask(),
            target_system: 1,
            target_component: 191,
            coordinate_frame: d::MavFrame::MAV_FRAME_LOCAL_NED,
            ..d::SET_POSITION_TARGET_LOCAL_NED_DATA::DEFAULT
        })
    }

    fn local_position(t_ms: u32, depth_m: f64) -> MavMessage {
        MavMessage::LOCAL_POSITION_NED(d::LOCAL_POSITION_NED_DATA {
            time_boot_ms: t_ms,
            z: depth_m as f32,
            ..d::LOCAL_POSITION_NED_DATA::DEFAULT
        })
    }

    /// Feeds the autopilot's telemetry (with LOCAL_POSITION_NED at the origin) from `t0` to `t1` (s) at
    /// 20 Hz with `depth_m`, ticking the core at every sample; returns the last PWMs. SERVO_OUTPUT_RAW
    /// reports what the core last commanded (`servo_us` before the first command), or 0 throughout
    /// when `servo_us` is 0 (the deadman script is not running).
    fn fly(
        c: &mut Core,
        t0: f64,
        t1: f64,
        armed: bool,
        depth_m: f64,
        servo_us: u16,
    ) -> Option<[u16; 8]> {
        fly_with(c, t0, t1, armed, depth_m, servo_us, true)
    }

    fn fly_with(
        c: &mut Core,
        t0: f64,
        t1: f64,
        armed: bool,
        depth_m: f64,
        servo_us: u16,
        position: bool,
    ) -> Option<[u16; 8]> {
        let mut t = t0;
        let mut last = None;
        let mut outputs = [servo_us; 8];
        while t < t1 {
            let ms = (t * 1e3) as u32;
            if ((t * 20.0).round() as u64) % 20 == 0 {
                c.on_frame(LinkId::Autopilot, &frame(AP, heartbeat(armed)), t);
                c.on_frame(LinkId::Operator, &frame(GCS, gcs_heartbeat()), t);
            }
            c.on_frame(LinkId::Autopilot, &frame(AP, attitude(ms)), t);
            c.on_frame(LinkId::Autopilot, &frame(AP, pressure(ms, depth_m)), t);
            c.on_frame(LinkId::Autopilot, &frame(AP, servo(outputs)), t);
            if position {
                c.on_frame(
                    LinkId::Autopilot,
                    &frame(AP, local_position(ms, depth_m)),
                    t,
                );
            }
            last = c.tick(t);
            if let (Some(p), true) = (last, servo_us != 0) {
                outputs = p;
            }
            t += 0.05;
        }
        last
    }

    /// The STATUSTEXTs in the outbox, chunks joined.
    fn texts(c: &mut Core) -> Vec<String> {
        let mut out: Vec<(u16, String)> = Vec::new();
        for o in c.outbox() {
            if let MavMessage::STATUSTEXT(d) = o.msg {
                let t = d.text.to_str().unwrap_or("").to_string();
                match out.last_mut() {
                    Some((id, acc)) if d.id != 0 && *id == d.id => acc.push_str(&t),
                    _ => out.push((d.id, t)),
                }
            }
        }
        out.into_iter().map(|(_, t)| t).collect()
    }

    fn command(cmd: d::MavCmd, p1: f32) -> MavMessage {
        MavMessage::COMMAND_LONG(d::COMMAND_LONG_DATA {
            command: cmd,
            param1: p1,
            target_system: 1,
            target_component: 191,
            ..d::COMMAND_LONG_DATA::DEFAULT
        })
    }

    #[test]
    fn identification_run_flies_the_pid_without_its_observer_until_release() {
        let mut c = core("");
        c.controllers.select(ControllerKind::Mpc);
        fly(&mut c, 0.0, 1.0, true, 0.5, 1500);
        let identify = command(d::MavCmd::MAV_CMD_USER_1, 2.0);
        c.on_frame(LinkId::Operator, &frame(GCS, identify), 1.0);
        let t = texts(&mut c).join("|");
        assert!(t.contains("identification run"), "{t}");
        assert_eq!(c.controller(), ControllerKind::Pid);
        assert!(c.controllers.identification());
        c.on_frame(LinkId::Operator, &frame(GCS, setpoint(0.0, 0.0, 1.0)), 1.0);
        fly(&mut c, 1.0, 3.0, true, 0.5, 1500);
        assert_eq!(c.mode(), Mode::Engaged);
        assert_eq!(c.controllers.disturbance(Used::Pid), None, "observer off");

        let release = command(d::MavCmd::MAV_CMD_NAV_GUIDED_ENABLE, 0.0);
        c.on_frame(LinkId::Operator, &frame(GCS, release), 3.0);
        fly(&mut c, 3.0, 4.0, true, 0.5, 1500);
        let t = texts(&mut c).join("|");
        assert!(t.contains("identification run ended"), "{t}");
        assert!(!c.controllers.identification());
        assert!(
            c.controllers.disturbance(Used::Pid).is_some(),
            "observer back"
        );
    }

    #[test]
    fn refuses_to_engage_while_disarmed_then_engages_armed() {
        let mut c = core("");
        fly(&mut c, 0.0, 1.0, false, 0.5, 1500);
        c.on_frame(LinkId::Operator, &frame(GCS, setpoint(0.0, 0.0, 2.0)), 1.0);
        let t = texts(&mut c).join("|");
        assert!(t.contains("refused") && t.contains("disarmed"), "{t}");
        fly(&mut c, 1.0, 2.0, true, 0.5, 1500);
        c.on_frame(LinkId::Operator, &frame(GCS, setpoint(0.0, 0.0, 2.0)), 2.0);
        let pwm = fly(&mut c, 2.0, 4.0, true, 0.5, 1500).unwrap();
        assert_eq!(c.mode(), Mode::Engaged);
        assert!(
            pwm.iter().any(|&p| p != 1500),
            "the vehicle is 1.5 m above its goal: {pwm:?}"
        );
        let t = texts(&mut c).join("|");
        assert!(t.contains("accepted goto") && t.contains("engaged"), "{t}");
    }

    #[test]
    fn stale_attitude_goes_neutral_and_stays_latched() {
        let mut c = core("");
        fly(&mut c, 0.0, 1.0, true, 0.5, 1500);
        c.on_frame(LinkId::Operator, &frame(GCS, setpoint(0.0, 0.0, 2.0)), 1.0);
        fly(&mut c, 1.0, 2.0, true, 0.5, 1500);
        assert_eq!(c.mode(), Mode::Engaged);
        // Depth keeps coming, ATTITUDE stops at t = 2 s.
        let mut t = 2.0;
        let mut pwm = None;
        while t < 2.7 {
            c.on_frame(
                LinkId::Autopilot,
                &frame(AP, pressure((t * 1e3) as u32, 0.5)),
                t,
            );
            pwm = c.tick(t);
            t += 0.05;
        }
        assert!(matches!(
            c.mode(),
            Mode::Faulted(super::super::supervisor::Fault::AttitudeStale { .. })
        ));
        assert_eq!(pwm, Some(ALL_NEUTRAL_US));
        assert_eq!(c.target(), None, "no active setpoint while neutral");
        let pwm = fly(&mut c, 2.7, 3.5, true, 0.5, 1500);
        assert_eq!(
            pwm,
            Some(ALL_NEUTRAL_US),
            "fresh telemetry alone does not re-engage"
        );
    }

    #[test]
    fn refused_setpoint_leaves_the_active_one() {
        let mut c = core("");
        fly(&mut c, 0.0, 1.0, true, 0.5, 1500);
        c.on_frame(LinkId::Operator, &frame(GCS, setpoint(0.0, 0.0, 2.0)), 1.0);
        fly(&mut c, 1.0, 1.5, true, 0.5, 1500);
        let before = c.target();
        assert!(before.is_some());
        for bad in [
            setpoint(0.0, 0.0, 150.0),
            setpoint(f32::NAN, 0.0, 2.0),
            setpoint(60.0, 0.0, 2.0),
        ] {
            c.on_frame(LinkId::Operator, &frame(GCS, bad), 1.5);
        }
        let t = texts(&mut c).join("|");
        assert!(
            t.contains("max_depth_m") && t.contains("not finite") && t.contains("max_radius_m"),
            "{t}"
        );
        assert_eq!(c.target(), before);
    }

    #[test]
    fn pilot_joystick_hands_over_and_an_explicit_command_takes_back() {
        let mut c = core("");
        fly(&mut c, 0.0, 1.0, true, 0.5, 1500);
        c.on_frame(LinkId::Operator, &frame(GCS, setpoint(0.0, 0.0, 2.0)), 1.0);
        fly(&mut c, 1.0, 1.5, true, 0.5, 1500);
        let stick = MavMessage::MANUAL_CONTROL(d::MANUAL_CONTROL_DATA {
            x: 0,
            y: 0,
            z: 900,
            r: 0,
            target: 1,
            ..d::MANUAL_CONTROL_DATA::DEFAULT
        });
        c.on_frame(LinkId::Autopilot, &frame(GCS, stick), 1.5);
        assert_eq!(c.tick(1.55), Some(ALL_NEUTRAL_US));
        assert_eq!(c.mode(), Mode::Yielded);
        assert_eq!(
            c.jobs().collect::<Vec<_>>(),
            vec![Job::RestoreMotorFunctions]
        );
        c.on_job_done(Job::RestoreMotorFunctions, JobResult::Done, 1.6);
        assert_eq!(c.outputs(), Outputs::Pilot);
        assert_eq!(
            c.tick(1.65),
            None,
            "no overrides while the pilot has the motors"
        );
        // A goto re-applies the output functions first, then engages.
        c.on_frame(LinkId::Operator, &frame(GCS, setpoint(0.0, 0.0, 1.0)), 1.7);
        assert_eq!(c.jobs().collect::<Vec<_>>(), vec![Job::ApplyOutputMode]);
        assert_eq!(c.tick(1.75), Some(ALL_NEUTRAL_US));
        c.on_job_done(Job::ApplyOutputMode, JobResult::Done, 1.8);
        fly(&mut c, 1.8, 2.2, true, 0.5, 1500);
        assert_eq!(c.mode(), Mode::Engaged);
    }

    #[test]
    fn a_reboot_is_detected_and_start_up_redone() {
        let mut c = core("");
        fly(&mut c, 0.0, 5.0, true, 0.5, 1500);
        // time_boot_ms starts again near zero and counts on: three samples in a row make a reboot.
        c.on_frame(LinkId::Autopilot, &frame(AP, attitude(20)), 5.05);
        c.on_frame(LinkId::Autopilot, &frame(AP, attitude(40)), 5.07);
        assert!(
            c.jobs().next().is_none(),
            "two samples are not yet evidence"
        );
        c.on_frame(LinkId::Autopilot, &frame(AP, attitude(60)), 5.09);
        let jobs: Vec<_> = c.jobs().collect();
        assert_eq!(
            jobs,
            vec![Job::Restart {
                apply_outputs: true
            }]
        );
        let est = c.estimate(5.1);
        c.on_frame(LinkId::Operator, &frame(GCS, setpoint(0.0, 0.0, 2.0)), 5.1);
        let t = texts(&mut c).join("|");
        assert!(
            t.contains("restart"),
            "engage refused during the restart: {t}"
        );
        c.on_job_done(
            Job::Restart {
                apply_outputs: true,
            },
            JobResult::Restarted { gcs_sysid: 250 },
            5.2,
        );
        assert_eq!(c.gcs_sysid(), 250);
        assert_eq!(c.outputs(), Outputs::Ours);
        assert!(est.valid.depth());
    }

    #[test]
    fn without_a_horizontal_position_only_depth_and_yaw_are_taken() {
        let mut c = core("");
        fly_with(&mut c, 0.0, 1.0, true, 0.5, 1500, false);
        c.on_frame(LinkId::Operator, &frame(GCS, setpoint(3.0, 0.0, 2.0)), 1.0);
        let t = texts(&mut c).join("|");
        assert!(
            t.contains("refused") && t.contains("no horizontal position"),
            "{t}"
        );
        // Depth and yaw only (x, y ignored by the type_mask): accepted, and the loop pushes down.
        let mut depth_only = setpoint(0.0, 0.0, 2.0);
        if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) = &mut depth_only {
            sp.type_mask |= d::PositionTargetTypemask::POSITION_TARGET_TYPEMASK_X_IGNORE
                | d::PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Y_IGNORE;
        }
        c.on_frame(LinkId::Operator, &frame(GCS, depth_only), 1.0);
        fly_with(&mut c, 1.0, 3.0, true, 0.5, 1500, false);
        assert_eq!(c.mode(), Mode::Engaged);
        let step = c.last_step().copied().unwrap();
        assert!(
            step.tau[2] > 0.0,
            "heave towards the deeper goal: {}",
            step.tau
        );
        assert!(
            step.tau[0].abs() < 1e-9 && step.tau[1].abs() < 1e-9,
            "no horizontal control: {}",
            step.tau
        );
    }

    #[test]
    fn dead_deadman_script_refuses_with_the_install_hint() {
        let mut c = core("");
        fly(&mut c, 0.0, 1.0, true, 0.5, 0);
        c.on_frame(LinkId::Operator, &frame(GCS, setpoint(0.0, 0.0, 2.0)), 1.0);
        let t = texts(&mut c).join("|");
        assert!(t.contains("refused") && t.contains("hil/README.md"), "{t}");
    }

    #[test]
    fn parameter_changes_apply_and_inconsistent_ones_revert() {
        let mut c = core("");
        let set = |name: &str, v: f32| {
            MavMessage::PARAM_SET(d::PARAM_SET_DATA {
                param_value: v,
                target_system: 1,
                target_component: 191,
                param_id: name.into(),
                param_type: d::MavParamType::MAV_PARAM_TYPE_REAL32,
            })
        };
        c.on_frame(
            LinkId::Operator,
            &frame(GCS, set(param::MAX_DEPTH, 10.0)),
            0.0,
        );
        assert_eq!(c.envelope.max_depth_m, 10.0);
        c.on_frame(
            LinkId::Operator,
            &frame(GCS, set(param::MIN_DEPTH, 20.0)),
            0.0,
        );
        assert_eq!(
            c.envelope.min_depth_m, 0.0,
            "min deeper than max is reverted"
        );
        let echoed: Vec<f32> = c
            .outbox()
            .filter_map(|o| match o.msg {
                MavMessage::PARAM_VALUE(p) => Some(p.param_value),
                _ => None,
            })
            .collect();
        assert_eq!(echoed, vec![10.0, 0.0]);
        c.on_frame(
            LinkId::Operator,
            &frame(GCS, set(param::CONTROLLER, 1.0)),
            0.0,
        );
        assert_eq!(c.controller(), ControllerKind::Mpc);
    }

    fn attitude_rp(t_ms: u32, roll_rad: f32, pitch_rad: f32) -> MavMessage {
        MavMessage::ATTITUDE(d::ATTITUDE_DATA {
            time_boot_ms: t_ms,
            roll: roll_rad,
            pitch: pitch_rad,
            ..d::ATTITUDE_DATA::DEFAULT
        })
    }

    /// Engaged at 0.5 m, then the vehicle rolls over (ATTITUDE ramps to 60° in 0.5 s and stays):
    /// neutral once it has lasted failsafe.max_tilt_s, with a critical STATUSTEXT; latched.
    #[test]
    fn sustained_roll_goes_neutral_with_a_statustext() {
        let mut c = core("[failsafe]\nmax_tilt_deg = 45.0\nmax_tilt_s = 1.0\n");
        fly(&mut c, 0.0, 1.0, true, 0.5, 1500);
        c.on_frame(LinkId::Operator, &frame(GCS, setpoint(0.0, 0.0, 0.5)), 1.0);
        fly(&mut c, 1.0, 2.0, true, 0.5, 1500);
        assert_eq!(c.mode(), Mode::Engaged);
        let _ = texts(&mut c);
        let mut t: f64 = 2.0;
        let mut pwm = None;
        let mut outputs = [1500u16; 8];
        let mut faulted_at = None;
        while t < 5.0 {
            let ms = (t * 1e3) as u32;
            let roll = (60f64.to_radians() * ((t - 2.0) / 0.5).min(1.0)) as f32;
            if ((t * 20.0).round() as u64) % 20 == 0 {
                c.on_frame(LinkId::Autopilot, &frame(AP, heartbeat(true)), t);
                c.on_frame(LinkId::Operator, &frame(GCS, gcs_heartbeat()), t);
            }
            c.on_frame(LinkId::Autopilot, &frame(AP, attitude_rp(ms, roll, 0.0)), t);
            c.on_frame(LinkId::Autopilot, &frame(AP, pressure(ms, 0.5)), t);
            c.on_frame(LinkId::Autopilot, &frame(AP, servo(outputs)), t);
            c.on_frame(LinkId::Autopilot, &frame(AP, local_position(ms, 0.5)), t);
            pwm = c.tick(t);
            if let Some(p) = pwm {
                outputs = p;
            }
            if faulted_at.is_none() && matches!(c.mode(), Mode::Faulted(_)) {
                faulted_at = Some(t);
            }
            t += 0.05;
        }
        assert!(
            matches!(
                c.mode(),
                Mode::Faulted(super::super::supervisor::Fault::Tilt { .. })
            ),
            "{:?}",
            c.mode()
        );
        // Beyond 45° from about t = 2.37 s; the fault one max_tilt_s later, not before.
        let at = faulted_at.unwrap();
        assert!((3.3..3.6).contains(&at), "faulted at {at:.2} s");
        assert_eq!(pwm, Some(ALL_NEUTRAL_US));
        let t = texts(&mut c).join("|");
        assert!(t.contains("tilt") && t.contains("roll 60"), "{t}");
    }

    /// The voltage for the T200 curves: implausible reports are unknown, and unknown takes the safe
    /// side. Judged on Blue Robotics' data: the PWM chosen for a force, applied to a full 4S battery
    /// (16.8 V), must deliver no more than the force asked, and be no farther from 1500 µs than that
    /// battery's own curve asks. Both up to the published data's scatter: between 1600 and 1670 µs the
    /// 20 V sheet lies up to ~3 % below the 16 and 18 V ones (0.01 kgf resolution), which is 3 µs, 0.3 N.
    /// The old behaviour, 0 V clamped to the 10 V curve, delivers 1.8x the force there.
    #[test]
    fn implausible_battery_voltage_is_unknown_and_safe() {
        let actuation = crate::config::actuation::load(None)
            .unwrap()
            .build()
            .unwrap();
        let c = core("");
        let (lo, hi) = c.voltage_range_v;
        assert_eq!((lo, hi), (10.0, 20.0), "the shipped T200 tables");
        assert_eq!(
            c.assumed_voltage_v, hi,
            "no nominal configured: the highest table"
        );
        for reported in [
            Some(0.0),
            Some(f64::NAN),
            Some(f64::INFINITY),
            Some(5.0),
            Some(25.2),
            None,
        ] {
            let b = battery_voltage([reported, None], (lo, hi), c.assumed_voltage_v);
            assert_eq!(b.voltage_v, hi, "{reported:?}");
            assert_ne!(b.source, VoltageSource::Reported, "{reported:?}");
            for k in -16..=20 {
                let force_n = 2.5 * f64::from(k);
                let pwm = actuation.curves.pwm_us(force_n, b.voltage_v);
                let used = i32::from(pwm) - 1500;
                let full = i32::from(actuation.curves.pwm_us(force_n, 16.8)) - 1500;
                assert!(
                    used.abs() <= full.abs() + 3,
                    "{reported:?}, {force_n} N: {used} µs vs {full} µs at 16.8 V"
                );
                let delivered_n = actuation.curves.force_n(f64::from(pwm), 16.8);
                assert!(
                    delivered_n.abs() <= 1.03 * force_n.abs() + 0.05,
                    "{reported:?}: {force_n} N asked, {delivered_n:.2} N on a full battery"
                );
            }
        }
        // A plausible SYS_STATUS wins; an implausible one falls to BATTERY_STATUS.
        let b = battery_voltage([Some(15.8), Some(15.9)], (lo, hi), hi);
        assert_eq!((b.voltage_v, b.source), (15.8, VoltageSource::Reported));
        let b = battery_voltage([Some(0.0), Some(15.9)], (lo, hi), hi);
        assert_eq!((b.voltage_v, b.source), (15.9, VoltageSource::Reported));
        // A configured nominal is the assumption instead.
        let c = core("[output]\nnominal_battery_v = 16.8\n");
        assert_eq!(c.assumed_voltage_v, 16.8);
        assert_eq!(c.voltage_v(), 16.8);
    }

    /// Through the link: SYS_STATUS at 0 V (no power module) is unknown, 5 V passes the decoder but is
    /// outside the tables: both leave the safe assumption; 15.8 V is used once three reports said so, and
    /// then one outlier (5 V, 30 V) moves nothing: the curves follow the median of the last five.
    #[test]
    fn sys_status_voltage_reaches_the_curves_only_when_plausible_and_filtered() {
        let mut c = core("");
        let sys = |mv: u16| {
            MavMessage::SYS_STATUS(d::SYS_STATUS_DATA {
                voltage_battery: mv,
                current_battery: -1,
                battery_remaining: -1,
                ..d::SYS_STATUS_DATA::DEFAULT
            })
        };
        let feed = |c: &mut Core, mv: u16, n: usize| {
            for _ in 0..n {
                c.on_frame(LinkId::Autopilot, &frame(AP, sys(mv)), 0.1);
            }
            c.voltage_v()
        };
        assert_eq!(feed(&mut c, 0, 3), 20.0);
        assert_eq!(feed(&mut c, 5000, 5), 20.0);
        assert_eq!(feed(&mut c, 15_800, 2), 20.0, "two reports are a minority");
        assert_eq!(feed(&mut c, 15_800, 3), 15.8);
        for outlier_mv in [5000, 30_000, 11_000] {
            assert_eq!(feed(&mut c, outlier_mv, 1), 15.8, "{outlier_mv} mV once");
            assert_eq!(feed(&mut c, 15_800, 4), 15.8);
        }
        assert_eq!(
            feed(&mut c, 5000, 3),
            20.0,
            "a majority of implausible reports"
        );
    }

    /// MANUAL_CONTROL is the pilot only from the GCS system id ArduSub takes overrides from, addressed
    /// to the autopilot; other senders or targets are counted and change nothing.
    #[test]
    fn manual_control_from_others_is_ignored_and_counted() {
        let mut c = core("");
        fly(&mut c, 0.0, 1.0, true, 0.5, 1500);
        c.on_frame(LinkId::Operator, &frame(GCS, setpoint(0.0, 0.0, 2.0)), 1.0);
        fly(&mut c, 1.0, 1.5, true, 0.5, 1500);
        assert_eq!(c.mode(), Mode::Engaged);
        let stick = |target: u8| {
            MavMessage::MANUAL_CONTROL(d::MANUAL_CONTROL_DATA {
                target,
                x: 800,
                z: 500,
                ..d::MANUAL_CONTROL_DATA::DEFAULT
            })
        };
        for (from, target) in [(Ident::new(42, 190), 1), (GCS, 7), (Ident::new(1, 1), 1)] {
            c.on_frame(LinkId::Operator, &frame(from, stick(target)), 1.5);
            fly(&mut c, 1.5, 1.6, true, 0.5, 1500);
            assert_eq!(c.mode(), Mode::Engaged, "{from} → {target}");
        }
        assert_eq!(c.ignored_manual_control, 3);
        assert!(c.describe(1.6).contains("3 MANUAL_CONTROL ignored"));
        c.on_frame(LinkId::Operator, &frame(GCS, stick(1)), 1.6);
        fly(&mut c, 1.6, 1.7, true, 0.5, 1500);
        assert_eq!(c.mode(), Mode::Yielded, "the pilot's stick takes over");
    }

    /// One ATTITUDE with time_boot_ms going backwards (a stray or replayed frame) is not fused and redoes
    /// nothing; three in a row on a new timeline are a reboot.
    #[test]
    fn one_backwards_attitude_is_not_a_reboot_three_in_a_row_are() {
        let mut c = core("");
        fly(&mut c, 0.0, 3.0, true, 0.5, 1500);
        c.on_frame(LinkId::Autopilot, &frame(AP, attitude(100)), 3.0);
        fly(&mut c, 3.0, 3.5, true, 0.5, 1500);
        assert!(
            c.jobs().next().is_none(),
            "no restart job for one stray frame"
        );
        assert!(!c.restart_due);
        assert_eq!(c.stale_attitude, 1);
        // A reboot: the autopilot's clock starts again and keeps counting.
        for (k, t) in [3.50, 3.55, 3.60].iter().enumerate() {
            c.on_frame(
                LinkId::Autopilot,
                &frame(AP, attitude(200 + 50 * k as u32)),
                *t,
            );
        }
        let jobs: Vec<Job> = c.jobs().collect();
        assert!(matches!(jobs.as_slice(), [Job::Restart { .. }]), "{jobs:?}");
    }
}
