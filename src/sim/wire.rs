//! Frames on the wire: MAVLink 2 out, MAVLink 1 or 2 in (pymavlink starts in MAVLink 1 until it hears a
//! MAVLink 2 frame). Signed frames are accepted without checking the signature, as ArduPilot does on a
//! channel without a key. Frames that fail their CRC or carry an id or enum value the dialect does not
//! know are skipped.

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::error::MessageReadError;
use mavlink::{MavHeader, MavlinkReader};

use super::persona::Outgoing;

/// Appends the MAVLink 2 frame of `frame` to `buf`.
pub fn encode(frame: &Outgoing, buf: &mut Vec<u8>) {
    // Writing into a Vec cannot fail for lack of space; a serialisation error would be a bug in the
    // dialect code, and dropping that one frame is the right response on a telemetry link.
    if let Err(e) = mavlink::write_v2_msg(buf, frame.header, &frame.msg) {
        tracing::warn!("cannot encode {:?}: {e}", frame.msg);
    }
}

/// Every valid message in one datagram (or one chunk of a byte stream that holds whole frames).
pub fn decode(bytes: &[u8], mut each: impl FnMut(MavHeader, MavMessage)) {
    let mut reader = MavlinkReader::new(bytes);
    loop {
        match reader.read_any_message::<MavMessage>() {
            Ok((header, msg)) => each(header, msg),
            Err(MessageReadError::Parse(_)) => continue,
            Err(MessageReadError::Io(_)) => break,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::*;

    #[test]
    fn round_trip_two_frames_in_one_datagram() {
        let hb = Outgoing {
            header: MavHeader {
                system_id: 1,
                component_id: 1,
                sequence: 7,
            },
            msg: MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 1,
            }),
        };
        let mut buf = Vec::new();
        encode(&hb, &mut buf);
        encode(&hb, &mut buf);
        buf.insert(0, 0x55); // garbage before the first frame is skipped
        let mut got = Vec::new();
        decode(&buf, |h, m| got.push((h, m)));
        assert_eq!(got.len(), 2);
        assert_eq!(got[0].0, hb.header);
        assert_eq!(got[0].1, hb.msg);
    }
}
