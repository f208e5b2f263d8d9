//! Configuration for `identify`: the fit's filter, lag, thresholds and hold-out split, and the excitation
//! plan (`identify.toml`). Raw serde structs mirror the file; [`load`] validates and returns
//! [`IdentifyConfig`], each error naming the field and its allowed range.

use std::path::Path;

use serde::Deserialize;

use super::{check_range, ConfigError, Document, Origin};
use crate::identify::Dof;

/// Shipped `config/` documents of this area, embedded in the binary.
pub const BUILTIN: &[(&str, &str)] =
    &[("identify.toml", include_str!("../../config/identify.toml"))];

/// How the fit treats the recordings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitSettings {
    pub filter_cutoff_hz: f64,
    pub thruster_time_constant_s: f64,
    pub edge_s: f64,
    pub max_gap_s: f64,
    /// Samples shallower than this are left out (m): at the surface the hull breaches, so the buoyancy
    /// is not B and the water pushes back.
    pub min_depth_m: f64,
    pub max_relative_half_width: f64,
    pub min_excitation_fraction: f64,
    pub holdout_block_s: f64,
    pub holdout_every: usize,
}

/// The excitation plan: one chirp per DOF, in order.
#[derive(Debug, Clone, PartialEq)]
pub struct ExciteSettings {
    pub dofs: Vec<Dof>,
    pub chirp_s: f64,
    pub settle_s: f64,
    pub f0_hz: f64,
    pub f1_hz: f64,
    /// Velocity amplitude per DOF (m/s, rad/s), surge..yaw.
    pub velocity: [f64; 6],
    /// Largest position amplitude per DOF (m, rad).
    pub max_amplitude: [f64; 6],
    pub setpoint_hz: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct IdentifyConfig {
    pub fit: FitSettings,
    pub excite: ExciteSettings,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawIdentify {
    fit: RawFit,
    excite: RawExcite,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFit {
    filter_cutoff_hz: f64,
    thruster_time_constant_s: f64,
    edge_s: f64,
    max_gap_s: f64,
    min_depth_m: f64,
    max_relative_half_width: f64,
    min_excitation_fraction: f64,
    holdout_block_s: f64,
    holdout_every: i64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawExcite {
    dofs: Vec<String>,
    chirp_s: f64,
    settle_s: f64,
    f0_hz: f64,
    f1_hz: f64,
    velocity: Vec<f64>,
    max_amplitude: Vec<f64>,
    setpoint_hz: f64,
}

/// Loads `identify.toml` from `path`, or the embedded default.
pub fn load(path: Option<&Path>) -> Result<IdentifyConfig, ConfigError> {
    from_document(&Document::load(path, "identify.toml")?)
}

/// Parses and resolves one document.
pub fn from_document(doc: &Document) -> Result<IdentifyConfig, ConfigError> {
    let raw: RawIdentify = doc.parse()?;
    Ok(IdentifyConfig {
        fit: fit(&doc.origin, &raw.fit)?,
        excite: excite(&doc.origin, &raw.excite)?,
    })
}

fn fit(o: &Origin, f: &RawFit) -> Result<FitSettings, ConfigError> {
    let c = |name: &str, v: f64, lo: f64, hi: f64, unit: &str| {
        check_range(o, &format!("fit.{name}"), v, lo, hi, unit)
    };
    let every = f.holdout_every;
    if !(2..=100).contains(&every) {
        return Err(ConfigError::new(
            o,
            "fit.holdout_every",
            format!("{every} is outside the allowed range [2, 100]"),
        ));
    }
    Ok(FitSettings {
        filter_cutoff_hz: c("filter_cutoff_hz", f.filter_cutoff_hz, 0.1, 20.0, "Hz")?,
        thruster_time_constant_s: c(
            "thruster_time_constant_s",
            f.thruster_time_constant_s,
            0.0,
            1.0,
            "s",
        )?,
        edge_s: c("edge_s", f.edge_s, 0.0, 10.0, "s")?,
        max_gap_s: c("max_gap_s", f.max_gap_s, 0.01, 10.0, "s")?,
        min_depth_m: c("min_depth_m", f.min_depth_m, 0.0, 100.0, "m")?,
        max_relative_half_width: c(
            "max_relative_half_width",
            f.max_relative_half_width,
            0.01,
            10.0,
            "",
        )?,
        min_excitation_fraction: c(
            "min_excitation_fraction",
            f.min_excitation_fraction,
            0.0,
            1.0,
            "",
        )?,
        holdout_block_s: c("holdout_block_s", f.holdout_block_s, 1.0, 600.0, "s")?,
        holdout_every: every as usize,
    })
}

fn excite(o: &Origin, e: &RawExcite) -> Result<ExciteSettings, ConfigError> {
    let c = |name: &str, v: f64, lo: f64, hi: f64, unit: &str| {
        check_range(o, &format!("excite.{name}"), v, lo, hi, unit)
    };
    let mut dofs = Vec::new();
    for (i, name) in e.dofs.iter().enumerate() {
        let dof = Dof::parse(name).ok_or_else(|| {
            ConfigError::new(
                o,
                format!("excite.dofs[{i}]"),
                format!("`{name}` is not a DOF; allowed: {}", Dof::NAMES.join(", ")),
            )
        })?;
        dofs.push(dof);
    }
    let f0_hz = c("f0_hz", e.f0_hz, 0.005, 2.0, "Hz")?;
    let f1_hz = c("f1_hz", e.f1_hz, f0_hz, 2.0, "Hz")?;
    Ok(ExciteSettings {
        dofs,
        chirp_s: c("chirp_s", e.chirp_s, 5.0, 600.0, "s")?,
        settle_s: c("settle_s", e.settle_s, 0.0, 60.0, "s")?,
        f0_hz,
        f1_hz,
        velocity: six(o, "excite.velocity", &e.velocity, 0.01, 2.0, "m/s or rad/s")?,
        max_amplitude: six(
            o,
            "excite.max_amplitude",
            &e.max_amplitude,
            0.01,
            10.0,
            "m or rad",
        )?,
        setpoint_hz: c("setpoint_hz", e.setpoint_hz, 1.0, 20.0, "Hz")?,
    })
}

fn six(
    o: &Origin,
    field: &str,
    v: &[f64],
    lo: f64,
    hi: f64,
    unit: &str,
) -> Result<[f64; 6], ConfigError> {
    if v.len() != 6 {
        return Err(ConfigError::new(
            o,
            field,
            format!(
                "has {} entries, expected 6 [surge, sway, heave, roll, pitch, yaw]",
                v.len()
            ),
        ));
    }
    let mut out = [0.0; 6];
    for (i, &x) in v.iter().enumerate() {
        out[i] = check_range(o, &format!("{field}[{i}]"), x, lo, hi, unit)?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<IdentifyConfig, ConfigError> {
        from_document(&Document {
            origin: Origin::Builtin("identify.toml"),
            text: text.to_owned(),
        })
    }

    #[test]
    fn shipped_file_loads() {
        let c = load(None).unwrap();
        assert_eq!(c.excite.dofs.len(), 4);
        assert!(c.fit.filter_cutoff_hz > 0.0);
    }

    #[test]
    fn out_of_range_names_field_and_range() {
        let text = BUILTIN[0]
            .1
            .replace("filter_cutoff_hz = 2.0", "filter_cutoff_hz = 50");
        let e = parse(&text).unwrap_err();
        assert_eq!(e.field, "fit.filter_cutoff_hz");
        assert!(e.message.contains("20"), "{e}");
        let text = BUILTIN[0].1.replace("\"yaw\"]", "\"yew\"]");
        assert_eq!(parse(&text).unwrap_err().field, "excite.dofs[3]");
    }
}
