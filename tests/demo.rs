//! `rovctl demo` end to end: the real binary starts the real plant and daemon as child processes on
//! loopback UDP, flies the short mission (dive to 1 m, one 2 m leg) and must exit 0 with a summary whose
//! numbers agree with physics and with the plant's own battery counter; Ctrl-C must stop both children
//! and still leave the plant neutral with its parameters restored; bad flags are exit 2 before
//! anything starts.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

const EXE: &str = env!("CARGO_BIN_EXE_rovctl");

/// The end-to-end runs share two cores with everything else: one at a time.
static SERIAL: Mutex<()> = Mutex::new(());

fn out_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("rovctl-demo-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn summary(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary.json is JSON")
}

fn f(v: &serde_json::Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// Whether a process with this pid still exists (a zombie counts as gone: it has exited).
fn alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => !stat
            .rsplit(')')
            .next()
            .is_some_and(|rest| rest.trim_start().starts_with('Z')),
        Err(_) => false,
    }
}

fn pid_after(line: &str, marker: &str) -> Option<u32> {
    let rest = line.split(marker).nth(1)?;
    rest.split(|c: char| !c.is_ascii_digit())
        .next()?
        .parse()
        .ok()
}

#[test]
fn bad_flags_are_exit_2_naming_the_flag_and_nothing_starts() {
    let dir = out_dir("bad");
    for (args, expect) in [
        (
            vec!["--speed", "10"],
            "--speed: 10 is outside the allowed range [0.25, 4]",
        ),
        (vec!["--current", "5"], "SIM_CUR_SPD"),
        (
            vec!["--current", "0.1,x"],
            "--current: 'x' is not a finite number",
        ),
        (vec!["--current", "1,2,3"], "neither N,E nor SPEED"),
        (vec!["--tolerance", "0"], "--tolerance"),
        (
            vec!["--duration", "1"],
            "--duration: 1 is outside the allowed range",
        ),
        (
            vec!["--plant-vehicle", "/nonexistent/vehicle.toml"],
            "--plant-vehicle",
        ),
    ] {
        let out = Command::new(EXE)
            .arg("demo")
            .args(&args)
            .arg("--out")
            .arg(&dir)
            .output()
            .expect("run rovctl");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(expect), "{args:?}: {stderr}");
        assert!(!dir.exists(), "{args:?} created the output folder");
    }
}

/// Runs the short mission with `extra` flags and checks everything a clean run promises.
fn short_mission(name: &str, extra: &[&str]) {
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = out_dir(name);
    let out = Command::new(EXE)
        .args(["demo", "--mission", "short", "--duration", "90"])
        .args(extra)
        .arg("--out")
        .arg(&dir)
        .output()
        .expect("run rovctl demo");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let tail = |text: &str, n: usize| {
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(n)..].join("\n")
    };
    assert_eq!(
        out.status.code(),
        Some(0),
        "summary:\n{stdout}\nstderr (end):\n{}\ndaemon.log (end):\n{}",
        tail(&stderr, 40),
        tail(
            &std::fs::read_to_string(dir.join("daemon.log")).unwrap_or_default(),
            20
        )
    );
    assert!(stdout.contains("result: OK"), "{stdout}");

    let s = summary(&dir);
    assert_eq!(s["ok"], true);
    assert_eq!(s["reached"], 2);
    assert_eq!(s["waypoints"], 2);
    assert!(
        s["faults"].as_array().unwrap().is_empty(),
        "{}",
        s["faults"]
    );

    // Each waypoint: held within the default tolerance (0.2 m, 5°); the dive ends 1 m down and the leg
    // 2 m further forward (the start heading's frame), both from where the plant started.
    let legs = s["legs"].as_array().unwrap();
    for leg in legs {
        assert_eq!(leg["result"], "reached", "{leg}");
        assert!(f(&leg["hold_err_m"]) < 0.2, "{leg}");
        assert!(f(&leg["hold_yaw_err_deg"]) < 5.0, "{leg}");
        assert_eq!(leg["failsafes"], 0);
        assert!(f(&leg["energy_j"]) > 0.0, "{leg}");
    }
    // The daemon's envelope limits its reference's speed: arriving within 0.2 m of a waypoint d away
    // takes at least (d − 0.2) / v_max (20 % allowed for the vehicle running ahead of its reference).
    let daemon: toml::Table = rovctl::config::builtin::get("rovctl.toml")
        .unwrap()
        .parse()
        .unwrap();
    let envelope = &daemon["envelope"];
    let v_down = envelope["max_vertical_speed_m_s"].as_float().unwrap();
    let v_horizontal = envelope["max_speed_m_s"].as_float().unwrap();
    let dive_s = f(&legs[0]["time_s"]);
    let leg_s = f(&legs[1]["time_s"]);
    assert!(dive_s >= 0.8 * (1.0 - 0.2) / v_down, "dive in {dive_s} s");
    assert!(
        leg_s >= 0.8 * (2.0 - 0.2) / v_horizontal,
        "leg in {leg_s} s"
    );
    assert!((f(&legs[0]["target"][2]) - 1.0).abs() < 1e-9);
    let (dn, de) = (
        f(&legs[1]["target"][0]) - f(&legs[0]["target"][0]),
        f(&legs[1]["target"][1]) - f(&legs[0]["target"][1]),
    );
    assert!((dn.hypot(de) - 2.0).abs() < 1e-9);

    // Energy: at least the hotel load (sim.toml) at the lowest terminal voltage the pack can show,
    // over the mission; and within the battery counter's 100 J steps (plus half a second of its 2 Hz
    // report at the largest power seen) of the plant's own integral.
    let cfg = rovctl::config::sim::load(None).expect("embedded sim.toml");
    let b = &cfg.battery;
    let samples = std::fs::read_to_string(dir.join("samples.csv")).expect("samples.csv");
    let mut lines = samples.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (iv, ii) = (col("voltage_v"), col("current_a"));
    let mut p_max: f64 = 0.0;
    let mut i_max: f64 = 0.0;
    let mut rows = 0;
    for line in lines {
        let c: Vec<&str> = line.split(',').collect();
        assert_eq!(c.len(), header.len());
        if let (Ok(v), Ok(i)) = (c[iv].parse::<f64>(), c[ii].parse::<f64>()) {
            p_max = p_max.max(v * i);
            i_max = i_max.max(i);
        }
        rows += 1;
    }
    assert!(rows > 100, "only {rows} samples");
    let mission_s = f(&s["mission_s"]);
    let energy = f(&s["energy_j"]);
    let min_ocv = b.ocv_cell_v.iter().copied().fold(f64::INFINITY, f64::min);
    let v_min = b.cells as f64 * min_ocv - b.internal_resistance_ohm * i_max;
    assert!(
        energy >= b.hotel_current_a * v_min * mission_s,
        "energy {energy} J below the hotel load over {mission_s} s"
    );
    let counter = f(&s["battery_energy_j"]);
    let tolerance = 100.0 + 0.5 * p_max + 0.05 * energy;
    assert!(
        (energy - counter).abs() <= tolerance,
        "∫V·I dt = {energy} J, the battery's counter {counter} J (±{tolerance})"
    );

    // The daemon's SIGTERM path: neutral and the original output functions.
    let fc = &s["final_check"];
    assert_eq!(fc["neutral"], true, "{fc}");
    assert_eq!(fc["restored"], true, "{fc}");
    for pwm in fc["servo_pwm_us"].as_array().unwrap() {
        assert_eq!(pwm.as_u64(), Some(1500));
    }

    for png in ["track.png", "depth-yaw.png", "thrusters.png"] {
        let bytes = std::fs::read(dir.join(png)).expect(png);
        assert!(
            bytes.starts_with(b"\x89PNG\r\n\x1a\n"),
            "{png} is not a PNG"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The README's command with the short mission: the daemon's default controller, the plant as the
/// controller models it, still water.
#[test]
fn short_mission_end_to_end() {
    short_mission("short", &[]);
}

/// The PID against a plant with the other published parameter set, in a 0.11 m/s current.
#[test]
fn short_mission_pid_mismatched_plant_in_a_current() {
    let vehicle = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/bluerov2-heavy-wu2018.toml"
    );
    short_mission(
        "mismatch",
        &[
            "--controller",
            "pid",
            "--plant-vehicle",
            vehicle,
            "--current",
            "0.1,0.05",
        ],
    );
}

#[test]
fn ctrl_c_stops_both_children_and_leaves_the_plant_neutral() {
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = out_dir("ctrlc");
    let mut child = Command::new(EXE)
        .args([
            "demo",
            "--mission",
            "short",
            "--controller",
            "pid",
            "--duration",
            "55",
            "--out",
        ])
        .arg(&dir)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run rovctl demo");
    let stderr = child.stderr.take().unwrap();
    let (mut sim_pid, mut daemon_pid) = (None, None);
    let mut log = String::new();
    let deadline = Instant::now() + Duration::from_secs(40);
    let mut lines = BufReader::new(stderr).lines();
    // Interrupt once the first waypoint is being flown.
    while Instant::now() < deadline {
        let Some(Ok(line)) = lines.next() else { break };
        log.push_str(&line);
        log.push('\n');
        sim_pid = sim_pid.or_else(|| pid_after(&line, "rovctl sim (pid "));
        daemon_pid = daemon_pid.or_else(|| pid_after(&line, "rovctl run (pid "));
        if line.starts_with("waypoint 1/") {
            break;
        }
    }
    let (sim_pid, daemon_pid) = (
        sim_pid.unwrap_or_else(|| panic!("no plant pid in:\n{log}")),
        daemon_pid.unwrap_or_else(|| panic!("no daemon pid in:\n{log}")),
    );
    assert!(
        log.contains("waypoint 1/"),
        "the mission never started:\n{log}"
    );
    std::thread::sleep(Duration::from_secs(2));
    // SAFETY: kill(2) on the child we spawned and have not reaped.
    assert_eq!(
        unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) },
        0
    );
    for line in lines.map_while(Result::ok) {
        log.push_str(&line);
        log.push('\n');
    }
    let status = child.wait().expect("wait for the demo");
    assert_eq!(status.code(), Some(1), "{log}");
    assert!(
        !alive(sim_pid),
        "the plant (pid {sim_pid}) outlived the demo"
    );
    assert!(
        !alive(daemon_pid),
        "the daemon (pid {daemon_pid}) outlived the demo"
    );
    let s = summary(&dir);
    assert_eq!(s["ok"], false);
    let faults = s["faults"].to_string();
    assert!(faults.contains("interrupted"), "{faults}");
    let fc = &s["final_check"];
    assert_eq!(fc["neutral"], true, "{fc}\n{log}");
    assert_eq!(fc["restored"], true, "{fc}\n{log}");
    assert!(
        fc["daemon_exit"]
            .as_str()
            .unwrap()
            .contains("after SIGTERM"),
        "{fc}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The CI soak (issue 11 item 5): a short `--mission soak` at `--speed 4`. The daemon's RSS (read by the
/// demo from /proc/PID/status) grows by at most 1 MB after the baseline, the step and MPC p99 of the last
/// fifth stay within 2 × the first + 3 ms, and the telemetry files rotate and never exceed
/// keep_files + 1 per recording. Checked here from summary.json and, independently, from the files left
/// in the telemetry folder. The README records a full hour.
#[test]
fn short_soak_keeps_memory_timing_and_telemetry_bounded() {
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = out_dir("soak");
    let out = Command::new(EXE)
        .args([
            "demo",
            "--mission",
            "soak",
            "--soak-s",
            "160",
            "--speed",
            "4",
            "--quiet",
        ])
        .arg("--out")
        .arg(&dir)
        .output()
        .expect("rovctl demo");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let s = summary(&dir);
    let soak = &s["soak"];
    assert!(soak.is_object(), "no soak report\n{stdout}");
    eprintln!(
        "{}",
        stdout
            .lines()
            .filter(|l| l.starts_with("soak"))
            .collect::<Vec<_>>()
            .join("\n")
    );
    assert!(soak["rss_samples"].as_u64().unwrap_or(0) >= 5, "{soak}");
    assert!(f(&soak["rss_growth_kb"]) <= 1024.0, "{soak}");
    assert!(soak["loop_ok"].as_bool() == Some(true), "{soak}");
    assert!(soak["mpc_ok"].as_bool() == Some(true), "{soak}");
    let keep = soak["keep_files"].as_u64().unwrap() as usize;
    let telemetry = dir.join("telemetry");
    let count = |ext: &str| {
        std::fs::read_dir(&telemetry)
            .unwrap()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().ends_with(ext))
            .count()
    };
    let (tlogs, csvs) = (count(".tlog"), count(".csv"));
    assert!(
        tlogs > 1 && csvs > 1 && tlogs <= keep + 1 && csvs <= keep + 1,
        "{tlogs} .tlog, {csvs} .csv with keep_files {keep}"
    );
    assert!(soak["ok"].as_bool() == Some(true), "{soak}\n{stdout}");
    assert!(out.status.success(), "{stdout}");
    let _ = std::fs::remove_dir_all(&dir);
}
