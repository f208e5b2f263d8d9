//! Issue 11 item 1: a daemon (re)started while the vehicle is under water takes its surface pressure p₀
//! from the autopilot (BARO2_GND_PRESS), keeps it for the next run, and refuses depth, rather than guess,
//! when its sources disagree.
//!
//! The plant starts at 10 m. With `persona.params.BARO2_GND_PRESS = 101325` it stands for an autopilot that
//! booted at the surface before the daemon (re)started; without it, the autopilot itself booted at 10 m
//! and calibrated there (ArduPilot does so at every boot), as after a brown-out under water. Depths are
//! checked against the plant's raw SCALED_PRESSURE2 and the sim's world, not against the daemon.

mod daemon_support;

use std::time::Duration;

use daemon_support::*;

/// The test world without a configured p₀ (BASE_CONFIG has one).
const CONFIG: &str = r#"
[link]
heartbeat_wait_s = 10.0
stream_reassert_s = 600.0

[estimate]
water_density_kg_m3 = 1000.0
gravity_m_s2 = 9.80665
"#;

/// sim.toml with the vehicle at `depth_m` and `params` as the autopilot's stored parameters.
fn sim_config(dir: &std::path::Path, depth_m: f64, params: &str) -> String {
    let text = rovctl::config::builtin::get("sim.toml").expect("embedded sim.toml");
    let text = text
        .replacen(
            "[start]\nnorth_m = 0.0\neast_m = 0.0\ndepth_m = 0.0",
            &format!("[start]\nnorth_m = 0.0\neast_m = 0.0\ndepth_m = {depth_m:.1}"),
            1,
        )
        .replacen(
            "[persona.params]\n",
            &format!("[persona.params]\n{params}\n"),
            1,
        );
    assert!(text.contains(&format!("depth_m = {depth_m:.1}")));
    std::fs::create_dir_all(dir).unwrap();
    let path = dir.join("sim.toml");
    std::fs::write(&path, text).unwrap();
    path.to_str().unwrap().to_owned()
}

/// The depth the daemon logged when it decided p₀, and how long after the daemon started.
fn decided_depth(s: &Scenario) -> Option<(f64, f64)> {
    let (after, line) = s.daemon().log_line("surface pressure p0")?;
    let tail = line.split("depth now ").nth(1)?;
    let depth_m = tail.trim_end_matches(" m").trim().parse().ok()?;
    Some((depth_m, after.as_secs_f64()))
}

fn plant_depth_m(s: &Scenario) -> f64 {
    let mark = s.plant.peer.mark();
    std::thread::sleep(Duration::from_millis(700));
    mean(&s.plant.depths(mark).iter().map(|d| d.1).collect::<Vec<_>>())
}

#[test]
fn started_at_ten_metres_the_depth_comes_from_the_autopilot_ground_pressure() {
    let dir = scratch("surface-10m-sim");
    let sim = sim_config(&dir, 10.0, "BARO2_GND_PRESS = 101325.0");
    let s = Scenario::start_full("surface-10m", CONFIG, &["--config", &sim], |_| {});
    assert!(
        wait_until(Duration::from_secs(5), || decided_depth(&s).is_some()),
        "no p0 decided\n{}",
        s.dump()
    );
    let (daemon_m, decided_after_s) = decided_depth(&s).unwrap();
    assert!(
        decided_after_s <= 5.0,
        "p0 decided {decided_after_s:.1} s after the daemon started"
    );
    let truth_m = plant_depth_m(&s);
    assert!(
        (daemon_m - 10.0).abs() <= 0.3 && (daemon_m - truth_m).abs() <= 0.3,
        "daemon {daemon_m:.2} m, plant {truth_m:.2} m\n{}",
        s.dump()
    );
    assert!(s.daemon().log_contains("BARO2_GND_PRESS"), "{}", s.dump());
    eprintln!("p0 decided {decided_after_s:.1} s after the daemon started: daemon {daemon_m:.2} m, plant {truth_m:.2} m");
    // A goto is accepted and acted on: up to 8 m.
    s.arm_and_go(8.0);
    let reached = wait_until(Duration::from_secs(30), || {
        (plant_depth_m(&s) - 8.0).abs() < 0.3
    });
    assert!(
        reached,
        "never reached 8 m: {:.2} m\n{}",
        plant_depth_m(&s),
        s.dump()
    );
    // The p0 is kept for the next run beside the state file.
    let saved = std::fs::read_to_string(s.files.dir.join("surface.json")).expect("surface.json");
    let v: serde_json::Value = serde_json::from_str(&saved).unwrap();
    assert!(
        (v["surface_pressure_pa"].as_f64().unwrap() - 101_325.0).abs() < 1.0,
        "{saved}"
    );
    cleanup(&dir);
}

#[test]
fn an_autopilot_rebooted_under_water_disagrees_with_the_saved_p0_and_depth_is_refused() {
    let dir = scratch("surface-refuse-sim");
    // The autopilot booted at 10 m: BARO2_GND_PRESS is the water's pressure there and its depth says 0.
    let sim = sim_config(&dir, 10.0, "");
    let s = Scenario::start_full("surface-refuse", CONFIG, &["--config", &sim], |files| {
        // The last run saved the surface's p0 a minute ago.
        let saved = serde_json::json!({
            "version": 1,
            "surface_pressure_pa": 101325.0,
            "source": "the autopilot's BARO2_GND_PRESS",
            "saved_unix_s": std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH).unwrap().as_secs_f64() - 60.0,
        });
        std::fs::write(files.dir.join("surface.json"), saved.to_string()).unwrap();
    });
    assert!(
        wait_until(Duration::from_secs(6), || s
            .daemon()
            .log_contains("depth refused")),
        "no refusal\n{}",
        s.dump()
    );
    assert!(s.daemon().log_contains("autopilot's depth"), "{}", s.dump());
    s.plant.arm();
    let verdict = s.operator.goto(&setpoint(0.0, 0.0, 8.0, 0.0));
    assert!(
        verdict.contains("refused") && verdict.contains("no depth"),
        "{verdict}\n{}",
        s.dump()
    );
    // Nothing moved: the outputs stay neutral.
    std::thread::sleep(Duration::from_secs(1));
    assert!(
        s.plant.last_servo().is_some_and(|p| all_neutral(&p)),
        "{}",
        s.dump()
    );
    cleanup(&dir);
}
