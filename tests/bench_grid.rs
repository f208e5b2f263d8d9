//! Issue 10's measurement infrastructure: the smoothness, step and limit-cycle metrics against numbers
//! worked out by hand on synthetic traces, the plant-side variations against physics, the
//! estimator-in-the-loop sensor mode, and the robustness grid's plumbing; at the end, the controller
//! changes that grid points motivated, each against the configuration it replaced.

use nalgebra::{Vector3, Vector6};
use rand::rngs::StdRng;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

use rovctl::actuation::Vector8;
use rovctl::bench::ardusub_sensors::{ArdusubSensors, ArdusubSetup};
use rovctl::bench::metrics::{metrics, LimitCycleInputs, MetricInputs, Trace};
use rovctl::bench::scenario::ScenarioName;
use rovctl::bench::smoothness::smoothness;
use rovctl::bench::{self, grid, margins, BenchInputs, BenchOptions, ControllerName, PlantCase};
use rovctl::config;
use rovctl::control::mpc::MpcSettings;
use rovctl::control::pid::{PidObserver, Tuning};
use rovctl::control::Setpoint;
use rovctl::model::{self, Environment, Integrator, Vehicle};
use rovctl::sim::thrusters::{PlantThrusters, ThrusterModel};

const DT_S: f64 = 0.05;

fn inputs() -> BenchInputs {
    let controller = config::vehicle::load_vehicle(None).unwrap();
    let actuation = config::actuation::load(None).unwrap().build().unwrap();
    BenchInputs {
        plant_vehicle: controller.clone(),
        controller_vehicle: controller,
        plant_b: actuation.allocator.b,
        actuation,
        control: config::control::load(None).unwrap(),
        bench: config::bench::load(None).unwrap(),
        mpc: MpcSettings {
            // not timed: a loaded machine must not turn late solves into PID fallbacks here
            time_budget_s: 1.0,
            ..config::mpc::load(None).unwrap()
        },
    }
}

/// The PID's surge and sway loops as they were before 2026-12-24's last change, the configuration the
/// earlier comparisons below were made against: 1 rad/s with an integral pole at 0.2 ω_n, the observer
/// at 3 rad/s, the position error and velocity low-passed at 2 Hz (shipped: 1.4 rad/s without an
/// integrator, the observer at 3.5 rad/s, both filters at 0.9 Hz).
fn translation_loops_before_the_observer_took_the_integral(inp: &mut BenchInputs) {
    let pid = &mut inp.control.pid;
    if let Tuning::PolePlacement(spec) = &mut pid.pole_placement.tuning {
        for i in 0..2 {
            spec.natural_frequency_rad_s[i] = 1.0;
            spec.integral_pole_fraction[i] = 0.2;
        }
    }
    pid.observer.bandwidth_rad_s[0] = 3.0;
    pid.observer.bandwidth_rad_s[1] = 3.0;
    pid.position_error_filter_hz = 2.0;
    pid.velocity_filter_hz = 2.0;
}

/// The coupled step at the configured duration, seed 1, with `controller` on `jobs` threads.
fn coupled_step_options(controller: ControllerName, jobs: usize) -> BenchOptions {
    scenario_options(ScenarioName::CoupledStep, controller, jobs)
}

/// One scenario at its configured duration, seed 1, with `controller` on `jobs` threads.
fn scenario_options(
    scenario: ScenarioName,
    controller: ControllerName,
    jobs: usize,
) -> BenchOptions {
    BenchOptions {
        scenarios: vec![scenario],
        controllers: vec![controller],
        current_m_s: None,
        duration_s: None,
        seed: 1,
        jobs,
        progress: false,
        extra: Vec::new(),
    }
}

fn limit_cycle_inputs() -> LimitCycleInputs {
    config::bench::load(None).unwrap().metrics.limit_cycle
}

fn sp(x: f64, y: f64, z: f64, yaw_deg: f64) -> Setpoint {
    Setpoint {
        x_m: x,
        y_m: y,
        z_m: z,
        yaw_rad: yaw_deg.to_radians(),
    }
}

fn metric_inputs(start: Setpoint, goal: Setpoint, is_step: bool, dt_s: f64) -> MetricInputs {
    MetricInputs {
        dt_s,
        start,
        goal,
        is_step,
        settle_position_m: 0.1,
        settle_yaw_rad: 0.05,
        limit_cycle: limit_cycle_inputs(),
        judged_samples: usize::MAX,
    }
}

/// A trace of `n` samples at `dt_s` holding the origin, with `f(k)` giving (η, forces, PWM).
fn trace(n: usize, dt_s: f64, f: impl Fn(usize) -> (Vector6<f64>, Vector8, u16)) -> Trace {
    let mut t = Trace::with_capacity(n);
    for k in 0..n {
        let (eta, forces, pwm) = f(k);
        t.t_s.push(k as f64 * dt_s);
        t.eta.push(eta);
        t.eta_ref.push(Vector6::zeros());
        t.forces_n.push(forces);
        t.pwm_us.push([pwm; 8]);
        t.power_w.push(0.0);
        t.saturated.push(false);
    }
    t
}

#[test]
fn square_wave_pwm_gives_its_exact_variation_and_reversals() {
    // ±100 µs about 1500 at 0.5 Hz, sampled at 20 Hz for 10 s (201 samples): a flip every 20 samples,
    // 10 flips of 200 µs in 10 s: 200 µs/s = 4 A f, and 10 reversals in 10 s: 1 /s = 2 f.
    let t: Vec<f64> = (0..=200).map(|k| k as f64 * DT_S).collect();
    let square = |amp: u16| -> Vec<[u16; 8]> {
        (0..=200)
            .map(|k| {
                [if (k / 20) % 2 == 0 {
                    1500 + amp
                } else {
                    1500 - amp
                }; 8]
            })
            .collect()
    };
    let m = smoothness(&t, &square(100));
    assert!((m.pwm_variation_us_s - 200.0).abs() < 1e-9, "{m:?}");
    assert!((m.reversals_per_s - 1.0).abs() < 1e-9, "{m:?}");
    // ±20 µs stays inside the ±25 µs band: 4 · 20 µs · 0.5 Hz = 40 µs/s of variation and no reversal.
    let m = smoothness(&t, &square(20));
    assert!((m.pwm_variation_us_s - 40.0).abs() < 1e-9, "{m:?}");
    assert_eq!(m.reversals_per_s, 0.0);
}

#[test]
fn known_step_response_gives_its_overshoot_and_2pct_settling() {
    // x: 0 → 2 m, peaking at 2.3 (15 %), last outside the 0.04 m band at t = 2.0 s (2.1 m): settles
    // at 2.5 s. Yaw: 0 → 90°, peaking at 91° (1.11 %), last outside 1.8° at t = 1.0 s (85°): 1.5 s.
    let xs = [0.0, 1.0, 2.0, 2.3, 2.1, 2.03, 2.0, 2.0, 2.0, 2.0];
    let yaws = [0.0, 45.0, 85.0, 91.0, 90.0, 90.0, 90.0, 90.0, 90.0, 90.0];
    let dt = 0.5;
    let t = trace(xs.len(), dt, |k| {
        let eta = Vector6::new(xs[k], 0.0, 0.0, 0.0, 0.0, f64::to_radians(yaws[k]));
        (eta, Vector8::zeros(), 1500)
    });
    let m = metrics(
        &t,
        &metric_inputs(sp(0.0, 0.0, 0.0, 0.0), sp(2.0, 0.0, 0.0, 90.0), true, dt),
    );
    let dofs = m.step_dofs.as_ref().unwrap();
    assert_eq!(dofs.len(), 2, "only x and yaw move: {dofs:?}");
    assert_eq!(dofs[0].dof, "x");
    assert!((dofs[0].overshoot_pct - 15.0).abs() < 1e-9, "{dofs:?}");
    assert_eq!(dofs[0].settle_2pct_s, Some(2.5));
    assert_eq!(dofs[1].dof, "yaw");
    assert!(
        (dofs[1].overshoot_pct - 100.0 / 90.0).abs() < 1e-9,
        "{dofs:?}"
    );
    assert_eq!(dofs[1].settle_2pct_s, Some(1.5));
    assert_eq!(m.settle_2pct_s, Some(2.5));
    assert!((m.overshoot_max_pct.unwrap() - 15.0).abs() < 1e-9);
}

/// A DOF last outside its band at sample 239 of a 20 Hz run settles at sample 240, t = 12.0 s: exactly
/// the 12 s target, which it meets. (t_239 + Δt = 239 × 0.05 + 0.05 is 12.000000000000002 in floating
/// point, which the bench used to report and the grid failed.)
#[test]
fn a_step_settling_at_a_sample_reads_that_sample_s_time() {
    let n = 400;
    let t = trace(n, DT_S, |k| {
        let x = if k < 240 { 1.9 } else { 2.0 };
        (
            Vector6::new(x, 0.0, 0.0, 0.0, 0.0, 0.0),
            Vector8::zeros(),
            1500,
        )
    });
    let m = metrics(
        &t,
        &metric_inputs(sp(0.0, 0.0, 0.0, 0.0), sp(2.0, 0.0, 0.0, 0.0), true, DT_S),
    );
    assert_eq!(m.settle_2pct_s, Some(12.0), "{:?}", m.step_dofs);
    assert!(t.t_s[239] + DT_S > 12.0, "the sum the bench used to report");
}

#[test]
fn a_step_that_never_settles_has_no_settling_time() {
    let dt = 0.5;
    let t = trace(10, dt, |k| {
        let x = if k % 2 == 0 { 1.8 } else { 2.2 };
        (
            Vector6::new(x, 0.0, 0.0, 0.0, 0.0, 0.0),
            Vector8::zeros(),
            1500,
        )
    });
    let m = metrics(
        &t,
        &metric_inputs(sp(0.0, 0.0, 0.0, 0.0), sp(2.0, 0.0, 0.0, 0.0), true, dt),
    );
    assert_eq!(m.settle_2pct_s, None);
}

#[test]
fn a_yaw_oscillation_is_a_limit_cycle_and_white_noise_is_not() {
    // ±3° at 0.5 Hz over 60 s: found in the yaw error, period 2 s.
    let n = 1200;
    let t = trace(n, DT_S, |k| {
        let yaw = 3f64.to_radians() * (std::f64::consts::PI * k as f64 * DT_S).sin();
        (
            Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, yaw),
            Vector8::zeros(),
            1500,
        )
    });
    let goal = sp(0.0, 0.0, 0.0, 0.0);
    let m = metrics(&t, &metric_inputs(goal, goal, false, DT_S));
    assert!(m.limit_cycle, "{m:?}");
    assert_eq!(m.limit_cycle_signal.as_deref(), Some("yaw"));
    assert!((m.limit_cycle_period_s.unwrap() - 2.0).abs() < 1e-9);

    // White noise well above every floor, in every signal: no limit cycle.
    let mut rng = StdRng::seed_from_u64(11);
    let normal = Normal::new(0.0, 1.0).unwrap();
    let mut draws: Vec<f64> = (0..n * 12).map(|_| normal.sample(&mut rng)).collect();
    let t = trace(n, DT_S, |k| {
        let d = &mut draws.clone()[k * 12..(k + 1) * 12].to_vec();
        let eta = Vector6::new(0.05 * d[0], 0.05 * d[1], 0.05 * d[2], 0.0, 0.0, 0.05 * d[3]);
        let f = Vector8::from_iterator(d[4..12].iter().map(|v| 5.0 * v));
        (eta, f, 1500)
    });
    draws.clear();
    let m = metrics(&t, &metric_inputs(goal, goal, false, DT_S));
    assert!(!m.limit_cycle, "{:?}", m.limit_cycle_signal);
}

#[test]
fn a_thruster_force_oscillation_is_a_limit_cycle() {
    // Thruster 3 swings ±4 N at 1.25 Hz (0.8 s), everything else still.
    let t = trace(1200, DT_S, |k| {
        let mut f = Vector8::zeros();
        f[2] = 4.0 * (2.0 * std::f64::consts::PI * 1.25 * k as f64 * DT_S).sin();
        (Vector6::zeros(), f, 1500)
    });
    let goal = sp(0.0, 0.0, 0.0, 0.0);
    let m = metrics(&t, &metric_inputs(goal, goal, false, DT_S));
    assert_eq!(m.limit_cycle_signal.as_deref(), Some("f3"), "{m:?}");
    assert!((m.limit_cycle_period_s.unwrap() - 0.8).abs() < 1e-9);
}

#[test]
fn quadratic_thrusters_follow_the_published_sitl_formula() {
    let curves = config::actuation::load(None)
        .unwrap()
        .build()
        .unwrap()
        .curves;
    let q = ThrusterModel::SITL;
    // F = 51.48 N · s|s|, s = (pwm − 1500)/400; 0 within 1475..1525.
    for (pwm, f) in [
        (1600.0, 3.2175),
        (1400.0, -3.2175),
        (1900.0, 51.48),
        (1100.0, -51.48),
        (1510.0, 0.0),
        (1475.0, 0.0),
        (1550.0, 51.48 * 0.125 * 0.125),
    ] {
        assert!(
            (q.force_n(&curves, pwm, 16.0) - f).abs() < 1e-9,
            "{pwm} µs: {}",
            q.force_n(&curves, pwm, 16.0)
        );
    }
    // Effectiveness multiplies either curve.
    let t200 = PlantThrusters {
        model: ThrusterModel::T200,
        effectiveness: 2.5,
    };
    let table = curves.force_n(1700.0, 16.0);
    assert!((t200.force_n(&curves, 1700.0, 16.0) - 2.5 * table).abs() < 1e-12);
}

/// Heave acceleration from rest of a plant under 4 vertical thrusters at `pwm`: (m + Z_ẇ) ẇ = F + W − B
/// (the velocity is zero, so no damping or Coriolis), from one short model step.
fn heave_accel(vehicle: &Vehicle, thrusters: &PlantThrusters, pwm: f64) -> f64 {
    let curves = config::actuation::load(None)
        .unwrap()
        .build()
        .unwrap()
        .curves;
    let f = thrusters.force_n(&curves, pwm, 16.0);
    let tau = Vector6::new(0.0, 0.0, 4.0 * f, 0.0, 0.0, 0.0);
    let x0 = model::state(
        &Vector6::zeros(),
        &Vector6::new(0.0, 0.0, 5.0, 0.0, 0.0, 0.0),
    );
    let h = 1e-4;
    let x = vehicle.step(&x0, &tau, &Environment::default(), h, Integrator::Rk4);
    x[2] / h
}

#[test]
fn effectiveness_and_mass_scale_change_the_heave_acceleration_as_physics_says() {
    let params = config::vehicle::load(None).unwrap();
    let nominal = Vehicle::new(params.clone()).unwrap();
    let corner = Vehicle::new(bench::scaled(&params, 0.5, false)).unwrap();
    let heavy = Vehicle::new(bench::scaled(&params, 2.0, true)).unwrap();
    let one = PlantThrusters::default();
    let three = PlantThrusters {
        model: ThrusterModel::T200,
        effectiveness: 3.0,
    };
    // Set A: m = 13.5 kg, Z_ẇ = 18.68 kg, W − B = 1.0 N (vehicle file); T200 at 1700 µs, 16 V:
    // 1.82 kgf (t200_16V.csv).
    let f = 4.0 * 1.82 * 9.80665;
    let net = params.weight_n - params.buoyancy_n;
    let a0 = heave_accel(&nominal, &one, 1700.0);
    assert!((a0 - (f + net) / (13.5 + 18.68)).abs() < 2e-3 * a0, "{a0}");
    let a_corner = heave_accel(&corner, &three, 1700.0);
    assert!(
        (a_corner - (3.0 * f + net) / 6.75).abs() < 2e-3 * a_corner,
        "{a_corner}"
    );
    let a_heavy = heave_accel(&heavy, &one, 1700.0);
    assert!(
        (a_heavy - (f + net) / (2.0 * (13.5 + 18.68))).abs() < 2e-3 * a_heavy,
        "{a_heavy}"
    );
}

#[test]
fn the_estimator_in_the_loop_stays_within_the_noise_of_the_truth() {
    let setup = ArdusubSetup::builtin().unwrap();
    // Moving north at 0.3 m/s, 2 m deep, heading 30°, after the warm-up at rest... at the start pose.
    let eta0 = Vector6::new(1.0, -2.0, 2.0, 0.0, 0.0, 30f64.to_radians());
    let x_rest = model::state(&Vector6::zeros(), &eta0);
    let mut s = ArdusubSensors::new(&setup, 5, &x_rest);
    let v_ned = Vector3::new(0.3, 0.0, 0.0);
    let r = model::rotation_zyx(0.0, 0.0, eta0[5]);
    let nu_body = r.transpose() * v_ned;
    let nu = Vector6::new(nu_body.x, nu_body.y, nu_body.z, 0.0, 0.0, 0.0);
    let (mut worst_xy, mut worst_z, mut worst_yaw, mut worst_v) =
        (0.0_f64, 0.0_f64, 0.0_f64, 0.0_f64);
    let h = 0.005;
    for k in 1..=4000 {
        let t = k as f64 * h;
        let mut eta = eta0;
        eta[0] += 0.3 * t;
        let x = model::state(&nu, &eta);
        s.sample(&x, t);
        if k % 10 == 0 && t > 2.0 {
            let e = s.state(t);
            worst_xy = worst_xy.max(((e[6] - eta[0]).powi(2) + (e[7] - eta[1]).powi(2)).sqrt());
            worst_z = worst_z.max((e[8] - eta[2]).abs());
            worst_yaw = worst_yaw.max(model::wrap_pi(e[11] - eta[5]).abs());
            worst_v = worst_v.max((e[0] - nu[0]).abs().max((e[1] - nu[1]).abs()));
        }
    }
    // sim.toml [noise]: LOCAL_POSITION_NED 0.05 m at 10 Hz, barometer 20 Pa ≈ 2 mm, attitude 0.002 rad,
    // velocity 0.01 m/s. The filtered estimate stays within a few of those sigmas, never worse.
    assert!(worst_xy < 0.15, "horizontal {worst_xy} m");
    assert!(worst_z < 0.01, "depth {worst_z} m");
    assert!(worst_yaw < 0.01, "yaw {worst_yaw} rad");
    assert!(worst_v < 0.05, "velocity {worst_v} m/s");
    assert_eq!(s.estimator().resets(), 0);
    assert_eq!(s.refused, 0, "the estimator refused samples");
}

#[test]
fn every_grid_point_builds_and_the_ci_set_names_three() {
    let inp = inputs();
    let all = grid::cases(&inp, &[]).unwrap();
    assert!(all.len() >= 15, "{}", all.len());
    let names: Vec<&str> = all.iter().map(|c| c.name.as_deref().unwrap()).collect();
    for want in [
        "nominal",
        "sitl-like",
        "wu2018",
        "worst-corner",
        "quadratic-deadzone",
    ] {
        assert!(names.contains(&want), "{want} missing from {names:?}");
    }
    let ci = grid::cases(&inp, &["ci".to_owned()]).unwrap();
    assert_eq!(ci.len(), 3);
    // SITL's mixer: unit force factors and 0.25 m moment arms.
    let sitl: &PlantCase = all
        .iter()
        .find(|c| c.name.as_deref() == Some("sitl-like"))
        .unwrap();
    assert_eq!(sitl.b[(0, 0)].abs(), 1.0);
    assert_eq!(sitl.b[(5, 0)].abs(), 0.25);
    assert_eq!(sitl.b[(4, 4)].abs(), 0.25);
    assert_eq!(sitl.b[(3, 0)], 0.0);
    assert!((sitl.vehicle.params.mass_kg - 10.5).abs() < 1e-12);
    let err = grid::cases(&inp, &["no-such-point".to_owned()]).unwrap_err();
    assert!(err.to_string().contains("sitl-like"), "{err}");
}

#[test]
fn a_short_grid_reports_each_point_and_the_worst_cases() {
    let inp = inputs();
    let cases = grid::cases(&inp, &["nominal".to_owned(), "sitl-like".to_owned()]).unwrap();
    let opts = BenchOptions {
        scenarios: vec![ScenarioName::StationKeeping],
        controllers: vec![ControllerName::Pid],
        current_m_s: None,
        duration_s: Some(4.0),
        seed: 3,
        jobs: 2,
        progress: false,
        extra: Vec::new(),
    };
    let runs = bench::run_cases(&inp, &cases, &opts).unwrap();
    assert_eq!(runs.len(), 2);
    assert_eq!(runs[1].grid_point.as_deref(), Some("sitl-like"));
    let worst = grid::worst_cases(&runs, &inp.bench.targets);
    let pwm = worst
        .iter()
        .find(|w| {
            w.controller == "pid"
                && w.scenario == "station-keeping"
                && w.metric == "pwm_variation_us_s"
        })
        .unwrap();
    let max = runs
        .iter()
        .map(|r| r.metrics.pwm_variation_us_s)
        .fold(0.0, f64::max);
    assert_eq!(pwm.value, max);
    assert_eq!(pwm.target, Some(50.0));
    let json: serde_json::Value =
        serde_json::from_str(&bench::report::json(&runs, Some(&worst)).unwrap()).unwrap();
    assert_eq!(json["runs"][1]["grid_point"], "sitl-like");
    assert!(json["worst"].as_array().unwrap().len() >= 5);
}

/// The MPC's thrust-effectiveness estimate on a plant with half the thrust per newton: with the design
/// model's gain the coupled step (2 m in x, y, z and 90° at once) overshoots 8.5 % at an IAE of 1.9 m s
/// (13 % before the MPC's plan fed the reference forward); once the estimate scales the forces (it
/// learns from the step's own reference, nothing else) 2.4 % at 0.8 m s.
#[test]
fn the_effectiveness_estimate_holds_the_half_thrust_step_within_the_overshoot_target() {
    let run = |enabled: bool| {
        let mut inp = inputs();
        inp.mpc.effectiveness.enabled = enabled;
        let cases = grid::cases(&inp, &["effectiveness-0.5".to_owned()]).unwrap();
        let opts = coupled_step_options(ControllerName::Mpc, 1);
        bench::run_cases(&inp, &cases, &opts)
            .unwrap()
            .remove(0)
            .metrics
    };
    let (fixed, adapted) = (run(false), run(true));
    let target = inputs().bench.targets.step_overshoot_pct;
    let (o_fixed, o_adapted) = (
        fixed.overshoot_max_pct.unwrap_or(f64::INFINITY),
        adapted.overshoot_max_pct.unwrap_or(f64::INFINITY),
    );
    assert!(
        o_adapted <= target && o_adapted < 0.5 * o_fixed,
        "{adapted:?} vs {fixed:?}"
    );
    assert!(adapted.iae < 0.6 * fixed.iae, "{adapted:?} vs {fixed:?}");
}

/// The PID's disturbance observer on the plants that answer harder than the model (SITL's physics, the
/// ×3 thrust plant, the Wu 2018 set with a third of set A's damping): the coupled step overshoots beyond
/// issue 10's 10 % with the pole-placement gains alone and within it with the observer, which makes the
/// plant look like its model. Both with the tables as they are (no effectiveness estimate, which also
/// takes the strong plants' step within the target: the next tests).
#[test]
fn the_pid_observer_holds_the_strong_plants_step_within_the_overshoot_target() {
    let run = |observer: bool| {
        let mut inp = inputs();
        inp.control.pid.effectiveness = false;
        if !observer {
            // without it surge and sway need their integrator back
            translation_loops_before_the_observer_took_the_integral(&mut inp);
            inp.control.pid.observer = PidObserver::off();
        }
        let points = ["sitl-like", "effectiveness-3", "wu2018"].map(str::to_owned);
        let cases = grid::cases(&inp, &points).unwrap();
        let opts = coupled_step_options(ControllerName::Pid, 2);
        bench::run_cases(&inp, &cases, &opts).unwrap()
    };
    let target = inputs().bench.targets.step_overshoot_pct;
    for (off, on) in run(false).iter().zip(&run(true)) {
        let point = on.grid_point.as_deref().unwrap_or("?");
        let (o_off, o_on) = (off.metrics.overshoot_max_pct, on.metrics.overshoot_max_pct);
        assert!(
            o_off.is_some_and(|o| o > target),
            "{point} without: {o_off:?}"
        );
        assert!(o_on.is_some_and(|o| o <= target), "{point} with: {o_on:?}");
        assert!(on.metrics.iae < off.metrics.iae, "{point}");
    }
}

/// The plants that answer the thrust more weakly than the model (half the thrust per newton, twice the
/// mass, SITL's quadratic thrust curve with its dead zone): placed on the quadratic drag's tangent at
/// 0.05 m/s, the PID's translation loops kept little damping at rest (set A's sway has no linear
/// damping) and the coupled step ended in slow cycles of 6-7 s at all three, the twice-as-heavy
/// vehicle taking 25 s to settle. Placed at rest, with the derivative term's velocity low-passed
/// (control.toml `velocity_filter_hz`), none cycles and the heavy one settles in well under 20 s.
/// Both with the tables as they are (no effectiveness estimate), the placement alone.
#[test]
fn the_pid_placed_at_rest_steps_on_the_weak_plants_without_a_limit_cycle() {
    let run = |earlier: bool| {
        let mut inp = inputs();
        inp.control.pid.effectiveness = false;
        if earlier {
            translation_loops_before_the_observer_took_the_integral(&mut inp);
            inp.control.pid.velocity_filter_hz = 0.0;
            if let Tuning::PolePlacement(spec) = &mut inp.control.pid.pole_placement.tuning {
                spec.linearisation_speed = Vector6::new(0.05, 0.05, 0.05, 0.0, 0.0, 0.1);
            }
        }
        let points = ["effectiveness-0.5", "mass-2", "quadratic-deadzone"].map(str::to_owned);
        let cases = grid::cases(&inp, &points).unwrap();
        let opts = coupled_step_options(ControllerName::Pid, 2);
        bench::run_cases(&inp, &cases, &opts).unwrap()
    };
    let (earlier, shipped) = (run(true), run(false));
    for (e, s) in earlier.iter().zip(&shipped) {
        let point = s.grid_point.as_deref().unwrap_or("?");
        assert!(e.metrics.limit_cycle, "{point} earlier: {:?}", e.metrics);
        assert!(!s.metrics.limit_cycle, "{point} shipped: {:?}", s.metrics);
        assert!(s.metrics.iae < e.metrics.iae, "{point}");
    }
    let settle = |r: &bench::Run| r.metrics.settle_2pct_s.unwrap_or(f64::INFINITY);
    assert!(settle(&earlier[1]) > 20.0, "{:?}", earlier[1].metrics);
    assert!(settle(&shipped[1]) < 15.0, "{:?}", shipped[1].metrics);
}

/// The PID's forces through the thrust-effectiveness estimate (control.toml `[pid] effectiveness`):
/// a plant answering half or three times the thrust the tables promise, or SITL's physics, flies the
/// coupled step like the model once the move has taught the factor. With the tables as they are the
/// half-thrust plant's step takes over 15 s to settle (19 s, overshooting 9 %; beyond 10 % before the
/// Coriolis feed-forward); through the estimate it settles within the 12 s target with a few per cent,
/// and every point tracks better.
#[test]
fn the_pid_through_the_effectiveness_estimate_steps_on_mismatched_thrust_like_the_model() {
    let run = |scaled: bool| {
        let mut inp = inputs();
        assert!(inp.mpc.effectiveness.enabled, "the shipped estimate is on");
        inp.control.pid.effectiveness = scaled;
        let points = ["effectiveness-0.5", "effectiveness-3", "sitl-like"].map(str::to_owned);
        let cases = grid::cases(&inp, &points).unwrap();
        let opts = coupled_step_options(ControllerName::Pid, 2);
        bench::run_cases(&inp, &cases, &opts).unwrap()
    };
    let target = inputs().bench.targets.step_overshoot_pct;
    let (tables, scaled) = (run(false), run(true));
    for (t, s) in tables.iter().zip(&scaled) {
        let point = s.grid_point.as_deref().unwrap_or("?");
        let o = s.metrics.overshoot_max_pct;
        assert!(o.is_some_and(|o| o <= target), "{point} scaled: {o:?}");
        assert!(
            s.metrics.iae < 0.8 * t.metrics.iae,
            "{point}: IAE {} scaled against {} with the tables",
            s.metrics.iae,
            t.metrics.iae
        );
    }
    let half = (&tables[0].metrics, &scaled[0].metrics);
    assert!(
        half.0.overshoot_max_pct > half.1.overshoot_max_pct,
        "{:?} vs {:?}",
        half.0,
        half.1
    );
    assert!(
        half.0.settle_2pct_s.is_some_and(|t| t > 15.0),
        "{:?}",
        half.0
    );
    assert!(
        half.1.settle_2pct_s.is_some_and(|t| t <= 12.0),
        "{:?}",
        half.1
    );
}

/// ArduSub SITL takes 25-40 ms from rovctl's command to its outputs (hil/command-latency.py), and the
/// MPC with R_Δ 0.2 and a yaw observer of gain 0.1 cycled in yaw there in three fresh runs of three
/// (200-404 µs/s). The sitl-like grid point carries 25 ms of that delay: it reproduces the cycle with
/// those weights, and the shipped ones (R_Δ 0.4, yaw observer 0.03) hold the point without one.
#[test]
fn the_shipped_mpc_holds_station_on_the_sitl_like_plant_with_its_command_delay() {
    let run = |earlier_weights: bool| {
        let mut inp = inputs();
        // Wall-clock deadline off: a loaded test machine would otherwise fall back to the PID.
        inp.mpc.time_budget_s = 1.0;
        // the weights alone: the oscillation guard would back the earlier ones' cycle off
        inp.mpc.effectiveness.chatter.enabled = false;
        if earlier_weights {
            inp.mpc.r_thrust_rate = 0.2;
            inp.mpc.observer.gain[5] = 0.1;
            inp.mpc.r_acceleration = Vector6::zeros();
            inp.mpc.effectiveness.learn = [true, false, true];
        }
        let cases = grid::cases(&inp, &["sitl-like".to_owned()]).unwrap();
        assert!(
            cases[0].settings.command_delay_s > 0.02,
            "sitl-like carries the delay"
        );
        let opts = scenario_options(ScenarioName::StationKeeping, ControllerName::Mpc, 1);
        bench::run_cases(&inp, &cases, &opts)
            .unwrap()
            .remove(0)
            .metrics
    };
    let (earlier, shipped) = (run(true), run(false));
    assert!(earlier.limit_cycle, "{earlier:?}");
    assert!(earlier.pwm_variation_us_s > 300.0, "{earlier:?}");
    assert!(!shipped.limit_cycle, "{shipped:?}");
    assert!(shipped.pwm_variation_us_s < 150.0, "{shipped:?}");
}

/// Gain and delay margins measured in closed loop (bench::margins). Priced per newton alone, a yaw
/// or roll acceleration costs the MPC 80x less than a surge acceleration (the Heavy's inertia is
/// 20 kg against 0.6 kg m², its moment arms 0.19-0.22 m), so its rotation loops were its fastest and
/// on a plant answering 3.5x the model's thrust it limit-cycled in yaw at 0.5 s; a delay of 100 ms
/// made it cycle too. With the weight on the acceleration the thrusters give the model (mpc.toml
/// `weights.acceleration`) both rungs hold.
#[test]
fn the_acceleration_weight_gives_the_mpc_gain_and_delay_margin() {
    let run = |weighted: bool| {
        let mut inp = inputs();
        inp.mpc.time_budget_s = 1.0;
        // the weights' own margins: the oscillation guard would back a cycle off
        inp.mpc.effectiveness.chatter.enabled = false;
        if !weighted {
            inp.mpc.r_acceleration = Vector6::zeros();
        }
        inp.bench.margins.gain_up = vec![3.5];
        inp.bench.margins.gain_down = vec![0.5];
        inp.bench.margins.delay_s = vec![0.1];
        let base = grid::cases(&inp, &["nominal".to_owned()])
            .unwrap()
            .remove(0);
        let opts = scenario_options(ScenarioName::StationKeeping, ControllerName::Mpc, 2);
        margins::measure(&inp, &base, &opts).unwrap()
    };
    let held = |m: &[margins::Margin], axis: margins::Axis| {
        m.iter().find(|x| x.axis == axis).unwrap().whole_ladder
    };
    let (unweighted, shipped) = (run(false), run(true));
    for axis in [margins::Axis::GainUp, margins::Axis::Delay] {
        assert!(!held(&unweighted, axis), "{axis:?} {unweighted:?}");
        assert!(held(&shipped, axis), "{axis:?} {shipped:?}");
    }
    let gain_up = &unweighted[0].rungs[0];
    assert_eq!(
        gain_up.limit_cycle_signal.as_deref(),
        Some("yaw"),
        "{gain_up:?}"
    );
    // both hold half the thrust
    assert!(held(&unweighted, margins::Axis::GainDown));
    assert!(held(&shipped, margins::Axis::GainDown));
}

/// Issue 10's targets, worst case over the grid, for the PID (the daemon's default): every point,
/// station keeping, coupled step and survey, seed 1. worst-corner (thrust ×3 on half the mass without
/// added mass, ×6-14 of the acceleration per newton the model expects, which no fixed gain set spans)
/// is held by the oscillation guard (next tests). The figures sit 10 % inside the targets or less
/// (README, robustness grid: at seed 4 worst-corner's station keeping varies by 53 µs/s and one step
/// settles at 12.0 s); a change that costs a point its margin shows here with the point and the metric
/// named.
#[test]
fn the_pid_meets_every_issue_10_target_over_the_grid() {
    let inp = inputs();
    let names: Vec<String> = grid::cases(&inp, &[])
        .unwrap()
        .iter()
        .filter_map(|c| c.name.clone())
        .collect();
    assert!(names.len() >= 16, "{names:?}");
    let cases = grid::cases(&inp, &names).unwrap();
    let opts = BenchOptions {
        scenarios: vec![
            ScenarioName::StationKeeping,
            ScenarioName::CoupledStep,
            ScenarioName::Survey,
        ],
        ..scenario_options(ScenarioName::StationKeeping, ControllerName::Pid, 2)
    };
    let runs = bench::run_cases(&inp, &cases, &opts).unwrap();
    assert_eq!(runs.len(), 3 * names.len());
    let worst = grid::worst_cases(&runs, &inp.bench.targets);
    let judged: Vec<&grid::Worst> = worst
        .iter()
        .filter(|w| w.controller == "pid" && w.target.is_some())
        .collect();
    // station keeping: PWM, reversals, position, yaw, limit cycle; step: PWM, settling, overshoot,
    // limit cycle; no divergence
    assert!(judged.len() >= 10, "{judged:?}");
    for w in judged {
        assert_eq!(
            w.pass,
            Some(true),
            "{} {}: {} at {} against {:?}",
            w.scenario,
            w.metric,
            w.value,
            w.grid_point,
            w.target
        );
    }
}

/// The disturbance observer is integral action of its own: an integrator beside it in surge and sway
/// learns the first excursion of a current switched on while the observer takes the force, then pushes
/// the vehicle back past the setpoint for the integral pole's time. Station keeping in the bench's
/// 0.3 m/s current, along the current: with the 0.2 ω_n integral pole back in surge and sway the
/// vehicle swings back 0.14 m past the setpoint at half thrust (0.055 m nominally); the shipped loops,
/// without it, less than half of that.
#[test]
fn without_an_integrator_beside_the_observer_a_current_switched_on_does_not_swing_back() {
    let run = |integrator: bool| {
        let mut inp = inputs();
        if integrator {
            if let Tuning::PolePlacement(spec) = &mut inp.control.pid.pole_placement.tuning {
                assert_eq!(spec.integral_pole_fraction[0], 0.0, "shipped without");
                spec.integral_pole_fraction[0] = 0.2;
                spec.integral_pole_fraction[1] = 0.2;
            }
        }
        let toward = inp.bench.station_keeping.current.toward_rad;
        let points = ["effectiveness-0.5", "nominal"].map(str::to_owned);
        let cases = grid::cases(&inp, &points).unwrap();
        let opts = scenario_options(ScenarioName::StationKeeping, ControllerName::Pid, 2);
        let runs = bench::run_cases(&inp, &cases, &opts).unwrap();
        runs.iter()
            .map(|r| {
                let t = &r.trace;
                let along: Vec<f64> = (0..t.t_s.len())
                    .take_while(|&i| t.t_s[i] <= 60.0)
                    .map(|i| {
                        let e = t.eta[i] - t.eta_ref[i];
                        e[0] * toward.cos() + e[1] * toward.sin()
                    })
                    .collect();
                let peak = (0..along.len())
                    .max_by(|&a, &b| along[a].total_cmp(&along[b]))
                    .unwrap();
                let back = -along[peak..].iter().copied().fold(f64::INFINITY, f64::min);
                (along[peak], back, r.metrics.rms_pos_m)
            })
            .collect::<Vec<_>>()
    };
    let (with, shipped) = (run(true), run(false));
    for (i, point) in ["effectiveness-0.5", "nominal"].iter().enumerate() {
        let (w, s) = (with[i], shipped[i]);
        assert!(
            w.0 > 0.05 && s.0 > 0.05,
            "{point}: the current pushes first"
        );
        assert!(w.1 > 0.04, "{point} with the integrator: back-swing {w:?}");
        assert!(s.1 < 0.5 * w.1, "{point}: back-swing {s:?} against {w:?}");
    }
    let target = inputs().bench.targets.station_rms_pos_m;
    assert!(shipped[0].2 <= target, "half thrust: {:?}", shipped[0]);
}

/// The oscillation guard (mpc.toml `[chatter]`, `src/control/chatter.rs`) on the grid's worst corner
/// (thrust ×3 on half the mass without added mass, ×6-14 of the acceleration per newton the model
/// expects): without it both controllers chatter in station keeping (the PID's roll at ~3 Hz and yaw
/// at ~2 Hz, above 300 µs/s of PWM variation, a limit cycle); with it each backs its chattering DOFs
/// off within seconds and holds the point without a limit cycle, the PID within issue 10's 50 µs/s.
/// On the nominal plant the PID's run is the same with the guard on or off (it never trips there).
#[test]
fn the_oscillation_guard_holds_the_worst_corner_without_chatter() {
    let run = |guard: bool, point: &str, controller: ControllerName| {
        let mut inp = inputs();
        assert!(inp.mpc.effectiveness.chatter.enabled, "shipped on");
        inp.mpc.effectiveness.chatter.enabled = guard;
        let cases = grid::cases(&inp, &[point.to_owned()]).unwrap();
        let opts = scenario_options(ScenarioName::StationKeeping, controller, 1);
        if controller == ControllerName::Mpc {
            // the wall-clock deadline would measure the machine's load
            inp.mpc.time_budget_s = 1.0;
        }
        bench::run_cases(&inp, &cases, &opts)
            .unwrap()
            .remove(0)
            .metrics
    };
    let target = inputs().bench.targets.station_pwm_variation_us_s;
    for controller in [ControllerName::Pid, ControllerName::Mpc] {
        let (off, on) = (
            run(false, "worst-corner", controller),
            run(true, "worst-corner", controller),
        );
        assert!(
            off.pwm_variation_us_s > 300.0,
            "{controller:?} off: {off:?}"
        );
        assert!(off.limit_cycle, "{controller:?} off: {off:?}");
        assert!(!on.limit_cycle, "{controller:?} on: {on:?}");
        let bound = if controller == ControllerName::Pid {
            target
        } else {
            2.0 * target
        };
        assert!(on.pwm_variation_us_s <= bound, "{controller:?} on: {on:?}");
        assert!(
            on.rms_pos_m <= off.rms_pos_m + 0.01,
            "{controller:?}: {on:?}"
        );
    }
    let (off, on) = (
        run(false, "nominal", ControllerName::Pid),
        run(true, "nominal", ControllerName::Pid),
    );
    assert_eq!(off.pwm_variation_us_s, on.pwm_variation_us_s);
    assert_eq!(off.rms_pos_m, on.rms_pos_m);
}

/// The Munk moment pitches a Heavy that moves forward and down at once: (Z_ẇ − X_u̇) u w in the
/// rotational part of C(ν)ν, against a righting moment of only W·BG ≈ 1.3 N m/rad. With the PID's
/// Coriolis feed-forward (control.toml `coriolis_feedforward`, the rotational part of C(ν)ν at the
/// measured velocity) the coupled step on the design plant keeps pitch within 4°; without it the PID's
/// pitch loop let the vehicle tilt 12.9°.
#[test]
fn the_pid_holds_the_vehicle_level_against_the_munk_moment_of_a_diving_move() {
    let max_pitch_deg = |coriolis: bool| {
        let mut inp = inputs();
        inp.control.pid.pole_placement.coriolis_feedforward = coriolis;
        let opts = coupled_step_options(ControllerName::Pid, 1);
        let run = bench::run(&inp, &opts).unwrap().remove(0);
        run.trace
            .eta
            .iter()
            .map(|eta| eta[4].abs().to_degrees())
            .fold(0.0, f64::max)
    };
    let (with, without) = (max_pitch_deg(true), max_pitch_deg(false));
    assert!(with < 4.0, "with the feed-forward: {with:.1} deg");
    assert!(without > 8.0, "without: {without:.1} deg");
}
