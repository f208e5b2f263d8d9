//! Reading a `.tlog` back as MAVLink messages: the timestamp of each record and its frame parsed in
//! rovctl's dialect (ardupilotmega), MAVLink 1 or 2, with its header, as the link layer would hand it
//! over. For replays, model identification and tools; not for the control loop (it allocates per frame).
//!
//! The records are split by [`TlogReader`] (8-byte big-endian µs since the Unix epoch, then one frame,
//! its length taken from its own header), so a frame is never resynchronised on a magic byte inside a
//! timestamp. A frame whose checksum fails or whose message the dialect does not know is skipped and
//! counted ([`Reader::skipped`]), as a receiver would drop it; a truncated or unframeable record ends
//! the iteration with an error.
//!
//! ```no_run
//! use rovctl::link::MavMessage;
//! use rovctl::telemetry::tlog::Reader;
//! let mut reader = Reader::open("run.tlog")?;
//! for record in reader.by_ref() {
//!     let record = record?;
//!     if let MavMessage::ATTITUDE(a) = &record.msg {
//!         println!("{:.3} s: yaw {:.3} rad", record.time_s(), a.yaw);
//!     }
//! }
//! # Ok::<(), std::io::Error>(())
//! ```

use std::fs::File;
use std::io::{self, BufReader, Read};
use std::path::Path;

use mavlink::{MAVLinkMessageRaw, MavHeader, MavlinkReader, MavlinkVersion, Message};

use super::TlogReader;
use crate::link::MavMessage;

/// One message read back from a `.tlog`.
#[derive(Debug, Clone, PartialEq)]
pub struct Record {
    /// When it was recorded: microseconds since the Unix epoch.
    pub time_us: u64,
    /// Sender and sequence number as on the wire.
    pub header: MavHeader,
    pub version: MavlinkVersion,
    pub msg: MavMessage,
}

impl Record {
    /// The recording time in seconds since the Unix epoch.
    pub fn time_s(&self) -> f64 {
        self.time_us as f64 * 1e-6
    }
}

/// Iterates over the messages of a `.tlog` in recorded order.
pub struct Reader<R: Read> {
    entries: TlogReader<R>,
    skipped: u64,
}

impl Reader<BufReader<File>> {
    /// Opens a `.tlog` file.
    pub fn open(path: impl AsRef<Path>) -> io::Result<Self> {
        Ok(Self::new(BufReader::new(File::open(path)?)))
    }
}

impl<R: Read> Reader<R> {
    /// Reads records from any byte source.
    pub fn new(source: R) -> Self {
        Self {
            entries: TlogReader::new(source),
            skipped: 0,
        }
    }

    /// Frames skipped so far: bad checksum, or a message the dialect does not know.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }

    fn next_record(&mut self) -> Option<io::Result<Record>> {
        loop {
            let entry = match self.entries.next()? {
                Ok(entry) => entry,
                Err(e) => return Some(Err(e)),
            };
            match parse_frame(&entry.frame) {
                Some((header, version, msg)) => {
                    return Some(Ok(Record {
                        time_us: entry.time_us,
                        header,
                        version,
                        msg,
                    }))
                }
                None => self.skipped += 1,
            }
        }
    }
}

impl<R: Read> Iterator for Reader<R> {
    type Item = io::Result<Record>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_record()
    }
}

/// Parses one whole frame (magic byte first): its header, version and message, or `None` when the
/// checksum fails or the dialect does not know the message.
pub fn parse_frame(frame: &[u8]) -> Option<(MavHeader, MavlinkVersion, MavMessage)> {
    let raw = MavlinkReader::new(frame)
        .read_any_raw_message::<MavMessage>()
        .ok()?;
    match raw {
        MAVLinkMessageRaw::V1(v1) => {
            let msg =
                MavMessage::parse(MavlinkVersion::V1, v1.message_id().into(), v1.payload()).ok()?;
            let header = MavHeader {
                system_id: v1.system_id().into(),
                component_id: v1.component_id(),
                sequence: v1.sequence(),
            };
            Some((header, MavlinkVersion::V1, msg))
        }
        MAVLinkMessageRaw::V2(v2) => {
            let msg = MavMessage::parse(MavlinkVersion::V2, v2.message_id(), v2.payload()).ok()?;
            let header = MavHeader {
                system_id: v2.system_id(),
                component_id: v2.component_id(),
                sequence: v2.sequence(),
            };
            Some((header, MavlinkVersion::V2, msg))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::dialect::ATTITUDE_DATA;

    fn record_bytes(time_us: u64, header: MavHeader, msg: &MavMessage) -> Vec<u8> {
        let mut out = time_us.to_be_bytes().to_vec();
        mavlink::write_versioned_msg(&mut out, MavlinkVersion::V2, header, msg).unwrap();
        out
    }

    #[test]
    fn reads_messages_and_skips_a_corrupt_frame() {
        let header = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 7,
        };
        let msg = MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: 10,
            yaw: 1.5,
            ..ATTITUDE_DATA::DEFAULT
        });
        let mut bytes = record_bytes(1_000_000, header, &msg);
        let mut corrupt = record_bytes(2_000_000, header, &msg);
        let last = corrupt.len() - 1;
        corrupt[last] ^= 0xFF; // checksum
        bytes.extend(corrupt);
        bytes.extend(record_bytes(3_500_000, header, &msg));
        let mut reader = Reader::new(&bytes[..]);
        let got: Vec<Record> = reader.by_ref().map(|r| r.unwrap()).collect();
        assert_eq!(got.len(), 2);
        assert_eq!(reader.skipped(), 1);
        assert_eq!(got[0].msg, msg);
        assert_eq!(got[0].header, header);
        assert_eq!(got[1].time_s(), 3.5);
    }

    #[test]
    fn a_truncated_record_is_an_error() {
        let header = MavHeader::default();
        let msg = MavMessage::ATTITUDE(ATTITUDE_DATA::DEFAULT);
        let bytes = record_bytes(1, header, &msg);
        let mut reader = Reader::new(&bytes[..bytes.len() - 3]);
        assert!(reader.next().unwrap().is_err());
    }
}
