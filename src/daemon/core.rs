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
//!
//! Split by concern: this file holds the state and the helpers every part uses; `frames` takes the
//! autopilot's telemetry and the pilot's sticks in, `operator_requests` decides setpoints, commands
//! and parameter changes, `tick` runs the control period, the jobs and the status reports.

use std::borrow::Cow;
use std::f64::consts::PI;

use super::battery::MedianFilter;
use super::control::{ControllerKind, Controllers, StepOutput, Used};
use super::stats::LoopStats;
use super::supervisor::{Mode, Observation, OperatorIntent, Supervisor};
use super::surface::{self, SurfaceRef};
use super::thrust_memory::Offer;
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

mod frames;
mod operator_requests;
mod tick;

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
    /// The mismatch count's reaching its limit was logged; cleared once the window is clean.
    servo_limit_logged: bool,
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
    /// The thrust-effectiveness estimate offered for the next run when it has moved.
    thrust_offer: Option<Offer>,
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
        let thrust_offer = controllers.effectiveness().map(Offer::new);
        Ok(Self {
            surface,
            surface_to_save: None,
            thrust_offer,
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
            monitor: OutputMonitor::new(
                cfg.output.servo_tolerance_us,
                cfg.output.servo_mismatch_window,
            ),
            servo_limit_logged: false,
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

    /// The thrust-effectiveness estimate κ̂ to save for the next run, when it has moved by more than
    /// [`super::thrust_memory::SAVE_CHANGE`] since the last one taken (or the run's start), at most every
    /// [`super::thrust_memory::SAVE_INTERVAL_S`] (`now_s` on the core's clock).
    pub fn take_thrust_to_save(&mut self, now_s: f64) -> Option<[f64; 3]> {
        let kappa = self.controllers.effectiveness()?;
        self.thrust_offer.as_mut()?.take(kappa, now_s)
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
mod tests;
