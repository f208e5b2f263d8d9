//! Configuration for `bench`: the benchmark's plant, sensor noise, metric thresholds and scenarios
//! (`bench.toml`). Raw serde structs mirror the file; [`load`] validates and returns [`BenchConfig`].

use std::path::Path;

use serde::Deserialize;

use super::sim::{PlantThrusters, RawThrusterModel};
use super::{check_range, ConfigError, Document, Origin};
use crate::control::Setpoint;

/// Shipped `config/` documents of this area, embedded in the binary.
pub const BUILTIN: &[(&str, &str)] = &[("bench.toml", include_str!("../../config/bench.toml"))];

/// The longest command delay a plant may have (s).
pub const COMMAND_DELAY_MAX_S: f64 = 0.5;

/// The plant side of the benchmark.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantSettings {
    pub rate_hz: f64,
    pub control_rate_hz: f64,
    pub thruster_time_constant_s: f64,
    /// Transport delay from the controller's command to the thrusters (s): ArduSub's output path,
    /// a serial link, an ESC's own frame. Applied at the plant's substep resolution.
    pub command_delay_s: f64,
    pub battery_voltage_v: f64,
    /// The plant's thruster curve and effectiveness (the controller keeps inverting the T200 tables).
    pub thrusters: PlantThrusters,
    /// What the controller sees.
    pub sensors: SensorMode,
}

/// Where the controller's state comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SensorMode {
    /// The true state plus `[noise]` white noise at each control instant.
    WhiteNoise,
    /// rovctl's estimator fed with ArduSub's messages at the daemon's rates (`bench::ardusub_sensors`).
    Ardusub,
}

impl SensorMode {
    pub fn name(&self) -> &'static str {
        match self {
            SensorMode::WhiteNoise => "white_noise",
            SensorMode::Ardusub => "ardusub",
        }
    }
}

/// One named plant of the robustness grid: overrides of `[plant]` and of the plant's vehicle.
#[derive(Debug, Clone, PartialEq)]
pub struct GridPoint {
    pub name: String,
    /// Plant vehicle file (`builtin:NAME` for an embedded one); `None`: the bench's plant vehicle.
    pub vehicle: Option<String>,
    /// Multiplies the plant's mass, inertia and added mass (W and B unchanged).
    pub mass_scale: f64,
    /// false: the plant has no added mass.
    pub added_mass: bool,
    /// true (`thruster_matrix = "sitl"`): the plant's B is ArduSub SITL's (unit force factors, 0.25 m
    /// moment arms); false (`"design"`): the controller's.
    pub sitl_thruster_matrix: bool,
    pub plant: PlantSettings,
}

/// The robustness grid: its points in file order and named subsets.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Grid {
    pub points: Vec<GridPoint>,
    /// Named subsets (e.g. `ci`), each a list of point names.
    pub sets: Vec<(String, Vec<String>)>,
}

/// The targets, worst case over the grid (`[targets]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Targets {
    pub station_pwm_variation_us_s: f64,
    pub station_reversals_per_s: f64,
    pub step_pwm_variation_us_s: f64,
    pub station_rms_pos_m: f64,
    pub station_rms_yaw_deg: f64,
    pub step_settle_2pct_s: f64,
    pub step_overshoot_pct: f64,
    /// The MPC's IAE at most (1 − this) × the PID's (coupled step, survey).
    pub mpc_iae_reduction: f64,
    /// The MPC's energy at most this × the PID's (coupled step, survey).
    pub mpc_energy_ratio: f64,
}

/// 1σ sensor noise on the state the controller sees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseSettings {
    pub position_m: f64,
    pub depth_m: f64,
    pub roll_pitch_rad: f64,
    pub yaw_rad: f64,
    pub velocity_m_s: f64,
    pub rate_rad_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MetricSettings {
    pub settle_position_m: f64,
    pub settle_yaw_rad: f64,
    pub saturation_margin_n: f64,
    pub limit_cycle: crate::bench::metrics::LimitCycleInputs,
}

/// A constant current: speed and the direction it flows toward (rad from north, clockwise).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Current {
    pub speed_m_s: f64,
    pub toward_rad: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StationKeeping {
    pub duration_s: f64,
    pub start: Setpoint,
    pub current: Current,
    /// The hold goes on this much longer (s) for the limit-cycle detector alone; every other figure
    /// is over `duration_s`.
    pub limit_cycle_hold_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    pub duration_s: f64,
    pub start: Setpoint,
    pub goal: Setpoint,
    pub current: Current,
    /// Multiplies every speed and acceleration limit of the reference (1 = as configured).
    pub reference_scale: f64,
    /// The goal is held this much longer (s) for the limit-cycle detector alone; every other figure
    /// is over `duration_s`.
    pub limit_cycle_hold_s: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Survey {
    pub duration_s: f64,
    pub start: Setpoint,
    pub legs: usize,
    pub leg_length_m: f64,
    pub leg_spacing_m: f64,
    pub depths_m: Vec<f64>,
    pub speed_m_s: f64,
    pub current: Current,
}

/// The validated contents of `bench.toml`.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchConfig {
    pub plant: PlantSettings,
    pub noise: NoiseSettings,
    pub metrics: MetricSettings,
    pub station_keeping: StationKeeping,
    pub coupled_step: Step,
    pub survey: Survey,
    pub saturation: Step,
    pub grid: Grid,
    pub targets: Targets,
    pub margins: Margins,
}

/// The ladders of `rovctl bench --margins` (`[margins]`): how far from the design model the plant is
/// walked, rung by rung, until station keeping limit-cycles.
#[derive(Debug, Clone, PartialEq)]
pub struct Margins {
    /// Plant thrust effectiveness above 1, ascending.
    pub gain_up: Vec<f64>,
    /// Plant thrust effectiveness below 1, descending.
    pub gain_down: Vec<f64>,
    /// Command transport delays (s), ascending.
    pub delay_s: Vec<f64>,
    /// A rung whose station keeping varies the PWMs more than this (µs/s per thruster) fails.
    pub max_pwm_variation_us_s: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBench {
    plant: RawPlant,
    noise: RawNoise,
    metrics: RawMetrics,
    station_keeping: RawStation,
    coupled_step: RawStep,
    survey: RawSurvey,
    saturation: RawStep,
    #[serde(default)]
    grid: RawGrid,
    targets: RawTargets,
    margins: RawMargins,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMargins {
    gain_up: Vec<f64>,
    gain_down: Vec<f64>,
    delay_s: Vec<f64>,
    max_pwm_variation_us_s: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPlant {
    rate_hz: f64,
    control_rate_hz: f64,
    thruster_time_constant_s: f64,
    #[serde(default)]
    command_delay_s: f64,
    battery_voltage_v: f64,
    #[serde(default)]
    sensors: Option<String>,
    #[serde(default)]
    thruster_model: Option<String>,
    #[serde(default)]
    thrust_effectiveness: Option<f64>,
    #[serde(default)]
    quadratic_max_thrust_n: Option<f64>,
    #[serde(default)]
    quadratic_full_scale_us: Option<f64>,
    #[serde(default)]
    quadratic_dead_zone_us: Option<f64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawGrid {
    #[serde(default)]
    points: Vec<RawGridPoint>,
    #[serde(default)]
    sets: std::collections::BTreeMap<String, Vec<String>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawGridPoint {
    name: String,
    vehicle: Option<String>,
    mass_scale: Option<f64>,
    added_mass: Option<bool>,
    thruster_matrix: Option<String>,
    thruster_time_constant_s: Option<f64>,
    command_delay_s: Option<f64>,
    battery_voltage_v: Option<f64>,
    sensors: Option<String>,
    thruster_model: Option<String>,
    thrust_effectiveness: Option<f64>,
    quadratic_max_thrust_n: Option<f64>,
    quadratic_full_scale_us: Option<f64>,
    quadratic_dead_zone_us: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTargets {
    station_pwm_variation_us_s: f64,
    station_reversals_per_s: f64,
    step_pwm_variation_us_s: f64,
    station_rms_pos_m: f64,
    station_rms_yaw_deg: f64,
    step_settle_2pct_s: f64,
    step_overshoot_pct: f64,
    mpc_iae_reduction: f64,
    mpc_energy_ratio: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawNoise {
    position_m: f64,
    depth_m: f64,
    roll_pitch_rad: f64,
    yaw_rad: f64,
    velocity_m_s: f64,
    rate_rad_s: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMetrics {
    settle_position_m: f64,
    settle_yaw_deg: f64,
    saturation_margin_n: f64,
    limit_cycle_min_correlation: f64,
    limit_cycle_lag_s: [f64; 2],
    limit_cycle_floor_position_m: f64,
    limit_cycle_floor_yaw_deg: f64,
    limit_cycle_floor_force_n: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawStation {
    duration_s: f64,
    start: [f64; 4],
    current_m_s: f64,
    current_toward_deg: f64,
    #[serde(default)]
    limit_cycle_hold_s: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawStep {
    duration_s: f64,
    start: [f64; 4],
    goal: [f64; 4],
    current_m_s: f64,
    current_toward_deg: f64,
    #[serde(default = "one")]
    reference_scale: f64,
    #[serde(default)]
    limit_cycle_hold_s: f64,
}

fn one() -> f64 {
    1.0
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSurvey {
    duration_s: f64,
    start: [f64; 4],
    legs: i64,
    leg_length_m: f64,
    leg_spacing_m: f64,
    depths_m: Vec<f64>,
    speed_m_s: f64,
    current_m_s: f64,
    current_toward_deg: f64,
}

/// Loads `path`, or the embedded `bench.toml` when `None`, and validates it.
pub fn load(path: Option<&Path>) -> Result<BenchConfig, ConfigError> {
    let doc = Document::load(path, "bench.toml")?;
    let raw: RawBench = doc.parse()?;
    resolve(&doc.origin, &raw)
}

fn resolve(o: &Origin, raw: &RawBench) -> Result<BenchConfig, ConfigError> {
    let p = &raw.plant;
    let plant = PlantSettings {
        rate_hz: check_range(o, "plant.rate_hz", p.rate_hz, 200.0, 10_000.0, "Hz")?,
        control_rate_hz: check_range(
            o,
            "plant.control_rate_hz",
            p.control_rate_hz,
            1.0,
            200.0,
            "Hz",
        )?,
        thruster_time_constant_s: check_range(
            o,
            "plant.thruster_time_constant_s",
            p.thruster_time_constant_s,
            0.0,
            2.0,
            "s",
        )?,
        command_delay_s: check_range(
            o,
            "plant.command_delay_s",
            p.command_delay_s,
            0.0,
            COMMAND_DELAY_MAX_S,
            "s",
        )?,
        battery_voltage_v: check_range(
            o,
            "plant.battery_voltage_v",
            p.battery_voltage_v,
            10.0,
            20.0,
            "V",
        )?,
        thrusters: RawThrusterModel {
            thruster_model: p.thruster_model.clone(),
            thrust_effectiveness: p.thrust_effectiveness,
            quadratic_max_thrust_n: p.quadratic_max_thrust_n,
            quadratic_full_scale_us: p.quadratic_full_scale_us,
            quadratic_dead_zone_us: p.quadratic_dead_zone_us,
        }
        .resolve(o, "plant", PlantThrusters::default())?,
        sensors: sensor_mode(
            o,
            "plant.sensors",
            p.sensors.as_deref(),
            SensorMode::WhiteNoise,
        )?,
    };
    let ratio = plant.rate_hz / plant.control_rate_hz;
    if (ratio - ratio.round()).abs() > 1e-9 {
        return Err(ConfigError::new(
            o,
            "plant.rate_hz",
            format!(
                "{} Hz is not a whole multiple of control_rate_hz = {} Hz",
                plant.rate_hz, plant.control_rate_hz
            ),
        ));
    }
    let n = &raw.noise;
    let noise = NoiseSettings {
        position_m: check_range(o, "noise.position_m", n.position_m, 0.0, 5.0, "m")?,
        depth_m: check_range(o, "noise.depth_m", n.depth_m, 0.0, 5.0, "m")?,
        roll_pitch_rad: check_range(o, "noise.roll_pitch_rad", n.roll_pitch_rad, 0.0, 0.5, "rad")?,
        yaw_rad: check_range(o, "noise.yaw_rad", n.yaw_rad, 0.0, 0.5, "rad")?,
        velocity_m_s: check_range(o, "noise.velocity_m_s", n.velocity_m_s, 0.0, 1.0, "m/s")?,
        rate_rad_s: check_range(o, "noise.rate_rad_s", n.rate_rad_s, 0.0, 1.0, "rad/s")?,
    };
    let m = &raw.metrics;
    let metrics = MetricSettings {
        settle_position_m: check_range(
            o,
            "metrics.settle_position_m",
            m.settle_position_m,
            1e-3,
            10.0,
            "m",
        )?,
        settle_yaw_rad: check_range(
            o,
            "metrics.settle_yaw_deg",
            m.settle_yaw_deg,
            0.01,
            90.0,
            "deg",
        )?
        .to_radians(),
        saturation_margin_n: check_range(
            o,
            "metrics.saturation_margin_n",
            m.saturation_margin_n,
            0.0,
            10.0,
            "N",
        )?,
        limit_cycle: limit_cycle(o, m)?,
    };
    let s = &raw.station_keeping;
    let station_keeping = StationKeeping {
        duration_s: duration(o, "station_keeping", s.duration_s)?,
        start: pose(o, "station_keeping.start", &s.start)?,
        current: current(o, "station_keeping", s.current_m_s, s.current_toward_deg)?,
        limit_cycle_hold_s: check_range(
            o,
            "station_keeping.limit_cycle_hold_s",
            s.limit_cycle_hold_s,
            0.0,
            3600.0,
            "s",
        )?,
    };
    let v = &raw.survey;
    if !(1..=50).contains(&v.legs) {
        return Err(ConfigError::new(
            o,
            "survey.legs",
            format!("{} is outside the allowed range [1, 50]", v.legs),
        ));
    }
    if v.depths_m.is_empty() {
        return Err(ConfigError::new(
            o,
            "survey.depths_m",
            "needs at least one depth",
        ));
    }
    let mut depths_m = Vec::with_capacity(v.depths_m.len());
    for (i, d) in v.depths_m.iter().enumerate() {
        depths_m.push(check_range(
            o,
            &format!("survey.depths_m[{i}]"),
            *d,
            0.0,
            300.0,
            "m",
        )?);
    }
    let survey = Survey {
        duration_s: duration(o, "survey", v.duration_s)?,
        start: pose(o, "survey.start", &v.start)?,
        legs: v.legs as usize,
        leg_length_m: check_range(o, "survey.leg_length_m", v.leg_length_m, 0.1, 1000.0, "m")?,
        leg_spacing_m: check_range(o, "survey.leg_spacing_m", v.leg_spacing_m, 0.0, 100.0, "m")?,
        depths_m,
        speed_m_s: check_range(o, "survey.speed_m_s", v.speed_m_s, 0.01, 3.0, "m/s")?,
        current: current(o, "survey", v.current_m_s, v.current_toward_deg)?,
    };
    Ok(BenchConfig {
        plant,
        noise,
        metrics,
        station_keeping,
        coupled_step: step(o, "coupled_step", &raw.coupled_step)?,
        survey,
        saturation: step(o, "saturation", &raw.saturation)?,
        grid: grid(o, &raw.grid, &plant)?,
        targets: targets(o, &raw.targets)?,
        margins: margins(o, &raw.margins)?,
    })
}

/// Each ladder non-empty, monotonic away from the design model, within what the plant takes
/// (`thrust_effectiveness` 0.2..5, `command_delay_s` 0..0.5).
fn margins(o: &Origin, m: &RawMargins) -> Result<Margins, ConfigError> {
    let ladder = |key: &str, v: &[f64], lo: f64, hi: f64, up: bool, unit: &str| {
        let field = format!("margins.{key}");
        if v.is_empty() || v.len() > 32 {
            return Err(ConfigError::new(o, &field, "1 to 32 rungs"));
        }
        for (i, &x) in v.iter().enumerate() {
            check_range(o, &field, x, lo, hi, unit)?;
            if i > 0 && (x > v[i - 1]) != up {
                let order = if up { "ascending" } else { "descending" };
                return Err(ConfigError::new(
                    o,
                    &field,
                    format!("rungs must be strictly {order}"),
                ));
            }
            if i > 0 && x == v[i - 1] {
                return Err(ConfigError::new(o, &field, "rungs must be distinct"));
            }
        }
        Ok(v.to_vec())
    };
    Ok(Margins {
        gain_up: ladder("gain_up", &m.gain_up, 1.0 + 1e-9, 5.0, true, "")?,
        gain_down: ladder("gain_down", &m.gain_down, 0.2, 1.0 - 1e-9, false, "")?,
        delay_s: ladder("delay_s", &m.delay_s, 1e-3, 0.5, true, "s")?,
        max_pwm_variation_us_s: check_range(
            o,
            "margins.max_pwm_variation_us_s",
            m.max_pwm_variation_us_s,
            1.0,
            1e5,
            "us/s",
        )?,
    })
}

fn sensor_mode(
    o: &Origin,
    field: &str,
    v: Option<&str>,
    base: SensorMode,
) -> Result<SensorMode, ConfigError> {
    match v {
        None => Ok(base),
        Some("white_noise") => Ok(SensorMode::WhiteNoise),
        Some("ardusub") => Ok(SensorMode::Ardusub),
        Some(other) => Err(ConfigError::new(
            o,
            field,
            format!("\"{other}\" is not one of \"white_noise\", \"ardusub\""),
        )),
    }
}

fn limit_cycle(
    o: &Origin,
    m: &RawMetrics,
) -> Result<crate::bench::metrics::LimitCycleInputs, ConfigError> {
    let lag = m.limit_cycle_lag_s;
    let lo = check_range(o, "metrics.limit_cycle_lag_s[0]", lag[0], 0.05, 60.0, "s")?;
    let hi = check_range(o, "metrics.limit_cycle_lag_s[1]", lag[1], lo, 120.0, "s")?;
    Ok(crate::bench::metrics::LimitCycleInputs {
        settings: crate::bench::limit_cycle::LimitCycleSettings {
            min_correlation: check_range(
                o,
                "metrics.limit_cycle_min_correlation",
                m.limit_cycle_min_correlation,
                0.05,
                0.99,
                "",
            )?,
            min_lag_s: lo,
            max_lag_s: hi,
        },
        floor_position_m: check_range(
            o,
            "metrics.limit_cycle_floor_position_m",
            m.limit_cycle_floor_position_m,
            0.0,
            1.0,
            "m",
        )?,
        floor_yaw_rad: check_range(
            o,
            "metrics.limit_cycle_floor_yaw_deg",
            m.limit_cycle_floor_yaw_deg,
            0.0,
            30.0,
            "deg",
        )?
        .to_radians(),
        floor_force_n: check_range(
            o,
            "metrics.limit_cycle_floor_force_n",
            m.limit_cycle_floor_force_n,
            0.0,
            50.0,
            "N",
        )?,
    })
}

fn grid(o: &Origin, g: &RawGrid, base: &PlantSettings) -> Result<Grid, ConfigError> {
    let mut points: Vec<GridPoint> = Vec::with_capacity(g.points.len());
    for (i, p) in g.points.iter().enumerate() {
        let at = format!("grid.points[{i}]");
        if p.name.is_empty()
            || points.iter().any(|q| q.name == p.name)
            || g.sets.contains_key(&p.name)
        {
            return Err(ConfigError::new(
                o,
                format!("{at}.name"),
                format!(
                    "\"{}\" is empty or not unique (among points and sets)",
                    p.name
                ),
            ));
        }
        points.push(grid_point(o, &at, p, base)?);
    }
    let mut sets = Vec::with_capacity(g.sets.len());
    for (name, members) in &g.sets {
        if let Some(m) = members
            .iter()
            .find(|m| !points.iter().any(|p| &p.name == *m))
        {
            return Err(ConfigError::new(
                o,
                format!("grid.sets.{name}"),
                format!("\"{m}\" is not a grid point"),
            ));
        }
        sets.push((name.clone(), members.clone()));
    }
    Ok(Grid { points, sets })
}

fn grid_point(
    o: &Origin,
    at: &str,
    p: &RawGridPoint,
    base: &PlantSettings,
) -> Result<GridPoint, ConfigError> {
    let f = |k: &str| format!("{at}.{k}");
    let mut plant = *base;
    if let Some(t) = p.thruster_time_constant_s {
        plant.thruster_time_constant_s =
            check_range(o, &f("thruster_time_constant_s"), t, 0.0, 2.0, "s")?;
    }
    if let Some(d) = p.command_delay_s {
        plant.command_delay_s =
            check_range(o, &f("command_delay_s"), d, 0.0, COMMAND_DELAY_MAX_S, "s")?;
    }
    if let Some(v) = p.battery_voltage_v {
        plant.battery_voltage_v = check_range(o, &f("battery_voltage_v"), v, 10.0, 20.0, "V")?;
    }
    plant.sensors = sensor_mode(o, &f("sensors"), p.sensors.as_deref(), base.sensors)?;
    plant.thrusters = RawThrusterModel {
        thruster_model: p.thruster_model.clone(),
        thrust_effectiveness: p.thrust_effectiveness,
        quadratic_max_thrust_n: p.quadratic_max_thrust_n,
        quadratic_full_scale_us: p.quadratic_full_scale_us,
        quadratic_dead_zone_us: p.quadratic_dead_zone_us,
    }
    .resolve(o, at, base.thrusters)?;
    Ok(GridPoint {
        name: p.name.clone(),
        vehicle: p.vehicle.clone(),
        mass_scale: match p.mass_scale {
            Some(k) => check_range(o, &f("mass_scale"), k, 0.1, 10.0, "")?,
            None => 1.0,
        },
        added_mass: p.added_mass.unwrap_or(true),
        sitl_thruster_matrix: match p.thruster_matrix.as_deref() {
            None | Some("design") => false,
            Some("sitl") => true,
            Some(other) => {
                return Err(ConfigError::new(
                    o,
                    f("thruster_matrix"),
                    format!("\"{other}\" is not one of \"design\", \"sitl\""),
                ))
            }
        },
        plant,
    })
}

fn targets(o: &Origin, t: &RawTargets) -> Result<Targets, ConfigError> {
    let c = |k: &str, v: f64, lo: f64, hi: f64, unit: &str| {
        check_range(o, &format!("targets.{k}"), v, lo, hi, unit)
    };
    Ok(Targets {
        station_pwm_variation_us_s: c(
            "station_pwm_variation_us_s",
            t.station_pwm_variation_us_s,
            0.0,
            1e5,
            "us/s",
        )?,
        station_reversals_per_s: c(
            "station_reversals_per_s",
            t.station_reversals_per_s,
            0.0,
            100.0,
            "1/s",
        )?,
        step_pwm_variation_us_s: c(
            "step_pwm_variation_us_s",
            t.step_pwm_variation_us_s,
            0.0,
            1e5,
            "us/s",
        )?,
        station_rms_pos_m: c("station_rms_pos_m", t.station_rms_pos_m, 0.0, 10.0, "m")?,
        station_rms_yaw_deg: c(
            "station_rms_yaw_deg",
            t.station_rms_yaw_deg,
            0.0,
            90.0,
            "deg",
        )?,
        step_settle_2pct_s: c("step_settle_2pct_s", t.step_settle_2pct_s, 0.0, 3600.0, "s")?,
        step_overshoot_pct: c("step_overshoot_pct", t.step_overshoot_pct, 0.0, 1000.0, "%")?,
        mpc_iae_reduction: c("mpc_iae_reduction", t.mpc_iae_reduction, 0.0, 0.99, "")?,
        mpc_energy_ratio: c("mpc_energy_ratio", t.mpc_energy_ratio, 0.1, 10.0, "")?,
    })
}

fn step(o: &Origin, name: &str, s: &RawStep) -> Result<Step, ConfigError> {
    Ok(Step {
        duration_s: duration(o, name, s.duration_s)?,
        start: pose(o, &format!("{name}.start"), &s.start)?,
        goal: pose(o, &format!("{name}.goal"), &s.goal)?,
        current: current(o, name, s.current_m_s, s.current_toward_deg)?,
        limit_cycle_hold_s: check_range(
            o,
            &format!("{name}.limit_cycle_hold_s"),
            s.limit_cycle_hold_s,
            0.0,
            3600.0,
            "s",
        )?,
        reference_scale: check_range(
            o,
            &format!("{name}.reference_scale"),
            s.reference_scale,
            0.1,
            20.0,
            "",
        )?,
    })
}

fn duration(o: &Origin, name: &str, v: f64) -> Result<f64, ConfigError> {
    check_range(o, &format!("{name}.duration_s"), v, 1.0, 3600.0, "s")
}

/// Validates a current; the speed range matches the `--current` flag's.
pub fn current(
    o: &Origin,
    name: &str,
    speed: f64,
    toward_deg: f64,
) -> Result<Current, ConfigError> {
    Ok(Current {
        speed_m_s: check_range(o, &format!("{name}.current_m_s"), speed, 0.0, 3.0, "m/s")?,
        toward_rad: check_range(
            o,
            &format!("{name}.current_toward_deg"),
            toward_deg,
            -360.0,
            360.0,
            "deg",
        )?
        .to_radians(),
    })
}

fn pose(o: &Origin, field: &str, v: &[f64; 4]) -> Result<Setpoint, ConfigError> {
    let c = |i: usize, lo: f64, hi: f64, unit: &str| {
        check_range(o, &format!("{field}[{i}]"), v[i], lo, hi, unit)
    };
    Ok(Setpoint {
        x_m: c(0, -1e4, 1e4, "m")?,
        y_m: c(1, -1e4, 1e4, "m")?,
        z_m: c(2, 0.0, 300.0, "m")?,
        yaw_rad: c(3, -360.0, 360.0, "deg")?.to_radians(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_loads() {
        let c = load(None).unwrap();
        assert_eq!(c.plant.rate_hz / c.plant.control_rate_hz, 10.0);
        assert!((c.coupled_step.goal.yaw_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }

    #[test]
    fn plant_rate_must_be_a_multiple() {
        let text = BUILTIN[0].1.replace("rate_hz = 200", "rate_hz = 210");
        let doc = Document {
            origin: Origin::Builtin("bench.toml"),
            text,
        };
        let err = resolve(&doc.origin, &doc.parse().unwrap()).unwrap_err();
        assert_eq!(err.field, "plant.rate_hz");
    }

    fn resolve_edited(from: &str, to: &str) -> Result<BenchConfig, ConfigError> {
        assert!(BUILTIN[0].1.contains(from), "{from}");
        let doc = Document {
            origin: Origin::Builtin("bench.toml"),
            text: BUILTIN[0].1.replace(from, to),
        };
        resolve(&doc.origin, &doc.parse().unwrap())
    }

    #[test]
    fn margin_ladders_walk_away_from_the_model_within_the_plant_range() {
        let gain_up = "gain_up = [1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0]";
        for (to, field) in [
            ("gain_up = [2.0, 1.5]", "margins.gain_up"),
            ("gain_up = [1.5, 6.0]", "margins.gain_up"),
            ("gain_up = [0.9]", "margins.gain_up"),
            ("gain_up = []", "margins.gain_up"),
        ] {
            let err = resolve_edited(gain_up, to).unwrap_err();
            assert_eq!(err.field, field, "{to}: {err}");
        }
        let down = "gain_down = [0.75, 0.5, 0.35, 0.25, 0.2]";
        let err = resolve_edited(down, "gain_down = [0.5, 0.5]").unwrap_err();
        assert_eq!(err.field, "margins.gain_down");
        let delay = "delay_s = [0.025, 0.05, 0.075, 0.1, 0.15, 0.2]";
        let err = resolve_edited(delay, "delay_s = [0.1, 0.6]").unwrap_err();
        assert_eq!(err.field, "margins.delay_s");
        assert!(err.message.contains("0.5"), "{err}");
        let m = load(None).unwrap().margins;
        assert_eq!(
            (m.gain_up.len(), m.gain_down.len(), m.delay_s.len()),
            (8, 5, 6)
        );
    }
}
