//! Issue 11 item 4: `rovctl goto … --wait` and `hold --wait` from the command line, against the daemon
//! flying the built-in plant. The CLI keeps a ground-station heartbeat going (so rovctl never declares the
//! operator lost), prints a progress line, and exits 0 once the target is reached; the plant's own raw
//! depth (SCALED_PRESSURE2 and the sim's world) says it really got there. Ctrl-C sends the
//! `--on-interrupt` action and exits 130.

mod daemon_support;

use std::process::{Command, Stdio};
use std::time::Duration;

use daemon_support::*;

struct Rig {
    plant: Plant,
    daemon: Proc,
    port: u16,
    dir: std::path::PathBuf,
}

/// Plant and daemon with the operator endpoint listening on a loopback port, as on the vehicle.
fn rig(name: &str) -> Rig {
    let dir = scratch(name);
    let plant = Plant::start(&[]);
    let files = DaemonFiles::new(&dir, BASE_CONFIG);
    let port = free_udp_port();
    let daemon = Proc::spawn_cmd(
        "rovctl run",
        Command::new(bin())
            .args(["run", "--config"])
            .arg(&files.config)
            .args([
                "--autopilot",
                &format!("udpout:127.0.0.1:{}", plant.port),
                "--operator",
                &format!("udpin:127.0.0.1:{port}"),
                "--state-file",
            ])
            .arg(&files.state)
            .arg("--telemetry-dir")
            .arg(&files.telemetry)
            .env("RUST_LOG", "info"),
    );
    assert!(
        daemon.wait_log("deadman script alive", Duration::from_secs(30)),
        "{}",
        daemon.dump()
    );
    plant.arm();
    Rig {
        plant,
        daemon,
        port,
        dir,
    }
}

fn depth_m(plant: &Plant) -> f64 {
    let mark = plant.peer.mark();
    std::thread::sleep(Duration::from_millis(600));
    mean(&plant.depths(mark).iter().map(|d| d.1).collect::<Vec<_>>())
}

fn cli(r: &Rig, args: &[&str]) -> Command {
    let mut c = Command::new(bin());
    c.args(args)
        .args(["--connect", &format!("udpout:127.0.0.1:{}", r.port)])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    c
}

#[test]
fn goto_wait_reaches_the_target_and_keeps_the_operator_present() {
    let r = rig("wait-goto");
    let out = cli(
        &r,
        &[
            "goto",
            "0",
            "0",
            "1.5",
            "0",
            "--wait",
            "--wait-timeout",
            "60",
        ],
    )
    .output()
    .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{stdout}\n{}", r.daemon.dump());
    assert!(stdout.contains("accepted goto"), "{stdout}");
    assert!(
        stdout.contains("rovctl engaged") && stdout.contains("distance"),
        "{stdout}"
    );
    assert!(
        stdout.contains("reached (within 0.2 m and 5 deg)"),
        "{stdout}"
    );
    let d = depth_m(&r.plant);
    assert!((d - 1.5).abs() < 0.25, "plant at {d:.2} m\n{stdout}");
    // The CLI's heartbeat kept the operator present all along.
    assert!(
        !r.daemon.log_contains("operator lost"),
        "{}",
        r.daemon.dump()
    );
    // Bad flags are exit 2 naming the flag, before anything is sent.
    let bad = cli(&r, &["hold", "--wait", "--tolerance-m", "0"])
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--tolerance-m"));
    cleanup(&r.dir);
}

#[test]
fn ctrl_c_while_waiting_sends_the_interrupt_action() {
    let r = rig("wait-interrupt");
    let child = cli(
        &r,
        &[
            "goto",
            "0",
            "0",
            "4",
            "0",
            "--wait",
            "--on-interrupt",
            "release",
        ],
    )
    .spawn()
    .unwrap();
    std::thread::sleep(Duration::from_secs(4));
    let pid = child.id().to_string();
    assert!(Command::new("kill")
        .args(["-INT", &pid])
        .status()
        .unwrap()
        .success());
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(130), "{stdout}");
    assert!(stdout.contains("interrupted: sending Release"), "{stdout}");
    assert!(
        r.daemon
            .wait_log("Release) accepted", Duration::from_secs(3)),
        "{stdout}\n{}",
        r.daemon.dump()
    );
    // Released: every output back at 1500 µs.
    std::thread::sleep(Duration::from_millis(500));
    assert!(
        r.plant.last_servo().is_some_and(|p| all_neutral(&p)),
        "{}",
        r.daemon.dump()
    );
    // hold --wait reaches at once where the vehicle is.
    let out = cli(
        &r,
        &[
            "hold",
            "--wait",
            "--tolerance-m",
            "0.5",
            "--tolerance-deg",
            "10",
            "--wait-timeout",
            "30",
        ],
    )
    .output()
    .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{stdout}\n{}", r.daemon.dump());
    assert!(stdout.contains("reached"), "{stdout}");
    cleanup(&r.dir);
}
