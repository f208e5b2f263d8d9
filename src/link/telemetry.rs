//! Telemetry in: MAVLink messages → plain, checked measurement structs that `estimate` and `daemon`
//! consume. Units are SI in the names; angles in radians; NED axes. Every number is checked: a
//! non-finite or implausible value rejects the whole message with a reason ([`Rejected`]), so nothing
//! downstream ever sees it. The plausibility bounds ([`Plausibility`]) are sensor and wire limits, not
//! vehicle facts; the defaults are documented per field.
//!
//! | message | → | notes |
//! |---|---|---|
//! | HEARTBEAT | [`Heartbeat`] | armed = base_mode bit 7; custom_mode = ArduSub mode number |
//! | ATTITUDE | [`Attitude`] | φ, θ, ψ (rad), p, q, r (rad/s), time_boot_ms |
//! | SCALED_PRESSURE / 2 / 3 | [`Pressure`] | press_abs (hPa); the depth sensor is usually 2; 0 hPa = no such sensor (`None`) |
//! | LOCAL_POSITION_NED | [`LocalPosition`] | only sent once the EKF has an origin and a position source |
//! | VISION_POSITION_DELTA | [`VisionDelta`] | DVL: body-frame displacement over dt, confidence 0..100 |
//! | DISTANCE_SENSOR | [`Distance`] | altitude above the seabed when pointing down (orientation 25) |
//! | SYS_STATUS | [`Power`] | battery voltage (V), current (A), leak flag |
//! | BATTERY_STATUS | [`Battery`] | pack voltage = sum of the cells reported |
//! | SERVO_OUTPUT_RAW | [`ServoOutputs`] | outputs 1..8 of port 0 (µs; 0 = no pulse) |
//! | MANUAL_CONTROL | [`ManualControl`] | the pilot's joystick: its presence means hand-over |
//! | STATUSTEXT | [`StatusText`] | e.g. the deadman script's `rovctl deadman: running …` |
//! | GPS_GLOBAL_ORIGIN | [`GeoOrigin`] | the EKF origin, for global setpoints |

use std::fmt;

use super::dialect::{
    MavAutopilot, MavModeFlag, MavSeverity, MavState, MavSysStatusSensor, MavType,
    BATTERY_STATUS_DATA, DISTANCE_SENSOR_DATA, SERVO_OUTPUT_RAW_DATA, STATUSTEXT_DATA,
};
use super::{Ident, MavMessage};

/// Start of the STATUSTEXT the rovctl deadman Lua script sends when it starts.
pub const DEADMAN_ANNOUNCEMENT: &str = "rovctl deadman: running";

/// SYS_STATUS sensor bit ArduSub uses for its leak detector (0x20000000; in the MAVLink enum this bit
/// is MAV_SYS_STATUS_OBSTACLE_AVOIDANCE).
const LEAK_SENSOR_BIT: u32 = 0x2000_0000;

/// MAV_SENSOR_ROTATION_PITCH_270: a distance sensor looking straight down.
const ORIENTATION_DOWN: u8 = 25;

/// Plausibility bounds for incoming values. Anything outside is rejected as corrupt or absurd.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plausibility {
    /// Largest |p|, |q|, |r|, rad/s (35 rad/s ≈ a 2000 °/s gyro's full scale).
    pub max_rate_rad_s: f64,
    /// Absolute pressure range, hPa: 100 hPa (near vacuum, sensor failure below) to 120 000 hPa
    /// (≈ 1190 m of seawater, above any depth sensor the vehicle carries).
    pub min_pressure_hpa: f64,
    pub max_pressure_hpa: f64,
    /// Largest |N|, |E|, |D| from the EKF origin, m.
    pub max_position_m: f64,
    /// Largest speed component, m/s (a BlueROV2 does about 1.5 m/s).
    pub max_speed_m_s: f64,
    /// Longest VISION_POSITION_DELTA interval, s (A50 reports at 2..15 Hz).
    pub max_vision_dt_s: f64,
    /// Battery voltage range, V (1 V to a 14 S pack).
    pub min_voltage_v: f64,
    pub max_voltage_v: f64,
    /// Largest |battery current|, A.
    pub max_current_a: f64,
}

impl Default for Plausibility {
    fn default() -> Self {
        Self {
            max_rate_rad_s: 35.0,
            min_pressure_hpa: 100.0,
            max_pressure_hpa: 120_000.0,
            max_position_m: 100_000.0,
            max_speed_m_s: 20.0,
            max_vision_dt_s: 10.0,
            min_voltage_v: 1.0,
            max_voltage_v: 60.0,
            max_current_a: 1_000.0,
        }
    }
}

/// The autopilot's (or any node's) heartbeat.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Heartbeat {
    pub mavtype: MavType,
    pub autopilot: MavAutopilot,
    pub armed: bool,
    pub custom_mode: u32,
    pub system_status: MavState,
}

impl Heartbeat {
    /// MAV_TYPE_SUBMARINE from MAV_AUTOPILOT_ARDUPILOTMEGA.
    pub fn is_ardusub(&self) -> bool {
        self.mavtype == MavType::MAV_TYPE_SUBMARINE
            && self.autopilot == MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA
    }

    /// The ArduSub flight mode's name.
    pub fn mode_name(&self) -> &'static str {
        sub_mode_name(self.custom_mode)
    }
}

/// ArduSub's mode numbers (ArduSub/mode.h).
pub fn sub_mode_name(custom_mode: u32) -> &'static str {
    match custom_mode {
        0 => "STABILIZE",
        1 => "ACRO",
        2 => "ALT_HOLD",
        3 => "AUTO",
        4 => "GUIDED",
        7 => "CIRCLE",
        9 => "SURFACE",
        16 => "POSHOLD",
        19 => "MANUAL",
        20 => "MOTOR_DETECT",
        21 => "SURFTRAK",
        _ => "UNKNOWN",
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Attitude {
    pub time_boot_ms: u32,
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub yaw_rad: f64,
    pub p_rad_s: f64,
    pub q_rad_s: f64,
    pub r_rad_s: f64,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pressure {
    /// 1 = SCALED_PRESSURE, 2 = SCALED_PRESSURE2, 3 = SCALED_PRESSURE3.
    pub sensor: u8,
    pub time_boot_ms: u32,
    pub press_abs_hpa: f64,
    pub temperature_c: f64,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LocalPosition {
    pub time_boot_ms: u32,
    pub north_m: f64,
    pub east_m: f64,
    pub down_m: f64,
    pub v_north_m_s: f64,
    pub v_east_m_s: f64,
    pub v_down_m_s: f64,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VisionDelta {
    pub time_usec: u64,
    pub dt_s: f64,
    /// Displacement over dt in the body frame (forward, right, down), m.
    pub delta_body_m: [f64; 3],
    pub angle_delta_rad: [f64; 3],
    /// 0..100 (the DVL's figure of merit mapped by the BlueOS extension).
    pub confidence_pct: f64,
}

impl VisionDelta {
    /// Mean body velocity over the interval, m/s.
    pub fn velocity_body_m_s(&self) -> [f64; 3] {
        self.delta_body_m.map(|d| d / self.dt_s)
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Distance {
    pub time_boot_ms: u32,
    pub id: u8,
    pub distance_m: f64,
    pub min_m: f64,
    pub max_m: f64,
    /// MAV_SENSOR_ORIENTATION value (25 = pointing down).
    pub orientation: u8,
}

impl Distance {
    pub fn pointing_down(&self) -> bool {
        self.orientation == ORIENTATION_DOWN
    }
}

/// From SYS_STATUS.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Power {
    pub voltage_v: Option<f64>,
    pub current_a: Option<f64>,
    pub remaining_pct: Option<u8>,
    /// The leak detector is present and reports a leak.
    pub leak: bool,
}

/// From BATTERY_STATUS.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Battery {
    pub id: u8,
    pub voltage_v: Option<f64>,
    pub current_a: Option<f64>,
    pub consumed_mah: Option<f64>,
    pub remaining_pct: Option<u8>,
}

/// From SERVO_OUTPUT_RAW: the first eight outputs of `port` (port 0 = outputs 1..8).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ServoOutputs {
    pub time_usec: u32,
    pub port: u8,
    pub pwm_us: [u16; 8],
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ManualControl {
    /// The system the joystick drives.
    pub target_system: u8,
    pub x: i16,
    pub y: i16,
    pub z: i16,
    pub r: i16,
    pub buttons: u16,
}

#[derive(Clone, Debug, PartialEq)]
pub struct StatusText {
    pub severity: MavSeverity,
    pub text: String,
    /// Non-zero when the text is one chunk of a longer one.
    pub id: u16,
    pub chunk_seq: u8,
}

impl StatusText {
    /// The rovctl deadman script announcing itself.
    pub fn is_deadman_announcement(&self) -> bool {
        self.text.starts_with(DEADMAN_ANNOUNCEMENT)
    }
}

/// Chunks kept at most, across senders, while their texts are incomplete.
const TEXT_PENDING_MAX: usize = 4;

/// Reassembles long STATUSTEXTs (MAVLink 2: chunks share a non-zero `id`, `chunk_seq` counts from 0,
/// a chunk shorter than 50 bytes ends the text). A chunk out of order drops the partial text rather
/// than inventing one.
#[derive(Clone, Debug, Default)]
pub struct TextAssembler {
    pending: Vec<(Ident, u16, u8, String)>,
}

impl TextAssembler {
    /// Feed one STATUSTEXT from `source`; returns a complete text when this chunk completes one.
    pub fn push(&mut self, source: Ident, d: &STATUSTEXT_DATA) -> Option<StatusText> {
        let n = d.text.iter().position(|&b| b == 0).unwrap_or(d.text.len());
        let part = String::from_utf8_lossy(&d.text[..n]);
        let done = |text: String| StatusText {
            severity: d.severity,
            text,
            id: d.id,
            chunk_seq: d.chunk_seq,
        };
        if d.id == 0 {
            return Some(done(part.into_owned()));
        }
        let slot = self
            .pending
            .iter()
            .position(|(s, id, _, _)| *s == source && *id == d.id);
        let mut text = match (slot, d.chunk_seq) {
            (Some(i), seq) if self.pending[i].2 == seq => self.pending.remove(i).3,
            (Some(i), _) => {
                self.pending.remove(i);
                if d.chunk_seq != 0 {
                    return None;
                }
                String::new()
            }
            (None, 0) => String::new(),
            (None, _) => return None,
        };
        text.push_str(&part);
        if n < d.text.len() {
            return Some(done(text));
        }
        if self.pending.len() >= TEXT_PENDING_MAX {
            self.pending.remove(0);
        }
        self.pending
            .push((source, d.id, d.chunk_seq.wrapping_add(1), text));
        None
    }
}

/// The EKF origin (GPS_GLOBAL_ORIGIN).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GeoOrigin {
    /// Latitude, degrees × 1e7.
    pub lat_e7: i32,
    /// Longitude, degrees × 1e7.
    pub lon_e7: i32,
    /// Altitude AMSL, m.
    pub alt_m: f64,
}

/// One decoded measurement.
#[derive(Clone, Debug, PartialEq)]
pub enum Measurement {
    Heartbeat(Heartbeat),
    Attitude(Attitude),
    Pressure(Pressure),
    LocalPosition(LocalPosition),
    VisionDelta(VisionDelta),
    Distance(Distance),
    Power(Power),
    Battery(Battery),
    ServoOutputs(ServoOutputs),
    ManualControl(ManualControl),
    StatusText(StatusText),
    GlobalOrigin(GeoOrigin),
    /// The autopilot's own depth (GLOBAL_POSITION_INT relative_alt, VFR_HUD alt): a cross-check of the
    /// surface pressure, never fused.
    AutopilotDepth(AutopilotDepth),
}

/// The autopilot's depth (m, positive down) and the message and field it came from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AutopilotDepth {
    pub source: &'static str,
    pub depth_m: f64,
}

/// A message rejected by validation: which field, its value, and why.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rejected {
    pub message: &'static str,
    pub field: &'static str,
    pub value: f64,
    pub reason: RejectReason,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RejectReason {
    NonFinite,
    OutOfRange { min: f64, max: f64 },
}

impl fmt::Display for Rejected {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.reason {
            RejectReason::NonFinite => {
                write!(
                    f,
                    "{}.{} = {}: not finite",
                    self.message, self.field, self.value
                )
            }
            RejectReason::OutOfRange { min, max } => write!(
                f,
                "{}.{} = {}: outside the plausible range {min}..={max}",
                self.message, self.field, self.value
            ),
        }
    }
}

impl std::error::Error for Rejected {}

/// A field checker for one message.
struct Check {
    message: &'static str,
}

impl Check {
    fn range(&self, field: &'static str, value: f64, min: f64, max: f64) -> Result<f64, Rejected> {
        if !value.is_finite() {
            return Err(self.reject(field, value, RejectReason::NonFinite));
        }
        if value < min || value > max {
            return Err(self.reject(field, value, RejectReason::OutOfRange { min, max }));
        }
        Ok(value)
    }

    fn sym(&self, field: &'static str, value: f32, bound: f64) -> Result<f64, Rejected> {
        self.range(field, f64::from(value), -bound, bound)
    }

    /// `current_battery` of SYS_STATUS and BATTERY_STATUS: cA, −1 = not measured.
    fn current_battery(&self, ca: i16, limits: &Plausibility) -> Result<Option<f64>, Rejected> {
        if ca == -1 {
            return Ok(None);
        }
        let a = f64::from(ca) / 100.0;
        self.range(
            "current_battery",
            a,
            -limits.max_current_a,
            limits.max_current_a,
        )
        .map(Some)
    }

    fn reject(&self, field: &'static str, value: f64, reason: RejectReason) -> Rejected {
        Rejected {
            message: self.message,
            field,
            value,
            reason,
        }
    }
}

/// ATTITUDE angles: ArduPilot reports φ, ψ in [−π, π] and θ in [−π/2, π/2]; allow a little slack.
const ANGLE_BOUND_RAD: f64 = std::f64::consts::PI + 1e-3;

/// Decode one message into a measurement. `None`: not a telemetry message. `Some(Err)`: rejected.
pub fn decode(msg: &MavMessage, limits: &Plausibility) -> Option<Result<Measurement, Rejected>> {
    let m = match msg {
        MavMessage::HEARTBEAT(d) => Ok(Measurement::Heartbeat(Heartbeat {
            mavtype: d.mavtype,
            autopilot: d.autopilot,
            armed: d
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
            custom_mode: d.custom_mode,
            system_status: d.system_status,
        })),
        MavMessage::ATTITUDE(d) => (|| {
            let c = Check {
                message: "ATTITUDE",
            };
            Ok(Measurement::Attitude(Attitude {
                time_boot_ms: d.time_boot_ms,
                roll_rad: c.sym("roll", d.roll, ANGLE_BOUND_RAD)?,
                pitch_rad: c.sym("pitch", d.pitch, ANGLE_BOUND_RAD)?,
                yaw_rad: c.sym("yaw", d.yaw, ANGLE_BOUND_RAD)?,
                p_rad_s: c.sym("rollspeed", d.rollspeed, limits.max_rate_rad_s)?,
                q_rad_s: c.sym("pitchspeed", d.pitchspeed, limits.max_rate_rad_s)?,
                r_rad_s: c.sym("yawspeed", d.yawspeed, limits.max_rate_rad_s)?,
            }))
        })(),
        // ArduSub fills SCALED_PRESSURE/2/3 for a barometer it does not have with press_abs = 0
        // (SITL's third): an absent sensor, not a corrupt message, so not refused telemetry.
        MavMessage::SCALED_PRESSURE(d) if d.press_abs == 0.0 => return None,
        MavMessage::SCALED_PRESSURE2(d) if d.press_abs == 0.0 => return None,
        MavMessage::SCALED_PRESSURE3(d) if d.press_abs == 0.0 => return None,
        MavMessage::SCALED_PRESSURE(d) => pressure(
            "SCALED_PRESSURE",
            1,
            d.time_boot_ms,
            d.press_abs,
            d.temperature,
            limits,
        ),
        MavMessage::SCALED_PRESSURE2(d) => pressure(
            "SCALED_PRESSURE2",
            2,
            d.time_boot_ms,
            d.press_abs,
            d.temperature,
            limits,
        ),
        MavMessage::SCALED_PRESSURE3(d) => pressure(
            "SCALED_PRESSURE3",
            3,
            d.time_boot_ms,
            d.press_abs,
            d.temperature,
            limits,
        ),
        MavMessage::LOCAL_POSITION_NED(d) => (|| {
            let c = Check {
                message: "LOCAL_POSITION_NED",
            };
            let (p, v) = (limits.max_position_m, limits.max_speed_m_s);
            Ok(Measurement::LocalPosition(LocalPosition {
                time_boot_ms: d.time_boot_ms,
                north_m: c.sym("x", d.x, p)?,
                east_m: c.sym("y", d.y, p)?,
                down_m: c.sym("z", d.z, p)?,
                v_north_m_s: c.sym("vx", d.vx, v)?,
                v_east_m_s: c.sym("vy", d.vy, v)?,
                v_down_m_s: c.sym("vz", d.vz, v)?,
            }))
        })(),
        MavMessage::VISION_POSITION_DELTA(d) => (|| {
            let c = Check {
                message: "VISION_POSITION_DELTA",
            };
            let dt_s = c.range(
                "time_delta_usec",
                d.time_delta_usec as f64 / 1e6,
                1e-6,
                limits.max_vision_dt_s,
            )?;
            let bound_m = limits.max_speed_m_s * dt_s;
            let names = [
                "position_delta[0]",
                "position_delta[1]",
                "position_delta[2]",
            ];
            let mut delta_body_m = [0.0; 3];
            for i in 0..3 {
                delta_body_m[i] = c.sym(names[i], d.position_delta[i], bound_m)?;
            }
            let names = ["angle_delta[0]", "angle_delta[1]", "angle_delta[2]"];
            let mut angle_delta_rad = [0.0; 3];
            for i in 0..3 {
                angle_delta_rad[i] =
                    c.sym(names[i], d.angle_delta[i], limits.max_rate_rad_s * dt_s)?;
            }
            Ok(Measurement::VisionDelta(VisionDelta {
                time_usec: d.time_usec,
                dt_s,
                delta_body_m,
                angle_delta_rad,
                confidence_pct: c.range("confidence", f64::from(d.confidence), 0.0, 100.0)?,
            }))
        })(),
        MavMessage::GLOBAL_POSITION_INT(d) => Check {
            message: "GLOBAL_POSITION_INT",
        }
        .range(
            "relative_alt",
            -f64::from(d.relative_alt) / 1000.0,
            -limits.max_position_m,
            limits.max_position_m,
        )
        .map(|depth_m| {
            Measurement::AutopilotDepth(AutopilotDepth {
                source: "GLOBAL_POSITION_INT relative_alt",
                depth_m,
            })
        }),
        MavMessage::VFR_HUD(d) => Check { message: "VFR_HUD" }
            .sym("alt", -d.alt, limits.max_position_m)
            .map(|depth_m| {
                Measurement::AutopilotDepth(AutopilotDepth {
                    source: "VFR_HUD alt",
                    depth_m,
                })
            }),
        MavMessage::DISTANCE_SENSOR(d) => distance(d),
        MavMessage::SYS_STATUS(d) => (|| {
            let c = Check {
                message: "SYS_STATUS",
            };
            // UINT16_MAX is MAVLink's "not sent"; 0 mV is what an autopilot without a power module
            // reports. Both are unknown, not an error: rejecting the message would also drop its leak flag.
            let voltage_v = match d.voltage_battery {
                u16::MAX | 0 => None,
                mv => Some(c.range(
                    "voltage_battery",
                    f64::from(mv) / 1000.0,
                    limits.min_voltage_v,
                    limits.max_voltage_v,
                )?),
            };
            let current_a = c.current_battery(d.current_battery, limits)?;
            let leak_bit = MavSysStatusSensor::from_bits_retain(LEAK_SENSOR_BIT);
            let leak = d.onboard_control_sensors_present.contains(leak_bit)
                && !d.onboard_control_sensors_health.contains(leak_bit);
            Ok(Measurement::Power(Power {
                voltage_v,
                current_a,
                remaining_pct: percent(d.battery_remaining),
                leak,
            }))
        })(),
        MavMessage::BATTERY_STATUS(d) => battery(d, limits),
        MavMessage::SERVO_OUTPUT_RAW(d) => Ok(Measurement::ServoOutputs(servo_outputs(d))),
        MavMessage::MANUAL_CONTROL(d) => Ok(Measurement::ManualControl(ManualControl {
            target_system: d.target,
            x: d.x,
            y: d.y,
            z: d.z,
            r: d.r,
            buttons: d.buttons,
        })),
        MavMessage::STATUSTEXT(d) => {
            let n = d.text.iter().position(|&b| b == 0).unwrap_or(d.text.len());
            Ok(Measurement::StatusText(StatusText {
                severity: d.severity,
                text: String::from_utf8_lossy(&d.text[..n]).into_owned(),
                id: d.id,
                chunk_seq: d.chunk_seq,
            }))
        }
        MavMessage::GPS_GLOBAL_ORIGIN(d) => (|| {
            let c = Check {
                message: "GPS_GLOBAL_ORIGIN",
            };
            c.range("latitude", f64::from(d.latitude) / 1e7, -90.0, 90.0)?;
            c.range("longitude", f64::from(d.longitude) / 1e7, -180.0, 180.0)?;
            Ok(Measurement::GlobalOrigin(GeoOrigin {
                lat_e7: d.latitude,
                lon_e7: d.longitude,
                alt_m: f64::from(d.altitude) / 1000.0,
            }))
        })(),
        _ => return None,
    };
    Some(m)
}

fn pressure(
    message: &'static str,
    sensor: u8,
    time_boot_ms: u32,
    press_abs_hpa: f32,
    temperature_cdeg: i16,
    limits: &Plausibility,
) -> Result<Measurement, Rejected> {
    let c = Check { message };
    Ok(Measurement::Pressure(Pressure {
        sensor,
        time_boot_ms,
        press_abs_hpa: c.range(
            "press_abs",
            f64::from(press_abs_hpa),
            limits.min_pressure_hpa,
            limits.max_pressure_hpa,
        )?,
        temperature_c: f64::from(temperature_cdeg) / 100.0,
    }))
}

fn distance(d: &DISTANCE_SENSOR_DATA) -> Result<Measurement, Rejected> {
    let c = Check {
        message: "DISTANCE_SENSOR",
    };
    let (min_m, max_m) = (
        f64::from(d.min_distance) / 100.0,
        f64::from(d.max_distance) / 100.0,
    );
    let distance_m = f64::from(d.current_distance) / 100.0;
    // A reading outside the sensor's own range is its way of saying "no valid range".
    let distance_m = if max_m > min_m {
        c.range("current_distance", distance_m, min_m, max_m)?
    } else {
        distance_m
    };
    Ok(Measurement::Distance(Distance {
        time_boot_ms: d.time_boot_ms,
        id: d.id,
        distance_m,
        min_m,
        max_m,
        orientation: d.orientation as u8,
    }))
}

fn battery(d: &BATTERY_STATUS_DATA, limits: &Plausibility) -> Result<Measurement, Rejected> {
    let c = Check {
        message: "BATTERY_STATUS",
    };
    // voltages[]: u16::MAX = cell not present; voltages_ext[]: 0 = not present.
    let cells_mv = d
        .voltages
        .iter()
        .filter(|&&mv| mv != u16::MAX)
        .chain(
            d.voltages_ext
                .iter()
                .filter(|&&mv| mv != 0 && mv != u16::MAX),
        )
        .map(|&mv| f64::from(mv));
    let (count, sum_mv) = cells_mv.fold((0, 0.0), |(n, s), mv| (n + 1, s + mv));
    let voltage_v = if count == 0 {
        None
    } else {
        Some(c.range(
            "voltages",
            sum_mv / 1000.0,
            limits.min_voltage_v,
            limits.max_voltage_v,
        )?)
    };
    let current_a = c.current_battery(d.current_battery, limits)?;
    Ok(Measurement::Battery(Battery {
        id: d.id,
        voltage_v,
        current_a,
        consumed_mah: (d.current_consumed >= 0).then(|| f64::from(d.current_consumed)),
        remaining_pct: percent(d.battery_remaining),
    }))
}

fn percent(p: i8) -> Option<u8> {
    u8::try_from(p).ok().filter(|&p| p <= 100)
}

/// Outputs 1..8 of a SERVO_OUTPUT_RAW.
pub fn servo_outputs(d: &SERVO_OUTPUT_RAW_DATA) -> ServoOutputs {
    ServoOutputs {
        time_usec: d.time_usec,
        port: d.port,
        pwm_us: [
            d.servo1_raw,
            d.servo2_raw,
            d.servo3_raw,
            d.servo4_raw,
            d.servo5_raw,
            d.servo6_raw,
            d.servo7_raw,
            d.servo8_raw,
        ],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::dialect::*;

    fn lim() -> Plausibility {
        Plausibility::default()
    }

    #[test]
    fn attitude_converts_and_rejects_nan() {
        let mut d = ATTITUDE_DATA {
            time_boot_ms: 42,
            roll: 0.1,
            pitch: -0.2,
            yaw: 3.0,
            rollspeed: 0.01,
            pitchspeed: 0.02,
            yawspeed: -0.03,
        };
        let Some(Ok(Measurement::Attitude(a))) = decode(&MavMessage::ATTITUDE(d.clone()), &lim())
        else {
            panic!()
        };
        assert_eq!(a.time_boot_ms, 42);
        assert_eq!(a.yaw_rad, f64::from(3.0f32));
        assert_eq!(a.r_rad_s, f64::from(-0.03f32));
        d.pitch = f32::NAN;
        let e = decode(&MavMessage::ATTITUDE(d.clone()), &lim())
            .unwrap()
            .unwrap_err();
        assert_eq!(e.field, "pitch");
        assert_eq!(e.reason, RejectReason::NonFinite);
        d.pitch = 0.0;
        d.yaw = 7.0; // no attitude source reports yaw outside ±π
        let e = decode(&MavMessage::ATTITUDE(d), &lim())
            .unwrap()
            .unwrap_err();
        assert!(e.to_string().contains("ATTITUDE.yaw = 7"), "{e}");
    }

    #[test]
    fn pressure_range() {
        let d = SCALED_PRESSURE2_DATA {
            time_boot_ms: 1,
            press_abs: 1213.25, // 2 m of seawater below a 1013.25 hPa surface
            press_diff: 0.0,
            temperature: 1520,
            temperature_press_diff: 0,
        };
        let Some(Ok(Measurement::Pressure(p))) =
            decode(&MavMessage::SCALED_PRESSURE2(d.clone()), &lim())
        else {
            panic!()
        };
        assert_eq!(
            (p.sensor, p.press_abs_hpa, p.temperature_c),
            (2, 1213.25, 15.2)
        );
        let mut bad = d;
        bad.press_abs = -3.0;
        assert!(decode(&MavMessage::SCALED_PRESSURE2(bad), &lim())
            .unwrap()
            .is_err());
    }

    #[test]
    fn a_pressure_of_zero_is_an_absent_sensor_not_a_bad_message() {
        // ArduSub SITL sends SCALED_PRESSURE3 with press_abs = 0: it has two barometers.
        let d = SCALED_PRESSURE3_DATA {
            time_boot_ms: 1,
            press_abs: 0.0,
            press_diff: 0.0,
            temperature: 4001,
            temperature_press_diff: 0,
        };
        assert_eq!(
            decode(&MavMessage::SCALED_PRESSURE3(d.clone()), &lim()),
            None
        );
        // Anything else below the plausible range is still refused.
        let mut low = d;
        low.press_abs = 5.0;
        assert!(decode(&MavMessage::SCALED_PRESSURE3(low), &lim())
            .unwrap()
            .is_err());
    }

    #[test]
    fn sys_status_units_and_unknowns() {
        let mut d = SYS_STATUS_DATA::DEFAULT;
        d.voltage_battery = 15_800; // mV
        d.current_battery = 1234; // cA
        d.battery_remaining = 80;
        let Some(Ok(Measurement::Power(p))) = decode(&MavMessage::SYS_STATUS(d.clone()), &lim())
        else {
            panic!()
        };
        assert_eq!(p.voltage_v, Some(15.8));
        assert_eq!(p.current_a, Some(12.34));
        assert_eq!(p.remaining_pct, Some(80));
        assert!(!p.leak);
        d.voltage_battery = u16::MAX;
        d.current_battery = -1;
        d.battery_remaining = -1;
        let leak = MavSysStatusSensor::from_bits_retain(LEAK_SENSOR_BIT);
        d.onboard_control_sensors_present = leak;
        d.onboard_control_sensors_health = MavSysStatusSensor::empty();
        let Some(Ok(Measurement::Power(p))) = decode(&MavMessage::SYS_STATUS(d), &lim()) else {
            panic!()
        };
        assert_eq!(
            (p.voltage_v, p.current_a, p.remaining_pct),
            (None, None, None)
        );
        assert!(p.leak);
    }

    #[test]
    fn sys_status_without_a_power_module_keeps_its_leak_flag() {
        let mut d = SYS_STATUS_DATA::DEFAULT;
        d.voltage_battery = 0; // no power module
        let leak = MavSysStatusSensor::from_bits_retain(LEAK_SENSOR_BIT);
        d.onboard_control_sensors_present = leak;
        d.onboard_control_sensors_health = MavSysStatusSensor::empty();
        let Some(Ok(Measurement::Power(p))) = decode(&MavMessage::SYS_STATUS(d), &lim()) else {
            panic!("a 0 mV SYS_STATUS must still decode")
        };
        assert_eq!(p.voltage_v, None);
        assert!(p.leak);
    }

    #[test]
    fn battery_sums_present_cells() {
        let mut d = BATTERY_STATUS_DATA::DEFAULT;
        d.voltages = [u16::MAX; 10];
        d.voltages[..4].copy_from_slice(&[3_900, 3_950, 4_000, 4_050]);
        d.voltages_ext = [0; 4];
        d.current_battery = -1;
        d.current_consumed = 1500;
        let Some(Ok(Measurement::Battery(b))) = decode(&MavMessage::BATTERY_STATUS(d), &lim())
        else {
            panic!()
        };
        assert!((b.voltage_v.unwrap() - 15.9).abs() < 1e-12);
        assert_eq!(b.current_a, None);
        assert_eq!(b.consumed_mah, Some(1500.0));
    }

    #[test]
    fn vision_delta_velocity_and_limits() {
        let d = VISION_POSITION_DELTA_DATA {
            time_usec: 5,
            time_delta_usec: 200_000,
            angle_delta: [0.0, 0.0, 0.01],
            position_delta: [0.1, -0.02, 0.0],
            confidence: 90.0,
        };
        let Some(Ok(Measurement::VisionDelta(v))) =
            decode(&MavMessage::VISION_POSITION_DELTA(d.clone()), &lim())
        else {
            panic!()
        };
        let vel = v.velocity_body_m_s();
        assert!((vel[0] - 0.5).abs() < 1e-6 && (vel[1] + 0.1).abs() < 1e-6);
        let mut zero_dt = d.clone();
        zero_dt.time_delta_usec = 0;
        assert!(decode(&MavMessage::VISION_POSITION_DELTA(zero_dt), &lim())
            .unwrap()
            .is_err());
        let mut fast = d.clone();
        fast.position_delta[0] = 5.0; // 25 m/s
        assert!(decode(&MavMessage::VISION_POSITION_DELTA(fast), &lim())
            .unwrap()
            .is_err());
        let mut conf = d;
        conf.confidence = 101.0;
        assert!(decode(&MavMessage::VISION_POSITION_DELTA(conf), &lim())
            .unwrap()
            .is_err());
    }

    #[test]
    fn distance_outside_sensor_range_is_rejected() {
        let mut d = DISTANCE_SENSOR_DATA::DEFAULT;
        d.min_distance = 5;
        d.max_distance = 5000;
        d.current_distance = 250;
        d.orientation = MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270;
        let Some(Ok(Measurement::Distance(x))) =
            decode(&MavMessage::DISTANCE_SENSOR(d.clone()), &lim())
        else {
            panic!()
        };
        assert_eq!(x.distance_m, 2.5);
        assert!(x.pointing_down());
        d.current_distance = 6000;
        assert!(decode(&MavMessage::DISTANCE_SENSOR(d), &lim())
            .unwrap()
            .is_err());
    }

    #[test]
    fn heartbeat_armed_bit_and_mode() {
        let d = HEARTBEAT_DATA {
            custom_mode: 19,
            mavtype: MavType::MAV_TYPE_SUBMARINE,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        };
        let Some(Ok(Measurement::Heartbeat(h))) = decode(&MavMessage::HEARTBEAT(d), &lim()) else {
            panic!()
        };
        assert!(h.armed && h.is_ardusub());
        assert_eq!(h.mode_name(), "MANUAL");
    }

    #[test]
    fn long_texts_are_reassembled() {
        use crate::link::status::statustext;
        let ap = Ident::new(1, 1);
        let long = "rovctl: refused goto: depth 120.00 > max_depth_m 100.00 (and more words)";
        let mut a = TextAssembler::default();
        let frames = statustext(MavSeverity::MAV_SEVERITY_WARNING, long, 5);
        assert_eq!(frames.len(), 2);
        let mut out = vec![];
        for f in &frames {
            let MavMessage::STATUSTEXT(d) = f else {
                panic!()
            };
            out.extend(a.push(ap, d));
        }
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].text, long);
        // A missing first chunk yields nothing.
        let MavMessage::STATUSTEXT(second) = &frames[1] else {
            panic!()
        };
        assert_eq!(TextAssembler::default().push(ap, second), None);
        // Exactly 100 bytes: two full chunks and the empty terminator.
        let exact = "y".repeat(100);
        let mut got = None;
        for f in statustext(MavSeverity::MAV_SEVERITY_INFO, &exact, 6) {
            let MavMessage::STATUSTEXT(d) = f else {
                panic!()
            };
            got = got.or(a.push(ap, &d));
        }
        assert_eq!(got.unwrap().text, exact);
    }

    #[test]
    fn statustext_deadman() {
        let d = STATUSTEXT_DATA {
            severity: MavSeverity::MAV_SEVERITY_INFO,
            text: "rovctl deadman: running, hold 250 ms".into(),
            id: 0,
            chunk_seq: 0,
        };
        let Some(Ok(Measurement::StatusText(t))) = decode(&MavMessage::STATUSTEXT(d), &lim())
        else {
            panic!()
        };
        assert!(t.is_deadman_announcement());
    }
}
