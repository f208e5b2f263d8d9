//! The ArduSub persona: what the autopilot says and does on the wire, given simulated time.
//!
//! It owns the parameters, RC input, the output stage, the stream table, arming, the flight mode, the
//! failsafes and the boot/reboot cycle. It never touches a socket: incoming messages arrive through
//! [`Persona::handle`], outgoing ones go into an [`Outbox`].
//!
//! Behaviour worth knowing (ArduSub's, unless marked *sim*):
//! - Boot: ArduSub's `init_rc_in` overrides channels 1..8 to 1500 µs and 9..11 to 1100 µs; those
//!   overrides expire after RC_OVERRIDE_TIME and the inputs keep the values (no receiver). Mode MANUAL (19),
//!   disarmed. Boot texts "ArduSub V…" and "Frame: VECTORED_6DOF". Scripting starts if SCR_ENABLE = 1 (a
//!   change of SCR_ENABLE takes effect at the next boot); the deadman script sends
//!   "rovctl deadman: running…" `script_status_delay_s` later.
//! - Messages addressed to another system or component are ignored; target 0 is broadcast.
//! - RC_CHANNELS_OVERRIDE only from the system id in MAV_GCS_SYSID (also counts as pilot input and as
//!   GCS contact). MANUAL_CONTROL from that system becomes overrides of channels 1..11 as ArduSub's
//!   joystick code does (buttons are not emulated: camera 1500, lights and video switch 1100).
//! - Pilot-input failsafe (FS_PILOT_INPUT 1 warn, 2 disarm) after FS_PILOT_TIMEOUT without pilot input:
//!   "Lost manual control", channels 1..6 overridden to 1500, then disarm. *sim*: arming restarts the
//!   timer. (ArduSub SITL compiles this failsafe out; set FS_PILOT_INPUT = 0 to match SITL.)
//! - GCS failsafe (FS_GCS_ENABLE) once a GCS was seen, while armed, after FS_GCS_TIMEOUT without
//!   heartbeat, override or MANUAL_CONTROL from it: 1 warn, 2 disarm, 3 ALT_HOLD, 4 SURFACE.
//! - HEARTBEAT system_status: CRITICAL while armed with a failsafe latched, ACTIVE when armed, else
//!   STANDBY. *sim*: modes are accepted and echoed, but the mixer acts as in MANUAL in every mode; modes
//!   that need a position estimate (AUTO, GUIDED, CIRCLE, POSHOLD) are refused without the DVL.
//! - Reboot (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN param1 = 1, refused while armed; or SIM_REBOOT = 1/2 at
//!   any time): silence for `reboot_s` (no heartbeat, nothing answered, every output without pulse),
//!   then a boot. Parameters persist unless the storage was erased (MAV_CMD_PREFLIGHT_STORAGE param1 = 2),
//!   SIM_REBOOT = 2, or `reboot_resets_params`. The DVL extension runs on the companion and keeps talking.

use super::outputs::{norm_input, OutputInputs, Outputs};
use super::params::{ParamTable, SetOutcome, N_SERVOS};
use super::plant::{Knobs, Plant};
use super::rc::{override_fields, RcInput, N_CHANNELS};
use super::sensors::Sensors;
use super::streams::{id, IntervalError, Streams};
use crate::actuation::{PWM_MAX_US, PWM_MIN_US};
use crate::config::sim::{PersonaConfig, SimConfig};
use crate::config::ConfigError;
use mavlink::dialects::ardupilotmega::*;
use mavlink::MavHeader;

/// ArduSub flight modes the persona accepts: (number, needs a position estimate).
const MODES: [(u32, bool); 9] = [
    (0, false),  // STABILIZE
    (1, false),  // ACRO
    (2, false),  // ALT_HOLD
    (3, true),   // AUTO
    (4, true),   // GUIDED
    (7, true),   // CIRCLE
    (9, false),  // SURFACE
    (16, true),  // POSHOLD
    (19, false), // MANUAL
];
const MODE_MANUAL: u32 = 19;
const MODE_ALT_HOLD: u32 = 2;
const MODE_SURFACE: u32 = 9;
const GUIDED_FAMILY: [u32; 4] = [3, 4, 7, 16];

/// ArduSub `init_rc_in`: boot overrides, channels 1..8 and 9..11 (µs).
const BOOT_CENTRE_US: u16 = 1500;
const BOOT_LOW_US: u16 = 1100;
/// Pilot channels ArduSub's failsafe neutralises (1..6).
const PILOT_CHANNELS: usize = 6;

/// One outgoing frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Outgoing {
    pub header: MavHeader,
    pub msg: MavMessage,
}

/// Outgoing frames with per-component sequence numbers.
#[derive(Debug, Clone)]
pub struct Outbox {
    system_id: u8,
    seq: [u8; 256],
    frames: Vec<Outgoing>,
}

impl Outbox {
    pub fn new(system_id: u8) -> Self {
        Outbox {
            system_id,
            seq: [0; 256],
            frames: Vec::with_capacity(256),
        }
    }

    /// Queues `msg` from `component_id`.
    pub fn push(&mut self, component_id: u8, msg: MavMessage) {
        let seq = &mut self.seq[component_id as usize];
        self.frames.push(Outgoing {
            header: MavHeader {
                system_id: self.system_id as u32,
                component_id,
                sequence: *seq,
            },
            msg,
        });
        *seq = seq.wrapping_add(1);
    }

    pub fn frames(&self) -> &[Outgoing] {
        &self.frames
    }

    pub fn drain(&mut self) -> std::vec::Drain<'_, Outgoing> {
        self.frames.drain(..)
    }

    pub fn clear(&mut self) {
        self.frames.clear();
    }
}

/// What a handler may look at and write to.
pub struct World<'a> {
    pub now_us: u64,
    pub plant: &'a Plant,
    pub sensors: &'a mut Sensors,
    pub out: &'a mut Outbox,
}

/// What to do after a command's COMMAND_ACK went out.
enum After {
    Nothing,
    Send(u32),
    Reboot { reset_params: bool },
}

/// The persona.
#[derive(Debug, Clone)]
pub struct Persona {
    cfg: PersonaConfig,
    system_id: u8,
    component_id: u8,
    pub params: ParamTable,
    storage_erased: bool,
    pub rc: RcInput,
    pub outputs: Outputs,
    pub streams: Streams,
    armed: bool,
    custom_mode: u32,
    boot_us: u64,
    reboot_until_us: Option<u64>,
    reboot_resets: bool,
    last_pilot_input_us: u64,
    pilot_failsafe: bool,
    last_gcs_us: Option<u64>,
    gcs_failsafe: bool,
    script_status_at_us: Option<u64>,
    baro_calibration_due: bool,
    first_boot: bool,
}

impl Persona {
    /// A persona with `cfg`'s parameters, not yet booted (call [`Persona::boot`]).
    pub fn new(cfg: &SimConfig) -> Result<Self, ConfigError> {
        Ok(Persona {
            cfg: cfg.persona.clone(),
            system_id: cfg.link.system_id,
            component_id: cfg.link.component_id,
            params: ParamTable::ardusub(cfg)?,
            storage_erased: false,
            rc: RcInput::default(),
            outputs: Outputs::default(),
            streams: Streams::new(&cfg.streams, 0),
            armed: false,
            custom_mode: MODE_MANUAL,
            boot_us: 0,
            reboot_until_us: None,
            reboot_resets: false,
            last_pilot_input_us: 0,
            pilot_failsafe: false,
            last_gcs_us: None,
            gcs_failsafe: false,
            script_status_at_us: None,
            baro_calibration_due: false,
            first_boot: true,
        })
    }

    // ---- state ----

    pub fn armed(&self) -> bool {
        self.armed
    }
    pub fn custom_mode(&self) -> u32 {
        self.custom_mode
    }
    pub fn rebooting(&self) -> bool {
        self.reboot_until_us.is_some()
    }
    /// The sixteen output PWMs (0 = no pulse).
    pub fn servo_pwm_us(&self) -> &[u16; N_SERVOS] {
        self.outputs.pwm_us()
    }
    pub fn time_boot_ms(&self, now_us: u64) -> u32 {
        (now_us.saturating_sub(self.boot_us) / 1000) as u32
    }
    pub fn component_id(&self) -> u8 {
        self.component_id
    }
    pub fn gcs_sysid(&self) -> u8 {
        self.params.int(self.params.ix.gcs_sysid) as u8
    }

    /// The plant knobs the SIM_* parameters set.
    pub fn knobs(&self) -> Knobs {
        let p = &self.params;
        Knobs {
            current_speed_m_s: p.value(p.ix.sim_cur_spd) as f64,
            current_direction_rad: (p.value(p.ix.sim_cur_dir) as f64).to_radians(),
            current_variation_m_s: p.value(p.ix.sim_cur_var) as f64,
            battery_voltage_v: p.value(p.ix.sim_batt_volt) as f64,
            seabed_depth_m: p.value(p.ix.sim_seabed_d) as f64,
        }
    }
    pub fn noise_scale(&self) -> f64 {
        self.params.value(self.params.ix.sim_noise) as f64
    }
    pub fn dvl_enabled(&self) -> bool {
        self.params.int(self.params.ix.sim_dvl_enable) == 1
    }
    pub fn dvl_rate_hz(&self) -> f64 {
        self.params.value(self.params.ix.sim_dvl_rate) as f64
    }
    /// The "EKF" has a position source (the DVL).
    pub fn has_position(&self) -> bool {
        self.dvl_enabled()
    }

    // ---- boot and reboot ----

    /// Power-on at `now_us`.
    pub fn boot(&mut self, now_us: u64, out: &mut Outbox) {
        if self.storage_erased || self.reboot_resets || self.cfg.reboot_resets_params {
            self.params.reset_defaults();
        }
        self.storage_erased = false;
        self.reboot_resets = false;
        let _ = self.params.set("SIM_REBOOT", 0.0);
        self.baro_calibration_due = true;
        self.boot_us = now_us;
        self.reboot_until_us = None;
        self.armed = false;
        self.custom_mode = MODE_MANUAL;
        self.rc.reset();
        for ch in 1..=8 {
            self.rc.set_override(ch, BOOT_CENTRE_US, now_us);
        }
        for ch in 9..=11 {
            self.rc.set_override(ch, BOOT_LOW_US, now_us);
        }
        let scripting = self.params.int(self.params.ix.scr_enable) == 1 && self.cfg.deadman_script;
        self.outputs.boot(scripting, now_us);
        self.streams.reset(now_us);
        self.last_pilot_input_us = now_us;
        self.pilot_failsafe = false;
        self.last_gcs_us = None;
        self.gcs_failsafe = false;
        self.script_status_at_us =
            scripting.then(|| now_us + seconds_us(self.cfg.script_status_delay_s));
        let [maj, min, patch] = self.cfg.firmware_version;
        self.text(
            out,
            MavSeverity::MAV_SEVERITY_INFO,
            &format!("ArduSub V{maj}.{min}.{patch} (rovctl sim)"),
        );
        self.text(out, MavSeverity::MAV_SEVERITY_INFO, "Frame: VECTORED_6DOF");
    }

    /// Whether the barometers calibrate their ground pressure (the first step after a boot).
    pub fn baro_calibration_due(&self) -> bool {
        self.baro_calibration_due
    }

    /// ArduPilot's boot calibration: BARO1/2_GND_PRESS = what each barometer reads now (`now_pa`).
    /// At the first boot a start value from `persona.params` is kept instead: it stands for an autopilot
    /// that calibrated at the surface before the plant started (a daemon restarted under water).
    pub fn calibrate_baro(&mut self, now_pa: [f64; 2]) {
        self.baro_calibration_due = false;
        for (k, &p_pa) in now_pa.iter().enumerate() {
            let name = format!("BARO{}_GND_PRESS", k + 1);
            if self.first_boot && self.cfg.params.contains_key(&name) {
                continue;
            }
            let _ = self.params.set(&name, p_pa as f32);
        }
        self.first_boot = false;
    }

    /// ArduSub's depth reference: (BARO2_GND_PRESS Pa, BARO_SPEC_GRAV), once calibrated.
    pub fn depth_reference(&self) -> Option<(f64, f64)> {
        let p = &self.params;
        let ground_pa = f64::from(p.value(p.ix.baro_gnd_press[1]));
        let spec_grav = f64::from(p.value(p.ix.baro_spec_grav));
        (ground_pa > 0.0).then_some((ground_pa, spec_grav))
    }

    /// Starts a reboot at `now_us`: silence for `reboot_s`, then [`Persona::boot`].
    pub fn start_reboot(&mut self, now_us: u64, reset_params: bool) {
        self.armed = false;
        self.reboot_resets |= reset_params;
        self.reboot_until_us = Some(now_us + seconds_us(self.cfg.reboot_s));
        self.outputs.boot(false, now_us);
    }

    // ---- per step ----

    /// Everything time does before a physics step: reboot completion, RC input, failsafes, the script,
    /// the outputs.
    pub fn update(&mut self, now_us: u64, out: &mut Outbox) {
        if let Some(until) = self.reboot_until_us {
            if now_us >= until {
                self.boot(now_us, out);
            }
        }
        if !self.rebooting() {
            let p = &self.params;
            let override_time_s = p.value(p.ix.rc_override_time);
            let receiver = p.int(p.ix.sim_rc_fail) == 0;
            self.rc.update(now_us, override_time_s, receiver);
            self.pilot_input_failsafe(now_us, out);
            self.gcs_failsafe(now_us, out);
            let hold_us = seconds_us(self.cfg.deadman_hold_s);
            let period_us = seconds_us(self.cfg.script_period_s);
            self.outputs
                .script
                .run(now_us, self.armed, hold_us, period_us);
            if self.script_status_at_us.is_some_and(|t| now_us >= t) {
                self.script_status_at_us = None;
                let text = format!(
                    "rovctl deadman: running, hold {} ms, sysid {} compid {}",
                    (self.cfg.deadman_hold_s * 1000.0).round(),
                    self.gcs_sysid(),
                    self.cfg.deadman_component_id
                );
                self.text(out, MavSeverity::MAV_SEVERITY_INFO, &text);
            }
        }
        self.outputs.compute(&OutputInputs {
            params: &self.params,
            rc: &self.rc,
            armed: self.armed,
            rebooting: self.rebooting(),
            now_us,
        });
    }

    /// Streams due at `w.now_us` (nothing while rebooting).
    pub fn emit_streams(&mut self, w: &mut World) {
        if self.rebooting() {
            return;
        }
        let mut due = [0u32; super::streams::STREAMED.len()];
        let mut n = 0;
        self.streams.due(w.now_us, |id| {
            due[n] = id;
            n += 1;
        });
        for &msg_id in &due[..n] {
            if let Some(msg) = self.message(msg_id, w) {
                w.out.push(self.component_id, msg);
            }
        }
    }

    fn pilot_input_failsafe(&mut self, now_us: u64, out: &mut Outbox) {
        let p = &self.params;
        let mode = p.int(p.ix.fs_pilot_input);
        let timeout_us = seconds_us(p.value(p.ix.fs_pilot_timeout) as f64);
        if mode == 0 || now_us < self.last_pilot_input_us + timeout_us {
            self.pilot_failsafe = false;
            return;
        }
        if self.pilot_failsafe {
            return;
        }
        self.pilot_failsafe = true;
        self.text(
            out,
            MavSeverity::MAV_SEVERITY_CRITICAL,
            "Lost manual control",
        );
        for ch in 1..=PILOT_CHANNELS {
            self.rc.set_override(ch, BOOT_CENTRE_US, now_us);
        }
        if mode == 2 {
            self.armed = false;
        }
    }

    fn gcs_failsafe(&mut self, now_us: u64, out: &mut Outbox) {
        let p = &self.params;
        let action = p.int(p.ix.fs_gcs_enable);
        let timeout_us = seconds_us(p.value(p.ix.fs_gcs_timeout) as f64);
        let Some(last) = self.last_gcs_us else {
            return;
        };
        if action == 0 || !self.armed || now_us < last + timeout_us {
            self.gcs_failsafe = false;
            return;
        }
        if self.gcs_failsafe {
            return;
        }
        self.gcs_failsafe = true;
        self.text(out, MavSeverity::MAV_SEVERITY_CRITICAL, "GCS Failsafe");
        match action {
            2 => self.armed = false,
            3 => self.custom_mode = MODE_ALT_HOLD,
            4 => self.custom_mode = MODE_SURFACE,
            _ => {}
        }
    }

    // ---- incoming ----

    /// Handles one message from `header`'s sender at `w.now_us`.
    // SET_MODE and REQUEST_DATA_STREAM are deprecated in MAVLink; ArduSub still answers them.
    #[allow(deprecated)]
    pub fn handle(&mut self, header: &MavHeader, msg: &MavMessage, w: &mut World) {
        if self.rebooting() {
            return;
        }
        let now = w.now_us;
        let from_gcs = header.system_id == self.gcs_sysid() as u32;
        let me = |system: u8, component: u8| self.targeted(system, component);
        match msg {
            MavMessage::HEARTBEAT(_) if from_gcs => self.last_gcs_us = Some(now),
            MavMessage::PARAM_REQUEST_LIST(m) if me(m.target_system, m.target_component) => {
                for i in 0..self.params.listed_len() {
                    let pv = self.params.param_value(i);
                    w.out.push(self.component_id, MavMessage::PARAM_VALUE(pv));
                }
            }
            MavMessage::PARAM_REQUEST_READ(m) if me(m.target_system, m.target_component) => {
                let index = if m.param_index >= 0 {
                    Some(m.param_index as usize).filter(|&i| i < self.params.len())
                } else {
                    m.param_id
                        .to_str()
                        .ok()
                        .and_then(|n| self.params.index_of(n))
                };
                if let Some(i) = index {
                    let pv = self.params.param_value(i);
                    w.out.push(self.component_id, MavMessage::PARAM_VALUE(pv));
                }
            }
            MavMessage::PARAM_SET(m) if me(m.target_system, m.target_component) => {
                self.param_set(m, w)
            }
            MavMessage::COMMAND_LONG(m) if me(m.target_system, m.target_component) => {
                let p = [
                    m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7,
                ];
                self.command(header, m.command, &p, w);
            }
            MavMessage::COMMAND_INT(m) if me(m.target_system, m.target_component) => {
                let p = [
                    m.param1, m.param2, m.param3, m.param4, m.x as f32, m.y as f32, m.z,
                ];
                self.command(header, m.command, &p, w);
            }
            MavMessage::SET_MODE(m) if m.target_system == self.system_id => {
                let _ = self.set_mode(m.custom_mode);
            }
            MavMessage::REQUEST_DATA_STREAM(m) if me(m.target_system, m.target_component) => {
                let start = m.start_stop != 0;
                self.streams
                    .request_data_stream(m.req_stream_id, m.req_message_rate, start, now);
            }
            MavMessage::RC_CHANNELS_OVERRIDE(m) if from_gcs => {
                let fields = override_fields(m);
                self.rc.apply_override_message(&fields, now);
                self.last_pilot_input_us = now;
                self.last_gcs_us = Some(now);
                let dc = self.cfg.deadman_component_id;
                if dc == 0 || header.component_id == dc {
                    self.outputs.script.queue(&fields[..8]);
                }
            }
            MavMessage::MANUAL_CONTROL(m) if from_gcs && m.target == self.system_id => {
                self.manual_control(m, now)
            }
            MavMessage::TIMESYNC(m) if m.tc1 == 0 => {
                let reply = TIMESYNC_DATA {
                    tc1: (now as i64).saturating_mul(1000),
                    ts1: m.ts1,
                    target_system: header.system_id as u8,
                    target_component: header.component_id,
                };
                w.out.push(self.component_id, MavMessage::TIMESYNC(reply));
            }
            _ => {}
        }
    }

    fn targeted(&self, system: u8, component: u8) -> bool {
        (system == 0 || system == self.system_id)
            && (component == 0 || component == self.component_id)
    }

    fn param_set(&mut self, m: &PARAM_SET_DATA, w: &mut World) {
        let Ok(name) = m.param_id.to_str() else {
            return;
        };
        let dvl_before = self.dvl_enabled();
        let outcome = self.params.set(name, m.param_value);
        let Some(index) = self.params.index_of(name) else {
            return;
        };
        match outcome {
            SetOutcome::Unknown => return,
            SetOutcome::Set(_) | SetOutcome::Refused(_) => {
                w.out.push(
                    self.component_id,
                    MavMessage::PARAM_VALUE(self.params.param_value(index)),
                );
            }
        }
        if let SetOutcome::Set(v) = outcome {
            if index == self.params.ix.sim_reboot && v > 0.0 {
                self.start_reboot(w.now_us, v >= 2.0);
            }
            if self.dvl_enabled() && !dvl_before {
                w.sensors.restart_dvl(w.plant, w.now_us, self.dvl_rate_hz());
            }
        }
    }

    fn manual_control(&mut self, m: &MANUAL_CONTROL_DATA, now: u64) {
        let gain = self.cfg.joystick_gain;
        // ArduSub's joystick.cpp: ±1000 on x, y, r → ±400·gain µs; 0..1000 on z → 800·gain µs around 500.
        let rpy_scale = 400.0 * gain / 1000.0;
        let throttle_scale = 800.0 * gain / 1000.0;
        let pwm = |v: f64| {
            v.round()
                .clamp(f64::from(PWM_MIN_US), f64::from(PWM_MAX_US)) as u16
        };
        let centre = BOOT_CENTRE_US as f64;
        let fields: [(usize, u16); 11] = [
            (1, BOOT_CENTRE_US),                                      // pitch (no trim)
            (2, BOOT_CENTRE_US),                                      // roll
            (3, pwm(centre + (m.z as f64 - 500.0) * throttle_scale)), // throttle
            (4, pwm(centre + m.r as f64 * rpy_scale)),                // yaw
            (5, pwm(centre + m.x as f64 * rpy_scale)),                // forward
            (6, pwm(centre + m.y as f64 * rpy_scale)),                // lateral
            (7, BOOT_CENTRE_US),                                      // camera pan
            (8, BOOT_CENTRE_US),                                      // camera tilt
            (9, BOOT_LOW_US),                                         // lights 1
            (10, BOOT_LOW_US),                                        // lights 2
            (11, BOOT_LOW_US),                                        // video switch
        ];
        for (ch, v) in fields {
            self.rc.set_override(ch, v, now);
        }
        self.last_pilot_input_us = now;
        self.last_gcs_us = Some(now);
    }

    fn set_mode(&mut self, mode: u32) -> MavResult {
        match MODES.iter().find(|(m, _)| *m == mode) {
            Some(&(_, needs_position)) if !needs_position || self.has_position() => {
                self.custom_mode = mode;
                MavResult::MAV_RESULT_ACCEPTED
            }
            Some(_) => MavResult::MAV_RESULT_FAILED,
            None => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }

    fn command(&mut self, header: &MavHeader, command: MavCmd, p: &[f32; 7], w: &mut World) {
        let (result, after) = self.command_result(command, p, w);
        let ack = COMMAND_ACK_DATA {
            command,
            result,
            progress: 0,
            result_param2: 0,
            target_system: header.system_id as u8,
            target_component: header.component_id,
        };
        w.out.push(self.component_id, MavMessage::COMMAND_ACK(ack));
        match after {
            After::Nothing => {}
            After::Send(msg_id) => {
                if let Some(msg) = self.message(msg_id, w) {
                    w.out.push(self.component_id, msg);
                }
            }
            After::Reboot { reset_params } => self.start_reboot(w.now_us, reset_params),
        }
    }

    // GET_MESSAGE_INTERVAL and REQUEST_AUTOPILOT_CAPABILITIES are deprecated; ArduSub still answers them.
    #[allow(deprecated)]
    fn command_result(
        &mut self,
        command: MavCmd,
        p: &[f32; 7],
        w: &mut World,
    ) -> (MavResult, After) {
        use MavCmd::*;
        use MavResult::*;
        let now = w.now_us;
        let done = |r| (r, After::Nothing);
        match command {
            MAV_CMD_COMPONENT_ARM_DISARM => {
                if p[0] == 1.0 {
                    if !self.armed {
                        self.armed = true;
                        self.last_pilot_input_us = now;
                    }
                    done(MAV_RESULT_ACCEPTED)
                } else if p[0] == 0.0 {
                    self.armed = false;
                    done(MAV_RESULT_ACCEPTED)
                } else {
                    done(MAV_RESULT_DENIED)
                }
            }
            MAV_CMD_SET_MESSAGE_INTERVAL => {
                let msg_id = p[0];
                if msg_id < 0.0 || msg_id.fract() != 0.0 {
                    return done(MAV_RESULT_DENIED);
                }
                match self.streams.set_interval(msg_id as u32, p[1] as f64, now) {
                    Ok(()) => done(MAV_RESULT_ACCEPTED),
                    Err(IntervalError::NotStreamed) => done(MAV_RESULT_FAILED),
                    Err(IntervalError::BadInterval) => done(MAV_RESULT_DENIED),
                }
            }
            MAV_CMD_GET_MESSAGE_INTERVAL => {
                let msg_id = p[0] as u32;
                match self.streams.interval_us(msg_id) {
                    Ok(interval) => {
                        let reply = MESSAGE_INTERVAL_DATA {
                            interval_us: interval.map_or(-1, |i| i.min(i32::MAX as u64) as i32),
                            message_id: msg_id as u16,
                        };
                        w.out
                            .push(self.component_id, MavMessage::MESSAGE_INTERVAL(reply));
                        done(MAV_RESULT_ACCEPTED)
                    }
                    Err(_) => done(MAV_RESULT_FAILED),
                }
            }
            MAV_CMD_REQUEST_MESSAGE => {
                let msg_id = p[0] as u32;
                if self.can_send(msg_id) {
                    (MAV_RESULT_ACCEPTED, After::Send(msg_id))
                } else {
                    done(MAV_RESULT_FAILED)
                }
            }
            MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                (MAV_RESULT_ACCEPTED, After::Send(id::AUTOPILOT_VERSION))
            }
            MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN => {
                if self.armed {
                    done(MAV_RESULT_FAILED)
                } else if p[0] == 1.0 {
                    (
                        MAV_RESULT_ACCEPTED,
                        After::Reboot {
                            reset_params: false,
                        },
                    )
                } else if p[0] == 0.0 {
                    done(MAV_RESULT_ACCEPTED)
                } else {
                    done(MAV_RESULT_UNSUPPORTED)
                }
            }
            MAV_CMD_PREFLIGHT_STORAGE => {
                if self.armed {
                    done(MAV_RESULT_FAILED)
                } else if p[0] == 2.0 {
                    self.storage_erased = true;
                    self.text(
                        w.out,
                        MavSeverity::MAV_SEVERITY_WARNING,
                        "All parameters reset, reboot board",
                    );
                    done(MAV_RESULT_ACCEPTED)
                } else {
                    // Parameters are stored on every set already.
                    done(MAV_RESULT_ACCEPTED)
                }
            }
            MAV_CMD_DO_SET_MODE => {
                if (p[0] as u32) & (MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as u32)
                    == 0
                {
                    done(MAV_RESULT_UNSUPPORTED)
                } else {
                    done(self.set_mode(p[1] as u32))
                }
            }
            MAV_CMD_DO_SET_SERVO => {
                let servo = p[0] as usize;
                let pwm = p[1].clamp(0.0, u16::MAX as f32) as u16;
                if self.outputs.do_set_servo(&self.params, servo, pwm) {
                    done(MAV_RESULT_ACCEPTED)
                } else {
                    done(MAV_RESULT_FAILED)
                }
            }
            _ => done(MAV_RESULT_UNSUPPORTED),
        }
    }

    fn can_send(&self, msg_id: u32) -> bool {
        match msg_id {
            id::AUTOPILOT_VERSION => true,
            id::LOCAL_POSITION_NED => self.has_position(),
            _ => self.streams.interval_us(msg_id).is_ok(),
        }
    }

    // ---- outgoing ----

    fn text(&self, out: &mut Outbox, severity: MavSeverity, text: &str) {
        let msg = STATUSTEXT_DATA {
            severity,
            text: text.into(),
            id: 0,
            chunk_seq: 0,
        };
        out.push(self.component_id, MavMessage::STATUSTEXT(msg));
    }

    /// Builds message `msg_id` for now, `None` if it does not exist at this moment.
    pub fn message(&mut self, msg_id: u32, w: &mut World) -> Option<MavMessage> {
        let t_ms = self.time_boot_ms(w.now_us);
        let plant = w.plant;
        let s = &mut *w.sensors;
        Some(match msg_id {
            id::HEARTBEAT => MavMessage::HEARTBEAT(self.heartbeat()),
            id::SYS_STATUS => MavMessage::SYS_STATUS(self.sys_status(plant, s)),
            id::SYSTEM_TIME => MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
                time_unix_usec: 0,
                time_boot_ms: t_ms,
            }),
            id::SCALED_PRESSURE => MavMessage::SCALED_PRESSURE(s.scaled_pressure(t_ms)),
            id::ATTITUDE => MavMessage::ATTITUDE(s.attitude(plant, t_ms)),
            id::LOCAL_POSITION_NED => {
                if !self.has_position() {
                    return None;
                }
                MavMessage::LOCAL_POSITION_NED(s.local_position_ned(plant, t_ms))
            }
            id::GLOBAL_POSITION_INT => MavMessage::GLOBAL_POSITION_INT(s.global_position_int(
                plant,
                t_ms,
                self.has_position(),
            )),
            id::SERVO_OUTPUT_RAW => MavMessage::SERVO_OUTPUT_RAW(self.servo_output_raw(w.now_us)),
            id::RC_CHANNELS => MavMessage::RC_CHANNELS(self.rc_channels(t_ms)),
            id::VFR_HUD => {
                let throttle = ((norm_input(self.rc.radio_in(3)) + 1.0) * 50.0).round() as u16;
                MavMessage::VFR_HUD(s.vfr_hud(plant, throttle))
            }
            id::SCALED_PRESSURE2 => MavMessage::SCALED_PRESSURE2(s.scaled_pressure2(plant, t_ms)),
            id::BATTERY_STATUS => MavMessage::BATTERY_STATUS(self.battery_status(plant, s)),
            id::AUTOPILOT_VERSION => MavMessage::AUTOPILOT_VERSION(self.autopilot_version()),
            _ => return None,
        })
    }

    /// HEARTBEAT with every field set explicitly.
    pub fn heartbeat(&self) -> HEARTBEAT_DATA {
        let mut base_mode = MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if GUIDED_FAMILY.contains(&self.custom_mode) {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
        }
        if self.armed {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        let failsafe = self.pilot_failsafe || self.gcs_failsafe;
        let system_status = match (self.armed, failsafe) {
            (true, true) => MavState::MAV_STATE_CRITICAL,
            (true, false) => MavState::MAV_STATE_ACTIVE,
            (false, _) => MavState::MAV_STATE_STANDBY,
        };
        HEARTBEAT_DATA {
            custom_mode: self.custom_mode,
            mavtype: MavType::MAV_TYPE_SUBMARINE,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode,
            system_status,
            mavlink_version: 3,
        }
    }

    fn sensors_present(&self) -> MavSysStatusSensor {
        let mut s = MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_GYRO
            | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_MAG
            | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            | MavSysStatusSensor::MAV_SYS_STATUS_AHRS
            | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_BATTERY
            | MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK;
        if self.has_position() {
            s |= MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_VISION_POSITION;
        }
        s
    }

    fn sys_status(&self, plant: &Plant, s: &mut Sensors) -> SYS_STATUS_DATA {
        let (v, i) = s.battery_reading(plant);
        let present = self.sensors_present();
        SYS_STATUS_DATA {
            onboard_control_sensors_present: present,
            onboard_control_sensors_enabled: present,
            onboard_control_sensors_health: present,
            load: 150,
            voltage_battery: millivolts(v),
            current_battery: centiamps(i),
            drop_rate_comm: 0,
            errors_comm: 0,
            errors_count1: 0,
            errors_count2: 0,
            errors_count3: 0,
            errors_count4: 0,
            battery_remaining: (plant.battery().soc() * 100.0).round() as i8,
            onboard_control_sensors_present_extended: MavSysStatusSensorExtended::empty(),
            onboard_control_sensors_enabled_extended: MavSysStatusSensorExtended::empty(),
            onboard_control_sensors_health_extended: MavSysStatusSensorExtended::empty(),
        }
    }

    fn battery_status(&self, plant: &Plant, s: &mut Sensors) -> BATTERY_STATUS_DATA {
        let (v, i) = s.battery_reading(plant);
        let b = plant.battery();
        let mut voltages = [u16::MAX; 10];
        voltages[0] = millivolts(v);
        let soc = b.soc();
        let charge_state = if soc > 0.2 {
            MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_OK
        } else if soc > 0.1 {
            MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_LOW
        } else {
            MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_CRITICAL
        };
        BATTERY_STATUS_DATA {
            current_consumed: (b.consumed_ah() * 1000.0).round() as i32,
            energy_consumed: (b.energy_j() / 100.0).round() as i32,
            temperature: i16::MAX,
            voltages,
            current_battery: centiamps(i),
            id: 0,
            battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
            mavtype: MavBatteryType::MAV_BATTERY_TYPE_LION,
            battery_remaining: (soc * 100.0).round() as i8,
            time_remaining: 0,
            charge_state,
            voltages_ext: [0; 4],
            mode: MavBatteryMode::MAV_BATTERY_MODE_UNKNOWN,
            fault_bitmask: MavBatteryFault::empty(),
        }
    }

    fn servo_output_raw(&self, now_us: u64) -> SERVO_OUTPUT_RAW_DATA {
        let s = self.outputs.pwm_us();
        SERVO_OUTPUT_RAW_DATA {
            time_usec: now_us.saturating_sub(self.boot_us) as u32,
            servo1_raw: s[0],
            servo2_raw: s[1],
            servo3_raw: s[2],
            servo4_raw: s[3],
            servo5_raw: s[4],
            servo6_raw: s[5],
            servo7_raw: s[6],
            servo8_raw: s[7],
            port: 0,
            servo9_raw: s[8],
            servo10_raw: s[9],
            servo11_raw: s[10],
            servo12_raw: s[11],
            servo13_raw: s[12],
            servo14_raw: s[13],
            servo15_raw: s[14],
            servo16_raw: s[15],
        }
    }

    fn rc_channels(&self, time_boot_ms: u32) -> RC_CHANNELS_DATA {
        let c: [u16; N_CHANNELS] = self.rc.radio_in_all();
        let receiver = self.params.int(self.params.ix.sim_rc_fail) == 0;
        RC_CHANNELS_DATA {
            time_boot_ms,
            chan1_raw: c[0],
            chan2_raw: c[1],
            chan3_raw: c[2],
            chan4_raw: c[3],
            chan5_raw: c[4],
            chan6_raw: c[5],
            chan7_raw: c[6],
            chan8_raw: c[7],
            chan9_raw: c[8],
            chan10_raw: c[9],
            chan11_raw: c[10],
            chan12_raw: c[11],
            chan13_raw: c[12],
            chan14_raw: c[13],
            chan15_raw: c[14],
            chan16_raw: c[15],
            chan17_raw: c[16],
            chan18_raw: c[17],
            chancount: if receiver { N_CHANNELS as u8 } else { 0 },
            rssi: u8::MAX,
        }
    }

    fn autopilot_version(&self) -> AUTOPILOT_VERSION_DATA {
        let [maj, min, patch] = self.cfg.firmware_version.map(u32::from);
        let official = FirmwareVersionType::FIRMWARE_VERSION_TYPE_OFFICIAL as u32;
        AUTOPILOT_VERSION_DATA {
            capabilities: MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET,
            uid: 0,
            flight_sw_version: maj << 24 | min << 16 | patch << 8 | official,
            middleware_sw_version: 0,
            os_sw_version: 0,
            board_version: 0,
            vendor_id: 0,
            product_id: 0,
            flight_custom_version: [0; 8],
            middleware_custom_version: [0; 8],
            os_custom_version: [0; 8],
            uid2: [0; 18],
        }
    }
}

fn seconds_us(s: f64) -> u64 {
    (s.max(0.0) * 1e6).round() as u64
}

fn millivolts(v: f64) -> u16 {
    (v * 1000.0).round().clamp(0.0, (u16::MAX - 1) as f64) as u16
}

fn centiamps(a: f64) -> i16 {
    (a * 100.0).round().clamp(i16::MIN as f64, i16::MAX as f64) as i16
}
