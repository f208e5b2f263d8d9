//! `rovctl bench`: the controllers against the model, in process, faster than real time.
//!
//! Every scenario × controller pair is one closed-loop run ([`closed_loop`]): the controller at the
//! control rate (20 Hz) sees the true state plus sensor noise; the plant (possibly another parameter set
//! than the controller's) is integrated with RK4 at the plant rate (200 Hz), behind the real T200 chain
//! and a first-order thruster lag, in a constant current. Each run yields the [`metrics::Metrics`]; the
//! report prints them as a table or JSON and draws PNG plots (feature `plots`).
//!
//! Plants: the bench's own (`[plant]` and `--plant-vehicle`), or with `--grid` every point of the
//! robustness grid ([`grid`], `[grid]` in bench.toml): plant-side variations the controllers do not
//! know (vehicle file, mass scale, no added mass, thruster lag, battery, the plant's thruster curve and
//! effectiveness from [`crate::sim::thrusters`], and the `ardusub` sensor mode, which reuses the built-in
//! simulator's sensor models, the daemon's telemetry decoder and rovctl's estimator:
//! [`ardusub_sensors`]). Smoothness ([`smoothness`]) and the limit-cycle detector ([`limit_cycle`]) are
//! defined once and also used by the demo's summary.
//!
//! Controllers: `pid-design-note` (the design note's Table 2 gains, no feed-forward), `pid` (gains by
//! pole placement on the controller's model, feed-forward on), `mpc` (falls back to `pid`) and
//! `mpc-no-observer` (the MPC with its disturbance estimate off; by default only in station keeping, to
//! show what offset-free buys). Runs are independent and are spread over worker threads; each scenario
//! uses the same noise sequence for every controller. The MPC's deadline is wall-clock time, so a busy
//! machine shows up as late solves and fallbacks.

pub mod ardusub_sensors;
pub mod closed_loop;
pub mod grid;
pub mod limit_cycle;
pub mod margins;
pub mod metrics;
pub mod mpc;
#[cfg(feature = "plots")]
pub mod plot;
pub mod progress;
pub mod report;
pub mod scenario;
pub mod smoothness;

use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use anyhow::Context;

use crate::actuation::{Actuation, Matrix6x8};
use crate::config::bench::{BenchConfig, GridPoint, PlantSettings, SensorMode};
use crate::config::control::ControlConfig;
use crate::control::mpc::{Mpc, MpcSettings};
use crate::control::pid::{Pid, PresetName};
use crate::model::{Vehicle, VehicleParams};
use ardusub_sensors::ArdusubSetup;
use closed_loop::{Controller, RunInputs};
use metrics::{MetricInputs, Metrics, Trace};
use scenario::{Scenario, ScenarioName};

/// Controller names as the command line and the JSON spell them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerName {
    /// PID with the design note's Table 2 gains, no feed-forward.
    PidDesignNote,
    /// PID with pole-placement gains and feed-forward.
    Pid,
    /// Real-time-iteration MPC (falls back to `pid`).
    Mpc,
    /// The MPC with its disturbance estimate switched off (shows what offset-free buys).
    MpcNoObserver,
}

impl ControllerName {
    /// The controllers of a default run.
    pub const ALL: [ControllerName; 3] = [
        ControllerName::PidDesignNote,
        ControllerName::Pid,
        ControllerName::Mpc,
    ];

    pub fn as_str(&self) -> &'static str {
        match self {
            ControllerName::PidDesignNote => "pid-design-note",
            ControllerName::Pid => "pid",
            ControllerName::Mpc => "mpc",
            ControllerName::MpcNoObserver => "mpc-no-observer",
        }
    }
}

/// The models and settings every run shares.
pub struct BenchInputs {
    /// The vehicle the controllers are designed on.
    pub controller_vehicle: Vehicle,
    /// The vehicle the plant integrates.
    pub plant_vehicle: Vehicle,
    /// The controllers' thrusters (allocation, T200 inversion, biasing).
    pub actuation: Actuation,
    /// The plant's thruster matrix: its own geometry and effectiveness (often the controllers' B; a
    /// different one when the controllers fly an identified or mistaken thruster file).
    pub plant_b: Matrix6x8,
    pub control: ControlConfig,
    pub bench: BenchConfig,
    pub mpc: MpcSettings,
}

/// What to run.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    pub scenarios: Vec<ScenarioName>,
    pub controllers: Vec<ControllerName>,
    /// Overrides every scenario's current speed (m/s).
    pub current_m_s: Option<f64>,
    /// Overrides every scenario's duration (s).
    pub duration_s: Option<f64>,
    pub seed: u64,
    /// Worker threads (≥ 1).
    pub jobs: usize,
    /// Draw a progress bar on stderr.
    pub progress: bool,
    /// Runs beyond scenarios × controllers (e.g. station keeping with the MPC's observer off).
    pub extra: Vec<(ScenarioName, ControllerName)>,
}

/// One plant the controllers run against: the bench's own (`[plant]`, `--plant-vehicle`) or a grid
/// point's.
#[derive(Debug, Clone)]
pub struct PlantCase {
    /// The grid point's name; `None` for the bench's own plant.
    pub name: Option<String>,
    pub vehicle: Vehicle,
    pub settings: PlantSettings,
    /// The plant's thruster matrix.
    pub b: Matrix6x8,
}

impl PlantCase {
    /// The bench's own plant.
    pub fn bench(inputs: &BenchInputs) -> Self {
        Self {
            name: None,
            vehicle: inputs.plant_vehicle.clone(),
            settings: inputs.bench.plant,
            b: inputs.plant_b,
        }
    }

    /// A grid point's plant: its vehicle (or the bench's plant vehicle), scaled, with its settings.
    pub fn grid(inputs: &BenchInputs, point: &GridPoint) -> anyhow::Result<Self> {
        let params = match &point.vehicle {
            Some(arg) => {
                vehicle_params(arg).with_context(|| format!("grid point {}", point.name))?
            }
            None => inputs.plant_vehicle.params.clone(),
        };
        let vehicle = Vehicle::new(scaled(&params, point.mass_scale, point.added_mass))
            .map_err(|e| anyhow::anyhow!("grid point {}: {e}", point.name))?;
        let design_b = inputs.plant_b;
        Ok(Self {
            name: Some(point.name.clone()),
            vehicle,
            settings: point.plant,
            b: if point.sitl_thruster_matrix {
                crate::sim::thrusters::sitl_thruster_matrix(&design_b)
            } else {
                design_b
            },
        })
    }
}

/// A vehicle file's parameters: a path, or `builtin:NAME` for an embedded one.
pub fn vehicle_params(arg: &str) -> Result<VehicleParams, crate::config::ConfigError> {
    match arg.strip_prefix("builtin:") {
        Some(name) => crate::config::vehicle::load_builtin(name),
        None => crate::config::vehicle::load(Some(std::path::Path::new(arg))),
    }
}

/// `params` with mass, inertia and added mass × `mass_scale` (added mass zero when `added_mass` is
/// false). Weight and buoyancy stay: the point varies what the thrust accelerates, not the trim.
pub fn scaled(params: &VehicleParams, mass_scale: f64, added_mass: bool) -> VehicleParams {
    let mut p = params.clone();
    p.mass_kg *= mass_scale;
    p.inertia_kg_m2 *= mass_scale;
    p.added_mass = if added_mass {
        p.added_mass * mass_scale
    } else {
        nalgebra::Matrix6::zeros()
    };
    p
}

/// One finished run.
#[derive(Debug, Clone)]
pub struct Run {
    /// The grid point (`None`: the bench's own plant).
    pub grid_point: Option<String>,
    pub scenario: ScenarioName,
    pub controller: ControllerName,
    pub metrics: Metrics,
    pub trace: Trace,
}

/// Runs every requested scenario × controller on the bench's own plant, in that order.
pub fn run(inputs: &BenchInputs, opts: &BenchOptions) -> anyhow::Result<Vec<Run>> {
    run_cases(inputs, &[PlantCase::bench(inputs)], opts)
}

/// Runs every plant case × scenario × controller (plus `opts.extra`), grouped by case then scenario.
pub fn run_cases(
    inputs: &BenchInputs,
    cases: &[PlantCase],
    opts: &BenchOptions,
) -> anyhow::Result<Vec<Run>> {
    let scenarios: Vec<Scenario> = opts
        .scenarios
        .iter()
        .map(|s| {
            Scenario::new(
                *s,
                &inputs.bench,
                &inputs.control.reference,
                opts.current_m_s,
                opts.duration_s,
            )
        })
        .collect();
    let ardusub = cases
        .iter()
        .any(|c| c.settings.sensors == SensorMode::Ardusub)
        .then(ArdusubSetup::builtin)
        .transpose()?;
    let jobs = job_list(cases.len(), &scenarios, opts);
    let total_cycles: usize = jobs
        .iter()
        .map(|j| closed_loop::cycles(&scenarios[j.scenario], &cases[j.case].settings))
        .sum();
    let progress = AtomicUsize::new(0);
    let next = AtomicUsize::new(0);
    let finished = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<anyhow::Result<Run>>>> =
        Mutex::new((0..jobs.len()).map(|_| None).collect());
    let workers = opts.jobs.clamp(1, jobs.len().max(1));
    let mut bar = progress::Bar::new(opts.progress, total_cycles, jobs.len());
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| loop {
                let j = next.fetch_add(1, Ordering::Relaxed);
                let Some(job) = jobs.get(j) else { break };
                let one = One {
                    case: &cases[job.case],
                    scenario: &scenarios[job.scenario],
                    controller: job.controller,
                    ardusub: ardusub.as_ref(),
                };
                let result = run_one(inputs, opts, &one, &progress);
                if let Ok(mut r) = results.lock() {
                    r[j] = Some(result);
                }
                finished.fetch_add(1, Ordering::Relaxed);
            });
        }
        while finished.load(Ordering::Relaxed) < jobs.len() {
            bar.draw(
                progress.load(Ordering::Relaxed),
                finished.load(Ordering::Relaxed),
            );
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
        bar.finish();
    });
    let results = results
        .into_inner()
        .map_err(|_| anyhow::anyhow!("a bench worker panicked"))?;
    results
        .into_iter()
        .map(|r| r.unwrap_or_else(|| Err(anyhow::anyhow!("a bench run did not finish"))))
        .collect()
}

/// One job: indices into the cases and scenarios, and the controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Job {
    case: usize,
    scenario: usize,
    controller: ControllerName,
}

/// Every case × scenario × controller plus the extra pairs, grouped by case then scenario.
fn job_list(n_cases: usize, scenarios: &[Scenario], opts: &BenchOptions) -> Vec<Job> {
    let mut jobs = Vec::new();
    for case in 0..n_cases {
        let mut per_case: Vec<Job> = (0..scenarios.len())
            .flat_map(|scenario| {
                opts.controllers.iter().map(move |c| Job {
                    case,
                    scenario,
                    controller: *c,
                })
            })
            .collect();
        for (s, c) in &opts.extra {
            if let Some(scenario) = opts.scenarios.iter().position(|x| x == s) {
                let job = Job {
                    case,
                    scenario,
                    controller: *c,
                };
                if !per_case.contains(&job) {
                    per_case.push(job);
                }
            }
        }
        // Keep a scenario's runs together in the report.
        per_case.sort_by_key(|j| j.scenario);
        jobs.extend(per_case);
    }
    jobs
}

/// What one run needs beyond the shared inputs.
struct One<'a> {
    case: &'a PlantCase,
    scenario: &'a Scenario,
    controller: ControllerName,
    ardusub: Option<&'a ArdusubSetup>,
}

fn run_one(
    inputs: &BenchInputs,
    opts: &BenchOptions,
    one: &One<'_>,
    progress: &AtomicUsize,
) -> anyhow::Result<Run> {
    let (sc, name) = (one.scenario, one.controller);
    let mut controller = controller(inputs, name)?;
    let plant = &one.case.settings;
    // Same noise for every controller in a scenario: the seed depends on the scenario only.
    let seed = opts.seed ^ (sc.name as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    let trace = closed_loop::run(
        &mut controller,
        &RunInputs {
            scenario: sc,
            plant: &one.case.vehicle,
            actuation: &inputs.actuation,
            plant_settings: plant,
            plant_b: &one.case.b,
            noise: &inputs.bench.noise,
            ardusub: one.ardusub,
            saturation_margin_n: inputs.bench.metrics.saturation_margin_n,
            seed,
            model: &inputs.controller_vehicle,
            effectiveness: inputs
                .mpc
                .effectiveness
                .enabled
                .then_some((inputs.mpc.effectiveness, inputs.mpc.thruster_lag_s)),
            progress,
        },
    )
    .with_context(|| {
        format!(
            "{}{} × {}",
            one.case
                .name
                .as_deref()
                .map_or(String::new(), |n| format!("{n}: ")),
            sc.name.as_str(),
            name.as_str()
        )
    })?;
    let goal = sc.waypoints.last().copied().unwrap_or(sc.start);
    let m = metrics::metrics(
        &trace,
        &MetricInputs {
            dt_s: 1.0 / plant.control_rate_hz,
            start: sc.start,
            goal,
            is_step: sc.is_step,
            settle_position_m: inputs.bench.metrics.settle_position_m,
            settle_yaw_rad: inputs.bench.metrics.settle_yaw_rad,
            limit_cycle: inputs.bench.metrics.limit_cycle,
            judged_samples: closed_loop::judged_cycles(sc, plant),
        },
    );
    Ok(Run {
        grid_point: one.case.name.clone(),
        scenario: sc.name,
        controller: name,
        metrics: m,
        trace,
    })
}

/// A fresh controller of kind `name` on the controller's vehicle.
fn controller(inputs: &BenchInputs, name: ControllerName) -> anyhow::Result<Controller> {
    let v = &inputs.controller_vehicle;
    let pid = |preset: PresetName| -> anyhow::Result<Pid> {
        let settings = inputs
            .control
            .pid
            .settings(preset, v)
            .with_context(|| format!("pid preset {}", preset.as_str()))?;
        Ok(Pid::new(v, settings))
    };
    let mpc = |observer: bool| -> anyhow::Result<Controller> {
        let mut settings = inputs.mpc.clone();
        settings.observer.enabled = observer;
        let mpc = Mpc::new(v, &inputs.actuation.allocator.b, settings).context("mpc")?;
        Ok(Controller::mpc(mpc, pid(PresetName::PolePlacement)?))
    };
    Ok(match name {
        ControllerName::PidDesignNote => Controller::Pid(Box::new(pid(PresetName::DesignNote)?)),
        ControllerName::Pid => Controller::Pid(Box::new(pid(PresetName::PolePlacement)?)),
        ControllerName::Mpc => mpc(true)?,
        ControllerName::MpcNoObserver => mpc(false)?,
    })
}

/// Where plots go by default.
pub fn default_out_dir() -> PathBuf {
    PathBuf::from("out/bench")
}
