//! `rovctl`: the command line. Parse the flags, hand them to one entry point in `cli`, exit with its code.
//! Every subcommand resolves its raw flags into validated configuration before it touches anything.

mod cli;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "rovctl",
    version,
    about = "Onboard control daemon for a BlueROV2 Heavy"
)]
struct Cli {
    /// Log filter (tracing's env-filter syntax), e.g. `info`, `rovctl=debug`. Also read from RUST_LOG.
    #[arg(long, global = true, default_value = "info")]
    log: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
#[allow(clippy::large_enum_variant)] // parsed once per process
enum Command {
    /// Vehicle model and actuation chain: parameters, ẋ, allocation, PWM ↔ force.
    Model(cli::model::Args),
    /// Closed-loop benchmark of the controllers against the model, in process.
    Bench(cli::bench::Args),
    /// The built-in plant: a simulated BlueROV2 Heavy that speaks ArduSub's MAVLink.
    Sim(cli::sim::Args),
    /// The daemon: link to ArduSub, estimate, 20 Hz control, eight PWM out.
    Run(cli::daemon::RunArgs),
    /// Neutral thrust and restored parameters from the state file of a daemon that died.
    Neutral(cli::daemon::NeutralArgs),
    /// Validate a daemon config file without touching the vehicle.
    CheckConfig(cli::daemon::CheckConfigArgs),
    /// Operator: go to a pose.
    Goto(cli::operator::GotoArgs),
    /// Operator: hold the present pose.
    Hold(cli::operator::HoldArgs),
    /// Operator: release control (neutral thrust).
    Release(cli::operator::ConnectArgs),
    /// Operator: pick the controller (pid or mpc), live.
    Controller(cli::operator::ControllerArgs),
    /// Fit the vehicle model to recordings (or fly the excitation that makes them).
    Identify(cli::identify::Args),
    /// The main job on the built-in plant: plant + daemon over loopback MAVLink, a scripted mission.
    Demo(cli::demo::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    cli::init_logging(&cli.log);
    match cli.command {
        Command::Model(a) => cli::model::run(a),
        Command::Bench(a) => cli::bench::run(a),
        Command::Sim(a) => cli::sim::run(a),
        Command::Run(a) => cli::daemon::run(a),
        Command::Neutral(a) => cli::daemon::neutral(a),
        Command::CheckConfig(a) => cli::daemon::check_config(a),
        Command::Goto(a) => cli::operator::goto(a),
        Command::Hold(a) => cli::operator::hold(a),
        Command::Release(a) => cli::operator::release(a),
        Command::Controller(a) => cli::operator::controller(a),
        Command::Demo(a) => cli::demo::run(a),
        Command::Identify(a) => cli::identify::run(a),
    }
}
