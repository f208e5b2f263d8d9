//! `rovctl sim` as a program: bad input exits 2 naming the flag or field; good input binds and says where.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

fn rovctl() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rovctl"))
}

fn fails_with(args: &[&str], needle: &str) {
    let out = rovctl().arg("sim").args(args).output().unwrap();
    assert_eq!(out.status.code(), Some(2), "{args:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(needle), "{args:?}: {err}");
}

#[test]
fn bad_flags_exit_2_and_say_why() {
    fails_with(
        &["--speed", "0"],
        "--speed: 0 is outside the allowed range [0.01, 100]",
    );
    fails_with(
        &["--listen", "udpout:127.0.0.1:1"],
        "scheme `udpout` not supported",
    );
    fails_with(&["--vehicle", "builtin:nope"], "no embedded vehicle `nope`");
    let dir = std::env::temp_dir().join(format!("rovctl-sim-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("sim.toml");
    let text = rovctl::config::builtin::get("sim.toml")
        .unwrap()
        .replace("rate_hz = 400.0", "rate_hz = 100.0");
    std::fs::write(&bad, text).unwrap();
    fails_with(
        &["--config", bad.to_str().unwrap()],
        "physics.rate_hz: 100 is outside the allowed range",
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn binds_an_ephemeral_port_and_prints_it() {
    let mut child = rovctl()
        .args(["sim", "--listen", "udpin:127.0.0.1:0", "--log", "warn"])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    child.kill().unwrap();
    let _ = child.wait();
    let port: u16 = line
        .trim()
        .strip_prefix("listening udpin:127.0.0.1:")
        .expect(&line)
        .parse()
        .unwrap();
    assert_ne!(port, 0);
}
