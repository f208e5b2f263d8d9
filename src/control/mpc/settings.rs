//! Settings of the MPC: a plain struct with defaults and a validation step, in the manner of
//! Clarabel's `DefaultSettings`. `config::mpc` fills it from `config/mpc.toml`; the defaults here and
//! the shipped file agree (a test checks it), so code that builds an `MpcSettings` by hand gets the
//! shipped tuning.

use nalgebra::{Vector3, Vector6};

use crate::control::effectiveness::EffectivenessSettings;
use crate::model::Integrator;

/// What the QP's input variables are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// The eight thruster forces per stage (N): box limits are the T200 limits at the present
    /// voltage, exactly; the MPC hands feasible forces to the actuation chain.
    Thrusters,
    /// The body wrench τ per stage (the design note's variant): box limits are a conservative inner
    /// box of the attainable wrench set; the actuation chain allocates τ₀.
    Wrench,
}

/// Which QP solver the MPC runs first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Backend {
    /// The stage-structured interior-point method (module `riccati_ipm`); clarabel takes over
    /// whenever it reports anything but `Solved`.
    Riccati,
    /// clarabel alone (the general sparse interior-point solver).
    Clarabel,
}

impl Backend {
    /// The spellings `mpc.toml` accepts.
    pub const NAMES: [&'static str; 2] = ["riccati", "clarabel"];

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Riccati => "riccati",
            Self::Clarabel => "clarabel",
        }
    }

    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "riccati" => Some(Self::Riccati),
            "clarabel" => Some(Self::Clarabel),
            _ => None,
        }
    }
}

/// Interior-point settings (names follow `clarabel::solver::DefaultSettings`). The tolerances,
/// iteration cap and step fraction apply to both backends; `iterative_refinement`,
/// `static_regularization_constant` and `equilibrate` are clarabel's alone.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolverSettings {
    pub backend: Backend,
    /// Warm-start the Riccati backend from the shifted previous plan (else its cold start).
    pub warm_start: bool,
    pub tol_gap_abs: f64,
    pub tol_gap_rel: f64,
    pub tol_feas: f64,
    /// Iteration cap: a real-time guard (a non-converged solve is a failed solve).
    pub max_iter: u32,
    /// Largest fraction of the step to the cone boundary an interior-point step may take.
    pub max_step_fraction: f64,
    /// Iterative refinement of each KKT solve; off is ~2× faster here at the same accuracy.
    pub iterative_refinement: bool,
    /// Static regularisation of the KKT matrix.
    pub static_regularization_constant: f64,
    /// Ruiz equilibration, computed once from the hover QP at start-up.
    pub equilibrate: bool,
    /// Accept clarabel's `AlmostSolved` (reduced accuracy) as a valid solution.
    pub accept_almost_solved: bool,
}

/// Offset-free action: the disturbance wrench observer (shared with the PID).
pub use crate::control::disturbance::ObserverSettings;

/// Everything the MPC needs besides the vehicle, the thruster matrix and the per-cycle data.
#[derive(Debug, Clone, PartialEq)]
pub struct MpcSettings {
    /// Prediction horizon N (stages).
    pub horizon: usize,
    /// Prediction step Δt (s). `Mpc::step` must be called once every Δt (the shift and the observer
    /// assume it).
    pub dt_s: f64,
    pub integrator: Integrator,
    /// Stages k < this use `integrator`; later ones explicit Euler (sparser Jacobians). 1..=200;
    /// ≥ N: `integrator` over the whole horizon.
    pub integrator_stages: usize,
    pub variant: Variant,
    /// First-order time constant of the thrust a T200 delivers behind its command (s); 0 models
    /// instantaneous thrust. With a lag the QP carries the delivered wrench as 6 more states.
    pub thruster_lag_s: f64,
    /// How many leading stage states carry the lag (1..=200; ≥ N: the whole horizon, as the
    /// terminal state). x̃_k = [x_k; w_k] for k ≤ L, x_k alone after: stages k < L integrate the
    /// lag, stage L acts with the delivered wrench w_L, stages beyond with the commanded one
    /// (instantaneous thrust). See `control::mpc::stage`.
    pub thruster_lag_stages: usize,
    /// Factor per DOF (surge … yaw) on the vehicle file's linear and quadratic damping in the
    /// prediction model (each 0.05..=2). Below 1 the MPC expects less help from the water than the
    /// file promises: a plant with more damping than predicted is merely slower, one with less is
    /// what limit-cycles (see mpc.toml).
    pub damping_scale: Vector6<f64>,
    /// Factor per DOF (each 0.05..=2) on the vehicle file's damping for the drag the reference's own
    /// motion is expected to meet: the feed-forward along the plan. Where it exceeds `damping_scale`,
    /// the difference, evaluated at the reference's velocity, enters the prediction as a known
    /// external wrench per stage: it does not depend on the state, so the loop's feedback (the
    /// Jacobians, the margins) stays that of `damping_scale`, while the thrust the plan expects to need
    /// along the reference is that of the file's water (see mpc.toml).
    pub reference_damping_scale: Vector6<f64>,
    /// Q on the pose error [x y z φ θ ψ] (1/m², 1/rad²).
    pub q_pose: Vector6<f64>,
    /// Q on the velocity error [u v w p q r] (s²/m², s²/rad²).
    pub q_velocity: Vector6<f64>,
    /// R on each thruster force above the holding force (1/N²) (a proxy for electrical power).
    pub r_thrust: f64,
    /// R_Δ on each thruster's change per step beyond the reference's own (1/N²): the cost is on
    /// Δu_k − Δū^s_k, so following the reference's thrust profile is free and only corrections pay.
    pub r_thrust_rate: f64,
    /// R on the acceleration the thrusters above the holding force give the model, per DOF
    /// [u̇ v̇ ẇ ṗ q̇ ṙ] (s⁴/m², s⁴/rad²): the cost (M⁻¹B Δf)ᵀ diag(·) (M⁻¹B Δf) added to the thrusters'
    /// own R. The per-thruster R prices a newton alike in every DOF, but a newton turns the Heavy
    /// 30-80x harder (in accelerations) than it pushes it, so with R alone the rotation loops are the
    /// fastest of the six and have the least gain margin for a plant that answers harder
    /// (see mpc.toml). Stated in accelerations, it means the same on any vehicle file.
    pub r_acceleration: Vector6<f64>,
    /// The translational inertias (mass + added mass in surge, sway, heave; kg) of the vehicle
    /// `r_thrust` and `r_thrust_rate` are stated for. Each thruster's weights are scaled by
    /// (a / a_ref)², a and a_ref the acceleration its unit force gives the model and that vehicle, so
    /// the loop's speed in accelerations stays what was tuned whatever the vehicle file's masses; all 0
    /// uses them as they are.
    pub inertia_reference_kg: Vector3<f64>,
    /// Scale on the DARE terminal weight P (1 = the infinite-horizon LQR cost-to-go).
    pub terminal_scale: f64,
    /// Largest distance of the position reference from the nominal prediction (m); a reference
    /// farther away is pulled in along the line to it. 0 = no leash.
    pub reference_leash_m: f64,
    /// Largest yaw of the reference from the nominal prediction (rad); 0 = no leash.
    pub reference_leash_yaw_rad: f64,
    /// Thrust slew limit per thruster (N/s); `None` drops the Δu rows from the QP.
    pub thrust_rate_limit_n_per_s: Option<f64>,
    /// How many leading stages carry the Δu terms (R_Δ cost and slew rows), 1..=N. Stage 0 is
    /// u₀ − u_prev, the step actually applied, so the applied sequence always respects the slew
    /// limit; coupling every stage to the next widens the KKT fronts (see `bench mpc`).
    pub rate_stages: usize,
    /// DARE iteration cap and convergence tolerance (relative, max-norm of the update).
    pub dare_max_iter: usize,
    pub dare_tol: f64,
    pub observer: ObserverSettings,
    /// The online thrust-effectiveness estimate the daemon and the bench scale the MPC's forces by.
    pub effectiveness: EffectivenessSettings,
    /// Time budget of one solve (s), on a monotonic clock; a late solve is a failed solve.
    pub time_budget_s: f64,
    pub solver: SolverSettings,
}

impl Default for SolverSettings {
    fn default() -> Self {
        Self {
            backend: Backend::Riccati,
            warm_start: true,
            tol_gap_abs: 1e-5,
            tol_gap_rel: 1e-5,
            tol_feas: 1e-5,
            max_iter: 50,
            max_step_fraction: 0.995,
            iterative_refinement: false,
            static_regularization_constant: 1e-8,
            equilibrate: true,
            accept_almost_solved: true,
        }
    }
}

impl MpcSettings {
    /// The factor on each thruster's R and R_Δ for the model `vehicle` with thrusters `b_thr` (see
    /// [`MpcSettings::inertia_reference_kg`]); 1 for a thruster that pushes no force (a pure moment).
    pub fn thrust_weight_scales(
        &self,
        vehicle: &crate::model::Vehicle,
        b_thr: &crate::actuation::Matrix6x8,
    ) -> [f64; 8] {
        let m_ref = &self.inertia_reference_kg;
        std::array::from_fn(|i| {
            let (mut a2, mut a2_ref) = (0.0, 0.0);
            for j in 0..3 {
                let f = b_thr[(j, i)];
                a2 += (f / vehicle.m[(j, j)]).powi(2);
                if m_ref[j] > 0.0 {
                    a2_ref += (f / m_ref[j]).powi(2);
                }
            }
            if a2 > 0.0 && a2_ref > 0.0 && a2.is_finite() {
                a2 / a2_ref
            } else {
                1.0
            }
        })
    }
}

impl Default for MpcSettings {
    fn default() -> Self {
        Self {
            horizon: 20,
            dt_s: 0.05,
            integrator: Integrator::Rk4,
            integrator_stages: 4,
            variant: Variant::Thrusters,
            thruster_lag_s: 0.15,
            thruster_lag_stages: 8,
            damping_scale: Vector6::new(0.5, 0.5, 0.5, 1.0, 1.0, 1.0),
            reference_damping_scale: Vector6::repeat(1.0),
            q_pose: Vector6::new(100.0, 100.0, 100.0, 300.0, 300.0, 300.0),
            q_velocity: Vector6::new(5.0, 5.0, 5.0, 10.0, 10.0, 10.0),
            r_thrust: 1e-2,
            // 0.4 with the slower yaw observer below: the delay margin ArduSub SITL needs
            // (config/mpc.toml).
            r_thrust_rate: 0.4,
            // The rotations' and heave's gain margin (config/mpc.toml).
            r_acceleration: Vector6::new(0.0, 0.0, 2.0, 1.5, 1.5, 1.5),
            // Set A's surge, sway and heave inertias (mass + added mass): the weights above were
            // tuned on it.
            inertia_reference_kg: Vector3::new(19.86, 20.62, 32.18),
            terminal_scale: 1.0,
            reference_leash_m: 1.0,
            reference_leash_yaw_rad: 0.5,
            thrust_rate_limit_n_per_s: Some(400.0),
            rate_stages: 5,
            dare_max_iter: 20_000,
            dare_tol: 1e-10,
            observer: ObserverSettings {
                gain: Vector6::new(0.1, 0.1, 0.1, 0.1, 0.1, 0.03),
                ..ObserverSettings::default()
            },
            // Yaw does not learn: with the acceleration weight its loop has the margin, and a learnt
            // yaw factor slowed the turn's settling (config/mpc.toml).
            effectiveness: EffectivenessSettings {
                learn: [true, true, false],
                ..EffectivenessSettings::default()
            },
            time_budget_s: 0.010,
            solver: SolverSettings::default(),
        }
    }
}

/// A setting outside its allowed range: the field (dotted path as in `mpc.toml`) and the rule.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct SettingsError {
    pub field: &'static str,
    pub message: String,
}

fn check(
    field: &'static str,
    value: f64,
    lo: f64,
    hi: f64,
    unit: &str,
) -> Result<(), SettingsError> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(())
    } else {
        Err(SettingsError {
            field,
            message: format!("{value} is outside the allowed range [{lo}, {hi}] {unit}"),
        })
    }
}

fn check6(
    field: &'static str,
    v: &Vector6<f64>,
    lo: f64,
    hi: f64,
    unit: &str,
) -> Result<(), SettingsError> {
    v.iter().try_for_each(|&x| check(field, x, lo, hi, unit))
}

impl MpcSettings {
    /// The integrator of prediction stage k.
    pub fn integrator_at(&self, k: usize) -> Integrator {
        if k < self.integrator_stages {
            self.integrator
        } else {
            Integrator::Euler
        }
    }

    /// Checks every value against its allowed range.
    pub fn validate(&self) -> Result<(), SettingsError> {
        check("horizon", self.horizon as f64, 2.0, 200.0, "stages")?;
        check("dt_s", self.dt_s, 0.005, 1.0, "s")?;
        check(
            "actuator.thruster_lag_s",
            self.thruster_lag_s,
            0.0,
            2.0,
            "s",
        )?;
        check(
            "integrator_stages",
            self.integrator_stages as f64,
            1.0,
            200.0,
            "stages",
        )?;
        check(
            "actuator.lag_stages",
            self.thruster_lag_stages as f64,
            1.0,
            200.0,
            "stages",
        )?;
        let e = &self.effectiveness;
        check(
            "effectiveness.time_constant_s",
            e.time_constant_s,
            1.0,
            3600.0,
            "s",
        )?;
        check("effectiveness.highpass_s", e.highpass_s, 0.1, 60.0, "s")?;
        check(
            "effectiveness.instrument_lag_steps",
            e.instrument_lag_steps as f64,
            0.0,
            crate::control::effectiveness::INSTRUMENT_LAG_MAX as f64,
            "steps",
        )?;
        check("effectiveness.prior_weight", e.prior_weight, 1e-6, 1e6, "")?;
        check(
            "effectiveness.min_excitation",
            e.min_excitation,
            0.0,
            1e3,
            "",
        )?;
        check("effectiveness.range", e.min, 0.1, 1.0, "(lower bound)")?;
        check("effectiveness.range", e.max, 1.0, 100.0, "(upper bound)")?;
        for &k in &e.initial {
            // Within the range, so the estimate starts where it may stay.
            check(
                "effectiveness.initial",
                k,
                e.min,
                e.max,
                "(within effectiveness.range)",
            )?;
        }
        let c = &e.chatter;
        check6("chatter.band", &c.band, 1e-3, 1e3, "N or N m")?;
        check(
            "chatter.half_period_max_s",
            c.half_period_max_s,
            0.05,
            10.0,
            "s",
        )?;
        check("chatter.highpass_s", c.highpass_s, 0.05, 60.0, "s")?;
        check("chatter.decay_s", c.decay_s, 0.1, 600.0, "s")?;
        check("chatter.trip_count", c.trip_count, 2.0, 1000.0, "")?;
        check("chatter.backoff", c.backoff, 1.05, 10.0, "")?;
        check("chatter.max_factor", c.max_factor, 1.0, 100.0, "")?;
        check("chatter.recovery_s", c.recovery_s, 1.0, 1e6, "s")?;
        check6("model.damping_scale", &self.damping_scale, 0.05, 2.0, "")?;
        check6(
            "model.reference_damping_scale",
            &self.reference_damping_scale,
            0.05,
            2.0,
            "",
        )?;
        check6("weights.pose", &self.q_pose, 0.0, 1e8, "")?;
        check6("weights.velocity", &self.q_velocity, 0.0, 1e8, "")?;
        // Positions and yaw are pure integrators: without weight on them the DARE has no
        // stabilising solution that holds pose.
        if self
            .q_pose
            .iter()
            .take(3)
            .chain([self.q_pose[5]].iter())
            .any(|&w| w <= 0.0)
        {
            return Err(SettingsError {
                field: "weights.pose",
                message: "x, y, z and yaw weights must be > 0 (they are integrators)".into(),
            });
        }
        check("weights.thrust", self.r_thrust, 1e-9, 1e6, "1/N^2")?;
        check("weights.thrust_rate", self.r_thrust_rate, 0.0, 1e6, "1/N^2")?;
        check6(
            "weights.acceleration",
            &self.r_acceleration,
            0.0,
            1e6,
            "s^4/m^2, s^4/rad^2",
        )?;
        for &m in self.inertia_reference_kg.iter() {
            check("weights.inertia_reference_kg", m, 0.0, 1e4, "kg")?;
        }
        let zeros = self
            .inertia_reference_kg
            .iter()
            .filter(|m| **m == 0.0)
            .count();
        if zeros != 0 && zeros != 3 {
            return Err(SettingsError {
                field: "weights.inertia_reference_kg",
                message: "surge, sway and heave all > 0, or all 0 (no scaling)".into(),
            });
        }
        check("weights.terminal_scale", self.terminal_scale, 0.0, 1e4, "")?;
        check("reference.leash_m", self.reference_leash_m, 0.0, 1e3, "m")?;
        check(
            "reference.leash_yaw_rad",
            self.reference_leash_yaw_rad,
            0.0,
            std::f64::consts::PI,
            "rad",
        )?;
        if let Some(rate) = self.thrust_rate_limit_n_per_s {
            check("limits.thrust_rate_n_per_s", rate, 1.0, 1e5, "N/s")?;
        }
        check(
            "terminal.dare_max_iter",
            self.dare_max_iter as f64,
            10.0,
            1e7,
            "",
        )?;
        check("terminal.dare_tol", self.dare_tol, 1e-15, 1e-3, "")?;
        check6("observer.gain", &self.observer.gain, 0.0, 1.0, "")?;
        check6(
            "observer.velocity_gain",
            &self.observer.velocity_gain,
            1e-3,
            1.0,
            "",
        )?;
        check6(
            "observer.max_wrench",
            &self.observer.max_wrench,
            0.0,
            1e4,
            "N or N m",
        )?;
        check("deadline.time_budget_s", self.time_budget_s, 1e-6, 1.0, "s")?;
        let s = &self.solver;
        check("solver.tol_gap_abs", s.tol_gap_abs, 1e-12, 1e-2, "")?;
        check("solver.tol_gap_rel", s.tol_gap_rel, 1e-12, 1e-2, "")?;
        check("solver.tol_feas", s.tol_feas, 1e-12, 1e-2, "")?;
        check("solver.max_iter", s.max_iter as f64, 1.0, 1000.0, "")?;
        check(
            "solver.max_step_fraction",
            s.max_step_fraction,
            0.5,
            0.9999,
            "",
        )?;
        check(
            "solver.static_regularization_constant",
            s.static_regularization_constant,
            0.0,
            1e-3,
            "",
        )?;
        Ok(())
    }
}
