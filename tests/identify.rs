//! `rovctl identify`: recovery of the built-in plant's parameters from an excitation run (Wu 2018, and a
//! variant with ×2 thrust effectiveness and +3 kg), refusals, round trips, and the controllers flying
//! the identified file.

mod common;

use std::sync::OnceLock;

use rovctl::config::{self, Document, Origin};
use rovctl::identify::excite::{run_in_process, InProcess, Plan, RecordNoise};
use rovctl::identify::recording::{self, Recording};
use rovctl::identify::{self, report, Dof, FitInputs, Identified, IdentifyError, Payload, Status};
use rovctl::model::{Vehicle, VehicleParams};
use rovctl::sim::plant::PlantModel;

const G: f64 = 9.80665;
/// The DOFs the daemon can excite (its setpoints hold roll and pitch level).
const LIVE: [Dof; 4] = [Dof::Surge, Dof::Sway, Dof::Heave, Dof::Yaw];
/// The calibration payload: 3 kg of lead (density 11 340 kg/m³) in fresh water.
const PAYLOAD_KG: f64 = 3.0;
const LEAD_KG_M3: f64 = 11_340.0;

fn payload() -> Payload {
    Payload {
        mass_kg: PAYLOAD_KG,
        wet_weight_n: PAYLOAD_KG * G * (1.0 - 1000.0 / LEAD_KG_M3),
    }
}

fn wu_text() -> String {
    config::builtin::get("bluerov2-heavy-wu2018.toml")
        .unwrap()
        .to_owned()
}

fn parse_vehicle(text: &str) -> VehicleParams {
    config::vehicle::from_document(&Document {
        origin: Origin::Builtin("test vehicle"),
        text: text.to_owned(),
    })
    .unwrap()
}

/// Wu 2018 with `extra_kg` more mass (weight m g more; buoyancy `extra_b_n` more).
fn heavier(base: &str, extra_kg: f64, extra_b_n: f64) -> String {
    let p = parse_vehicle(base);
    base.replace(
        &format!("mass_kg = {}", p.mass_kg),
        &format!("mass_kg = {}", p.mass_kg + extra_kg),
    )
    .replace(
        &format!("weight_n = {}", p.weight_n),
        &format!("weight_n = {}", p.weight_n + extra_kg * G),
    )
    .replace(
        &format!("buoyancy_n = {}", p.buoyancy_n),
        &format!("buoyancy_n = {}", p.buoyancy_n + extra_b_n),
    )
}

/// The ×2 variant's vehicle: +3 kg (a sonar and a gripper) with 2.5 kg worth of foam: 4.9 N heavier.
fn variant_text() -> String {
    heavier(&wu_text(), 3.0, 0.5 * G * 3.0 + 0.0 * G)
}

/// With the payload on: its mass and weight, its (small) displacement as buoyancy.
fn with_payload(base: &str) -> String {
    heavier(base, PAYLOAD_KG, PAYLOAD_KG / LEAD_KG_M3 * 1000.0 * G)
}

/// The shipped thrusters with every thruster at `eta`.
fn thrusters_text(eta: f64) -> String {
    let text = config::builtin::get("thrusters.toml").unwrap();
    let mut out = String::new();
    for line in text.lines() {
        out.push_str(&line.replace("file = \"t200/", "file = \"builtin:t200/"));
        out.push('\n');
        if line.starts_with("channel = ") {
            out.push_str(&format!("effectiveness = {eta}\n"));
        }
    }
    out
}

fn actuation_of(text: &str) -> config::actuation::ActuationConfig {
    config::actuation::resolve(&Document {
        origin: Origin::Builtin("test thrusters"),
        text: text.to_owned(),
    })
    .unwrap()
}

/// Flies `dofs` in process: the plant is `plant_text` with thrusters at `eta`; the daemon side flies
/// the default vehicle (set A) with the shipped thrusters.
fn fly(plant_text: &str, eta: f64, dofs: &[Dof], seed: u64) -> Recording {
    let mut cfg = config::identify::load(None).unwrap();
    cfg.excite.dofs = dofs.to_vec();
    let plan = Plan::new(cfg.excite);
    let controller = config::vehicle::load_vehicle(None).unwrap();
    let plant_act = actuation_of(&thrusters_text(eta));
    let sim = config::sim::load(None).unwrap();
    let control = config::control::load(None).unwrap();
    let pid = control
        .pid
        .settings(rovctl::control::pid::PresetName::PolePlacement, &controller)
        .unwrap();
    let n = &sim.noise;
    run_in_process(&InProcess {
        plan: &plan,
        plant: PlantModel {
            vehicle: Vehicle::new(parse_vehicle(plant_text)).unwrap(),
            geometry: plant_act.geometry,
            curves: plant_act.curves,
        },
        sim: &sim,
        controller_vehicle: &controller,
        actuation: &common::shipped_chain(),
        pid,
        control_rate_hz: 20.0,
        start_depth_m: 3.0,
        noise: RecordNoise {
            velocity_m_s: n.velocity_m_s,
            rate_rad_s: n.rate_rad_s,
            angle_rad: n.attitude_rad,
            voltage_v: n.voltage_v,
        },
        seed,
    })
    .unwrap()
}

struct Case {
    truth: VehicleParams,
    eta: f64,
    bare: Recording,
    loaded: Recording,
}

fn wu_case() -> &'static Case {
    static CASE: OnceLock<Case> = OnceLock::new();
    CASE.get_or_init(|| Case {
        truth: parse_vehicle(&wu_text()),
        eta: 1.0,
        bare: fly(&wu_text(), 1.0, &LIVE, 11),
        loaded: fly(
            &with_payload(&wu_text()),
            1.0,
            &[Dof::Surge, Dof::Sway, Dof::Heave],
            12,
        ),
    })
}

fn variant_case() -> &'static Case {
    static CASE: OnceLock<Case> = OnceLock::new();
    CASE.get_or_init(|| Case {
        truth: parse_vehicle(&variant_text()),
        eta: 2.0,
        bare: fly(&variant_text(), 2.0, &LIVE, 21),
        loaded: fly(
            &with_payload(&variant_text()),
            2.0,
            &[Dof::Surge, Dof::Sway, Dof::Heave],
            22,
        ),
    })
}

fn fit(
    bare: &[Recording],
    loaded: &[Recording],
    mass_kg: Option<f64>,
    dofs: &[Dof],
) -> Result<Identified, IdentifyError> {
    let cfg = config::identify::load(None).unwrap();
    let prior = config::vehicle::load(None).unwrap();
    let act = common::shipped_actuation();
    identify::identify(&FitInputs {
        bare,
        loaded,
        payload: (!loaded.is_empty()).then(payload),
        prior: &prior,
        geometry: &act.geometry,
        curves: &act.curves,
        mass_kg,
        settings: &cfg.fit,
        velocity_amplitude: cfg.excite.velocity,
        dofs: dofs.to_vec(),
    })
}

/// M's diagonal, (W − B) of a vehicle.
fn mass_diag(v: &VehicleParams) -> [f64; 6] {
    let m = rovctl::model::m_rb(v.mass_kg, &v.inertia_kg_m2, &v.r_g_m) + v.added_mass;
    std::array::from_fn(|i| m[(i, i)])
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

/// Prints truth / estimate / interval per DOF; returns every miss of the issue's tolerances (mass and
/// damping at the working speed within 10 %, W − B within 10 %, effectiveness within 5 %) among `dofs`.
fn recovery_misses(case: &Case, id: &Identified, label: &str, dofs: &[Dof]) -> Vec<String> {
    let mut misses = Vec::new();
    let truth_m = mass_diag(&case.truth);
    for (g, p) in ["horizontal", "vertical"].iter().zip(&id.effectiveness) {
        eprintln!(
            "{label}: effectiveness {g} {:.4} ± {:.4} (truth {})",
            p.value(),
            p.half_width,
            case.eta
        );
        let needed = match *g {
            "horizontal" => dofs
                .iter()
                .any(|d| d.group() == rovctl::identify::Group::Horizontal),
            _ => dofs
                .iter()
                .any(|d| d.group() == rovctl::identify::Group::Vertical),
        };
        if needed && rel(p.value(), case.eta) >= 0.05 {
            misses.push(format!(
                "{label}: {g} effectiveness {:.4} vs {}",
                p.value(),
                case.eta
            ));
        }
    }
    let velocity = config::identify::load(None).unwrap().excite.velocity;
    for dof in LIVE {
        let d = id.dof(dof).unwrap();
        let i = dof.index();
        let (m, dl, dq) = (
            d.parameter("mass").unwrap(),
            d.parameter("linear damping").unwrap(),
            d.parameter("quadratic damping").unwrap(),
        );
        let v = velocity[i];
        let force = |a: f64, b: f64| a * v + b * v * v;
        let (est_d, truth_d) = (
            force(dl.value(), dq.value()),
            force(case.truth.d_lin[i], case.truth.d_quad[i]),
        );
        eprintln!(
            "{label} {:>5}: M {:.3} ±{:.3} (truth {:.3}) | d {:.3} ±{:.3} (truth {:.3}) | d2 {:.3} ±{:.3} (truth {:.3}) | D({v}) {est_d:.3} (truth {truth_d:.3}) | {:?}",
            dof.name(), m.value(), m.half_width, truth_m[i], dl.value(), dl.half_width, case.truth.d_lin[i],
            dq.value(), dq.half_width, case.truth.d_quad[i], d.status
        );
        if !dofs.contains(&dof) {
            continue;
        }
        if d.status != Status::Identified || rel(m.value(), truth_m[i]) >= 0.10 {
            misses.push(format!(
                "{label} {}: M {:.3} vs {:.3}",
                dof.name(),
                m.value(),
                truth_m[i]
            ));
        }
        if rel(est_d, truth_d) >= 0.10 {
            misses.push(format!(
                "{label} {}: damping at {v}: {est_d:.3} vs {truth_d:.3}",
                dof.name()
            ));
        }
    }
    let wb = id.dof(Dof::Heave).unwrap().parameter("W - B").unwrap();
    let truth_wb = case.truth.weight_n - case.truth.buoyancy_n;
    eprintln!(
        "{label}: W - B {:.3} ± {:.3} (truth {truth_wb:.3})",
        wb.value(),
        wb.half_width
    );
    if dofs.contains(&Dof::Heave) && rel(wb.value(), truth_wb) >= 0.10 {
        misses.push(format!("{label}: W - B {:.3} vs {truth_wb:.3}", wb.value()));
    }
    misses
}

fn identified(case: &Case) -> Identified {
    fit(
        std::slice::from_ref(&case.bare),
        std::slice::from_ref(&case.loaded),
        Some(case.truth.mass_kg),
        &LIVE,
    )
    .unwrap()
}

/// The vertical group (heave): η_v within 5 %, M, damping and W − B within 10 %, on both plants.
#[test]
fn recovers_heave_and_the_vertical_effectiveness_on_both_plants() {
    for (label, case) in [("wu2018", wu_case()), ("variant", variant_case())] {
        let misses = recovery_misses(case, &identified(case), label, &[Dof::Heave]);
        assert!(misses.is_empty(), "{misses:#?}");
    }
}

/// Every DOF the daemon excites: η_h and η_v within 5 %, M, damping and W − B within 10 %, on both
/// plants. (Before the payload's Coriolis share was in its known term, η_h came out 13 % high.)
#[test]
fn recovers_every_live_dof_within_the_issue_tolerances() {
    for (label, case) in [("wu2018", wu_case()), ("variant", variant_case())] {
        let misses = recovery_misses(case, &identified(case), label, &LIVE);
        assert!(misses.is_empty(), "{misses:#?}");
    }
}

#[test]
fn an_unexcited_dof_is_not_identifiable_and_keeps_the_prior() {
    // Only yaw flown: surge, sway, heave, roll and pitch hardly move.
    let id = fit(std::slice::from_ref(yaw_only()), &[], None, &Dof::ALL).unwrap();
    let prior = config::vehicle::load(None).unwrap();
    let heave = id.dof(Dof::Heave).unwrap();
    assert!(
        matches!(&heave.status, Status::NotIdentifiable(why) if why.contains("no excitation")),
        "{:?}",
        heave.status
    );
    assert_eq!(id.vehicle.d_quad[2], prior.d_quad[2]);
    assert_eq!(id.vehicle.added_mass[(2, 2)], prior.added_mass[(2, 2)]);
    let md = report::markdown(&id);
    assert!(md.contains("not identifiable (no excitation"), "{md}");
    // Without a payload run the effectiveness keeps the prior and says why.
    assert!(!id.effectiveness[0].identified());
    assert!(md.contains("no payload run"), "{md}");
    assert_eq!(id.dof(Dof::Yaw).unwrap().status, Status::Identified);
    assert!(matches!(
        id.dof(Dof::Surge).unwrap().status,
        Status::NotIdentifiable(_)
    ));
}

fn yaw_only() -> &'static Recording {
    static REC: OnceLock<Recording> = OnceLock::new();
    REC.get_or_init(|| fly(&wu_text(), 1.0, &[Dof::Yaw], 31))
}

#[test]
fn the_written_files_round_trip_through_the_loaders() {
    let case = wu_case();
    let id = fit(
        std::slice::from_ref(&case.bare),
        std::slice::from_ref(&case.loaded),
        Some(case.truth.mass_kg),
        &LIVE,
    )
    .unwrap();
    let text = report::vehicle_toml(&id.vehicle);
    let back = parse_vehicle(&text);
    assert_eq!(back, id.vehicle);
    Vehicle::new(back).unwrap();
    let doc = Document::load(None, config::actuation::DEFAULT_FILE).unwrap();
    let thr = report::thrusters_toml(&doc, &id.geometry).unwrap();
    let act = actuation_of(&thr);
    for (a, b) in act.geometry.thrusters.iter().zip(&id.geometry.thrusters) {
        assert_eq!(a.effectiveness, b.effectiveness);
        assert_eq!(a.channel, b.channel);
    }
    act.build().unwrap();
    // The MPC file: the shipped settings but the damping flown as measured, every comment kept.
    let shipped_mpc = Document::load(None, "mpc.toml").unwrap();
    let mpc_text = report::mpc_toml(&shipped_mpc).unwrap();
    let dir = common::test_dir("identify", "report");
    let mpc_path = dir.join("identified-mpc.toml");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(&mpc_path, &mpc_text).unwrap();
    let mpc = config::mpc::load(Some(&mpc_path)).unwrap();
    let shipped = config::mpc::load(None).unwrap();
    assert_eq!(mpc.damping_scale, nalgebra::Vector6::repeat(1.0));
    assert!(shipped.damping_scale[0] < 1.0, "{}", shipped.damping_scale);
    assert_eq!(
        mpc_text
            .lines()
            .filter(|l| l.trim_start().starts_with('#'))
            .count(),
        shipped_mpc
            .text
            .lines()
            .filter(|l| l.trim_start().starts_with('#'))
            .count()
            + 2
    );
    let same_otherwise = rovctl::control::mpc::MpcSettings {
        damping_scale: shipped.damping_scale,
        ..mpc
    };
    assert_eq!(same_otherwise, shipped);
    let files = report::write_report(&dir, &id).unwrap();
    assert!(files.iter().any(|f| f.ends_with("report.md")));
}

/// A thruster file named relative to the working directory (`--thrusters thrusters.toml`, whose parent is
/// ""): the written file names its tables by absolute path, so it loads wherever it is read from (it
/// used to keep "t.csv", which `rovctl bench --actuation out/identified-thrusters.toml` then looked for in
/// out/).
#[test]
fn a_thruster_file_named_relative_to_the_working_directory_gets_absolute_table_paths() {
    let shipped = Document::load(None, config::actuation::DEFAULT_FILE).unwrap();
    let geometry = actuation_of(&shipped.text).geometry;
    let mut doc: toml::Table = shipped.text.parse().unwrap();
    doc["t200"]["tables"][0]
        .as_table_mut()
        .unwrap()
        .insert("file".into(), toml::Value::String("t.csv".into()));
    let relative = Document {
        origin: Origin::File("thrusters.toml".into()),
        text: toml::to_string(&doc).unwrap(),
    };
    let out: toml::Table = report::thrusters_toml(&relative, &geometry)
        .unwrap()
        .parse()
        .unwrap();
    let file = out["t200"]["tables"][0]["file"].as_str().unwrap();
    let want = std::env::current_dir().unwrap().join("t.csv");
    assert_eq!(std::path::Path::new(file), want);
}

#[test]
fn a_non_physical_fit_is_refused_naming_the_parameter() {
    // Thrusters wired backwards in the recording (every PWM mirrored about neutral): the vehicle would
    // have to accelerate against its thrust, i.e. a negative mass.
    let mut rec = fly(&wu_text(), 1.0, &[Dof::Heave], 41);
    for p in &mut rec.pwm_us {
        for x in p.iter_mut() {
            *x = 3000.0 - *x;
        }
    }
    let e = fit(std::slice::from_ref(&rec), &[], None, &[Dof::Heave]).unwrap_err();
    let text = e.to_string();
    assert!(
        matches!(e, IdentifyError::NonPhysical { dof: "heave", .. }),
        "{text}"
    );
    assert!(
        text.contains("non-physical") && text.contains("heave"),
        "{text}"
    );
}

#[test]
fn a_recording_without_a_needed_message_names_the_dof_and_the_message() {
    // CSV without the heave velocity column.
    let rec = yaw_only();
    let csv = recording::to_csv(rec);
    let lines: Vec<String> = csv
        .lines()
        .map(|l| {
            let mut cols: Vec<&str> = l.split(',').collect();
            cols.remove(4); // "w"
            cols.join(",")
        })
        .collect();
    let no_w = recording::parse_csv("no-w.csv", &lines.join("\n")).unwrap();
    let e = fit(std::slice::from_ref(&no_w), &[], None, &Dof::ALL).unwrap_err();
    let text = e.to_string();
    assert!(text.contains("heave") && text.contains("`w`"), "{text}");
    // A tlog with ATTITUDE, SERVO_OUTPUT_RAW and SYS_STATUS but no LOCAL_POSITION_NED: surge is refused,
    // yaw (body rates from ATTITUDE) is fine.
    let dir = common::test_dir("identify", "tlog");
    let path = dir.join("no-lpn.tlog");
    write_tlog(&path, rec);
    let tlog = recording::read(&path).unwrap();
    let e = fit(std::slice::from_ref(&tlog), &[], None, &[Dof::Surge]).unwrap_err();
    let text = e.to_string();
    assert!(
        text.contains("surge") && text.contains("LOCAL_POSITION_NED"),
        "{text}"
    );
    assert!(fit(std::slice::from_ref(&tlog), &[], None, &[Dof::Yaw]).is_ok());
}

/// A tlog of `rec`: ATTITUDE at every sample, SERVO_OUTPUT_RAW and SYS_STATUS.
fn write_tlog(path: &std::path::Path, rec: &Recording) {
    use rovctl::link::dialect::{ATTITUDE_DATA, SERVO_OUTPUT_RAW_DATA, SYS_STATUS_DATA};
    use rovctl::link::MavMessage;
    use rovctl::telemetry::{RecorderSettings, TlogRecorder};
    let tlog = TlogRecorder::create(path, &RecorderSettings::default()).unwrap();
    let header = mavlink::MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    for k in 0..rec.len() {
        let t_us = 1_700_000_000_000_000 + (rec.t_s[k] * 1e6) as u64;
        let (n, e) = (rec.nu[k], rec.eta[k]);
        let att = MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: (rec.t_s[k] * 1e3) as u32,
            roll: e[3] as f32,
            pitch: e[4] as f32,
            yaw: e[5] as f32,
            rollspeed: n[3] as f32,
            pitchspeed: n[4] as f32,
            yawspeed: n[5] as f32,
        });
        assert!(tlog.record_message(t_us, header, &att));
        let p = rec.pwm_us[k].map(|x| x as u16);
        let servo = MavMessage::SERVO_OUTPUT_RAW(SERVO_OUTPUT_RAW_DATA {
            servo1_raw: p[0],
            servo2_raw: p[1],
            servo3_raw: p[2],
            servo4_raw: p[3],
            servo5_raw: p[4],
            servo6_raw: p[5],
            servo7_raw: p[6],
            servo8_raw: p[7],
            ..Default::default()
        });
        assert!(tlog.record_message(t_us + 1, header, &servo));
        let sys = MavMessage::SYS_STATUS(SYS_STATUS_DATA {
            voltage_battery: (rec.voltage_v[k] * 1e3) as u16,
            ..Default::default()
        });
        assert!(tlog.record_message(t_us + 2, header, &sys));
    }
    tlog.finish().unwrap();
}

/// A recording that starts at the surface (the daemon waits there for the autopilot's position: still,
/// neutral thrust, buoyancy balanced by the surface, not by the thrusters) must not bend the fit: those
/// rows are left out (`fit.min_depth_m`). Kept in, they teach heave that W − B is zero.
#[test]
fn the_time_at_the_surface_is_left_out_of_the_fit() {
    let case = wu_case();
    let mut rec = case.bare.clone();
    let n = 800; // 40 s at 20 Hz
    let dt = rec.t_s[1] - rec.t_s[0];
    let t0 = rec.t_s[0] - n as f64 * dt;
    let mut floating = |k: usize| {
        let mut eta = rec.eta[0];
        eta[2] = 0.0;
        (t0 + k as f64 * dt, eta)
    };
    let (mut t, mut eta): (Vec<f64>, Vec<nalgebra::Vector6<f64>>) =
        (0..n).map(&mut floating).unzip();
    t.extend(&rec.t_s);
    eta.extend(&rec.eta);
    let mut nu = vec![nalgebra::Vector6::zeros(); n];
    nu.extend(&rec.nu);
    let mut pwm = vec![[1500.0; 8]; n];
    pwm.extend(&rec.pwm_us);
    let mut volt = vec![rec.voltage_v[0]; n];
    volt.extend(&rec.voltage_v);
    (rec.t_s, rec.eta, rec.nu, rec.pwm_us, rec.voltage_v) = (t, eta, nu, pwm, volt);
    let truth_wb = case.truth.weight_n - case.truth.buoyancy_n;
    let wb = |min_depth_m: f64| -> Result<f64, IdentifyError> {
        let mut cfg = config::identify::load(None).unwrap();
        cfg.fit.min_depth_m = min_depth_m;
        let prior = config::vehicle::load(None).unwrap();
        let act = common::shipped_actuation();
        let id = identify::identify(&FitInputs {
            bare: std::slice::from_ref(&rec),
            loaded: &[],
            payload: None,
            prior: &prior,
            geometry: &act.geometry,
            curves: &act.curves,
            mass_kg: Some(case.truth.mass_kg),
            settings: &cfg.fit,
            velocity_amplitude: cfg.excite.velocity,
            dofs: vec![Dof::Heave],
        })?;
        Ok(id
            .dof(Dof::Heave)
            .unwrap()
            .parameter("W - B")
            .unwrap()
            .value())
    };
    let shipped = config::identify::load(None).unwrap().fit.min_depth_m;
    assert!(shipped > 0.0);
    let left_out = wb(shipped).unwrap();
    assert!(
        (left_out - truth_wb).abs() < 0.1 * truth_wb.abs(),
        "W - B {left_out} vs {truth_wb}"
    );
    // Kept in, the floating rows make heave's fit non-physical, or W − B wrong beyond the tolerance.
    match wb(0.0) {
        Ok(kept) => assert!(
            (kept - truth_wb).abs() > 0.1 * truth_wb.abs(),
            "kept in: {kept}"
        ),
        Err(e) => assert!(matches!(e, IdentifyError::NonPhysical { .. }), "{e}"),
    }
}

/// A plant with quadratic drag only (as ArduSub SITL's): its linear damping is too small for the data to
/// resolve (relative interval wide), and the prior's (set A: 13.7 N s/m in surge) lies far outside the
/// data's interval. Fixed there, it would take most of the drag from the quadratic term; fixed at the
/// interval's nearest end, the quadratic drag and the mass are recovered.
#[test]
fn an_unresolved_term_is_fixed_within_the_data_not_at_a_prior_it_rules_out() {
    let wu = wu_text();
    let quadratic_only = wu.replace(
        "linear = [4.03, 6.22, 5.18, 0.07, 0.07, 0.07]",
        "linear = [0.0, 0.0, 0.0, 0.07, 0.07, 0.07]",
    );
    assert_ne!(quadratic_only, wu, "the Wu file's damping line moved");
    let truth = parse_vehicle(&quadratic_only);
    let rec = fly(&quadratic_only, 1.0, &[Dof::Surge], 31);
    let id = fit(
        std::slice::from_ref(&rec),
        &[],
        Some(truth.mass_kg),
        &[Dof::Surge],
    )
    .unwrap();
    let d = id.dof(Dof::Surge).unwrap();
    let (m, dl, dq) = (
        d.parameter("mass").unwrap(),
        d.parameter("linear damping").unwrap(),
        d.parameter("quadratic damping").unwrap(),
    );
    eprintln!("M {:?}\nd {:?}\nd2 {:?}", m, dl, dq);
    let prior = config::vehicle::load(None).unwrap();
    assert!(!dl.identified(), "{dl:?}");
    assert!(
        dl.value() < 0.5 * prior.d_lin[0],
        "linear damping {} (prior {})",
        dl.value(),
        prior.d_lin[0]
    );
    assert!(
        rel(dq.value(), truth.d_quad[0]) < 0.10,
        "d2 {} vs {}",
        dq.value(),
        truth.d_quad[0]
    );
    assert!(
        rel(m.value(), mass_diag(&truth)[0]) < 0.10,
        "M {} vs {}",
        m.value(),
        mass_diag(&truth)[0]
    );
    // And the written vehicle carries the value it was fixed to, not the prior.
    assert!(
        (id.vehicle.d_lin[0] - dl.value()).abs() < 1e-12,
        "{} vs {}",
        id.vehicle.d_lin[0],
        dl.value()
    );
}

/// `rovctl identify` checks every file it will write (vehicle, thrusters, MPC) the way the daemon loads
/// it before it writes any: an MPC file it cannot make flyable (here an --mpc whose horizon is out of
/// range) is refused naming the field, and the three files of an earlier fit stay as they were.
#[test]
fn identify_writes_nothing_unless_every_file_it_writes_loads() {
    let dir = common::test_dir("identify", "atomic");
    let csv = dir.join("yaw.csv");
    std::fs::write(&csv, recording::to_csv(yaw_only())).unwrap();
    let out = dir.join("identified.toml");
    let siblings = [
        out.clone(),
        dir.join("identified-thrusters.toml"),
        dir.join("identified-mpc.toml"),
    ];
    let identify = |mpc: Option<&std::path::Path>| {
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_rovctl"));
        cmd.arg("identify")
            .arg("--from")
            .arg(&csv)
            .args(["--dof", "yaw", "--out"])
            .arg(&out);
        if let Some(m) = mpc {
            cmd.arg("--mpc").arg(m);
        }
        cmd.output().unwrap()
    };
    let first = identify(None);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    let before: Vec<String> = siblings
        .iter()
        .map(|p| std::fs::read_to_string(p).unwrap())
        .collect();

    let shipped = Document::load(None, "mpc.toml").unwrap().text;
    let bad_mpc = dir.join("bad-mpc.toml");
    let line = shipped
        .lines()
        .find(|l| l.starts_with("horizon = "))
        .unwrap();
    std::fs::write(&bad_mpc, shipped.replacen(line, "horizon = 0", 1)).unwrap();
    config::mpc::load(Some(&bad_mpc)).unwrap_err();
    let second = identify(Some(&bad_mpc));
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert!(!second.status.success(), "{stderr}");
    assert!(stderr.contains("horizon"), "{stderr}");
    for (p, text) in siblings.iter().zip(&before) {
        assert_eq!(
            &std::fs::read_to_string(p).unwrap(),
            text,
            "{}",
            p.display()
        );
    }
}
