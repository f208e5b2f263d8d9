//! `rovctl identify`: fit the vehicle model to recordings (`--from`), or fly the excitation plan that
//! makes them (`--excite`: through a running daemon with `--connect`, or in process against the built-in
//! plant with `--in-process --record FILE`).

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use rovctl::config::{self, ConfigError};
use rovctl::daemon::core::param::CONTROLLER as ROV_CONTROLLER;
use rovctl::identify::excite::{run_in_process, InProcess, Plan, RecordNoise};
use rovctl::identify::{self, recording, report, Dof, FitInputs, Payload};
use rovctl::link::client::{daemon_state_name, ClientSettings, OperatorClient};
use rovctl::link::dialect::MavType;
use rovctl::link::operator::{ControllerKind, Goto, GotoFrame, Rates, TargetNed};
use rovctl::link::signing::SigningSetup;
use rovctl::link::status::DaemonState;
use rovctl::link::{
    ConnectOptions, Ident, Link, LinkAddress, MavMessage, SigningKey, COMPONENT_ID,
};
use rovctl::model::{Vehicle, VehicleParams};

#[derive(clap::Args)]
pub struct Args {
    /// Recordings of the vehicle as it is: rovctl's `rovctl.csv` or a `.tlog` (several allowed).
    #[arg(long, value_name = "FILE", num_args = 1..)]
    from: Vec<PathBuf>,
    /// Recordings of the same excitation with the payload on (the absolute reference for the
    /// effectiveness); needs --payload-kg and --payload-wet-weight-n.
    #[arg(long, value_name = "FILE", num_args = 1..)]
    from_payload: Vec<PathBuf>,
    /// Payload mass (kg): a dense weight fixed at the CO for the --from-payload runs.
    #[arg(long, value_name = "KG")]
    payload_kg: Option<f64>,
    /// Payload weight in water (N): its weight minus its buoyancy (lead: 0.912 × m g).
    #[arg(long, value_name = "N")]
    payload_wet_weight_n: Option<f64>,
    /// Rigid-body mass (kg, weighed in air) to split the fitted M into m + added mass (default: the prior's).
    #[arg(long, value_name = "KG")]
    mass_kg: Option<f64>,
    /// Prior vehicle file (or builtin:NAME): what the excitation was flown with; kept where not identifiable.
    #[arg(long, value_name = "FILE")]
    vehicle: Option<String>,
    /// Thruster file (prior effectiveness, geometry, T200 tables; default: the embedded one).
    #[arg(long, value_name = "FILE")]
    thrusters: Option<PathBuf>,
    /// identify.toml (default: the embedded one).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// DOFs to fit or excite, comma separated (default: identify.toml's `excite.dofs`; the others keep
    /// the prior).
    #[arg(long, value_name = "LIST", value_delimiter = ',')]
    dof: Vec<String>,
    /// Identified vehicle file to write.
    #[arg(long, value_name = "FILE", default_value = "identified.toml")]
    out: PathBuf,
    /// Thruster file with the identified effectiveness (default: beside --out, `<stem>-thrusters.toml`).
    #[arg(long, value_name = "FILE")]
    out_thrusters: Option<PathBuf>,
    /// mpc.toml the identified MPC file is made from (default: the embedded one).
    #[arg(long, value_name = "FILE")]
    mpc: Option<PathBuf>,
    /// MPC file for the identified vehicle: --mpc with the damping flown as measured (default: beside
    /// --out, `<stem>-mpc.toml`).
    #[arg(long, value_name = "FILE")]
    out_mpc: Option<PathBuf>,
    /// Directory for report.md and the hold-out plots.
    #[arg(long, value_name = "DIR")]
    report: Option<PathBuf>,
    /// Fly the excitation plan instead of fitting.
    #[arg(long)]
    excite: bool,
    /// With --excite: rovctl's operator endpoint, e.g. udpout:127.0.0.1:14600.
    #[arg(long, value_name = "ADDR")]
    connect: Option<String>,
    /// With --excite: run in process against the built-in plant instead of a daemon.
    #[arg(long)]
    in_process: bool,
    /// With --in-process: where to write the recording (rovctl CSV).
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
    /// With --in-process: the plant's vehicle file (default: --vehicle's).
    #[arg(long, value_name = "FILE")]
    plant_vehicle: Option<String>,
    /// With --in-process: the plant's thruster file (its effectiveness is the truth).
    #[arg(long, value_name = "FILE")]
    plant_thrusters: Option<PathBuf>,
    /// With --in-process: noise seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// With --connect: MAVLink 2 signing key file.
    #[arg(long, value_name = "FILE")]
    key: Option<PathBuf>,
}

pub fn run(a: Args) -> ExitCode {
    let result = if a.excite { excite(&a) } else { fit(&a) };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::BadInput(e)) => super::bad_input(e),
        Err(Failure::Runtime(e)) => super::failure(e),
    }
}

enum Failure {
    BadInput(String),
    Runtime(anyhow::Error),
}

impl From<ConfigError> for Failure {
    fn from(e: ConfigError) -> Self {
        Failure::BadInput(e.to_string())
    }
}

fn bad(e: impl std::fmt::Display) -> Failure {
    Failure::BadInput(e.to_string())
}

/// A vehicle from a file, `builtin:NAME`, or the embedded default.
fn vehicle(arg: Option<&str>) -> Result<VehicleParams, ConfigError> {
    match arg {
        None => config::vehicle::load(None),
        Some(s) => match s.strip_prefix("builtin:") {
            Some(name) => config::vehicle::load_builtin(name),
            None => config::vehicle::load(Some(Path::new(s))),
        },
    }
}

fn dofs(list: &[String], default: &[Dof]) -> Result<Vec<Dof>, Failure> {
    if list.is_empty() {
        return Ok(default.to_vec());
    }
    list.iter()
        .map(|s| {
            Dof::parse(s).ok_or_else(|| {
                bad(format!(
                    "--dof: `{s}` is not a DOF; allowed: {}",
                    Dof::NAMES.join(", ")
                ))
            })
        })
        .collect()
}

fn positive(name: &str, v: Option<f64>, max: f64, unit: &str) -> Result<Option<f64>, Failure> {
    match v {
        Some(x) if !(x.is_finite() && x > 0.0 && x <= max) => Err(bad(format!(
            "{name}: {x} is outside the allowed range (0, {max}] {unit}"
        ))),
        _ => Ok(v),
    }
}

fn fit(a: &Args) -> Result<(), Failure> {
    if a.from.is_empty() {
        return Err(bad(
            "--from: give at least one recording (or --excite to make one)",
        ));
    }
    let cfg = config::identify::load(a.config.as_deref())?;
    let prior = vehicle(a.vehicle.as_deref())?;
    let thrusters_doc =
        config::Document::load(a.thrusters.as_deref(), config::actuation::DEFAULT_FILE)?;
    let actuation = config::actuation::resolve(&thrusters_doc)?;
    let payload = match (
        positive("--payload-kg", a.payload_kg, 1000.0, "kg")?,
        positive("--payload-wet-weight-n", a.payload_wet_weight_n, 1.0e4, "N")?,
    ) {
        (Some(mass_kg), Some(wet_weight_n)) => Some(Payload {
            mass_kg,
            wet_weight_n,
        }),
        (None, None) => None,
        _ => return Err(bad("--payload-kg and --payload-wet-weight-n go together")),
    };
    let read = |paths: &[PathBuf]| -> Result<Vec<recording::Recording>, Failure> {
        paths
            .iter()
            .map(|p| recording::read(p).map_err(bad))
            .collect()
    };
    let bare = read(&a.from)?;
    let loaded = read(&a.from_payload)?;
    let inputs = FitInputs {
        bare: &bare,
        loaded: &loaded,
        payload,
        prior: &prior,
        geometry: &actuation.geometry,
        curves: &actuation.curves,
        mass_kg: positive("--mass-kg", a.mass_kg, 1000.0, "kg")?,
        settings: &cfg.fit,
        velocity_amplitude: cfg.excite.velocity,
        dofs: dofs(&a.dof, &cfg.excite.dofs)?,
    };
    let id = identify::identify(&inputs).map_err(bad)?;
    let out_thrusters = a
        .out_thrusters
        .clone()
        .unwrap_or_else(|| sibling_path(&a.out, "thrusters"));
    let out_mpc = a
        .out_mpc
        .clone()
        .unwrap_or_else(|| sibling_path(&a.out, "mpc"));
    let mpc_doc = config::Document::load(a.mpc.as_deref(), "mpc.toml")?;
    let files = [
        (a.out.clone(), report::vehicle_toml(&id.vehicle)),
        (
            out_thrusters.clone(),
            report::thrusters_toml(&thrusters_doc, &id.geometry).map_err(bad)?,
        ),
        (out_mpc.clone(), report::mpc_toml(&mpc_doc).map_err(bad)?),
    ];
    // Each text must load as the daemon will load it from its path, before any file is written: a
    // fit that cannot be flown leaves the files already there as they were.
    let doc = |i: usize| config::Document {
        origin: config::Origin::File(files[i].0.clone()),
        text: files[i].1.clone(),
    };
    config::vehicle::from_document(&doc(0))?;
    config::actuation::resolve(&doc(1))?.build()?;
    config::mpc::from_document(&doc(2))?;
    for (path, text) in &files {
        std::fs::write(path, text)
            .map_err(|e| Failure::Runtime(anyhow::anyhow!("{}: {e}", path.display())))?;
    }
    print!("{}", report::markdown(&id));
    println!(
        "\nwrote {}, {} and {} (fly them with rovctl.toml [vehicle] params, thrusters, mpc)",
        a.out.display(),
        out_thrusters.display(),
        out_mpc.display()
    );
    pid_check(&id.vehicle);
    if let Some(dir) = &a.report {
        let files = report::write_report(dir, &id).map_err(Failure::Runtime)?;
        for f in files {
            println!("wrote {}", f.display());
        }
    }
    Ok(())
}

/// Whether the shipped PID placement takes the identified vehicle: the daemon computes its gains at
/// start and refuses a vehicle it cannot place (gains that are not finite).
fn pid_check(vehicle: &VehicleParams) {
    let placed = Vehicle::new(vehicle.clone())
        .map_err(|e| e.to_string())
        .and_then(|v| {
            let control = config::control::load(None).map_err(|e| e.to_string())?;
            control
                .pid
                .settings(rovctl::control::pid::PresetName::PolePlacement, &v)
                .map(|_| ())
                .map_err(|e| e.to_string())
        });
    if let Err(why) = placed {
        println!(
            "warning: the shipped PID placement (config/control.toml) refuses this vehicle: {why}. \
             `rovctl run` would refuse to start with it."
        );
    }
}

/// `identified.toml` → `identified-{what}.toml` beside it.
fn sibling_path(out: &Path, what: &str) -> PathBuf {
    let stem = out
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("identified");
    out.with_file_name(format!("{stem}-{what}.toml"))
}

fn excite(a: &Args) -> Result<(), Failure> {
    let mut cfg = config::identify::load(a.config.as_deref())?;
    cfg.excite.dofs = dofs(&a.dof, &cfg.excite.dofs)?;
    let plan = Plan::new(cfg.excite.clone());
    match (&a.connect, a.in_process) {
        (Some(addr), false) => excite_live(addr, a.key.as_deref(), &plan),
        (None, true) => excite_in_process(a, &plan),
        _ => Err(bad(
            "--excite: give either --connect ADDR (a running daemon) or --in-process",
        )),
    }
}

fn excite_in_process(a: &Args, plan: &Plan) -> Result<(), Failure> {
    let record = a
        .record
        .as_ref()
        .ok_or_else(|| bad("--in-process: --record FILE is required"))?;
    let controller_params = vehicle(a.vehicle.as_deref())?;
    let plant_params = match a.plant_vehicle.as_deref() {
        Some(p) => vehicle(Some(p))?,
        None => controller_params.clone(),
    };
    let controller_vehicle = Vehicle::new(controller_params).map_err(bad)?;
    let actuation_cfg = config::actuation::load(a.thrusters.as_deref())?;
    let actuation = actuation_cfg.build()?;
    let plant_act = config::actuation::load(a.plant_thrusters.as_deref())?;
    let sim = config::sim::load(None)?;
    let control = config::control::load(None)?;
    let daemon = config::daemon::load(None, &config::daemon::Overrides::default())?;
    let pid = control
        .pid
        .settings(
            rovctl::control::pid::PresetName::PolePlacement,
            &controller_vehicle,
        )
        .map_err(bad)?;
    let n = &sim.noise;
    let rec = run_in_process(&InProcess {
        plan,
        plant: rovctl::sim::plant::PlantModel {
            vehicle: Vehicle::new(plant_params).map_err(bad)?,
            geometry: plant_act.geometry,
            curves: plant_act.curves,
        },
        sim: &sim,
        controller_vehicle: &controller_vehicle,
        actuation: &actuation,
        pid,
        control_rate_hz: daemon.rate_hz,
        start_depth_m: 3.0,
        noise: RecordNoise {
            velocity_m_s: n.velocity_m_s,
            rate_rad_s: n.rate_rad_s,
            angle_rad: n.attitude_rad,
            voltage_v: n.voltage_v,
        },
        seed: a.seed,
    })
    .map_err(Failure::Runtime)?;
    std::fs::write(record, recording::to_csv(&rec))
        .map_err(|e| Failure::Runtime(anyhow::anyhow!("{}: {e}", record.display())))?;
    println!(
        "flew {} ({:.0} s) in process; wrote {}",
        plan.settings
            .dofs
            .iter()
            .map(|d| d.name())
            .collect::<Vec<_>>()
            .join(", "),
        plan.duration_s(),
        record.display()
    );
    Ok(())
}

// ------------------------------------------------------------------------------------------------------
// Live excitation through a daemon

/// Why a live run ended early.
enum Stop {
    Interrupted,
    Daemon(String),
}

fn excite_live(addr: &str, key: Option<&Path>, plan: &Plan) -> Result<(), Failure> {
    if let Some(d) = plan
        .settings
        .dofs
        .iter()
        .find(|d| matches!(d, Dof::Roll | Dof::Pitch))
    {
        return Err(bad(format!(
            "--dof: {} cannot be excited through the daemon (its setpoints hold roll and pitch level); \
             allowed: surge, sway, heave, yaw",
            d.name()
        )));
    }
    let address = LinkAddress::parse(addr).map_err(|e| bad(format!("--connect: {e}")))?;
    let key = match key {
        Some(p) => Some(SigningKey::from_file(p).map_err(|e| bad(format!("--key: {e}")))?),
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
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| Failure::Runtime(e.into()))?;
    rt.block_on(async move {
        let link = Link::open(&address, &options).await?;
        let settings = ClientSettings::default();
        let me = settings.me;
        let client = OperatorClient::new(&link, settings);
        // A ground station announces itself first: the daemon's operator endpoint answers the peer it
        // last heard, and a new one has said nothing yet.
        link.send(me, &rovctl::demo::gcs::heartbeat()).await?;
        client.wait_for_daemon(Duration::from_secs(5)).await?;
        // The daemon's PID flies the plan without its disturbance observer (a fit on a loop that
        // feeds the sensors' noise into the thrust is biased); the controller selected before comes
        // back afterwards, whatever the outcome (a release ends the run on the daemon's side too).
        let previous = match client.read_param(ROV_CONTROLLER).await? {
            v if v >= 0.5 => ControllerKind::Mpc,
            _ => ControllerKind::Pid,
        };
        client.select_for_identification().await?;
        let flown = fly_plan(&link, &client, me, plan).await;
        if let Err(e) = client.select_controller(previous).await {
            eprintln!(
                "excite: could not select the {} again: {e}",
                previous.name()
            );
        }
        flown
    })
    .map_err(Failure::Runtime)
}

/// Hold, fly the plan from the hold pose, and end holding (or released, when the daemon left
/// `engaged`).
async fn fly_plan(
    link: &Link,
    client: &OperatorClient<'_>,
    me: Ident,
    plan: &Plan,
) -> anyhow::Result<()> {
    let ack = client.hold().await?;
    let start = match ack.target {
        Some(t) => t,
        None => wait_target(link).await?,
    };
    let start_eta = nalgebra::Vector6::new(
        start.north_m,
        start.east_m,
        start.down_m,
        0.0,
        0.0,
        start.yaw_rad,
    );
    let outcome = fly(link, client, me, plan, &start_eta).await;
    eprintln!();
    match outcome {
        Ok(None) => {
            client.hold().await?;
            println!(
                "excitation done ({:.0} s); holding. The daemon's telemetry dir has the recording.",
                plan.duration_s()
            );
            Ok(())
        }
        Ok(Some(Stop::Interrupted)) => {
            client.hold().await?;
            anyhow::bail!("interrupted: holding the present pose")
        }
        Ok(Some(Stop::Daemon(state))) => {
            let _ = client.release().await;
            anyhow::bail!(
                "the daemon left `engaged` ({state}): released to neutral, excitation aborted"
            )
        }
        Err(e) => {
            let _ = client.hold().await;
            Err(e)
        }
    }
}

/// The daemon's present target (its hold pose) from POSITION_TARGET_LOCAL_NED.
async fn wait_target(link: &Link) -> anyhow::Result<TargetNed> {
    let mut sub = link.subscribe();
    let found = sub
        .wait_for(
            tokio::time::Instant::now() + Duration::from_secs(3),
            |f| match &f.msg {
                MavMessage::POSITION_TARGET_LOCAL_NED(d)
                    if f.source().component_id == COMPONENT_ID =>
                {
                    Some(TargetNed {
                        north_m: f64::from(d.x),
                        east_m: f64::from(d.y),
                        down_m: f64::from(d.z),
                        yaw_rad: f64::from(d.yaw),
                    })
                }
                _ => None,
            },
        )
        .await?;
    found.ok_or_else(|| {
        anyhow::anyhow!(
            "no POSITION_TARGET_LOCAL_NED from rovctl after hold: cannot find the start pose"
        )
    })
}

/// Sends the plan's setpoints at `setpoint_hz` with a GCS heartbeat every second; stops at once on
/// Ctrl-C or when the daemon's heartbeat says it is no longer engaged.
async fn fly(
    link: &Link,
    client: &OperatorClient<'_>,
    me: Ident,
    plan: &Plan,
    start: &nalgebra::Vector6<f64>,
) -> anyhow::Result<Option<Stop>> {
    let mut sub = link.subscribe();
    let period = Duration::from_secs_f64(1.0 / plan.settings.setpoint_hz);
    let mut tick = tokio::time::interval(period);
    let mut beat = tokio::time::interval(Duration::from_secs(1));
    let started = Instant::now();
    let ctrl_c = tokio::signal::ctrl_c();
    tokio::pin!(ctrl_c);
    let mut state = "engaged".to_owned();
    // On a terminal the progress line redraws in place; into a log, one line every 5 s.
    let tty = std::io::stderr().is_terminal();
    let mut last_line_s = u64::MAX;
    loop {
        tokio::select! {
            _ = &mut ctrl_c => return Ok(Some(Stop::Interrupted)),
            _ = beat.tick() => { link.send(me, &rovctl::demo::gcs::heartbeat()).await?; }
            frame = sub.next(Duration::from_millis(200)) => {
                if let Some(f) = frame? {
                    if let MavMessage::HEARTBEAT(d) = &f.msg {
                        if f.source() == client_daemon() && d.mavtype == MavType::MAV_TYPE_ONBOARD_CONTROLLER {
                            state = daemon_state_name(d.custom_mode).to_owned();
                            if d.custom_mode != DaemonState::Engaged as u32 {
                                return Ok(Some(Stop::Daemon(state)));
                            }
                        }
                    }
                }
            }
            _ = tick.tick() => {
                let t = started.elapsed().as_secs_f64();
                if t >= plan.duration_s() {
                    return Ok(None);
                }
                // A streamed setpoint (pose and velocity): the daemon follows it between messages
                // instead of planning a stop-and-go move to each.
                let r = plan.reference(t, start);
                let v_ned = r.velocity_ned();
                let rates = Rates {
                    north_m_s: v_ned.x,
                    east_m_s: v_ned.y,
                    down_m_s: v_ned.z,
                    yaw_rate_rad_s: r.nu[5],
                };
                client.send_setpoint(&Goto {
                    frame: GotoFrame::LocalNed,
                    x_m: Some(r.eta[0]),
                    y_m: Some(r.eta[1]),
                    z_m: Some(r.eta[2]),
                    yaw_rad: Some(r.eta[5]),
                    rates: Some(rates),
                }).await?;
                let second = t.floor() as u64;
                if tty || (second % 5 == 0 && second != last_line_s) {
                    last_line_s = second;
                    if let Some((dof, tau)) = plan.segment(t) {
                        let line = format!(
                            "excite: {} {:>4.0}/{:.0} s | total {:>4.0}/{:.0} s | daemon {state}",
                            dof.name(), tau, plan.settings.chirp_s + plan.settings.settle_s, t, plan.duration_s()
                        );
                        if tty { eprint!("\r{line}   "); } else { eprintln!("{line}"); }
                    }
                }
            }
        }
    }
}

fn client_daemon() -> Ident {
    ClientSettings::default().daemon
}
