//! MAVLink 2 signing on the operator path, over loopback UDP: unsigned, badly signed and replayed
//! frames are refused and counted, valid ones accepted. The senders use the `mavlink` crate's own
//! signing (`SigningConfig` / `SigningData`), an implementation independent of rovctl's verifier; the
//! last test checks the other direction (rovctl signs, the crate verifies).

use std::net::UdpSocket;
use std::sync::Arc;
use std::time::Duration;

use mavlink::{
    AsyncConnectable, AsyncMavConnection, MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader,
    SigningConfig, SigningData, UdpConfig, UdpMode,
};
use rovctl::link::dialect::*;
use rovctl::link::operator;
use rovctl::link::signing::{AuthCounters, AuthRefusal, OperatorGate, SigningKey, SigningSetup};
use rovctl::link::{Auth, ConnectOptions, Connection, Frame, Ident, Link, LinkAddress};

const KEY: [u8; 32] = *b"rovctl-test-key-0123456789abcdef";
const WRONG: [u8; 32] = [0x5a; 32];
const US: Ident = Ident::new(1, 191);

fn hold_command(confirmation: u8) -> MavMessage {
    operator::command_long(US, operator::CMD_HOLD, operator::HOLD_PARAMS, confirmation)
}

fn gcs(component_id: u8) -> MavHeader {
    MavHeader {
        system_id: 255,
        component_id,
        sequence: 0,
    }
}

/// rovctl's side: a signing `udpin` link on a free port.
async fn daemon_link() -> (Arc<Link>, u16) {
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = socket.local_addr().unwrap().port();
    let options = ConnectOptions {
        signing: Some(SigningSetup {
            key: SigningKey::from_bytes(KEY),
            link_id: 0,
            sign_outgoing: true,
        }),
        ..ConnectOptions::default()
    };
    let conn = Connection::open_config(
        UdpConfig::from_socket(socket, UdpMode::Udpin)
            .unwrap()
            .into(),
        format!("udpin:127.0.0.1:{port}"),
        &options,
    )
    .await
    .unwrap();
    (Arc::new(Link::spawn(conn)), port)
}

/// An operator sender built on the crate, optionally signing with `key`.
async fn crate_sender(port: u16, key: Option<[u8; 32]>) -> mavlink::AsyncConnection<MavMessage> {
    let mut conn = UdpConfig::new(format!("127.0.0.1:{port}"), UdpMode::Udpout)
        .connect_async::<MavMessage>()
        .await
        .unwrap();
    if let Some(key) = key {
        conn.setup_signing(Some(SigningConfig::new(key, 7, true, false)));
    }
    conn
}

async fn next_operator_frame(sub: &mut rovctl::link::Subscription) -> Frame {
    sub.wait_for(
        tokio::time::Instant::now() + Duration::from_secs(5),
        |f: &Frame| operator::is_operator_message(&f.msg, US).then(|| f.clone()),
    )
    .await
    .unwrap()
    .expect("the operator frame arrives")
}

#[tokio::test]
async fn unsigned_bad_and_replayed_are_refused_and_counted() {
    let (link, port) = daemon_link().await;
    let mut sub = link.subscribe();
    let mut gate = OperatorGate::new(true);

    // Unsigned.
    let plain = crate_sender(port, None).await;
    plain.send(&gcs(190), &hold_command(0)).await.unwrap();
    let f = next_operator_frame(&mut sub).await;
    assert_eq!(f.auth, Auth::Unsigned);
    let refused = operator::authenticate(&mut gate, &f, US).unwrap_err();
    let reply = operator::reply(&refused, refused.request.as_ref().map(|_| None));
    let Some(MavMessage::COMMAND_ACK(ack)) = reply.ack else {
        panic!("{reply:?}")
    };
    assert_eq!(
        (ack.result, ack.result_param2),
        (MavResult::MAV_RESULT_DENIED, 7)
    );
    assert_eq!((ack.target_system, ack.target_component), (255, 190));
    assert!(reply.text.contains("unsigned"), "{}", reply.text);

    // Signed with another key.
    let wrong = crate_sender(port, Some(WRONG)).await;
    wrong.send(&gcs(191), &hold_command(0)).await.unwrap();
    let f = next_operator_frame(&mut sub).await;
    assert_eq!(f.auth, Auth::BadSignature);
    assert_eq!(gate.admit(f.auth), Err(AuthRefusal::BadSignature));

    // Signed with the key: accepted.
    let good = crate_sender(port, Some(KEY)).await;
    good.send(&gcs(192), &hold_command(0)).await.unwrap();
    let f = next_operator_frame(&mut sub).await;
    assert_eq!(f.auth, Auth::Verified);
    assert!(gate.admit(f.auth).is_ok());
    let input = operator::decode(&f.msg, f.source(), US, None).unwrap();
    assert_eq!(input.request, Ok(operator::OperatorRequest::Hold));

    // One correctly signed frame, captured and sent twice: the copy is a replay.
    let signer = SigningData::from_config(SigningConfig::new(KEY, 9, true, false));
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message_for_signing(gcs(193), &hold_command(1));
    signer.sign_message(&mut raw);
    let replayer = crate_sender(port, None).await;
    for _ in 0..2 {
        replayer
            .send_raw(&MAVLinkMessageRaw::V2(raw))
            .await
            .unwrap();
    }
    let first = next_operator_frame(&mut sub).await;
    let copy = next_operator_frame(&mut sub).await;
    assert_eq!(first.auth, Auth::Verified);
    assert_eq!(copy.auth, Auth::Replayed);
    assert!(gate.admit(first.auth).is_ok());
    assert_eq!(gate.admit(copy.auth), Err(AuthRefusal::Replayed));

    // A tampered copy (payload byte flipped, CRC fixed up by re-serialising) fails the signature.
    let mut forged = MAVLinkV2MessageRaw::new();
    forged.serialize_message_for_signing(gcs(193), &hold_command(2));
    forged
        .signature_timestamp_bytes_mut()
        .copy_from_slice(raw.signature_timestamp_bytes());
    *forged.signature_link_id_mut() = raw.signature_link_id();
    let sig: Vec<u8> = raw.signature_value().to_vec();
    forged.signature_value_mut().copy_from_slice(&sig);
    replayer
        .send_raw(&MAVLinkMessageRaw::V2(forged))
        .await
        .unwrap();
    let f = next_operator_frame(&mut sub).await;
    assert_eq!(f.auth, Auth::BadSignature);
    assert_eq!(gate.admit(f.auth), Err(AuthRefusal::BadSignature));

    assert_eq!(
        gate.counters(),
        AuthCounters {
            accepted: 2,
            unsigned: 1,
            bad_signature: 2,
            replayed: 1
        }
    );
}

#[tokio::test]
async fn unsigned_telemetry_still_flows_on_a_signing_link() {
    let (link, port) = daemon_link().await;
    let mut sub = link.subscribe();
    let autopilot = crate_sender(port, None).await;
    let attitude = MavMessage::ATTITUDE(ATTITUDE_DATA::DEFAULT);
    autopilot
        .send(
            &MavHeader {
                system_id: 1,
                component_id: 1,
                sequence: 0,
            },
            &attitude,
        )
        .await
        .unwrap();
    let f = sub
        .wait_for(
            tokio::time::Instant::now() + Duration::from_secs(5),
            |f: &Frame| matches!(f.msg, MavMessage::ATTITUDE(_)).then(|| f.clone()),
        )
        .await
        .unwrap()
        .unwrap();
    assert_eq!(f.auth, Auth::Unsigned, "delivered, marked unsigned");
    assert!(!operator::is_operator_message(&f.msg, US));
}

#[tokio::test]
async fn rovctl_signatures_verify_in_the_crate() {
    // The crate receiver accepts only frames signed with KEY (allow_unsigned = false).
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = socket.local_addr().unwrap().port();
    let mut receiver = UdpConfig::from_socket(socket, UdpMode::Udpin)
        .unwrap()
        .connect_async::<MavMessage>()
        .await
        .unwrap();
    receiver.setup_signing(Some(SigningConfig::new(KEY, 0, false, false)));

    let addr = LinkAddress::parse(&format!("udpout:127.0.0.1:{port}")).unwrap();
    let signed = Connection::open(
        &addr,
        &ConnectOptions {
            signing: Some(SigningSetup {
                key: SigningKey::from_bytes(KEY),
                link_id: 3,
                sign_outgoing: true,
            }),
            ..ConnectOptions::default()
        },
    )
    .await
    .unwrap();
    let unsigned = Connection::open(&addr, &ConnectOptions::default())
        .await
        .unwrap();
    let me = Ident::new(255, 25);
    // Unsigned first (must be dropped by the receiver), then three signed ones.
    unsigned.send(me, &hold_command(9)).await.unwrap();
    for confirmation in 0..3 {
        signed.send(me, &hold_command(confirmation)).await.unwrap();
    }
    let mut seen = vec![];
    for _ in 0..3 {
        let (header, msg) = tokio::time::timeout(Duration::from_secs(5), receiver.recv())
            .await
            .expect("signed frames pass the crate's verifier")
            .unwrap();
        assert_eq!((header.system_id, header.component_id), (255, 25));
        let MavMessage::COMMAND_LONG(d) = msg else {
            panic!()
        };
        seen.push(d.confirmation);
    }
    assert_eq!(
        seen,
        vec![0, 1, 2],
        "the unsigned frame was dropped, the signed ones kept"
    );
}
