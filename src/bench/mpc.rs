//! MPC cycle-time benchmark and QP export (`rovctl bench mpc`).
//!
//! [`timing`] runs the MPC in a representative closed loop against the model (same vehicle
//! parameters and thruster lag, a 0.2 m/s current the controller does not know, a moving reference: a 3 m circle
//! at 0.4 m/s with the yaw tangent to it, so ψ crosses ±π every lap, and a ±0.5 m depth wave) and
//! times each whole `Mpc::step` (observer, linearisation along the shifted solution, QP update,
//! solve) with a monotonic clock. The clock lives here, in the benchmark, not in the controller.
//!
//! [`export_qp`] runs the same loop into its first transient (thrust limits active) and writes that
//! cycle's QP with clarabel's own JSON writer, plus `<path>.solution.json`.
//!
//! What the structure and settings work bought (N = 20, CPU time per cycle of this loop on the
//! shared 2-core development machine, so relative figures; clarabel's LDLᵀ factorisation is ~50 % of
//! the cycle and its triangular solves ~17 %, the model's linearisation ~7 %):
//! - one solver built once, `update_P/q/A/b` per cycle (presolve off): no ~1 ms set-up per cycle;
//! - iterative refinement off: ~30 % faster at the same u₀;
//! - A_k, B_k on their structural pattern instead of dense blocks: −12 % (RK4), −19 % (Euler);
//! - Δu terms (R_Δ and slew rows) on the first 5 stages instead of all 20: −20 % (every Δu row couples
//!   one stage's inputs to the next and widens the factorisation's fronts from ~12 to ~20);
//! - tolerance 1e-5 instead of 1e-6, `max_step_fraction` 0.995: ~3 instead of ~5 iterations, u₀
//!   within 0.06 N (mean) of a 1e-10 re-solve;
//! - dense condensing was not pursued (measured 5× slower in the crate notes);
//! - the thrusters' lag in the model (6 more states per stage) is not optional: against a plant
//!   whose thrust lags by 0.15 s an MPC without it chatters at the sampling rate (tests/mpc.rs);
//!   taking the within-step mean of the lag as its start value saves 16 % of its cost. Carrying the
//!   lag state only over the first 8 stages (`thruster_lag_stages`, instantaneous thrust beyond)
//!   and linearising stages ≥ 4 with Euler (`integrator_stages`), plus one `step_with_jacobians`
//!   pass per stage and cheaper pattern checks: −26 % instructions per cycle at N = 20 (callgrind,
//!   budget lifted: 16.1 M → 11.8 M; the factorisation 8.6 M → 6.4 M), about −20 % to −25 % wall
//!   time in interleaved runs (1.9 → ~1.5 ms median). At N = 40: 32.0 M → 20.3 M instructions
//!   (−37 %), and the long solves shrink (iterations max 13 → 7). The closed-loop bench is unchanged within ±3 % (both plants);
//!   L = 6 already limit-cycles against the Wu 2018 plant.
//!
//! Not reached: issue #3's median ≤ 1 ms at N = 20. What remains is clarabel itself (factorisation
//! ~55 %, triangular solves ~13 %, bookkeeping ~25 %, ~4 factorisations per cycle); even the
//! smallest honest model (no lag, Euler) was 1.08 ms. Measured and not pursued: clarabel's AMD is
//! the best ordering found (stage-wise orderings give 2-3× the fill), the `faer` direct solver
//! and LTO gain < 5 %, looser tolerances save no time.
//!
//! Issue 13's structure-exploiting solver (`control::mpc::riccati_ipm`, the default backend,
//! warm-started) reaches it: N = 20 median 0.34 ms, p99 0.70 ms, 4.4× faster than clarabel in the
//! same lockstep run; 3.7 M instead of 14.6 M instructions per cycle (README "MPC cycle time").
//!
//! Time the cycle with the budget in mind: under `valgrind` every solve is over the 10 ms budget
//! and is stopped after its first iteration, so compare instruction counts with a settings file
//! whose `deadline.time_budget_s` is lifted (e.g. 1.0).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use nalgebra::{Vector3, Vector6};

use crate::actuation::{self, Matrix6x8, ThrustLimits, Vector8};
use crate::config;
use crate::control::mpc::{Backend, Mpc, MpcSettings, QpReport, QpStatus};
use crate::control::RefPoint;
use crate::model::{self, Environment, Integrator, State, Vehicle};

/// What [`timing`] runs.
#[derive(Debug, Clone)]
pub struct TimingOptions {
    /// Timed cycles per horizon (≥ 1000 for stable percentiles).
    pub cycles: usize,
    pub horizons: Vec<usize>,
    /// Battery voltage for the T200 limits (V).
    pub voltage_v: f64,
    /// MPC settings file (`None`: the embedded `mpc.toml`); the horizon is overridden per run.
    pub mpc_config: Option<PathBuf>,
    /// Vehicle file for controller and plant (`None`: the embedded default).
    pub vehicle: Option<PathBuf>,
    /// Thruster file (`None`: the embedded `thrusters.toml`).
    pub actuation: Option<PathBuf>,
}

impl Default for TimingOptions {
    fn default() -> Self {
        Self {
            cycles: 1000,
            horizons: vec![10, 20, 40],
            voltage_v: 16.0,
            mpc_config: None,
            vehicle: None,
            actuation: None,
        }
    }
}

/// Cycle time of one horizon and backend.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TimingResult {
    pub horizon: usize,
    pub backend: Backend,
    pub median_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
    pub iterations_median: f64,
    /// The most interior-point iterations of one solve (the long solves behind the p99).
    pub iterations_max: f64,
    /// Cycles without a fresh solution (late or not converged: shifted or fallback).
    pub not_fresh: u64,
    /// Riccati solves handed to clarabel (0 for the clarabel backend).
    pub fast_failed: u64,
    /// Median of this backend's cycle time over the clarabel backend's in the same run (1 for
    /// clarabel itself).
    pub median_vs_clarabel: f64,
}

/// `{"results": [...]}` as printed by `rovctl bench mpc --json`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TimingReport {
    pub results: Vec<TimingResult>,
}

/// The closed loop both entry points run.
struct Loop {
    plant: Vehicle,
    mpc: Mpc,
    b_thr: Matrix6x8,
    limits: ThrustLimits,
    x: State,
    u_prev: Vector8,
    /// Thrust the plant's thrusters deliver (lagging the command).
    f_delivered: Vector8,
    reference: Vec<RefPoint>,
    t_s: f64,
    current_ned: Vector3<f64>,
    fallbacks: u64,
    last_report: QpReport,
}

/// Plant RK4 sub-steps per control period.
const PLANT_SUBSTEPS: usize = 5;
const CIRCLE_RADIUS_M: f64 = 3.0;
const CIRCLE_SPEED_M_S: f64 = 0.4;
const DEPTH_M: f64 = 2.0;
const DEPTH_WAVE_M: f64 = 0.5;
const CURRENT_NORTH_M_S: f64 = 0.2;

impl Loop {
    fn new(
        settings: MpcSettings,
        vehicle: &Vehicle,
        b_thr: &Matrix6x8,
        limits: ThrustLimits,
    ) -> anyhow::Result<Self> {
        let n = settings.horizon;
        let mpc = Mpc::new(vehicle, b_thr, settings).context("building the MPC")?;
        let mut x = State::zeros();
        // start 1 m inside the circle and 1 m above the path, facing north
        x[6] = CIRCLE_RADIUS_M - 1.0;
        x[8] = DEPTH_M - 1.0;
        Ok(Self {
            plant: vehicle.clone(),
            mpc,
            b_thr: *b_thr,
            limits,
            x,
            u_prev: Vector8::zeros(),
            f_delivered: Vector8::zeros(),
            reference: vec![RefPoint::default(); n + 1],
            t_s: 0.0,
            current_ned: Vector3::new(CURRENT_NORTH_M_S, 0.0, 0.0),
            fallbacks: 0,
            last_report: QpReport {
                status: QpStatus::NotRun,
                solve_time_s: 0.0,
                iterations: 0,
                obj_val: f64::NAN,
            },
        })
    }

    /// Circle about the origin (NED: x north, y east), yaw tangent to it, depth wave at twice the
    /// lap frequency; ν_ref is the body velocity of a level vehicle on the path.
    fn fill_reference(&mut self) {
        let dt = self.mpc.settings().dt_s;
        let omega = CIRCLE_SPEED_M_S / CIRCLE_RADIUS_M;
        for (k, r) in self.reference.iter_mut().enumerate() {
            let t = self.t_s + k as f64 * dt;
            let a = omega * t;
            let psi = a + std::f64::consts::FRAC_PI_2;
            let z = DEPTH_M + DEPTH_WAVE_M * (2.0 * a).sin();
            let z_dot = DEPTH_WAVE_M * 2.0 * omega * (2.0 * a).cos();
            r.eta = Vector6::new(
                CIRCLE_RADIUS_M * a.cos(),
                CIRCLE_RADIUS_M * a.sin(),
                z,
                0.0,
                0.0,
                model::wrap_pi(psi),
            );
            r.nu = Vector6::new(CIRCLE_SPEED_M_S, 0.0, z_dot, 0.0, 0.0, omega);
        }
    }

    /// The controller's part of a period (what the benchmark times).
    fn control(&mut self) {
        let mut x_hat = self.x;
        x_hat[11] = model::wrap_pi(x_hat[11]); // an estimator reports a wrapped yaw
        let outcome = self
            .mpc
            .step(&x_hat, &self.reference, &self.limits, &self.u_prev);
        self.last_report = outcome.report;
        match outcome.output() {
            Some(out) => {
                self.u_prev = match out.forces_n {
                    Some(f) => f,
                    None => self.pinv_forces(&out.tau),
                }
            }
            // a stand-in for the PID fallback: hold the last forces
            None => self.fallbacks += 1,
        }
    }

    /// The wrench variant's box is conservative, so B⁺τ is within the limits (clipped for safety).
    fn pinv_forces(&self, tau: &Vector6<f64>) -> Vector8 {
        let b = self.b_thr;
        let f = (b * b.transpose())
            .try_inverse()
            .map(|inv| b.transpose() * inv * tau)
            .unwrap_or_else(Vector8::zeros);
        f.map(|v| v.clamp(self.limits.max_reverse_n, self.limits.max_forward_n))
    }

    /// The plant over one period, with a current in NED the controller does not know and the
    /// thrusters' first-order lag (the time constant the MPC models).
    fn advance_plant(&mut self) {
        let dt = self.mpc.settings().dt_s;
        let lag_s = self.mpc.settings().thruster_lag_s;
        let h = dt / PLANT_SUBSTEPS as f64;
        for _ in 0..PLANT_SUBSTEPS {
            if lag_s > 0.0 {
                self.f_delivered += (self.u_prev - self.f_delivered) * (1.0 - (-h / lag_s).exp());
            } else {
                self.f_delivered = self.u_prev;
            }
            let env = Environment {
                nu_c: model::current_body(&model::eta(&self.x), &self.current_ned),
                tau_ext: Vector6::zeros(),
            };
            let tau = self.b_thr * self.f_delivered;
            self.x = self.plant.step(&self.x, &tau, &env, h, Integrator::Rk4);
        }
        self.t_s += dt;
    }

    fn cycle(&mut self) {
        self.fill_reference();
        self.control();
        self.advance_plant();
    }
}

struct Setup {
    vehicle: Vehicle,
    b_thr: Matrix6x8,
    limits: ThrustLimits,
    settings: MpcSettings,
}

fn setup(
    mpc_config: Option<&Path>,
    vehicle: Option<&Path>,
    actuation_cfg: Option<&Path>,
    voltage_v: f64,
) -> anyhow::Result<Setup> {
    let params = config::vehicle::load(vehicle)?;
    let vehicle = Vehicle::new(params).context("vehicle parameters")?;
    let act = config::actuation::load(actuation_cfg)?;
    let b_thr = actuation::thruster_matrix(&act.geometry);
    let limits = act.curves.limits(voltage_v);
    let settings = config::mpc::load(mpc_config)?;
    Ok(Setup {
        vehicle,
        b_thr,
        limits,
        settings,
    })
}

/// Times `opts.cycles` closed-loop cycles for each horizon and both backends: the whole
/// `Mpc::step` (observer, linearisation, QP update, solve). The two backends run the same closed
/// loop in lockstep, alternating which goes first each cycle, so both see the same machine load.
pub fn timing(opts: &TimingOptions) -> anyhow::Result<Vec<TimingResult>> {
    anyhow::ensure!(opts.cycles >= 1, "cycles must be at least 1");
    let s = setup(
        opts.mpc_config.as_deref(),
        opts.vehicle.as_deref(),
        opts.actuation.as_deref(),
        opts.voltage_v,
    )?;
    let mut results = Vec::with_capacity(2 * opts.horizons.len());
    for &horizon in &opts.horizons {
        let mut loops = Vec::with_capacity(2);
        for backend in [Backend::Riccati, Backend::Clarabel] {
            let mut settings = s.settings.clone();
            settings.horizon = horizon;
            settings.rate_stages = settings.rate_stages.min(horizon);
            settings.solver.backend = backend;
            loops.push(Timed::new(
                Loop::new(settings, &s.vehicle, &s.b_thr, s.limits)?,
                opts.cycles,
            ));
        }
        for c in 0..opts.cycles {
            let order: [usize; 2] = if c % 2 == 0 { [0, 1] } else { [1, 0] };
            for i in order {
                loops[i].cycle();
            }
        }
        let clarabel_median = loops[1].result(horizon, f64::NAN).median_ms;
        for t in &mut loops {
            results.push(t.result(horizon, clarabel_median));
        }
    }
    Ok(results)
}

/// One backend's loop and its timings.
struct Timed {
    lp: Loop,
    times_ms: Vec<f64>,
    iterations: Vec<f64>,
}

impl Timed {
    fn new(lp: Loop, cycles: usize) -> Self {
        Self {
            lp,
            times_ms: Vec::with_capacity(cycles),
            iterations: Vec::with_capacity(cycles),
        }
    }

    fn cycle(&mut self) {
        self.lp.fill_reference();
        let start = Instant::now();
        self.lp.control();
        self.times_ms.push(start.elapsed().as_secs_f64() * 1e3);
        self.iterations
            .push(f64::from(self.lp.last_report.iterations));
        self.lp.advance_plant();
    }

    fn result(&mut self, horizon: usize, clarabel_median_ms: f64) -> TimingResult {
        let stats = *self.lp.mpc.stats();
        let backend = self.lp.mpc.settings().solver.backend;
        if stats.fresh < stats.cycles {
            tracing::warn!(
                horizon,
                backend = backend.as_str(),
                cycles = stats.cycles,
                fresh = stats.fresh,
                shifted = stats.shifted,
                fallbacks = stats.fallbacks,
                "not every MPC cycle produced a fresh solution"
            );
        }
        let median_ms = percentile(&mut self.times_ms, 50.0);
        TimingResult {
            horizon,
            backend,
            median_ms,
            p99_ms: percentile(&mut self.times_ms, 99.0),
            max_ms: self.times_ms.iter().copied().fold(0.0, f64::max),
            iterations_median: percentile(&mut self.iterations, 50.0),
            iterations_max: self.iterations.iter().copied().fold(0.0, f64::max),
            not_fresh: stats.cycles - stats.fresh,
            fast_failed: stats.fast_failed,
            median_vs_clarabel: if backend == Backend::Clarabel {
                1.0
            } else {
                median_ms / clarabel_median_ms
            },
        }
    }
}

/// Writes one cycle's QP (clarabel JSON, `SolverJSONReadWrite::save_to_file`) to `path` and
/// `<path>.solution.json` beside it: `{"x", "obj_val", "status"}` plus the duals `"z"` and slacks
/// `"s"` for KKT checks.
///
/// `backend`: the solver of the exported cycle (`None`: the configured one); the cycles before it
/// run the configured backend, so the exported QP is the same whichever is asked for.
/// `solution.json` says which solved it (`"backend"`).
pub fn export_qp(path: &Path, backend: Option<Backend>) -> anyhow::Result<()> {
    let s = setup(None, None, None, 16.0)?;
    let mut lp = Loop::new(s.settings, &s.vehicle, &s.b_thr, s.limits)?;
    // The export is about the problem, not the clock: the real-time guards (time budget, iteration
    // cap) are lifted to their largest valid values for every cycle of this run, so a loaded
    // machine can neither make a solve late nor stop one early, and the exported cycle (and the
    // state that leads to it) is the same on every run.
    anyhow::ensure!(
        lp.mpc.set_guards(EXPORT_MAX_ITER, EXPORT_TIME_BUDGET_S),
        "could not lift the MPC's real-time guards for the export"
    );
    // a few cycles into the start-up transient, where thrust limits are active
    for _ in 0..10 {
        lp.cycle();
    }
    if let Some(b) = backend {
        anyhow::ensure!(
            lp.mpc.set_backend(b),
            "backend {} cannot take this QP",
            b.as_str()
        );
    }
    lp.fill_reference();
    lp.control();
    let report = lp.last_report;
    lp.mpc
        .save_qp_json(path)
        .with_context(|| format!("writing {}", path.display()))?;
    let view = lp.mpc.qp_view();
    let solution = serde_json::json!({
        "x": view.x,
        "obj_val": report.obj_val,
        "status": report.status.as_str(),
        "backend": lp.mpc.solved_by().as_str(),
        "z": view.z,
        "s": view.s,
    });
    let sol_path = solution_path(path);
    std::fs::write(&sol_path, serde_json::to_string(&solution)?)
        .with_context(|| format!("writing {}", sol_path.display()))?;
    Ok(())
}

/// Real-time guards during `export_qp`: the largest values `MpcSettings::validate` accepts.
const EXPORT_MAX_ITER: u32 = 1000;
const EXPORT_TIME_BUDGET_S: f64 = 1.0;

/// `<path>.solution.json`.
pub fn solution_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(".solution.json");
    PathBuf::from(s)
}

/// Nearest-rank percentile (sorts `v`).
fn percentile(v: &mut [f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let rank = ((p / 100.0) * v.len() as f64).ceil() as usize;
    v[rank.clamp(1, v.len()) - 1]
}
