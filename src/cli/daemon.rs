//! `rovctl run`, `rovctl neutral`, `rovctl check-config`.
//!
//! Each resolves the daemon config first (`--config FILE`, else `/etc/rovctl/rovctl.toml` when it
//! exists, else the embedded default; command-line addresses override the file's) and, for `run` and
//! `check-config`, builds the whole controller stack: a bad file is exit code 2 with the field and the
//! allowed range named, and nothing is sent to the vehicle.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use rovctl::config::daemon::{self as daemon_config, DaemonConfig, Overrides};
use rovctl::daemon::{run as daemon_run, stack};

#[derive(clap::Args)]
pub struct RunArgs {
    /// Daemon config (default: /etc/rovctl/rovctl.toml if it exists, else the embedded default).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Autopilot address, overriding the config's `link.autopilot` (e.g. tcpout:127.0.0.1:5760).
    #[arg(long, value_name = "ADDR")]
    autopilot: Option<String>,
    /// Operator endpoint, overriding the config's `link.operator` (e.g. udpin:0.0.0.0:14600).
    #[arg(long, value_name = "ADDR")]
    operator: Option<String>,
    /// State file of the saved autopilot parameters, overriding `state.file`.
    #[arg(long, value_name = "FILE")]
    state_file: Option<PathBuf>,
    /// Telemetry directory (.tlog and CSV), overriding `telemetry.dir`; "" disables recording.
    #[arg(long, value_name = "DIR")]
    telemetry_dir: Option<String>,
}

#[derive(clap::Args)]
pub struct NeutralArgs {
    /// Daemon config (for the neutral hold time, the control rate and the link settings).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Autopilot address (default: the one in the state file).
    #[arg(long, value_name = "ADDR")]
    autopilot: Option<String>,
    /// State file (default: the config's `state.file`).
    #[arg(long, value_name = "FILE")]
    state_file: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct CheckConfigArgs {
    /// The daemon config to check (default: /etc/rovctl/rovctl.toml if it exists, else the embedded one).
    #[arg(value_name = "FILE")]
    file: Option<PathBuf>,
}

/// `--config`, else the installed file if there is one, else the embedded default.
fn config_path(given: Option<PathBuf>) -> Option<PathBuf> {
    given.or_else(|| {
        let installed = Path::new(daemon_config::DEFAULT_PATH);
        installed.exists().then(|| installed.to_owned())
    })
}

fn load(path: Option<PathBuf>, overrides: &Overrides) -> Result<DaemonConfig, ExitCode> {
    let path = config_path(path);
    daemon_config::load(path.as_deref(), overrides).map_err(super::bad_input)
}

fn runtime() -> Result<tokio::runtime::Runtime, ExitCode> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| super::failure(format!("cannot start the runtime: {e}")))
}

/// A panic anywhere is logged where the daemon's log goes (journald) before the shutdown path runs.
fn install_panic_hook() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        tracing::error!("panic: {info}");
        default(info);
    }));
}

pub fn run(args: RunArgs) -> ExitCode {
    let overrides = Overrides {
        autopilot: args.autopilot,
        operator: args.operator,
        state_file: args.state_file,
        telemetry_dir: args.telemetry_dir,
    };
    let cfg = match load(args.config, &overrides) {
        Ok(c) => c,
        Err(code) => return code,
    };
    // The whole stack before the first byte to the vehicle.
    let stack = match stack::build(&cfg) {
        Ok(s) => s,
        Err(e) => return super::bad_input(e),
    };
    tracing::info!(
        "config {}: {} Hz, output mode {:?}",
        cfg.origin,
        cfg.rate_hz,
        cfg.output.mode
    );
    install_panic_hook();
    let rt = match runtime() {
        Ok(r) => r,
        Err(code) => return code,
    };
    let result = rt.block_on(async move {
        let (stop_tx, stop_rx) = daemon_run::stop_channel();
        tokio::spawn(daemon_run::watch_signals(stop_tx));
        daemon_run::run(cfg, stack, stop_rx).await
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => super::failure(e),
    }
}

pub fn neutral(args: NeutralArgs) -> ExitCode {
    let overrides = Overrides {
        state_file: args.state_file,
        ..Overrides::default()
    };
    let cfg = match load(args.config, &overrides) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let rt = match runtime() {
        Ok(r) => r,
        Err(code) => return code,
    };
    let state = cfg.state_file.clone();
    let autopilot = args.autopilot;
    match rt.block_on(daemon_run::neutral(&cfg, autopilot.as_deref(), state)) {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => super::failure(e),
    }
}

pub fn check_config(args: CheckConfigArgs) -> ExitCode {
    let cfg = match load(args.file, &Overrides::default()) {
        Ok(c) => c,
        Err(code) => return code,
    };
    match stack::build(&cfg) {
        Ok(stack) => {
            println!(
                "{}: ok ({} Hz, controller {:?}, output mode {:?}, vehicle {}, MPC horizon {})",
                cfg.origin,
                cfg.rate_hz,
                cfg.controller,
                cfg.output.mode,
                stack.vehicle.params.name,
                stack.mpc_settings.horizon
            );
            ExitCode::SUCCESS
        }
        Err(e) => super::bad_input(e),
    }
}
