//! Configuration for `control`: the reference generator's limits and the PID bank (`control.toml`).
//!
//! Raw serde structs mirror the file (`deny_unknown_fields`); [`resolve`] checks every value against its
//! allowed range and returns the typed [`ControlConfig`]. PID gains of the pole-placement preset are
//! computed later, from the controller's vehicle ([`crate::control::pid::PidConfig::settings`]).

use std::path::Path;

use nalgebra::Vector6;
use serde::Deserialize;

use super::{check_range, ConfigError, Document, Origin};
use crate::control::gains::{PidGains, PolePlacement};
use crate::control::pid::{AntiWindup, PidConfig, PidObserver, PidPreset, PresetName, Tuning};
use crate::control::reference::ReferenceSettings;
use crate::control::robust::{RobustSpec, SmallSet, MAX_SET};

/// Shipped `config/` documents of this area, embedded in the binary.
pub const BUILTIN: &[(&str, &str)] = &[("control.toml", include_str!("../../config/control.toml"))];

/// The validated contents of `control.toml`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlConfig {
    pub reference: ReferenceSettings,
    pub pid: PidConfig,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawControl {
    reference: RawReference,
    pid: RawPid,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawReference {
    speed_m_s: f64,
    accel_m_s2: f64,
    horizontal_speed_m_s: f64,
    vertical_speed_m_s: f64,
    horizontal_accel_m_s2: f64,
    vertical_accel_m_s2: f64,
    yaw_rate_rad_s: f64,
    yaw_accel_rad_s2: f64,
    max_waypoints: i64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPid {
    preset: PresetName,
    anti_windup: AntiWindup,
    output_limit: [f64; 6],
    integral_limit: [f64; 6],
    /// Absent in older files: 1.0, integrate always (the behaviour before the setting existed).
    #[serde(default = "always")]
    integral_while_moving: f64,
    feedforward_accel_limit_m_s2: f64,
    feedforward_yaw_accel_limit_rad_s2: f64,
    position_error_filter_hz: f64,
    /// Absent in older files: 0, no filter (the behaviour before the setting existed).
    #[serde(default)]
    velocity_filter_hz: f64,
    /// Absent in older files: false, the tables as they are (the behaviour before the setting existed).
    #[serde(default)]
    effectiveness: bool,
    design_note: RawFixed,
    pole_placement: RawPlaced,
    /// Absent in older files: off (the behaviour before the observer existed).
    disturbance_observer: Option<RawObserver>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawObserver {
    enabled: bool,
    bandwidth_rad_s: [f64; 6],
    max_wrench: [f64; 6],
    thruster_lag_s: f64,
}

fn always() -> f64 {
    1.0
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFixed {
    kp: [f64; 6],
    ki: [f64; 6],
    kd: [f64; 6],
    restoring_feedforward: bool,
    damping_feedforward: bool,
    #[serde(default)]
    coriolis_feedforward: bool,
    #[serde(default)]
    inertia_feedforward: bool,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPlaced {
    natural_frequency_rad_s: [f64; 6],
    damping_ratio: [f64; 6],
    integral_pole_fraction: [f64; 6],
    linearisation_speed: [f64; 6],
    rest_damping_ratio: f64,
    munk_flow_speed_m_s: f64,
    restoring_feedforward: bool,
    damping_feedforward: bool,
    #[serde(default)]
    coriolis_feedforward: bool,
    #[serde(default)]
    inertia_feedforward: bool,
    robust: Option<RawRobust>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRobust {
    enabled: bool,
    gain_scale: Vec<f64>,
    thruster_lag_s: Vec<f64>,
    delay_samples: i64,
    control_period_s: f64,
    min_damping_ratio: f64,
    damping_ratio_candidates: Vec<f64>,
    damping_credit: f64,
}

/// Loads `path`, or the embedded `control.toml` when `None`, and validates it.
pub fn load(path: Option<&Path>) -> Result<ControlConfig, ConfigError> {
    let doc = Document::load(path, "control.toml")?;
    let raw: RawControl = doc.parse()?;
    resolve(&doc.origin, &raw)
}

fn resolve(origin: &Origin, raw: &RawControl) -> Result<ControlConfig, ConfigError> {
    Ok(ControlConfig {
        reference: resolve_reference(origin, &raw.reference)?,
        pid: resolve_pid(origin, &raw.pid)?,
    })
}

fn resolve_reference(origin: &Origin, r: &RawReference) -> Result<ReferenceSettings, ConfigError> {
    let f = |name: &str, v: f64, hi: f64, unit: &str| {
        check_range(origin, &format!("reference.{name}"), v, 1e-3, hi, unit)
    };
    if !(1..=10_000).contains(&r.max_waypoints) {
        return Err(ConfigError::new(
            origin,
            "reference.max_waypoints",
            format!(
                "{} is outside the allowed range [1, 10000]",
                r.max_waypoints
            ),
        ));
    }
    Ok(ReferenceSettings {
        speed_m_s: f("speed_m_s", r.speed_m_s, 5.0, "m/s")?,
        accel_m_s2: f("accel_m_s2", r.accel_m_s2, 5.0, "m/s²")?,
        horizontal_speed_m_s: f("horizontal_speed_m_s", r.horizontal_speed_m_s, 5.0, "m/s")?,
        vertical_speed_m_s: f("vertical_speed_m_s", r.vertical_speed_m_s, 5.0, "m/s")?,
        horizontal_accel_m_s2: f(
            "horizontal_accel_m_s2",
            r.horizontal_accel_m_s2,
            5.0,
            "m/s²",
        )?,
        vertical_accel_m_s2: f("vertical_accel_m_s2", r.vertical_accel_m_s2, 5.0, "m/s²")?,
        yaw_rate_rad_s: f("yaw_rate_rad_s", r.yaw_rate_rad_s, 5.0, "rad/s")?,
        yaw_accel_rad_s2: f("yaw_accel_rad_s2", r.yaw_accel_rad_s2, 20.0, "rad/s²")?,
        max_waypoints: r.max_waypoints as usize,
    })
}

/// Each of six values in [lo, hi], the field named with its DOF index.
fn vector6(
    origin: &Origin,
    field: &str,
    values: &[f64; 6],
    lo: f64,
    hi: f64,
    unit: &str,
) -> Result<Vector6<f64>, ConfigError> {
    let mut out = Vector6::zeros();
    for (i, v) in values.iter().enumerate() {
        out[i] = check_range(origin, &format!("{field}[{i}]"), *v, lo, hi, unit)?;
    }
    Ok(out)
}

fn resolve_pid(origin: &Origin, p: &RawPid) -> Result<PidConfig, ConfigError> {
    let d = &p.design_note;
    let design_note = PidPreset {
        tuning: Tuning::Fixed(PidGains {
            kp: vector6(origin, "pid.design_note.kp", &d.kp, 0.0, 1e4, "")?,
            ki: vector6(origin, "pid.design_note.ki", &d.ki, 0.0, 1e4, "")?,
            kd: vector6(origin, "pid.design_note.kd", &d.kd, 0.0, 1e4, "")?,
        }),
        restoring_feedforward: d.restoring_feedforward,
        damping_feedforward: d.damping_feedforward,
        coriolis_feedforward: d.coriolis_feedforward,
        inertia_feedforward: d.inertia_feedforward,
        robust: None,
    };
    let q = &p.pole_placement;
    let pp = "pid.pole_placement";
    let pole_placement = PidPreset {
        tuning: Tuning::PolePlacement(PolePlacement {
            natural_frequency_rad_s: vector6(
                origin,
                &format!("{pp}.natural_frequency_rad_s"),
                &q.natural_frequency_rad_s,
                0.01,
                20.0,
                "rad/s",
            )?,
            damping_ratio: vector6(
                origin,
                &format!("{pp}.damping_ratio"),
                &q.damping_ratio,
                0.1,
                3.0,
                "",
            )?,
            integral_pole_fraction: vector6(
                origin,
                &format!("{pp}.integral_pole_fraction"),
                &q.integral_pole_fraction,
                0.0,
                1.0,
                "",
            )?,
            linearisation_speed: vector6(
                origin,
                &format!("{pp}.linearisation_speed"),
                &q.linearisation_speed,
                0.0,
                3.0,
                "m/s or rad/s",
            )?,
            rest_damping_ratio: check_range(
                origin,
                &format!("{pp}.rest_damping_ratio"),
                q.rest_damping_ratio,
                0.0,
                2.0,
                "",
            )?,
            munk_flow_speed_m_s: check_range(
                origin,
                &format!("{pp}.munk_flow_speed_m_s"),
                q.munk_flow_speed_m_s,
                0.0,
                3.0,
                "m/s",
            )?,
        }),
        restoring_feedforward: q.restoring_feedforward,
        damping_feedforward: q.damping_feedforward,
        coriolis_feedforward: q.coriolis_feedforward,
        inertia_feedforward: q.inertia_feedforward,
        robust: match &q.robust {
            Some(r) if r.enabled => Some(resolve_robust(origin, r)?),
            _ => None,
        },
    };
    let observer = resolve_observer(origin, p.disturbance_observer.as_ref())?;
    Ok(PidConfig {
        preset: p.preset,
        design_note,
        pole_placement,
        output_limit: vector6(
            origin,
            "pid.output_limit",
            &p.output_limit,
            1e-3,
            1e4,
            "N or N m",
        )?,
        integral_limit: vector6(
            origin,
            "pid.integral_limit",
            &p.integral_limit,
            0.0,
            1e4,
            "N or N m",
        )?,
        anti_windup: p.anti_windup,
        integral_while_moving: check_range(
            origin,
            "pid.integral_while_moving",
            p.integral_while_moving,
            0.0,
            1.0,
            "(fraction)",
        )?,
        feedforward_accel_limit_m_s2: check_range(
            origin,
            "pid.feedforward_accel_limit_m_s2",
            p.feedforward_accel_limit_m_s2,
            0.0,
            10.0,
            "m/s²",
        )?,
        feedforward_yaw_accel_limit_rad_s2: check_range(
            origin,
            "pid.feedforward_yaw_accel_limit_rad_s2",
            p.feedforward_yaw_accel_limit_rad_s2,
            0.0,
            10.0,
            "rad/s²",
        )?,
        position_error_filter_hz: check_range(
            origin,
            "pid.position_error_filter_hz",
            p.position_error_filter_hz,
            0.0,
            8.0,
            "Hz (below the 20 Hz loop's 10 Hz Nyquist rate)",
        )?,
        velocity_filter_hz: check_range(
            origin,
            "pid.velocity_filter_hz",
            p.velocity_filter_hz,
            0.0,
            8.0,
            "Hz (below the 20 Hz loop's 10 Hz Nyquist rate)",
        )?,
        effectiveness: p.effectiveness,
        observer,
    })
}

/// `[pid.disturbance_observer]`; absent or not enabled: off.
fn resolve_observer(
    origin: &Origin,
    raw: Option<&RawObserver>,
) -> Result<PidObserver, ConfigError> {
    let Some(o) = raw else {
        return Ok(PidObserver::off());
    };
    let f = "pid.disturbance_observer";
    let bandwidth_rad_s = vector6(
        origin,
        &format!("{f}.bandwidth_rad_s"),
        &o.bandwidth_rad_s,
        0.0,
        10.0,
        "rad/s",
    )?;
    let max_wrench = vector6(
        origin,
        &format!("{f}.max_wrench"),
        &o.max_wrench,
        0.0,
        1e4,
        "N or N m",
    )?;
    let thruster_lag_s = check_range(
        origin,
        &format!("{f}.thruster_lag_s"),
        o.thruster_lag_s,
        0.0,
        2.0,
        "s",
    )?;
    if !o.enabled {
        return Ok(PidObserver::off());
    }
    Ok(PidObserver {
        bandwidth_rad_s,
        max_wrench,
        thruster_lag_s,
    })
}

/// A list of 1..=MAX_SET values, each in [lo, hi].
fn small_set(
    origin: &Origin,
    field: &str,
    values: &[f64],
    lo: f64,
    hi: f64,
    unit: &str,
) -> Result<SmallSet, ConfigError> {
    if values.is_empty() || values.len() > MAX_SET {
        return Err(ConfigError::new(
            origin,
            field,
            format!("{} values given, need 1..={MAX_SET}", values.len()),
        ));
    }
    for (i, v) in values.iter().enumerate() {
        check_range(origin, &format!("{field}[{i}]"), *v, lo, hi, unit)?;
    }
    Ok(SmallSet::new(values))
}

fn resolve_robust(origin: &Origin, r: &RawRobust) -> Result<RobustSpec, ConfigError> {
    let f = "pid.pole_placement.robust";
    if !(0..=1).contains(&r.delay_samples) {
        return Err(ConfigError::new(
            origin,
            format!("{f}.delay_samples"),
            format!("{} is outside the allowed range [0, 1]", r.delay_samples),
        ));
    }
    Ok(RobustSpec {
        gain_scale: small_set(
            origin,
            &format!("{f}.gain_scale"),
            &r.gain_scale,
            0.05,
            20.0,
            "",
        )?,
        thruster_lag_s: small_set(
            origin,
            &format!("{f}.thruster_lag_s"),
            &r.thruster_lag_s,
            0.0,
            2.0,
            "s",
        )?,
        delay_samples: r.delay_samples as usize,
        period_s: check_range(
            origin,
            &format!("{f}.control_period_s"),
            r.control_period_s,
            1e-3,
            1.0,
            "s",
        )?,
        min_damping_ratio: check_range(
            origin,
            &format!("{f}.min_damping_ratio"),
            r.min_damping_ratio,
            0.0,
            1.0,
            "",
        )?,
        damping_ratio_candidates: small_set(
            origin,
            &format!("{f}.damping_ratio_candidates"),
            &r.damping_ratio_candidates,
            0.1,
            3.0,
            "",
        )?,
        damping_credit: check_range(
            origin,
            &format!("{f}.damping_credit"),
            r.damping_credit,
            0.0,
            1.0,
            "",
        )?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_loads() {
        let c = load(None).unwrap();
        assert_eq!(c.pid.preset, PresetName::PolePlacement);
        // Table 2 as printed.
        let Tuning::Fixed(g) = c.pid.design_note.tuning else {
            panic!("design-note must be fixed gains")
        };
        assert_eq!(g.kp[0], 0.1);
        assert_eq!(g.ki[1], 0.05);
        assert_eq!(g.kd[2], 2.0);
    }

    #[test]
    fn out_of_range_names_the_field() {
        let text = builtin_text().replace("speed_m_s = 0.5", "speed_m_s = -1.0");
        let doc = builtin_doc(text);
        let raw: RawControl = doc.parse().unwrap();
        let err = resolve(&doc.origin, &raw).unwrap_err();
        assert_eq!(err.field, "reference.speed_m_s");
        assert!(err.message.contains("allowed range"), "{err}");
    }

    #[test]
    fn unknown_field_is_an_error() {
        let text = builtin_text().replace("[pid.design_note]", "[pid.design_note]\nkq = 1.0");
        let doc = builtin_doc(text);
        assert!(doc.parse::<RawControl>().is_err());
    }

    #[test]
    fn observer_bandwidth_out_of_range_names_the_field_and_an_absent_section_is_off() {
        let shipped = "bandwidth_rad_s = [3.5, 3.5, 3.0, 0.0, 0.0, 0.0]";
        assert!(builtin_text().contains(shipped));
        let text =
            builtin_text().replace(shipped, "bandwidth_rad_s = [3.5, 3.5, 30.0, 0.0, 0.0, 0.0]");
        let doc = builtin_doc(text);
        let raw: RawControl = doc.parse().unwrap();
        let err = resolve(&doc.origin, &raw).unwrap_err();
        assert_eq!(err.field, "pid.disturbance_observer.bandwidth_rad_s[2]");
        assert!(err.message.contains("[0, 10]"), "{err}");

        let c = load(None).unwrap();
        assert!(c.pid.observer.is_on());
        let start = builtin_text().find("[pid.disturbance_observer]").unwrap();
        let end = builtin_text().find("[pid.design_note]").unwrap();
        let mut text = builtin_text();
        text.replace_range(start..end, "");
        let doc = builtin_doc(text);
        let raw: RawControl = doc.parse().unwrap();
        let c = resolve(&doc.origin, &raw).unwrap();
        assert_eq!(c.pid.observer, PidObserver::off());
    }

    fn builtin_text() -> String {
        BUILTIN[0].1.to_owned()
    }

    /// A control.toml document with `text`.
    fn builtin_doc(text: String) -> Document {
        Document {
            origin: Origin::Builtin("control.toml"),
            text,
        }
    }
}
