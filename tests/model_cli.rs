//! `rovctl model …` end to end: runs the binary, checks the JSON shape, checks the numbers against
//! physics and published data, and checks that bad input is exit 2 with a message naming the field or
//! line and nothing on stdout.

use serde_json::Value;
use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Output, Stdio};

const KGF: f64 = 9.80665;
const SHIPPED_THRUSTERS: &str = include_str!("../config/thrusters.toml");

fn rovctl(args: &[&str], stdin: Option<&str>) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_rovctl"))
        .args(args)
        .env_remove("RUST_LOG")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("rovctl runs");
    {
        let mut pipe = child.stdin.take().unwrap();
        if let Some(text) = stdin {
            pipe.write_all(text.as_bytes()).unwrap();
        }
    }
    child.wait_with_output().unwrap()
}

fn ok_json(args: &[&str]) -> Value {
    let out = rovctl(args, None);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object")
}

/// Exit 2, nothing on stdout, stderr containing every needle.
fn bad_input(args: &[&str], stdin: Option<&str>, needles: &[&str]) {
    let out = rovctl(args, stdin);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
    assert!(
        out.stdout.is_empty(),
        "partial output: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    for n in needles {
        assert!(stderr.contains(n), "{n:?} not in: {stderr}");
    }
}

fn numbers(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

fn matrix(v: &Value, rows: usize, cols: usize) -> Vec<Vec<f64>> {
    let m: Vec<Vec<f64>> = v.as_array().expect("rows").iter().map(numbers).collect();
    assert_eq!(m.len(), rows);
    assert!(m.iter().all(|r| r.len() == cols), "{cols} columns");
    m
}

/// A temporary file with `text`, removed on drop.
struct TempFile(PathBuf);

impl TempFile {
    fn new(name: &str, text: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("rovctl-model-cli-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        Self(path)
    }
    fn arg(&self) -> &str {
        self.0.to_str().unwrap()
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// The shipped thrusters file without its [t200] section (so it uses the embedded tables from any
/// directory), with one edit.
fn thrusters_variant(name: &str, from: &str, to: &str) -> TempFile {
    let base = &SHIPPED_THRUSTERS[..SHIPPED_THRUSTERS.find("[t200]").unwrap()];
    assert_eq!(base.matches(from).count(), 1, "{from:?}");
    TempFile::new(name, &base.replacen(from, to, 1))
}

#[test]
fn params_json_has_the_documented_shape_and_physical_values() {
    let p = ok_json(&["model", "params", "--json"]);
    let m_rb = matrix(&p["m_rb"], 6, 6);
    let m_a = matrix(&p["m_a"], 6, 6);
    let b = matrix(&p["thruster_matrix"], 6, 8);
    let (d_lin, d_quad) = (numbers(&p["d_lin"]), numbers(&p["d_quad"]));
    let (r_g, r_b) = (numbers(&p["r_g"]), numbers(&p["r_b"]));
    assert_eq!(
        (d_lin.len(), d_quad.len(), r_g.len(), r_b.len()),
        (6, 6, 3, 3)
    );
    let (w, bu) = (
        p["weight_n"].as_f64().unwrap(),
        p["buoyancy_n"].as_f64().unwrap(),
    );

    // Set A (von Benzon 2022): m = 13.5 kg, I = diag(0.26, 0.23, 0.37), r_G = 0, so M_RB is diagonal.
    for (i, expected) in [13.5, 13.5, 13.5, 0.26, 0.23, 0.37].iter().enumerate() {
        assert!((m_rb[i][i] - expected).abs() < 1e-12);
    }
    for i in 0..6 {
        for j in 0..6 {
            assert_eq!(m_rb[i][j], m_rb[j][i], "M_RB symmetric");
            assert_eq!(m_a[i][j], m_a[j][i], "M_A symmetric");
        }
    }
    // W = m g with g ≈ 9.81; B = ρ g ∇ ≈ 1000 · 9.81 · 0.0134.
    assert!((w / 13.5 - 9.81).abs() < 0.01);
    assert!((bu / (1000.0 * 0.0134) - 9.81).abs() < 0.01);
    assert_eq!(r_b, vec![0.0, 0.0, -0.01]);

    // B: unit force part per column, the Heavy's moment arms, channel order.
    for (k, _) in b[0].iter().enumerate() {
        let norm = (0..3).map(|r| b[r][k] * b[r][k]).sum::<f64>().sqrt();
        assert!((norm - 1.0).abs() < 1e-12);
    }
    let yaw_arm = std::f64::consts::FRAC_1_SQRT_2 * (0.156 + 0.111);
    assert!(b[5][..4].iter().all(|n| (n.abs() - yaw_arm).abs() < 1e-12));
    assert!(b[3][4..].iter().all(|k| (k.abs() - 0.218).abs() < 1e-12));
    assert!(b[4][4..].iter().all(|m| (m.abs() - 0.12).abs() < 1e-12));
    assert_eq!(p["thruster_names"][0], "front_right_horizontal");
}

#[test]
fn params_reads_the_other_vehicle_set() {
    let wu = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/bluerov2-heavy-wu2018.toml");
    let p = ok_json(&[
        "model",
        "params",
        "--vehicle",
        wu.to_str().unwrap(),
        "--json",
    ]);
    // Set B (Wu 2018): m = 11.5 kg, W = 112.8 N, B = 114.8 N.
    assert!((matrix(&p["m_rb"], 6, 6)[0][0] - 11.5).abs() < 1e-12);
    assert!((p["weight_n"].as_f64().unwrap() - 112.8).abs() < 1e-9);
    assert!((p["buoyancy_n"].as_f64().unwrap() - 114.8).abs() < 1e-9);
}

#[test]
fn b_from_params_reproduces_allocates_achieved_wrench() {
    let b = matrix(
        &ok_json(&["model", "params", "--json"])["thruster_matrix"],
        6,
        8,
    );
    for (wrench, saturates) in [("20,-10,15,1,-0.5,2", false), ("100,0,0,0,0,12", true)] {
        let a = ok_json(&[
            "model",
            "allocate",
            "--wrench",
            wrench,
            "--voltage",
            "16",
            "--json",
        ]);
        let f = numbers(&a["forces_n"]);
        let achieved = numbers(&a["achieved_wrench"]);
        let pwm = numbers(&a["pwm_us"]);
        assert_eq!((f.len(), achieved.len(), pwm.len()), (8, 6, 8));
        assert_eq!(a["saturated"].as_bool(), Some(saturates));
        for r in 0..6 {
            let bf: f64 = (0..8).map(|k| b[r][k] * f[k]).sum();
            assert!(
                (bf - achieved[r]).abs() < 1e-9,
                "row {r}: B f = {bf}, achieved {}",
                achieved[r]
            );
        }
        let requested: Vec<f64> = wrench.split(',').map(|x| x.parse().unwrap()).collect();
        let err: f64 = (0..6)
            .map(|r| (achieved[r] - requested[r]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert_eq!(err > 1e-3, saturates, "wrench error {err}");
        // 16 V limits: +5.25 / −4.07 kgf (the committed table rounds newtons to 1e-4).
        assert!(f
            .iter()
            .all(|x| *x <= 5.25 * KGF + 1e-4 && *x >= -4.07 * KGF - 1e-4));
        assert!(pwm.iter().all(|p| (1100.0..=1900.0).contains(p)));
    }
}

#[test]
fn allocate_constrained_beats_pseudo_inverse_beyond_the_limits() {
    let error = |strategy: &str| {
        let a = ok_json(&[
            "model",
            "allocate",
            "--wrench",
            "100,0,0,0,0,12",
            "--voltage",
            "16",
            "--strategy",
            strategy,
            "--json",
        ]);
        let achieved = numbers(&a["achieved_wrench"]);
        let requested = [100.0, 0.0, 0.0, 0.0, 0.0, 12.0];
        (0..6)
            .map(|r| (achieved[r] - requested[r]).powi(2))
            .sum::<f64>()
            .sqrt()
    };
    let (pinv, constrained) = (error("pseudo_inverse"), error("constrained"));
    // Independently: B from `model params`, its SVD pseudo-inverse, clipped to the published 16 V
    // limits (+5.25 / −4.07 kgf), gives the pseudo-inverse error (≈ 11.57 N).
    let rows = matrix(
        &ok_json(&["model", "params", "--json"])["thruster_matrix"],
        6,
        8,
    );
    let b = nalgebra::SMatrix::<f64, 6, 8>::from_fn(|r, c| rows[r][c]);
    let tau = nalgebra::Vector6::new(100.0, 0.0, 0.0, 0.0, 0.0, 12.0);
    let f = (b.pseudo_inverse(1e-12).unwrap() * tau).map(|f| f.clamp(-4.07 * KGF, 5.25 * KGF));
    let expected = (b * f - tau).norm();
    // The committed tables round newtons to 1e-4, hence the tolerance.
    assert!((pinv - expected).abs() < 1e-3, "{pinv} vs {expected}");
    // The constrained optimum (checked against brute force in tests/actuation_allocation.rs, ≈ 4.05 N)
    // does better than half of that.
    assert!(constrained < 0.5 * pinv, "{constrained} vs {pinv}");
}

#[test]
fn allocate_negative_first_component_and_text_output() {
    let out = rovctl(
        &[
            "model",
            "allocate",
            "--wrench",
            "-20,0,-10,0,0,3",
            "--voltage",
            "15.5",
        ],
        None,
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("front_right_horizontal") && text.contains("saturated: false"),
        "{text}"
    );
}

#[test]
fn pwm_for_the_published_1700us_thrust_at_16v_is_1700() {
    let p = ok_json(&[
        "model",
        "pwm",
        "--force",
        &format!("{}", 1.82 * KGF),
        "--voltage",
        "16",
        "--json",
    ]);
    assert_eq!(p["pwm_us"].as_u64(), Some(1700));
    let f = ok_json(&[
        "model",
        "force",
        "--pwm",
        "1700",
        "--voltage",
        "16",
        "--json",
    ]);
    assert!((f["force_n"].as_f64().unwrap() - 1.82 * KGF).abs() < 1e-4);
    // Plain output is the bare number.
    let out = rovctl(&["model", "pwm", "--force", "0", "--voltage", "12.6"], None);
    assert_eq!(String::from_utf8(out.stdout).unwrap().trim(), "1500");
    let out = rovctl(
        &["model", "pwm", "--force", "-100", "--voltage", "16"],
        None,
    );
    assert_eq!(String::from_utf8(out.stdout).unwrap().trim(), "1100");
}

#[test]
fn voltage_outside_the_tables_clamps_with_a_warning() {
    let out = rovctl(
        &[
            "model",
            "force",
            "--pwm",
            "1800",
            "--voltage",
            "24",
            "--json",
        ],
        None,
    );
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no extrapolation"));
    let at_24: Value = serde_json::from_slice(&out.stdout).unwrap();
    let at_20 = ok_json(&[
        "model",
        "force",
        "--pwm",
        "1800",
        "--voltage",
        "20",
        "--json",
    ]);
    assert_eq!(at_24, at_20);
}

#[test]
fn xdot_matches_hydrostatics_newton_and_kinematics() {
    let p = ok_json(&["model", "params", "--json"]);
    let m = |i: usize| matrix(&p["m_rb"], 6, 6)[i][i] + matrix(&p["m_a"], 6, 6)[i][i];
    let (w, b) = (
        p["weight_n"].as_f64().unwrap(),
        p["buoyancy_n"].as_f64().unwrap(),
    );
    let input = [
        // At rest, level, no thrust: sinks at (W − B)/(m + Z_ẇ) (CG and CB on the z axis).
        r#"{"eta":[0,0,0,0,0,0],"nu":[0,0,0,0,0,0],"tau":[0,0,0,0,0,0]}"#,
        // Plus 10 N surge at rest: u̇ = X/(m + X_u̇) (no damping at ν = 0).
        r#"{"eta":[0,0,0,0,0,0],"nu":[0,0,0,0,0,0],"tau":[10,0,0,0,0,0]}"#,
        // Heading east (ψ = 90°) at 1 m/s surge: ẋ_N = 0, ẏ_E = 1 (body x maps to east).
        r#"{"eta":[0,0,5,0,0,1.5707963267948966],"nu":[1,0,0,0,0,0],"tau":[0,0,0,0,0,0]}"#,
        // The same surge as a current: ν_r = 0, so no damping; η̇ still uses ν.
        r#"{"eta":[0,0,0,0,0,0],"nu":[1,0,0,0,0,0],"tau":[0,0,0,0,0,0],"nu_c":[1,0,0,0,0,0]}"#,
    ]
    .join("\n");
    let out = rovctl(&["model", "xdot"], Some(&input));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 4, "one output line per input line");
    for l in &lines {
        assert_eq!(numbers(&l["eta_dot"]).len(), 6);
        assert_eq!(numbers(&l["nu_dot"]).len(), 6);
    }
    let nu_dot0 = numbers(&lines[0]["nu_dot"]);
    assert!((nu_dot0[2] - (w - b) / m(2)).abs() < 1e-12, "{nu_dot0:?}");
    assert!(nu_dot0
        .iter()
        .enumerate()
        .all(|(i, v)| i == 2 || v.abs() < 1e-12));
    let nu_dot1 = numbers(&lines[1]["nu_dot"]);
    assert!((nu_dot1[0] - 10.0 / m(0)).abs() < 1e-12);
    let eta_dot2 = numbers(&lines[2]["eta_dot"]);
    assert!(
        eta_dot2[0].abs() < 1e-12 && (eta_dot2[1] - 1.0).abs() < 1e-12,
        "{eta_dot2:?}"
    );
    let (eta_dot3, nu_dot3) = (numbers(&lines[3]["eta_dot"]), numbers(&lines[3]["nu_dot"]));
    assert!((eta_dot3[0] - 1.0).abs() < 1e-12);
    assert!(
        (nu_dot3[0]).abs() < 1e-12,
        "moving with the water: no drag, {nu_dot3:?}"
    );
}

#[test]
fn xdot_bad_line_names_the_line_and_prints_nothing() {
    let good = r#"{"eta":[0,0,0,0,0,0],"nu":[0,0,0,0,0,0],"tau":[0,0,0,0,0,0]}"#;
    let cases = [
        (
            r#"{"eta":[0,0,0,0,0,0],"nu":[0,0,0,0,0],"tau":[0,0,0,0,0,0]}"#,
            "nu: 5 values, need 6",
        ),
        (
            r#"{"eta":[0,0,0,0,0,0],"nu":[0,0,0,0,0,0]}"#,
            "missing field \"tau\"",
        ),
        (
            r#"{"eta":[0,0,0,0,0,0],"nu":[0,0,0,0,0,0],"tau":[0,0,0,0,0,0],"nuc":[0]}"#,
            "unknown field \"nuc\"",
        ),
        (
            r#"{"eta":[0,0,0,0,0,"x"],"nu":[0,0,0,0,0,0],"tau":[0,0,0,0,0,0]}"#,
            "eta[5]",
        ),
        (
            r#"{"eta":[0,0,0,0,0,1e999],"nu":[0,0,0,0,0,0],"tau":[0,0,0,0,0,0]}"#,
            "not valid JSON",
        ),
        ("not json", "not valid JSON"),
    ];
    for (bad, needle) in cases {
        let input = format!("{good}\n{good}\n{bad}\n{good}\n");
        bad_input(&["model", "xdot"], Some(&input), &["stdin line 3", needle]);
    }
}

#[test]
fn bad_flags_are_exit_2_naming_the_flag_and_range() {
    bad_input(
        &["model", "pwm", "--force", "10", "--voltage", "abc"],
        None,
        &["--voltage", "not a number", "[0, 60] V"],
    );
    bad_input(
        &["model", "pwm", "--force", "10", "--voltage", "nan"],
        None,
        &["--voltage", "not finite"],
    );
    bad_input(
        &["model", "pwm", "--force", "inf", "--voltage", "16"],
        None,
        &["--force", "not finite"],
    );
    bad_input(
        &["model", "force", "--pwm", "2000", "--voltage", "16"],
        None,
        &["--pwm", "[1100, 1900] µs"],
    );
    bad_input(
        &["model", "allocate", "--wrench", "1,2,3", "--voltage", "16"],
        None,
        &["--wrench", "3 values given", "FX,FY,FZ,MX,MY,MZ"],
    );
    bad_input(
        &[
            "model",
            "allocate",
            "--wrench",
            "1,2,3,4,5,NaN",
            "--voltage",
            "16",
        ],
        None,
        &["--wrench", "component 6"],
    );
    bad_input(
        &[
            "model",
            "allocate",
            "--wrench",
            "0,0,0,0,0,0",
            "--voltage",
            "16",
            "--strategy",
            "qp",
        ],
        None,
        &["--strategy", "constrained, pseudo_inverse"],
    );
}

#[test]
fn bad_thruster_files_are_exit_2_naming_the_field() {
    let unknown = thrusters_variant("unknown.toml", "channel = 3\n", "channel = 3\nchanel = 3\n");
    bad_input(
        &["model", "params", "--thrusters", unknown.arg(), "--json"],
        None,
        &["chanel", "line "],
    );

    let missing = {
        let base = &SHIPPED_THRUSTERS[..SHIPPED_THRUSTERS.find("[t200]").unwrap()];
        let cut = base
            .find("[[thrusters]]\nname = \"rear_left_vertical\"")
            .unwrap();
        TempFile::new("missing.toml", &base[..cut])
    };
    bad_input(
        &[
            "model",
            "allocate",
            "--wrench",
            "0,0,0,0,0,0",
            "--voltage",
            "16",
            "--thrusters",
            missing.arg(),
        ],
        None,
        &["thrusters", "need exactly 8", "channel 8"],
    );

    let mut text = SHIPPED_THRUSTERS[..SHIPPED_THRUSTERS.find("[t200]").unwrap()].to_owned();
    for (from, to) in [
        ("[0.120, 0.218, 0.0]", "[0.120, 0.0, 0.0]"),
        ("[0.120, -0.218, 0.0]", "[0.121, 0.0, 0.0]"),
        ("[-0.120, 0.218, 0.0]", "[-0.120, 0.0, 0.0]"),
        ("[-0.120, -0.218, 0.0]", "[-0.121, 0.0, 0.0]"),
    ] {
        text = text.replacen(from, to, 1);
    }
    let singular = TempFile::new("singular.toml", &text);
    bad_input(
        &["model", "params", "--thrusters", singular.arg()],
        None,
        &["thrusters", "rank 5, need 6"],
    );

    let nan = thrusters_variant(
        "nan.toml",
        "position_m = [0.120, 0.218, 0.0]",
        "position_m = [0.120, nan, 0.0]",
    );
    bad_input(
        &[
            "model",
            "pwm",
            "--force",
            "1",
            "--voltage",
            "16",
            "--thrusters",
            nan.arg(),
        ],
        None,
        &["thrusters[4].position_m[1]", "[-2, 2] m"],
    );

    let dup = thrusters_variant("dup.toml", "channel = 7", "channel = 5");
    bad_input(
        &["model", "params", "--thrusters", dup.arg()],
        None,
        &["thrusters[6].channel", "already used"],
    );

    bad_input(
        &[
            "model",
            "params",
            "--thrusters",
            "/nonexistent/thrusters.toml",
        ],
        None,
        &["cannot read"],
    );
}

#[test]
fn bad_vehicle_file_is_exit_2() {
    let shipped = include_str!("../config/bluerov2-heavy.toml");
    let bad = TempFile::new("vehicle.toml", &format!("{shipped}\nunexpected_key = 1\n"));
    bad_input(
        &["model", "xdot", "--vehicle", bad.arg()],
        Some(""),
        &["unexpected_key"],
    );
    bad_input(
        &["model", "params", "--vehicle", bad.arg(), "--json"],
        None,
        &["unexpected_key"],
    );
}

/// A water current is irrotational: an angular part in `nu_c` is bad input, not silently used.
#[test]
fn xdot_refuses_an_angular_current() {
    let line =
        r#"{"eta":[0,0,1,0,0,0],"nu":[0,0,0,0,0,0],"tau":[0,0,0,0,0,0],"nu_c":[0,0,0,0,0,0.5]}"#;
    bad_input(
        &["model", "xdot"],
        Some(line),
        &["stdin line 1", "nu_c[3..6]"],
    );
}
