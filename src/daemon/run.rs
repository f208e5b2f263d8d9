//! `rovctl run`: start-up, the 20 Hz loop, shutdown. The async driver around [`Core`].
//!
//! ```text
//! start-up   connect ─► ArduSub heartbeat ─► GCS sysid ─► save originals (state file) ─► set output mode
//!            (confirmed) ─► streams ─► READY=1
//! loop       select { tick (monotonic, missed ticks skipped and counted) │ frame (autopilot link) │
//!                     frame (operator link) │ parameter job done │ SIGTERM/SIGINT }
//!            tick: Core::tick ─► RC_CHANNELS_OVERRIDE as (GCS sysid, 191) ─► outbox ─► WATCHDOG=1
//! shutdown   neutral ×8 for ≥ neutral_hold_s ─► restore originals (confirmed) ─► remove state file
//! ```
//!
//! Every exit the process can observe takes the shutdown path: a signal, a fatal link error, a panic
//! inside the core (caught around every call) or anywhere in the loop task (its `JoinError`).
//! Nothing in the loop blocks on a parameter exchange: hand-over, re-engage and the restart after an
//! autopilot reboot run as jobs in their own tasks and report back.

use std::panic::AssertUnwindSafe;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use tokio::sync::{mpsc, watch};
use tokio::time::{Instant, MissedTickBehavior};

use super::control::Controllers;
use super::core::{Core, Dest, Job, JobResult, LinkId, Outputs, CSV_COLUMNS};
use super::params;
use super::stack::Stack;
use super::state_file::SavedState;
use crate::config::daemon::{DaemonConfig, OutputMode};
use crate::link::ardusub::{rc_override, StreamRequest};
use crate::link::signing::SigningSetup;
use crate::link::status::{self, DaemonState};
use crate::link::{
    ArduSubSession, ChannelMap, ConnectOptions, Frame, Ident, Link, LinkAddress, LinkError,
    SessionSettings, SigningKey, Subscription,
};
use crate::telemetry::{unix_time_us, CsvRecorder, RecorderSettings, TlogRecorder};

/// Why `rovctl run` stopped with an error (exit code 1; configuration errors were caught before).
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("{0}")]
    Link(#[from] LinkError),
    #[error("{0}")]
    Startup(String),
    #[error("stopped after a fault: {0}")]
    Fault(String),
    #[error("shutdown incomplete: {0}")]
    Shutdown(String),
}

/// Why the loop ended.
#[derive(Debug, Clone, PartialEq)]
enum Exit {
    Signal,
    Fatal(String),
    Panic(String),
}

/// What the loop and the shutdown path share.
struct Ctx {
    cfg: DaemonConfig,
    session: Arc<ArduSubSession>,
    autopilot_link: Arc<Link>,
    operator_link: Option<Arc<Link>>,
    saved: SavedState,
    gcs_sysid: AtomicU8,
    /// The thruster outputs are on the motor functions (the pilot flies): shutdown sends no overrides.
    pilot_outputs: AtomicBool,
    /// The recorder is `Send` but not `Sync`: one lock, uncontended but for the jobs' rare sends.
    tlog: Option<Mutex<TlogRecorder>>,
    period: Duration,
    start: Instant,
    /// The vehicle file's name, which a saved thrust-effectiveness estimate is kept under.
    vehicle_name: String,
}

impl Ctx {
    fn us(&self) -> Ident {
        Ident::new(self.cfg.link.system_id, self.cfg.link.component_id)
    }

    fn override_sender(&self) -> Ident {
        Ident::new(
            self.gcs_sysid.load(Ordering::Relaxed),
            self.cfg.link.component_id,
        )
    }

    fn now_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    async fn send(&self, link: &Link, from: Ident, msg: &crate::link::MavMessage) {
        if let Some(t) = &self.tlog {
            t.lock()
                .unwrap_or_else(PoisonError::into_inner)
                .record_message(
                    unix_time_us(),
                    mavlink::MavHeader {
                        system_id: from.system_id.into(),
                        component_id: from.component_id,
                        sequence: 0,
                    },
                    msg,
                );
        }
        if let Err(e) = link.send(from, msg).await {
            tracing::debug!("send {}: {e}", link.address());
        }
    }

    fn record_in(&self, frame: &Frame) {
        if let Some(t) = &self.tlog {
            t.lock()
                .unwrap_or_else(PoisonError::into_inner)
                .record_message(unix_time_us(), frame.header, &frame.msg);
        }
    }
}

/// A stop request from a signal handler.
pub fn stop_channel() -> (watch::Sender<bool>, watch::Receiver<bool>) {
    watch::channel(false)
}

/// Completes (setting `stop`) on SIGTERM or SIGINT.
pub async fn watch_signals(stop: watch::Sender<bool>) {
    let ctrl_c = tokio::signal::ctrl_c();
    match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
        Ok(mut term) => {
            tokio::select! {
                _ = ctrl_c => tracing::info!("SIGINT: stopping"),
                _ = term.recv() => tracing::info!("SIGTERM: stopping"),
            }
        }
        Err(e) => {
            tracing::warn!("cannot watch SIGTERM ({e}); SIGINT only");
            let _ = ctrl_c.await;
        }
    }
    let _ = stop.send(true);
}

fn connect_options(
    cfg: &DaemonConfig,
    key: Option<&SigningKey>,
    sign: bool,
    link_id: u8,
) -> ConnectOptions {
    ConnectOptions {
        accept_v1: true,
        signing: key.map(|key| SigningSetup {
            key: key.clone(),
            link_id,
            sign_outgoing: sign,
        }),
        send_timeout: Duration::from_secs_f64((1.0 / cfg.rate_hz).min(0.5)),
        ..ConnectOptions::default()
    }
}

/// The streams of the config as requests.
pub fn stream_requests(cfg: &DaemonConfig) -> Vec<StreamRequest> {
    cfg.streams
        .requests()
        .into_iter()
        .filter_map(|(name, hz, required)| StreamRequest::at_hz(name, hz, required))
        .collect()
}

fn session_settings(cfg: &DaemonConfig) -> SessionSettings {
    SessionSettings {
        vehicle_system_id: cfg.link.system_id,
        autopilot_system_id: None,
        heartbeat_timeout: Duration::from_secs_f64(cfg.link.heartbeat_wait_s),
        reply_timeout: Duration::from_secs_f64(cfg.link.reply_timeout_s),
        attempts: cfg.link.attempts,
    }
}

/// Opens the autopilot link and waits for ArduSub's heartbeat.
pub async fn connect(cfg: &DaemonConfig, address: &str) -> Result<ArduSubSession, RunError> {
    let key = match &cfg.link.signing_key_file {
        Some(p) => Some(SigningKey::from_file(p)?),
        None => None,
    };
    let addr = LinkAddress::parse(address)?;
    // Autopilot telemetry is unsigned; signatures on operator frames routed through it are verified.
    let link = Link::open(&addr, &connect_options(cfg, key.as_ref(), false, 0)).await?;
    tracing::info!(
        "waiting up to {:.0} s for ArduSub on {addr}",
        cfg.link.heartbeat_wait_s
    );
    Ok(ArduSubSession::connect(Arc::new(link), session_settings(cfg)).await?)
}

/// `rovctl run` after the configuration and the controller stack were built. Returns when the daemon
/// has stopped and (if it could) restored the autopilot.
pub async fn run(
    cfg: DaemonConfig,
    mut stack: Stack,
    mut stop: watch::Receiver<bool>,
) -> Result<(), RunError> {
    match cfg.output.mode {
        OutputMode::Deadman => tracing::info!(
            "output mode deadman: thruster outputs on Script1..8 (94..101), driven through the \
             rovctl_deadman.lua script, which returns them to 1500 µs 250 ms after our last override"
        ),
        OutputMode::Passthrough => tracing::warn!(
            "output mode PASSTHROUGH: thruster outputs on RCIN1..8 (51..58). HAZARD: ArduSub keeps the \
             last override on a passthrough output indefinitely and whether armed or not; if rovctl dies \
             without sending neutral, the thrusters keep their last command until `rovctl neutral` runs \
             (systemd ExecStopPost) or someone cuts power"
        ),
    }
    let session = tokio::select! {
        s = connect(&cfg, &cfg.link.autopilot) => s?,
        _ = stop.changed() => return Err(RunError::Startup("stopped while waiting for the autopilot".into())),
    };
    let gcs_sysid = params::gcs_sysid(&session).await?;
    let autopilot_link = session.link().clone();
    // Everything that can still fail without touching the vehicle comes before the first change.
    let operator_link = match &cfg.link.operator {
        Some(address) => {
            let key = match &cfg.link.signing_key_file {
                Some(p) => Some(SigningKey::from_file(p)?),
                None => None,
            };
            let addr = LinkAddress::parse(address)?;
            let link = Link::open(
                &addr,
                &connect_options(&cfg, key.as_ref(), key.is_some(), 1),
            )
            .await?;
            tracing::info!("operator endpoint {addr}");
            Some(Arc::new(link))
        }
        None => None,
    };
    recall_thrust(&cfg, &mut stack);
    let vehicle_name = stack.vehicle.params.name.clone();
    let controllers = Controllers::new(stack, cfg.controller, 1.0 / cfg.rate_hz);
    let mut core = Core::new(
        cfg.clone(),
        controllers,
        session.autopilot(),
        gcs_sysid,
        0.0,
    )?;
    for c in surface_sources(&session, &cfg).await {
        core.add_surface_candidate(c);
    }

    let saved = params::save_originals(&session, &cfg.state_file, &cfg.link.autopilot, gcs_sysid)
        .await
        .map_err(RunError::Startup)?;
    let session = Arc::new(session);
    if let Err(e) = session
        .set_params_confirmed(&params::mode_params(cfg.output.mode))
        .await
    {
        let restored = params::restore(&session, &saved, &cfg.state_file).await;
        return Err(RunError::Startup(format!(
            "setting the {:?} output functions: {e}{}",
            cfg.output.mode,
            match restored {
                Ok(()) => "; originals restored".to_string(),
                Err(r) => format!("; {r}"),
            }
        )));
    }
    tracing::info!("thruster outputs set for {:?}", cfg.output.mode);
    let requests = stream_requests(&cfg);
    match session.request_streams(&requests).await {
        Ok(outcomes) => {
            for o in outcomes.iter() {
                if let Err(e) = &o.result {
                    tracing::info!("optional stream {} not set: {e}", o.request.message_id);
                }
            }
        }
        Err(e) => {
            let restored = params::restore(&session, &saved, &cfg.state_file).await;
            return Err(RunError::Startup(format!(
                "{e}{}",
                restored.err().map(|r| format!("; {r}")).unwrap_or_default()
            )));
        }
    }
    // The EKF origin is sent on request only; it converts global setpoints (absent without a position
    // source: global horizontal targets are then refused).
    if let Err(e) = session
        .command(
            crate::link::dialect::MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [49.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
        .await
    {
        tracing::info!("GPS_GLOBAL_ORIGIN not available yet: {e}");
    }
    let reassert = ArduSubSession::spawn_stream_reassert(
        session.clone(),
        requests,
        Duration::from_secs_f64(cfg.link.stream_reassert_s),
    );

    let (tlog, csv) = recorders(&cfg);
    let period = Duration::from_secs_f64(1.0 / cfg.rate_hz);
    let ctx = Arc::new(Ctx {
        autopilot_link,
        operator_link,
        saved,
        gcs_sysid: AtomicU8::new(gcs_sysid),
        pilot_outputs: AtomicBool::new(false),
        tlog: tlog.map(Mutex::new),
        period,
        start: Instant::now(),
        session: session.clone(),
        cfg: cfg.clone(),
        vehicle_name,
    });
    let _ = sd_notify::notify(false, &[sd_notify::NotifyState::Ready]);
    tracing::info!(
        "running: {} Hz, controller {}, autopilot {}, operator {}",
        cfg.rate_hz,
        super::core::controller_name(cfg.controller),
        cfg.link.autopilot,
        cfg.link
            .operator
            .as_deref()
            .unwrap_or("(on the autopilot link)")
    );
    let loop_task = tokio::spawn(run_loop(ctx.clone(), core, csv, stop.clone()));
    let exit = match loop_task.await {
        Ok(exit) => exit,
        Err(e) if e.is_panic() => Exit::Panic(panic_text(e.into_panic())),
        Err(e) => Exit::Fatal(format!("control loop task: {e}")),
    };
    reassert.abort();
    let _ = sd_notify::notify(false, &[sd_notify::NotifyState::Stopping]);
    let outcome = shutdown(&ctx).await;
    if let Some(t) = Arc::try_unwrap(ctx).ok().and_then(|c| c.tlog) {
        let _ = t
            .into_inner()
            .unwrap_or_else(PoisonError::into_inner)
            .finish();
    }
    match (exit, outcome) {
        (Exit::Signal, Ok(())) => Ok(()),
        (_, Err(e)) => Err(RunError::Shutdown(e)),
        (Exit::Fatal(why), Ok(())) => Err(RunError::Fault(why)),
        (Exit::Panic(why), Ok(())) => Err(RunError::Fault(format!("panic: {why}"))),
    }
}

/// The surface-pressure sources known before the first sample: the autopilot's ground pressure of the
/// depth sensor (BAROn_GND_PRESS of `streams.depth_sensor`, internal: read by name) and the p₀ an earlier run saved.
async fn surface_sources(
    session: &ArduSubSession,
    cfg: &DaemonConfig,
) -> Vec<super::surface::Candidate> {
    use super::surface::{self, Candidate, Source};
    let mut out = Vec::with_capacity(2);
    if cfg.estimate.surface_pressure_pa.is_some() {
        tracing::info!("surface pressure: estimate.surface_pressure_pa is configured; not asking the autopilot");
        return out;
    }
    // For the log: which barometer ArduSub's own depth uses, and the density it assumes.
    for name in ["BARO_PRIMARY", "BARO_SPEC_GRAV"] {
        match session.read_param(name).await {
            Ok(v) => tracing::info!("autopilot {name} = {v}"),
            Err(e) => tracing::info!("autopilot {name}: {e}"),
        }
    }
    let param = cfg.streams.depth_sensor.ground_pressure_param();
    match session.read_param(param).await {
        Ok(v) => {
            tracing::info!("autopilot {param} = {v} Pa (its depth sensor's ground pressure)");
            out.push(Candidate {
                source: Source::Autopilot { param },
                p0_pa: f64::from(v),
            });
        }
        Err(e) => {
            tracing::warn!("autopilot {param}: {e}; no ground pressure from the autopilot")
        }
    }
    let path = surface::saved_path(&cfg.state_file);
    let sensor = cfg.streams.depth_sensor.message();
    if let Some(c) = surface::read_saved(&path, cfg.surface.saved_max_age_s, sensor) {
        tracing::info!(
            "saved surface pressure {:.0} Pa in {}",
            c.p0_pa,
            path.display()
        );
        out.push(c);
    }
    out
}

/// Saves a freshly decided p₀ off the loop (a small fsync'd file).
fn save_surface(ctx: &Ctx, core: &mut Core) {
    let Some(c) = core.take_surface_to_save() else {
        return;
    };
    let path = super::surface::saved_path(&ctx.cfg.state_file);
    let sensor = ctx.cfg.streams.depth_sensor.message();
    tokio::task::spawn_blocking(
        move || match super::surface::write_saved(&path, &c, sensor) {
            Ok(()) => tracing::info!(
                "surface pressure {:.0} Pa saved to {}",
                c.p0_pa,
                path.display()
            ),
            Err(e) => tracing::warn!(
                "cannot save the surface pressure to {}: {e}",
                path.display()
            ),
        },
    );
}

/// The thrust-effectiveness estimate an earlier run saved, as this run's starting point (`initial`),
/// when `control.effectiveness_memory_h` allows and the file may be used; otherwise the log says why.
fn recall_thrust(cfg: &DaemonConfig, stack: &mut Stack) {
    use super::thrust_memory;
    let e = &mut stack.mpc_settings.effectiveness;
    if !e.enabled || cfg.effectiveness_memory_h <= 0.0 {
        return;
    }
    let path = thrust_memory::saved_path(&cfg.state_file);
    let now_s = super::state_file::unix_now_s();
    match thrust_memory::read_saved(
        &path,
        &stack.vehicle.params.name,
        cfg.effectiveness_memory_h,
        (e.min, e.max),
        now_s,
    ) {
        Ok(Some(kappa)) => {
            tracing::info!(
                "thrust per N from an earlier run ({}): surge/sway ×{:.2} heave ×{:.2} yaw ×{:.2} \
                 (mpc.toml initial {:?} not used)",
                path.display(),
                kappa[0],
                kappa[1],
                kappa[2],
                e.initial
            );
            // Groups that do not learn keep the configured factor.
            for ((initial, learn), k) in e.initial.iter_mut().zip(e.learn).zip(kappa) {
                if learn {
                    *initial = k;
                }
            }
        }
        Ok(None) => {}
        Err(why) => tracing::warn!(
            "saved thrust per N {}: {why}; starting from mpc.toml's initial {:?}",
            path.display(),
            e.initial
        ),
    }
}

/// Saves the thrust-effectiveness estimate off the loop when it has moved (a small fsync'd file).
fn save_thrust(ctx: &Ctx, core: &mut Core) {
    if ctx.cfg.effectiveness_memory_h <= 0.0 {
        return;
    }
    let Some(kappa) = core.take_thrust_to_save(ctx.now_s()) else {
        return;
    };
    let path = super::thrust_memory::saved_path(&ctx.cfg.state_file);
    let vehicle = ctx.vehicle_name.clone();
    tokio::task::spawn_blocking(move || {
        match super::thrust_memory::write_saved(&path, kappa, &vehicle) {
            Ok(()) => tracing::debug!("thrust per N {kappa:?} saved to {}", path.display()),
            Err(e) => tracing::warn!("cannot save the thrust per N to {}: {e}", path.display()),
        }
    });
}

fn panic_text(payload: Box<dyn std::any::Any + Send>) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "(non-text panic payload)".to_string()
    }
}

fn recorders(
    cfg: &DaemonConfig,
) -> (
    Option<TlogRecorder>,
    Option<CsvRecorder<{ CSV_COLUMNS.len() }>>,
) {
    let Some(dir) = &cfg.telemetry.dir else {
        return (None, None);
    };
    let settings = RecorderSettings {
        max_file_bytes: cfg
            .telemetry
            .max_file_bytes
            .max(RecorderSettings::MIN_FILE_BYTES),
        keep_files: cfg.telemetry.keep_files as usize,
        ..RecorderSettings::default()
    };
    let tlog = TlogRecorder::create(dir.join("rovctl.tlog"), &settings)
        .map_err(|e| tracing::warn!("no .tlog recording: {e}"))
        .ok();
    let csv = CsvRecorder::create(dir.join("rovctl.csv"), CSV_COLUMNS, &settings)
        .map_err(|e| tracing::warn!("no CSV recording: {e}"))
        .ok();
    if tlog.is_some() {
        tracing::info!("recording to {}", dir.display());
    }
    (tlog, csv)
}

/// The next frame of an optional subscription (pending forever without one).
async fn next_frame(sub: &mut Option<Subscription>) -> Result<Option<Frame>, LinkError> {
    match sub {
        Some(s) => s.next(Duration::from_secs(3600)).await,
        None => std::future::pending().await,
    }
}

/// Runs a core call, turning a panic into an exit.
fn guarded<T>(what: &str, f: impl FnOnce() -> T) -> Result<T, Exit> {
    std::panic::catch_unwind(AssertUnwindSafe(f))
        .map_err(|p| Exit::Panic(format!("{what}: {}", panic_text(p))))
}

async fn run_loop(
    ctx: Arc<Ctx>,
    mut core: Core,
    csv: Option<CsvRecorder<{ CSV_COLUMNS.len() }>>,
    mut stop: watch::Receiver<bool>,
) -> Exit {
    let mut tick = tokio::time::interval(ctx.period);
    tick.set_missed_tick_behavior(MissedTickBehavior::Skip);
    let mut autopilot_sub = Some(ctx.autopilot_link.subscribe());
    let mut operator_sub = ctx.operator_link.as_ref().map(|l| l.subscribe());
    let (job_tx, mut job_rx) = mpsc::channel::<(Job, JobResult)>(8);
    let mut job_tasks: Vec<tokio::task::JoinHandle<()>> = Vec::new();
    let mut last_scheduled: Option<Instant> = None;
    let mut next_log_s = ctx.cfg.log_interval_s;
    let mut next_watchdog = Instant::now();
    let exit = loop {
        let result: Result<(), Exit> = tokio::select! {
            biased;
            _ = stop.changed() => Err(Exit::Signal),
            scheduled = tick.tick() => {
                if let Some(prev) = last_scheduled {
                    let periods = (scheduled - prev).as_secs_f64() / ctx.period.as_secs_f64();
                    core.stats.missed_ticks += (periods.round() as u64).saturating_sub(1);
                }
                last_scheduled = Some(scheduled);
                let started = Instant::now();
                let now_s = ctx.now_s();
                match guarded("control tick", || core.tick(now_s)) {
                    Err(e) => Err(e),
                    Ok(pwm) => {
                        if let Some(pwm) = pwm {
                            send_override(&ctx, &core, &pwm).await;
                        }
                        core.stats.step_ms.push(started.elapsed().as_secs_f64() * 1e3);
                        if let Some(csv) = &csv {
                            csv.record(core.csv_row(now_s));
                        }
                        ctx.gcs_sysid.store(core.gcs_sysid(), Ordering::Relaxed);
                        ctx.pilot_outputs
                            .store(core.outputs() == Outputs::Pilot, Ordering::Relaxed);
                        if now_s >= next_log_s {
                            next_log_s = now_s + ctx.cfg.log_interval_s;
                            log_timing(&mut core, now_s);
                        }
                        // WATCHDOG=1 only from a loop that keeps its period.
                        let healthy = started.duration_since(scheduled) < ctx.period * 4;
                        if healthy && started >= next_watchdog {
                            next_watchdog = started + Duration::from_millis(250);
                            let _ = sd_notify::notify(false, &[sd_notify::NotifyState::Watchdog]);
                        }
                        Ok(())
                    }
                }
            }
            frame = next_frame(&mut autopilot_sub) => match frame {
                Ok(Some(frame)) => {
                    ctx.record_in(&frame);
                    let now_s = ctx.now_s();
                    guarded("autopilot frame", || core.on_frame(LinkId::Autopilot, &frame, now_s))
                }
                Ok(None) => Ok(()),
                Err(e) => Err(Exit::Fatal(format!("autopilot link: {e}"))),
            },
            frame = next_frame(&mut operator_sub) => match frame {
                Ok(Some(frame)) => {
                    ctx.record_in(&frame);
                    let now_s = ctx.now_s();
                    guarded("operator frame", || core.on_frame(LinkId::Operator, &frame, now_s))
                }
                Ok(None) => Ok(()),
                Err(e) => {
                    tracing::error!("operator link: {e}; continuing on the autopilot link");
                    operator_sub = None;
                    Ok(())
                }
            },
            Some((job, result)) = job_rx.recv() => {
                let now_s = ctx.now_s();
                guarded("job result", || core.on_job_done(job, result, now_s))
            }
        };
        flush(&ctx, &mut core).await;
        save_surface(&ctx, &mut core);
        save_thrust(&ctx, &mut core);
        for job in core.jobs() {
            job_tasks.retain(|t| !t.is_finished());
            job_tasks.push(tokio::spawn(run_job(ctx.clone(), job, job_tx.clone())));
        }
        if let Err(exit) = result {
            break exit;
        }
    };
    for t in &job_tasks {
        t.abort();
    }
    match &exit {
        Exit::Signal => tracing::info!("stopping: {}", core.describe(ctx.now_s())),
        Exit::Fatal(why) => tracing::error!("stopping on a fault: {why}"),
        Exit::Panic(why) => tracing::error!("stopping after a panic: {why}"),
    }
    exit
}

async fn send_override(ctx: &Ctx, core: &Core, pwm: &[u16; 8]) {
    let from = Ident::new(core.gcs_sysid(), ctx.cfg.link.component_id);
    match rc_override(ctx.session.autopilot(), &ChannelMap::identity(), pwm) {
        Ok(msg) => ctx.send(&ctx.autopilot_link, from, &msg).await,
        // Cannot happen for PWMs from the actuation chain (1100..1900); neutral instead of nothing.
        Err(e) => {
            tracing::error!("override refused by the encoder: {e}; sending neutral");
            if let Ok(msg) = rc_override(
                ctx.session.autopilot(),
                &ChannelMap::identity(),
                &crate::actuation::ALL_NEUTRAL_US,
            ) {
                ctx.send(&ctx.autopilot_link, from, &msg).await;
            }
        }
    }
}

async fn flush(ctx: &Ctx, core: &mut Core) {
    let us = ctx.us();
    for o in core.outbox() {
        match (o.dest, &ctx.operator_link) {
            (Dest::Reply(LinkId::Operator), Some(op)) => ctx.send(op, us, &o.msg).await,
            (Dest::Reply(_), _) => ctx.send(&ctx.autopilot_link, us, &o.msg).await,
            (Dest::Everyone, op) => {
                ctx.send(&ctx.autopilot_link, us, &o.msg).await;
                if let Some(op) = op {
                    ctx.send(op, us, &o.msg).await;
                }
            }
        }
    }
}

fn log_timing(core: &mut Core, now_s: f64) {
    let step = core.stats.step_ms.summary();
    let period = core.stats.period_ms.summary();
    let solve = core.stats.solve_ms.summary();
    tracing::info!(
        "loop: step p50 {:.2} p99 {:.2} max {:.2} ms | period p50 {:.1} p99 {:.1} max {:.1} ms | missed {} | \
         mpc solve p50 {:.2} p99 {:.2} max {:.2} ms ({} solves) | {}",
        step.p50,
        step.p99,
        step.max,
        period.p50,
        period.p99,
        period.max,
        core.stats.missed_ticks,
        solve.p50,
        solve.p99,
        solve.max,
        solve.count,
        core.describe(now_s)
    );
}

async fn run_job(ctx: Arc<Ctx>, job: Job, done: mpsc::Sender<(Job, JobResult)>) {
    let session = &ctx.session;
    let result = match job {
        Job::RestoreMotorFunctions => session
            .set_params_confirmed(&params::originals(&ctx.saved))
            .await
            .map(|()| JobResult::Done),
        Job::ApplyOutputMode => session
            .set_params_confirmed(&params::mode_params(ctx.cfg.output.mode))
            .await
            .map(|()| JobResult::Done),
        Job::Restart { apply_outputs } => restart(&ctx, apply_outputs).await,
    };
    let result = result.unwrap_or_else(|e| JobResult::Failed(e.to_string()));
    let _ = done.send((job, result)).await;
}

async fn restart(ctx: &Ctx, apply_outputs: bool) -> Result<JobResult, LinkError> {
    let session = &ctx.session;
    let gcs_sysid = params::gcs_sysid(session).await?;
    if apply_outputs {
        session
            .set_params_confirmed(&params::mode_params(ctx.cfg.output.mode))
            .await?;
    }
    session.request_streams(&stream_requests(&ctx.cfg)).await?;
    Ok(JobResult::Restarted { gcs_sysid })
}

/// Neutral for at least `neutral_hold_s`, then the originals back and the state file removed.
async fn shutdown(ctx: &Ctx) -> Result<(), String> {
    let us = ctx.us();
    let stopping = status::heartbeat(DaemonState::Stopping);
    ctx.send(&ctx.autopilot_link, us, &stopping).await;
    if let Some(op) = &ctx.operator_link {
        ctx.send(op, us, &stopping).await;
    }
    let hold_s = ctx.cfg.output.neutral_hold_s;
    if ctx.pilot_outputs.load(Ordering::Relaxed) {
        // The motor functions are back and the pilot flies: overrides now would fight the joystick.
        tracing::info!("the pilot has the thrusters: no neutral overrides");
    } else {
        tracing::info!("neutral 1500 µs on all eight for {hold_s:.1} s");
        let sent = params::hold_neutral(
            &ctx.autopilot_link,
            ctx.override_sender(),
            ctx.session.autopilot(),
            hold_s,
            ctx.period,
        )
        .await;
        if let Err(e) = sent {
            tracing::warn!("neutral: {e}");
        }
    }
    let restored = params::restore(&ctx.session, &ctx.saved, &ctx.cfg.state_file).await;
    match &restored {
        Ok(()) => {
            tracing::info!("stopped cleanly: neutral, parameters restored, state file removed")
        }
        Err(e) => tracing::error!("{e}"),
    }
    restored
}

/// Longest wait for the autopilot's heartbeat in `rovctl neutral` (s).
pub const NEUTRAL_HEARTBEAT_WAIT_S: f64 = 10.0;

/// `rovctl neutral`: neutral and the originals back from the state file of a daemon that died.
pub async fn neutral(
    cfg: &DaemonConfig,
    autopilot: Option<&str>,
    state_path: PathBuf,
) -> Result<bool, RunError> {
    let Some(saved) =
        super::state_file::read(&state_path).map_err(|e| RunError::Startup(e.to_string()))?
    else {
        tracing::info!(
            "no state file at {}: nothing to restore",
            state_path.display()
        );
        return Ok(false);
    };
    let address = autopilot.unwrap_or(&saved.autopilot).to_owned();
    // systemd runs this as ExecStopPost inside TimeoutStopSec (20 s): wait at most 10 s for the autopilot.
    let mut cfg = cfg.clone();
    cfg.link.heartbeat_wait_s = cfg.link.heartbeat_wait_s.min(NEUTRAL_HEARTBEAT_WAIT_S);
    let cfg = &cfg;
    let session = connect(cfg, &address).await?;
    let gcs_sysid = match params::gcs_sysid(&session).await {
        Ok(id) => id,
        Err(e) => {
            tracing::warn!("{e}; using the state file's {}", saved.gcs_sysid);
            saved.gcs_sysid
        }
    };
    let from = Ident::new(gcs_sysid, cfg.link.component_id);
    let period = Duration::from_secs_f64(1.0 / cfg.rate_hz);
    tracing::info!(
        "neutral 1500 µs on all eight for {:.1} s",
        cfg.output.neutral_hold_s
    );
    params::hold_neutral(
        session.link(),
        from,
        session.autopilot(),
        cfg.output.neutral_hold_s,
        period,
    )
    .await?;
    params::restore(&session, &saved, &state_path)
        .await
        .map_err(RunError::Shutdown)?;
    tracing::info!("neutral sent, parameters restored, state file removed");
    Ok(true)
}
