//! Configuration for `sim` (`config/sim.toml`): raw TOML structs and their validation.
//!
//! [`load`] reads the file (or the embedded default), checks every value against its allowed range and
//! returns a [`SimConfig`] the plant trusts. The vehicle and thruster files it names are loaded by the
//! `vehicle` and `actuation` areas; `persona.params` names are checked by the plant against its parameter
//! table (this module does not know the table), so [`SimConfig::origin`] is kept for that error.

use super::{check_int, check_range, ConfigError, Document, Origin};
pub use crate::sim::thrusters::{PlantThrusters, ThrusterModel};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

/// Shipped `config/` documents of this area, embedded in the binary.
pub const BUILTIN: &[(&str, &str)] = &[("sim.toml", include_str!("../../config/sim.toml"))];

/// Name of the embedded default.
pub const DEFAULT_NAME: &str = "sim.toml";

/// Reads `path` (or the embedded `sim.toml`) and validates it.
pub fn load(path: Option<&Path>) -> Result<SimConfig, ConfigError> {
    let doc = Document::load(path, DEFAULT_NAME)?;
    let raw: RawSim = doc.parse()?;
    raw.resolve(&doc.origin)
}

/// Where the plant listens.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Listen {
    /// `udpin:IP:PORT`: a UDP server that sends to every recent peer.
    Udp(SocketAddr),
    /// `tcpin:IP:PORT`: a TCP server; every client gets every message.
    Tcp(SocketAddr),
}

impl Listen {
    /// Parses `udpin:IP:PORT` or `tcpin:IP:PORT`.
    pub fn parse(text: &str) -> Result<Self, String> {
        let (scheme, addr) = text
            .split_once(':')
            .ok_or_else(|| format!("`{text}`: expected udpin:IP:PORT or tcpin:IP:PORT"))?;
        let parse = |a: &str| {
            a.parse::<SocketAddr>()
                .map_err(|e| format!("`{text}`: bad address `{a}` (IP:PORT): {e}"))
        };
        match scheme {
            "udpin" => Ok(Listen::Udp(parse(addr)?)),
            "tcpin" => Ok(Listen::Tcp(parse(addr)?)),
            _ => Err(format!(
                "`{text}`: scheme `{scheme}` not supported (udpin:IP:PORT or tcpin:IP:PORT)"
            )),
        }
    }
}

impl std::fmt::Display for Listen {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Listen::Udp(a) => write!(f, "udpin:{a}"),
            Listen::Tcp(a) => write!(f, "tcpin:{a}"),
        }
    }
}

/// Which name(s) the GCS system id parameter answers to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum GcsSysidParam {
    /// `MAV_GCS_SYSID` only (newest ArduPilot master).
    #[serde(rename = "MAV_GCS_SYSID")]
    New,
    /// `SYSID_MYGCS` only (ArduSub 4.5 and older).
    #[serde(rename = "SYSID_MYGCS")]
    Old,
    /// Both names, one value.
    #[serde(rename = "both")]
    Both,
}

/// The whole validated `sim.toml`.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    pub origin: Origin,
    pub link: LinkConfig,
    pub physics: PhysicsConfig,
    pub battery: BatteryConfig,
    pub environment: EnvironmentConfig,
    pub start: StartConfig,
    pub noise: NoiseConfig,
    pub dvl: DvlConfig,
    pub persona: PersonaConfig,
    pub streams: StreamRates,
}

impl SimConfig {
    /// The embedded `sim.toml`, validated. It is checked by the tests, so this cannot fail in a build
    /// that passed them; the error is still returned rather than hidden.
    pub fn builtin() -> Result<Self, ConfigError> {
        load(None)
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct LinkConfig {
    pub listen: Listen,
    pub system_id: u8,
    pub component_id: u8,
    /// A UDP peer silent for longer stops receiving (s).
    pub peer_timeout_s: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct PhysicsConfig {
    /// Vehicle file for the plant; `None` = the embedded default.
    pub vehicle: Option<PathBuf>,
    /// Thruster geometry + T200 file; `None` = the embedded default.
    pub thrusters: Option<PathBuf>,
    pub rate_hz: f64,
    pub thruster_time_constant_s: f64,
    pub hull_below_co_m: f64,
    /// The plant's thrusters: curve and effectiveness (`thruster_model`, `thrust_effectiveness`).
    pub thrusters_model: PlantThrusters,
}

#[derive(Debug, Clone, PartialEq)]
pub struct BatteryConfig {
    pub cells: u32,
    pub capacity_ah: f64,
    pub internal_resistance_ohm: f64,
    pub initial_soc: f64,
    pub hotel_current_a: f64,
    /// Open-circuit cell voltage table: state of charge (ascending, 0..1) → volts.
    pub ocv_soc: Vec<f64>,
    pub ocv_cell_v: Vec<f64>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct EnvironmentConfig {
    pub gravity_m_s2: f64,
    pub water_density_kg_m3: f64,
    pub water_temperature_c: f64,
    pub air_pressure_pa: f64,
    pub seabed_depth_m: f64,
    pub current_speed_m_s: f64,
    pub current_direction_deg: f64,
    pub current_variation_m_s: f64,
    pub current_time_constant_s: f64,
    pub tether_force_ned_n: [f64; 3],
    pub origin_lat_deg: f64,
    pub origin_lon_deg: f64,
    pub origin_alt_m: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct StartConfig {
    pub north_m: f64,
    pub east_m: f64,
    pub depth_m: f64,
    pub yaw_deg: f64,
}

/// One standard deviation of each sensor's white noise (before SIM_NOISE scales them).
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseConfig {
    pub attitude_rad: f64,
    pub rate_rad_s: f64,
    pub pressure_pa: f64,
    pub dvl_velocity_m_s: f64,
    pub altitude_m: f64,
    pub position_m: f64,
    pub velocity_m_s: f64,
    pub voltage_v: f64,
    pub current_a: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct DvlConfig {
    pub enabled: bool,
    pub rate_hz: f64,
    pub min_altitude_m: f64,
    pub max_altitude_m: f64,
    pub mount_below_co_m: f64,
    pub confidence: f64,
    pub component_id: u8,
}

#[derive(Debug, Clone, PartialEq)]
pub struct PersonaConfig {
    pub firmware_version: [u8; 3],
    pub gcs_sysid_param: GcsSysidParam,
    pub deadman_script: bool,
    pub deadman_component_id: u8,
    pub deadman_hold_s: f64,
    pub script_period_s: f64,
    pub script_status_delay_s: f64,
    pub reboot_s: f64,
    pub reboot_resets_params: bool,
    pub rc_receiver: bool,
    pub joystick_gain: f64,
    /// Parameter values at start (name → value), checked by the plant against its table.
    pub params: BTreeMap<String, f64>,
}

/// Default stream rates (Hz; 0 = off).
#[derive(Debug, Clone, PartialEq)]
pub struct StreamRates {
    pub heartbeat_hz: f64,
    pub attitude_hz: f64,
    pub global_position_int_hz: f64,
    pub local_position_ned_hz: f64,
    pub scaled_pressure_hz: f64,
    pub scaled_pressure2_hz: f64,
    pub sys_status_hz: f64,
    pub servo_output_raw_hz: f64,
    pub rc_channels_hz: f64,
    pub vfr_hud_hz: f64,
    pub battery_status_hz: f64,
    pub system_time_hz: f64,
}

// ---------------------------------------------------------------------------------------------------
// Raw layer: mirrors the file.

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSim {
    link: RawLink,
    physics: RawPhysics,
    battery: RawBattery,
    environment: RawEnvironment,
    start: RawStart,
    noise: RawNoise,
    dvl: RawDvl,
    persona: RawPersona,
    streams: RawStreams,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLink {
    listen: String,
    system_id: i64,
    component_id: i64,
    peer_timeout_s: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPhysics {
    vehicle: Option<PathBuf>,
    thrusters: Option<PathBuf>,
    rate_hz: f64,
    thruster_time_constant_s: f64,
    hull_below_co_m: f64,
    thruster_model: Option<String>,
    thrust_effectiveness: Option<f64>,
    quadratic_max_thrust_n: Option<f64>,
    quadratic_full_scale_us: Option<f64>,
    quadratic_dead_zone_us: Option<f64>,
}

/// `thruster_model`, `thrust_effectiveness` and the quadratic curve's figures: the same keys in
/// `sim.toml [physics]` and `bench.toml [plant]` (and a bench grid point).
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
pub struct RawThrusterModel {
    /// "t200" (default) or "quadratic".
    pub thruster_model: Option<String>,
    /// Plant thrust = this × curve force (default 1).
    pub thrust_effectiveness: Option<f64>,
    pub quadratic_max_thrust_n: Option<f64>,
    pub quadratic_full_scale_us: Option<f64>,
    pub quadratic_dead_zone_us: Option<f64>,
}

impl RawThrusterModel {
    /// Validates the keys present, starting from `base` for those absent; `section` prefixes the
    /// field names in errors (e.g. "physics").
    pub fn resolve(
        &self,
        o: &Origin,
        section: &str,
        base: PlantThrusters,
    ) -> Result<PlantThrusters, ConfigError> {
        let f = |k: &str| format!("{section}.{k}");
        let effectiveness = match self.thrust_effectiveness {
            Some(e) => check_range(o, &f("thrust_effectiveness"), e, 0.2, 5.0, "")?,
            None => base.effectiveness,
        };
        // Absent quadratic figures: the base's when it is quadratic, else SITL's.
        let (m0, s0, d0) = quadratic_figures(&base.model)
            .or_else(|| quadratic_figures(&ThrusterModel::SITL))
            .unwrap_or((51.48, 400.0, 25.0));
        let quadratic = ThrusterModel::Quadratic {
            max_thrust_n: match self.quadratic_max_thrust_n {
                Some(v) => check_range(o, &f("quadratic_max_thrust_n"), v, 1.0, 500.0, "N")?,
                None => m0,
            },
            full_scale_us: match self.quadratic_full_scale_us {
                Some(v) => check_range(o, &f("quadratic_full_scale_us"), v, 100.0, 500.0, "us")?,
                None => s0,
            },
            dead_zone_us: match self.quadratic_dead_zone_us {
                Some(v) => check_range(o, &f("quadratic_dead_zone_us"), v, 0.0, 100.0, "us")?,
                None => d0,
            },
        };
        let model = match self.thruster_model.as_deref() {
            None if matches!(base.model, ThrusterModel::T200) => ThrusterModel::T200,
            None | Some("quadratic") => quadratic,
            Some("t200") => ThrusterModel::T200,
            Some(other) => {
                return Err(ConfigError::new(
                    o,
                    f("thruster_model"),
                    format!("\"{other}\" is not one of \"t200\", \"quadratic\""),
                ))
            }
        };
        Ok(PlantThrusters {
            model,
            effectiveness,
        })
    }
}

/// (max thrust N, full scale µs, dead zone µs) of a quadratic model.
fn quadratic_figures(m: &ThrusterModel) -> Option<(f64, f64, f64)> {
    match *m {
        ThrusterModel::Quadratic {
            max_thrust_n,
            full_scale_us,
            dead_zone_us,
        } => Some((max_thrust_n, full_scale_us, dead_zone_us)),
        ThrusterModel::T200 => None,
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBattery {
    cells: i64,
    capacity_ah: f64,
    internal_resistance_ohm: f64,
    initial_soc: f64,
    hotel_current_a: f64,
    ocv_soc: Vec<f64>,
    ocv_cell_v: Vec<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawEnvironment {
    gravity_m_s2: f64,
    water_density_kg_m3: f64,
    water_temperature_c: f64,
    air_pressure_pa: f64,
    seabed_depth_m: f64,
    current_speed_m_s: f64,
    current_direction_deg: f64,
    current_variation_m_s: f64,
    current_time_constant_s: f64,
    tether_force_ned_n: [f64; 3],
    origin_lat_deg: f64,
    origin_lon_deg: f64,
    origin_alt_m: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawStart {
    north_m: f64,
    east_m: f64,
    depth_m: f64,
    yaw_deg: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawNoise {
    attitude_rad: f64,
    rate_rad_s: f64,
    pressure_pa: f64,
    dvl_velocity_m_s: f64,
    altitude_m: f64,
    position_m: f64,
    velocity_m_s: f64,
    voltage_v: f64,
    current_a: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDvl {
    enabled: bool,
    rate_hz: f64,
    min_altitude_m: f64,
    max_altitude_m: f64,
    mount_below_co_m: f64,
    confidence: f64,
    component_id: i64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPersona {
    firmware_version: [i64; 3],
    gcs_sysid_param: GcsSysidParam,
    deadman_script: bool,
    deadman_component_id: i64,
    deadman_hold_s: f64,
    script_period_s: f64,
    script_status_delay_s: f64,
    reboot_s: f64,
    reboot_resets_params: bool,
    rc_receiver: bool,
    joystick_gain: f64,
    #[serde(default)]
    params: BTreeMap<String, f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawStreams {
    heartbeat_hz: f64,
    attitude_hz: f64,
    global_position_int_hz: f64,
    local_position_ned_hz: f64,
    scaled_pressure_hz: f64,
    scaled_pressure2_hz: f64,
    sys_status_hz: f64,
    servo_output_raw_hz: f64,
    rc_channels_hz: f64,
    vfr_hud_hz: f64,
    battery_status_hz: f64,
    system_time_hz: f64,
}

// ---------------------------------------------------------------------------------------------------
// Resolve layer: every value checked.

/// Highest stream rate accepted from the file (Hz); SET_MESSAGE_INTERVAL may go up to the step rate.
const MAX_DEFAULT_RATE_HZ: f64 = 50.0;

/// A path relative to the config file's directory (files on disk) or as written (embedded default).
fn relative_to(origin: &Origin, path: Option<PathBuf>) -> Option<PathBuf> {
    let path = path?;
    match origin {
        Origin::File(file) if path.is_relative() => {
            Some(file.parent().map(|dir| dir.join(&path)).unwrap_or(path))
        }
        _ => Some(path),
    }
}

impl RawSim {
    fn resolve(self, o: &Origin) -> Result<SimConfig, ConfigError> {
        Ok(SimConfig {
            origin: o.clone(),
            link: self.link.resolve(o)?,
            physics: self.physics.resolve(o)?,
            battery: self.battery.resolve(o)?,
            environment: self.environment.resolve(o)?,
            start: self.start.resolve(o)?,
            noise: self.noise.resolve(o)?,
            dvl: self.dvl.resolve(o)?,
            persona: self.persona.resolve(o)?,
            streams: self.streams.resolve(o)?,
        })
    }
}

impl RawLink {
    fn resolve(self, o: &Origin) -> Result<LinkConfig, ConfigError> {
        let listen =
            Listen::parse(&self.listen).map_err(|m| ConfigError::new(o, "link.listen", m))?;
        Ok(LinkConfig {
            listen,
            system_id: check_int(o, "link.system_id", self.system_id, 1, 255)? as u8,
            component_id: check_int(o, "link.component_id", self.component_id, 1, 255)? as u8,
            peer_timeout_s: check_range(
                o,
                "link.peer_timeout_s",
                self.peer_timeout_s,
                0.5,
                3600.0,
                "s",
            )?,
        })
    }
}

impl RawPhysics {
    fn resolve(self, o: &Origin) -> Result<PhysicsConfig, ConfigError> {
        Ok(PhysicsConfig {
            vehicle: relative_to(o, self.vehicle),
            thrusters: relative_to(o, self.thrusters),
            rate_hz: check_range(o, "physics.rate_hz", self.rate_hz, 200.0, 10_000.0, "Hz")?,
            thruster_time_constant_s: check_range(
                o,
                "physics.thruster_time_constant_s",
                self.thruster_time_constant_s,
                0.0,
                5.0,
                "s",
            )?,
            hull_below_co_m: check_range(
                o,
                "physics.hull_below_co_m",
                self.hull_below_co_m,
                0.0,
                2.0,
                "m",
            )?,
            thrusters_model: RawThrusterModel {
                thruster_model: self.thruster_model,
                thrust_effectiveness: self.thrust_effectiveness,
                quadratic_max_thrust_n: self.quadratic_max_thrust_n,
                quadratic_full_scale_us: self.quadratic_full_scale_us,
                quadratic_dead_zone_us: self.quadratic_dead_zone_us,
            }
            .resolve(o, "physics", PlantThrusters::default())?,
        })
    }
}

impl RawBattery {
    fn resolve(self, o: &Origin) -> Result<BatteryConfig, ConfigError> {
        let cells = check_int(o, "battery.cells", self.cells, 1, 12)? as u32;
        if self.ocv_soc.len() < 2 || self.ocv_soc.len() != self.ocv_cell_v.len() {
            return Err(ConfigError::new(
                o,
                "battery.ocv_soc",
                format!(
                    "needs at least 2 points and as many as battery.ocv_cell_v ({} vs {})",
                    self.ocv_soc.len(),
                    self.ocv_cell_v.len()
                ),
            ));
        }
        for (i, (&s, &v)) in self.ocv_soc.iter().zip(&self.ocv_cell_v).enumerate() {
            check_range(o, &format!("battery.ocv_soc[{i}]"), s, 0.0, 1.0, "")?;
            check_range(o, &format!("battery.ocv_cell_v[{i}]"), v, 2.0, 5.0, "V")?;
        }
        let ascending = self.ocv_soc.windows(2).all(|w| w[1] > w[0]);
        if !ascending || self.ocv_soc[0] != 0.0 || self.ocv_soc[self.ocv_soc.len() - 1] != 1.0 {
            return Err(ConfigError::new(
                o,
                "battery.ocv_soc",
                "must rise strictly from 0.0 to 1.0",
            ));
        }
        Ok(BatteryConfig {
            cells,
            capacity_ah: check_range(
                o,
                "battery.capacity_ah",
                self.capacity_ah,
                0.1,
                1000.0,
                "Ah",
            )?,
            internal_resistance_ohm: check_range(
                o,
                "battery.internal_resistance_ohm",
                self.internal_resistance_ohm,
                0.0,
                1.0,
                "ohm",
            )?,
            initial_soc: check_range(o, "battery.initial_soc", self.initial_soc, 0.0, 1.0, "")?,
            hotel_current_a: check_range(
                o,
                "battery.hotel_current_a",
                self.hotel_current_a,
                0.0,
                50.0,
                "A",
            )?,
            ocv_soc: self.ocv_soc,
            ocv_cell_v: self.ocv_cell_v,
        })
    }
}

impl RawEnvironment {
    fn resolve(self, o: &Origin) -> Result<EnvironmentConfig, ConfigError> {
        let e = "environment";
        let mut tether = [0.0; 3];
        for (i, f) in self.tether_force_ned_n.iter().enumerate() {
            tether[i] = check_range(
                o,
                &format!("{e}.tether_force_ned_n[{i}]"),
                *f,
                -500.0,
                500.0,
                "N",
            )?;
        }
        Ok(EnvironmentConfig {
            gravity_m_s2: check_range(
                o,
                "environment.gravity_m_s2",
                self.gravity_m_s2,
                9.7,
                9.9,
                "m/s^2",
            )?,
            water_density_kg_m3: check_range(
                o,
                "environment.water_density_kg_m3",
                self.water_density_kg_m3,
                990.0,
                1050.0,
                "kg/m^3",
            )?,
            water_temperature_c: check_range(
                o,
                "environment.water_temperature_c",
                self.water_temperature_c,
                -2.0,
                40.0,
                "degC",
            )?,
            air_pressure_pa: check_range(
                o,
                "environment.air_pressure_pa",
                self.air_pressure_pa,
                80_000.0,
                110_000.0,
                "Pa",
            )?,
            seabed_depth_m: check_range(
                o,
                "environment.seabed_depth_m",
                self.seabed_depth_m,
                0.5,
                1000.0,
                "m",
            )?,
            current_speed_m_s: check_range(
                o,
                "environment.current_speed_m_s",
                self.current_speed_m_s,
                0.0,
                3.0,
                "m/s",
            )?,
            current_direction_deg: check_range(
                o,
                "environment.current_direction_deg",
                self.current_direction_deg,
                0.0,
                360.0,
                "deg",
            )?,
            current_variation_m_s: check_range(
                o,
                "environment.current_variation_m_s",
                self.current_variation_m_s,
                0.0,
                1.0,
                "m/s",
            )?,
            current_time_constant_s: check_range(
                o,
                "environment.current_time_constant_s",
                self.current_time_constant_s,
                1.0,
                3600.0,
                "s",
            )?,
            tether_force_ned_n: tether,
            origin_lat_deg: check_range(
                o,
                "environment.origin_lat_deg",
                self.origin_lat_deg,
                -89.0,
                89.0,
                "deg",
            )?,
            origin_lon_deg: check_range(
                o,
                "environment.origin_lon_deg",
                self.origin_lon_deg,
                -180.0,
                180.0,
                "deg",
            )?,
            origin_alt_m: check_range(
                o,
                "environment.origin_alt_m",
                self.origin_alt_m,
                -500.0,
                5000.0,
                "m",
            )?,
        })
    }
}

impl RawStart {
    fn resolve(self, o: &Origin) -> Result<StartConfig, ConfigError> {
        Ok(StartConfig {
            north_m: check_range(o, "start.north_m", self.north_m, -10_000.0, 10_000.0, "m")?,
            east_m: check_range(o, "start.east_m", self.east_m, -10_000.0, 10_000.0, "m")?,
            depth_m: check_range(o, "start.depth_m", self.depth_m, 0.0, 1000.0, "m")?,
            yaw_deg: check_range(o, "start.yaw_deg", self.yaw_deg, -360.0, 360.0, "deg")?,
        })
    }
}

impl RawNoise {
    fn resolve(self, o: &Origin) -> Result<NoiseConfig, ConfigError> {
        let c = |field: &str, v: f64, hi: f64, unit: &str| {
            check_range(o, &format!("noise.{field}"), v, 0.0, hi, unit)
        };
        Ok(NoiseConfig {
            attitude_rad: c("attitude_rad", self.attitude_rad, 0.5, "rad")?,
            rate_rad_s: c("rate_rad_s", self.rate_rad_s, 1.0, "rad/s")?,
            pressure_pa: c("pressure_pa", self.pressure_pa, 10_000.0, "Pa")?,
            dvl_velocity_m_s: c("dvl_velocity_m_s", self.dvl_velocity_m_s, 1.0, "m/s")?,
            altitude_m: c("altitude_m", self.altitude_m, 10.0, "m")?,
            position_m: c("position_m", self.position_m, 100.0, "m")?,
            velocity_m_s: c("velocity_m_s", self.velocity_m_s, 1.0, "m/s")?,
            voltage_v: c("voltage_v", self.voltage_v, 5.0, "V")?,
            current_a: c("current_a", self.current_a, 50.0, "A")?,
        })
    }
}

impl RawDvl {
    fn resolve(self, o: &Origin) -> Result<DvlConfig, ConfigError> {
        let min = check_range(
            o,
            "dvl.min_altitude_m",
            self.min_altitude_m,
            0.0,
            100.0,
            "m",
        )?;
        let max = check_range(
            o,
            "dvl.max_altitude_m",
            self.max_altitude_m,
            min,
            1000.0,
            "m",
        )?;
        Ok(DvlConfig {
            enabled: self.enabled,
            rate_hz: check_range(o, "dvl.rate_hz", self.rate_hz, 0.5, 50.0, "Hz")?,
            min_altitude_m: min,
            max_altitude_m: max,
            mount_below_co_m: check_range(
                o,
                "dvl.mount_below_co_m",
                self.mount_below_co_m,
                -1.0,
                1.0,
                "m",
            )?,
            confidence: check_range(o, "dvl.confidence", self.confidence, 0.0, 100.0, "%")?,
            component_id: check_int(o, "dvl.component_id", self.component_id, 1, 255)? as u8,
        })
    }
}

impl RawPersona {
    fn resolve(self, o: &Origin) -> Result<PersonaConfig, ConfigError> {
        let mut version = [0u8; 3];
        for (i, v) in self.firmware_version.iter().enumerate() {
            version[i] = check_int(o, &format!("persona.firmware_version[{i}]"), *v, 0, 255)? as u8;
        }
        for (name, value) in &self.params {
            if !value.is_finite() {
                return Err(ConfigError::new(
                    o,
                    format!("persona.params.{name}"),
                    "must be a finite number",
                ));
            }
        }
        let hold = check_range(
            o,
            "persona.deadman_hold_s",
            self.deadman_hold_s,
            0.02,
            5.0,
            "s",
        )?;
        Ok(PersonaConfig {
            firmware_version: version,
            gcs_sysid_param: self.gcs_sysid_param,
            deadman_script: self.deadman_script,
            deadman_component_id: check_int(
                o,
                "persona.deadman_component_id",
                self.deadman_component_id,
                0,
                255,
            )? as u8,
            deadman_hold_s: hold,
            script_period_s: check_range(
                o,
                "persona.script_period_s",
                self.script_period_s,
                0.0,
                hold,
                "s",
            )?,
            script_status_delay_s: check_range(
                o,
                "persona.script_status_delay_s",
                self.script_status_delay_s,
                0.0,
                60.0,
                "s",
            )?,
            reboot_s: check_range(o, "persona.reboot_s", self.reboot_s, 0.0, 120.0, "s")?,
            reboot_resets_params: self.reboot_resets_params,
            rc_receiver: self.rc_receiver,
            joystick_gain: check_range(
                o,
                "persona.joystick_gain",
                self.joystick_gain,
                0.1,
                1.0,
                "",
            )?,
            params: self.params,
        })
    }
}

impl RawStreams {
    fn resolve(self, o: &Origin) -> Result<StreamRates, ConfigError> {
        let c = |field: &str, v: f64| {
            check_range(
                o,
                &format!("streams.{field}"),
                v,
                0.0,
                MAX_DEFAULT_RATE_HZ,
                "Hz",
            )
        };
        Ok(StreamRates {
            heartbeat_hz: c("heartbeat_hz", self.heartbeat_hz)?,
            attitude_hz: c("attitude_hz", self.attitude_hz)?,
            global_position_int_hz: c("global_position_int_hz", self.global_position_int_hz)?,
            local_position_ned_hz: c("local_position_ned_hz", self.local_position_ned_hz)?,
            scaled_pressure_hz: c("scaled_pressure_hz", self.scaled_pressure_hz)?,
            scaled_pressure2_hz: c("scaled_pressure2_hz", self.scaled_pressure2_hz)?,
            sys_status_hz: c("sys_status_hz", self.sys_status_hz)?,
            servo_output_raw_hz: c("servo_output_raw_hz", self.servo_output_raw_hz)?,
            rc_channels_hz: c("rc_channels_hz", self.rc_channels_hz)?,
            vfr_hud_hz: c("vfr_hud_hz", self.vfr_hud_hz)?,
            battery_status_hz: c("battery_status_hz", self.battery_status_hz)?,
            system_time_hz: c("system_time_hz", self.system_time_hz)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with(edit: impl Fn(&str) -> String) -> Result<SimConfig, ConfigError> {
        let text = edit(BUILTIN[0].1);
        let doc = Document {
            origin: Origin::Builtin("sim.toml"),
            text,
        };
        let raw: RawSim = doc.parse()?;
        raw.resolve(&doc.origin)
    }

    #[test]
    fn builtin_loads() {
        let c = SimConfig::builtin().unwrap();
        assert_eq!(
            c.link.listen,
            Listen::Udp("127.0.0.1:14660".parse().unwrap())
        );
        assert_eq!(c.link.system_id, 1);
        assert!(c.physics.rate_hz >= 200.0);
        assert_eq!(c.persona.deadman_component_id, 191);
        assert_eq!(c.persona.gcs_sysid_param, GcsSysidParam::Both);
    }

    #[test]
    fn listen_parses_both_schemes() {
        assert_eq!(
            Listen::parse("tcpin:0.0.0.0:5760").unwrap(),
            Listen::Tcp("0.0.0.0:5760".parse().unwrap())
        );
        assert!(Listen::parse("udpout:127.0.0.1:1").is_err());
        assert!(Listen::parse("udpin:localhost").is_err());
    }

    #[test]
    fn out_of_range_names_field_and_range() {
        let e = with(|t| t.replace("rate_hz = 400.0", "rate_hz = 50.0")).unwrap_err();
        assert_eq!(e.field, "physics.rate_hz");
        assert!(e.message.contains("[200, 10000]"), "{e}");
    }

    #[test]
    fn unknown_field_is_an_error() {
        let e = with(|t| t.replace("[start]", "[start]\nheight_m = 3.0")).unwrap_err();
        assert!(e.message.contains("unknown field"), "{e}");
    }

    #[test]
    fn ocv_table_must_rise() {
        let e = with(|t| t.replace("0.0, 0.05, 0.10", "0.0, 0.10, 0.05")).unwrap_err();
        assert_eq!(e.field, "battery.ocv_soc");
    }

    #[test]
    fn thruster_model_is_checked_and_quadratic_takes_sitl_s_figures() {
        let e = with(|t| t.replace("thruster_model = \"t200\"", "thruster_model = \"t300\""))
            .unwrap_err();
        assert_eq!(e.field, "physics.thruster_model");
        assert!(e.message.contains("quadratic"), "{e}");
        let e = with(|t| t.replace("thrust_effectiveness = 1.0", "thrust_effectiveness = 9.0"))
            .unwrap_err();
        assert_eq!(e.field, "physics.thrust_effectiveness");
        assert!(e.message.contains("[0.2, 5]"), "{e}");
        let c = with(|t| {
            t.replace(
                "thruster_model = \"t200\"",
                "thruster_model = \"quadratic\"",
            )
            .replace("thrust_effectiveness = 1.0", "thrust_effectiveness = 2.0")
        })
        .unwrap();
        assert_eq!(c.physics.thrusters_model.model, ThrusterModel::SITL);
        assert_eq!(c.physics.thrusters_model.effectiveness, 2.0);
    }
}
