//! Configuration for the MPC: `config/mpc.toml` → [`MpcSettings`].
//!
//! The raw struct mirrors the file (`deny_unknown_fields`: a typo is an error); `resolve` checks
//! every value with [`MpcSettings::validate`] and reports the offending field with the file it
//! came from.

use std::path::Path;

use nalgebra::Vector6;
use serde::Deserialize;

use super::{ConfigError, Document, Origin};
use crate::control::chatter::ChatterSettings;
use crate::control::effectiveness::EffectivenessSettings;
use crate::control::mpc::{Backend, MpcSettings, ObserverSettings, SolverSettings, Variant};
use crate::model::Integrator;

/// Shipped `config/` documents of this area, embedded in the binary.
pub const BUILTIN: &[(&str, &str)] = &[("mpc.toml", include_str!("../../config/mpc.toml"))];

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMpc {
    horizon: usize,
    dt_s: f64,
    integrator: Integrator,
    integrator_stages: usize,
    variant: Variant,
    actuator: RawActuator,
    model: RawModel,
    weights: RawWeights,
    reference: RawReference,
    limits: RawLimits,
    terminal: RawTerminal,
    observer: RawObserver,
    effectiveness: RawEffectiveness,
    /// Absent in older files: the guard's defaults.
    chatter: Option<RawChatter>,
    deadline: RawDeadline,
    solver: RawSolver,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawWeights {
    pose: [f64; 6],
    velocity: [f64; 6],
    thrust: f64,
    thrust_rate: f64,
    acceleration: [f64; 6],
    inertia_reference_kg: [f64; 3],
    terminal_scale: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawActuator {
    thruster_lag_s: f64,
    lag_stages: usize,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawModel {
    damping_scale: [f64; 6],
    /// Absent (files written before 2026-12-24): the vehicle file's damping, as the code's default.
    #[serde(default = "full_damping")]
    reference_damping_scale: [f64; 6],
}

fn full_damping() -> [f64; 6] {
    [1.0; 6]
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawReference {
    leash_m: f64,
    leash_yaw_rad: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLimits {
    thrust_rate_enabled: bool,
    thrust_rate_n_per_s: f64,
    rate_stages: usize,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTerminal {
    dare_max_iter: usize,
    dare_tol: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawObserver {
    enabled: bool,
    gain: [f64; 6],
    max_wrench: [f64; 6],
    /// Absent in older files: 1, the one-step observer (predicting from the measured velocity).
    #[serde(default = "one_step")]
    velocity_gain: [f64; 6],
}

fn one_step() -> [f64; 6] {
    [1.0; 6]
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawEffectiveness {
    enabled: bool,
    time_constant_s: f64,
    highpass_s: f64,
    instrument_lag_steps: usize,
    prior_weight: f64,
    min_excitation: f64,
    range: [f64; 2],
    initial: [f64; 3],
    learn: [bool; 3],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawChatter {
    enabled: bool,
    band: [f64; 6],
    half_period_max_s: f64,
    highpass_s: f64,
    decay_s: f64,
    trip_count: f64,
    backoff: f64,
    max_factor: f64,
    recovery_s: f64,
}

impl RawChatter {
    fn settings(&self) -> ChatterSettings {
        ChatterSettings {
            enabled: self.enabled,
            band: Vector6::from(self.band),
            half_period_max_s: self.half_period_max_s,
            highpass_s: self.highpass_s,
            decay_s: self.decay_s,
            trip_count: self.trip_count,
            backoff: self.backoff,
            max_factor: self.max_factor,
            recovery_s: self.recovery_s,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDeadline {
    time_budget_s: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSolver {
    backend: String,
    warm_start: bool,
    tol_gap_abs: f64,
    tol_gap_rel: f64,
    tol_feas: f64,
    max_iter: u32,
    max_step_fraction: f64,
    iterative_refinement: bool,
    static_regularization_constant: f64,
    equilibrate: bool,
    accept_almost_solved: bool,
}

/// Loads `path`, or the embedded `mpc.toml` when `None`.
pub fn load(path: Option<&Path>) -> Result<MpcSettings, ConfigError> {
    from_document(&Document::load(path, "mpc.toml")?)
}

/// Parses and resolves one MPC document (e.g. a file's text before it is written).
pub fn from_document(doc: &Document) -> Result<MpcSettings, ConfigError> {
    let raw: RawMpc = doc.parse()?;
    resolve(raw, &doc.origin)
}

fn resolve(raw: RawMpc, origin: &Origin) -> Result<MpcSettings, ConfigError> {
    let backend = Backend::parse(&raw.solver.backend).ok_or_else(|| {
        ConfigError::new(
            origin,
            "solver.backend",
            format!(
                "unknown backend {:?}; allowed: {}",
                raw.solver.backend,
                Backend::NAMES.join(", ")
            ),
        )
    })?;
    let s = MpcSettings {
        horizon: raw.horizon,
        dt_s: raw.dt_s,
        integrator: raw.integrator,
        integrator_stages: raw.integrator_stages,
        variant: raw.variant,
        thruster_lag_s: raw.actuator.thruster_lag_s,
        thruster_lag_stages: raw.actuator.lag_stages,
        damping_scale: Vector6::from(raw.model.damping_scale),
        reference_damping_scale: Vector6::from(raw.model.reference_damping_scale),
        q_pose: Vector6::from(raw.weights.pose),
        q_velocity: Vector6::from(raw.weights.velocity),
        r_thrust: raw.weights.thrust,
        r_thrust_rate: raw.weights.thrust_rate,
        r_acceleration: Vector6::from(raw.weights.acceleration),
        inertia_reference_kg: nalgebra::Vector3::from(raw.weights.inertia_reference_kg),
        terminal_scale: raw.weights.terminal_scale,
        reference_leash_m: raw.reference.leash_m,
        reference_leash_yaw_rad: raw.reference.leash_yaw_rad,
        thrust_rate_limit_n_per_s: raw
            .limits
            .thrust_rate_enabled
            .then_some(raw.limits.thrust_rate_n_per_s),
        rate_stages: raw.limits.rate_stages,
        dare_max_iter: raw.terminal.dare_max_iter,
        dare_tol: raw.terminal.dare_tol,
        observer: ObserverSettings {
            enabled: raw.observer.enabled,
            gain: Vector6::from(raw.observer.gain),
            max_wrench: Vector6::from(raw.observer.max_wrench),
            velocity_gain: Vector6::from(raw.observer.velocity_gain),
        },
        effectiveness: EffectivenessSettings {
            enabled: raw.effectiveness.enabled,
            time_constant_s: raw.effectiveness.time_constant_s,
            highpass_s: raw.effectiveness.highpass_s,
            instrument_lag_steps: raw.effectiveness.instrument_lag_steps,
            prior_weight: raw.effectiveness.prior_weight,
            min_excitation: raw.effectiveness.min_excitation,
            min: raw.effectiveness.range[0],
            max: raw.effectiveness.range[1],
            initial: raw.effectiveness.initial,
            learn: raw.effectiveness.learn,
            chatter: raw
                .chatter
                .as_ref()
                .map_or_else(ChatterSettings::default, RawChatter::settings),
        },
        time_budget_s: raw.deadline.time_budget_s,
        solver: SolverSettings {
            backend,
            warm_start: raw.solver.warm_start,
            tol_gap_abs: raw.solver.tol_gap_abs,
            tol_gap_rel: raw.solver.tol_gap_rel,
            tol_feas: raw.solver.tol_feas,
            max_iter: raw.solver.max_iter,
            max_step_fraction: raw.solver.max_step_fraction,
            iterative_refinement: raw.solver.iterative_refinement,
            static_regularization_constant: raw.solver.static_regularization_constant,
            equilibrate: raw.solver.equilibrate,
            accept_almost_solved: raw.solver.accept_almost_solved,
        },
    };
    s.validate()
        .map_err(|e| ConfigError::new(origin, e.field, e.message))?;
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_file_equals_the_code_defaults() {
        assert_eq!(
            load(None).expect("shipped mpc.toml"),
            MpcSettings::default()
        );
    }

    /// Loads the shipped mpc.toml edited by `edit` from a file of its own (`tag` names it).
    fn load_edited(
        tag: &str,
        edit: impl FnOnce(&str) -> String,
    ) -> Result<MpcSettings, ConfigError> {
        let text = edit(include_str!("../../config/mpc.toml"));
        let dir = std::env::temp_dir().join(format!("rovctl-mpc-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("tmp");
        let path = dir.join("mpc.toml");
        std::fs::write(&path, text).expect("write");
        let result = load(Some(&path));
        let _ = std::fs::remove_dir_all(&dir);
        result
    }

    #[test]
    fn bad_value_names_field_and_range() {
        let err = load_edited("dt", |t| t.replace("dt_s = 0.05", "dt_s = -1.0"))
            .expect_err("negative dt");
        assert_eq!(err.field, "dt_s");
        assert!(err.message.contains("[0.005, 1]"), "{}", err.message);
    }

    #[test]
    fn the_oscillation_guard_is_checked_and_an_absent_section_takes_its_defaults() {
        let err = load_edited("chatter", |t| t.replace("backoff = 1.6", "backoff = 0.5"))
            .expect_err("a backoff below 1");
        assert_eq!(err.field, "chatter.backoff");
        assert!(err.message.contains("[1.05, 10]"), "{}", err.message);
        let without = load_edited("no-chatter", |t| {
            let start = t.find("[chatter]").expect("shipped section");
            let end = t.find("[deadline]").expect("next section");
            let mut t = t.to_owned();
            t.replace_range(start..end, "");
            t
        })
        .expect("loads without the section");
        assert_eq!(without.effectiveness.chatter, ChatterSettings::default());
    }

    #[test]
    fn a_zero_damping_scale_names_its_field_and_range() {
        let err = load_edited("damp", |t| {
            t.replace(
                "damping_scale = [0.5, 0.5, 0.5,",
                "damping_scale = [0.5, 0.0, 0.5,",
            )
        })
        .expect_err("no damping at all in sway");
        assert_eq!(err.field, "model.damping_scale");
        assert!(err.message.contains("[0.05, 2]"), "{}", err.message);
    }

    #[test]
    fn a_reference_damping_scale_out_of_range_names_its_field_and_an_absent_one_is_the_file_s() {
        let err = load_edited("refdamp", |t| {
            t.replace(
                "reference_damping_scale = [1.0, 1.0, 1.0,",
                "reference_damping_scale = [1.0, 2.5, 1.0,",
            )
        })
        .expect_err("more than twice the file's drag in sway");
        assert_eq!(err.field, "model.reference_damping_scale");
        assert!(err.message.contains("[0.05, 2]"), "{}", err.message);
        let absent = load_edited("refdamp-absent", |t| {
            let start = t.find("reference_damping_scale = [").unwrap();
            let end = start + t[start..].find('\n').unwrap();
            format!("{}{}", &t[..start], &t[end..])
        })
        .expect("an earlier file without the field loads");
        assert_eq!(absent.reference_damping_scale, Vector6::repeat(1.0));
    }

    #[test]
    fn a_negative_acceleration_weight_names_its_field_and_range() {
        let err = load_edited("accel", |t| {
            t.replace(
                "acceleration = [0.0, 0.0, 2.0, 1.5, 1.5, 1.5]",
                "acceleration = [0.0, 0.0, 2.0, -1.0, 1.5, 1.5]",
            )
        })
        .expect_err("a negative weight");
        assert_eq!(err.field, "weights.acceleration");
        assert!(err.message.contains("[0, 1000000]"), "{}", err.message);
    }

    #[test]
    fn an_initial_factor_outside_the_range_names_its_field() {
        let err = load_edited("initial", |t| {
            t.replace("initial = [1.0, 1.0, 1.0]", "initial = [1.0, 20.0, 1.0]")
        })
        .expect_err("initial above the range's upper bound");
        assert_eq!(err.field, "effectiveness.initial");
        assert!(err.message.contains("[0.4, 16]"), "{}", err.message);
    }

    #[test]
    fn bad_backend_names_field_and_choices() {
        let err = load_edited("backend", |t| {
            t.replace("backend = \"clarabel\"", "backend = \"osqp\"")
                .replace("backend = \"riccati\"", "backend = \"osqp\"")
        })
        .expect_err("unknown backend");
        assert_eq!(err.field, "solver.backend");
        assert!(err.message.contains("riccati, clarabel"), "{}", err.message);
    }

    #[test]
    fn unknown_field_is_an_error() {
        let err = load_edited("typo", |t| format!("{t}\nhorizn = 3\n")).expect_err("typo");
        assert!(err.message.contains("horizn"), "{}", err.message);
    }
}
