//! `link::Connection` / `Link` transport behaviour on loopback: MAVLink 1 acceptance, TCP (the ArduSub
//! SITL transport) including the peer closing, a `udpin` server without a peer, and loss counting
//! from sequence gaps. Peers are the `mavlink` crate's own connections.

use std::net::UdpSocket;
use std::time::Duration;

use mavlink::{
    AsyncConnectable, AsyncMavConnection, MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader,
    MavlinkVersion, TcpConfig, UdpConfig, UdpMode,
};
use rovctl::link::dialect::*;
use rovctl::link::status::{heartbeat, DaemonState};
use rovctl::link::{ConnectOptions, Connection, Ident, Link, LinkAddress, LinkError};

const AP: MavHeader = MavHeader {
    system_id: 1,
    component_id: 1,
    sequence: 0,
};

async fn udpin(options: &ConnectOptions) -> (Connection, u16) {
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = socket.local_addr().unwrap().port();
    let conn = Connection::open_config(
        UdpConfig::from_socket(socket, UdpMode::Udpin)
            .unwrap()
            .into(),
        format!("udpin:127.0.0.1:{port}"),
        options,
    )
    .await
    .unwrap();
    (conn, port)
}

async fn peer(port: u16, version: MavlinkVersion) -> mavlink::AsyncConnection<MavMessage> {
    let mut c = UdpConfig::new(format!("127.0.0.1:{port}"), UdpMode::Udpout)
        .connect_async::<MavMessage>()
        .await
        .unwrap();
    c.set_protocol_version(version);
    c
}

fn attitude(time_boot_ms: u32) -> MavMessage {
    MavMessage::ATTITUDE(ATTITUDE_DATA {
        time_boot_ms,
        ..ATTITUDE_DATA::DEFAULT
    })
}

/// Receive until a frame arrives or `timeout` passes.
async fn recv_attitude(conn: &Connection, timeout: Duration) -> Option<u32> {
    let deadline = tokio::time::Instant::now() + timeout;
    while tokio::time::Instant::now() < deadline {
        if let Some(f) = conn.recv(Duration::from_millis(100)).await.unwrap() {
            if let MavMessage::ATTITUDE(d) = f.msg {
                return Some(d.time_boot_ms);
            }
        }
    }
    None
}

#[tokio::test]
async fn mavlink1_only_when_enabled() {
    let (strict, port) = udpin(&ConnectOptions::default()).await;
    let v1 = peer(port, MavlinkVersion::V1).await;
    let v2 = peer(port, MavlinkVersion::V2).await;
    v1.send(&AP, &attitude(1)).await.unwrap();
    v2.send(&AP, &attitude(2)).await.unwrap();
    assert_eq!(
        recv_attitude(&strict, Duration::from_secs(5)).await,
        Some(2),
        "the v1 frame was skipped"
    );

    let lenient_options = ConnectOptions {
        accept_v1: true,
        ..ConnectOptions::default()
    };
    let (lenient, port) = udpin(&lenient_options).await;
    let v1 = peer(port, MavlinkVersion::V1).await;
    v1.send(&AP, &attitude(3)).await.unwrap();
    let f = loop {
        if let Some(f) = lenient.recv(Duration::from_secs(5)).await.unwrap() {
            break f;
        }
    };
    assert_eq!(f.version, MavlinkVersion::V1);
    assert_eq!(f.source(), Ident::new(1, 1));
}

#[tokio::test]
async fn recv_times_out_with_none() {
    let (conn, _port) = udpin(&ConnectOptions::default()).await;
    assert!(conn
        .recv(Duration::from_millis(200))
        .await
        .unwrap()
        .is_none());
}

#[tokio::test]
async fn udpin_without_peer_sends_nothing_and_counts_it() {
    let (conn, _port) = udpin(&ConnectOptions::default()).await;
    let sent = conn
        .send(Ident::new(1, 191), &heartbeat(DaemonState::Idle))
        .await
        .unwrap();
    assert_eq!(sent, 0);
    assert_eq!(conn.stats().snapshot().sends_without_peer, 1);
}

#[tokio::test]
async fn tcp_link_and_peer_close() {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let server = tokio::spawn(async move {
        let conn = TcpConfig::from_listener(listener)
            .unwrap()
            .connect_async::<MavMessage>()
            .await
            .unwrap();
        // Hear rovctl, answer once, then hang up.
        let (header, _) = conn.recv().await.unwrap();
        conn.send(&AP, &attitude(7)).await.unwrap();
        header
    });
    let addr = LinkAddress::parse(&format!("tcpout:127.0.0.1:{port}")).unwrap();
    let link = Link::open(&addr, &ConnectOptions::default()).await.unwrap();
    let mut sub = link.subscribe();
    link.send(Ident::new(1, 191), &heartbeat(DaemonState::Starting))
        .await
        .unwrap();
    let f = sub.next(Duration::from_secs(5)).await.unwrap().unwrap();
    assert!(matches!(f.msg, MavMessage::ATTITUDE(ref d) if d.time_boot_ms == 7));
    let header = server.await.unwrap();
    assert_eq!((header.system_id, header.component_id), (1, 191));
    // The server task ended and dropped its socket: the reader reports the closed link.
    let end = sub.next(Duration::from_secs(5)).await;
    assert!(matches!(end, Err(LinkError::Closed { .. })), "{end:?}");
    let text = end.unwrap_err().to_string();
    assert!(text.contains(&format!("tcpout:127.0.0.1:{port}")), "{text}");
    assert!(link.is_closed());
    assert!(matches!(
        link.subscribe().try_next(),
        Err(LinkError::Closed { .. })
    ));
}

#[tokio::test]
async fn tcp_refused_is_an_io_error_naming_the_address() {
    // Bind and drop to get a port nobody listens on.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let addr = LinkAddress::parse(&format!("tcpout:127.0.0.1:{port}")).unwrap();
    let err = Connection::open(&addr, &ConnectOptions::default())
        .await
        .err()
        .unwrap();
    assert!(matches!(err, LinkError::Io { .. }), "{err}");
    assert!(err.to_string().contains(&port.to_string()), "{err}");
}

#[tokio::test]
async fn sequence_gaps_count_as_lost_frames() {
    let (conn, port) = udpin(&ConnectOptions::default()).await;
    let p = peer(port, MavlinkVersion::V2).await;
    // Sequences 10, 11, 15 from (1, 1) and 200 from (1, 2): 3 lost, the other source is separate.
    for (component_id, sequence) in [(1u8, 10u8), (1, 11), (2, 200), (1, 15)] {
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message(
            MavHeader {
                system_id: 1,
                component_id,
                sequence,
            },
            &attitude(u32::from(sequence)),
        );
        p.send_raw(&MAVLinkMessageRaw::V2(raw)).await.unwrap();
    }
    let mut got = 0;
    while got < 4 {
        if conn.recv(Duration::from_secs(5)).await.unwrap().is_some() {
            got += 1;
        } else {
            panic!("frames did not arrive");
        }
    }
    let s = conn.stats().snapshot();
    assert_eq!((s.frames_received, s.frames_lost), (4, 3));
}
