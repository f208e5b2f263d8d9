//! The closed-loop benchmark: it runs, reports every metric, and its numbers agree with physics.

use nalgebra::Vector6;
use rovctl::bench::scenario::ScenarioName;
use rovctl::bench::{self, BenchInputs, BenchOptions, ControllerName, Run};
use rovctl::config;

fn inputs(plant: Option<&str>) -> BenchInputs {
    let controller = config::vehicle::load_vehicle(None).unwrap();
    let plant = match plant {
        Some(name) => {
            rovctl::model::Vehicle::new(config::vehicle::load_builtin(name).unwrap()).unwrap()
        }
        None => controller.clone(),
    };
    let actuation = config::actuation::load(None).unwrap().build().unwrap();
    BenchInputs {
        controller_vehicle: controller,
        plant_vehicle: plant,
        plant_b: actuation.allocator.b,
        actuation,
        control: config::control::load(None).unwrap(),
        bench: config::bench::load(None).unwrap(),
        mpc: config::mpc::load(None).unwrap(),
    }
}

fn options(
    scenarios: &[ScenarioName],
    controllers: &[ControllerName],
    duration_s: Option<f64>,
) -> BenchOptions {
    BenchOptions {
        scenarios: scenarios.to_vec(),
        controllers: controllers.to_vec(),
        current_m_s: None,
        duration_s,
        seed: 7,
        jobs: 2,
        progress: false,
        extra: Vec::new(),
    }
}

fn find(runs: &[Run], s: ScenarioName, c: ControllerName) -> &Run {
    runs.iter()
        .find(|r| r.scenario == s && r.controller == c)
        .unwrap()
}

#[test]
fn every_run_reports_every_field() {
    let runs = bench::run(
        &inputs(None),
        &options(&ScenarioName::ALL, &ControllerName::ALL, Some(5.0)),
    )
    .unwrap();
    assert_eq!(
        runs.len(),
        ScenarioName::ALL.len() * ControllerName::ALL.len()
    );
    let json: serde_json::Value =
        serde_json::from_str(&bench::report::json(&runs, None).unwrap()).unwrap();
    let list = json["runs"].as_array().unwrap();
    assert_eq!(list.len(), runs.len());
    for r in list {
        for key in [
            "scenario",
            "controller",
            "rms_pos_m",
            "max_pos_m",
            "rms_yaw_deg",
            "iae",
            "settle_s",
            "overshoot_pct",
            "energy_j",
            "saturated_s",
            "solve_ms_median",
            "solve_ms_p99",
            "fallbacks",
            "iae_yaw_deg_s",
            "settle_2pct_s",
            "overshoot_max_pct",
            "pwm_variation_us_s",
            "reversals_per_s",
            "limit_cycle",
        ] {
            assert!(r.get(key).is_some(), "{key} missing in {r}");
        }
        // Only the MPC has solve times; step scenarios report overshoot, the others do not.
        let is_mpc = r["controller"].as_str().unwrap().starts_with("mpc");
        assert_eq!(r["solve_ms_median"].is_null(), !is_mpc, "{r}");
        let step = ["coupled-step", "saturation"].contains(&r["scenario"].as_str().unwrap());
        assert_eq!(r["overshoot_pct"].is_null(), !step, "{r}");
        assert!(r["energy_j"].as_f64().unwrap() > 0.0);
    }
    assert!(bench::report::table(&runs).lines().count() == runs.len() + 2);
}

/// Table 2's K_p = 0.1 N/m in surge and sway cannot hold against a 0.3 m/s current (≈ 17-20 N of drag
/// needs ≈ 170-200 m of error on K_p alone; its tiny K_i takes minutes): the vehicle drifts metres. The
/// pole-placement gains hold it within decimetres.
#[test]
fn table_2_drifts_in_a_current_where_the_placed_gains_hold() {
    let runs = bench::run(
        &inputs(None),
        &options(
            &[ScenarioName::StationKeeping],
            &[ControllerName::PidDesignNote, ControllerName::Pid],
            None,
        ),
    )
    .unwrap();
    let weak = &find(
        &runs,
        ScenarioName::StationKeeping,
        ControllerName::PidDesignNote,
    )
    .metrics;
    let tuned = &find(&runs, ScenarioName::StationKeeping, ControllerName::Pid).metrics;
    assert!(
        weak.max_pos_m > 3.0,
        "Table 2 held within {} m",
        weak.max_pos_m
    );
    assert!(
        tuned.max_pos_m < 0.5,
        "pole placement drifted {} m",
        tuned.max_pos_m
    );
    assert!(tuned.settle_s.is_some() && weak.settle_s.is_none());
}

/// No noise, no current, hold the start: the whole chain (feed-forward of the net buoyancy, allocation,
/// PWM rounding and the T200 dead band, thruster lag) must leave the vehicle where it is.
#[test]
fn a_quiet_plant_holds_still() {
    let mut inp = inputs(None);
    let n = &mut inp.bench.noise;
    n.position_m = 0.0;
    n.depth_m = 0.0;
    n.roll_pitch_rad = 0.0;
    n.yaw_rad = 0.0;
    n.velocity_m_s = 0.0;
    n.rate_rad_s = 0.0;
    let mut opts = options(
        &[ScenarioName::StationKeeping],
        &[ControllerName::Pid],
        Some(30.0),
    );
    opts.current_m_s = Some(0.0);
    let runs = bench::run(&inp, &opts).unwrap();
    let m = &runs[0].metrics;
    assert!(m.max_pos_m < 0.02, "{m:?}");
    assert!(m.rms_yaw_deg < 0.2, "{m:?}");
}

/// The controller designed on set A flies the set B plant (8× less surge drag, 2 N buoyant, other
/// inertia): the coupled step still settles (with more overshoot: the damping feed-forward of set A
/// pushes harder than set B's water resists).
#[test]
fn tuned_pid_flies_the_other_parameter_set() {
    let runs = bench::run(
        &inputs(Some("bluerov2-heavy-wu2018")),
        &options(&[ScenarioName::CoupledStep], &[ControllerName::Pid], None),
    )
    .unwrap();
    let m = &runs[0].metrics;
    assert!(!m.diverged);
    assert!(m.settle_s.is_some_and(|s| s < 40.0), "{m:?}");
    assert!(m.max_pos_m < 1.5, "{m:?}");
}

#[cfg(feature = "plots")]
#[test]
fn plots_are_png_files() {
    let runs = bench::run(
        &inputs(None),
        &options(
            &[ScenarioName::CoupledStep],
            &[ControllerName::Pid],
            Some(5.0),
        ),
    )
    .unwrap();
    let dir = std::env::temp_dir().join(format!("rovctl-bench-plots-{}", std::process::id()));
    let files = bench::plot::write_all(&dir, &runs).unwrap();
    assert_eq!(files.len(), 2);
    for f in &files {
        let bytes = std::fs::read(f).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{}", f.display());
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--margins` takes its base points from `--grid-points` and runs station keeping only: another
/// scenario, an unknown point or `--grid` beside it is bad input (exit 2) naming the flag, and nothing runs.
#[test]
fn margins_flags_are_checked_before_anything_runs() {
    for (args, names) in [
        (&["--margins", "--scenario", "survey"][..], "--scenario"),
        (
            &["--margins", "--grid-points", "no-such-point"][..],
            "no-such-point",
        ),
        (&["--margins", "--grid"][..], "--grid"),
    ] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_rovctl"))
            .args(["bench", "--quiet", "--no-plots"])
            .args(args)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(names), "{args:?}: {stderr}");
        assert!(out.stdout.is_empty(), "{args:?}: nothing runs");
    }
}

/// The two lag flags are checked like every other: out of range is bad input (exit 2) naming the flag
/// and the range, before anything runs.
#[test]
fn lag_flags_out_of_range_are_bad_input() {
    for (flag, value) in [("--thruster-lag", "2.5"), ("--mpc-thruster-lag", "-0.1")] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_rovctl"))
            .args(["bench", "--quiet", "--no-plots"])
            .arg(format!("{flag}={value}"))
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{flag}: {stderr}");
        assert!(
            stderr.contains(flag) && stderr.contains("[0, 2]"),
            "{flag}: {stderr}"
        );
    }
}

/// The MPC's design model assumes half the vehicle file's damping (mpc.toml `[model]`). Set A's
/// full damping (8× set B's in surge) against the Wu 2018 plant, surveying at 0.5 m/s in a 0.3 m/s
/// current, plans on a vehicle that stops itself: the loop falls into a surge-yaw limit cycle (about
/// 2 s). With the shipped scale the same plant is flown without one and several times closer.
#[test]
fn the_mpc_that_assumes_less_damping_flies_a_lightly_damped_plant_without_a_limit_cycle() {
    let survey = |damping_scale: Vector6<f64>| {
        let mut inputs = inputs(Some("bluerov2-heavy-wu2018"));
        inputs.mpc.damping_scale = damping_scale;
        // The damping alone: the effectiveness estimate also calms this cycle (0.045 m, none).
        inputs.mpc.effectiveness.enabled = false;
        let mut opts = options(&[ScenarioName::Survey], &[ControllerName::Mpc], None);
        opts.current_m_s = Some(0.3);
        bench::run(&inputs, &opts).unwrap().remove(0).metrics
    };
    let full = survey(Vector6::repeat(1.0));
    assert!(full.limit_cycle && full.rms_pos_m > 0.06, "{full:?}");
    let shipped = survey(config::mpc::load(None).unwrap().damping_scale);
    assert!(!shipped.limit_cycle, "{shipped:?}");
    assert!(shipped.rms_pos_m < 0.4 * full.rms_pos_m, "{shipped:?}");
    assert!(
        shipped.pwm_variation_us_s < full.pwm_variation_us_s,
        "{shipped:?}"
    );
}

/// The MPC's plan expects the vehicle file's drag along the reference (mpc.toml `[model]
/// reference_damping_scale`), but never more of it than the thrust box has room for. In the saturation
/// scenario the reference runs four times faster than the thrusters can follow, against a 0.3 m/s
/// current, and its drag (quadratic in the speed) asks for far more than the box: taken whole, it
/// pulled every input to its limit and the vehicle turned off its heading, 25° RMS of yaw error.
/// Bounded, the plan falls back to the prediction's own drag: the heading holds as with the halved
/// drag alone (0.7° RMS), the vehicle still pushes at its limits.
#[test]
fn a_runaway_reference_s_drag_does_not_turn_the_mpc_off_its_heading() {
    let run = |reference_damping_scale: Option<Vector6<f64>>| {
        let mut inputs = inputs(None);
        inputs.mpc.time_budget_s = 1.0;
        if let Some(scale) = reference_damping_scale {
            inputs.mpc.reference_damping_scale = scale;
        }
        let opts = options(&[ScenarioName::Saturation], &[ControllerName::Mpc], None);
        bench::run(&inputs, &opts).unwrap().remove(0).metrics
    };
    let shipped = run(None);
    let halved = run(Some(config::mpc::load(None).unwrap().damping_scale));
    assert!(shipped.rms_yaw_deg < 2.0, "{shipped:?}");
    assert!(
        shipped.rms_yaw_deg < 1.5 * halved.rms_yaw_deg + 0.2,
        "{shipped:?} vs {halved:?}"
    );
    assert!(shipped.saturated_s > 10.0, "{shipped:?}");
}
