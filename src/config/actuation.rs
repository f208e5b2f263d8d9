//! Configuration for `actuation`: thruster geometry and channel map, allocation settings, and the T200
//! tables (`config/thrusters.toml` and `config/t200/*.csv`).
//!
//! Two layers: [`RawActuation`] mirrors the TOML (`deny_unknown_fields`), [`resolve`] checks every value
//! (exactly eight thrusters, channels 1..8 each once, finite positions within ±2 m, unit directions,
//! rank(B) = 6, weights and regularisation in range, every T200 table complete and finite) and returns
//! an [`ActuationConfig`] the rest of the program trusts. Errors name the file, the field and the range.
//!
//! The T200 tables are listed in `[t200] tables`, each `{ voltage_v, file }`. A `file` is read relative
//! to the TOML's directory when the TOML came from disk, as an embedded document when the TOML is the
//! embedded one, and always as an embedded document when written `builtin:NAME`. Without a `[t200]`
//! section the shipped tables (those listed in the embedded `thrusters.toml`) are used.

use super::{builtin, check_range, ConfigError, Document, Origin};
use crate::actuation::t200::{grid_pwm_us, GRID_LEN};
use crate::actuation::{
    geometry, Actuation, ActuationError, Allocator, BiasSettings, ConstrainedSettings, Matrix6x8,
    Strategy, T200Curves, T200Table, ThrustBias, Thruster, ThrusterGeometry, N_THRUSTERS,
};
use nalgebra::{Vector3, Vector6};
use std::path::Path;

/// Shipped `config/` documents of this area, embedded in the binary.
pub const BUILTIN: &[(&str, &str)] = &[
    (
        "thrusters.toml",
        include_str!("../../config/thrusters.toml"),
    ),
    (
        "t200/t200_10V.csv",
        include_str!("../../config/t200/t200_10V.csv"),
    ),
    (
        "t200/t200_12V.csv",
        include_str!("../../config/t200/t200_12V.csv"),
    ),
    (
        "t200/t200_14V.csv",
        include_str!("../../config/t200/t200_14V.csv"),
    ),
    (
        "t200/t200_16V.csv",
        include_str!("../../config/t200/t200_16V.csv"),
    ),
    (
        "t200/t200_18V.csv",
        include_str!("../../config/t200/t200_18V.csv"),
    ),
    (
        "t200/t200_20V.csv",
        include_str!("../../config/t200/t200_20V.csv"),
    ),
];

/// Name of the default document.
pub const DEFAULT_FILE: &str = "thrusters.toml";
/// Prefix of a table `file` that names an embedded document.
pub const BUILTIN_PREFIX: &str = "builtin:";
/// Column header every T200 table must have.
pub const T200_HEADER: &str = "pwm_us,thrust_n,current_a";

/// Allowed ranges (checked with [`check_range`]).
const POSITION_LIMIT_M: f64 = 2.0;
/// Thrust effectiveness: a thruster that gives a fifth of, or five times, its table's thrust is a
/// misconfiguration (wrong curve, wrong unit), not wear.
const EFFECTIVENESS_RANGE: (f64, f64) = (0.2, 5.0);
const WEIGHT_RANGE: (f64, f64) = (1e-12, 1e6);
const REGULARISATION_RANGE: (f64, f64) = (1e-12, 1e-3);
const ITERATION_RANGE: (i64, i64) = (1, 1000);
const VOLTAGE_RANGE_V: (f64, f64) = (1.0, 60.0);
const THRUST_LIMIT_N: f64 = 1000.0;
const CURRENT_RANGE_A: (f64, f64) = (0.0, 500.0);
/// Upper bound of both `[bias]` forces (N): a fifth of a T200's thrust.
const BIAS_LIMIT_N: f64 = 10.0;
/// `[bias]` when a thrusters file has none: off, so a hand-written file means what it says; the
/// shipped `thrusters.toml` sets it.
const DEFAULT_BIAS: BiasSettings = BiasSettings::OFF;

/// `thrusters.toml` as written.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawActuation {
    #[serde(default)]
    pub allocation: RawAllocation,
    pub thrusters: Vec<RawThruster>,
    pub t200: Option<RawT200>,
    #[serde(default)]
    pub bias: RawBias,
}

/// `[bias]`.
#[derive(Debug, Clone, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawBias {
    pub min_force_n: Option<f64>,
    pub max_preload_n: Option<f64>,
}

/// `[allocation]`.
#[derive(Debug, Clone, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawAllocation {
    pub strategy: Option<String>,
    pub wrench_weights: Option<Vec<f64>>,
    pub force_regularisation: Option<f64>,
    pub max_iterations: Option<i64>,
}

/// One `[[thrusters]]` entry.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawThruster {
    pub name: String,
    pub channel: i64,
    pub position_m: Vec<f64>,
    pub direction: Vec<f64>,
    /// Thrust effectiveness η (default 1): delivered over table thrust.
    pub effectiveness: Option<f64>,
}

/// `[t200]`.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawT200 {
    pub tables: Vec<RawT200Table>,
}

/// One entry of `[t200] tables`.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawT200Table {
    pub voltage_v: f64,
    pub file: String,
}

/// The validated actuation configuration.
#[derive(Debug, Clone)]
pub struct ActuationConfig {
    pub origin: Origin,
    /// Eight thrusters sorted by channel; rank(B) = 6.
    pub geometry: ThrusterGeometry,
    pub strategy: Strategy,
    pub constrained: ConstrainedSettings,
    pub bias: BiasSettings,
    pub curves: T200Curves,
}

impl ActuationConfig {
    /// The actuation stage this configuration describes.
    pub fn build(&self) -> Result<Actuation, ConfigError> {
        let allocator = Allocator::with_settings(&self.geometry, self.strategy, self.constrained)
            .map_err(|e| ConfigError::new(&self.origin, "-", e.to_string()))?;
        let vertical: [bool; N_THRUSTERS] =
            std::array::from_fn(|i| self.geometry.thrusters[i].direction.z.abs() > 0.5);
        let bias = ThrustBias::new(&allocator.b, &vertical, self.bias);
        Ok(Actuation {
            allocator,
            bias,
            curves: self.curves.clone(),
        })
    }

    /// B (6×8), columns in channel order.
    pub fn thruster_matrix(&self) -> Matrix6x8 {
        geometry::thruster_matrix(&self.geometry)
    }
}

/// Loads `path`, or the embedded `thrusters.toml` when `None`, and validates it.
pub fn load(path: Option<&Path>) -> Result<ActuationConfig, ConfigError> {
    resolve(&Document::load(path, DEFAULT_FILE)?)
}

/// Parses and validates an actuation document.
pub fn resolve(doc: &Document) -> Result<ActuationConfig, ConfigError> {
    let raw: RawActuation = doc.parse()?;
    let origin = &doc.origin;
    let (strategy, constrained) = resolve_allocation(origin, &raw.allocation)?;
    let geometry = resolve_geometry(origin, &raw.thrusters)?;
    let bias = resolve_bias(origin, &raw.bias)?;
    let curves = match &raw.t200 {
        Some(t200) => resolve_t200(doc, t200)?,
        None => shipped_t200()?,
    };
    Ok(ActuationConfig {
        origin: origin.clone(),
        geometry,
        strategy,
        constrained,
        bias,
        curves,
    })
}

/// `[bias]`: absent means the shipped defaults of [`DEFAULT_BIAS`]; 0 switches biasing off.
fn resolve_bias(origin: &Origin, raw: &RawBias) -> Result<BiasSettings, ConfigError> {
    let min_force_n = match raw.min_force_n {
        None => DEFAULT_BIAS.min_force_n,
        Some(f) => check_range(origin, "bias.min_force_n", f, 0.0, BIAS_LIMIT_N, "N")?,
    };
    let max_preload_n = match raw.max_preload_n {
        None => DEFAULT_BIAS.max_preload_n,
        Some(f) => check_range(origin, "bias.max_preload_n", f, 0.0, BIAS_LIMIT_N, "N")?,
    };
    Ok(BiasSettings {
        min_force_n,
        max_preload_n,
    })
}

fn resolve_allocation(
    origin: &Origin,
    raw: &RawAllocation,
) -> Result<(Strategy, ConstrainedSettings), ConfigError> {
    let defaults = ConstrainedSettings::default();
    let strategy = match &raw.strategy {
        None => Strategy::Constrained,
        Some(s) => Strategy::parse(s).ok_or_else(|| {
            ConfigError::new(
                origin,
                "allocation.strategy",
                format!("\"{s}\" is not one of \"constrained\", \"pseudo_inverse\""),
            )
        })?,
    };
    let wrench_weights = match &raw.wrench_weights {
        None => defaults.wrench_weights,
        Some(w) => {
            if w.len() != 6 {
                return Err(ConfigError::new(
                    origin,
                    "allocation.wrench_weights",
                    format!("{} values given, need 6: [X, Y, Z, K, M, N]", w.len()),
                ));
            }
            let mut q = Vector6::zeros();
            for (i, value) in w.iter().enumerate() {
                let field = format!("allocation.wrench_weights[{i}]");
                q[i] = check_range(origin, &field, *value, WEIGHT_RANGE.0, WEIGHT_RANGE.1, "")?;
            }
            q
        }
    };
    let force_regularisation = match raw.force_regularisation {
        None => defaults.force_regularisation,
        Some(l) => check_range(
            origin,
            "allocation.force_regularisation",
            l,
            REGULARISATION_RANGE.0,
            REGULARISATION_RANGE.1,
            "1/N²",
        )?,
    };
    let max_iterations = match raw.max_iterations {
        None => defaults.max_iterations,
        Some(n) if (ITERATION_RANGE.0..=ITERATION_RANGE.1).contains(&n) => n as usize,
        Some(n) => {
            return Err(ConfigError::new(
                origin,
                "allocation.max_iterations",
                format!(
                    "{n} is outside the allowed range [{}, {}]",
                    ITERATION_RANGE.0, ITERATION_RANGE.1
                ),
            ))
        }
    };
    Ok((
        strategy,
        ConstrainedSettings {
            wrench_weights,
            force_regularisation,
            max_iterations,
        },
    ))
}

fn resolve_geometry(origin: &Origin, raw: &[RawThruster]) -> Result<ThrusterGeometry, ConfigError> {
    if raw.len() != N_THRUSTERS {
        let used: Vec<i64> = raw.iter().map(|t| t.channel).collect();
        let missing: Vec<String> = (1..=N_THRUSTERS as i64)
            .filter(|c| !used.contains(c))
            .map(|c| c.to_string())
            .collect();
        let hint = if missing.is_empty() {
            String::new()
        } else {
            format!("; no thruster on channel {}", missing.join(", "))
        };
        return Err(ConfigError::new(
            origin,
            "thrusters",
            format!(
                "{} entries, need exactly {N_THRUSTERS} (one per ArduSub output channel 1..{N_THRUSTERS}){hint}",
                raw.len()
            ),
        ));
    }
    let mut thrusters = Vec::with_capacity(N_THRUSTERS);
    for (i, t) in raw.iter().enumerate() {
        thrusters.push(resolve_thruster(origin, i, t)?);
    }
    for (i, t) in thrusters.iter().enumerate() {
        if let Some(j) = thrusters[..i].iter().position(|u| u.channel == t.channel) {
            return Err(ConfigError::new(
                origin,
                format!("thrusters[{i}].channel"),
                format!(
                    "channel {} is already used by thrusters[{j}] ({}); each of 1..{N_THRUSTERS} must be used once",
                    t.channel, thrusters[j].name
                ),
            ));
        }
    }
    ThrusterGeometry::new(thrusters).map_err(|e| match e {
        ActuationError::RankDeficient { rank } => ConfigError::new(
            origin,
            "thrusters",
            format!(
                "the thruster matrix B has rank {rank}, need 6: this geometry cannot produce every \
                 wrench (check the positions and directions)"
            ),
        ),
        other => ConfigError::new(origin, "thrusters", other.to_string()),
    })
}

fn resolve_thruster(origin: &Origin, i: usize, raw: &RawThruster) -> Result<Thruster, ConfigError> {
    let field = |name: &str| format!("thrusters[{i}].{name}");
    if raw.name.trim().is_empty() {
        return Err(ConfigError::new(origin, field("name"), "must not be empty"));
    }
    if !(1..=N_THRUSTERS as i64).contains(&raw.channel) {
        return Err(ConfigError::new(
            origin,
            field("channel"),
            format!(
                "{} is outside the allowed range [1, {N_THRUSTERS}]",
                raw.channel
            ),
        ));
    }
    let position_m = vector3(
        origin,
        &field("position_m"),
        &raw.position_m,
        POSITION_LIMIT_M,
        "m",
    )?;
    let direction = vector3(origin, &field("direction"), &raw.direction, 1.0, "")?;
    let norm = direction.norm();
    if (norm - 1.0).abs() > geometry::UNIT_DIRECTION_TOLERANCE {
        return Err(ConfigError::new(
            origin,
            field("direction"),
            format!(
                "has length {norm}, must be a unit vector (length 1 ± {})",
                geometry::UNIT_DIRECTION_TOLERANCE
            ),
        ));
    }
    let (eff_lo, eff_hi) = EFFECTIVENESS_RANGE;
    let effectiveness = check_range(
        origin,
        &field("effectiveness"),
        raw.effectiveness.unwrap_or(1.0),
        eff_lo,
        eff_hi,
        "",
    )?;
    Ok(Thruster {
        name: raw.name.clone(),
        position_m,
        direction: direction / norm,
        channel: raw.channel as u8,
        effectiveness,
    })
}

/// Three finite components, each within ±`limit`.
fn vector3(
    origin: &Origin,
    field: &str,
    values: &[f64],
    limit: f64,
    unit: &str,
) -> Result<Vector3<f64>, ConfigError> {
    if values.len() != 3 {
        return Err(ConfigError::new(
            origin,
            field,
            format!("{} values given, need 3 [x, y, z]", values.len()),
        ));
    }
    let mut v = Vector3::zeros();
    for (k, value) in values.iter().enumerate() {
        v[k] = check_range(
            origin,
            &format!("{field}[{k}]"),
            *value,
            -limit,
            limit,
            unit,
        )?;
    }
    Ok(v)
}

/// The tables listed in the embedded `thrusters.toml`.
fn shipped_t200() -> Result<T200Curves, ConfigError> {
    let doc = Document::load(None, DEFAULT_FILE)?;
    let raw: RawActuation = doc.parse()?;
    let t200 = raw.t200.ok_or_else(|| {
        ConfigError::new(
            &doc.origin,
            "t200",
            "the embedded thrusters.toml has no [t200] section",
        )
    })?;
    resolve_t200(&doc, &t200)
}

fn resolve_t200(doc: &Document, raw: &RawT200) -> Result<T200Curves, ConfigError> {
    let origin = &doc.origin;
    if raw.tables.is_empty() {
        return Err(ConfigError::new(
            origin,
            "t200.tables",
            "empty: list at least one table",
        ));
    }
    let mut tables = Vec::with_capacity(raw.tables.len());
    for (i, entry) in raw.tables.iter().enumerate() {
        let voltage_v = check_range(
            origin,
            &format!("t200.tables[{i}].voltage_v"),
            entry.voltage_v,
            VOLTAGE_RANGE_V.0,
            VOLTAGE_RANGE_V.1,
            "V",
        )?;
        let table_doc = table_document(doc, &format!("t200.tables[{i}].file"), &entry.file)?;
        tables.push(parse_t200_table(&table_doc, voltage_v)?);
    }
    T200Curves::from_tables(tables)
        .map_err(|e| ConfigError::new(origin, "t200.tables", e.to_string()))
}

/// Finds a table's document: `builtin:NAME`, or relative to where the TOML came from.
fn table_document(doc: &Document, field: &str, file: &str) -> Result<Document, ConfigError> {
    let embedded = |name: &str| {
        builtin::files()
            .find(|(n, _)| *n == name)
            .map(|(n, text)| Document {
                origin: Origin::Builtin(n),
                text: text.to_owned(),
            })
            .ok_or_else(|| {
                ConfigError::new(
                    &doc.origin,
                    field,
                    format!(
                        "no embedded document \"{name}\" (embedded tables: t200/t200_<V>V.csv)"
                    ),
                )
            })
    };
    if let Some(name) = file.strip_prefix(BUILTIN_PREFIX) {
        return embedded(name);
    }
    match &doc.origin {
        Origin::Builtin(_) => embedded(file),
        Origin::File(path) => {
            let dir = path.parent().unwrap_or_else(|| Path::new("."));
            Document::read(&dir.join(file))
        }
    }
}

/// Parses one T200 table: `#` comment lines, the header [`T200_HEADER`], then 201 rows at 1100..1900 µs
/// in 4 µs steps.
pub fn parse_t200_table(doc: &Document, voltage_v: f64) -> Result<T200Table, ConfigError> {
    let origin = &doc.origin;
    let mut lines = doc
        .text
        .lines()
        .enumerate()
        .map(|(n, l)| (n + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
    match lines.next() {
        Some((_, header)) if header == T200_HEADER => {}
        Some((n, header)) => {
            return Err(ConfigError::new(
                origin,
                format!("line {n}"),
                format!("header is \"{header}\", must be \"{T200_HEADER}\""),
            ))
        }
        None => return Err(ConfigError::new(origin, "-", "empty table")),
    }
    let mut table = T200Table {
        voltage_v,
        thrust_n: [0.0; GRID_LEN],
        current_a: [0.0; GRID_LEN],
    };
    let mut rows = 0;
    for (n, line) in lines {
        if rows == GRID_LEN {
            return Err(ConfigError::new(
                origin,
                format!("line {n}"),
                format!("more than {GRID_LEN} rows (1100..1900 µs in 4 µs steps)"),
            ));
        }
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        if cells.len() != 3 {
            return Err(ConfigError::new(
                origin,
                format!("line {n}"),
                format!("{} columns, need 3 ({T200_HEADER})", cells.len()),
            ));
        }
        let number = |col: usize, name: &str| -> Result<f64, ConfigError> {
            cells[col].parse::<f64>().map_err(|_| {
                ConfigError::new(
                    origin,
                    format!("line {n}: {name}"),
                    format!("\"{}\" is not a number", cells[col]),
                )
            })
        };
        let pwm = number(0, "pwm_us")?;
        let expected = grid_pwm_us(rows);
        if pwm != expected {
            return Err(ConfigError::new(
                origin,
                format!("line {n}: pwm_us"),
                format!(
                    "{pwm} where {expected} was expected (1100..1900 µs in 4 µs steps, ascending)"
                ),
            ));
        }
        let field = |name: &str| format!("line {n}: {name}");
        table.thrust_n[rows] = check_range(
            origin,
            &field("thrust_n"),
            number(1, "thrust_n")?,
            -THRUST_LIMIT_N,
            THRUST_LIMIT_N,
            "N",
        )?;
        table.current_a[rows] = check_range(
            origin,
            &field("current_a"),
            number(2, "current_a")?,
            CURRENT_RANGE_A.0,
            CURRENT_RANGE_A.1,
            "A",
        )?;
        rows += 1;
    }
    if rows != GRID_LEN {
        return Err(ConfigError::new(
            origin,
            "-",
            format!("{rows} rows, need {GRID_LEN} (1100..1900 µs in 4 µs steps)"),
        ));
    }
    Ok(table)
}
