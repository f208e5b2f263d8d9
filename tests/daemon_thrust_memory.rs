//! The thrust-effectiveness estimate kept between runs (src/daemon/thrust_memory.rs): a daemon started
//! beside a saved `effectiveness.json` flies from it, corrects it by the first move on a plant whose
//! thrust is as the tables say (the built-in plant: κ = 1), and saves the correction; a file learnt with
//! another vehicle file is not used, and the log says why.

mod daemon_support;

use std::time::Duration;

use daemon_support::*;

fn set_a_name() -> String {
    rovctl::config::vehicle::load(None).expect("set A").name
}

fn saved(vehicle: &str, kappa: [f64; 3]) -> String {
    serde_json::json!({
        "version": 1,
        "kappa": kappa,
        "vehicle": vehicle,
        "saved_unix_s": std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH).unwrap().as_secs_f64() - 60.0,
    })
    .to_string()
}

/// The plant and a PID daemon whose state directory holds `effectiveness_json` before it starts.
fn start_beside(name: &str, effectiveness_json: &str) -> Scenario {
    Scenario::start_full(
        name,
        &merge_config(BASE_CONFIG, "[control]\ncontroller = \"pid\"\n"),
        &[],
        |files| std::fs::write(files.dir.join("effectiveness.json"), effectiveness_json).unwrap(),
    )
}

fn saved_heave(files: &DaemonFiles) -> Option<f64> {
    let text = std::fs::read_to_string(files.dir.join("effectiveness.json")).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    v["kappa"][1].as_f64()
}

#[test]
fn a_saved_factor_starts_the_next_run_and_the_first_move_corrects_it() {
    let s = start_beside("thrust-memory", &saved(&set_a_name(), [1.0, 2.0, 1.0]));
    let (_, line) = s
        .daemon()
        .log_line("thrust per N from an earlier run")
        .unwrap_or_else(|| panic!("saved factor not used\n{}", s.dump()));
    assert!(line.contains("heave ×2.00"), "{line}");
    // The dive to 2 m moves the reference in heave: the built-in plant's thrust is the tables' (κ 1),
    // so the estimate falls from the saved 2 and the file follows it.
    s.arm_and_go(2.0);
    assert!(
        wait_until(Duration::from_secs(40), || saved_heave(&s.files)
            .is_some_and(|k| k < 1.8)),
        "heave factor saved: {:?}\n{}",
        saved_heave(&s.files),
        s.dump()
    );
}

#[test]
fn a_factor_learnt_with_another_vehicle_file_is_not_used() {
    let s = start_beside(
        "thrust-memory-foreign",
        &saved("another vehicle", [1.0, 2.0, 1.0]),
    );
    assert!(
        s.daemon()
            .log_contains("learnt with the vehicle \"another vehicle\""),
        "{}",
        s.dump()
    );
    assert!(
        !s.daemon().log_contains("thrust per N from an earlier run"),
        "{}",
        s.dump()
    );
}
