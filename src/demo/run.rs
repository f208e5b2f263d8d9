//! The run itself: start the plant and the daemon, fly the legs as the operator, stop everything,
//! check what the daemon left behind, and write the results.
//!
//! ```text
//!  demo (GCS 255/190) ──udpout──► rovctl sim (udpin, serves every peer) ◄──udpout── rovctl run
//!        │  heartbeat, arm, stream rates, SIM_CUR_*;                          ▲  overrides as 255/191
//!        │  reads LOCAL_POSITION_NED, ATTITUDE, SERVO_OUTPUT_RAW, SYS_STATUS   │
//!        └──udpout──► rovctl run --operator udpin ──────────────────────────────┘
//!           heartbeat, SET_POSITION_TARGET_LOCAL_NED to 1/191, release;
//!           reads HEARTBEAT, STATUSTEXT, NAMED_VALUE_FLOAT, POSITION_TARGET_LOCAL_NED
//! ```
//!
//! Every exit path goes through [`Demo::shutdown`]: release, SIGTERM to the daemon (its exit path puts
//! the plant at neutral and restores the parameters), a check of the plant's outputs and SERVOn_FUNCTION
//! against what they were before the daemon started, disarm, SIGTERM to the plant.

use super::children::{read_stdout_until, ChildProc, Stopped};
use super::gcs::{self, GroundStation};
use super::mission::{Judge, LegStatus, MissionKind, MissionSettings, Pose};
use super::observe::{Observer, Update};
use super::progress::{LiveMode, Progress, Status};
use super::record::{percentile, EnergyMeter, Sample};
use super::setup::{self, DaemonPaths, DaemonSetup};
use super::soak::{self, SoakMonitor, RSS_PERIOD_S};
use super::summary::{Event, FinalCheck, LegRecord, LegResult, Severity, Source, Summary};
use crate::actuation::NEUTRAL_PWM_US;
use crate::link::client::{ClientError, ClientSettings, OperatorClient};
use crate::link::dialect::MANUAL_CONTROL_DATA;
use crate::link::operator::GotoFrame;
use crate::link::status::DaemonState;
use crate::link::{
    ConnectOptions, Frame, Ident, Link, LinkAddress, LinkError, MavMessage, Subscription,
};
use anyhow::{anyhow, Context};
use std::future::Future;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::pin::Pin;
use std::sync::Arc;
use std::time::{Duration, SystemTime};
use tokio::task::JoinHandle;
use tokio::time::Instant;

/// The daemon's identity: vehicle system 1, MAV_COMP_ID_ONBOARD_COMPUTER.
const DAEMON: Ident = Ident::new(1, crate::link::COMPONENT_ID);
/// The plant's autopilot until its heartbeat says otherwise.
const AUTOPILOT: Ident = Ident::new(1, crate::link::AUTOPILOT_COMPONENT_ID);
/// Ground-station heartbeat period (MAVLink's 1 Hz).
const HEARTBEAT_PERIOD: Duration = Duration::from_secs(1);
/// MANUAL_CONTROL at rest while the demo holds the sticks (before the daemon's overrides flow): fast
/// enough that even at `--speed 4` the plant sees pilot input well inside FS_PILOT_TIMEOUT (3 s).
const PILOT_AT_REST_PERIOD: Duration = Duration::from_millis(100);
/// How long the plant may take to print its address, and to answer its first heartbeat.
const PLANT_START: Duration = Duration::from_secs(15);
/// How long the daemon's start-up may take (heartbeat, parameters, deadman check).
const DAEMON_START: Duration = Duration::from_secs(60);
/// How long a refused first setpoint is retried (the daemon refuses to engage until it has seen the
/// deadman script alive).
const ENGAGE_RETRY: Duration = Duration::from_secs(15);
/// The start pose is averaged over this much plant telemetry.
const START_AVERAGE: Duration = Duration::from_secs(1);
/// Wait after the plant's heartbeat shows it armed, before the first setpoint.
const ARM_SETTLE: Duration = Duration::from_millis(500);
/// SIGTERM grace periods: the daemon holds neutral ≥ 0.5 s and confirms each restored parameter.
const DAEMON_GRACE: Duration = Duration::from_secs(20);
const PLANT_GRACE: Duration = Duration::from_secs(5);
/// Tick of the event loop (children checked, progress drawn).
const TICK: Duration = Duration::from_millis(100);

/// Which controller the daemon runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Controller {
    Pid,
    Mpc,
}

impl Controller {
    pub fn name(self) -> &'static str {
        match self {
            Controller::Pid => "pid",
            Controller::Mpc => "mpc",
        }
    }
}

/// Everything a run needs, validated by the caller.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// The `rovctl` binary the children run (normally `std::env::current_exe()`).
    pub exe: PathBuf,
    /// The daemon's controller (`None`: its config's default).
    pub controller: Option<Controller>,
    pub mission: MissionSettings,
    /// The plant's vehicle file (`rovctl sim --vehicle`), to fly a plant unlike the controller's model.
    pub plant_vehicle: Option<PathBuf>,
    /// The plant vehicle's name (for the summary).
    pub plant_vehicle_name: String,
    /// Water current (north, east, m/s), set through SIM_CUR_SPD / SIM_CUR_DIR.
    pub current_m_s: Option<[f64; 2]>,
    /// Overall wall-clock limit (s).
    pub duration_s: f64,
    /// Output folder (`None`: `out/demo-<timestamp>`).
    pub out_dir: Option<PathBuf>,
    /// Plant speed-up (`rovctl sim --speed`).
    pub speed: f64,
    /// Plant noise seed (`rovctl sim --seed`).
    pub seed: u64,
    pub live: LiveMode,
}

/// A future that completes when the run should stop (Ctrl-C, SIGTERM).
pub type StopSignal = Pin<Box<dyn Future<Output = ()> + Send>>;

/// Runs the demo. `Err` only when nothing could be started (no output folder); every later failure
/// is in the summary (`ok = false`, `faults`).
pub async fn run(opts: DemoOptions, stop: StopSignal) -> anyhow::Result<Summary> {
    let out = setup::output_dir(opts.out_dir.as_deref(), SystemTime::now())?;
    let out = std::fs::canonicalize(&out).unwrap_or(out);
    let mut demo = Demo::new(opts, out, stop)?;
    let flown = demo.fly().await;
    if let Err(e) = flown {
        demo.fault(format!("{e:#}"));
    }
    demo.shutdown().await;
    demo.finish()
}

struct Demo {
    opts: DemoOptions,
    /// The daemon's controller: the option, else its config's default.
    controller: String,
    out: PathBuf,
    tmp: PathBuf,
    started: Instant,
    deadline: Instant,
    stop: Option<StopSignal>,
    interrupted: bool,
    shutting_down: bool,
    sim: Option<ChildProc>,
    daemon: Option<ChildProc>,
    plant: Option<Arc<Link>>,
    operator: Option<Arc<Link>>,
    plant_sub: Option<Subscription>,
    operator_sub: Option<Subscription>,
    heartbeats: Vec<JoinHandle<()>>,
    /// The topside's joystick at rest, from the plant's first heartbeat until the daemon is idle.
    pilot_at_rest: Option<JoinHandle<()>>,
    setup: Option<DaemonSetup>,
    operator_port: u16,
    obs: Observer,
    samples: Vec<Sample>,
    events: Vec<Event>,
    legs: Vec<LegRecord>,
    /// The leg being flown (index into `legs`) and its judge.
    active: Option<(usize, Judge)>,
    energy: EnergyMeter,
    battery_start_j: Option<f64>,
    battery_end_j: Option<f64>,
    solve_ms: Vec<f64>,
    loop_ms: Vec<f64>,
    faults: Vec<String>,
    functions_before: Vec<f32>,
    final_check: Option<FinalCheck>,
    waypoints: Vec<Pose>,
    progress: Progress,
    /// `--mission soak`: the daemon's memory, timing and telemetry files over the run.
    soak: Option<SoakMonitor>,
    daemon_started: Option<Instant>,
}

/// The next frame of an optional subscription (pending forever without one).
async fn next_frame(sub: &mut Option<Subscription>) -> Result<Frame, LinkError> {
    match sub {
        Some(s) => loop {
            if let Some(f) = s.next(Duration::from_secs(3600)).await? {
                return Ok(f);
            }
        },
        None => std::future::pending().await,
    }
}

/// Mean of poses: positions averaged, heading as the circular mean.
fn mean_pose<'a>(poses: impl Iterator<Item = &'a Pose>) -> Option<Pose> {
    let (mut n, mut sum, mut sin, mut cos) = (0usize, [0.0; 3], 0.0, 0.0);
    for p in poses {
        n += 1;
        sum[0] += p.north_m;
        sum[1] += p.east_m;
        sum[2] += p.down_m;
        sin += p.yaw_rad.sin();
        cos += p.yaw_rad.cos();
    }
    (n > 0).then(|| Pose {
        north_m: sum[0] / n as f64,
        east_m: sum[1] / n as f64,
        down_m: sum[2] / n as f64,
        yaw_rad: sin.atan2(cos),
    })
}

/// `listening udpin:IP:PORT` → the address.
fn parse_listening(line: &str) -> Option<SocketAddr> {
    line.trim()
        .strip_prefix("listening udpin:")
        .and_then(|a| a.parse().ok())
}

fn spawn_heartbeat(link: Arc<Link>) -> JoinHandle<()> {
    tokio::spawn(async move {
        let mut tick = tokio::time::interval(HEARTBEAT_PERIOD);
        loop {
            tick.tick().await;
            if let Err(e) = link.send(gcs::GCS, &gcs::heartbeat()).await {
                tracing::debug!("GCS heartbeat on {}: {e}", link.address());
            }
        }
    })
}

/// MANUAL_CONTROL with the sticks centred (throttle 500 is neutral), as a topside with a joystick
/// sends it. ArduSub's pilot-input failsafe ("Lost manual control" after FS_PILOT_TIMEOUT without
/// pilot input) watches it; the daemon's overrides take its place once the daemon runs.
fn spawn_pilot_at_rest(link: Arc<Link>, autopilot: Ident) -> JoinHandle<()> {
    let at_rest = MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
        target: autopilot.system_id,
        x: 0,
        y: 0,
        z: 500,
        r: 0,
        ..MANUAL_CONTROL_DATA::DEFAULT
    });
    tokio::spawn(async move {
        let mut tick = tokio::time::interval(PILOT_AT_REST_PERIOD);
        loop {
            tick.tick().await;
            if let Err(e) = link.send(gcs::GCS, &at_rest).await {
                tracing::debug!("MANUAL_CONTROL at rest on {}: {e}", link.address());
            }
        }
    })
}

impl Demo {
    fn new(opts: DemoOptions, out: PathBuf, stop: StopSignal) -> anyhow::Result<Self> {
        let tmp = std::env::temp_dir().join(format!(
            "rovctl-demo-{}-{}",
            std::process::id(),
            setup::utc_stamp(SystemTime::now())
        ));
        std::fs::create_dir_all(&tmp)
            .with_context(|| format!("cannot create {}", tmp.display()))?;
        let started = Instant::now();
        let deadline = started + Duration::from_secs_f64(opts.duration_s);
        let progress = Progress::new(opts.live);
        let opts_kind = opts.mission.kind;
        let controller = match opts.controller {
            Some(c) => c.name().to_owned(),
            None => setup::default_controller()?,
        };
        Ok(Demo {
            opts,
            controller,
            out,
            tmp,
            started,
            deadline,
            stop: Some(stop),
            interrupted: false,
            shutting_down: false,
            sim: None,
            daemon: None,
            plant: None,
            operator: None,
            plant_sub: None,
            operator_sub: None,
            heartbeats: Vec::new(),
            pilot_at_rest: None,
            setup: None,
            operator_port: 0,
            obs: Observer::new(AUTOPILOT, DAEMON),
            samples: Vec::new(),
            events: Vec::new(),
            legs: Vec::new(),
            active: None,
            energy: EnergyMeter::default(),
            battery_start_j: None,
            battery_end_j: None,
            solve_ms: Vec::new(),
            loop_ms: Vec::new(),
            faults: Vec::new(),
            functions_before: Vec::new(),
            final_check: None,
            waypoints: Vec::new(),
            progress,
            soak: (opts_kind == MissionKind::Soak).then(SoakMonitor::default),
            daemon_started: None,
        })
    }

    fn fault(&mut self, text: String) {
        if !self.faults.contains(&text) {
            self.progress.note(&format!("demo: {text}"));
            self.faults.push(text);
        }
    }

    fn gcs<'a>(&self, link: &'a Link) -> GroundStation<'a> {
        GroundStation {
            link,
            autopilot: self.obs.autopilot,
            reply_timeout: Duration::from_secs(1),
            attempts: 3,
        }
    }

    // ---- the event loop ----

    /// Why the run must stop now, if it must.
    fn abort_reason(&mut self) -> Option<String> {
        if self.shutting_down {
            return None;
        }
        if self.interrupted {
            return Some("interrupted (Ctrl-C or SIGTERM)".into());
        }
        if Instant::now() >= self.deadline {
            return Some(format!(
                "the --duration limit of {:.0} s was reached",
                self.opts.duration_s
            ));
        }
        for child in [&mut self.sim, &mut self.daemon].into_iter().flatten() {
            if let Some(status) = child.exited() {
                return Some(format!(
                    "{} exited unexpectedly ({status}); the end of {}:\n{}",
                    child.name,
                    child.log.display(),
                    child.log_tail(15)
                ));
            }
        }
        self.events
            .iter()
            .find(|e| e.severity == Severity::Failsafe)
            .map(|e| format!("failsafe ({:?}): {}", e.source, e.text))
    }

    /// Handles frames until `done` holds; fails on `timeout` (wall clock), a fault or a stop signal.
    async fn pump(
        &mut self,
        timeout: Duration,
        what: &str,
        done: impl Fn(&Self) -> bool,
    ) -> anyhow::Result<()> {
        let deadline = Instant::now() + timeout;
        let mut tick = tokio::time::interval(TICK);
        loop {
            if done(self) {
                return Ok(());
            }
            if let Some(reason) = self.abort_reason() {
                return Err(anyhow!("{reason}"));
            }
            if Instant::now() >= deadline {
                return Err(anyhow!("{what}: not within {:.0} s", timeout.as_secs_f64()));
            }
            let (plant_sub, operator_sub, stop) =
                (&mut self.plant_sub, &mut self.operator_sub, &mut self.stop);
            let listen_for_stop = stop.is_some() && !self.shutting_down;
            tokio::select! {
                () = async { if let Some(s) = stop.as_mut() { s.await } }, if listen_for_stop => {
                    self.stop = None;
                    self.interrupted = true;
                }
                f = next_frame(plant_sub) => match f {
                    Ok(f) => self.on_plant(&f),
                    Err(e) => {
                        self.plant_sub = None;
                        return Err(anyhow!("the plant's link: {e}"));
                    }
                },
                f = next_frame(operator_sub) => match f {
                    Ok(f) => self.on_daemon(&f),
                    Err(e) => {
                        self.operator_sub = None;
                        return Err(anyhow!("the daemon's operator link: {e}"));
                    }
                },
                _ = tick.tick() => self.on_tick(),
                _ = tokio::time::sleep_until(deadline) => {}
            }
        }
    }

    /// Handles every frame already received, without waiting.
    fn drain(&mut self) {
        while let Some(Ok(Some(f))) = self.plant_sub.as_mut().map(Subscription::try_next) {
            self.on_plant(&f);
        }
        while let Some(Ok(Some(f))) = self.operator_sub.as_mut().map(Subscription::try_next) {
            self.on_daemon(&f);
        }
    }

    /// Waits `d` (wall clock) while handling frames.
    async fn pause(&mut self, d: Duration) -> anyhow::Result<()> {
        let until = Instant::now() + d;
        self.pump(d + Duration::from_secs(1), "pause", |_| {
            Instant::now() >= until
        })
        .await
    }

    fn on_plant(&mut self, f: &Frame) {
        let u = self.obs.plant_frame(f);
        self.apply(u);
    }

    fn on_daemon(&mut self, f: &Frame) {
        let u = self.obs.daemon_frame(f);
        self.apply(u);
    }

    fn leg_number(&self) -> usize {
        self.active.as_ref().map_or(0, |(k, _)| k + 1)
    }

    fn apply(&mut self, u: Update) {
        let leg = self.leg_number();
        for mut e in u.events {
            e.leg = leg;
            self.on_event(e);
        }
        if let Some((t, v, i)) = u.power {
            let de = self.energy.add(t, v, i);
            if let Some((k, _)) = &self.active {
                self.legs[*k].energy_j += de;
            }
        }
        let since_daemon_s = self.daemon_started.map(|t| t.elapsed().as_secs_f64());
        if let (Some(soak), Some(t)) = (&mut self.soak, since_daemon_s) {
            if let Some(ms) = u.loop_ms {
                soak.loop_ms.push((t, ms));
            }
            if let Some(ms) = u.solve_ms {
                soak.solve_ms.push((t, ms));
            }
        }
        if let Some(ms) = u.loop_ms {
            self.progress.loop_sample(ms);
            if self.active.is_some() {
                self.loop_ms.push(ms);
            }
            if let Some((k, _)) = &self.active {
                self.legs[*k].loop_ms.push(ms);
            }
        }
        if let Some(ms) = u.solve_ms {
            if let Some((k, _)) = &self.active {
                self.legs[*k].solve_ms.push(ms);
                self.solve_ms.push(ms);
            }
        }
        if let Some(s) = u.sample {
            self.on_sample(s);
        }
    }

    fn on_event(&mut self, mut e: Event) {
        if self.shutting_down && e.severity == Severity::Failsafe {
            // The daemon's own stop path and the plant after it are checked by the final check;
            // what they say on the way down is listed, not counted.
            e.severity = Severity::Warning;
            e.text = format!("{} (during shutdown)", e.text);
        }
        let show = e.source == Source::Daemon || e.severity != Severity::Info;
        if show {
            self.progress.note(&format!(
                "  {:?}{}: {}",
                e.source,
                match e.severity {
                    Severity::Info => "",
                    Severity::Warning => " warning",
                    Severity::Failsafe => " FAILSAFE",
                },
                e.text
            ));
        }
        if e.severity == Severity::Failsafe {
            if let Some((k, _)) = &self.active {
                self.legs[*k].failsafes += 1;
            }
        }
        self.events.push(e);
    }

    fn on_sample(&mut self, mut s: Sample) {
        s.leg = self.leg_number();
        if let Some((k, judge)) = &mut self.active {
            let rec = &mut self.legs[*k];
            s.judge_against(Some(&rec.leg));
            let started = rec.started_s.unwrap_or(f64::NEG_INFINITY);
            if s.t_s >= started && rec.status.is_none() {
                rec.add_sample(&s);
                let status = judge.update(s.t_s, &s.pose);
                if status != LegStatus::Flying {
                    rec.status = Some(status);
                    rec.ended_s = Some(s.t_s);
                    rec.arrived_s = match status {
                        LegStatus::Reached { .. } => judge.inside_since_s(),
                        _ => None,
                    };
                }
            }
        } else {
            s.judge_against(None);
        }
        self.samples.push(s);
    }

    fn on_tick(&mut self) {
        if let (Some(soak), Some(t0)) = (&mut self.soak, self.daemon_started) {
            let pid = self.daemon.as_ref().and_then(ChildProc::pid);
            soak.tick(
                t0.elapsed().as_secs_f64(),
                pid,
                &soak::telemetry_dir(&self.out),
            );
        }
        let status = self.status();
        self.progress.tick(&status);
    }

    fn status(&self) -> Status {
        let pose = self.obs.pose();
        let (pos_err_m, yaw_err_deg, hold_s, name, k) = match &self.active {
            Some((k, judge)) => {
                let to = self.legs[*k].leg.to;
                let hold = judge
                    .inside_since_s()
                    .zip(self.obs.plant_t_s)
                    .map(|(since, now)| now - since);
                (
                    pose.map(|p| p.distance_m(&to)),
                    pose.map(|p| p.yaw_error_rad(&to).to_degrees()),
                    hold,
                    self.legs[*k].leg.name.clone(),
                    k + 1,
                )
            }
            None => (None, None, None, "-".to_owned(), 0),
        };
        Status {
            elapsed_s: self.started.elapsed().as_secs_f64(),
            waypoint: k,
            waypoints: self.legs.len(),
            leg_name: name,
            pos_err_m,
            yaw_err_deg,
            hold_s,
            depth_m: pose.map(|p| p.down_m),
            controller: self.controller.clone(),
            daemon_state: self
                .obs
                .daemon_state
                .map_or("daemon -", DaemonState::name)
                .to_owned(),
        }
    }

    // ---- the flight ----

    async fn fly(&mut self) -> anyhow::Result<()> {
        self.progress
            .note(&format!("rovctl demo: output in {}", self.out.display()));
        let plant = self.start_plant().await?;
        self.prepare_plant(&plant).await?;
        let operator = self.start_daemon().await?;
        self.pump(DAEMON_START, "the daemon's start-up (state idle)", |d| {
            d.obs.daemon_state == Some(DaemonState::Idle)
        })
        .await?;
        // The daemon's neutral overrides are the plant's pilot input from here on; two sources of
        // overrides would fight in PASSTHROUGH output mode.
        if let Some(h) = self.pilot_at_rest.take() {
            h.abort();
        }
        self.progress.note("daemon ready (idle)");
        self.pump(
            Duration::from_secs(5),
            "the plant's position and attitude",
            |d| d.obs.pose().is_some(),
        )
        .await?;
        // The start pose: the mean of a second of position reports, not one noisy sample.
        let span_s = START_AVERAGE.as_secs_f64();
        let t_end = self.obs.plant_t_s.unwrap_or(0.0) + span_s;
        let wall = Duration::from_secs_f64(3.0 * span_s / self.opts.speed);
        self.pump(wall, "a second of plant telemetry", |d| {
            d.obs.plant_t_s.is_some_and(|t| t >= t_end)
        })
        .await?;
        let start = mean_pose(
            self.samples
                .iter()
                .rev()
                .take_while(|s| s.t_s >= t_end - span_s)
                .map(|s| &s.pose),
        )
        .or_else(|| self.obs.pose())
        .ok_or_else(|| anyhow!("no start pose"))?;
        let limits = self
            .setup
            .as_ref()
            .map(|s| s.limits)
            .ok_or_else(|| anyhow!("no daemon set-up"))?;
        let legs = self.opts.mission.legs(&start, &limits);
        self.waypoints = std::iter::once(start)
            .chain(legs.iter().map(|l| l.to))
            .collect();
        self.legs = legs
            .into_iter()
            .enumerate()
            .map(|(k, leg)| LegRecord::new(k + 1, leg))
            .collect();
        self.progress.note(&format!(
            "mission {}: {} waypoints from N {:.2} E {:.2} D {:.2} m, heading {:.0}°",
            self.opts.mission.kind.name(),
            self.legs.len(),
            start.north_m,
            start.east_m,
            start.down_m,
            start.yaw_rad.to_degrees()
        ));
        self.obs.disarm_expected = false;
        self.gcs(&plant)
            .arm(true)
            .await
            .context("arming the plant")?;
        self.pump(Duration::from_secs(3), "the plant armed", |d| {
            d.obs.plant_armed == Some(true)
        })
        .await?;
        // The daemon learns of the arming from the same heartbeat; give it a moment to read it.
        self.pause(ARM_SETTLE).await?;
        self.progress.note("plant armed");
        if self.soak.is_some() {
            return self.fly_soak(&operator).await;
        }
        for k in 0..self.legs.len() {
            self.fly_leg(k, &operator).await?;
        }
        Ok(())
    }

    /// The soak's legs: a leg that times out is recorded and the survey goes on (the soak judges the
    /// daemon over time; the square mission judges the tracking), and once `soak_s` of plant time has
    /// been flown the remaining lanes are skipped and the vehicle surfaces.
    async fn fly_soak(&mut self, operator: &Link) -> anyhow::Result<()> {
        let last = self.legs.len().saturating_sub(1);
        for k in 0..self.legs.len() {
            let flown_s = self
                .legs
                .first()
                .and_then(|l| l.started_s)
                .zip(self.obs.plant_t_s)
                .map_or(0.0, |(a, b)| b - a);
            if k != last && flown_s >= self.opts.mission.soak_s {
                continue;
            }
            match self.fly_leg(k, operator).await {
                Err(e) if self.legs[k].status == Some(LegStatus::TimedOut) => {
                    self.progress.note(&format!("soak: {e:#}; going on"));
                }
                other => other?,
            }
        }
        Ok(())
    }

    async fn start_plant(&mut self) -> anyhow::Result<Arc<Link>> {
        let mut args: Vec<String> = vec![
            "sim".into(),
            "--listen".into(),
            "udpin:127.0.0.1:0".into(),
            "--seed".into(),
            self.opts.seed.to_string(),
            "--speed".into(),
            self.opts.speed.to_string(),
            "--log".into(),
            "info".into(),
        ];
        if let Some(v) = &self.opts.plant_vehicle {
            args.push("--vehicle".into());
            args.push(v.display().to_string());
        }
        let log = self.out.join("sim.log");
        let (child, stdout) = ChildProc::spawn("rovctl sim", &self.opts.exe, &args, &log, true)?;
        self.sim = Some(child);
        let stdout = stdout.ok_or_else(|| anyhow!("rovctl sim: no stdout"))?;
        let addr = match read_stdout_until(stdout, &log, PLANT_START, parse_listening).await {
            Ok(a) => a,
            Err(e) => {
                let tail = self
                    .sim
                    .as_ref()
                    .map(|c| c.log_tail(15))
                    .unwrap_or_default();
                return Err(anyhow!(
                    "rovctl sim did not start: {e}; the end of {}:\n{tail}",
                    log.display()
                ));
            }
        };
        let address = LinkAddress::parse(&format!("udpout:{addr}"))?;
        let link = Arc::new(Link::open(&address, &ConnectOptions::default()).await?);
        self.plant_sub = Some(link.subscribe());
        self.plant = Some(link.clone());
        self.heartbeats.push(spawn_heartbeat(link.clone()));
        let pid = self.sim.as_ref().and_then(ChildProc::pid).unwrap_or(0);
        self.progress
            .note(&format!("plant: rovctl sim (pid {pid}) on {addr}"));
        self.pump(PLANT_START, "the plant's heartbeat", |d| {
            d.obs.plant_armed.is_some()
        })
        .await?;
        self.pilot_at_rest = Some(spawn_pilot_at_rest(link.clone(), self.obs.autopilot));
        Ok(link)
    }

    /// Current, the saved output functions, stream rates.
    async fn prepare_plant(&mut self, plant: &Link) -> anyhow::Result<()> {
        let gcs = self.gcs(plant);
        if let Some([n, e]) = self.opts.current_m_s {
            let speed = n.hypot(e) as f32;
            // SIM_CUR_DIR: the direction the water flows towards, degrees from north.
            let dir = (e.atan2(n).to_degrees().rem_euclid(360.0)) as f32;
            for (name, value) in [("SIM_CUR_SPD", speed), ("SIM_CUR_DIR", dir)] {
                let echo = gcs.set_param(name, value).await?;
                if (echo - value).abs() > 1e-3 * value.abs().max(1.0) {
                    return Err(anyhow!(
                        "the plant refused {name} = {value} (it reports {echo})"
                    ));
                }
            }
        }
        let mut before = Vec::with_capacity(8);
        for k in 1..=8 {
            let (v, _) = gcs.read_param(&format!("SERVO{k}_FUNCTION")).await?;
            before.push(v);
        }
        self.functions_before = before;
        let streams = self.setup_streams()?;
        for (message, hz) in streams {
            gcs.set_rate(message, hz).await?;
        }
        Ok(())
    }

    fn setup_streams(&mut self) -> anyhow::Result<Vec<(&'static str, f64)>> {
        if self.setup.is_none() {
            let port = setup::free_udp_port()?;
            self.operator_port = port;
            // The daemon talks to the plant as a UDP client, as the demo does.
            let plant_addr = self
                .plant
                .as_ref()
                .map(|l| l.address().to_owned())
                .ok_or_else(|| anyhow!("no plant link"))?;
            let state_file = self.tmp.join("state.json");
            let telemetry_dir = soak::telemetry_dir(&self.out);
            self.setup = Some(setup::daemon_config(&DaemonPaths {
                autopilot: &plant_addr,
                operator: &format!("udpin:127.0.0.1:{port}"),
                controller: &self.controller,
                state_file: &state_file,
                telemetry_dir: &telemetry_dir,
                telemetry_limits: self
                    .soak
                    .is_some()
                    .then_some((soak::SOAK_MAX_FILE_MB, soak::SOAK_KEEP_FILES)),
            })?);
        }
        Ok(self
            .setup
            .as_ref()
            .map(|s| s.streams.clone())
            .unwrap_or_default())
    }

    async fn start_daemon(&mut self) -> anyhow::Result<Arc<Link>> {
        let setup = self
            .setup
            .as_ref()
            .ok_or_else(|| anyhow!("no daemon set-up"))?;
        let config = self.out.join("rovctl.toml");
        std::fs::write(&config, &setup.toml)
            .with_context(|| format!("cannot write {}", config.display()))?;
        let args: Vec<String> = vec![
            "run".into(),
            "--config".into(),
            config.display().to_string(),
            "--log".into(),
            "info".into(),
        ];
        let log = self.out.join("daemon.log");
        let (child, _) = ChildProc::spawn("rovctl run", &self.opts.exe, &args, &log, false)?;
        self.daemon = Some(child);
        self.daemon_started = Some(Instant::now());
        let address = LinkAddress::parse(&format!("udpout:127.0.0.1:{}", self.operator_port))?;
        let link = Arc::new(Link::open(&address, &ConnectOptions::default()).await?);
        self.operator_sub = Some(link.subscribe());
        self.operator = Some(link.clone());
        self.heartbeats.push(spawn_heartbeat(link.clone()));
        let pid = self.daemon.as_ref().and_then(ChildProc::pid).unwrap_or(0);
        self.progress.note(&format!(
            "daemon: rovctl run (pid {pid}), controller {}, operator link {address}",
            self.controller
        ));
        Ok(link)
    }

    fn client<'a>(&self, link: &'a Link, attempts: u32) -> OperatorClient<'a> {
        OperatorClient::new(
            link,
            ClientSettings {
                me: gcs::GCS,
                daemon: DAEMON,
                reply_timeout: Duration::from_secs(1),
                attempts,
            },
        )
    }

    /// Sends leg `k`'s setpoint and flies it until it is decided.
    async fn fly_leg(&mut self, k: usize, operator: &Link) -> anyhow::Result<()> {
        let leg = self.legs[k].leg.clone();
        let n = self.legs.len();
        let client = self.client(operator, 3);
        let first_try = Instant::now();
        loop {
            let sent = client
                .send_goto(
                    GotoFrame::LocalNed,
                    Some(leg.to.north_m),
                    Some(leg.to.east_m),
                    Some(leg.to.down_m),
                    Some(leg.to.yaw_rad),
                )
                .await;
            match sent {
                Ok(_) => break,
                // Engaging is refused until the daemon has seen the deadman script alive.
                Err(ClientError::Refused { text, .. })
                    if k == 0 && first_try.elapsed() < ENGAGE_RETRY =>
                {
                    tracing::debug!("first setpoint refused ({text:?}); retrying");
                    self.pause(Duration::from_secs(1)).await?;
                }
                Err(e) => return Err(anyhow!("waypoint {}/{n} ({}): {e}", k + 1, leg.name)),
            }
        }
        // Frames that arrived while the setpoint was on its way bring the plant clock up to now.
        self.drain();
        let t0 = self
            .obs
            .plant_t_s
            .ok_or_else(|| anyhow!("no plant clock"))?;
        if k == 0 {
            self.battery_start_j = self.obs.battery_energy_j;
        }
        self.legs[k].started_s = Some(t0);
        self.active = Some((k, Judge::new(&leg, &self.opts.mission, t0)));
        self.progress.note(&format!(
            "waypoint {}/{n} {}: N {:.2} E {:.2} D {:.2} m, yaw {:.0}° (timeout {:.0} s)",
            k + 1,
            leg.name,
            leg.to.north_m,
            leg.to.east_m,
            leg.to.down_m,
            leg.to.yaw_rad.to_degrees(),
            leg.timeout_s
        ));
        // The judge times out on the plant clock; the wall-clock bound only catches a stalled plant.
        let wall = Duration::from_secs_f64(leg.timeout_s / self.opts.speed + 10.0);
        let what = format!("waypoint {}/{n} ({})", k + 1, leg.name);
        let flown = self.pump(wall, &what, |d| d.legs[k].status.is_some()).await;
        self.battery_end_j = self.obs.battery_energy_j;
        flown?;
        let rec = &self.legs[k];
        let summary = rec.summary();
        match rec.status {
            Some(LegStatus::Reached { .. }) => {
                self.progress.note(&format!(
                    "waypoint {}/{n} {} reached in {:.1} s (hold error {} m, path RMS {} m)",
                    k + 1,
                    leg.name,
                    summary.time_s.unwrap_or(f64::NAN),
                    summary.hold_err_m.map_or("-".into(), |e| format!("{e:.3}")),
                    summary.path_rms_m.map_or("-".into(), |e| format!("{e:.3}")),
                ));
                self.active = None;
                Ok(())
            }
            _ => {
                self.active = None;
                Err(anyhow!(
                    "waypoint {}/{n} ({}) not reached within {:.0} s (tolerance {:.2} m, {:.1}° for {:.1} s)",
                    k + 1,
                    leg.name,
                    leg.timeout_s,
                    self.opts.mission.tolerance_m,
                    self.opts.mission.tolerance_yaw_rad.to_degrees(),
                    self.opts.mission.hold_s
                ))
            }
        }
    }

    // ---- the way down ----

    async fn shutdown(&mut self) {
        self.shutting_down = true;
        if let Some((k, _)) = self.active.take() {
            let rec = &mut self.legs[k];
            rec.aborted = true;
            rec.ended_s = self.obs.plant_t_s;
            self.battery_end_j = self.obs.battery_energy_j;
        }
        let daemon_alive = self.daemon.as_mut().is_some_and(|d| d.exited().is_none());
        if let (Some(op), true) = (self.operator.clone(), daemon_alive) {
            if let Err(e) = self.client(&op, 1).release().await {
                self.progress.note(&format!("demo: release: {e}"));
            }
        }
        let daemon_exit = match self.daemon.as_mut() {
            Some(d) => {
                self.progress.note("stopping the daemon (SIGTERM)");
                Some(d.stop(DAEMON_GRACE).await)
            }
            None => None,
        };
        if let Some(exit) = &daemon_exit {
            // An exit before the SIGTERM was already reported as a fault when it happened.
            let clean = matches!(exit, Stopped::Terminated(s) if s.success())
                || matches!(exit, Stopped::Before(_));
            if !clean {
                self.fault(format!("the daemon did not stop cleanly: {exit}"));
            }
        }
        let plant = self.plant.clone();
        let sim_alive = self.sim.as_mut().is_some_and(|s| s.exited().is_none());
        if let (Some(plant), true) = (plant, sim_alive) {
            if let Some(exit) = daemon_exit {
                self.final_check(&plant, exit).await;
            }
            if self.obs.plant_armed == Some(true) {
                self.obs.disarm_expected = true;
                if let Err(e) = self.gcs(&plant).arm(false).await {
                    self.fault(format!("disarming the plant: {e:#}"));
                }
            }
        }
        for h in self.heartbeats.drain(..).chain(self.pilot_at_rest.take()) {
            h.abort();
        }
        if let Some(sim) = self.sim.as_mut() {
            let exit = sim.stop(PLANT_GRACE).await;
            if !matches!(&exit, Stopped::Terminated(_)) {
                self.fault(format!("the plant did not stop cleanly: {exit}"));
            }
        }
        self.progress.finish();
        let _ = std::fs::remove_dir_all(&self.tmp);
    }

    /// The plant's outputs and SERVOn_FUNCTION after the daemon stopped.
    async fn final_check(&mut self, plant: &Link, exit: Stopped) {
        self.drain();
        let seen = self.obs.pwm_count;
        let fresh = self
            .pump(
                Duration::from_secs(3),
                "SERVO_OUTPUT_RAW after the daemon stopped",
                |d| d.obs.pwm_count >= seen + 2,
            )
            .await;
        let pwm = fresh.ok().and(self.obs.pwm_us);
        let mut after = Vec::with_capacity(8);
        for k in 1..=8 {
            match self
                .gcs(plant)
                .read_param(&format!("SERVO{k}_FUNCTION"))
                .await
            {
                Ok((v, _)) => after.push(v),
                Err(e) => {
                    self.fault(format!(
                        "reading SERVO{k}_FUNCTION after the daemon stopped: {e:#}"
                    ));
                    break;
                }
            }
        }
        let neutral = pwm.is_some_and(|p| p.iter().all(|&us| us == NEUTRAL_PWM_US));
        let restored = after.len() == 8 && after == self.functions_before;
        if !neutral {
            self.fault(format!(
                "after the daemon stopped the plant's outputs are not neutral: {pwm:?}"
            ));
        }
        if !restored {
            self.fault(format!(
                "after the daemon stopped SERVO1..8_FUNCTION are {after:?}, not the {:?} they were before it started",
                self.functions_before
            ));
        }
        self.final_check = Some(FinalCheck {
            servo_pwm_us: pwm,
            neutral,
            functions_before: self.functions_before.clone(),
            functions_after: after,
            restored,
            daemon_exit: exit.to_string(),
        });
    }

    // ---- the results ----

    fn finish(mut self) -> anyhow::Result<Summary> {
        let soak = self.soak.as_ref().zip(self.daemon_started).map(|(m, t0)| {
            // The daemon has stopped by now: the run ends at the last sample taken while it ran.
            let end_s = m
                .rss
                .last()
                .map_or(t0.elapsed().as_secs_f64(), |r| r.0.max(RSS_PERIOD_S));
            m.report(end_s, soak::SOAK_KEEP_FILES as usize)
        });
        if let Some(r) = soak.as_ref().filter(|r| !r.ok) {
            self.fault(format!(
                "soak: {}",
                r.table().trim_end().replace('\n', "; ")
            ));
        }
        let legs: Vec<_> = self.legs.iter().map(LegRecord::summary).collect();
        let reached = legs
            .iter()
            .filter(|l| l.result == LegResult::Reached)
            .count();
        if legs.is_empty() && self.faults.is_empty() {
            self.fault("no waypoint was flown".into());
        }
        let first = self.legs.first().and_then(|l| l.started_s);
        let last = self.legs.iter().rev().find_map(|l| l.ended_s);
        let current = self.opts.current_m_s.unwrap_or([0.0, 0.0]);
        let final_ok = self
            .final_check
            .as_ref()
            .is_some_and(|f| f.neutral && f.restored);
        let all_reached = if self.soak.is_some() {
            // Skipped lanes and timed-out legs are in the table; the soak's own checks decide.
            reached > 0 && soak.as_ref().is_some_and(|r| r.ok)
        } else {
            reached == legs.len()
        };
        let ok = self.faults.is_empty() && all_reached && !legs.is_empty() && final_ok;
        let summary = Summary {
            ok,
            mission: self.opts.mission.kind.name().to_owned(),
            controller: self.controller.clone(),
            plant_vehicle: self.opts.plant_vehicle_name.clone(),
            current_m_s: current,
            reached,
            waypoints: legs.len(),
            hold_s: self.opts.mission.hold_s,
            energy_j: legs.iter().fold(0.0, |e, l| e + l.energy_j),
            pwm_variation_us_s: smoothness_over(&self.legs).map(|m| m.pwm_variation_us_s),
            reversals_per_s: smoothness_over(&self.legs).map(|m| m.reversals_per_s),
            legs,
            mission_s: first.zip(last).map(|(a, b)| b - a),
            battery_energy_j: self
                .battery_start_j
                .zip(self.battery_end_j)
                .map(|(a, b)| b - a),
            solve_p99_ms: percentile(
                &self
                    .solve_ms
                    .iter()
                    .copied()
                    .filter(|v| *v > 0.0)
                    .collect::<Vec<_>>(),
                0.99,
            ),
            loop_p99_ms: percentile(&self.loop_ms, 0.99),
            events: self.events.clone(),
            faults: self.faults.clone(),
            final_check: self.final_check.clone(),
            soak,
            out_dir: self.out.display().to_string(),
        };
        self.write_outputs(&summary)?;
        Ok(summary)
    }

    fn write_outputs(&self, summary: &Summary) -> anyhow::Result<()> {
        let out = &self.out;
        super::record::write_csv(&out.join("samples.csv"), &self.samples)
            .context("writing samples.csv")?;
        std::fs::write(
            out.join("summary.json"),
            serde_json::to_string_pretty(summary)?,
        )
        .context("writing summary.json")?;
        std::fs::write(out.join("summary.txt"), summary.table()).context("writing summary.txt")?;
        write_plots(out, &self.samples, &self.waypoints, summary)?;
        Ok(())
    }
}

#[cfg(feature = "plots")]
fn write_plots(
    out: &Path,
    samples: &[Sample],
    waypoints: &[Pose],
    s: &Summary,
) -> anyhow::Result<()> {
    if samples.is_empty() {
        return Ok(());
    }
    let title = format!("rovctl demo ({}, {})", s.mission, s.controller);
    super::plot::write_all(out, samples, waypoints, &title).context("writing the plots")?;
    Ok(())
}

/// PWM variation and reversals over every leg's samples (the legs' sums over their summed time).
fn smoothness_over(legs: &[LegRecord]) -> Option<crate::bench::smoothness::Smoothness> {
    let time_s: f64 = legs.iter().map(LegRecord::sample_time_s).sum();
    let mut total = crate::bench::smoothness::SmoothnessCounter::default();
    for l in legs {
        total.variation_us += l.smooth.variation_us;
        total.reversals += l.smooth.reversals;
    }
    (time_s > 0.0).then(|| total.result(time_s))
}

#[cfg(not(feature = "plots"))]
fn write_plots(_: &Path, _: &[Sample], _: &[Pose], _: &Summary) -> anyhow::Result<()> {
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_pose_averages_positions_and_headings_across_the_wrap() {
        let a = Pose {
            north_m: 1.0,
            east_m: 2.0,
            down_m: 0.0,
            yaw_rad: 179f64.to_radians(),
        };
        let b = Pose {
            north_m: 3.0,
            east_m: 4.0,
            down_m: 1.0,
            yaw_rad: -179f64.to_radians(),
        };
        let m = mean_pose([a, b].iter()).unwrap();
        assert_eq!((m.north_m, m.east_m, m.down_m), (2.0, 3.0, 0.5));
        // 179° and −179° average to 180°, not 0°.
        assert!(
            (m.yaw_rad.abs() - std::f64::consts::PI).abs() < 1e-12,
            "{}",
            m.yaw_rad
        );
        assert_eq!(mean_pose(std::iter::empty()), None);
    }

    #[test]
    fn the_plants_address_line() {
        assert_eq!(
            parse_listening("listening udpin:127.0.0.1:40123\n"),
            Some("127.0.0.1:40123".parse().unwrap())
        );
        assert_eq!(parse_listening("listening tcpin:127.0.0.1:5760"), None);
        assert_eq!(parse_listening("something else"), None);
    }
}
