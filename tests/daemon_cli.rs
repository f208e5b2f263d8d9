//! `rovctl run`, `rovctl check-config` and `rovctl neutral` at their edges: bad configuration (exit 2,
//! nothing sent), no autopilot (exit 1, a clear message), nothing to restore, and a state file left by
//! a crashed daemon (its originals are the truth).

mod daemon_support;

use std::net::UdpSocket;
use std::process::Command;
use std::time::{Duration, Instant};

use daemon_support::*;

/// A UDP socket standing in for the autopilot: counts what it receives.
fn silent_autopilot() -> (UdpSocket, u16) {
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    s.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let port = s.local_addr().unwrap().port();
    (s, port)
}

fn datagrams_within(s: &UdpSocket, window: Duration) -> usize {
    let until = Instant::now() + window;
    let mut buf = [0u8; 2048];
    let mut n = 0;
    while Instant::now() < until {
        if s.recv_from(&mut buf).is_ok() {
            n += 1;
        }
    }
    n
}

#[test]
fn bad_config_is_exit_2_naming_the_field_and_nothing_is_sent() {
    let dir = scratch("badcfg");
    let (sock, port) = silent_autopilot();
    for (text, field) in [
        ("[control]\nrate_hz = 500.0\n", "control.rate_hz"),
        (
            "[failsafe]\ntelemetry_max_age_s = -1.0\n",
            "failsafe.telemetry_max_age_s",
        ),
        ("[link]\noperator = \"udp:nowhere\"\n", "link.operator"),
        ("[output]\nmode = \"full_send\"\n", "line 2"),
        ("[vehicle]\nmpc = \"builtin:nope.toml\"\n", "vehicle.mpc"),
        ("[estimate]\nwater_density_kg_m3 = 0.0\n", "estimate"),
    ] {
        let cfg = dir.join("bad.toml");
        std::fs::write(&cfg, text).unwrap();
        let out = Command::new(bin())
            .args(["run", "--config"])
            .arg(&cfg)
            .args([
                "--autopilot",
                &format!("udpout:127.0.0.1:{port}"),
                "--state-file",
            ])
            .arg(dir.join("state.json"))
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{text}: {stderr}");
        assert!(stderr.contains(field), "{text}: {stderr}");
        assert!(!dir.join("state.json").exists());
        let check = Command::new(bin())
            .args(["check-config"])
            .arg(&cfg)
            .output()
            .unwrap();
        assert_eq!(check.status.code(), Some(2), "check-config {text}");
    }
    // A bad address on the command line is bad input too.
    let out = Command::new(bin())
        .args(["run", "--autopilot", "udp:nowhere", "--state-file"])
        .arg(dir.join("state.json"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("link.autopilot") && stderr.contains("accepted forms"),
        "{stderr}"
    );
    assert_eq!(
        datagrams_within(&sock, Duration::from_millis(300)),
        0,
        "a bad config must send nothing"
    );
    let ok = Command::new(bin())
        .args(["check-config"])
        .arg(&{
            let p = dir.join("ok.toml");
            std::fs::write(&p, BASE_CONFIG).unwrap();
            p
        })
        .output()
        .unwrap();
    assert_eq!(ok.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&ok.stdout).contains(": ok ("));
    cleanup(&dir);
}

#[test]
fn no_autopilot_heartbeat_is_exit_1_with_a_clear_error() {
    let dir = scratch("nohb");
    let (sock, port) = silent_autopilot();
    let files = DaemonFiles::new(&dir, "[link]\nheartbeat_wait_s = 1.0\n");
    let t0 = Instant::now();
    let out = Command::new(bin())
        .args(["run", "--config"])
        .arg(&files.config)
        .args([
            "--autopilot",
            &format!("udpout:127.0.0.1:{port}"),
            "--state-file",
        ])
        .arg(&files.state)
        .args(["--telemetry-dir", ""])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("no ArduSub heartbeat"), "{stderr}");
    assert!(t0.elapsed() < Duration::from_secs(20));
    assert!(!files.state.exists(), "nothing saved, nothing changed");
    // Meanwhile it announced itself (so a UDP server learns where it is), and sent nothing else.
    let mut buf = [0u8; 2048];
    let mut frames = Vec::new();
    while let Ok((n, _)) = sock.recv_from(&mut buf) {
        parse_datagram(&buf[..n], Instant::now(), &mut frames);
    }
    assert!(!frames.is_empty(), "no heartbeat while waiting");
    for f in &frames {
        assert!(
            matches!(&f.msg, rovctl::link::MavMessage::HEARTBEAT(h)
                if h.mavtype == rovctl::link::dialect::MavType::MAV_TYPE_ONBOARD_CONTROLLER),
            "only heartbeats before the autopilot answers: {:?}",
            f.msg
        );
    }
    cleanup(&dir);
}

#[test]
fn neutral_without_a_state_file_has_nothing_to_do() {
    let dir = scratch("nostate");
    let files = DaemonFiles::new(&dir, BASE_CONFIG);
    let (code, log) = run_neutral(&files, free_udp_port());
    assert_eq!(code, 0, "{log}");
    assert!(log.contains("nothing to restore"), "{log}");
    cleanup(&dir);
}

/// A daemon killed without restoring leaves its output functions and the state file; the next start
/// restores the file's originals first and keeps them as the truth, so its own exit puts the motor
/// functions back (not the crashed daemon's Script functions).
#[test]
fn a_crashed_daemons_state_file_is_restored_first() {
    let plant = Plant::start(&[]);
    let dir = scratch("crash");
    let files = DaemonFiles::new(&dir, BASE_CONFIG);
    let op = Operator::new();
    let mut first = start_daemon(&files, plant.port, op.port);
    assert!(
        first.wait_log("running:", Duration::from_secs(60)),
        "{}",
        first.dump()
    );
    assert_eq!(plant.servo_functions()[0], 94.0);
    first.signal("KILL");
    first.wait_exit(Duration::from_secs(5));
    assert!(files.state.exists());

    let mut second = start_daemon(&files, plant.port, op.port);
    assert!(
        second.wait_log("running:", Duration::from_secs(60)),
        "{}",
        second.dump()
    );
    assert!(
        second.log_contains("from an earlier run"),
        "{}",
        second.dump()
    );
    assert_eq!(plant.servo_functions()[0], 94.0);
    second.signal("TERM");
    assert_eq!(
        second.wait_exit(Duration::from_secs(20)),
        Some(0),
        "{}",
        second.dump()
    );
    assert_eq!(
        plant.servo_functions(),
        [33.0, 34.0, 35.0, 36.0, 37.0, 38.0, 39.0, 40.0]
    );
    assert!(!files.state.exists());
    cleanup(&dir);
}
