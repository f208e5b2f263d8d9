//! Thruster geometry, the thruster matrix B, the shipped configuration and its validation, and the whole
//! τ → PWM[8] chain.
//!
//! References: the design note's eq. (21) (B of the Heavy with the horizontals' z offset dropped) and
//! ArduSub's Vectored_6DOF mixing-factor table (AP_Motors6DOF), both typed in here as published.

mod common;

use common::shipped_actuation as shipped;
use nalgebra::{Vector3, Vector6};
use rovctl::actuation::{
    thruster_matrix, Actuation, Strategy, ThrusterGeometry, Vector8, NEUTRAL_PWM_US, PWM_MAX_US,
    PWM_MIN_US,
};
use rovctl::config::{actuation, ConfigError, Document, Origin};
use std::path::PathBuf;

const SHIPPED: &str = include_str!("../config/thrusters.toml");

/// A variant of the shipped file, "located" in config/ so its relative table paths resolve.
fn variant(text: &str) -> Result<actuation::ActuationConfig, ConfigError> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/variant.toml");
    actuation::resolve(&Document {
        origin: Origin::File(path),
        text: text.to_owned(),
    })
}

fn replace_once(text: &str, from: &str, to: &str) -> String {
    assert_eq!(text.matches(from).count(), 1, "{from:?} must occur once");
    text.replacen(from, to, 1)
}

/// Design note eq. (21), as published (its column order and sign convention, 4 decimals).
#[allow(clippy::approx_constant)]
const DESIGN_NOTE_B: [[f64; 8]; 6] = [
    [0.7071, 0.7071, -0.7071, -0.7071, 0.0, 0.0, 0.0, 0.0],
    [-0.7071, 0.7071, -0.7071, 0.7071, 0.0, 0.0, 0.0, 0.0],
    [0.0, 0.0, 0.0, 0.0, -1.0, -1.0, -1.0, -1.0],
    [0.0, 0.0, 0.0, 0.0, 0.2180, 0.2180, -0.2180, -0.2180],
    [0.0, 0.0, 0.0, 0.0, 0.1200, -0.1200, 0.1200, -0.1200],
    [-0.1888, 0.1888, 0.1888, -0.1888, 0.0, 0.0, 0.0, 0.0],
];

#[test]
fn b_with_horizontal_z_offset_zero_equals_design_note_eq21() {
    let mut geometry = shipped().geometry;
    for t in geometry.thrusters.iter_mut().filter(|t| t.channel <= 4) {
        t.position_m.z = 0.0;
    }
    let b = thruster_matrix(&geometry);
    // Channel k ↔ design-note column: the same corner (FR, FL, RR, RL horizontals; FR, FL, RR, RL
    // verticals), with the opposite positive direction (ArduSub's convention, see thrusters.toml).
    let column_of_channel = [0, 1, 2, 3, 6, 4, 7, 5];
    for (k, &c) in column_of_channel.iter().enumerate() {
        for row in 0..6 {
            let expected = -DESIGN_NOTE_B[row][c];
            assert!(
                (b[(row, k)] - expected).abs() < 1e-4,
                "B[{row},{k}] = {} but eq. 21 column {} gives {expected}",
                b[(row, k)],
                c + 1
            );
        }
    }
}

#[test]
fn b_keeps_horizontal_roll_and_pitch_arms_from_the_z_offset() {
    // r × d with r_z = 0.085 m and |d_x| = |d_y| = 1/√2: |K| = |M| = 0.085/√2 = 0.0601 (Wu's ±0.06).
    let b = shipped().thruster_matrix();
    for k in 0..4 {
        assert!((b[(3, k)].abs() - 0.085 / 2f64.sqrt()).abs() < 1e-12);
        assert!((b[(4, k)].abs() - 0.085 / 2f64.sqrt()).abs() < 1e-12);
    }
}

/// ArduSub AP_Motors6DOF, Vectored_6DOF: (roll, pitch, yaw, throttle, forward, lateral) per motor.
const ARDUSUB_FACTORS: [[f64; 6]; 8] = [
    [0.0, 0.0, 1.0, 0.0, -1.0, 1.0],
    [0.0, 0.0, -1.0, 0.0, -1.0, -1.0],
    [0.0, 0.0, -1.0, 0.0, 1.0, 1.0],
    [0.0, 0.0, 1.0, 0.0, 1.0, -1.0],
    [1.0, -1.0, 0.0, -1.0, 0.0, 0.0],
    [-1.0, -1.0, 0.0, -1.0, 0.0, 0.0],
    [1.0, 1.0, 0.0, -1.0, 0.0, 0.0],
    [-1.0, 1.0, 0.0, -1.0, 0.0, 0.0],
];

#[test]
fn b_has_the_sign_pattern_of_ardusub_mixing_factors() {
    // ArduSub's axes: forward = +X, lateral = +Y, throttle = up = −Z, roll = +K, pitch = +M,
    // yaw = +N. A motor's factor on an axis says which way a positive command on that axis drives
    // the motor, so it must have the sign of that motor's contribution to the axis in B.
    let b = shipped().thruster_matrix();
    for (k, f) in ARDUSUB_FACTORS.iter().enumerate() {
        let [roll, pitch, yaw, throttle, forward, lateral] = *f;
        let pairs = [
            (forward, b[(0, k)]),
            (lateral, b[(1, k)]),
            (throttle, -b[(2, k)]),
            (roll, b[(3, k)]),
            (pitch, b[(4, k)]),
            (yaw, b[(5, k)]),
        ];
        for (axis, (factor, entry)) in pairs.iter().enumerate() {
            if *factor != 0.0 {
                assert_eq!(
                    factor.signum(),
                    entry.signum(),
                    "motor {} axis {axis}: factor {factor}, B entry {entry}",
                    k + 1
                );
            } else if axis != 3 && axis != 4 {
                // Roll and pitch of the horizontals come from the 0.085 m z offset, which ArduSub's
                // mixer ignores; every other zero factor is a zero in B.
                assert!(entry.abs() < 1e-12, "motor {} axis {axis}: {entry}", k + 1);
            }
        }
    }
}

#[test]
fn shipped_config_is_channel_ordered_and_constrained_by_default() {
    let cfg = shipped();
    let channels: Vec<u8> = cfg.geometry.thrusters.iter().map(|t| t.channel).collect();
    assert_eq!(channels, (1..=8).collect::<Vec<u8>>());
    assert_eq!(cfg.strategy, Strategy::Constrained);
    assert_eq!(
        cfg.curves.voltages_v(),
        &[10.0, 12.0, 14.0, 16.0, 18.0, 20.0]
    );
    // The file on disk and the embedded copy are the same document.
    let on_disk = actuation::load(Some(
        &PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/thrusters.toml"),
    ))
    .unwrap();
    assert_eq!(on_disk.geometry, cfg.geometry);
}

#[test]
fn a_file_without_t200_section_uses_the_shipped_tables() {
    let start = SHIPPED.find("[t200]").unwrap();
    let cfg = variant(&SHIPPED[..start]).unwrap();
    assert_eq!(cfg.curves.voltages_v(), shipped().curves.voltages_v());
    assert_eq!(
        cfg.curves.force_n(1700.0, 16.0),
        shipped().curves.force_n(1700.0, 16.0)
    );
}

/// The error must name `field` and contain `needle` (the allowed range or the rule).
fn assert_rejected(text: &str, field: &str, needle: &str) {
    let err = variant(text).expect_err("variant must be rejected");
    let message = err.to_string();
    assert!(err.field.contains(field), "field {:?} in {message}", field);
    assert!(message.contains(needle), "{needle:?} in {message}");
}

#[test]
fn unknown_field_is_rejected_with_its_line() {
    let text = replace_once(SHIPPED, "channel = 3\n", "channel = 3\nchanel = 3\n");
    let err = variant(&text).unwrap_err();
    assert!(err.field.starts_with("line "), "{err}");
    assert!(err.message.contains("chanel"), "{err}");
}

#[test]
fn missing_thruster_is_rejected() {
    let start = SHIPPED
        .find("[[thrusters]]\nname = \"rear_left_vertical\"")
        .unwrap();
    let end = SHIPPED.find("[t200]").unwrap();
    let text = format!("{}{}", &SHIPPED[..start], &SHIPPED[end..]);
    assert_rejected(&text, "thrusters", "need exactly 8");
    assert_rejected(&text, "thrusters", "no thruster on channel 8");
}

#[test]
fn missing_field_of_a_thruster_is_rejected() {
    let text = replace_once(SHIPPED, "position_m = [0.120, 0.218, 0.0]\n", "");
    let err = variant(&text).unwrap_err();
    assert!(err.message.contains("position_m"), "{err}");
}

#[test]
fn duplicate_channel_is_rejected() {
    let text = replace_once(SHIPPED, "channel = 7", "channel = 5");
    assert_rejected(
        &text,
        "thrusters[6].channel",
        "already used by thrusters[4]",
    );
}

#[test]
fn channel_out_of_range_is_rejected() {
    assert_rejected(
        &replace_once(SHIPPED, "channel = 8", "channel = 9"),
        "thrusters[7].channel",
        "[1, 8]",
    );
    assert_rejected(
        &replace_once(SHIPPED, "channel = 1", "channel = 0"),
        "thrusters[0].channel",
        "[1, 8]",
    );
}

#[test]
fn non_unit_and_zero_directions_are_rejected() {
    let first_vertical = "position_m = [0.120, 0.218, 0.0]\ndirection = [0.0, 0.0, 1.0]";
    let t = |d: &str| {
        replace_once(
            SHIPPED,
            first_vertical,
            &format!("position_m = [0.120, 0.218, 0.0]\ndirection = {d}"),
        )
    };
    assert_rejected(
        &t("[0.0, 0.0, 0.9]"),
        "thrusters[4].direction",
        "unit vector",
    );
    assert_rejected(
        &t("[0.0, 0.0, 0.0]"),
        "thrusters[4].direction",
        "unit vector",
    );
    assert_rejected(&t("[0.0, 1.0]"), "thrusters[4].direction", "need 3");
}

#[test]
fn non_finite_numbers_are_rejected() {
    let text = replace_once(
        SHIPPED,
        "position_m = [0.120, 0.218, 0.0]",
        "position_m = [nan, 0.218, 0.0]",
    );
    assert_rejected(&text, "thrusters[4].position_m[0]", "[-2, 2]");
    let text = replace_once(
        SHIPPED,
        "position_m = [0.120, 0.218, 0.0]",
        "position_m = [0.120, inf, 0.0]",
    );
    assert_rejected(&text, "thrusters[4].position_m[1]", "[-2, 2]");
    let text = replace_once(
        SHIPPED,
        "force_regularisation = 1e-9",
        "force_regularisation = nan",
    );
    assert_rejected(
        &text,
        "allocation.force_regularisation",
        "[0.000000000001, 0.001]",
    );
}

#[test]
fn rank_deficient_geometry_is_rejected() {
    // All four verticals on the centre line: no roll moment from them; horizontals' roll arm is tied
    // to their sway force (K = −0.085 Y), so B loses a rank.
    let mut text = SHIPPED.to_owned();
    for (from, to) in [
        ("[0.120, 0.218, 0.0]", "[0.120, 0.0, 0.0]"),
        ("[0.120, -0.218, 0.0]", "[0.121, 0.0, 0.0]"),
        ("[-0.120, 0.218, 0.0]", "[-0.120, 0.0, 0.0]"),
        ("[-0.120, -0.218, 0.0]", "[-0.121, 0.0, 0.0]"),
    ] {
        text = replace_once(&text, from, to);
    }
    assert_rejected(&text, "thrusters", "rank 5, need 6");
}

#[test]
fn bad_allocation_settings_are_rejected() {
    assert_rejected(
        &replace_once(SHIPPED, "strategy = \"constrained\"", "strategy = \"qp\""),
        "allocation.strategy",
        "\"pseudo_inverse\"",
    );
    assert_rejected(
        &replace_once(
            SHIPPED,
            "wrench_weights = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]",
            "wrench_weights = [1.0, 1.0, 1.0, 1.0, 1.0, 0.0]",
        ),
        "allocation.wrench_weights[5]",
        "allowed range",
    );
    assert_rejected(
        &replace_once(
            SHIPPED,
            "wrench_weights = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]",
            "wrench_weights = [1.0, 1.0]",
        ),
        "allocation.wrench_weights",
        "need 6",
    );
}

#[test]
fn bad_t200_table_reference_is_rejected() {
    let text = replace_once(SHIPPED, "\"t200/t200_12V.csv\"", "\"t200/missing.csv\"");
    let err = variant(&text).unwrap_err();
    assert!(err.to_string().contains("missing.csv"), "{err}");
    let text = replace_once(
        SHIPPED,
        "\"t200/t200_12V.csv\"",
        "\"builtin:t200/t200_12V.csv\"",
    );
    assert!(variant(&text).is_ok());
}

#[test]
fn bad_t200_rows_are_rejected_naming_the_line() {
    let table = include_str!("../config/t200/t200_16V.csv");
    let doc = |text: String| Document {
        origin: Origin::File(PathBuf::from("t200_16V.csv")),
        text,
    };
    let bad = replace_once(table, "1700,17.8481,4.58", "1700,abc,4.58");
    let err = actuation::parse_t200_table(&doc(bad), 16.0).unwrap_err();
    assert!(
        err.field.contains("thrust_n") && err.field.starts_with("line "),
        "{err}"
    );
    let bad = replace_once(table, "1700,17.8481,4.58", "1701,17.8481,4.58");
    let err = actuation::parse_t200_table(&doc(bad), 16.0).unwrap_err();
    assert!(err.message.contains("4 µs steps"), "{err}");
    let last_row = table.lines().last().unwrap();
    let bad = replace_once(table, &format!("{last_row}\n"), "");
    let err = actuation::parse_t200_table(&doc(bad), 16.0).unwrap_err();
    assert!(err.message.contains("200 rows, need 201"), "{err}");
    let bad = replace_once(table, "1700,17.8481,4.58", "1700,inf,4.58");
    assert!(actuation::parse_t200_table(&doc(bad), 16.0).is_err());
}

#[test]
fn geometry_constructor_checks_its_own_invariants() {
    let thrusters = shipped().geometry.thrusters;
    assert!(ThrusterGeometry::new(thrusters[..7].to_vec()).is_err());
    let mut dup = thrusters.clone();
    dup[3].channel = 2;
    assert!(ThrusterGeometry::new(dup).is_err());
    let mut bad = thrusters.clone();
    bad[0].direction = Vector3::new(1.0, 1.0, 0.0);
    assert!(ThrusterGeometry::new(bad).is_err());
    // Sorted by channel whatever the input order.
    let mut reversed = thrusters.clone();
    reversed.reverse();
    assert_eq!(
        ThrusterGeometry::new(reversed).unwrap().thrusters,
        thrusters
    );
}

fn chain() -> Actuation {
    common::shipped_chain()
}

#[test]
fn chain_hover_wrench_gives_pwm_that_reproduce_it_through_the_curves() {
    // 10 N up (−Z) and a little yaw: feasible at 16 V. PWM → force through the same curves must give
    // back the allocated forces to within one µs of curve slope, and B of those forces ≈ τ.
    let mut act = chain();
    let tau = Vector6::new(5.0, -3.0, -10.0, 0.5, -0.4, 1.0);
    let cmd = act.command(&tau, 16.0);
    assert!(!cmd.allocation.saturated);
    assert!((cmd.allocation.achieved_wrench - tau).amax() < 1e-6);
    let delivered = Vector8::from_fn(|k, _| act.curves.force_n(f64::from(cmd.pwm_us[k]), 16.0));
    let wrench = act.allocator.b * delivered;
    // Rounding to whole µs: ≤ ~0.15 N per thruster at these forces (slope ≤ 0.3 N/µs). The PWMs carry
    // the null-space bias (src/actuation/bias.rs), which changes the forces but not their wrench.
    assert!(
        (delivered - cmd.applied_n).amax() < 0.3,
        "{delivered} vs {}",
        cmd.applied_n
    );
    assert!((act.allocator.b * (cmd.applied_n - cmd.allocation.forces_n)).amax() < 1e-9);
    assert!((wrench - tau).amax() < 0.5);
}

#[test]
fn chain_zero_wrench_is_exactly_neutral() {
    let cmd = chain().command(&Vector6::zeros(), 15.3);
    assert_eq!(cmd.pwm_us, [NEUTRAL_PWM_US; 8]);
    assert!(!cmd.allocation.saturated);
}

#[test]
fn chain_non_finite_input_is_all_neutral_and_saturated() {
    let mut act = chain();
    for tau in [
        Vector6::new(f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0),
        Vector6::new(0.0, 0.0, f64::INFINITY, 0.0, 0.0, 0.0),
    ] {
        let cmd = act.command(&tau, 16.0);
        assert_eq!(cmd.pwm_us, [NEUTRAL_PWM_US; 8]);
        assert!(cmd.allocation.saturated);
        assert_eq!(cmd.allocation.forces_n, Vector8::zeros());
    }
    let cmd = act.command(&Vector6::new(10.0, 0.0, 0.0, 0.0, 0.0, 0.0), f64::NAN);
    assert_eq!(cmd.pwm_us, [NEUTRAL_PWM_US; 8]);
    let mut f = Vector8::repeat(5.0);
    f[3] = f64::NAN;
    assert_eq!(act.pwm_for_forces(&f, 16.0), [NEUTRAL_PWM_US; 8]);
}

#[test]
fn chain_huge_wrench_stays_within_pwm_range_and_limits() {
    let act = chain();
    let limits = act.limits(12.0);
    for strategy in [Strategy::Constrained, Strategy::PseudoInverse] {
        let mut act = act.clone();
        act.allocator.strategy = strategy;
        let cmd = act.command(&Vector6::new(1e4, -1e4, 1e4, 1e3, -1e3, 1e3), 12.0);
        assert!(cmd.allocation.saturated);
        for k in 0..8 {
            let f = cmd.allocation.forces_n[k];
            assert!(f <= limits.max_forward_n && f >= limits.max_reverse_n);
            assert!((PWM_MIN_US..=PWM_MAX_US).contains(&cmd.pwm_us[k]));
        }
    }
}

#[test]
fn pwm_for_forces_maps_each_thruster_through_the_curve() {
    let mut act = chain();
    let f = Vector8::from_row_slice(&[0.0, 17.8481, -10.0, 100.0, -100.0, 1.0, -1.0, 0.0]);
    let pwm = act.pwm_for_forces(&f, 16.0);
    assert_eq!(pwm[0], 1500);
    assert_eq!(pwm[1], 1700); // the published 16 V thrust at 1700 µs
    assert_eq!(pwm[3], 1900); // beyond the limit: extreme PWM
    assert_eq!(pwm[4], 1100);
    assert!(
        pwm[5] > 1528 && pwm[6] < 1472,
        "outside the 16 V dead band: {pwm:?}"
    );
    assert_eq!(pwm[7], 1500);
}
