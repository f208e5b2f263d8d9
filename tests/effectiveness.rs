//! The online thrust-effectiveness estimate (control::effectiveness) against plants whose thrust per
//! newton is known: the design model itself with its thrusters scaled per DOF, driven by a velocity
//! loop that follows a moving reference. The true factors are the plant's; nothing is taken from the
//! estimator's own output.

use nalgebra::{Vector3, Vector6};
use rand::rngs::StdRng;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use rovctl::actuation::{Allocator, Matrix6x8, Matrix8x6, Vector8};
use rovctl::config;
use rovctl::control::effectiveness::{Effectiveness, EffectivenessSettings};
use rovctl::model::{self, Environment, Integrator, State, Vehicle};

const DT_S: f64 = 0.05;
const LAG_S: f64 = 0.15;

fn design() -> (Vehicle, Allocator) {
    let vehicle = config::vehicle::load_vehicle(None).expect("vehicle");
    let allocator = config::actuation::load(None)
        .expect("thrusters")
        .build()
        .expect("actuation")
        .allocator;
    (vehicle, allocator)
}

/// B⁺ = Bᵀ(BBᵀ)⁻¹, computed here rather than taken from the allocator the estimate uses.
fn pinv(b: &Matrix6x8) -> Matrix8x6 {
    b.transpose() * (b * b.transpose()).try_inverse().expect("full rank")
}

/// What a run feeds the estimate and what the plant does.
struct Run {
    /// The plant's thrust per newton of the model, per wrench DOF.
    kappa: Vector6<f64>,
    /// The reference's body velocity at t (its motion is the estimate's only teacher).
    nu_ref: fn(f64) -> Vector6<f64>,
    /// A current (NED, m/s) switched on at t = 0.
    current_ned: Vector3<f64>,
    duration_s: f64,
}

/// A velocity loop on the design model's inverse dynamics through the estimate's scaling, against
/// the scaled plant with a first-order thrust lag and σ 5 mm/s of velocity noise on the estimate.
fn fly(run: &Run) -> Effectiveness {
    fly_with(run, EffectivenessSettings::default())
}

fn fly_with(run: &Run, settings: EffectivenessSettings) -> Effectiveness {
    fly_on(run, settings, &design().0)
}

/// [`fly_with`] against `plant` instead of the design model (the loop and the estimate keep the
/// design model).
fn fly_on(run: &Run, settings: EffectivenessSettings, plant: &Vehicle) -> Effectiveness {
    // The estimate alone: this loop feeds the noise unfiltered through a gain of 20 in every DOF, so
    // its rotation wrench flips sign each sample beyond the oscillation guard's bands, which would
    // then divide by its own factor (src/control/chatter.rs; the loops the daemon flies filter it).
    let mut settings = settings;
    settings.chatter.enabled = false;
    let (vehicle, allocator) = design();
    let (b, b_pinv) = (allocator.b, pinv(&allocator.b));
    let mut est = Effectiveness::new(settings, &vehicle, &allocator, LAG_S, DT_S);
    let mut rng = StdRng::seed_from_u64(3);
    let noise = Normal::new(0.0, 0.005).expect("σ");
    let mut x = model::state(
        &Vector6::zeros(),
        &Vector6::new(0.0, 0.0, 2.0, 0.0, 0.0, 0.0),
    );
    let mut delivered = Vector8::zeros();
    let alpha = 1.0 - (-DT_S / LAG_S).exp();
    let n = (run.duration_s / DT_S) as usize;
    for k in 0..n {
        let t = k as f64 * DT_S;
        let nu_ref = (run.nu_ref)(t);
        let a_ref = ((run.nu_ref)(t + DT_S) - nu_ref) / DT_S;
        let mut x_hat: State = x;
        for i in 0..6 {
            x_hat[i] += noise.sample(&mut rng);
        }
        let nu = model::nu(&x_hat);
        let tau = vehicle.m * a_ref + Vector6::from_element(20.0).component_mul(&(nu_ref - nu));
        let forces = b_pinv * tau;
        let table = est.table_forces(&forces);
        est.update(&x_hat, &nu_ref, &table);
        delivered += (table - delivered) * alpha;
        let env = Environment {
            nu_c: model::current_body(&model::eta(&x), &run.current_ned),
            tau_ext: Vector6::zeros(),
        };
        let tau_plant = run.kappa.component_mul(&(b * delivered));
        x = plant.step(&x, &tau_plant, &env, DT_S, Integrator::Rk4);
    }
    est
}

fn weave(t: f64) -> Vector6<f64> {
    Vector6::new(
        0.3 * (0.5 * t).sin(),
        0.2 * (0.7 * t).sin(),
        0.1 * (0.9 * t).sin(),
        0.0,
        0.0,
        0.3 * (0.6 * t).sin(),
    )
}

/// Rest-to-rest moves as the reference generator plans them: 2 m at 0.3 m/s with 0.15 m/s² in surge
/// and heave at once, 3 s at rest, then back (period 2 × 16.33 s).
fn moves(t: f64) -> Vector6<f64> {
    let (v_max, a_max, rest_s) = (0.3, 0.15, 3.0);
    let ramp_s = v_max / a_max;
    let cruise_s = 2.0 / v_max - ramp_s;
    let leg_s = 2.0 * ramp_s + cruise_s + rest_s;
    let tl = t % leg_s;
    let speed = if tl < ramp_s {
        a_max * tl
    } else if tl < ramp_s + cruise_s {
        v_max
    } else if tl < 2.0 * ramp_s + cruise_s {
        v_max - a_max * (tl - ramp_s - cruise_s)
    } else {
        0.0
    };
    let sign = if (t / leg_s) as usize % 2 == 0 {
        1.0
    } else {
        -1.0
    };
    Vector6::new(sign * speed, 0.0, sign * speed, 0.0, 0.0, 0.0)
}

fn still(_t: f64) -> Vector6<f64> {
    Vector6::zeros()
}

/// Within 20 %: the weave's sinusoids (0.5-0.9 rad/s) sit near the 1 s high-pass's corner, which
/// passes half their power, so the ridge towards 1 weighs about twice what it did under 2 s (heave's 3
/// reads 2.51, 2.68 under 2 s); forgetting over 30 s of excited steps, a longer run does not close it.
#[test]
fn a_weaving_reference_recovers_each_groups_thrust_per_newton() {
    for truth in [
        Vector6::new(2.5, 2.5, 0.6, 1.0, 1.0, 2.0),
        Vector6::new(0.5, 0.5, 3.0, 1.0, 1.0, 0.7),
    ] {
        let k = fly(&Run {
            kappa: truth,
            nu_ref: weave,
            current_ned: Vector3::zeros(),
            duration_s: 90.0,
        })
        .kappa();
        for (g, dof) in [(0, 0), (1, 2), (2, 5)] {
            let rel = k[g] / truth[dof] - 1.0;
            assert!(rel.abs() < 0.2, "group {g}: κ̂ {k:?} against {truth}");
        }
    }
}

#[test]
fn the_design_plant_stays_at_one() {
    let k = fly(&Run {
        kappa: Vector6::repeat(1.0),
        nu_ref: weave,
        current_ned: Vector3::zeros(),
        duration_s: 90.0,
    })
    .kappa();
    assert!(k.iter().all(|k| (k - 1.0).abs() < 0.1), "{k:?}");
}

/// The design vehicle with a fifth of its drag (the Wu 2018 set against set A has 0.2-0.3 of its
/// drag at these speeds; ArduSub SITL about a third) and thrusters exactly as the tables say.
fn low_drag_plant() -> Vehicle {
    let mut params = design().0.params.clone();
    params.d_lin *= 0.2;
    params.d_quad *= 0.2;
    Vehicle::new(params).expect("vehicle")
}

/// Drag the model over-rates is no thrust: over rest-to-rest moves it grows with the speed, i.e.
/// with the integral of the reference's acceleration, so what of it the high-pass lets through
/// correlates with the instrument. A high-pass shorter than the moves' 2 s ramps (1 s) keeps κ̂
/// near the true 1 (1.11, 1.12); at 2 s the same plant read as 1.32 / 1.27× the thrust, and the bench's coupled step on
/// the Wu 2018 plant settled 2 s later (README, robustness grid).
#[test]
fn a_plant_that_drags_less_than_the_model_does_not_read_as_stronger_thrust() {
    let run = Run {
        kappa: Vector6::repeat(1.0),
        nu_ref: moves,
        current_ned: Vector3::zeros(),
        duration_s: 120.0,
    };
    let plant = low_drag_plant();
    let settings = |highpass_s| EffectivenessSettings {
        highpass_s,
        learn: [true, true, false],
        ..EffectivenessSettings::default()
    };
    let short = fly_on(&run, settings(1.0), &plant).kappa();
    let long = fly_on(&run, settings(2.0), &plant).kappa();
    assert!(
        short[..2].iter().all(|k| (k - 1.0).abs() < 0.15),
        "high-pass 1 s: {short:?}"
    );
    assert!(
        long[..2].iter().all(|k| *k > 1.25),
        "high-pass 2 s: {long:?}"
    );
}

/// The failure that shaped the instrument: regressing on the thrust itself, a current switched on
/// while holding still pushed κ̂ to 0.67 on a plant of κ = 3 (the thrust rises against the drift it
/// is pushed by). With the reference as the instrument, holding teaches nothing.
#[test]
fn holding_still_in_a_current_teaches_nothing() {
    let k = fly(&Run {
        kappa: Vector6::new(3.0, 3.0, 3.0, 1.0, 1.0, 3.0),
        nu_ref: still,
        current_ned: Vector3::new(0.3, 0.1, 0.0),
        duration_s: 60.0,
    })
    .kappa();
    assert_eq!(k, [1.0; 3]);
}

/// `initial` (what an earlier session or `rovctl identify` found) is where the estimate starts and
/// what it keeps while nothing excites it; a weaving reference on a plant that differs from it still
/// moves the estimate to the plant's factors.
#[test]
fn an_initial_factor_is_kept_holding_still_and_corrected_by_excitation() {
    let settings = EffectivenessSettings {
        initial: [2.0, 3.0, 0.5],
        ..EffectivenessSettings::default()
    };
    let held = fly_with(
        &Run {
            kappa: Vector6::new(2.0, 2.0, 3.0, 1.0, 1.0, 0.5),
            nu_ref: still,
            current_ned: Vector3::new(0.3, 0.1, 0.0),
            duration_s: 30.0,
        },
        settings,
    )
    .kappa();
    assert_eq!(held, [2.0, 3.0, 0.5]);
    let learnt = fly_with(
        &Run {
            kappa: Vector6::repeat(1.0),
            nu_ref: weave,
            current_ned: Vector3::zeros(),
            duration_s: 90.0,
        },
        settings,
    )
    .kappa();
    // At least 85 % of the way from the prior to the plant's 1 in every group.
    let prior = settings.initial;
    assert!(
        (0..3).all(|g| (learnt[g] - 1.0).abs() < 0.15 * (prior[g] - 1.0).abs()),
        "a prior of [2, 3, 0.5] on the design plant: {learnt:?}"
    );
}

/// A group that does not learn keeps its `initial` factor however much the others are excited.
#[test]
fn a_group_that_does_not_learn_keeps_its_initial_factor() {
    let settings = EffectivenessSettings {
        learn: [true, true, false],
        initial: [1.0, 1.0, 1.2],
        ..EffectivenessSettings::default()
    };
    let k = fly_with(
        &Run {
            kappa: Vector6::new(2.5, 2.5, 0.6, 1.0, 1.0, 2.0),
            nu_ref: weave,
            current_ned: Vector3::zeros(),
            duration_s: 90.0,
        },
        settings,
    )
    .kappa();
    assert_eq!(k[2], 1.2, "{k:?}");
    assert!((k[0] / 2.5 - 1.0).abs() < 0.15, "{k:?}");
    assert!((k[1] / 0.6 - 1.0).abs() < 0.15, "{k:?}");
}

#[test]
fn table_forces_scale_the_wrench_and_keep_the_null_space() {
    let b = design().1.b;
    let b_pinv = pinv(&b);
    // Teach it something first.
    let est = fly(&Run {
        kappa: Vector6::new(2.0, 2.0, 0.5, 1.0, 1.0, 1.5),
        nu_ref: weave,
        current_ned: Vector3::zeros(),
        duration_s: 60.0,
    });
    let k = est.kappa();
    assert!(k.iter().any(|k| (k - 1.0).abs() > 0.2), "learnt {k:?}");
    let kappa_dof = Vector6::new(k[0], k[0], k[1], 1.0, 1.0, k[2]);
    let f = Vector8::from_fn(|i, _| (i as f64 * 1.7).sin() * 10.0 + 2.0);
    let table = est.table_forces(&f);
    // B f_table = diag(κ̂)⁻¹ B f: the plant's κ B f_table gives back the model's wrench.
    let expected = (b * f).component_div(&kappa_dof);
    assert!(
        ((b * table) - expected).norm() < 1e-9,
        "{}",
        (b * table) - expected
    );
    // The null-space part (the thrust bias lives there) is untouched.
    let null = |v: &Vector8| v - b_pinv * (b * v);
    assert!((null(&table) - null(&f)).norm() < 1e-9);
}

#[test]
fn non_finite_input_changes_nothing() {
    let (vehicle, allocator) = design();
    let mut est = Effectiveness::new(
        EffectivenessSettings::default(),
        &vehicle,
        &allocator,
        LAG_S,
        DT_S,
    );
    let mut x = State::zeros();
    x[0] = f64::NAN;
    est.update(&x, &weave(1.0), &Vector8::repeat(5.0));
    est.update(
        &State::zeros(),
        &Vector6::repeat(f64::INFINITY),
        &Vector8::repeat(5.0),
    );
    assert_eq!(est.kappa(), [1.0; 3]);
}
