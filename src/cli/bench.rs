//! `rovctl bench`: the closed-loop benchmark of the controllers against the model, in process.
//!
//! `rovctl bench` runs every scenario × controller (or those named with `--scenario`/`--controller`),
//! prints the metrics table (or `--json`) and writes PNG plots to `--out` (default `out/bench`).
//! `rovctl bench --grid [--grid-points NAMES]` runs the robustness grid (see `bench::grid`).
//! `rovctl bench --margins [--grid-points BASE]` measures gain and delay margins (see `bench::margins`).
//! `rovctl bench mpc` times the MPC cycle alone (see `bench::mpc`).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use rovctl::bench::scenario::ScenarioName;
use rovctl::bench::{self, BenchInputs, BenchOptions, ControllerName};
use rovctl::config::{self, ConfigError};
use rovctl::model::{Vehicle, VehicleParams};

#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct Args {
    #[command(subcommand)]
    command: Option<Sub>,
    /// Boxed: the flags are many, and `main`'s command enum should stay small.
    #[command(flatten)]
    run: Box<RunArgs>,
}

#[derive(clap::Subcommand)]
enum Sub {
    /// The MPC cycle alone (linearise + build + solve) for several horizons.
    Mpc(Box<MpcArgs>),
}

#[derive(clap::Args)]
struct RunArgs {
    /// Scenario to run (repeatable; default: all).
    #[arg(long, value_enum)]
    scenario: Vec<ScenarioName>,
    /// Controller to run (repeatable; default: all).
    #[arg(long, value_enum)]
    controller: Vec<ControllerName>,
    /// Current speed for every scenario (m/s, 0..3), replacing the configured one.
    #[arg(long, value_name = "M_S")]
    current: Option<f64>,
    /// Duration of every scenario (s, 1..3600), replacing the configured one.
    #[arg(long, value_name = "S")]
    duration: Option<f64>,
    /// Thruster first-order time constant of the PLANT (s, 0..2), replacing bench.toml's. The MPC's
    /// model keeps mpc.toml's `thruster_lag_s` (a controller's model need not equal the plant): give
    /// --mpc-thruster-lag the same value for a matched model.
    #[arg(long, value_name = "S")]
    thruster_lag: Option<f64>,
    /// Thruster lag the MPC MODELS in its prediction (s, 0..2; 0 = instantaneous thrust), replacing
    /// mpc.toml's `thruster_lag_s`. The plant's lag is --thruster-lag.
    #[arg(long, value_name = "S")]
    mpc_thruster_lag: Option<f64>,
    /// Time budget of one MPC solve (s, 0.001..10), replacing mpc.toml's `deadline.time_budget_s`. The
    /// budget is wall-clock time: on a loaded machine late solves fall back to the PID, so a large
    /// budget (e.g. 1) measures the controller rather than the machine's load.
    #[arg(long, value_name = "S")]
    mpc_time_budget: Option<f64>,
    /// Seed of the sensor noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Print `{"runs":[...]}` instead of the table.
    #[arg(long)]
    json: bool,
    /// Folder for the PNG plots.
    #[arg(long, value_name = "DIR", default_value = "out/bench")]
    out: PathBuf,
    /// Do not draw plots.
    #[arg(long)]
    no_plots: bool,
    /// Vehicle file the controllers are designed on (`builtin:NAME` for an embedded one; default: the
    /// embedded default vehicle).
    #[arg(long, value_name = "FILE")]
    vehicle: Option<String>,
    /// Vehicle file the plant integrates (default: the controller's).
    #[arg(long, value_name = "FILE")]
    plant_vehicle: Option<String>,
    /// Thruster file the controllers allocate with (default: the embedded thrusters.toml).
    #[arg(long, value_name = "FILE")]
    actuation: Option<PathBuf>,
    /// Thruster file of the PLANT: its geometry and per-thruster effectiveness (default: --actuation's).
    /// E.g. the controllers fly `rovctl identify`'s thruster file against the thrusters that made it.
    #[arg(long, value_name = "FILE")]
    plant_actuation: Option<PathBuf>,
    /// Controller settings (default: the embedded control.toml).
    #[arg(long, value_name = "FILE")]
    control: Option<PathBuf>,
    /// MPC settings (default: the embedded mpc.toml).
    #[arg(long, value_name = "FILE")]
    mpc_config: Option<PathBuf>,
    /// Bench settings: plant, noise, scenarios (default: the embedded bench.toml).
    #[arg(long, value_name = "FILE")]
    bench_config: Option<PathBuf>,
    /// Worker threads (default: the number of CPUs).
    #[arg(long, value_name = "N")]
    jobs: Option<usize>,
    /// No progress bar on stderr.
    #[arg(long)]
    quiet: bool,
    /// Run the robustness grid (bench.toml [grid]): every point × pid, mpc × station keeping, coupled
    /// step, survey (or those named with --scenario/--controller), then the worst case per controller
    /// and metric with the targets ([targets]) and PASS/FAIL.
    #[arg(long)]
    grid: bool,
    /// Grid points or sets to run (comma-separated, e.g. `nominal,sitl-like` or `ci`); implies --grid.
    #[arg(long, value_name = "NAMES", value_delimiter = ',')]
    grid_points: Vec<String>,
    /// Measure stability margins in closed loop (bench.toml [margins]): station keeping with the plant's
    /// thrust effectiveness walked up and down and a command delay added, rung by rung, until a limit
    /// cycle. The base plant is the grid point --grid-points names (default: nominal).
    #[arg(long, conflicts_with = "grid")]
    margins: bool,
}

#[derive(clap::Args)]
struct MpcArgs {
    /// Print `{"results":[...]}` instead of the table.
    #[arg(long)]
    json: bool,
    /// Write one cycle's QP (clarabel JSON) to FILE and its solution to FILE.solution.json, then exit.
    #[arg(long, value_name = "FILE")]
    export_qp: Option<PathBuf>,
    /// Solver whose solution --export-qp writes: riccati | clarabel (default: mpc.toml's
    /// `solver.backend`). Timing always runs both.
    #[arg(long, value_name = "NAME")]
    backend: Option<String>,
    /// Timed cycles per horizon (1000..1000000).
    #[arg(long, default_value_t = 1000)]
    cycles: usize,
    /// Horizon N to time (repeatable; default 10, 20, 40).
    #[arg(long, value_name = "N")]
    horizon: Vec<usize>,
    /// MPC settings (default: the embedded mpc.toml).
    #[arg(long, value_name = "FILE")]
    mpc_config: Option<PathBuf>,
    /// Vehicle file (default: the embedded default vehicle).
    #[arg(long, value_name = "FILE")]
    vehicle: Option<PathBuf>,
    /// Thruster file (default: the embedded thrusters.toml).
    #[arg(long, value_name = "FILE")]
    actuation: Option<PathBuf>,
}

pub fn run(args: Args) -> ExitCode {
    match args.command {
        Some(Sub::Mpc(m)) => run_mpc(&m),
        None => run_bench(&args.run),
    }
}

fn run_mpc(args: &MpcArgs) -> ExitCode {
    use rovctl::bench::mpc::{export_qp, solution_path, timing, TimingOptions, TimingReport};
    use rovctl::control::mpc::Backend;
    let backend = match args.backend.as_deref().map(|b| (b, Backend::parse(b))) {
        None => None,
        Some((_, Some(b))) => Some(b),
        Some((name, None)) => {
            return super::bad_input(format!(
                "--backend: unknown backend {name:?}; allowed: {}",
                Backend::NAMES.join(", ")
            ))
        }
    };
    if let Some(path) = &args.export_qp {
        return match export_qp(path, backend) {
            Ok(()) => {
                eprintln!(
                    "bench mpc: QP in {}, solution in {}",
                    path.display(),
                    solution_path(path).display()
                );
                ExitCode::SUCCESS
            }
            Err(e) => super::failure(e),
        };
    }
    if !(1000..=1_000_000).contains(&args.cycles) {
        return super::bad_input(format!(
            "--cycles: {} is outside the allowed range [1000, 1000000]",
            args.cycles
        ));
    }
    if let Some(n) = args.horizon.iter().find(|n| !(1..=200).contains(*n)) {
        return super::bad_input(format!(
            "--horizon: {n} is outside the allowed range [1, 200]"
        ));
    }
    let opts = TimingOptions {
        cycles: args.cycles,
        horizons: if args.horizon.is_empty() {
            TimingOptions::default().horizons
        } else {
            args.horizon.clone()
        },
        mpc_config: args.mpc_config.clone(),
        vehicle: args.vehicle.clone(),
        actuation: args.actuation.clone(),
        ..TimingOptions::default()
    };
    let results = match timing(&opts) {
        Ok(r) => r,
        Err(e) => return super::failure(e),
    };
    if args.json {
        match serde_json::to_string_pretty(&TimingReport { results }) {
            Ok(text) => println!("{text}"),
            Err(e) => return super::failure(e),
        }
    } else {
        println!(
            "MPC cycle (linearise + update + solve), {} cycles per horizon:",
            opts.cycles
        );
        println!(
            "{:>8} {:>9} {:>10} {:>10} {:>10} {:>14} {:>12}",
            "horizon", "backend", "median ms", "p99 ms", "max ms", "iter med/max", "vs clarabel"
        );
        for r in &results {
            println!(
                "{:>8} {:>9} {:>10.3} {:>10.3} {:>10.3} {:>9.0} / {:<2.0} {:>12.2}",
                r.horizon,
                r.backend.as_str(),
                r.median_ms,
                r.p99_ms,
                r.max_ms,
                r.iterations_median,
                r.iterations_max,
                r.median_vs_clarabel
            );
        }
    }
    ExitCode::SUCCESS
}

/// A vehicle from a file, `builtin:NAME`, or the embedded default.
fn vehicle(arg: Option<&str>) -> Result<VehicleParams, ConfigError> {
    match arg {
        None => config::vehicle::load(None),
        Some(s) => bench::vehicle_params(s),
    }
}

fn run_bench(a: &RunArgs) -> ExitCode {
    if let Some(c) = a.current {
        if !(c.is_finite() && (0.0..=3.0).contains(&c)) {
            return super::bad_input(format!(
                "--current: {c} is outside the allowed range [0, 3] m/s"
            ));
        }
    }
    if let Some(d) = a.duration {
        if !(d.is_finite() && (1.0..=3600.0).contains(&d)) {
            return super::bad_input(format!(
                "--duration: {d} is outside the allowed range [1, 3600] s"
            ));
        }
    }
    for (flag, lag) in [
        ("--thruster-lag", a.thruster_lag),
        ("--mpc-thruster-lag", a.mpc_thruster_lag),
    ] {
        if let Some(t) = lag {
            if !(t.is_finite() && (0.0..=2.0).contains(&t)) {
                return super::bad_input(format!(
                    "{flag}: {t} is outside the allowed range [0, 2] s"
                ));
            }
        }
    }
    if let Some(b) = a.mpc_time_budget {
        if !(b.is_finite() && (0.001..=10.0).contains(&b)) {
            return super::bad_input(format!(
                "--mpc-time-budget: {b} is outside the allowed range [0.001, 10] s"
            ));
        }
    }
    if a.jobs == Some(0) {
        return super::bad_input("--jobs: 0 is outside the allowed range [1, 256]");
    }
    let mut inputs = match load_inputs(a) {
        Ok(i) => i,
        Err(e) => return super::bad_input(e),
    };
    if let Some(t) = a.thruster_lag {
        inputs.bench.plant.thruster_time_constant_s = t;
    }
    if let Some(t) = a.mpc_thruster_lag {
        inputs.mpc.thruster_lag_s = t;
    }
    if let Some(b) = a.mpc_time_budget {
        inputs.mpc.time_budget_s = b;
    }
    if a.margins {
        return run_margins(a, &inputs);
    }
    let grid = a.grid || !a.grid_points.is_empty();
    let opts = options(a, grid);
    let started = std::time::Instant::now();
    let (runs, worst) = if grid {
        let cases = match bench::grid::cases(&inputs, &a.grid_points) {
            Ok(c) => c,
            Err(e) => return super::bad_input(e),
        };
        let runs = match bench::run_cases(&inputs, &cases, &opts) {
            Ok(r) => r,
            Err(e) => return super::failure(e),
        };
        let worst = bench::grid::worst_cases(&runs, &inputs.bench.targets);
        eprintln!(
            "bench: grid of {} points, {} runs in {:.1} s ({} jobs)",
            cases.len(),
            runs.len(),
            started.elapsed().as_secs_f64(),
            opts.jobs
        );
        (runs, Some(worst))
    } else {
        match bench::run(&inputs, &opts) {
            Ok(r) => (r, None),
            Err(e) => return super::failure(e),
        }
    };
    if a.json {
        match bench::report::json(&runs, worst.as_deref()) {
            Ok(text) => println!("{text}"),
            Err(e) => return super::failure(e),
        }
    } else if let Some(worst) = &worst {
        print!("{}", bench::report::table(&runs));
        println!();
        println!("Worst case over the grid, per controller and metric:");
        print!("{}", bench::grid::worst_table(worst));
    } else {
        print!("{}", bench::report::table(&runs));
        println!();
        let current = a
            .current
            .unwrap_or(inputs.bench.station_keeping.current.speed_m_s);
        print!(
            "{}",
            bench::report::gain_analysis(&inputs.control.pid, &inputs.controller_vehicle, current)
        );
    }
    if !a.no_plots && !grid {
        if let Err(e) = plots(&a.out, &runs) {
            return super::failure(e);
        }
    }
    ExitCode::SUCCESS
}

/// `--margins`: every base point's margins per controller (the grid's controllers by default).
fn run_margins(a: &RunArgs, inputs: &BenchInputs) -> ExitCode {
    if !a.scenario.is_empty() {
        return super::bad_input("--scenario: --margins runs station keeping only");
    }
    let names = if a.grid_points.is_empty() {
        vec!["nominal".to_string()]
    } else {
        a.grid_points.clone()
    };
    let bases = match bench::grid::cases(inputs, &names) {
        Ok(c) => c,
        Err(e) => return super::bad_input(e),
    };
    let opts = options(a, true);
    let started = std::time::Instant::now();
    let mut all = Vec::new();
    for base in &bases {
        match bench::margins::measure(inputs, base, &opts) {
            Ok(m) => all.extend(m),
            Err(e) => return super::failure(e),
        }
    }
    eprintln!(
        "bench: margins on {} base point(s) in {:.1} s ({} jobs)",
        bases.len(),
        started.elapsed().as_secs_f64(),
        opts.jobs
    );
    if a.json {
        match serde_json::to_string_pretty(&serde_json::json!({ "margins": all })) {
            Ok(text) => println!("{text}"),
            Err(e) => return super::failure(e),
        }
    } else {
        print!("{}", bench::margins::table(&all));
    }
    ExitCode::SUCCESS
}

/// What to run: the flags, or the grid's scenarios and controllers by default.
fn options(a: &RunArgs, grid: bool) -> BenchOptions {
    let (default_scenarios, default_controllers): (&[ScenarioName], &[ControllerName]) = if grid {
        (&bench::grid::SCENARIOS, &bench::grid::CONTROLLERS)
    } else {
        (&ScenarioName::ALL, &ControllerName::ALL)
    };
    BenchOptions {
        scenarios: if a.scenario.is_empty() {
            default_scenarios.to_vec()
        } else {
            dedup(&a.scenario)
        },
        controllers: if a.controller.is_empty() {
            default_controllers.to_vec()
        } else {
            dedup(&a.controller)
        },
        current_m_s: a.current,
        duration_s: a.duration,
        seed: a.seed,
        jobs: a.jobs.unwrap_or_else(|| {
            std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
        }),
        progress: !a.quiet,
        // The default run also shows station keeping with the MPC's disturbance estimate off.
        extra: if a.controller.is_empty() && !grid {
            vec![(ScenarioName::StationKeeping, ControllerName::MpcNoObserver)]
        } else {
            Vec::new()
        },
    }
}

#[cfg(feature = "plots")]
fn plots(dir: &Path, runs: &[bench::Run]) -> anyhow::Result<()> {
    let files = bench::plot::write_all(dir, runs)?;
    eprintln!("bench: {} plots in {}", files.len(), dir.display());
    Ok(())
}

#[cfg(not(feature = "plots"))]
fn plots(_dir: &Path, _runs: &[bench::Run]) -> anyhow::Result<()> {
    eprintln!("bench: built without the `plots` feature; no plots written");
    Ok(())
}

fn dedup<T: PartialEq + Copy>(v: &[T]) -> Vec<T> {
    let mut out: Vec<T> = Vec::with_capacity(v.len());
    for x in v {
        if !out.contains(x) {
            out.push(*x);
        }
    }
    out
}

fn load_inputs(a: &RunArgs) -> anyhow::Result<BenchInputs> {
    let controller_params = vehicle(a.vehicle.as_deref())?;
    let plant_params = match a.plant_vehicle.as_deref() {
        Some(p) => vehicle(Some(p))?,
        None => controller_params.clone(),
    };
    let controller_vehicle =
        Vehicle::new(controller_params).map_err(|e| anyhow::anyhow!("--vehicle: {e}"))?;
    let plant_vehicle =
        Vehicle::new(plant_params).map_err(|e| anyhow::anyhow!("--plant-vehicle: {e}"))?;
    let actuation = config::actuation::load(a.actuation.as_deref())?.build()?;
    let plant_b = match a.plant_actuation.as_deref() {
        Some(path) => {
            config::actuation::load(Some(path))
                .context("--plant-actuation")?
                .build()
                .context("--plant-actuation")?
                .allocator
                .b
        }
        None => actuation.allocator.b,
    };
    let control = config::control::load(a.control.as_deref())?;
    let bench = config::bench::load(a.bench_config.as_deref())?;
    let mpc = config::mpc::load(a.mpc_config.as_deref())?;
    // The PID gains must be computable on the controller's vehicle: a bad tuning is bad input.
    for preset in [
        rovctl::control::pid::PresetName::DesignNote,
        rovctl::control::pid::PresetName::PolePlacement,
    ] {
        control
            .pid
            .settings(preset, &controller_vehicle)
            .map_err(|e| anyhow::anyhow!("pid.{}: {e}", preset.as_str()))?;
    }
    Ok(BenchInputs {
        controller_vehicle,
        plant_vehicle,
        actuation,
        plant_b,
        control,
        bench,
        mpc,
    })
}
