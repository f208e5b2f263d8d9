//! Linear-time-varying MPC with real-time iteration (the design note's section 11, done properly).
//!
//! Each call of [`Mpc::step`] (once per Δt):
//!
//! 1. **Disturbance estimate** (offset-free action). The one-step prediction error of the body
//!    velocity explains an unmodelled wrench: with ν̂ the new estimate and ν_pred the model's
//!    prediction from last cycle's estimate and the forces actually applied,
//!    `d̂ ← sat(d̂ + ℓ ∘ M (ν̂ − ν_pred) / Δt)`  (ℓ ∈ (0, 1] per DOF, |d̂| bounded). It works because
//!    ∂ν⁺/∂τ ≈ Δt M⁻¹; at a steady state the prediction error is zero, so the model with d̂ reproduces
//!    the plant and the optimum is the reference itself (no offset from a current or a buoyancy error).
//!    d̂ enters the prediction model as a constant external wrench: x_{k+1} = F(x_k, B u_k; τ_ext = d̂).
//! 2. **Linearisation along the shifted previous solution.** The nominal inputs ū_k are last
//!    solution's u_{k+1} (the last one repeated; on the first cycle the trim forces that hold the
//!    present attitude, so the vehicle is predicted to stay where it is). The nominal states are the
//!    model rolled out from x̂ under ū: x̄₀ = x̂, x̄_{k+1} = F(x̄_k, ū_k). Along it
//!    (A_k, B_k) = `Vehicle::discrete_jacobians` (exact for RK4 or Euler) and the affine residual
//!    c_k = x̄_{k+1} − A_k x̄_k − B_k ū_k, so x_{k+1} ≈ A_k x_k + B_k u_k + c_k is exact on the
//!    nominal trajectory. With a thruster lag configured (default 0.15 s) the stage state also
//!    carries the delivered wrench w, a first-order lag of the commanded one (module `stage`);
//!    ŵ now is the lag model run on the forces applied, so the prediction starts from the thrust
//!    the propellers actually give. Two approximations keep the QP small (both configurable, both
//!    checked in the closed-loop bench and in tests/mpc.rs):
//!    - the lag state is carried only over the first L = `thruster_lag_stages` stages (default 8,
//!      0.4 s ≈ 2.7 time constants, by which the delivered thrust has followed a step to 93 %);
//!      beyond, thrust is taken as instantaneous (module `stage`). The lag matters for the first
//!      steps (unmodelled it makes the MPC chatter at the sampling rate); the far plan is
//!      re-planned every cycle. With L = 6 the controller limit-cycles at ~0.3 m against the
//!      Wu 2018 plant; 7 and 8 settle (tests/mpc.rs checks the shipped value);
//!    - stages k ≥ `integrator_stages` (default 4) are linearised with explicit Euler instead of
//!      RK4: cheaper Jacobians. Euler over the whole horizon limit-cycles against the Wu 2018
//!      plant; RK4 over the first 2 or more stages settles.
//! 3. **One QP** (module `qp`) with the thruster forces (or the wrench) as inputs, solved once by
//!    clarabel on a problem whose sparsity was fixed at start-up. Yaw references are unwrapped
//!    onto the nominal yaw (within π of it), so the cost never asks for the long way round.
//!    R weighs each input's distance from the holding input ū^s_k, the minimum-norm forces that
//!    hold the reference against g(η), drag, d̂ and the reference's acceleration (on the lag stages
//!    led by the modelled lag, so the delivered thrust follows it), and R_Δ each input's change
//!    beyond ū^s's own; this keeps the reference itself an optimum (R ≈ extra power, no trade-off
//!    against a steady-state offset or against the reference's own thrust profile).
//! 4. **Deadline and fallback.** A solve that is not `Solved` (or `AlmostSolved`, if accepted), is
//!    late (stopped at the time budget by a monotonic clock, `qp::LtvQp`) or non-finite is
//!    discarded; the previous solution shifted by its age is used while it lasts (age ≤ N − 1),
//!    clipped to the present limits; after that the caller must use its fallback controller (PID).
//!    Every event is counted in [`MpcStats`]; nothing non-finite is ever returned.
//!
//! Design model: the vehicle file with its translational damping halved (`[model] damping_scale` in
//! mpc.toml). A model that overestimates the water's braking limit-cycles on a lightly damped plant;
//! one that underestimates it brakes a little harder and the disturbance observer takes the rest.
//! The reference's own motion is still expected to meet the file's drag (`reference_damping_scale`):
//! the difference, at each stage's reference velocity, is a known wrench in the prediction and in the
//! observer's, independent of the state, so it changes the plan's feed-forward and not its feedback.
//!
//! Terminal weight: P from the DARE of the hover linearisation (module `riccati`), rotated each cycle to
//! the terminal reference yaw (the hover model is yaw-invariant in heading-frame coordinates).

mod qp;
mod riccati;
pub mod riccati_ipm;
mod settings;
mod stage;
mod structure;

use std::path::Path;

use nalgebra::{DMatrix, Matrix6, Vector6};

use crate::actuation::{Matrix6x8, Matrix8x6, ThrustLimits, Vector8};
use crate::control::disturbance::DisturbanceObserver;
use crate::control::{ControlOutput, RefPoint};
use crate::model::{self, Environment, Integrator, State, Vehicle};

pub use qp::{QpReport, QpStatus};
pub use riccati::{DareError, DareSolution};
pub use riccati_ipm::{IpmReport, IpmSettings, RiccatiIpm, StageLayout};
pub use settings::{
    Backend, MpcSettings, ObserverSettings, SettingsError, SolverSettings, Variant,
};

use qp::{LtvQp, QpCost, QpData, QpShape};
use stage::{Lag, StageKind, StageModel, NX_BODY};

/// Why a fresh solution could not be used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FailReason {
    /// Non-finite state estimate, reference or limits, or a reference shorter than N + 1.
    BadInput,
    /// The model produced a non-finite nominal trajectory or Jacobian.
    NonFiniteLinearisation,
    /// clarabel stopped without a usable solution (status given).
    NotConverged(QpStatus),
    /// The solve exceeded the time budget.
    Late,
    /// The solution contained non-finite values.
    NonFiniteSolution,
}

/// What the caller should apply this cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MpcCommand {
    /// This cycle's solution.
    Fresh(ControlOutput),
    /// The last good solution, `age` cycles old, because this cycle's solve failed.
    Shifted {
        output: ControlOutput,
        age: usize,
        reason: FailReason,
    },
    /// No valid solution: use the fallback controller (PID) this cycle.
    Fallback(FailReason),
}

/// One cycle's result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MpcOutcome {
    pub command: MpcCommand,
    /// The QP solve of this cycle (status `NotRun` when it was skipped).
    pub report: QpReport,
}

impl MpcOutcome {
    /// The output to apply, or `None` when the caller must fall back.
    pub fn output(&self) -> Option<&ControlOutput> {
        match &self.command {
            MpcCommand::Fresh(o) | MpcCommand::Shifted { output: o, .. } => Some(o),
            MpcCommand::Fallback(_) => None,
        }
    }
}

/// Event counters since start-up.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct MpcStats {
    pub cycles: u64,
    pub fresh: u64,
    /// Cycles served from the shifted previous solution.
    pub shifted: u64,
    /// Cycles with no valid solution (the caller fell back).
    pub fallbacks: u64,
    /// Solves that ended without a usable solution (max_iter, numerical error, infeasible…).
    pub not_converged: u64,
    /// Solves over the time budget.
    pub late: u64,
    /// Non-finite linearisations or solutions.
    pub non_finite: u64,
    pub bad_input: u64,
    /// Cycles in which the disturbance estimate hit its bound.
    pub observer_saturated: u64,
    /// Jacobian entries outside the structural pattern (dropped); zero unless the pattern is wrong.
    pub pattern_misses: u64,
    /// Solves the Riccati backend did not finish (`Solved`), handed to clarabel.
    pub fast_failed: u64,
}

/// Errors of [`Mpc::new`].
#[derive(Debug, thiserror::Error)]
pub enum MpcError {
    #[error("MPC settings: {0}")]
    Settings(#[from] SettingsError),
    #[error("MPC terminal weight: {0}")]
    Dare(#[from] DareError),
    #[error("{0}")]
    Qp(#[from] qp::QpBuildError),
    #[error("{0}")]
    Ipm(#[from] riccati_ipm::IpmBuildError),
    #[error("thruster matrix B B^T is singular: the thrusters cannot produce every wrench")]
    RankDeficient,
    #[error("the model gives a non-finite hover linearisation")]
    NonFiniteModel,
}

/// The QP of the last cycle, unscaled, with clarabel's primal-dual solution: for independent
/// checks (KKT residuals) and export.
#[derive(Debug, Clone, Copy)]
pub struct QpView<'a> {
    pub p_upper: &'a clarabel::algebra::CscMatrix<f64>,
    pub q: &'a [f64],
    pub a: &'a clarabel::algebra::CscMatrix<f64>,
    pub b: &'a [f64],
    /// Number of equality rows (zero cone) at the top of A; the rest are inequalities (s ≥ 0).
    pub n_eq: usize,
    pub x: &'a [f64],
    pub z: &'a [f64],
    pub s: &'a [f64],
}

/// The real-time-iteration MPC. All buffers are sized at construction; `step` does not allocate.
pub struct Mpc {
    settings: MpcSettings,
    vehicle: Vehicle,
    b_thr: Matrix6x8,
    b_pinv: Matrix8x6,
    /// Shape w of the conservative wrench box: |τ_i| ≤ f_sym·w_i keeps B⁺τ within ±f_sym.
    wrench_box: Vector6<f64>,
    nu: usize,
    /// QP stage state size (12, or 18 with the thrust lag).
    nx: usize,
    stage: StageModel,
    qp: LtvQp,
    /// The stage-structured solver (backend `riccati`); clarabel (`qp`) is its fallback.
    ipm: Option<RiccatiIpm>,
    /// Which solver produced the last solution.
    solved_by: Backend,
    /// Primal guess for the Riccati warm start (the shifted plan's inputs), QP order.
    z_guess: Vec<f64>,
    dare: DareSolution,
    // per-cycle buffers
    x_bar: Vec<State>,
    /// Nominal delivered wrench w̄_k (lag state; unused without lag).
    w_bar: Vec<Vector6<f64>>,
    u_bar: Vec<f64>,
    /// Stage matrices Ã_k (nx×nx), B̃_k (nx×nu), residuals c̃_k (nx), column-major, stage-major.
    a_k: Vec<f64>,
    b_k: Vec<f64>,
    c_k: Vec<f64>,
    /// x̃₀ = [x̂; ŵ].
    x0: Vec<f64>,
    /// References r̃_k = [r_k; τ^s_k] ((N + 1)×nx) and holding wrenches τ^s_k.
    x_ref: Vec<f64>,
    tau_ref: Vec<Vector6<f64>>,
    u_ref: Vec<f64>,
    lo: Vec<f64>,
    hi: Vec<f64>,
    du: Vec<f64>,
    u_prev_in: Vec<f64>,
    // last good solution and its age in cycles
    u_sol: Vec<f64>,
    x_sol: Vec<State>,
    sol_age: Option<usize>,
    // disturbance observer and delivered-wrench estimate
    observer: DisturbanceObserver,
    w_hat: Option<Vector6<f64>>,
    last_x_hat: Option<State>,
    stats: MpcStats,
    /// The drag along the reference that the prediction's damping leaves out.
    reference_drag: ReferenceDrag,
    /// −(that drag) at each stage's reference velocity, a known external wrench per stage (N, N m);
    /// until the next cycle's references are sampled, stage 0's is the one the last period flew with.
    tau_reference_drag: Vec<Vector6<f64>>,
}

/// The damping coefficients the reference's motion is expected to meet beyond the prediction's:
/// (reference_damping_scale − damping_scale) ∘ the vehicle file's linear and quadratic damping.
#[derive(Debug, Clone, Copy)]
struct ReferenceDrag {
    d_lin: Vector6<f64>,
    d_quad: Vector6<f64>,
}

impl ReferenceDrag {
    fn new(file: &Vehicle, settings: &MpcSettings) -> Self {
        let extra = settings.reference_damping_scale - settings.damping_scale;
        Self {
            d_lin: file.params.d_lin.component_mul(&extra),
            d_quad: file.params.d_quad.component_mul(&extra),
        }
    }

    /// The wrench the water adds beyond the prediction's when moving at `nu_ref`: −D_extra(ν) ν.
    fn wrench(&self, nu_ref: &Vector6<f64>) -> Vector6<f64> {
        -model::damping_wrench(&self.d_lin, &self.d_quad, nu_ref)
    }
}

impl Mpc {
    /// Builds the controller: validates the settings, finds the Jacobians' structural pattern,
    /// solves the DARE at hover, lays out the QP and creates clarabel's solver on the hover problem.
    pub fn new(
        vehicle: &Vehicle,
        b_thr: &Matrix6x8,
        settings: MpcSettings,
    ) -> Result<Self, MpcError> {
        settings.validate()?;
        let reference_drag = ReferenceDrag::new(vehicle, &settings);
        // The prediction model: the vehicle with the damping the MPC is designed to assume.
        let design = vehicle
            .with_damping_scaled(&settings.damping_scale)
            .map_err(|_| MpcError::NonFiniteModel)?;
        let vehicle = &design;
        let n = settings.horizon;
        let nu = match settings.variant {
            settings::Variant::Thrusters => 8,
            settings::Variant::Wrench => 6,
        };
        let bbt = b_thr * b_thr.transpose();
        let bbt_inv = bbt.try_inverse().ok_or(MpcError::RankDeficient)?;
        let b_pinv: Matrix8x6 = b_thr.transpose() * bbt_inv;
        let wrench_box = conservative_box_shape(&b_pinv);

        // The input map G (commanded wrench per unit input) and the stage model.
        let g: Vec<f64> = match settings.variant {
            settings::Variant::Thrusters => b_thr.as_slice().to_vec(),
            settings::Variant::Wrench => nalgebra::Matrix6::<f64>::identity().as_slice().to_vec(),
        };
        let stage = StageModel::new(
            Lag::new(settings.thruster_lag_s, settings.dt_s),
            &g,
            nu,
            settings.thruster_lag_stages.min(n),
        );
        let nx = stage.nx();

        // Hover: level at the origin, at rest, holding against g(η) with the minimum-norm forces
        // (delivered wrench settled at the holding wrench).
        let env = Environment::default();
        let x_h = State::zeros();
        let f0 = vehicle.xdot(&x_h, &Vector6::zeros(), &env);
        let tau_h: Vector6<f64> = -(vehicle.m * f0.fixed_rows::<6>(0));
        // the hover stage matrices (and residual) of each stage kind and integrator
        let hover = |kind: StageKind, method: model::Integrator| {
            let (a_h, btau_h) =
                vehicle.discrete_jacobians(&x_h, &tau_h, &env, settings.dt_s, method);
            let x_h_next = vehicle.step(&x_h, &tau_h, &env, settings.dt_s, method);
            let mut a = vec![0.0; nx * nx];
            let mut b = vec![0.0; nx * nu];
            stage.compose(kind, &a_h, &btau_h, &mut a, &mut b);
            let mut c = vec![0.0; nx];
            let c_x = x_h_next - a_h * x_h - btau_h * tau_h;
            c[..NX_BODY].copy_from_slice(c_x.as_slice());
            let finite = a.iter().chain(&b).chain(&c).all(|v| v.is_finite());
            (a, b, c, finite)
        };
        // the terminal state's model for the DARE: the configured integrator
        let terminal_kind = if stage.nx_at(n) > NX_BODY {
            StageKind::Lag
        } else {
            StageKind::Body
        };
        let nx_n = stage.nx_at(n);
        let (a_term_h, b_term_h, _, finite) = hover(terminal_kind, settings.integrator);
        if !finite {
            return Err(MpcError::NonFiniteModel);
        }
        // R and R_Δ as stated for the reference inertia: a lighter vehicle is moved by less force,
        // so its force weights grow to keep the loop's speed (and its noise gain) in accelerations,
        // per thruster (a heave thruster answers to the heave inertia, a horizontal one to surge's
        // and sway's).
        let scales = settings.thrust_weight_scales(vehicle, b_thr);
        // The acceleration weight on the wrench: M⁻ᵀ diag(r_a) M⁻¹ (N⁻², (N m)⁻²), M the model's
        // (rigid body + added mass), so it prices what a wrench does to the vehicle.
        let m_inv = &vehicle.m_inv;
        let r_wrench = m_inv.transpose() * Matrix6::from_diagonal(&settings.r_acceleration) * m_inv;
        let (r, r_delta) = match settings.variant {
            settings::Variant::Thrusters => {
                let s = nalgebra::DVector::from_column_slice(&scales);
                let r_acc = b_thr.transpose() * r_wrench * b_thr;
                (
                    DMatrix::from_diagonal(&(&s * settings.r_thrust))
                        + DMatrix::from_column_slice(8, 8, r_acc.as_slice()),
                    DMatrix::from_diagonal(&(&s * settings.r_thrust_rate)),
                )
            }
            settings::Variant::Wrench => {
                // power proxy of the minimum-norm allocation: ‖B⁺τ‖²_R = τᵀ r (BBᵀ)⁻¹ τ, with the
                // thrusters' mean scale
                let mean = scales.iter().sum::<f64>() / scales.len() as f64;
                let w = DMatrix::from_column_slice(6, 6, bbt_inv.as_slice());
                (
                    &w * (settings.r_thrust * mean)
                        + DMatrix::from_column_slice(6, 6, r_wrench.as_slice()),
                    &w * (settings.r_thrust_rate * mean),
                )
            }
        };
        // Q on [ν; η]; none on the lag state (its cost is the inputs' R)
        let mut q_diag = vec![0.0; nx];
        q_diag[..6].copy_from_slice(settings.q_velocity.as_slice());
        q_diag[6..12].copy_from_slice(settings.q_pose.as_slice());
        let dare = riccati::solve_dare(
            &DMatrix::from_column_slice(nx_n, nx_n, &a_term_h[..nx_n * nx_n]),
            &DMatrix::from_column_slice(nx_n, nu, &b_term_h[..nx_n * nu]),
            &DMatrix::from_diagonal(&nalgebra::DVector::from_column_slice(&q_diag[..nx_n])),
            &r,
            settings.dare_max_iter,
            settings.dare_tol,
        )?;

        let masks_near = structure::structural_masks(vehicle, settings.dt_s, settings.integrator);
        let masks_far = structure::structural_masks(vehicle, settings.dt_s, Integrator::Euler);
        let (a_mask, b_mask): (Vec<Vec<bool>>, Vec<Vec<bool>>) = (0..n)
            .map(|k| {
                let (a_m, b_m) = match settings.integrator_at(k) {
                    Integrator::Euler => &masks_far,
                    Integrator::Rk4 => &masks_near,
                };
                stage.masks(stage.kind(k), a_m, b_m)
            })
            .unzip();
        let shape = QpShape {
            horizon: n,
            nx: (0..=n).map(|k| stage.nx_at(k)).collect(),
            nu,
            delta_stages: settings.rate_stages,
            rate_rows: settings.thrust_rate_limit_n_per_s.is_some(),
            a_mask,
            b_mask,
        };
        let cost = QpCost {
            q_diag,
            p_terminal: &dare.p * settings.terminal_scale,
            r,
            r_delta,
        };
        let mut data = QpData::new(shape, cost);

        // Fill a representative (hover) problem so clarabel's equilibration sees real numbers.
        let u_h: Vec<f64> = match settings.variant {
            settings::Variant::Thrusters => (b_pinv * tau_h).as_slice().to_vec(),
            settings::Variant::Wrench => tau_h.as_slice().to_vec(),
        };
        let mut x0_h = vec![0.0; nx];
        if nx > NX_BODY {
            x0_h[NX_BODY..].copy_from_slice(tau_h.as_slice());
        }
        for k in 0..n {
            let (a_k, b_k, c_k, finite) = hover(stage.kind(k), settings.integrator_at(k));
            if !finite {
                return Err(MpcError::NonFiniteModel);
            }
            data.set_stage(k, &a_k, &b_k, &c_k, &x0_h);
        }
        // Bounds of a T200's magnitude, for the equilibration's scaling only: `set_limits` replaces
        // them every cycle with the curves' limits at the measured voltage.
        let (lo, hi): (Vec<f64>, Vec<f64>) = match settings.variant {
            settings::Variant::Thrusters => (vec![-40.0; nu], vec![50.0; nu]),
            settings::Variant::Wrench => (
                wrench_box.iter().map(|w| -40.0 * w).collect(),
                wrench_box.iter().map(|w| 40.0 * w).collect(),
            ),
        };
        let du = vec![settings.thrust_rate_limit_n_per_s.unwrap_or(1e3) * settings.dt_s; nu];
        data.set_bounds(&lo, &hi, &du, &u_h);
        let mut x_ref = vec![0.0; (n + 1) * nx];
        if nx > NX_BODY {
            for k in 0..=n {
                x_ref[k * nx + NX_BODY..(k + 1) * nx].copy_from_slice(tau_h.as_slice());
            }
        }
        let u_ref: Vec<f64> = (0..n).flat_map(|_| u_h.iter().copied()).collect();
        data.set_tracking(&x_ref, &u_ref, &u_h);

        let clarabel = qp::clarabel_settings(&settings.solver);
        let qp = LtvQp::new(data, clarabel, settings.time_budget_s)?;
        // Built whatever the backend (so it can be switched at run time); a structure it cannot
        // take is an error only when it is the configured backend.
        let ipm = match RiccatiIpm::new(
            &qp.data.stage_layout(),
            &qp.data.p,
            &qp.data.a,
            ipm_settings(&settings),
        ) {
            Ok(ipm) => Some(ipm),
            Err(e) if settings.solver.backend == Backend::Riccati => return Err(e.into()),
            Err(_) => None,
        };
        let n_var = qp.data.a.n;

        Ok(Self {
            vehicle: vehicle.clone(),
            b_thr: *b_thr,
            b_pinv,
            wrench_box,
            nu,
            nx,
            stage,
            qp,
            ipm,
            solved_by: settings.solver.backend,
            z_guess: vec![0.0; n_var],
            dare,
            x_bar: vec![State::zeros(); n + 1],
            w_bar: vec![Vector6::zeros(); n + 1],
            u_bar: vec![0.0; n * nu],
            a_k: vec![0.0; n * nx * nx],
            b_k: vec![0.0; n * nx * nu],
            c_k: vec![0.0; n * nx],
            x0: vec![0.0; nx],
            x_ref,
            tau_ref: vec![Vector6::zeros(); n + 1],
            u_ref,
            lo,
            hi,
            du,
            u_prev_in: vec![0.0; nu],
            u_sol: vec![0.0; n * nu],
            x_sol: vec![State::zeros(); n + 1],
            sol_age: None,
            observer: DisturbanceObserver::new(settings.observer),
            w_hat: None,
            last_x_hat: None,
            stats: MpcStats::default(),
            reference_drag,
            tau_reference_drag: vec![Vector6::zeros(); n + 1],
            settings,
        })
    }

    /// One control cycle. `x_hat`: state estimate; `reference`: N + 1 samples r₀..r_N at Δt
    /// spacing (r₀ = now); `limits`: T200 limits at the present voltage; `u_prev`: the thruster
    /// forces applied over the last period (whatever controller produced them).
    pub fn step(
        &mut self,
        x_hat: &State,
        reference: &[RefPoint],
        limits: &ThrustLimits,
        u_prev: &Vector8,
    ) -> MpcOutcome {
        self.stats.cycles += 1;
        if let Some(age) = self.sol_age.as_mut() {
            *age += 1;
        }
        if !self.inputs_ok(x_hat, reference, limits, u_prev) {
            self.stats.bad_input += 1;
            self.last_x_hat = None;
            self.sol_age = None;
            self.stats.fallbacks += 1;
            return MpcOutcome {
                command: MpcCommand::Fallback(FailReason::BadInput),
                report: not_run(),
            };
        }
        self.update_observer(x_hat, u_prev);
        self.update_delivered_wrench(u_prev);
        self.last_x_hat = Some(*x_hat);
        self.set_limits(limits, u_prev);
        self.reference_wrenches(reference);
        self.nominal_inputs(x_hat);
        if !self.linearise(x_hat) {
            self.stats.non_finite += 1;
            return self.recover(FailReason::NonFiniteLinearisation, not_run());
        }
        self.references(reference);

        self.load_qp();

        let report = self.solve_qp();
        let accepted = report.status == QpStatus::Solved
            || (report.status == QpStatus::AlmostSolved
                && self.settings.solver.accept_almost_solved);
        let late =
            report.status == QpStatus::MaxTime || report.solve_time_s > self.settings.time_budget_s;
        if late {
            self.stats.late += 1;
            return self.recover(FailReason::Late, report);
        }
        if !accepted {
            self.stats.not_converged += 1;
            return self.recover(FailReason::NotConverged(report.status), report);
        }
        // field by field (not `self.primal()`): the stored solution is written while z is read
        let z: &[f64] = match (self.solved_by, &self.ipm) {
            (Backend::Riccati, Some(ipm)) => ipm.primal(),
            _ => self.qp.primal(),
        };
        if z.iter().any(|v| !v.is_finite()) {
            self.stats.non_finite += 1;
            return self.recover(FailReason::NonFiniteSolution, report);
        }
        // store the solution (u_k and x_k) for the shift
        let n = self.settings.horizon;
        for k in 0..n {
            let ui = self.qp.data.u_index(k);
            self.u_sol[k * self.nu..(k + 1) * self.nu].copy_from_slice(&z[ui..ui + self.nu]);
            let xi = self.qp.data.x_index(k + 1);
            self.x_sol[k + 1] = State::from_column_slice(&z[xi..xi + NX_BODY]);
        }
        self.x_sol[0] = *x_hat;
        self.sol_age = Some(0);
        match self.output_from_stored(0) {
            Some(out) => {
                self.stats.fresh += 1;
                MpcOutcome {
                    command: MpcCommand::Fresh(out),
                    report,
                }
            }
            None => {
                self.stats.non_finite += 1;
                self.recover(FailReason::NonFiniteSolution, report)
            }
        }
    }

    /// Forgets the stored solution and the disturbance and delivered-wrench estimates (e.g. after a
    /// mode change).
    pub fn reset(&mut self) {
        self.sol_age = None;
        self.last_x_hat = None;
        self.observer.reset();
        self.w_hat = None;
        self.tau_reference_drag.fill(Vector6::zeros());
    }

    pub fn stats(&self) -> &MpcStats {
        &self.stats
    }
    pub fn settings(&self) -> &MpcSettings {
        &self.settings
    }
    /// Disturbance wrench estimate d̂ (body frame, N and N m).
    pub fn disturbance_estimate(&self) -> &Vector6<f64> {
        self.observer.estimate()
    }
    /// The wrench the thrusters are estimated to deliver now (the lag model run on the applied
    /// forces; the applied wrench itself without lag), once a cycle has run.
    pub fn delivered_wrench(&self) -> Option<&Vector6<f64>> {
        self.w_hat.as_ref()
    }
    /// The DARE solution at hover (terminal weight before scaling and rotation).
    pub fn dare(&self) -> &DareSolution {
        &self.dare
    }
    /// Predicted states x₀..x_N of the last good solution (a forecast, never a command).
    pub fn predicted_states(&self) -> &[State] {
        &self.x_sol
    }
    /// Inputs u₀..u_{N−1} of the last good solution, stage-major (nu = 8 or 6 per stage).
    pub fn predicted_inputs(&self) -> &[f64] {
        &self.u_sol
    }
    /// Number of QP variables, rows and non-zeros of (P, A): the problem size.
    pub fn qp_size(&self) -> (usize, usize, usize, usize) {
        let d = &self.qp.data;
        (d.a.n, d.a.m, d.p.nzval.len(), d.a.nzval.len())
    }

    /// The input box of the last cycle (N for thrusters, N and N m for the wrench variant).
    pub fn input_bounds(&self) -> (&[f64], &[f64]) {
        (&self.lo, &self.hi)
    }

    /// Non-zeros of clarabel's KKT matrix and of its LDLᵀ factor.
    pub fn kkt_nnz(&self) -> (usize, usize) {
        self.qp.kkt_nnz()
    }

    /// The last cycle's QP and solution.
    pub fn qp_view(&self) -> QpView<'_> {
        let d = &self.qp.data;
        QpView {
            p_upper: &d.p,
            q: &d.q,
            a: &d.a,
            b: &d.b,
            n_eq: d.n_eq(),
            x: self.primal(),
            z: self.dual(),
            s: self.slack(),
        }
    }

    /// Switches the first solver between cycles. False (nothing changes) for `Riccati` when the
    /// QP's structure is one it cannot take.
    pub fn set_backend(&mut self, backend: Backend) -> bool {
        if backend == Backend::Riccati && self.ipm.is_none() {
            return false;
        }
        self.settings.solver.backend = backend;
        true
    }

    /// Which solver produced the last cycle's solution.
    pub fn solved_by(&self) -> Backend {
        self.solved_by
    }

    /// Where the QP's variables and dynamics rows are (for building a [`RiccatiIpm`] on
    /// [`QpView`] data, e.g. in cross-checks).
    pub fn stage_layout(&self) -> StageLayout {
        self.qp.data.stage_layout()
    }

    fn primal(&self) -> &[f64] {
        match (self.solved_by, &self.ipm) {
            (Backend::Riccati, Some(ipm)) => ipm.primal(),
            _ => self.qp.primal(),
        }
    }
    fn dual(&self) -> &[f64] {
        match (self.solved_by, &self.ipm) {
            (Backend::Riccati, Some(ipm)) => ipm.dual(),
            _ => self.qp.dual(),
        }
    }
    fn slack(&self) -> &[f64] {
        match (self.solved_by, &self.ipm) {
            (Backend::Riccati, Some(ipm)) => ipm.slack(),
            _ => self.qp.slack(),
        }
    }

    /// The Riccati backend first (warm-started from the shifted plan's inputs when configured);
    /// anything but `Solved` hands the QP to clarabel, whose report then carries both solves'
    /// time (the budget covers the pair).
    fn solve_qp(&mut self) -> QpReport {
        let mut spent_s = 0.0;
        let ipm = self
            .ipm
            .as_mut()
            .filter(|_| self.settings.solver.backend == Backend::Riccati);
        if let Some(ipm) = ipm {
            let d = &self.qp.data;
            let guess = if self.settings.solver.warm_start && self.sol_age.is_some() {
                for k in 0..self.settings.horizon {
                    let ui = d.u_index(k);
                    self.z_guess[ui..ui + self.nu]
                        .copy_from_slice(&self.u_bar[k * self.nu..(k + 1) * self.nu]);
                }
                Some(self.z_guess.as_slice())
            } else {
                None
            };
            let r = ipm.solve(&d.p, &d.q, &d.a, &d.b, guess);
            if r.status == QpStatus::Solved {
                self.solved_by = Backend::Riccati;
                return QpReport {
                    status: r.status,
                    solve_time_s: r.solve_time_s,
                    iterations: r.iterations,
                    obj_val: r.obj_val,
                };
            }
            self.stats.fast_failed += 1;
            spent_s = r.solve_time_s;
        }
        self.solved_by = Backend::Clarabel;
        let mut r = self.qp.solve();
        r.solve_time_s += spent_s;
        r
    }

    /// Writes the last cycle's QP with clarabel's own JSON writer. The numbers are handed to
    /// clarabel first: a cycle the Riccati backend solved never reached clarabel, whose copy would
    /// otherwise still hold the cycle before.
    pub fn save_qp_json(&mut self, path: &Path) -> std::io::Result<()> {
        self.qp.sync();
        self.qp.save_json(path)
    }

    /// Changes the real-time guards at run time: both backends' iteration cap and the time budget.
    /// Allocates (clarabel copies its settings): call between cycles, not inside one. Returns
    /// false (and changes nothing) for values the settings would reject. Every check is made
    /// before anything changes, so a rejected call leaves clarabel, the Riccati backend and the
    /// settings as they were.
    pub fn set_guards(&mut self, max_iter: u32, time_budget_s: f64) -> bool {
        if max_iter == 0 || !(time_budget_s > 0.0 && time_budget_s.is_finite()) {
            return false;
        }
        let mut settings = self.settings.clone();
        settings.solver.max_iter = max_iter;
        settings.time_budget_s = time_budget_s;
        let ipm_s = ipm_settings(&settings);
        if ipm_s.validate().is_err() || !self.qp.set_guards(max_iter, time_budget_s) {
            return false;
        }
        if let Some(ipm) = self.ipm.as_mut() {
            // validated above: cannot fail
            let _ = ipm.set_settings(ipm_s);
        }
        self.settings = settings;
        true
    }

    // ---- the cycle, piece by piece ----

    fn inputs_ok(
        &self,
        x_hat: &State,
        reference: &[RefPoint],
        limits: &ThrustLimits,
        u_prev: &Vector8,
    ) -> bool {
        let n = self.settings.horizon;
        reference.len() > n
            && x_hat.iter().all(|v| v.is_finite())
            && u_prev.iter().all(|v| v.is_finite())
            && reference[..=n]
                .iter()
                .all(|r| r.eta.iter().chain(r.nu.iter()).all(|v| v.is_finite()))
            && limits.max_forward_n.is_finite()
            && limits.max_reverse_n.is_finite()
            && limits.max_forward_n > 0.0
            && limits.max_reverse_n < 0.0
    }

    fn env(&self) -> Environment {
        self.observer.environment()
    }

    /// d̂ from last cycle's estimate under the wrench the thrusters delivered over the period (the
    /// lag model's mean, when modelled): [`DisturbanceObserver::update`].
    fn update_observer(&mut self, x_hat: &State, u_prev: &Vector8) {
        let Some(prev) = self.last_x_hat else {
            return;
        };
        let applied = self.b_thr * u_prev;
        // The model the plan flew with: the thrust plus the drag expected along last cycle's
        // reference, so that d̂ learns only what neither explains.
        let tau = match self.w_hat {
            Some(w) => self.stage.acting_wrench(&w, &applied),
            None => applied,
        } + self.tau_reference_drag[0];
        let (dt, integrator) = (self.settings.dt_s, self.settings.integrator);
        if self
            .observer
            .update(&self.vehicle, &prev, x_hat, &tau, dt, integrator)
        {
            self.stats.observer_saturated += 1;
        }
    }

    /// Each stage's holding wrench τ^s_k and the drag beyond the prediction's at its reference
    /// velocity, as much of that as the thrust box leaves room for: where the holding input with all
    /// of it would lie outside the box (a reference faster than the thrusters can follow, whose drag
    /// grows with its speed squared), the term is scaled down until it does not, and the plan falls
    /// back to the prediction's own drag. Without that bound a runaway reference's drag pulled every
    /// input to the box and turned the vehicle (the bench's saturation scenario: yaw 0.7 -> 25 deg
    /// RMS). The holding wrench depends on the reference's velocity, acceleration, roll and pitch
    /// only, so the leash and the yaw unwrapping of `references` leave it as it is.
    fn reference_wrenches(&mut self, reference: &[RefPoint]) {
        let n = self.settings.horizon;
        let dt = self.settings.dt_s;
        // `inputs_ok` has checked that the reference holds N + 1 samples
        for k in 0..=n {
            let r = &reference[k];
            // ν̇_ref by a forward difference (the last sample repeats the one before)
            let nu_dot = if k < n {
                (reference[k + 1].nu - r.nu) / dt
            } else {
                (r.nu - reference[k - 1].nu) / dt
            };
            let extra = self.reference_drag.wrench(&r.nu);
            // the holding wrench without the extra drag, which the thrusters must add to it
            let base = self.holding_wrench(&model::state(&r.nu, &r.eta), &nu_dot);
            let scale = self.room_in_box(&base, &(-extra));
            self.tau_reference_drag[k] = extra * scale;
            self.tau_ref[k] = base - self.tau_reference_drag[k];
        }
    }

    /// The largest s in [0, 1] for which the input of `base + s·add` stays within the thrust box
    /// (or moves no farther beyond a bound than the input of `base` already is).
    fn room_in_box(&self, base: &Vector6<f64>, add: &Vector6<f64>) -> f64 {
        let mut s = 1.0_f64;
        for i in 0..self.nu {
            let (a, b) = match self.settings.variant {
                settings::Variant::Thrusters => (
                    (self.b_pinv.row(i) * base)[0],
                    (self.b_pinv.row(i) * add)[0],
                ),
                settings::Variant::Wrench => (base[i], add[i]),
            };
            let (lo, hi) = (self.lo[i].min(a), self.hi[i].max(a));
            if b > 0.0 {
                s = s.min((hi - a) / b);
            } else if b < 0.0 {
                s = s.min((lo - a) / b);
            }
        }
        if s.is_finite() {
            s.clamp(0.0, 1.0)
        } else {
            0.0
        }
    }

    /// ŵ ← a ŵ + (1 − a) B u_prev: the delivered wrench now, from the forces applied over the last
    /// period (on the first cycle, or without lag, the applied wrench itself).
    fn update_delivered_wrench(&mut self, u_prev: &Vector8) {
        let applied = self.b_thr * u_prev;
        self.w_hat = Some(match (self.w_hat, &self.stage.lag) {
            (Some(w), Some(lag)) => lag.next(&w, &applied),
            _ => applied,
        });
    }

    /// Box limits, rate limits and u₋₁ in input space.
    fn set_limits(&mut self, limits: &ThrustLimits, u_prev: &Vector8) {
        let du_n = self.settings.thrust_rate_limit_n_per_s.unwrap_or(0.0) * self.settings.dt_s;
        match self.settings.variant {
            settings::Variant::Thrusters => {
                for i in 0..8 {
                    self.lo[i] = limits.max_reverse_n;
                    self.hi[i] = limits.max_forward_n;
                    self.du[i] = du_n;
                    // u_prev outside the present box (voltage sag, another controller) would make
                    // box ∩ rate empty; the rate limit is taken from its projection onto the box.
                    self.u_prev_in[i] = u_prev[i].clamp(limits.max_reverse_n, limits.max_forward_n);
                }
            }
            settings::Variant::Wrench => {
                let f_sym = limits.max_forward_n.min(-limits.max_reverse_n);
                let tau_prev = self.b_thr * u_prev;
                for i in 0..6 {
                    let t = f_sym * self.wrench_box[i];
                    self.lo[i] = -t;
                    self.hi[i] = t;
                    self.du[i] = du_n * self.wrench_box[i];
                    self.u_prev_in[i] = tau_prev[i].clamp(-t, t);
                }
            }
        }
    }

    /// τ with which the model at x has ν̇ = `nu_dot`: τ = M (ν̇ − f_ν(x, 0)).
    fn holding_wrench(&self, x: &State, nu_dot: &Vector6<f64>) -> Vector6<f64> {
        let f0 = self.vehicle.xdot(x, &Vector6::zeros(), &self.env());
        self.vehicle.m * (nu_dot - f0.fixed_rows::<6>(0))
    }

    fn write_input_of_wrench(&mut self, buf: Buf, k: usize, tau: &Vector6<f64>) {
        let nu = self.nu;
        let target = match buf {
            Buf::Nominal => &mut self.u_bar[k * nu..(k + 1) * nu],
            Buf::Reference => &mut self.u_ref[k * nu..(k + 1) * nu],
        };
        match self.settings.variant {
            settings::Variant::Thrusters => {
                target.copy_from_slice((self.b_pinv * tau).as_slice());
            }
            settings::Variant::Wrench => target.copy_from_slice(tau.as_slice()),
        }
    }

    /// ū_k: the stored solution shifted by its age, or the trim inputs that hold x̂'s attitude.
    fn nominal_inputs(&mut self, x_hat: &State) {
        let n = self.settings.horizon;
        let nu = self.nu;
        match self.sol_age {
            Some(age) if age < n => {
                for k in 0..n {
                    let src = (k + age).min(n - 1);
                    for i in 0..nu {
                        self.u_bar[k * nu + i] = self.u_sol[src * nu + i];
                    }
                }
            }
            _ => {
                let mut x_rest = *x_hat;
                x_rest.fixed_rows_mut::<6>(0).fill(0.0);
                let tau = self.holding_wrench(&x_rest, &Vector6::zeros());
                for k in 0..n {
                    self.write_input_of_wrench(Buf::Nominal, k, &tau);
                }
            }
        }
    }

    /// Nominal rollout, Jacobians and affine residuals. False when anything is non-finite.
    fn linearise(&mut self, x_hat: &State) -> bool {
        let n = self.settings.horizon;
        let (nx, nu) = (self.nx, self.nu);
        let dt = self.settings.dt_s;
        let env = self.env();
        let w_hat = self.w_hat.unwrap_or_else(Vector6::zeros);
        self.x_bar[0] = *x_hat;
        self.w_bar[0] = w_hat;
        self.x0[..NX_BODY].copy_from_slice(x_hat.as_slice());
        if nx > NX_BODY {
            self.x0[NX_BODY..].copy_from_slice(w_hat.as_slice());
        }
        let mut finite = true;
        for k in 0..n {
            let kind = self.stage.kind(k);
            let cmd = self.stage.command_wrench(&self.u_bar[k * nu..(k + 1) * nu]);
            let tau = self.stage.acting_wrench_of(kind, &self.w_bar[k], &cmd);
            let x = self.x_bar[k];
            let method = self.settings.integrator_at(k);
            // one pass: x̄⁺ and its Jacobians share the integrator's stage evaluations
            // the reference drag is a known wrench: in x̄⁺ and so in c, not in the Jacobians
            let tau_all = tau + self.tau_reference_drag[k];
            let (next, a, b_tau) = self
                .vehicle
                .step_with_jacobians(&x, &tau_all, &env, dt, method);
            self.stage.compose(
                kind,
                &a,
                &b_tau,
                &mut self.a_k[k * nx * nx..(k + 1) * nx * nx],
                &mut self.b_k[k * nx * nu..(k + 1) * nx * nu],
            );
            // c = x̄⁺ − A x̄ − B^τ τ̄ (the lag rows are linear: no residual)
            let c = next - a * x - b_tau * tau;
            // a NaN or ±∞ anywhere makes the sum non-finite (one pass, no branches per entry)
            finite &= (a.sum() + b_tau.sum() + c.sum()).is_finite();
            self.c_k[k * nx..k * nx + NX_BODY].copy_from_slice(c.as_slice());
            self.x_bar[k + 1] = next;
            // beyond the lag stages w̄ is not a state; it tracks the command (instantaneous thrust)
            self.w_bar[k + 1] = match (&self.stage.lag, kind) {
                (Some(lag), StageKind::Lag) => lag.next(&self.w_bar[k], &cmd),
                _ => cmd,
            };
        }
        finite
    }

    /// State references (angles unwrapped onto the nominal trajectory, positions leashed), the lag
    /// state's reference (the holding wrenches of `reference_wrenches`) and the holding inputs.
    fn references(&mut self, reference: &[RefPoint]) {
        let n = self.settings.horizon;
        let nx = self.nx;
        let leash_m = self.settings.reference_leash_m;
        let leash_yaw_rad = self.settings.reference_leash_yaw_rad;
        for (k, r) in reference.iter().take(n + 1).enumerate() {
            let mut eta = r.eta;
            for i in 3..6 {
                let nominal = self.x_bar[k][6 + i];
                eta[i] = nominal + model::wrap_pi(eta[i] - nominal);
            }
            // The leash: a reference the vehicle cannot follow (far away, or turning faster than
            // it can) is pulled to within a bounded distance of the nominal prediction, so a huge
            // position error cannot buy thrust by yawing or tilting the vehicle.
            if leash_m > 0.0 {
                let p_nom = self.x_bar[k].fixed_rows::<3>(6).into_owned();
                let dp = eta.fixed_rows::<3>(0) - p_nom;
                let d = dp.norm();
                if d > leash_m {
                    eta.fixed_rows_mut::<3>(0)
                        .copy_from(&(p_nom + dp * (leash_m / d)));
                }
            }
            if leash_yaw_rad > 0.0 {
                let psi_nom = self.x_bar[k][11];
                eta[5] = psi_nom + (eta[5] - psi_nom).clamp(-leash_yaw_rad, leash_yaw_rad);
            }
            let x_r = model::state(&r.nu, &eta);
            let row = &mut self.x_ref[k * nx..(k + 1) * nx];
            row[..NX_BODY].copy_from_slice(x_r.as_slice());
            if nx > NX_BODY {
                row[NX_BODY..].copy_from_slice(self.tau_ref[k].as_slice());
            }
        }
        for k in 0..n {
            let tau = self.reference_command(k);
            self.write_input_of_wrench(Buf::Reference, k, &tau);
        }
    }

    /// The command whose lagged thrust follows the holding wrenches: on a stage that carries the lag
    /// (w⁺ = a w + (1 − a) u), u_k = τ^s_k + (τ^s_{k+1} − τ^s_k) / (1 − a), the lead that makes w_{k+1}
    /// = τ^s_{k+1}; beyond, thrust is instantaneous and u_k = τ^s_k.
    fn reference_command(&self, k: usize) -> Vector6<f64> {
        let tau = self.tau_ref[k];
        match (&self.stage.lag, self.stage.kind(k)) {
            (Some(lag), StageKind::Lag) => tau + (self.tau_ref[k + 1] - tau) / (1.0 - lag.a),
            _ => tau,
        }
    }

    /// Writes this cycle's numbers into the fixed-pattern QP: stage dynamics, limits, the terminal
    /// weight rotated to the terminal reference yaw, the linear cost.
    fn load_qp(&mut self) {
        let n = self.settings.horizon;
        let (nx, nu) = (self.nx, self.nu);
        let mut misses = 0;
        for k in 0..n {
            misses += self.qp.data.set_stage(
                k,
                &self.a_k[k * nx * nx..(k + 1) * nx * nx],
                &self.b_k[k * nx * nu..(k + 1) * nx * nu],
                &self.c_k[k * nx..(k + 1) * nx],
                &self.x0,
            );
        }
        self.stats.pattern_misses += misses as u64;
        self.qp
            .data
            .set_bounds(&self.lo, &self.hi, &self.du, &self.u_prev_in);
        self.qp.data.set_terminal_yaw(self.x_ref[n * nx + 11]);
        self.qp.mark_p_changed();
        self.qp
            .data
            .set_tracking(&self.x_ref, &self.u_ref, &self.u_prev_in);
    }

    /// Uses the stored solution (shifted by its age) or tells the caller to fall back.
    fn recover(&mut self, reason: FailReason, report: QpReport) -> MpcOutcome {
        let n = self.settings.horizon;
        if let Some(age) = self.sol_age {
            if age < n {
                if let Some(out) = self.output_from_stored(age) {
                    self.stats.shifted += 1;
                    return MpcOutcome {
                        command: MpcCommand::Shifted {
                            output: out,
                            age,
                            reason,
                        },
                        report,
                    };
                }
            }
        }
        self.sol_age = None;
        self.stats.fallbacks += 1;
        MpcOutcome {
            command: MpcCommand::Fallback(reason),
            report,
        }
    }

    /// Stage `k` of the stored solution, clipped to the present box and rate limits, as an output.
    fn output_from_stored(&self, k: usize) -> Option<ControlOutput> {
        let nu = self.nu;
        let mut u = [0.0; 8];
        let rate = self.settings.thrust_rate_limit_n_per_s.is_some();
        for (i, ui) in u.iter_mut().enumerate().take(nu) {
            let mut v = self.u_sol[k * nu + i];
            if rate {
                v = v.clamp(
                    self.u_prev_in[i] - self.du[i],
                    self.u_prev_in[i] + self.du[i],
                );
            }
            // the box last: never beyond the limits, even by the solver's tolerance
            *ui = v.clamp(self.lo[i], self.hi[i]);
        }
        let out = match self.settings.variant {
            settings::Variant::Thrusters => {
                let f = Vector8::from_column_slice(&u);
                ControlOutput {
                    tau: self.b_thr * f,
                    forces_n: Some(f),
                }
            }
            settings::Variant::Wrench => ControlOutput {
                tau: Vector6::from_column_slice(&u[..6]),
                forces_n: None,
            },
        };
        let finite = out.tau.iter().all(|v| v.is_finite())
            && out
                .forces_n
                .map_or(true, |f| f.iter().all(|v| v.is_finite()));
        finite.then_some(out)
    }
}

/// The Riccati backend's settings from the MPC's (shared tolerances, the time budget).
fn ipm_settings(s: &MpcSettings) -> IpmSettings {
    IpmSettings {
        tol_feas: s.solver.tol_feas,
        tol_gap_abs: s.solver.tol_gap_abs,
        tol_gap_rel: s.solver.tol_gap_rel,
        max_iter: s.solver.max_iter,
        max_step_fraction: s.solver.max_step_fraction,
        warm_start: s.solver.warm_start,
        time_budget_s: s.time_budget_s,
        ..IpmSettings::default()
    }
}

#[derive(Clone, Copy)]
enum Buf {
    Nominal,
    Reference,
}

fn not_run() -> QpReport {
    QpReport {
        status: QpStatus::NotRun,
        solve_time_s: 0.0,
        iterations: 0,
        obj_val: f64::NAN,
    }
}

/// Shape w of the largest box |τ_i| ≤ f·w_i (for any symmetric thrust bound f) whose image under
/// B⁺ stays within ±f: with m_i = max_j |B⁺_ji| (the single-DOF capacity is f/m_i), the box
/// f·α/m_i is feasible for every thruster j when α = min_j 1 / Σ_i |B⁺_ji|/m_i. Conservative: the
/// attainable wrench set is a zonotope that contains this box.
fn conservative_box_shape(b_pinv: &Matrix8x6) -> Vector6<f64> {
    let m = Vector6::from_fn(|i, _| {
        (0..8)
            .map(|j| b_pinv[(j, i)].abs())
            .fold(0.0_f64, f64::max)
            .max(1e-12)
    });
    let alpha = (0..8)
        .map(|j| {
            1.0 / (0..6)
                .map(|i| b_pinv[(j, i)].abs() / m[i])
                .sum::<f64>()
                .max(1e-12)
        })
        .fold(f64::INFINITY, f64::min);
    Vector6::from_fn(|i, _| alpha / m[i])
}
