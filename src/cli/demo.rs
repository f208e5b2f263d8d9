//! `rovctl demo`: plant + daemon over loopback MAVLink, a scripted mission flown as the operator.
//!
//! Resolves the flags (bad input → exit 2 naming the flag and the allowed range), runs
//! [`rovctl::demo::run`] on a single-threaded runtime (the children are spawned from the main thread,
//! so Linux's PR_SET_PDEATHSIG follows the demo's life), prints the summary table on stdout, and exits
//! 0 only for a clean run.

use rovctl::demo::{self, Controller, DemoOptions, LiveMode, MissionKind, MissionSettings};
use std::path::PathBuf;
use std::process::ExitCode;

/// `--speed` range: the daemon runs on the wall clock, so a faster plant means fewer control steps
/// per simulated second; beyond 4× the 20 Hz loop is a 5 Hz loop in plant time.
const SPEED_RANGE: (f64, f64) = (0.25, 4.0);
/// `--duration` range (s).
const DURATION_RANGE: (f64, f64) = (10.0, 7200.0);

#[derive(clap::Args)]
pub struct Args {
    /// The daemon's controller (default: the one its embedded config starts with).
    #[arg(long, value_enum)]
    controller: Option<Controller>,
    /// The mission: the README's square, a dive and one leg, or an hour-long survey (soak).
    #[arg(long, value_enum, default_value = "square")]
    mission: MissionKind,
    /// The soak's survey length (plant seconds, 30..14400); `--duration` is raised to cover it.
    #[arg(long, value_name = "S", default_value_t = 3600.0)]
    soak_s: f64,
    /// The plant's vehicle file (passed to `rovctl sim --vehicle`): a plant unlike the controller's
    /// model.
    #[arg(long, value_name = "FILE")]
    plant_vehicle: Option<PathBuf>,
    /// Water current: `N,E` (m/s towards north and east) or `SPEED` (m/s towards north).
    #[arg(long, value_name = "N,E|SPEED", allow_hyphen_values = true)]
    current: Option<String>,
    /// Overall time limit (s, wall clock).
    #[arg(long, value_name = "S", default_value_t = 600.0)]
    duration: f64,
    /// Output folder (default out/demo-<UTC timestamp>).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Plant speed-up (`rovctl sim --speed`), 0.25..4.
    #[arg(long, value_name = "K", default_value_t = 1.0)]
    speed: f64,
    /// Seed of the plant's sensor noise.
    #[arg(long, value_name = "N", default_value_t = 1)]
    seed: u64,
    /// Position tolerance of a waypoint (m).
    #[arg(long, value_name = "M", default_value_t = 0.2)]
    tolerance: f64,
    /// Heading tolerance of a waypoint (deg).
    #[arg(long, value_name = "DEG", default_value_t = 5.0)]
    yaw_tolerance: f64,
    /// No live progress line.
    #[arg(long)]
    quiet: bool,
}

/// `N,E` or `SPEED` → (north, east) m/s.
fn parse_current(text: &str) -> Result<[f64; 2], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let num = |s: &str| -> Result<f64, String> {
        s.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("--current: '{s}' is not a finite number (m/s)"))
    };
    match parts.as_slice() {
        [speed] => {
            let v = num(speed)?;
            if v < 0.0 {
                return Err(format!(
                    "--current: a speed of {v} m/s is negative; give N,E for a direction"
                ));
            }
            Ok([v, 0.0])
        }
        [n, e] => Ok([num(n)?, num(e)?]),
        _ => Err(format!(
            "--current: '{text}' is neither N,E nor SPEED (m/s, e.g. 0.2,-0.1 or 0.3)"
        )),
    }
}

/// The plant's allowed current speed, from its own parameter table.
fn check_current(c: [f64; 2]) -> Result<(), String> {
    use rovctl::sim::params::{Allowed, ParamTable};
    let cfg = rovctl::config::sim::load(None).map_err(|e| e.to_string())?;
    let table = ParamTable::ardusub(&cfg).map_err(|e| e.to_string())?;
    let speed = c[0].hypot(c[1]);
    if let Some(i) = table.index_of("SIM_CUR_SPD") {
        if let Allowed::Range(lo, hi) = table.def(i).allowed {
            if speed < f64::from(lo) || speed > f64::from(hi) {
                return Err(format!(
                    "--current: a speed of {speed:.3} m/s is outside the plant's allowed range [{lo}, {hi}] (SIM_CUR_SPD)"
                ));
            }
        }
    }
    Ok(())
}

fn in_range(flag: &str, v: f64, (lo, hi): (f64, f64)) -> Result<f64, String> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(v)
    } else {
        Err(format!(
            "{flag}: {v} is outside the allowed range [{lo}, {hi}]"
        ))
    }
}

fn resolve(args: Args) -> Result<DemoOptions, String> {
    let exe = std::env::current_exe()
        .map_err(|e| format!("cannot find the rovctl executable to start the children: {e}"))?;
    let mission = MissionSettings {
        kind: args.mission,
        tolerance_m: args.tolerance,
        tolerance_yaw_rad: args.yaw_tolerance.to_radians(),
        soak_s: args.soak_s,
        ..MissionSettings::default()
    };
    mission.validate().map_err(|e| {
        let flag = match e.field {
            "tolerance_m" => "--tolerance (m)".to_owned(),
            "tolerance_yaw_rad" => "--yaw-tolerance (converted to rad)".to_owned(),
            "soak_s" => "--soak-s".to_owned(),
            other => other.to_owned(),
        };
        format!("{flag}: {}", e.message)
    })?;
    let current = args.current.as_deref().map(parse_current).transpose()?;
    if let Some(c) = current {
        check_current(c)?;
    }
    // The plant's vehicle is validated here so a bad file is exit 2 before anything starts.
    let plant = rovctl::config::vehicle::load(args.plant_vehicle.as_deref())
        .map_err(|e| format!("--plant-vehicle: {e}"))?;
    let duration_s = soak_duration(
        mission.kind,
        in_range("--duration", args.duration, DURATION_RANGE)?,
        mission.soak_s,
        args.speed,
    );
    Ok(DemoOptions {
        exe,
        controller: args.controller,
        mission,
        plant_vehicle: args.plant_vehicle,
        plant_vehicle_name: plant.name,
        current_m_s: current,
        duration_s,
        out_dir: args.out,
        speed: in_range("--speed", args.speed, SPEED_RANGE)?,
        seed: args.seed,
        live: if args.quiet {
            LiveMode::Quiet
        } else {
            LiveMode::detect()
        },
    })
}

/// The wall-clock limit: a soak gets room for its survey at `--speed` (its legs take about 1.3 × the
/// estimate on a loaded host) plus start-up and shutdown.
fn soak_duration(kind: MissionKind, duration_s: f64, soak_s: f64, speed: f64) -> f64 {
    // `speed` was checked against SPEED_RANGE (> 0) before.
    if kind != MissionKind::Soak {
        return duration_s;
    }
    duration_s.max(1.5 * soak_s / speed + 120.0)
}

/// Completes on SIGINT or SIGTERM. The handlers are installed now (not at the first poll), so a Ctrl-C
/// during start-up is the demo's to handle rather than the default action that would kill it.
fn stop_signal() -> demo::StopSignal {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match (
            signal(SignalKind::interrupt()),
            signal(SignalKind::terminate()),
        ) {
            (Ok(mut int), Ok(mut term)) => Box::pin(async move {
                tokio::select! {
                    _ = int.recv() => {}
                    _ = term.recv() => {}
                }
            }),
            _ => Box::pin(async {
                let _ = tokio::signal::ctrl_c().await;
            }),
        }
    }
    #[cfg(not(unix))]
    {
        Box::pin(async {
            let _ = tokio::signal::ctrl_c().await;
        })
    }
}

pub fn run(args: Args) -> ExitCode {
    let opts = match resolve(args) {
        Ok(o) => o,
        Err(e) => return super::bad_input(e),
    };
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => return super::failure(format!("cannot start the runtime: {e}")),
    };
    let summary = runtime.block_on(async move {
        // Before any child exists, so a Ctrl-C never kills the demo outright.
        let stop = stop_signal();
        demo::run(opts, stop).await
    });
    match summary {
        Ok(s) => {
            print!("{}", s.table());
            println!("output: {}", s.out_dir);
            if s.ok {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            }
        }
        Err(e) => super::failure(format!("rovctl demo: {e:#}")),
    }
}
