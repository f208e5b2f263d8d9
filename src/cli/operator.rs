//! Operator tools: `rovctl goto`, `rovctl hold`, `rovctl release`, `rovctl controller`.
//!
//! They speak the same messages a ground station does (SET_POSITION_TARGET_LOCAL_NED, COMMAND_LONG;
//! see the README's command table) to rovctl's component 191, wait for the answer and print it. A
//! refusal (outside the envelope, not signed, not possible now) is printed with the limit rovctl named
//! and ends with exit code 1; bad arguments end with exit code 2 before anything is sent.
//!
//! `goto … --wait` and `hold --wait` stay on: a ground-station heartbeat every second (so rovctl does
//! not declare the operator lost), one progress line a second (distance and heading error to the target,
//! from rovctl's `dist_m` / `hdg_err` NAMED_VALUE_FLOATs, and rovctl's state) until the target is reached
//! within the tolerances (exit 0), rovctl stops driving (exit 1), or `--wait-timeout` passes (exit 1).
//! Ctrl-C sends hold or release as `--on-interrupt` says, then exits 130.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use rovctl::link::client::{daemon_state_name, Ack, ClientSettings, OperatorClient};
use rovctl::link::dialect::{self, MavType};
use rovctl::link::operator::{ControllerKind, GotoFrame};
use rovctl::link::signing::SigningSetup;
use rovctl::link::status::{self, DaemonState};
use rovctl::link::MavMessage;
use rovctl::link::{ConnectOptions, Ident, Link, LinkAddress, SigningKey, COMPONENT_ID};

/// Where rovctl is and who we are.
#[derive(clap::Args)]
pub struct ConnectArgs {
    /// rovctl's operator endpoint (or the autopilot router), e.g. udpout:192.168.2.2:14600.
    #[arg(long, value_name = "ADDR")]
    connect: String,
    /// The vehicle's system id (rovctl is component 191 of it).
    #[arg(long, value_name = "ID", default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..))]
    system_id: u8,
    /// Our system id (255: the usual ground-station id).
    #[arg(long, value_name = "ID", default_value_t = 255, value_parser = clap::value_parser!(u8).range(1..))]
    my_system_id: u8,
    /// MAVLink 2 signing key file (64 hex digits), when rovctl requires signed commands.
    #[arg(long, value_name = "FILE")]
    key: Option<PathBuf>,
    /// Seconds to wait for each answer.
    #[arg(long, value_name = "S", default_value_t = 1.0)]
    timeout: f64,
}

/// The frame of a goto's numbers.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Frame {
    /// X north, Y east, Z depth (m) from the EKF origin; yaw from north.
    Local,
    /// Offsets north, east, down from the present position; yaw absolute.
    Offset,
    /// Offsets forward, right, down from the present pose; yaw relative to the present heading.
    Body,
}

#[derive(clap::Args)]
pub struct GotoArgs {
    /// North (or forward) in m.
    #[arg(allow_negative_numbers = true)]
    x: f64,
    /// East (or right) in m.
    #[arg(allow_negative_numbers = true)]
    y: f64,
    /// Depth (or down offset) in m, positive down.
    #[arg(allow_negative_numbers = true)]
    z: f64,
    /// Yaw in degrees (clockwise from north, or relative in the body frame).
    #[arg(allow_negative_numbers = true)]
    yaw_deg: f64,
    #[arg(long, value_enum, default_value_t = Frame::Local)]
    frame: Frame,
    #[command(flatten)]
    wait: WaitArgs,
    #[command(flatten)]
    connect: ConnectArgs,
}

#[derive(clap::Args)]
pub struct HoldArgs {
    #[command(flatten)]
    wait: WaitArgs,
    #[command(flatten)]
    connect: ConnectArgs,
}

/// What Ctrl-C does while `--wait`ing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum OnInterrupt {
    /// Hold where the vehicle is now.
    Hold,
    /// Release: neutral thrust (the positively buoyant vehicle rises).
    Release,
}

#[derive(clap::Args, Clone, Copy, Debug)]
pub struct WaitArgs {
    /// Stay until the target is reached: keep a ground-station heartbeat going and show progress.
    #[arg(long)]
    wait: bool,
    /// Reached: the estimate within this distance of the target (m).
    #[arg(long, value_name = "M", default_value_t = 0.2)]
    tolerance_m: f64,
    /// Reached: the heading within this of the target's (deg).
    #[arg(long, value_name = "DEG", default_value_t = 5.0)]
    tolerance_deg: f64,
    /// Stop waiting after this long (s; `--timeout` is the wait for each answer). rovctl keeps the
    /// setpoint, and declares the operator lost 5 s after the last heartbeat.
    #[arg(long, value_name = "S", default_value_t = 120.0)]
    wait_timeout: f64,
    /// What Ctrl-C does while waiting.
    #[arg(long, value_enum, default_value_t = OnInterrupt::Hold)]
    on_interrupt: OnInterrupt,
}

impl WaitArgs {
    /// The first bad flag, named with its allowed range.
    fn check(&self) -> Result<(), String> {
        for (flag, v, lo, hi, unit) in [
            ("--tolerance-m", self.tolerance_m, 0.01, 100.0, "m"),
            ("--tolerance-deg", self.tolerance_deg, 0.1, 180.0, "deg"),
            ("--wait-timeout", self.wait_timeout, 1.0, 86_400.0, "s"),
        ] {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return Err(format!(
                    "{flag}: {v} is outside the allowed range [{lo}, {hi}] {unit}"
                ));
            }
        }
        Ok(())
    }
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Controller {
    Pid,
    Mpc,
}

#[derive(clap::Args)]
pub struct ControllerArgs {
    /// The controller to fly with.
    #[arg(value_enum)]
    controller: Controller,
    #[command(flatten)]
    connect: ConnectArgs,
}

/// What to ask.
enum Request {
    Goto {
        frame: GotoFrame,
        xyz_m: [f64; 3],
        yaw_rad: f64,
    },
    Hold,
    Release,
    Controller(ControllerKind),
}

pub fn goto(args: GotoArgs) -> ExitCode {
    for (name, v) in [
        ("X", args.x),
        ("Y", args.y),
        ("Z", args.z),
        ("YAW_DEG", args.yaw_deg),
    ] {
        if !v.is_finite() {
            return super::bad_input(format!("{name}: {v} is not a finite number"));
        }
    }
    if !(-360.0..=360.0).contains(&args.yaw_deg) {
        return super::bad_input(format!(
            "YAW_DEG: {} is outside the allowed range [-360, 360] degrees",
            args.yaw_deg
        ));
    }
    let frame = match args.frame {
        Frame::Local => GotoFrame::LocalNed,
        Frame::Offset => GotoFrame::LocalOffsetNed,
        Frame::Body => GotoFrame::BodyOffsetNed,
    };
    ask(
        &args.connect,
        Request::Goto {
            frame,
            xyz_m: [args.x, args.y, args.z],
            yaw_rad: args.yaw_deg.to_radians(),
        },
        args.wait.wait.then_some(args.wait),
    )
}

pub fn hold(args: HoldArgs) -> ExitCode {
    ask(
        &args.connect,
        Request::Hold,
        args.wait.wait.then_some(args.wait),
    )
}

pub fn release(args: ConnectArgs) -> ExitCode {
    ask(&args, Request::Release, None)
}

pub fn controller(args: ControllerArgs) -> ExitCode {
    let kind = match args.controller {
        Controller::Pid => ControllerKind::Pid,
        Controller::Mpc => ControllerKind::Mpc,
    };
    ask(&args.connect, Request::Controller(kind), None)
}

fn ask(c: &ConnectArgs, request: Request, wait: Option<WaitArgs>) -> ExitCode {
    if let Some(Err(e)) = wait.map(|w| w.check()) {
        return super::bad_input(e);
    }
    if !(c.timeout.is_finite() && (0.05..=60.0).contains(&c.timeout)) {
        return super::bad_input(format!(
            "--timeout: {} is outside the allowed range [0.05, 60] s",
            c.timeout
        ));
    }
    let address = match LinkAddress::parse(&c.connect) {
        Ok(a) => a,
        Err(e) => return super::bad_input(format!("--connect: {e}")),
    };
    let key = match &c.key {
        Some(p) => match SigningKey::from_file(p) {
            Ok(k) => Some(k),
            Err(e) => return super::bad_input(format!("--key: {e}")),
        },
        None => None,
    };
    let options = ConnectOptions {
        signing: key.map(|key| SigningSetup {
            key,
            link_id: 0,
            sign_outgoing: true,
        }),
        ..ConnectOptions::default()
    };
    let settings = ClientSettings {
        me: Ident::new(c.my_system_id, ClientSettings::default().me.component_id),
        daemon: Ident::new(c.system_id, COMPONENT_ID),
        reply_timeout: Duration::from_secs_f64(c.timeout),
        ..ClientSettings::default()
    };
    let rt = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => return super::failure(format!("cannot start the runtime: {e}")),
    };
    let settings_me = settings.me;
    let result = rt.block_on(async move {
        let link = Link::open(&address, &options).await?;
        let client = OperatorClient::new(&link, settings);
        let ack: Ack = match request {
            Request::Goto {
                frame,
                xyz_m,
                yaw_rad,
            } => {
                client
                    .send_goto(
                        frame,
                        Some(xyz_m[0]),
                        Some(xyz_m[1]),
                        Some(xyz_m[2]),
                        Some(yaw_rad),
                    )
                    .await?
            }
            Request::Hold => client.hold().await?,
            Request::Release => client.release().await?,
            Request::Controller(kind) => client.select_controller(kind).await?,
        };
        print_ack(&ack);
        match wait {
            Some(w) => Ok(wait_for_target(&link, &client, settings_me, w).await?),
            None => Ok::<WaitEnd, anyhow::Error>(WaitEnd::Reached),
        }
    });
    match result {
        Ok(WaitEnd::Reached) => ExitCode::SUCCESS,
        Ok(WaitEnd::NotReached) => ExitCode::from(1),
        Ok(WaitEnd::Interrupted) => ExitCode::from(130),
        Err(e) => super::failure(e),
    }
}

fn print_ack(ack: &Ack) {
    match (&ack.text, &ack.target) {
        (Some(text), _) => println!("{text}"),
        (None, Some(t)) => println!(
            "rovctl: target N{:.2} E{:.2} D{:.2} Y{:.0}",
            t.north_m,
            t.east_m,
            t.down_m,
            t.yaw_rad.to_degrees()
        ),
        (None, None) => println!("accepted"),
    }
}

/// How a `--wait` ended.
enum WaitEnd {
    Reached,
    /// Timed out, or rovctl stopped driving (fault, pilot, released).
    NotReached,
    Interrupted,
}

/// What rovctl last said about the target.
#[derive(Default)]
struct Progress {
    dist_m: Option<f64>,
    heading_err_deg: Option<f64>,
    state: Option<u32>,
}

impl Progress {
    fn line(&self) -> String {
        let num = |v: Option<f64>, unit: &str| v.map_or("?".into(), |v| format!("{v:.2} {unit}"));
        format!(
            "distance {} | heading error {} | rovctl {}",
            num(self.dist_m, "m"),
            num(self.heading_err_deg, "deg"),
            self.state.map_or("?", daemon_state_name)
        )
    }

    fn reached(&self, w: &WaitArgs) -> bool {
        matches!((self.dist_m, self.heading_err_deg), (Some(d), Some(h))
            if d <= w.tolerance_m && h.abs() <= w.tolerance_deg)
    }

    fn observe(&mut self, f: &rovctl::link::Frame, daemon: Ident) {
        if f.source() != daemon {
            return;
        }
        match &f.msg {
            MavMessage::NAMED_VALUE_FLOAT(d) => {
                let value = Some(f64::from(d.value));
                match d.name.to_str().unwrap_or("") {
                    status::VALUE_DIST_M => self.dist_m = value,
                    status::VALUE_HEADING_ERR_DEG => self.heading_err_deg = value,
                    _ => {}
                }
            }
            MavMessage::HEARTBEAT(d) if d.mavtype == MavType::MAV_TYPE_ONBOARD_CONTROLLER => {
                self.state = Some(d.custom_mode);
            }
            _ => {}
        }
    }
}

/// Heartbeat, progress, until reached, not driving any more, timed out or interrupted.
async fn wait_for_target(
    link: &Link,
    client: &OperatorClient<'_>,
    me: Ident,
    w: WaitArgs,
) -> Result<WaitEnd, anyhow::Error> {
    let daemon = client.daemon();
    let mut sub = link.subscribe();
    let mut progress = Progress::default();
    let deadline = tokio::time::Instant::now() + Duration::from_secs_f64(w.wait_timeout);
    let mut beat = tokio::time::interval(Duration::from_secs(1));
    let started = tokio::time::Instant::now();
    let ctrl_c = tokio::signal::ctrl_c();
    tokio::pin!(ctrl_c);
    loop {
        tokio::select! {
            _ = &mut ctrl_c => {
                println!("interrupted: sending {:?}", w.on_interrupt);
                let ack = match w.on_interrupt {
                    OnInterrupt::Hold => client.hold().await?,
                    OnInterrupt::Release => client.release().await?,
                };
                print_ack(&ack);
                return Ok(WaitEnd::Interrupted);
            }
            _ = beat.tick() => {
                if let Err(e) = link.send(me, &gcs_heartbeat()).await {
                    eprintln!("heartbeat: {e}");
                }
                println!("{}", progress.line());
                // A heartbeat sent before the request took effect may still say idle: judge the
                // state only after rovctl's next heartbeats.
                let settled = started.elapsed() >= Duration::from_secs(2);
                if settled && (progress.state == Some(DaemonState::Fault as u32)
                    || progress.state == Some(DaemonState::HandedOver as u32)
                    || progress.state == Some(DaemonState::Idle as u32))
                {
                    println!("rovctl is not driving towards the target any more");
                    return Ok(WaitEnd::NotReached);
                }
                if tokio::time::Instant::now() >= deadline {
                    println!(
                        "not reached within {:.0} s; rovctl keeps the setpoint and declares the \
                         operator lost 5 s after this tool's last heartbeat",
                        w.wait_timeout
                    );
                    return Ok(WaitEnd::NotReached);
                }
            }
            frame = sub.next(Duration::from_secs(1)) => {
                if let Some(f) = frame? {
                    progress.observe(&f, daemon);
                    if progress.reached(&w) {
                        println!("{}", progress.line());
                        println!("reached (within {} m and {} deg)", w.tolerance_m, w.tolerance_deg);
                        return Ok(WaitEnd::Reached);
                    }
                }
            }
        }
    }
}

/// The heartbeat of a ground station: rovctl's operator-lost timer restarts on it.
fn gcs_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(dialect::HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: dialect::MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: dialect::MavModeFlag::empty(),
        system_status: dialect::MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}
