//! The controller stack, built from the daemon config *before* anything touches the vehicle: vehicle
//! model, actuation chain (B matrix, allocator, T200 curves), reference limits, PID settings and the MPC.
//!
//! Every document the stack needs is loaded and validated here, so a bad file ends `rovctl run` with
//! exit code 2 and a [`ConfigError`] naming the file, the field and the allowed range, and nothing is
//! ever sent to the autopilot. `rovctl check-config` runs the same code.

use crate::actuation::{Actuation, Matrix6x8};
use crate::config::daemon::{DaemonConfig, DocRef, Envelope};
use crate::config::{self, ConfigError, Origin};
use crate::control::mpc::{Mpc, MpcSettings};
use crate::control::pid::{PidConfig, PidSettings};
use crate::control::reference::ReferenceSettings;
use crate::model::Vehicle;

/// Everything the control loop is made of, validated.
pub struct Stack {
    pub vehicle: Vehicle,
    pub actuation: Actuation,
    /// Thruster configuration matrix B (6×8), columns in output-channel order.
    pub b_thr: Matrix6x8,
    /// Reference limits: `control.toml`'s, capped by the envelope's speed limits.
    pub reference: ReferenceSettings,
    pub pid_config: PidConfig,
    pub pid: PidSettings,
    pub mpc_settings: MpcSettings,
    /// Built once: the QP's sparsity and the DARE terminal weight are fixed at start-up.
    pub mpc: Mpc,
}

impl std::fmt::Debug for Stack {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Stack")
            .field("vehicle", &self.vehicle.params.name)
            .field("reference", &self.reference)
            .field("mpc_horizon", &self.mpc_settings.horizon)
            .finish_non_exhaustive()
    }
}

fn origin_of(doc: &DocRef) -> Origin {
    match doc {
        DocRef::File(p) => Origin::File(p.clone()),
        DocRef::Builtin(name) => match config::builtin::files().find(|(n, _)| n == name) {
            Some((n, _)) => Origin::Builtin(n),
            None => Origin::Builtin("?"),
        },
    }
}

/// A builtin reference that must be the area's one embedded default (`control.toml`, `mpc.toml`).
fn only_default(
    cfg: &DaemonConfig,
    field: &str,
    doc: &DocRef,
    default: &str,
) -> Result<Option<std::path::PathBuf>, ConfigError> {
    match doc {
        DocRef::File(p) => Ok(Some(p.clone())),
        DocRef::Builtin(name) if name == default => Ok(None),
        DocRef::Builtin(name) => Err(ConfigError::new(
            &cfg.origin,
            field,
            format!("no embedded document {name:?}; the embedded one is builtin:{default}, or give a path"),
        )),
    }
}

/// Loads and checks every document the daemon config names and builds the stack.
pub fn build(cfg: &DaemonConfig) -> Result<Stack, ConfigError> {
    let docs = &cfg.vehicle;
    let params = match &docs.params {
        DocRef::File(p) => config::vehicle::load(Some(p))?,
        DocRef::Builtin(name) => config::vehicle::load_builtin(name)
            .map_err(|e| ConfigError::new(&cfg.origin, "vehicle.params", e.message))?,
    };
    let vehicle = Vehicle::new(params)
        .map_err(|e| ConfigError::new(&origin_of(&docs.params), "-", e.to_string()))?;

    let actuation_cfg = match &docs.thrusters {
        DocRef::File(p) => config::actuation::load(Some(p))?,
        DocRef::Builtin(name) if name == config::actuation::DEFAULT_FILE => {
            config::actuation::load(None)?
        }
        other => config::actuation::resolve(&other.open(&cfg.origin, "vehicle.thrusters")?)?,
    };
    let actuation = actuation_cfg.build()?;
    let b_thr = actuation_cfg.thruster_matrix();

    let control_path = only_default(cfg, "vehicle.control", &docs.control, "control.toml")?;
    let control = config::control::load(control_path.as_deref())?;
    let control_origin = origin_of(&docs.control);
    let pid = control
        .pid
        .active(&vehicle)
        .map_err(|e| ConfigError::new(&control_origin, "pid", e.to_string()))?;
    let reference = cap_reference(&control.reference, &cfg.envelope);

    let mpc_path = only_default(cfg, "vehicle.mpc", &docs.mpc, "mpc.toml")?;
    let mpc_settings = config::mpc::load(mpc_path.as_deref())?;
    let mpc_origin = origin_of(&docs.mpc);
    let period_s = 1.0 / cfg.rate_hz;
    if (mpc_settings.dt_s - period_s).abs() > 1e-9 {
        return Err(ConfigError::new(
            &cfg.origin,
            "control.rate_hz",
            format!(
                "{} Hz is a period of {period_s} s, but the MPC ({mpc_origin}) predicts in steps of dt_s = {} s: \
                 they must be equal (the MPC is stepped once per control cycle)",
                cfg.rate_hz, mpc_settings.dt_s
            ),
        ));
    }
    let mpc = Mpc::new(&vehicle, &b_thr, mpc_settings.clone())
        .map_err(|e| ConfigError::new(&mpc_origin, "-", e.to_string()))?;

    Ok(Stack {
        vehicle,
        actuation,
        b_thr,
        reference,
        pid_config: control.pid,
        pid,
        mpc_settings,
        mpc,
    })
}

/// The reference generator's limits, no faster than the envelope allows.
pub fn cap_reference(r: &ReferenceSettings, e: &Envelope) -> ReferenceSettings {
    ReferenceSettings {
        speed_m_s: r
            .speed_m_s
            .min(e.max_speed_m_s.hypot(e.max_vertical_speed_m_s)),
        horizontal_speed_m_s: r.horizontal_speed_m_s.min(e.max_speed_m_s),
        vertical_speed_m_s: r.vertical_speed_m_s.min(e.max_vertical_speed_m_s),
        yaw_rate_rad_s: r.yaw_rate_rad_s.min(e.max_yaw_rate_rad_s),
        ..*r
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::daemon::{load, Overrides};

    #[test]
    fn shipped_config_builds_a_stack() {
        let cfg = load(None, &Overrides::default()).unwrap();
        let stack = build(&cfg).unwrap();
        assert_eq!(stack.mpc_settings.horizon, stack.mpc.settings().horizon);
        // B of the Heavy has full rank: every wrench direction is reachable.
        assert_eq!(crate::actuation::geometry::rank(&stack.b_thr), 6);
    }

    #[test]
    fn envelope_caps_the_reference() {
        let r = ReferenceSettings::default();
        let e = Envelope {
            max_depth_m: 10.0,
            min_depth_m: 0.0,
            max_radius_m: 10.0,
            max_speed_m_s: 0.2,
            max_vertical_speed_m_s: 0.1,
            max_yaw_rate_rad_s: 0.1,
        };
        let c = cap_reference(&r, &e);
        assert_eq!(c.horizontal_speed_m_s, 0.2);
        assert_eq!(c.vertical_speed_m_s, 0.1);
        assert_eq!(c.yaw_rate_rad_s, 0.1);
        assert!((c.speed_m_s - 0.05f64.sqrt()).abs() < 1e-12);
        assert_eq!(c.accel_m_s2, r.accel_m_s2);
    }

    #[test]
    fn mpc_step_must_equal_the_control_period() {
        let doc = crate::config::Document {
            origin: Origin::Builtin("t"),
            text: "[control]\nrate_hz = 10.0\n".into(),
        };
        let cfg = crate::config::daemon::resolve(
            doc.parse().unwrap(),
            &doc.origin,
            std::path::Path::new(""),
            &Overrides::default(),
        )
        .unwrap();
        let err = build(&cfg).unwrap_err();
        assert_eq!(err.field, "control.rate_hz");
    }
}
