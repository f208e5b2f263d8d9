//! Thrust biasing (src/actuation/bias.rs): null directions from the geometry, the wrench unchanged,
//! each thruster of a quiet group kept on one side of the dead band, a thruster loaded near the
//! crossing kept off it, one reversal per crossing demand, continuity, limits, config.
//!
//! The expected null directions are derived by hand from the thruster table in config/thrusters.toml
//! (the Vectored_6DOF frame): the four horizontals pushing equally cancel in X (−1 −1 +1 +1), Y
//! (+1 −1 +1 −1), N (+1 −1 −1 +1), K and M; the verticals as (+1, −1, −1, +1) cancel in Z, in K
//! (y = +, −, +, −) and in M (x = +, +, −, −).

mod common;

use common::shipped_chain;
use nalgebra::Vector6;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rovctl::actuation::{BiasSettings, ThrustBias, Vector8, NEUTRAL_PWM_US};
use rovctl::config::{actuation, Document, Origin};
use std::path::PathBuf;

/// A thruster's side of neutral with the ±25 µs band (the SITL bench's reversal rule): +1, −1, or 0.
fn side(pwm_us: u16) -> i8 {
    if pwm_us > NEUTRAL_PWM_US + 25 {
        1
    } else if pwm_us < NEUTRAL_PWM_US - 25 {
        -1
    } else {
        0
    }
}

#[test]
fn shipped_geometry_gives_one_null_direction_per_thruster_group() {
    let chain = shipped_chain();
    let dirs = chain.bias.directions();
    assert_eq!(dirs.len(), 2, "one direction per group");
    let horizontal = Vector8::from_column_slice(&[0.5, 0.5, 0.5, 0.5, 0.0, 0.0, 0.0, 0.0]);
    let vertical = Vector8::from_column_slice(&[0.0, 0.0, 0.0, 0.0, 0.5, -0.5, -0.5, 0.5]);
    for expected in [vertical, horizontal] {
        let found = dirs
            .iter()
            .any(|n| (n - expected).amax() < 1e-9 || (n + expected).amax() < 1e-9);
        assert!(found, "{expected:?} not among {dirs:?}");
    }
    for n in dirs {
        assert!((chain.allocator.b * n).amax() < 1e-12, "B n = 0");
    }
}

#[test]
fn bias_keeps_the_wrench_and_the_limits() {
    let mut chain = shipped_chain();
    let limits = chain.limits(16.0);
    let mut rng = StdRng::seed_from_u64(7);
    for _ in 0..2000 {
        let scale = [0.5, 5.0, 60.0][rng.random_range(0..3)];
        let tau = Vector6::from_fn(|i, _| {
            let s = if i < 3 { scale } else { scale / 5.0 };
            rng.random_range(-s..s)
        });
        let f = chain.allocator.allocate(&tau, &limits).forces_n;
        let g = chain.bias.apply(&f, &limits);
        assert!(
            (chain.allocator.b * (g - f)).amax() < 1e-9,
            "wrench changed by the bias"
        );
        for i in 0..8 {
            assert!(g[i] <= limits.max_forward_n + 1e-9 && g[i] >= limits.max_reverse_n - 1e-9);
        }
    }
}

#[test]
fn quiet_groups_keep_every_thruster_off_the_dead_band_with_one_sign() {
    // Station keeping in still water: a wrench of a few hundredths of a newton with noise. Unbiased,
    // the thrusters jump across the dead band on every sign change; biased, none ever changes side.
    let mut chain = shipped_chain();
    let v = 12.0;
    let limits = chain.limits(v);
    let min_force = chain.bias.settings().min_force_n;
    assert!(min_force > 0.0, "the shipped thrusters.toml biases");
    let mut rng = StdRng::seed_from_u64(11);
    let mut last_biased = [0i8; 8];
    let mut last_plain = [0i8; 8];
    let (mut reversals_biased, mut reversals_plain) = (0, 0);
    for k in 0..2000 {
        let tau = Vector6::from_fn(|i, _| {
            let s = if i < 3 { 0.3 } else { 0.05 };
            rng.random_range(-s..s)
        });
        let f = chain.allocator.allocate(&tau, &limits).forces_n;
        let g = chain.bias.clone().apply(&f, &limits);
        let biased = chain.pwm_for_forces(&f, v);
        let plain = chain.curves.at_voltage(v);
        for i in 0..8 {
            assert!(g[i].abs() >= min_force - 1e-9, "thruster {i}: {}", g[i]);
            let sb = side(biased[i]);
            let sp = side(plain.pwm_us(f[i]));
            assert_ne!(sb, 0, "biased thruster {i} in the dead band at step {k}");
            if k > 0 && sb != last_biased[i] {
                reversals_biased += 1;
            }
            if k > 0 && sp != 0 && last_plain[i] != 0 && sp != last_plain[i] {
                reversals_plain += 1;
            }
            last_biased[i] = sb;
            if sp != 0 {
                last_plain[i] = sp;
            }
        }
    }
    assert_eq!(reversals_biased, 0);
    assert!(
        reversals_plain > 1000,
        "the unbiased chain should reverse often: {reversals_plain}"
    );
}

#[test]
fn bias_is_continuous_in_the_forces_while_no_thruster_changes_side() {
    // Between side changes c(f) is a clamp of a max of affine functions: a small change of f moves
    // the output by at most (1 + max|n| / min|n|) times as much per group (here both groups have
    // |n_i| = ½: factor 2).
    let chain = shipped_chain();
    let limits = chain.limits(16.0);
    let mut rng = StdRng::seed_from_u64(3);
    let mut same_sides = 0;
    for _ in 0..2000 {
        let f = Vector8::from_fn(|_, _| rng.random_range(-4.0..4.0));
        let df = Vector8::from_fn(|_, _| rng.random_range(-1e-3..1e-3));
        let mut bias = chain.bias.clone();
        let a = bias.apply(&f, &limits);
        let sides = *bias.sides();
        let b = bias.apply(&(f + df), &limits);
        if *bias.sides() == sides {
            same_sides += 1;
            assert!((b - a).amax() <= 2.0 * df.amax() * 4.0 + 1e-12);
        }
    }
    assert!(same_sides > 1900, "{same_sides} of 2000 kept their sides");
}

/// Reversals of each thruster's biased force over a sequence of demands, counted on the PWM with the
/// ±25 µs band, and the same for the plain (unbiased) forces.
fn reversals(forces: impl Iterator<Item = Vector8>) -> ([usize; 8], [usize; 8]) {
    let mut chain = shipped_chain();
    let v = 16.0;
    let curves = shipped_chain().curves;
    let plain = curves.at_voltage(v);
    let (mut biased_n, mut plain_n) = ([0; 8], [0; 8]);
    let (mut last_b, mut last_p) = ([0i8; 8], [0i8; 8]);
    for f in forces {
        let pwm = chain.pwm_for_forces(&f, v);
        for i in 0..8 {
            for (s, last, n) in [
                (side(pwm[i]), &mut last_b[i], &mut biased_n[i]),
                (side(plain.pwm_us(f[i])), &mut last_p[i], &mut plain_n[i]),
            ] {
                if s != 0 {
                    if *last != 0 && s != *last {
                        *n += 1;
                    }
                    *last = s;
                }
            }
        }
    }
    (biased_n, plain_n)
}

#[test]
fn a_thruster_loaded_near_the_crossing_is_not_parked_on_the_dead_band() {
    // Station keeping on a light plant in a current (the robustness grid's mass-0.5-no-added-mass):
    // the verticals hold a trim moment, (−2.3, −2.2, 1.6, 2.4) N, with ±0.8 N of noise. None of them
    // comes near zero, so the plain chain never reverses; a preload faded out beyond its cap put the
    // first one at ~0 N, where it crossed the dead band ~0.5 times a second. Biased, no thruster may
    // reverse more than once (the one change from the pattern's sides at the start).
    let mut rng = StdRng::seed_from_u64(5);
    let trim = [0.0, 0.0, 0.0, 0.0, -2.3, -2.2, 1.6, 2.4];
    // The horizontals are idle (exactly zero: neutral).
    let forces = (0..2000).map(|_| {
        Vector8::from_fn(|i, _| {
            if i < 4 {
                0.0
            } else {
                trim[i] + rng.random_range(-0.8..0.8)
            }
        })
    });
    let (biased, plain) = reversals(forces);
    assert_eq!(plain, [0; 8], "the demand itself never crosses zero");
    for (i, n) in biased.iter().enumerate() {
        assert!(*n <= 1, "thruster {i} reversed {n} times: {biased:?}");
    }
}

#[test]
fn a_demand_that_crosses_zero_reverses_each_thruster_once() {
    // Heave ramped from −10 to +10 N over 100 s at 20 Hz with ±0.4 N of noise on every force: each
    // vertical must change direction once (the demand does), and noise must not add crossings. The
    // plain chain crosses back and forth while each force passes zero.
    let chain = shipped_chain();
    let limits = chain.limits(16.0);
    let mut rng = StdRng::seed_from_u64(9);
    let forces = (0..2000).map(|k| {
        let heave_n = -10.0 + 20.0 * k as f64 / 1999.0;
        let tau = Vector6::new(0.0, 0.0, heave_n, 0.0, 0.0, 0.0);
        let f = chain.allocator.allocate(&tau, &limits).forces_n;
        f + Vector8::from_fn(|_, _| rng.random_range(-0.4..0.4))
    });
    let (biased, plain) = reversals(forces.collect::<Vec<_>>().into_iter());
    for i in 4..8 {
        assert!(
            plain[i] > 3,
            "the plain vertical {i} should chatter: {plain:?}"
        );
        assert!(
            biased[i] <= 1,
            "vertical {i} reversed {} times: {biased:?}",
            biased[i]
        );
    }
}

#[test]
fn a_large_demand_is_not_fought() {
    // Up to 40 N of heave: the preload never exceeds
    // max_preload_n per thruster, and far beyond the cap it is gone (the plain allocation: every vertical
    // pushes the same way).
    let mut chain = shipped_chain();
    let limits = chain.limits(16.0);
    let cap = chain.bias.settings().max_preload_n;
    for heave_n in [5.0, 10.0, 20.0, 40.0] {
        let tau = Vector6::new(0.0, 0.0, heave_n, 0.0, 0.0, 0.0);
        let f = chain.allocator.allocate(&tau, &limits).forces_n;
        let g = chain.bias.apply(&f, &limits);
        assert!((g - f).amax() <= cap + 1e-9);
        if heave_n >= 20.0 {
            let vertical_preload = (4..8).map(|i| (g[i] - f[i]).abs()).fold(0.0, f64::max);
            assert!(
                vertical_preload < 1e-12,
                "{heave_n} N: the verticals' preload should have faded"
            );
            for i in 4..8 {
                assert!(g[i] > 0.0, "vertical {i} pushes down: {}", g[i]);
            }
        }
    }
}

#[test]
fn a_thruster_loaded_the_other_way_keeps_its_force() {
    // Station keeping in a current: two horizontals pull 4 N backwards, two push 4 N. The needed
    // preload (4.8 N per thruster) is beyond the cap, so the backward pair must not be pushed next to
    // the dead band: each keeps at least 2 N of its own direction.
    let mut chain = shipped_chain();
    let limits = chain.limits(16.0);
    let f = Vector8::from_column_slice(&[4.0, -4.0, 4.0, -4.0, 0.0, 0.0, 0.0, 0.0]);
    let tau = chain.allocator.b * f;
    let f = chain.allocator.allocate(&tau, &limits).forces_n;
    let g = chain.bias.apply(&f, &limits);
    for i in 0..4 {
        assert!(
            g[i].abs() >= 2.0 && g[i].signum() == f[i].signum(),
            "{i}: {} -> {}",
            f[i],
            g[i]
        );
    }
}

#[test]
fn off_means_unchanged() {
    let chain = shipped_chain();
    let mut off = ThrustBias::new(&chain.allocator.b, &[false; 8], BiasSettings::OFF);
    let f = Vector8::from_fn(|i, _| i as f64 * 0.1 - 0.3);
    assert_eq!(off.apply(&f, &chain.limits(16.0)), f);
}

#[test]
fn bias_settings_out_of_range_name_the_field() {
    let shipped = include_str!("../config/thrusters.toml");
    let text: String = shipped
        .lines()
        .map(|l| {
            if l.starts_with("min_force_n = ") {
                "min_force_n = 12.0"
            } else {
                l
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    assert_ne!(
        text.trim_end(),
        shipped.trim_end(),
        "the shipped file sets min_force_n"
    );
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/variant.toml");
    let err = actuation::resolve(&Document {
        origin: Origin::File(path),
        text,
    })
    .unwrap_err();
    assert_eq!(err.field, "bias.min_force_n");
    assert!(err.message.contains("[0, 10]"), "{err}");
}
