//! Signing interoperability with pymavlink, the reference implementation: rovctl's signatures verify
//! in pymavlink, pymavlink's verify in rovctl. Needs `python3` with pymavlink (as `.ci/run` has), so
//! it is ignored by default: `cargo test --release --test link_pymavlink -- --ignored`, with
//! `ROVCTL_PYTHON` naming the interpreter when it is not `python3` (e.g. `.venv/bin/python`).

use std::net::UdpSocket;
use std::time::Duration;

use mavlink::{UdpConfig, UdpMode};
use rovctl::link::dialect::MavMessage;
use rovctl::link::operator::{self, OperatorRequest, CMD_HOLD, HOLD_PARAMS};
use rovctl::link::signing::{SigningKey, SigningSetup};
use rovctl::link::{Auth, ConnectOptions, Connection, Ident, LinkAddress};

const KEY_HEX: &str = "00112233445566778899aabbccddeeff0f1e2d3c4b5a69788796a5b4c3d2e1f0";

const SCRIPT: &str = r#"
import sys
from pymavlink import mavutil
key = bytes.fromhex(sys.argv[1]); port_in = int(sys.argv[2]); port_out = int(sys.argv[3])
rx = mavutil.mavlink_connection(f'udpin:127.0.0.1:{port_in}', dialect='ardupilotmega')
rx.setup_signing(key, sign_outgoing=False, allow_unsigned_callback=lambda m, msgid: False)
print('READY', flush=True)
m = rx.recv_match(type='COMMAND_LONG', blocking=True, timeout=10)
print('GOT', None if m is None else m.confirmation, None if m is None else m.get_srcSystem(), flush=True)
tx = mavutil.mavlink_connection(f'udpout:127.0.0.1:{port_out}', source_system=255,
                                source_component=190, dialect='ardupilotmega')
tx.setup_signing(key, sign_outgoing=True, link_id=4)
tx.mav.command_long_send(1, 191, 252, 0, 0, 2, 0, 0, 0, 0, 0)
print('SENT', flush=True)
"#;

fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[tokio::test]
#[ignore = "needs python3 with pymavlink"]
async fn signing_interoperates_with_pymavlink() {
    use tokio::io::{AsyncBufReadExt, BufReader};

    let key = SigningKey::parse(KEY_HEX.as_bytes()).unwrap();
    let setup = SigningSetup {
        key,
        link_id: 2,
        sign_outgoing: true,
    };
    let py_port = free_udp_port();
    // rovctl's receiving side, on a port bound here.
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    let rx_port = socket.local_addr().unwrap().port();
    let rx = Connection::open_config(
        UdpConfig::from_socket(socket, UdpMode::Udpin)
            .unwrap()
            .into(),
        format!("udpin:127.0.0.1:{rx_port}"),
        &ConnectOptions {
            signing: Some(setup.clone()),
            ..ConnectOptions::default()
        },
    )
    .await
    .unwrap();

    let python = std::env::var("ROVCTL_PYTHON").unwrap_or_else(|_| "python3".to_string());
    let mut child = tokio::process::Command::new(python)
        .args([
            "-c",
            SCRIPT,
            KEY_HEX,
            &py_port.to_string(),
            &rx_port.to_string(),
        ])
        // Without MAVLINK20, pymavlink loads its MAVLink 1 dialect, which has no signing.
        .env("MAVLINK20", "1")
        .stdout(std::process::Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .expect("python3");
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let ready = tokio::time::timeout(Duration::from_secs(20), lines.next_line())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(ready.as_deref(), Some("READY"));

    // rovctl → pymavlink: an unsigned frame (dropped there), then a signed one (kept).
    let addr = LinkAddress::parse(&format!("udpout:127.0.0.1:{py_port}")).unwrap();
    let signed = Connection::open(
        &addr,
        &ConnectOptions {
            signing: Some(setup),
            ..ConnectOptions::default()
        },
    )
    .await
    .unwrap();
    let unsigned = Connection::open(&addr, &ConnectOptions::default())
        .await
        .unwrap();
    let me = Ident::new(254, 25);
    let to = Ident::new(1, 191);
    unsigned
        .send(me, &operator::command_long(to, CMD_HOLD, HOLD_PARAMS, 9))
        .await
        .unwrap();
    signed
        .send(me, &operator::command_long(to, CMD_HOLD, HOLD_PARAMS, 1))
        .await
        .unwrap();
    let got = tokio::time::timeout(Duration::from_secs(20), lines.next_line())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(
        got.as_deref(),
        Some("GOT 1 254"),
        "pymavlink kept only the signed frame"
    );

    // pymavlink → rovctl: its signed command verifies here.
    let frame = loop {
        let f = rx
            .recv(Duration::from_secs(20))
            .await
            .unwrap()
            .expect("pymavlink's command arrives");
        if matches!(f.msg, MavMessage::COMMAND_LONG(_)) {
            break f;
        }
    };
    assert_eq!(frame.auth, Auth::Verified);
    assert_eq!(frame.source(), Ident::new(255, 190));
    let input = operator::decode(&frame.msg, frame.source(), to, None).unwrap();
    assert_eq!(input.request, Ok(OperatorRequest::Hold));
    let _ = child.wait().await;
}
