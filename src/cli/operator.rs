//! Operator tools: `rovctl goto`, `rovctl hold`, `rovctl release`, `rovctl controller`.
//!
//! They speak the same messages a ground station does (SET_POSITION_TARGET_LOCAL_NED, COMMAND_LONG;
//! see the README's command table) to rovctl's component 191, wait for the answer and print it. A
//! refusal (outside the envelope, not signed, not possible now) is printed with the limit rovctl named
//! and ends with exit code 1; bad arguments end with exit code 2 before anything is sent.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use rovctl::link::client::{Ack, ClientSettings, OperatorClient};
use rovctl::link::operator::{ControllerKind, GotoFrame};
use rovctl::link::signing::SigningSetup;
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
    connect: ConnectArgs,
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
    )
}

pub fn hold(args: ConnectArgs) -> ExitCode {
    ask(&args, Request::Hold)
}

pub fn release(args: ConnectArgs) -> ExitCode {
    ask(&args, Request::Release)
}

pub fn controller(args: ControllerArgs) -> ExitCode {
    let kind = match args.controller {
        Controller::Pid => ControllerKind::Pid,
        Controller::Mpc => ControllerKind::Mpc,
    };
    ask(&args.connect, Request::Controller(kind))
}

fn ask(c: &ConnectArgs, request: Request) -> ExitCode {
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
        Ok::<Ack, anyhow::Error>(ack)
    });
    match result {
        Ok(ack) => {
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
            ExitCode::SUCCESS
        }
        Err(e) => super::failure(e),
    }
}
