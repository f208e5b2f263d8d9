//! Telemetry recorders: `.tlog` frames read back and parsed by the mavlink crate, rotation and the size cap,
//! CSV rows read back, a full queue dropping records instead of blocking the caller, and recording without
//! a heap allocation on the caller's thread (the control loop).

mod alloc_support;
mod common;

use std::fs;
use std::path::Path;

use mavlink::dialects::ardupilotmega::{
    MavAutopilot, MavMessage, MavModeFlag, MavState, MavType, ATTITUDE_DATA, HEARTBEAT_DATA,
    RC_CHANNELS_OVERRIDE_DATA,
};
use mavlink::{MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader, MavlinkReader};
use rovctl::telemetry::{CsvRecorder, RecorderSettings, TlogReader, TlogRecorder};

/// A fresh, empty directory under the system temp dir for one test.
fn test_dir(name: &str) -> common::TestDir {
    common::test_dir("rovctl-telemetry", name)
}

fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn attitude(k: u32) -> MavMessage {
    MavMessage::ATTITUDE(ATTITUDE_DATA {
        time_boot_ms: 1000 + 50 * k,
        roll: 0.01 * k as f32,
        pitch: -0.02,
        yaw: 1.5,
        rollspeed: 0.0,
        pitchspeed: 0.0,
        yawspeed: 0.1,
    })
}

fn rc_override(pwm: u16) -> MavMessage {
    MavMessage::RC_CHANNELS_OVERRIDE(RC_CHANNELS_OVERRIDE_DATA {
        target_system: 1,
        target_component: 1,
        chan1_raw: pwm,
        chan2_raw: pwm,
        chan3_raw: 1500,
        chan4_raw: 1500,
        chan5_raw: 1500,
        chan6_raw: 1500,
        chan7_raw: 1500,
        chan8_raw: 1500,
        ..RC_CHANNELS_OVERRIDE_DATA::DEFAULT
    })
}

const DAEMON: MavHeader = MavHeader {
    system_id: 1,
    component_id: 191,
    sequence: 0,
};
const AUTOPILOT: MavHeader = MavHeader {
    system_id: 1,
    component_id: 1,
    sequence: 0,
};
const T0_US: u64 = 1_767_225_600_000_000; // 2026-01-01T00:00:00Z

fn parse(frame: &[u8]) -> (MavHeader, MavMessage) {
    let mut reader = MavlinkReader::new(frame);
    reader
        .read_any_message::<MavMessage>()
        .expect("frame parses with the mavlink crate")
}

fn read_all(path: &Path) -> Vec<rovctl::telemetry::TlogEntry> {
    TlogReader::open(path)
        .unwrap()
        .collect::<Result<Vec<_>, _>>()
        .unwrap()
}

#[test]
fn recording_does_not_allocate_on_the_callers_thread() {
    // The writer thread may allocate (file buffers); the control loop that records must not.
    let dir = test_dir("no-alloc");
    let tlog = TlogRecorder::create(dir.join("run.tlog"), &RecorderSettings::default()).unwrap();
    let csv = CsvRecorder::create(
        dir.join("run.csv"),
        ["t_s", "z_m", "pwm_us"],
        &RecorderSettings::default(),
    )
    .unwrap();
    let header = MavHeader {
        system_id: 1,
        component_id: 191,
        sequence: 0,
    };
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message(header, &rc_override(1600));
    let ((), allocations) = alloc_support::allocations_in(|| {
        for k in 0..500u32 {
            let t_us = 1_000_000 + 50_000 * u64::from(k);
            assert!(tlog.record_message(t_us, header, &attitude(k)));
            assert!(tlog.record_frame(t_us, raw.raw_bytes()));
            assert!(csv.record([f64::from(k) * 0.05, 1.0, 1600.0]));
        }
    });
    assert_eq!(allocations, 0, "heap allocations while recording");
    assert_eq!(tlog.finish().unwrap().written, 1000);
    assert_eq!(csv.finish().unwrap().written, 500);
}

#[test]
fn tlog_frames_read_back_and_parse() {
    let dir = test_dir("roundtrip");
    let path = dir.join("run.tlog");
    let rec = TlogRecorder::create(&path, &RecorderSettings::default()).unwrap();

    let mut sent = Vec::new();
    for k in 0..50u32 {
        let t = T0_US + u64::from(k) * 50_000;
        let (header, msg) = match k % 3 {
            0 => (AUTOPILOT, attitude(k)),
            1 => (
                MavHeader {
                    system_id: 255,
                    ..DAEMON
                },
                rc_override(1500 + k as u16),
            ),
            _ => (DAEMON, heartbeat()),
        };
        let header = MavHeader {
            sequence: k as u8,
            ..header
        };
        assert!(rec.record_message(t, header, &msg));
        sent.push((t, header, msg));
    }
    let stats = rec.finish().unwrap();
    assert_eq!(stats.queued, 50);
    assert_eq!(stats.written, 50);
    assert_eq!(
        stats.dropped_full + stats.dropped_invalid + stats.dropped_io,
        0
    );

    // The file format itself, independent of TlogReader: 8-byte big-endian µs, then the MAVLink 2 magic.
    let bytes = fs::read(&path).unwrap();
    assert_eq!(stats.bytes_written, bytes.len() as u64);
    assert_eq!(u64::from_be_bytes(bytes[..8].try_into().unwrap()), T0_US);
    assert_eq!(bytes[8], 0xFD);

    let entries = read_all(&path);
    assert_eq!(entries.len(), sent.len());
    for (entry, (t, header, msg)) in entries.iter().zip(&sent) {
        assert_eq!(entry.time_us, *t);
        let (h, m) = parse(&entry.frame);
        assert_eq!(h, *header);
        assert_eq!(m, *msg);
    }
}

#[test]
fn tlog_records_raw_frames_byte_for_byte() {
    let dir = test_dir("raw");
    let path = dir.join("raw.tlog");
    let rec = TlogRecorder::create(&path, &RecorderSettings::default()).unwrap();
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message(DAEMON, &rc_override(1620));
    let wire = raw.raw_bytes().to_vec();
    assert!(rec.record_raw(T0_US, &MAVLinkMessageRaw::V2(raw)));
    // A MAVLink 1 frame, as a v1-only peer would send it.
    let mut v1 = Vec::new();
    mavlink::write_v1_msg(&mut v1, AUTOPILOT, &heartbeat()).unwrap();
    assert!(rec.record_frame(T0_US + 1, &v1));
    rec.finish().unwrap();

    let entries = read_all(&path);
    assert_eq!(entries.len(), 2);
    assert_eq!(entries[0].frame, wire);
    assert_eq!(entries[1].frame, v1);
    assert_eq!(entries[1].time_us, T0_US + 1);
    assert_eq!(parse(&entries[1].frame).1, heartbeat());
}

#[test]
fn tlog_refuses_what_is_not_one_frame() {
    let dir = test_dir("invalid");
    let rec = TlogRecorder::create(dir.join("x.tlog"), &RecorderSettings::default()).unwrap();
    let mut v2 = Vec::new();
    mavlink::write_v2_msg(&mut v2, DAEMON, &heartbeat()).unwrap();
    assert!(!rec.record_frame(T0_US, &[]));
    assert!(!rec.record_frame(T0_US, &[0x55; 20]), "no magic byte");
    assert!(
        !rec.record_frame(T0_US, &v2[..v2.len() - 1]),
        "one byte short"
    );
    let mut two = v2.clone();
    two.extend_from_slice(&v2);
    assert!(!rec.record_frame(T0_US, &two), "two frames");
    assert!(rec.record_frame(T0_US, &v2));
    let stats = rec.finish().unwrap();
    assert_eq!(stats.dropped_invalid, 4);
    assert_eq!(stats.written, 1);
}

/// Bytes of one `.tlog` record of an unsigned MAVLink 2 HEARTBEAT: 8 (time) + 10 (header) + 9 + 2 (crc).
const HEARTBEAT_RECORD_BYTES: u64 = 8 + 10 + 9 + 2;

#[test]
fn tlog_rotates_at_the_cap_and_keeps_k_files() {
    let dir = test_dir("rotate");
    let path = dir.join("run.tlog");
    let settings = RecorderSettings {
        max_file_bytes: 4096,
        keep_files: 2,
        ..RecorderSettings::default()
    };
    let rec = TlogRecorder::create(&path, &settings).unwrap();
    let n = 1000u64;
    for k in 0..n {
        // The queue (4096) holds all 1000 records, so none is dropped whatever the writer's pace.
        assert!(rec.record_message(T0_US + k, DAEMON, &heartbeat()));
    }
    let stats = rec.finish().unwrap();
    assert_eq!(stats.written, n);

    let per_file = 4096 / HEARTBEAT_RECORD_BYTES; // 141 whole records fit under the cap
    let files_made = n.div_ceil(per_file); // 8
    assert_eq!(stats.rotations, files_made - 1);

    let current = read_all(&path);
    let older = read_all(&dir.join("run.1.tlog"));
    let oldest = read_all(&dir.join("run.2.tlog"));
    assert!(
        !dir.join("run.3.tlog").exists(),
        "only keep_files = 2 old files"
    );
    for p in [&path, &dir.join("run.1.tlog"), &dir.join("run.2.tlog")] {
        assert!(
            fs::metadata(p).unwrap().len() <= 4096,
            "{} over the cap",
            p.display()
        );
    }
    // The newest records are in the current file, the two full files before it hold the records just before.
    let last_file = n - (files_made - 1) * per_file;
    assert_eq!(current.len() as u64, last_file);
    assert_eq!(older.len() as u64, per_file);
    assert_eq!(oldest.len() as u64, per_file);
    let times: Vec<u64> = oldest
        .iter()
        .chain(&older)
        .chain(&current)
        .map(|e| e.time_us)
        .collect();
    let expected: Vec<u64> = (n - times.len() as u64..n).map(|k| T0_US + k).collect();
    assert_eq!(
        times, expected,
        "contiguous, in order, ending with the last record"
    );
    for e in current.iter().chain(&older).chain(&oldest) {
        assert_eq!(parse(&e.frame).1, heartbeat());
    }
}

#[test]
fn tlog_moves_a_previous_run_aside_instead_of_overwriting_it() {
    let dir = test_dir("previous");
    let path = dir.join("run.tlog");
    let rec = TlogRecorder::create(&path, &RecorderSettings::default()).unwrap();
    rec.record_message(T0_US, DAEMON, &attitude(1));
    rec.finish().unwrap();
    let first = fs::read(&path).unwrap();

    let rec = TlogRecorder::create(&path, &RecorderSettings::default()).unwrap();
    rec.record_message(T0_US + 10, DAEMON, &attitude(2));
    rec.finish().unwrap();
    assert_eq!(fs::read(dir.join("run.1.tlog")).unwrap(), first);
    let now = read_all(&path);
    assert_eq!(now.len(), 1);
    assert_eq!(now[0].time_us, T0_US + 10);
}

#[test]
fn csv_header_and_rows_read_back() {
    let dir = test_dir("csv");
    let path = dir.join("control.csv");
    let columns = ["t_s", "z_m", "z_ref_m", "pwm1_us"];
    let rec = CsvRecorder::create(&path, columns, &RecorderSettings::default()).unwrap();
    let rows: Vec<[f64; 4]> = (0..20)
        .map(|k| {
            [
                0.05 * k as f64,
                1.0 + 1e-3 * k as f64,
                2.0,
                1500.0 + k as f64,
            ]
        })
        .collect();
    for row in &rows {
        assert!(rec.record(*row));
    }
    rec.finish().unwrap();
    let text = fs::read_to_string(&path).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("t_s,z_m,z_ref_m,pwm1_us"));
    let back: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|f| f.parse::<f64>().unwrap()).collect())
        .collect();
    assert_eq!(back.len(), rows.len());
    for (b, r) in back.iter().zip(&rows) {
        assert_eq!(b.as_slice(), r.as_slice(), "values read back exactly");
    }
}

#[test]
fn csv_rotated_files_each_start_with_the_header() {
    let dir = test_dir("csvrot");
    let path = dir.join("c.csv");
    let settings = RecorderSettings {
        max_file_bytes: 4096,
        keep_files: 3,
        ..RecorderSettings::default()
    };
    let rec = CsvRecorder::create(&path, ["t_s", "x_m"], &settings).unwrap();
    for k in 0..2000 {
        rec.record([k as f64, 0.5]);
    }
    let stats = rec.finish().unwrap();
    assert!(stats.rotations >= 3);
    for p in [
        path.clone(),
        dir.join("c.1.csv"),
        dir.join("c.2.csv"),
        dir.join("c.3.csv"),
    ] {
        let text = fs::read_to_string(&p).unwrap();
        assert!(
            text.starts_with("t_s,x_m\n"),
            "{} has the header",
            p.display()
        );
        assert!(text.len() <= 4096);
        assert!(text.lines().skip(1).all(|l| l.split(',').count() == 2));
    }
    assert!(!dir.join("c.4.csv").exists());
    // the newest row is the last line of the current file
    let text = fs::read_to_string(&path).unwrap();
    assert_eq!(text.lines().last(), Some("1999,0.5"));
}

#[test]
fn csv_column_names_are_checked() {
    let dir = test_dir("csvcols");
    let err = CsvRecorder::create(
        dir.join("c.csv"),
        ["t_s", "bad,name"],
        &RecorderSettings::default(),
    )
    .err()
    .map(|e| e.to_string())
    .unwrap_or_default();
    assert!(err.contains("columns") && err.contains("bad,name"), "{err}");
    assert!(
        CsvRecorder::create(dir.join("c.csv"), ["t_s", ""], &RecorderSettings::default()).is_err()
    );
}

/// The writer is stuck (its file is a FIFO nobody reads): recording must drop and count, not wait.
#[cfg(unix)]
#[test]
fn full_queue_drops_instead_of_blocking() {
    // The directory must outlive the FIFO in it.
    let dir = test_dir("fifo");
    let Some(fifo) = common::StalledFifo::create(&dir, "stuck.tlog") else {
        return;
    };

    let settings = RecorderSettings {
        queue_len: 16,
        ..RecorderSettings::default()
    };
    let rec = TlogRecorder::create(&fifo.path, &settings).unwrap();
    // 20 000 records ≈ 580 kB: far more than the pipe (64 kB), the BufWriter (64 kB) and the queue hold.
    let offered = 20_000u64;
    let mut accepted = 0u64;
    for k in 0..offered {
        if rec.record_message(T0_US + k, DAEMON, &heartbeat()) {
            accepted += 1;
        }
    }
    let stats = rec.stats();
    assert!(stats.dropped_full > 0, "a full queue drops");
    assert_eq!(stats.queued, accepted);
    assert_eq!(stats.queued + stats.dropped_full, offered);
    // At most pipe + buffer + queue records got through before the writer stuck.
    assert!(accepted < 10_000, "accepted {accepted}");

    fifo.release();
    let stats = rec.finish().unwrap();
    let read = fifo.join();
    assert_eq!(
        stats.written, accepted,
        "everything accepted is written once the reader drains"
    );
    assert_eq!(read, accepted * HEARTBEAT_RECORD_BYTES);
}

/// A writer stuck in a write must not hold up the shutdown: `finish` gives up after `close_timeout_s`.
#[cfg(unix)]
#[test]
fn stuck_writer_does_not_hold_up_finish() {
    // The directory must outlive the FIFO in it.
    let dir = test_dir("stuckclose");
    let Some(fifo) = common::StalledFifo::create(&dir, "stuck.tlog") else {
        return;
    };
    let settings = RecorderSettings {
        queue_len: 16,
        close_timeout_s: 0.2,
        ..RecorderSettings::default()
    };
    let rec = TlogRecorder::create(&fifo.path, &settings).unwrap();
    // Offer until the writer is stuck: the pipe (64 kB) and the BufWriter are full, and a long run of
    // offers is refused without a single one getting through.
    let mut refused_in_a_row = 0u32;
    let mut k = 0u64;
    while refused_in_a_row < 200_000 && k < 50_000_000 {
        if rec.record_message(T0_US + k, DAEMON, &heartbeat()) {
            refused_in_a_row = 0;
        } else {
            refused_in_a_row += 1;
            std::thread::yield_now();
        }
        k += 1;
    }
    assert!(refused_in_a_row >= 200_000, "the writer never got stuck");
    let err = rec
        .finish()
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(err.contains("left behind"), "{err}");
    // let the abandoned writer finish so the test leaves no blocked thread behind
    fifo.release();
    fifo.join();
}
