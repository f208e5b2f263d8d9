//! Configuration of the daemon (`config/rovctl.toml`, installed as `/etc/rovctl/rovctl.toml`).
//!
//! [`RawDaemonFile`] mirrors the file (every field optional, defaults as in the shipped file: an
//! `[estimate]` field a file leaves out takes the shipped file's value, the noise models measured on
//! ArduSub's telemetry, not the estimator's generic defaults; [`RawDaemonFile::parse`]); [`resolve`]
//! checks every value and returns the [`DaemonConfig`] the daemon trusts. Command-line addresses are applied
//! by the caller before resolving, so they are validated the same way.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::{check_int, check_range, ConfigError, Document, Origin};
use crate::daemon::supervisor::{FailsafeLimits, OperatorLostAction};
use crate::estimate::EstimatorSettings;
use crate::link::MISMATCH_WINDOW_MAX;

/// Shipped `config/` documents of this area, embedded in the binary.
pub const BUILTIN: &[(&str, &str)] = &[("rovctl.toml", include_str!("../../config/rovctl.toml"))];

/// Where `rovctl run` looks for its config when `--config` is not given.
pub const DEFAULT_PATH: &str = "/etc/rovctl/rovctl.toml";

/// How the eight thruster outputs are driven (see `config/rovctl.toml`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputMode {
    /// Script1..8 (94..101) with the ArduSub-side deadman script: neutral 250 ms after our last override.
    Deadman,
    /// RCIN1..8 (51..58): the output keeps its last PWM when we stop. Supervisor mandatory.
    Passthrough,
}

impl OutputMode {
    /// SERVOn_FUNCTION value for thruster `k` (0-based) in this mode.
    pub fn servo_function(&self, k: usize) -> f32 {
        let base = match self {
            OutputMode::Deadman => 94,
            OutputMode::Passthrough => 51,
        };
        (base + k) as f32
    }
}

/// Which controller drives the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ControllerKind {
    Pid,
    Mpc,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawDaemonFile {
    pub vehicle: RawVehicle,
    pub link: RawLink,
    pub output: RawOutput,
    pub control: RawControl,
    pub failsafe: RawFailsafe,
    pub envelope: RawEnvelope,
    pub streams: RawStreams,
    pub pilot: RawPilot,
    pub status: RawStatus,
    pub estimate: EstimatorSettings,
    pub surface: RawSurface,
    pub state: RawState,
    pub telemetry: RawTelemetry,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawVehicle {
    pub params: String,
    pub thrusters: String,
    pub control: String,
    pub mpc: String,
}

impl Default for RawVehicle {
    fn default() -> Self {
        Self {
            params: "builtin:bluerov2-heavy.toml".into(),
            thrusters: "builtin:thrusters.toml".into(),
            control: "builtin:control.toml".into(),
            mpc: "builtin:mpc.toml".into(),
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawLink {
    pub autopilot: String,
    pub operator: String,
    pub system_id: i64,
    pub component_id: i64,
    pub heartbeat_wait_s: f64,
    pub stream_reassert_s: f64,
    pub reply_timeout_s: f64,
    pub attempts: i64,
    pub signing_key_file: String,
}

impl Default for RawLink {
    fn default() -> Self {
        Self {
            autopilot: "udpin:127.0.0.1:14770".into(),
            operator: String::new(),
            system_id: 1,
            component_id: 191,
            heartbeat_wait_s: 30.0,
            stream_reassert_s: 10.0,
            reply_timeout_s: 1.0,
            attempts: 3,
            signing_key_file: String::new(),
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawOutput {
    pub mode: OutputMode,
    pub neutral_hold_s: f64,
    pub servo_mismatch_limit: i64,
    pub servo_mismatch_window: i64,
    pub servo_tolerance_us: i64,
    pub deadman_check_s: f64,
    pub nominal_battery_v: Option<f64>,
}

impl Default for RawOutput {
    fn default() -> Self {
        Self {
            mode: OutputMode::Deadman,
            neutral_hold_s: 0.5,
            servo_mismatch_limit: 10,
            servo_mismatch_window: 40,
            servo_tolerance_us: 10,
            deadman_check_s: 3.0,
            nominal_battery_v: None,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawControl {
    pub rate_hz: f64,
    pub controller: ControllerKind,
    pub effectiveness_memory_h: f64,
}

impl Default for RawControl {
    fn default() -> Self {
        Self {
            rate_hz: 20.0,
            controller: ControllerKind::Pid,
            effectiveness_memory_h: 168.0,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawFailsafe {
    pub telemetry_max_age_s: f64,
    pub autopilot_timeout_s: f64,
    pub operator_timeout_s: f64,
    pub operator_lost_action: OperatorLostAction,
    pub operator_lost_hold_s: f64,
    pub max_tilt_deg: f64,
    pub max_tilt_s: f64,
}

impl Default for RawFailsafe {
    fn default() -> Self {
        Self {
            telemetry_max_age_s: 0.5,
            autopilot_timeout_s: 3.0,
            operator_timeout_s: 5.0,
            operator_lost_action: OperatorLostAction::Hold,
            operator_lost_hold_s: 30.0,
            max_tilt_deg: 45.0,
            max_tilt_s: 1.0,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawEnvelope {
    pub max_depth_m: f64,
    pub min_depth_m: f64,
    pub max_radius_m: f64,
    pub max_speed_m_s: f64,
    pub max_vertical_speed_m_s: f64,
    pub max_yaw_rate_deg_s: f64,
}

impl Default for RawEnvelope {
    fn default() -> Self {
        Self {
            max_depth_m: 100.0,
            min_depth_m: 0.0,
            max_radius_m: 50.0,
            max_speed_m_s: 0.5,
            max_vertical_speed_m_s: 0.3,
            max_yaw_rate_deg_s: 30.0,
        }
    }
}

/// Which of ArduSub's barometer messages is the depth sensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum DepthSensor {
    /// Barometer 1: on a Pixhawk or Navigator the board's own (air in the enclosure); ArduSub SITL's
    /// primary, the one its EKF uses (106 Pa of noise there).
    #[serde(rename = "SCALED_PRESSURE")]
    ScaledPressure,
    /// Barometer 2: the external depth sensor (Bar30/Bar02) on a BlueROV2.
    #[serde(rename = "SCALED_PRESSURE2")]
    ScaledPressure2,
    /// Barometer 3.
    #[serde(rename = "SCALED_PRESSURE3")]
    ScaledPressure3,
}

impl DepthSensor {
    /// The barometer's number, as telemetry's `Pressure::sensor` and the BAROn_ parameters count.
    pub fn index(self) -> u8 {
        match self {
            DepthSensor::ScaledPressure => 1,
            DepthSensor::ScaledPressure2 => 2,
            DepthSensor::ScaledPressure3 => 3,
        }
    }

    /// The MAVLink message that carries it.
    pub fn message(self) -> &'static str {
        match self {
            DepthSensor::ScaledPressure => "SCALED_PRESSURE",
            DepthSensor::ScaledPressure2 => "SCALED_PRESSURE2",
            DepthSensor::ScaledPressure3 => "SCALED_PRESSURE3",
        }
    }

    /// The ArduPilot parameter holding the pressure it read at the autopilot's boot (Pa).
    pub fn ground_pressure_param(self) -> &'static str {
        match self {
            DepthSensor::ScaledPressure => "BARO1_GND_PRESS",
            DepthSensor::ScaledPressure2 => "BARO2_GND_PRESS",
            DepthSensor::ScaledPressure3 => "BARO3_GND_PRESS",
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawStreams {
    pub attitude_hz: f64,
    pub depth_sensor: DepthSensor,
    /// `scaled_pressure2_hz` is the name of the days when the depth sensor was always barometer 2.
    #[serde(alias = "scaled_pressure2_hz")]
    pub depth_sensor_hz: f64,
    pub local_position_ned_hz: f64,
    pub vision_position_delta_hz: f64,
    pub sys_status_hz: f64,
    pub battery_status_hz: f64,
    pub servo_output_raw_hz: f64,
}

impl Default for RawStreams {
    fn default() -> Self {
        Self {
            attitude_hz: 50.0,
            depth_sensor: DepthSensor::ScaledPressure2,
            depth_sensor_hz: 20.0,
            local_position_ned_hz: 10.0,
            vision_position_delta_hz: 10.0,
            sys_status_hz: 2.0,
            battery_status_hz: 1.0,
            servo_output_raw_hz: 10.0,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawPilot {
    pub stick_deadband: f64,
}

impl Default for RawPilot {
    fn default() -> Self {
        Self {
            stick_deadband: 0.1,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawStatus {
    pub rate_hz: f64,
    pub log_interval_s: f64,
}

impl Default for RawStatus {
    fn default() -> Self {
        Self {
            rate_hz: 4.0,
            log_interval_s: 5.0,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawSurface {
    pub agree_min_m: f64,
    pub agree_fraction: f64,
    pub autopilot_depth_wait_s: f64,
    pub saved_max_age_h: f64,
}

impl Default for RawSurface {
    fn default() -> Self {
        Self {
            agree_min_m: 0.3,
            agree_fraction: 0.05,
            autopilot_depth_wait_s: 2.0,
            saved_max_age_h: 24.0,
        }
    }
}

/// The surface-pressure sources' agreement (see `daemon::surface`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceConfig {
    pub agree_min_m: f64,
    pub agree_fraction: f64,
    pub autopilot_depth_wait_s: f64,
    pub saved_max_age_s: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawState {
    pub file: String,
}

impl Default for RawState {
    fn default() -> Self {
        Self {
            file: "/var/lib/rovctl/state.json".into(),
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawTelemetry {
    pub dir: String,
    pub max_file_mb: f64,
    pub keep_files: i64,
}

impl Default for RawTelemetry {
    fn default() -> Self {
        Self {
            dir: "/var/log/rovctl".into(),
            max_file_mb: 64.0,
            keep_files: 8,
        }
    }
}

/// A reference to another configuration document: an embedded default or a file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DocRef {
    Builtin(String),
    File(PathBuf),
}

impl DocRef {
    /// `builtin:NAME` or a path, relative paths taken relative to `base_dir`.
    pub fn parse(spec: &str, base_dir: &Path) -> Self {
        match spec.strip_prefix("builtin:") {
            Some(name) => DocRef::Builtin(name.to_owned()),
            None => DocRef::File(base_dir.join(spec)),
        }
    }

    /// Opens the document (an unknown builtin name is an error naming `field`).
    pub fn open(&self, origin: &Origin, field: &str) -> Result<Document, ConfigError> {
        match self {
            DocRef::File(p) => Document::read(p),
            DocRef::Builtin(name) => {
                let (name, text) = super::builtin::files()
                    .find(|(n, _)| n == name)
                    .ok_or_else(|| {
                        let known: Vec<&str> = super::builtin::files().map(|(n, _)| n).collect();
                        ConfigError::new(
                            origin,
                            field,
                            format!("no embedded document {name:?}; known: {}", known.join(", ")),
                        )
                    })?;
                Ok(Document {
                    origin: Origin::Builtin(name),
                    text: text.to_owned(),
                })
            }
        }
    }
}

/// The four documents the controller stack is built from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct VehicleDocs {
    pub params: DocRef,
    pub thrusters: DocRef,
    pub control: DocRef,
    pub mpc: DocRef,
}

/// Links and identity.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkConfig {
    pub autopilot: String,
    pub operator: Option<String>,
    pub system_id: u8,
    pub component_id: u8,
    pub heartbeat_wait_s: f64,
    pub stream_reassert_s: f64,
    /// Wait for one PARAM_VALUE / COMMAND_ACK before asking again (s), and how many times to ask.
    pub reply_timeout_s: f64,
    pub attempts: u32,
    pub signing_key_file: Option<PathBuf>,
}

/// Output mode and the checks on what the autopilot reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutputConfig {
    pub mode: OutputMode,
    pub neutral_hold_s: f64,
    /// SERVO_OUTPUT_RAW reports matching none of our recent overrides, among the last
    /// `servo_mismatch_window`, that make a fault.
    pub servo_mismatch_limit: u32,
    /// Reports the mismatch count is taken over (`servo_mismatch_limit`..=64).
    pub servo_mismatch_window: u32,
    pub servo_tolerance_us: u16,
    /// How long start-up waits for the deadman script to show life before saying it is missing (s).
    pub deadman_check_s: f64,
    /// Battery voltage assumed for the T200 curves while the autopilot reports none that is plausible
    /// (V); `None`: the highest tabulated voltage, the least thrust per µs (the safe side).
    pub nominal_battery_v: Option<f64>,
}

/// Requested message rates (Hz); 0 leaves a stream as the autopilot has it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamRates {
    pub attitude_hz: f64,
    /// The barometer whose pressure is the depth, and its rate.
    pub depth_sensor: DepthSensor,
    pub depth_sensor_hz: f64,
    pub local_position_ned_hz: f64,
    pub vision_position_delta_hz: f64,
    pub sys_status_hz: f64,
    pub battery_status_hz: f64,
    pub servo_output_raw_hz: f64,
}

impl StreamRates {
    /// (MAVLink message name, rate Hz, required) for every stream the daemon asks for. ATTITUDE and the
    /// depth sensor are required (the loop cannot run without them); the others are optional because
    /// not every vehicle has them (VISION_POSITION_DELTA comes from the DVL extension, not ArduSub).
    pub fn requests(&self) -> [(&'static str, f64, bool); 7] {
        [
            ("ATTITUDE", self.attitude_hz, true),
            (self.depth_sensor.message(), self.depth_sensor_hz, true),
            ("LOCAL_POSITION_NED", self.local_position_ned_hz, false),
            (
                "VISION_POSITION_DELTA",
                self.vision_position_delta_hz,
                false,
            ),
            ("SYS_STATUS", self.sys_status_hz, false),
            ("BATTERY_STATUS", self.battery_status_hz, false),
            ("SERVO_OUTPUT_RAW", self.servo_output_raw_hz, true),
        ]
    }
}

/// Setpoint limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Envelope {
    pub max_depth_m: f64,
    pub min_depth_m: f64,
    pub max_radius_m: f64,
    pub max_speed_m_s: f64,
    pub max_vertical_speed_m_s: f64,
    pub max_yaw_rate_rad_s: f64,
}

/// Telemetry recording; `None` dir disables it.
#[derive(Debug, Clone, PartialEq)]
pub struct TelemetryConfig {
    pub dir: Option<PathBuf>,
    pub max_file_bytes: u64,
    pub keep_files: u32,
}

/// The validated daemon configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct DaemonConfig {
    pub origin: Origin,
    pub vehicle: VehicleDocs,
    pub link: LinkConfig,
    pub output: OutputConfig,
    pub rate_hz: f64,
    pub controller: ControllerKind,
    /// A thrust-effectiveness estimate saved by an earlier run is used if younger than this (h; 0: not
    /// kept).
    pub effectiveness_memory_h: f64,
    pub failsafe: FailsafeLimits,
    pub envelope: Envelope,
    pub streams: StreamRates,
    /// MANUAL_CONTROL with a stick beyond this fraction of full scale: the pilot takes over.
    pub pilot_stick_deadband: f64,
    /// NAMED_VALUE_FLOAT and POSITION_TARGET_LOCAL_NED rate (Hz).
    pub status_rate_hz: f64,
    /// Loop timing is logged this often (s).
    pub log_interval_s: f64,
    pub estimate: EstimatorSettings,
    pub surface: SurfaceConfig,
    pub state_file: PathBuf,
    pub telemetry: TelemetryConfig,
}

/// Command-line overrides applied on top of the file before validation.
#[derive(Debug, Clone, Default)]
pub struct Overrides {
    pub autopilot: Option<String>,
    pub operator: Option<String>,
    pub state_file: Option<PathBuf>,
    pub telemetry_dir: Option<String>,
}

impl RawDaemonFile {
    /// Parses `doc`; the `[estimate]` fields it leaves out take the shipped `rovctl.toml`'s values
    /// (the estimator's own defaults are generic: σ 0.2 m for LOCAL_POSITION_NED where ArduSub's is
    /// smooth, no velocity-offset tracking), so a file that sets only, say, the water density keeps
    /// the measured noise models. Errors name the field and the line of `doc`.
    pub fn parse(doc: &Document) -> Result<Self, ConfigError> {
        let mut raw: RawDaemonFile = doc.parse()?;
        raw.estimate = estimate_over_shipped(doc)?;
        Ok(raw)
    }
}

/// `doc`'s `[estimate]` table over the shipped file's.
fn estimate_over_shipped(doc: &Document) -> Result<EstimatorSettings, ConfigError> {
    let table = |text: &str, origin: &Origin| -> Result<toml::Table, ConfigError> {
        let t: toml::Table = toml::from_str(text)
            .map_err(|e| ConfigError::new(origin, "estimate", e.message().to_owned()))?;
        Ok(match t.get("estimate") {
            Some(toml::Value::Table(e)) => e.clone(),
            _ => toml::Table::new(),
        })
    };
    let mut merged = table(BUILTIN[0].1, &Origin::Builtin("rovctl.toml"))?;
    merged.extend(table(&doc.text, &doc.origin)?);
    toml::Value::Table(merged)
        .try_into()
        .map_err(|e: toml::de::Error| {
            ConfigError::new(&doc.origin, "estimate", e.message().to_owned())
        })
}

/// Loads `path` (or the embedded default) and applies `overrides`.
pub fn load(path: Option<&Path>, overrides: &Overrides) -> Result<DaemonConfig, ConfigError> {
    let doc = Document::load(path, "rovctl.toml")?;
    let raw = RawDaemonFile::parse(&doc)?;
    let base = path
        .and_then(Path::parent)
        .map(Path::to_owned)
        .unwrap_or_default();
    resolve(raw, &doc.origin, &base, overrides)
}

/// `output.servo_mismatch_window`: at least the limit (a window shorter than the limit could never
/// hold enough mismatches to fault), at most the monitor's bit history.
fn check_servo_window(o: &Origin, window: i64, limit: u32) -> Result<u32, ConfigError> {
    let (lo, hi) = (i64::from(limit), i64::from(MISMATCH_WINDOW_MAX));
    if (lo..=hi).contains(&window) {
        Ok(window as u32)
    } else {
        Err(ConfigError::new(
            o,
            "output.servo_mismatch_window",
            format!(
                "{window} is outside the allowed range [{lo}, {hi}] (at least \
                 output.servo_mismatch_limit = {limit}, at most the {hi} reports the detector keeps)"
            ),
        ))
    }
}

fn non_empty(s: &str) -> Option<String> {
    let t = s.trim();
    (!t.is_empty()).then(|| t.to_owned())
}

/// Validates every field of `raw`.
pub fn resolve(
    mut raw: RawDaemonFile,
    o: &Origin,
    base: &Path,
    ov: &Overrides,
) -> Result<DaemonConfig, ConfigError> {
    if let Some(a) = &ov.autopilot {
        raw.link.autopilot = a.clone();
    }
    if let Some(a) = &ov.operator {
        raw.link.operator = a.clone();
    }
    if let Some(d) = &ov.telemetry_dir {
        raw.telemetry.dir = d.clone();
    }
    let l = &raw.link;
    let autopilot = non_empty(&l.autopilot).ok_or_else(|| {
        ConfigError::new(
            o,
            "link.autopilot",
            "empty; give an address such as tcpout:127.0.0.1:5760",
        )
    })?;
    let operator = non_empty(&l.operator);
    // Addresses are checked here, so a typo is a configuration error (exit 2), not a run-time one.
    crate::link::LinkAddress::parse(&autopilot)
        .map_err(|e| ConfigError::new(o, "link.autopilot", e.to_string()))?;
    if let Some(op) = &operator {
        crate::link::LinkAddress::parse(op)
            .map_err(|e| ConfigError::new(o, "link.operator", e.to_string()))?;
    }
    let signing_key_file = non_empty(&l.signing_key_file).map(|p| base.join(p));
    if let Some(p) = &signing_key_file {
        crate::link::SigningKey::from_file(p)
            .map_err(|e| ConfigError::new(o, "link.signing_key_file", e.to_string()))?;
    }
    let link = LinkConfig {
        autopilot,
        operator,
        system_id: check_int(o, "link.system_id", l.system_id, 1, 255)? as u8,
        component_id: check_int(o, "link.component_id", l.component_id, 1, 255)? as u8,
        heartbeat_wait_s: check_range(
            o,
            "link.heartbeat_wait_s",
            l.heartbeat_wait_s,
            0.1,
            600.0,
            "s",
        )?,
        stream_reassert_s: check_range(
            o,
            "link.stream_reassert_s",
            l.stream_reassert_s,
            1.0,
            600.0,
            "s",
        )?,
        reply_timeout_s: check_range(
            o,
            "link.reply_timeout_s",
            l.reply_timeout_s,
            0.05,
            30.0,
            "s",
        )?,
        attempts: check_int(o, "link.attempts", l.attempts, 1, 20)? as u32,
        signing_key_file,
    };
    let out = &raw.output;
    let servo_mismatch_limit = check_int(
        o,
        "output.servo_mismatch_limit",
        out.servo_mismatch_limit,
        1,
        i64::from(MISMATCH_WINDOW_MAX),
    )? as u32;
    let output = OutputConfig {
        mode: out.mode,
        neutral_hold_s: check_range(
            o,
            "output.neutral_hold_s",
            out.neutral_hold_s,
            0.5,
            10.0,
            "s",
        )?,
        servo_mismatch_limit,
        servo_mismatch_window: check_servo_window(
            o,
            out.servo_mismatch_window,
            servo_mismatch_limit,
        )?,
        servo_tolerance_us: check_int(
            o,
            "output.servo_tolerance_us",
            out.servo_tolerance_us,
            0,
            100,
        )? as u16,
        deadman_check_s: check_range(
            o,
            "output.deadman_check_s",
            out.deadman_check_s,
            0.5,
            60.0,
            "s",
        )?,
        nominal_battery_v: out
            .nominal_battery_v
            .map(|v| check_range(o, "output.nominal_battery_v", v, 10.0, 20.0, "V"))
            .transpose()?,
    };
    let f = &raw.failsafe;
    let failsafe = FailsafeLimits {
        telemetry_max_age_s: check_range(
            o,
            "failsafe.telemetry_max_age_s",
            f.telemetry_max_age_s,
            0.05,
            5.0,
            "s",
        )?,
        autopilot_timeout_s: check_range(
            o,
            "failsafe.autopilot_timeout_s",
            f.autopilot_timeout_s,
            0.5,
            30.0,
            "s",
        )?,
        operator_timeout_s: check_range(
            o,
            "failsafe.operator_timeout_s",
            f.operator_timeout_s,
            0.5,
            600.0,
            "s",
        )?,
        operator_lost_action: f.operator_lost_action,
        operator_lost_hold_s: check_range(
            o,
            "failsafe.operator_lost_hold_s",
            f.operator_lost_hold_s,
            0.0,
            3600.0,
            "s",
        )?,
        servo_mismatch_limit: output.servo_mismatch_limit,
        servo_mismatch_window: output.servo_mismatch_window,
        max_tilt_rad: check_range(o, "failsafe.max_tilt_deg", f.max_tilt_deg, 5.0, 90.0, "deg")?
            .to_radians(),
        max_tilt_s: check_range(o, "failsafe.max_tilt_s", f.max_tilt_s, 0.0, 10.0, "s")?,
    };
    let e = &raw.envelope;
    let envelope = Envelope {
        max_depth_m: check_range(o, "envelope.max_depth_m", e.max_depth_m, 0.0, 300.0, "m")?,
        min_depth_m: check_range(o, "envelope.min_depth_m", e.min_depth_m, 0.0, 300.0, "m")?,
        max_radius_m: check_range(
            o,
            "envelope.max_radius_m",
            e.max_radius_m,
            0.0,
            10_000.0,
            "m",
        )?,
        max_speed_m_s: check_range(
            o,
            "envelope.max_speed_m_s",
            e.max_speed_m_s,
            0.01,
            2.0,
            "m/s",
        )?,
        max_vertical_speed_m_s: check_range(
            o,
            "envelope.max_vertical_speed_m_s",
            e.max_vertical_speed_m_s,
            0.01,
            2.0,
            "m/s",
        )?,
        max_yaw_rate_rad_s: check_range(
            o,
            "envelope.max_yaw_rate_deg_s",
            e.max_yaw_rate_deg_s,
            1.0,
            180.0,
            "deg/s",
        )?
        .to_radians(),
    };
    if envelope.min_depth_m > envelope.max_depth_m {
        return Err(ConfigError::new(
            o,
            "envelope.min_depth_m",
            format!(
                "{} is deeper than envelope.max_depth_m = {}",
                envelope.min_depth_m, envelope.max_depth_m
            ),
        ));
    }
    let st = &raw.streams;
    let rate =
        |field: &str, v: f64| check_range(o, &format!("streams.{field}"), v, 0.0, 200.0, "Hz");
    let streams = StreamRates {
        attitude_hz: rate("attitude_hz", st.attitude_hz)?,
        depth_sensor: st.depth_sensor,
        depth_sensor_hz: rate("depth_sensor_hz", st.depth_sensor_hz)?,
        local_position_ned_hz: rate("local_position_ned_hz", st.local_position_ned_hz)?,
        vision_position_delta_hz: rate("vision_position_delta_hz", st.vision_position_delta_hz)?,
        sys_status_hz: rate("sys_status_hz", st.sys_status_hz)?,
        battery_status_hz: rate("battery_status_hz", st.battery_status_hz)?,
        servo_output_raw_hz: rate("servo_output_raw_hz", st.servo_output_raw_hz)?,
    };
    // The supervisor needs ATTITUDE and depth well inside its staleness limit, and the output check
    // needs SERVO_OUTPUT_RAW: these three may not be left at the autopilot's (shared) defaults.
    for (field, hz) in [
        ("attitude_hz", streams.attitude_hz),
        ("depth_sensor_hz", streams.depth_sensor_hz),
        ("servo_output_raw_hz", streams.servo_output_raw_hz),
    ] {
        let min_hz = 4.0 / failsafe.telemetry_max_age_s;
        if field != "servo_output_raw_hz" && hz < min_hz {
            return Err(ConfigError::new(
                o,
                format!("streams.{field}"),
                format!(
                    "{hz} Hz gives fewer than four samples per failsafe.telemetry_max_age_s; \
                     need at least {min_hz} Hz"
                ),
            ));
        }
        if hz <= 0.0 {
            return Err(ConfigError::new(
                o,
                format!("streams.{field}"),
                "must be > 0: the daemon depends on this stream",
            ));
        }
    }
    raw.estimate
        .validate()
        .map_err(|message| ConfigError::new(o, "estimate", message))?;
    // The estimate stops vouching for attitude and depth after the estimator's timeouts; the failsafe
    // must not wait longer than that, or a stale source would look like a broken estimate.
    for (field, timeout_s) in [
        (
            "estimate.attitude_timeout_s",
            raw.estimate.attitude_timeout_s,
        ),
        ("estimate.depth_timeout_s", raw.estimate.depth_timeout_s),
    ] {
        if failsafe.telemetry_max_age_s > timeout_s {
            return Err(ConfigError::new(
                o,
                "failsafe.telemetry_max_age_s",
                format!(
                    "{} s is longer than {field} = {timeout_s} s; make it at most that",
                    failsafe.telemetry_max_age_s
                ),
            ));
        }
    }
    let t = &raw.telemetry;
    let telemetry = TelemetryConfig {
        dir: non_empty(&t.dir).map(|d| base.join(d)),
        max_file_bytes: (check_range(
            o,
            "telemetry.max_file_mb",
            t.max_file_mb,
            0.1,
            10_000.0,
            "MB",
        )? * 1e6) as u64,
        keep_files: check_int(o, "telemetry.keep_files", t.keep_files, 1, 1000)? as u32,
    };
    let state_file = match &ov.state_file {
        Some(p) => p.clone(),
        None => base.join(
            non_empty(&raw.state.file)
                .ok_or_else(|| ConfigError::new(o, "state.file", "empty; give a writable path"))?,
        ),
    };
    let sf = &raw.surface;
    let surface = SurfaceConfig {
        agree_min_m: check_range(o, "surface.agree_min_m", sf.agree_min_m, 0.05, 10.0, "m")?,
        agree_fraction: check_range(
            o,
            "surface.agree_fraction",
            sf.agree_fraction,
            0.0,
            0.5,
            "(fraction of depth)",
        )?,
        autopilot_depth_wait_s: check_range(
            o,
            "surface.autopilot_depth_wait_s",
            sf.autopilot_depth_wait_s,
            0.0,
            30.0,
            "s",
        )?,
        saved_max_age_s: check_range(
            o,
            "surface.saved_max_age_h",
            sf.saved_max_age_h,
            0.0,
            8760.0,
            "h",
        )? * 3600.0,
    };
    let v = &raw.vehicle;
    Ok(DaemonConfig {
        origin: o.clone(),
        vehicle: VehicleDocs {
            params: DocRef::parse(&v.params, base),
            thrusters: DocRef::parse(&v.thrusters, base),
            control: DocRef::parse(&v.control, base),
            mpc: DocRef::parse(&v.mpc, base),
        },
        link,
        output,
        rate_hz: check_range(o, "control.rate_hz", raw.control.rate_hz, 1.0, 100.0, "Hz")?,
        controller: raw.control.controller,
        effectiveness_memory_h: check_range(
            o,
            "control.effectiveness_memory_h",
            raw.control.effectiveness_memory_h,
            0.0,
            8760.0,
            "h",
        )?,
        failsafe,
        envelope,
        streams,
        pilot_stick_deadband: check_range(
            o,
            "pilot.stick_deadband",
            raw.pilot.stick_deadband,
            0.01,
            0.9,
            "(fraction of full stick)",
        )?,
        status_rate_hz: check_range(o, "status.rate_hz", raw.status.rate_hz, 0.1, 20.0, "Hz")?,
        log_interval_s: check_range(
            o,
            "status.log_interval_s",
            raw.status.log_interval_s,
            0.5,
            3600.0,
            "s",
        )?,
        estimate: raw.estimate,
        surface,
        state_file,
        telemetry,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<DaemonConfig, ConfigError> {
        let doc = Document {
            origin: Origin::Builtin("test.toml"),
            text: text.to_owned(),
        };
        let raw = RawDaemonFile::parse(&doc)?;
        resolve(raw, &doc.origin, Path::new(""), &Overrides::default())
    }

    /// The shipped file documents the defaults; its `[estimate]` sets the two vehicle figures to what
    /// the built-in plant simulates and the noise models to what was measured on ArduSub's telemetry,
    /// and a file that leaves an `[estimate]` field out gets the shipped value, not the estimator's
    /// generic default (which the estimator's own tests are written for).
    #[test]
    fn shipped_file_equals_the_defaults() {
        let shipped = load(None, &Overrides::default()).unwrap();
        let empty = parse("").unwrap();
        let sim = crate::config::sim::load(None).unwrap();
        assert_eq!(
            shipped.estimate.water_density_kg_m3,
            sim.environment.water_density_kg_m3
        );
        assert_eq!(
            shipped.estimate.dvl_lever_arm_m,
            [0.0, 0.0, sim.dvl.mount_below_co_m]
        );
        assert_eq!(
            DaemonConfig {
                origin: empty.origin.clone(),
                ..shipped.clone()
            },
            empty
        );
        let one = parse("[estimate]\nwater_density_kg_m3 = 1025.0\n").unwrap();
        assert_eq!(one.estimate.water_density_kg_m3, 1025.0);
        let generic = EstimatorSettings::default();
        assert_ne!(
            shipped.estimate.local_position_std_m,
            generic.local_position_std_m
        );
        assert_eq!(
            EstimatorSettings {
                water_density_kg_m3: shipped.estimate.water_density_kg_m3,
                ..one.estimate.clone()
            },
            shipped.estimate
        );
    }

    #[test]
    fn tilt_limit_is_checked() {
        let e = parse("[failsafe]\nmax_tilt_deg = 120.0\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("failsafe.max_tilt_deg") && e.contains("90"),
            "{e}"
        );
        let e = parse("[failsafe]\nmax_tilt_s = -1.0\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("failsafe.max_tilt_s"), "{e}");
        let c = parse("[failsafe]\nmax_tilt_deg = 30.0\n").unwrap();
        assert!((c.failsafe.max_tilt_rad - 30f64.to_radians()).abs() < 1e-12);
    }

    #[test]
    fn out_of_range_names_field_and_range() {
        let err = parse("[failsafe]\ntelemetry_max_age_s = 9.0\n").unwrap_err();
        assert_eq!(err.field, "failsafe.telemetry_max_age_s");
        assert!(err.message.contains("[0.05, 5]"), "{err}");
    }

    #[test]
    fn servo_mismatch_limit_and_window_are_checked() {
        let c = parse("").unwrap();
        assert_eq!(
            (
                c.output.servo_mismatch_limit,
                c.output.servo_mismatch_window
            ),
            (10, 40)
        );
        assert_eq!(c.failsafe.servo_mismatch_window, 40);
        let c = parse("[output]\nservo_mismatch_limit = 64\nservo_mismatch_window = 64\n").unwrap();
        assert_eq!(
            (
                c.failsafe.servo_mismatch_limit,
                c.failsafe.servo_mismatch_window
            ),
            (64, 64)
        );
        let c = parse("[output]\nservo_mismatch_limit = 1\nservo_mismatch_window = 1\n").unwrap();
        assert_eq!(c.output.servo_mismatch_window, 1);
        for (text, field, range) in [
            (
                "servo_mismatch_limit = 0",
                "output.servo_mismatch_limit",
                "[1, 64]",
            ),
            (
                "servo_mismatch_limit = 65",
                "output.servo_mismatch_limit",
                "[1, 64]",
            ),
            (
                "servo_mismatch_window = 65",
                "output.servo_mismatch_window",
                "[10, 64]",
            ),
            (
                "servo_mismatch_window = 9",
                "output.servo_mismatch_window",
                "[10, 64]",
            ),
            (
                "servo_mismatch_window = -1",
                "output.servo_mismatch_window",
                "[10, 64]",
            ),
            (
                "servo_mismatch_limit = 20\nservo_mismatch_window = 19",
                "output.servo_mismatch_window",
                "[20, 64]",
            ),
        ] {
            let err = parse(&format!("[output]\n{text}\n")).unwrap_err();
            assert_eq!(err.field, field, "{text}: {err}");
            assert!(err.message.contains(range), "{text}: {err}");
        }
    }

    #[test]
    fn unknown_field_is_an_error_naming_the_line() {
        let err = parse("[link]\nautopilto = \"udpin:0.0.0.0:1\"\n").unwrap_err();
        assert_eq!(err.field, "line 2");
        assert!(err.message.contains("autopilto"), "{err}");
    }

    #[test]
    fn bad_enum_is_an_error() {
        let err = parse("[output]\nmode = \"yolo\"\n").unwrap_err();
        assert!(err.message.contains("deadman"), "{err}");
    }

    #[test]
    fn command_line_overrides_win() {
        let doc = Document {
            origin: Origin::Builtin("t"),
            text: String::new(),
        };
        let ov = Overrides {
            autopilot: Some("tcpout:127.0.0.1:5760".into()),
            ..Default::default()
        };
        let cfg = resolve(doc.parse().unwrap(), &doc.origin, Path::new(""), &ov).unwrap();
        assert_eq!(cfg.link.autopilot, "tcpout:127.0.0.1:5760");
    }

    #[test]
    fn bad_addresses_and_keys_are_configuration_errors() {
        let err = parse("[link]\nautopilot = \"udp:1.2.3.4:5\"\n").unwrap_err();
        assert_eq!(err.field, "link.autopilot");
        assert!(err.message.contains("accepted forms"), "{err}");
        let err = parse("[link]\noperator = \"udpin:host:1\"\n").unwrap_err();
        assert_eq!(err.field, "link.operator");
        let err = parse("[link]\nsigning_key_file = \"/nonexistent/rovctl.key\"\n").unwrap_err();
        assert_eq!(err.field, "link.signing_key_file");
    }

    #[test]
    fn streams_must_outpace_the_staleness_limit() {
        let err = parse("[streams]\nattitude_hz = 4.0\n").unwrap_err();
        assert_eq!(err.field, "streams.attitude_hz");
        assert!(err.message.contains("8 Hz"), "{err}");
        let err = parse("[streams]\nservo_output_raw_hz = 0.0\n").unwrap_err();
        assert_eq!(err.field, "streams.servo_output_raw_hz");
        assert!(parse("[streams]\nbattery_status_hz = 0.0\n").is_ok());
    }

    #[test]
    fn failsafe_age_within_the_estimator_timeouts() {
        let err = parse("[failsafe]\ntelemetry_max_age_s = 0.8\n").unwrap_err();
        assert_eq!(err.field, "failsafe.telemetry_max_age_s");
        assert!(err.message.contains("estimate.attitude_timeout_s"), "{err}");
        let ok = "[failsafe]\ntelemetry_max_age_s = 0.8\n[estimate]\nattitude_timeout_s = 1.0\ndepth_timeout_s = 0.8\n";
        assert!(parse(ok).is_ok());
    }

    #[test]
    fn estimator_settings_are_checked_here() {
        let err = parse("[estimate]\nwater_density_kg_m3 = -1.0\n").unwrap_err();
        assert_eq!(err.field, "estimate");
        assert!(err.message.contains("water_density_kg_m3"), "{err}");
        let err = parse("[estimate]\nwater_densty = 1000.0\n").unwrap_err();
        assert!(err.message.contains("water_densty"), "{err}");
    }

    #[test]
    fn servo_functions_per_mode() {
        assert_eq!(OutputMode::Deadman.servo_function(0), 94.0);
        assert_eq!(OutputMode::Deadman.servo_function(7), 101.0);
        assert_eq!(OutputMode::Passthrough.servo_function(7), 58.0);
    }
}
