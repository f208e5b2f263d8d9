//! `rovctl sim`: the built-in plant on a socket until SIGINT/SIGTERM.
//!
//! Loads `sim.toml` (or `--config`), the plant's vehicle (`--vehicle`, else the config's, else the
//! embedded default) and thrusters, binds the listen address and runs in real time × `--speed`. Once bound
//! it prints one line to stdout, `listening udpin:IP:PORT` (the real port when 0 was asked for), so a
//! script can start it and connect.

use rovctl::config::sim::{self as sim_config, Listen};
use rovctl::sim::server::{Server, ServerOptions};
use rovctl::sim::{load_model, Sim};
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

/// Speed-up range accepted by `--speed`.
const SPEED_RANGE: (f64, f64) = (0.01, 100.0);

#[derive(clap::Args)]
pub struct Args {
    /// Plant configuration (default: the embedded sim.toml).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Listen address: udpin:IP:PORT or tcpin:IP:PORT (default: the config's, udpin:127.0.0.1:14660).
    #[arg(long, value_name = "ADDR")]
    listen: Option<String>,
    /// The plant's vehicle file (may differ from the controller's).
    #[arg(long, value_name = "FILE")]
    vehicle: Option<PathBuf>,
    /// Simulated seconds per wall-clock second (0.01..100).
    #[arg(long, value_name = "K", default_value_t = 1.0)]
    speed: f64,
    /// Seed of the sensor noise and the random part of the water current.
    #[arg(long, value_name = "N", default_value_t = 1)]
    seed: u64,
}

pub fn run(args: Args) -> ExitCode {
    let cfg = match sim_config::load(args.config.as_deref()) {
        Ok(c) => c,
        Err(e) => return super::bad_input(e),
    };
    let listen = match args.listen.as_deref().map(Listen::parse) {
        None => cfg.link.listen,
        Some(Ok(l)) => l,
        Some(Err(e)) => return super::bad_input(format!("--listen: {e}")),
    };
    let (lo, hi) = SPEED_RANGE;
    if !(args.speed.is_finite() && args.speed >= lo && args.speed <= hi) {
        return super::bad_input(format!(
            "--speed: {} is outside the allowed range [{lo}, {hi}]",
            args.speed
        ));
    }
    let model = match load_model(&cfg, args.vehicle.as_deref()) {
        Ok(m) => m,
        Err(e) => return super::bad_input(e),
    };
    let vehicle_name = model.vehicle.params.name.clone();
    let sim = match Sim::new(&cfg, model, args.seed) {
        Ok(s) => s,
        Err(e) => return super::bad_input(e),
    };
    let options = ServerOptions {
        speed: args.speed,
        peer_timeout: Duration::from_secs_f64(cfg.link.peer_timeout_s),
    };
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => return super::failure(format!("cannot start the runtime: {e}")),
    };
    let result = runtime.block_on(async move {
        let server = Server::bind(listen, sim, options)
            .await
            .map_err(|e| format!("cannot listen on {listen}: {e}"))?;
        let bound = server.listen().map_err(|e| e.to_string())?;
        tracing::info!(
            "rovctl sim: {vehicle_name}, listening on {bound}, speed {}x, seed {}",
            args.speed,
            args.seed
        );
        println!("listening {bound}");
        let _ = std::io::stdout().flush();
        server
            .run(shutdown_signal())
            .await
            .map_err(|e| e.to_string())?;
        tracing::info!("rovctl sim: stopped");
        Ok::<(), String>(())
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => super::failure(e),
    }
}

/// Completes on SIGINT or SIGTERM.
async fn shutdown_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = ctrl_c => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = ctrl_c.await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = ctrl_c.await;
    }
}
