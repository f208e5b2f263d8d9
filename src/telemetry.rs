//! Telemetry recording: every MAVLink frame in and out to a `.tlog`, and the controller's internals to CSV.
//!
//! **`.tlog`** is the de-facto MAVLink log format that MAVProxy writes and MAVExplorer, pymavlink's
//! `mavlogdump.py` and QGroundControl read: a plain concatenation of records, each an 8-byte big-endian
//! count of microseconds since the Unix epoch followed by one MAVLink frame exactly as it was on the wire
//! (magic byte through checksum and, when signed, the signature). There is no file header and no direction
//! flag: frames received and sent go into the same stream in the order they were recorded.
//!
//! **CSV** holds one row per control cycle with a fixed set of named columns (estimate, reference, wrench,
//! forces, PWMs, solve time, ...): the caller declares the column names once and then hands over a
//! `[f64; N]` per cycle.
//!
//! Recording never blocks the control loop. A record is copied into a fixed-size value (no heap allocation)
//! and offered to a bounded channel with `try_send`; a writer thread drains the channel into a `BufWriter`.
//! When the channel is full (the disk stalls, the writer is starved) the record is dropped and counted,
//! never waited for. The writer rotates files at a size cap: `run.tlog` becomes `run.1.tlog`, `run.1.tlog`
//! becomes `run.2.tlog`, ..., keeping at most `keep_files` old files, so disk use is bounded by
//! `(keep_files + 1) × max_file_bytes`. A file already at the path when recording starts (the previous run)
//! is rotated away first, never overwritten. Write errors (disk full, SD card pulled) are counted and logged
//! once; the writer keeps draining and retries the file a second later.
//!
//! [`tlog::Reader`] reads a `.tlog` back as parsed MAVLink messages (replays, model identification).

use std::fs::{self, File, OpenOptions};
use std::io::{self, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use mavlink::{MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader, Message};

pub mod tlog;

/// Largest MAVLink frame: MAVLink 2 with a 32-bit system id header, a 255-byte payload and a signature.
pub const MAX_FRAME_BYTES: usize = mavlink::consts::MAX_FRAME_SIZE;

/// Size of the timestamp in front of every `.tlog` frame.
pub const TLOG_TIMESTAMP_BYTES: usize = 8;

const MAVLINK_V1_MAGIC: u8 = 0xFE;
const MAVLINK_V2_MAGIC: u8 = 0xFD;
const V2_IFLAG_SIGNED: u8 = 0x01;
const V2_IFLAG_SYSID32: u8 = 0x02;
const V2_SIGNATURE_BYTES: usize = 13;
const CHECKSUM_BYTES: usize = 2;

/// Errors of the recorders.
#[derive(Debug, thiserror::Error)]
pub enum TelemetryError {
    /// A recorder setting or argument is outside its allowed range.
    #[error("telemetry: {field}: {message}")]
    InvalidSetting {
        field: &'static str,
        message: String,
    },
    /// The log file could not be created, rotated or written.
    #[error("telemetry: {path}: {source}")]
    Io { path: PathBuf, source: io::Error },
    /// The writer thread could not be started or ended by a panic.
    #[error("telemetry: writer thread for {path}: {message}")]
    Writer { path: PathBuf, message: String },
}

/// Size cap, rotation and queue depth of one recorder.
#[derive(Debug, Clone, PartialEq)]
pub struct RecorderSettings {
    /// A file is rotated before a record would take it past this size (bytes).
    pub max_file_bytes: u64,
    /// Rotated files kept next to the current one (`name.1.ext` ... `name.K.ext`); 0 keeps none.
    pub keep_files: usize,
    /// Records in flight between the recording thread and the writer; more are dropped and counted.
    pub queue_len: usize,
    /// Longest time a recorded byte waits in the writer's buffer before it is written to the file (s).
    pub flush_interval_s: f64,
    /// Longest wait, when recording stops, for the writer to write out what is queued (s). A writer stuck in
    /// a hung write (NFS, a dying SD card) is left behind after this, so it can never hold up a shutdown.
    pub close_timeout_s: f64,
}

impl Default for RecorderSettings {
    /// 64 MiB files, 8 old ones kept (≈ 0.6 GB at most), 4096 records queued (≈ 1.2 MB of frames: seconds
    /// of a stalled SD card at a few hundred frames per second), flushed every 0.25 s, 2 s to close.
    fn default() -> Self {
        Self {
            max_file_bytes: 64 * 1024 * 1024,
            keep_files: 8,
            queue_len: 4096,
            flush_interval_s: 0.25,
            close_timeout_s: 2.0,
        }
    }
}

impl RecorderSettings {
    /// Smallest allowed `max_file_bytes`: a file must hold at least a few of the largest records.
    pub const MIN_FILE_BYTES: u64 = 4096;
    /// Largest allowed `keep_files`.
    pub const MAX_KEEP_FILES: usize = 999;
    /// Largest allowed `queue_len`.
    pub const MAX_QUEUE_LEN: usize = 1 << 20;

    /// Check every field against its allowed range; the error names the field and the range.
    pub fn validate(&self) -> Result<(), TelemetryError> {
        if self.max_file_bytes < Self::MIN_FILE_BYTES {
            return Err(invalid(
                "max_file_bytes",
                format!(
                    "{} is below the minimum {}",
                    self.max_file_bytes,
                    Self::MIN_FILE_BYTES
                ),
            ));
        }
        if self.keep_files > Self::MAX_KEEP_FILES {
            return Err(invalid(
                "keep_files",
                format!(
                    "{} is outside 0..={}",
                    self.keep_files,
                    Self::MAX_KEEP_FILES
                ),
            ));
        }
        if self.queue_len == 0 || self.queue_len > Self::MAX_QUEUE_LEN {
            return Err(invalid(
                "queue_len",
                format!("{} is outside 1..={}", self.queue_len, Self::MAX_QUEUE_LEN),
            ));
        }
        if !(self.flush_interval_s.is_finite() && (0.001..=60.0).contains(&self.flush_interval_s)) {
            return Err(invalid(
                "flush_interval_s",
                format!("{} is outside 0.001..=60", self.flush_interval_s),
            ));
        }
        if !(self.close_timeout_s.is_finite() && (0.0..=60.0).contains(&self.close_timeout_s)) {
            return Err(invalid(
                "close_timeout_s",
                format!("{} is outside 0..=60", self.close_timeout_s),
            ));
        }
        Ok(())
    }
}

fn invalid(field: &'static str, message: String) -> TelemetryError {
    TelemetryError::InvalidSetting { field, message }
}

/// Counters of one recorder, all since it was created.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RecorderStats {
    /// Records accepted into the queue.
    pub queued: u64,
    /// Records dropped because the queue was full (the writer fell behind).
    pub dropped_full: u64,
    /// Records refused because they were malformed (a frame too long, empty or without a MAVLink magic).
    pub dropped_invalid: u64,
    /// Records lost to write errors (disk full, file gone).
    pub dropped_io: u64,
    /// Records written to a file.
    pub written: u64,
    /// Bytes written to files, including CSV header rows.
    pub bytes_written: u64,
    /// Files rotated away.
    pub rotations: u64,
    /// I/O errors seen by the writer.
    pub io_errors: u64,
}

#[derive(Default)]
struct Counters {
    queued: AtomicU64,
    dropped_full: AtomicU64,
    dropped_invalid: AtomicU64,
    dropped_io: AtomicU64,
    written: AtomicU64,
    bytes_written: AtomicU64,
    rotations: AtomicU64,
    io_errors: AtomicU64,
}

impl Counters {
    fn snapshot(&self) -> RecorderStats {
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        RecorderStats {
            queued: get(&self.queued),
            dropped_full: get(&self.dropped_full),
            dropped_invalid: get(&self.dropped_invalid),
            dropped_io: get(&self.dropped_io),
            written: get(&self.written),
            bytes_written: get(&self.bytes_written),
            rotations: get(&self.rotations),
            io_errors: get(&self.io_errors),
        }
    }
}

fn bump(counter: &AtomicU64) {
    counter.fetch_add(1, Ordering::Relaxed);
}

/// Microseconds since the Unix epoch from the system clock (0 if the clock is before 1970).
pub fn unix_time_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_micros()).unwrap_or(u64::MAX))
}

/// Length of the MAVLink frame at the start of `bytes` from its header, or `None` when `bytes` does not
/// start with a MAVLink 1 or 2 magic byte or is too short to hold the header's length fields.
pub fn frame_len(bytes: &[u8]) -> Option<usize> {
    match *bytes.first()? {
        MAVLINK_V1_MAGIC => {
            let payload = usize::from(*bytes.get(1)?);
            Some(1 + 5 + payload + CHECKSUM_BYTES)
        }
        MAVLINK_V2_MAGIC => {
            let payload = usize::from(*bytes.get(1)?);
            let flags = *bytes.get(2)?;
            let header = if flags & V2_IFLAG_SYSID32 != 0 { 12 } else { 9 };
            let signature = if flags & V2_IFLAG_SIGNED != 0 {
                V2_SIGNATURE_BYTES
            } else {
                0
            };
            Some(1 + header + payload + CHECKSUM_BYTES + signature)
        }
        _ => None,
    }
}

// ------------------------------------------------------------------------------------------------------------
// The writer side, shared by both recorders.

/// A record as it travels through the queue: plain data, encoded by the writer thread.
trait Record: Send + 'static {
    /// Append this record's bytes to `out`.
    fn encode(&self, out: &mut Vec<u8>);
}

/// One `.tlog` record: timestamp and a frame in a fixed buffer (no allocation per frame).
struct TlogRecord {
    time_us: u64,
    len: u16,
    bytes: [u8; MAX_FRAME_BYTES],
}

impl Record for TlogRecord {
    fn encode(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.time_us.to_be_bytes());
        out.extend_from_slice(&self.bytes[..usize::from(self.len)]);
    }
}

/// One CSV row.
struct CsvRow<const N: usize>([f64; N]);

impl<const N: usize> Record for CsvRow<N> {
    fn encode(&self, out: &mut Vec<u8>) {
        for (i, value) in self.0.iter().enumerate() {
            if i > 0 {
                out.push(b',');
            }
            // `{}` on f64 prints the shortest text that reads back to the same number; NaN and inf as
            // "NaN" and "inf", which numpy and pandas read back as such.
            let _ = write!(out, "{value}");
        }
        out.push(b'\n');
    }
}

/// The current file and its rotated predecessors.
struct RotatingFile {
    path: PathBuf,
    max_file_bytes: u64,
    keep_files: usize,
    /// Written at the start of every file (the CSV header row); empty for `.tlog`.
    preamble: Vec<u8>,
    out: Option<BufWriter<File>>,
    file_bytes: u64,
}

impl RotatingFile {
    /// Open `path` for writing, rotating away a non-empty file left there by an earlier run.
    fn open(path: &Path, settings: &RecorderSettings, preamble: Vec<u8>) -> io::Result<Self> {
        let mut file = Self {
            path: path.to_path_buf(),
            max_file_bytes: settings.max_file_bytes,
            keep_files: settings.keep_files,
            preamble,
            out: None,
            file_bytes: 0,
        };
        if fs::metadata(path).map(|m| m.len() > 0).unwrap_or(false) {
            file.shift_old_files()?;
        }
        file.create()?;
        Ok(file)
    }

    /// `name.ext` → `name.K.ext` for rotation index K (K ≥ 1).
    fn rotated_path(&self, index: usize) -> PathBuf {
        let stem = self
            .path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let name = match self.path.extension() {
            Some(ext) => format!("{stem}.{index}.{}", ext.to_string_lossy()),
            None => format!("{stem}.{index}"),
        };
        self.path.with_file_name(name)
    }

    /// Drop the oldest file and move every other one up by one; the current file becomes `name.1.ext`.
    fn shift_old_files(&mut self) -> io::Result<()> {
        if self.keep_files == 0 {
            return remove_if_exists(&self.path);
        }
        remove_if_exists(&self.rotated_path(self.keep_files))?;
        for index in (1..self.keep_files).rev() {
            rename_if_exists(&self.rotated_path(index), &self.rotated_path(index + 1))?;
        }
        rename_if_exists(&self.path, &self.rotated_path(1))
    }

    fn create(&mut self) -> io::Result<u64> {
        let file = OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .open(&self.path)?;
        let mut out = BufWriter::with_capacity(64 * 1024, file);
        out.write_all(&self.preamble)?;
        self.out = Some(out);
        self.file_bytes = self.preamble.len() as u64;
        Ok(self.file_bytes)
    }

    /// Close the current file, shift the old ones and start a new file. Returns the preamble bytes written.
    fn rotate(&mut self) -> io::Result<u64> {
        if let Some(mut out) = self.out.take() {
            out.flush()?;
        }
        self.shift_old_files()?;
        self.create()
    }

    /// Write one encoded record, rotating first when it would take the file past the cap (a file always
    /// takes at least one record, so an oversized record cannot make it rotate forever).
    /// Returns (bytes written, rotated).
    fn write_record(&mut self, record: &[u8]) -> io::Result<(u64, bool)> {
        let len = record.len() as u64;
        let has_records = self.file_bytes > self.preamble.len() as u64;
        // After a write error the file was abandoned: the next record starts a fresh one.
        let full = has_records && self.file_bytes + len > self.max_file_bytes;
        let rotated = self.out.is_none() || full;
        let written = if rotated { self.rotate()? } else { 0 };
        let out = self
            .out
            .as_mut()
            .ok_or_else(|| io::Error::other("log file not open"))?;
        out.write_all(record)?;
        self.file_bytes += len;
        Ok((written + len, rotated))
    }

    fn flush(&mut self) -> io::Result<()> {
        match self.out.as_mut() {
            Some(out) => out.flush(),
            None => Ok(()),
        }
    }

    /// Give up on the current file after an error; the next record starts a fresh one.
    fn abandon(&mut self) {
        if let Some(out) = self.out.take() {
            // The buffered bytes may be half a record: better lost than appended to a new file.
            let (_file, _unwritten) = out.into_parts();
        }
    }
}

fn remove_if_exists(path: &Path) -> io::Result<()> {
    match fs::remove_file(path) {
        Err(e) if e.kind() != io::ErrorKind::NotFound => Err(e),
        _ => Ok(()),
    }
}

fn rename_if_exists(from: &Path, to: &Path) -> io::Result<()> {
    match fs::rename(from, to) {
        Err(e) if e.kind() != io::ErrorKind::NotFound => Err(e),
        _ => Ok(()),
    }
}

/// After a write error the writer waits this long before it tries a new file.
const IO_RETRY_INTERVAL: Duration = Duration::from_secs(1);

/// The writer thread's loop: drain the queue into the file until every sender is gone.
fn run_writer<R: Record>(
    rx: Receiver<R>,
    mut file: RotatingFile,
    counters: Arc<Counters>,
    flush: Duration,
) {
    let mut scratch = Vec::with_capacity(MAX_FRAME_BYTES + TLOG_TIMESTAMP_BYTES);
    let mut last_flush = Instant::now();
    let mut dirty = false;
    let mut failed_at: Option<Instant> = None;
    let mut reported = false;
    loop {
        let record = match rx.recv_timeout(flush) {
            Ok(record) => Some(record),
            Err(RecvTimeoutError::Timeout) => None,
            Err(RecvTimeoutError::Disconnected) => break,
        };
        if let Some(record) = record {
            if failed_at.is_some_and(|t| t.elapsed() < IO_RETRY_INTERVAL) {
                bump(&counters.dropped_io);
            } else {
                failed_at = None;
                scratch.clear();
                record.encode(&mut scratch);
                match file.write_record(&scratch) {
                    Ok((bytes, rotated)) => {
                        bump(&counters.written);
                        counters.bytes_written.fetch_add(bytes, Ordering::Relaxed);
                        if rotated {
                            bump(&counters.rotations);
                        }
                        dirty = true;
                    }
                    Err(e) => {
                        bump(&counters.dropped_io);
                        on_io_error(&mut file, &counters, &e, &mut reported);
                        failed_at = Some(Instant::now());
                    }
                }
            }
        }
        if dirty && last_flush.elapsed() >= flush {
            if let Err(e) = file.flush() {
                on_io_error(&mut file, &counters, &e, &mut reported);
                failed_at = Some(Instant::now());
            }
            dirty = false;
            last_flush = Instant::now();
        }
    }
    if let Err(e) = file.flush() {
        on_io_error(&mut file, &counters, &e, &mut reported);
    }
}

fn on_io_error(file: &mut RotatingFile, counters: &Counters, e: &io::Error, reported: &mut bool) {
    bump(&counters.io_errors);
    if !*reported {
        tracing::warn!(path = %file.path.display(), error = %e, "telemetry: write failed, recording continues when the file can be written again");
        *reported = true;
    }
    file.abandon();
}

/// The recording side: a bounded queue into the writer thread.
struct Recorder<R: Record> {
    path: PathBuf,
    tx: Option<SyncSender<R>>,
    counters: Arc<Counters>,
    writer: Option<JoinHandle<()>>,
    /// Disconnects when the writer thread ends (its sender is dropped with the thread's closure).
    writer_done: Option<Receiver<()>>,
    close_timeout: Duration,
}

impl<R: Record> Recorder<R> {
    fn start(
        path: &Path,
        settings: &RecorderSettings,
        preamble: Vec<u8>,
        thread_name: &str,
    ) -> Result<Self, TelemetryError> {
        settings.validate()?;
        let io_err = |source| TelemetryError::Io {
            path: path.to_path_buf(),
            source,
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            fs::create_dir_all(dir).map_err(io_err)?;
        }
        let file = RotatingFile::open(path, settings, preamble).map_err(io_err)?;
        let (tx, rx) = mpsc::sync_channel(settings.queue_len);
        let counters = Arc::new(Counters::default());
        let flush = Duration::from_secs_f64(settings.flush_interval_s);
        let writer_counters = Arc::clone(&counters);
        let (done_tx, done_rx) = mpsc::channel::<()>();
        let writer = std::thread::Builder::new()
            .name(thread_name.to_string())
            .spawn(move || {
                let _done = done_tx;
                run_writer(rx, file, writer_counters, flush);
            })
            .map_err(|e| TelemetryError::Writer {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?;
        Ok(Self {
            path: path.to_path_buf(),
            tx: Some(tx),
            counters,
            writer: Some(writer),
            writer_done: Some(done_rx),
            close_timeout: Duration::from_secs_f64(settings.close_timeout_s),
        })
    }

    /// Offer a record to the writer; `false` when it was dropped because the queue is full.
    fn offer(&self, record: R) -> bool {
        let Some(tx) = self.tx.as_ref() else {
            bump(&self.counters.dropped_full);
            return false;
        };
        match tx.try_send(record) {
            Ok(()) => {
                bump(&self.counters.queued);
                true
            }
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                bump(&self.counters.dropped_full);
                false
            }
        }
    }

    /// Close the queue, let the writer drain it and flush, and wait for it, at most `close_timeout`.
    fn close(&mut self) -> Result<RecorderStats, TelemetryError> {
        self.tx = None;
        if let Some(done) = self.writer_done.take() {
            if let Err(RecvTimeoutError::Timeout) = done.recv_timeout(self.close_timeout) {
                // Detach: the thread ends with the process; what it still holds is lost, not waited for.
                self.writer = None;
                return Err(TelemetryError::Writer {
                    path: self.path.clone(),
                    message: format!(
                        "still writing {:.1} s after recording stopped: left behind",
                        self.close_timeout.as_secs_f64()
                    ),
                });
            }
        }
        if let Some(writer) = self.writer.take() {
            writer.join().map_err(|_| TelemetryError::Writer {
                path: self.path.clone(),
                message: "panicked".to_string(),
            })?;
        }
        Ok(self.counters.snapshot())
    }
}

impl<R: Record> Drop for Recorder<R> {
    fn drop(&mut self) {
        let _ = self.close();
    }
}

// ------------------------------------------------------------------------------------------------------------
// .tlog

/// Records MAVLink frames to a `.tlog` file. `Send + Sync`: share it (e.g. in an `Arc`) between the task that
/// receives and the task that sends.
pub struct TlogRecorder {
    inner: Recorder<TlogRecord>,
}

impl TlogRecorder {
    /// Start recording to `path` (parent directories are created; an existing file is rotated away).
    pub fn create(
        path: impl AsRef<Path>,
        settings: &RecorderSettings,
    ) -> Result<Self, TelemetryError> {
        let inner = Recorder::start(path.as_ref(), settings, Vec::new(), "rovctl-tlog")?;
        Ok(Self { inner })
    }

    /// Record one complete frame (magic byte through checksum/signature) received or sent at `time_us`
    /// (µs since the Unix epoch, see [`unix_time_us`]). Returns `false` when the record was dropped: queue
    /// full, or `frame` is not exactly one MAVLink frame.
    pub fn record_frame(&self, time_us: u64, frame: &[u8]) -> bool {
        if frame.is_empty()
            || frame.len() > MAX_FRAME_BYTES
            || frame_len(frame) != Some(frame.len())
        {
            bump(&self.inner.counters.dropped_invalid);
            return false;
        }
        let mut record = TlogRecord {
            time_us,
            len: frame.len() as u16,
            bytes: [0; MAX_FRAME_BYTES],
        };
        record.bytes[..frame.len()].copy_from_slice(frame);
        self.inner.offer(record)
    }

    /// Record a raw frame as returned by the connection's `recv_raw()` (or sent with `send_raw()`).
    pub fn record_raw(&self, time_us: u64, raw: &MAVLinkMessageRaw) -> bool {
        match raw {
            MAVLinkMessageRaw::V1(v1) => self.record_frame(time_us, v1.raw_bytes()),
            MAVLinkMessageRaw::V2(v2) => self.record_frame(time_us, v2.raw_bytes()),
        }
    }

    /// Serialize `msg` as an unsigned MAVLink 2 frame with `header` and record it. For a message sent
    /// through `AsyncConnection::send` this is the frame on the wire except that the connection writes its
    /// own sequence number (and the signature, when signing): record the `send_raw` bytes where that matters.
    pub fn record_message<M: Message>(&self, time_us: u64, header: MavHeader, msg: &M) -> bool {
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message(header, msg);
        self.record_frame(time_us, raw.raw_bytes())
    }

    /// Counters so far.
    pub fn stats(&self) -> RecorderStats {
        self.inner.counters.snapshot()
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.inner.path
    }

    /// Stop recording: write out everything queued, flush, and return the final counters.
    pub fn finish(mut self) -> Result<RecorderStats, TelemetryError> {
        self.inner.close()
    }
}

/// One record read back from a `.tlog`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlogEntry {
    /// Microseconds since the Unix epoch.
    pub time_us: u64,
    /// The frame, magic byte first.
    pub frame: Vec<u8>,
}

/// Reads `.tlog` records in order (for tools and tests; not for the control loop).
pub struct TlogReader<R: Read> {
    source: R,
}

impl TlogReader<BufReader<File>> {
    /// Open a `.tlog` file.
    pub fn open(path: impl AsRef<Path>) -> io::Result<Self> {
        Ok(Self::new(BufReader::new(File::open(path)?)))
    }
}

impl<R: Read> TlogReader<R> {
    /// Read records from any byte source.
    pub fn new(source: R) -> Self {
        Self { source }
    }

    fn next_entry(&mut self) -> io::Result<Option<TlogEntry>> {
        let mut stamp = [0u8; TLOG_TIMESTAMP_BYTES];
        let mut got = 0;
        while got < stamp.len() {
            match self.source.read(&mut stamp[got..]) {
                Ok(0) if got == 0 => return Ok(None),
                Ok(0) => return Err(truncated("timestamp")),
                Ok(n) => got += n,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
        let mut head = [0u8; 3];
        self.source
            .read_exact(&mut head)
            .map_err(|_| truncated("frame header"))?;
        let len = frame_len(&head).ok_or_else(|| {
            io::Error::new(
                io::ErrorKind::InvalidData,
                format!("no MAVLink magic byte (0x{:02x})", head[0]),
            )
        })?;
        let mut frame = vec![0u8; len];
        frame[..3].copy_from_slice(&head);
        self.source
            .read_exact(&mut frame[3..])
            .map_err(|_| truncated("frame"))?;
        Ok(Some(TlogEntry {
            time_us: u64::from_be_bytes(stamp),
            frame,
        }))
    }
}

fn truncated(what: &str) -> io::Error {
    io::Error::new(
        io::ErrorKind::UnexpectedEof,
        format!("tlog ends inside a {what}"),
    )
}

impl<R: Read> Iterator for TlogReader<R> {
    type Item = io::Result<TlogEntry>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_entry().transpose()
    }
}

// ------------------------------------------------------------------------------------------------------------
// CSV

/// Records one row of `N` numbers per control cycle to a CSV file with a header row of column names (the
/// header is repeated at the top of every rotated file). By convention column 0 is the time, e.g. `t_s`.
pub struct CsvRecorder<const N: usize> {
    inner: Recorder<CsvRow<N>>,
}

impl<const N: usize> CsvRecorder<N> {
    /// Start recording to `path` with these column names (non-empty; letters, digits and `_ . - [ ]`).
    pub fn create(
        path: impl AsRef<Path>,
        columns: [&str; N],
        settings: &RecorderSettings,
    ) -> Result<Self, TelemetryError> {
        if N == 0 {
            return Err(invalid(
                "columns",
                "at least one column is needed".to_string(),
            ));
        }
        for (i, name) in columns.iter().enumerate() {
            let ok_char = |c: char| c.is_ascii_alphanumeric() || "_.-[]".contains(c);
            if name.is_empty() || !name.chars().all(ok_char) {
                return Err(invalid(
                    "columns",
                    format!("column {i} {name:?}: use letters, digits and _ . - [ ] only"),
                ));
            }
        }
        let mut header = columns.join(",").into_bytes();
        header.push(b'\n');
        let inner = Recorder::start(path.as_ref(), settings, header, "rovctl-csv")?;
        Ok(Self { inner })
    }

    /// Record one row; `false` when it was dropped because the queue is full.
    pub fn record(&self, row: [f64; N]) -> bool {
        self.inner.offer(CsvRow(row))
    }

    /// Counters so far.
    pub fn stats(&self) -> RecorderStats {
        self.inner.counters.snapshot()
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.inner.path
    }

    /// Stop recording: write out everything queued, flush, and return the final counters.
    pub fn finish(mut self) -> Result<RecorderStats, TelemetryError> {
        self.inner.close()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_len_from_header_fields() {
        // MAVLink 1: magic, len, seq, sys, comp, msgid, payload, crc
        assert_eq!(frame_len(&[0xFE, 9]), Some(8 + 9));
        // MAVLink 2 unsigned: 10-byte header (with magic), payload, crc
        assert_eq!(frame_len(&[0xFD, 9, 0]), Some(12 + 9));
        // signed: + 13-byte signature
        assert_eq!(frame_len(&[0xFD, 9, 0x01]), Some(12 + 9 + 13));
        // 32-bit system id: + 3 header bytes
        assert_eq!(frame_len(&[0xFD, 255, 0x03]), Some(12 + 3 + 255 + 13));
        assert_eq!(frame_len(&[0xFD, 255, 0x03]), Some(MAX_FRAME_BYTES));
        assert_eq!(frame_len(&[0x00, 9, 0]), None);
        assert_eq!(frame_len(&[0xFD, 9]), None);
    }

    #[test]
    fn settings_name_the_field_out_of_range() {
        let bad = RecorderSettings {
            queue_len: 0,
            ..RecorderSettings::default()
        };
        let err = bad
            .validate()
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(err.contains("queue_len") && err.contains("1..="), "{err}");
        let bad = RecorderSettings {
            max_file_bytes: 10,
            ..RecorderSettings::default()
        };
        let err = bad
            .validate()
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(err.contains("max_file_bytes"), "{err}");
        let bad = RecorderSettings {
            flush_interval_s: f64::NAN,
            ..RecorderSettings::default()
        };
        assert!(bad.validate().is_err());
        assert!(RecorderSettings::default().validate().is_ok());
    }

    #[test]
    fn csv_row_text_reads_back_exactly() {
        let row = CsvRow([0.1, -2.5e-7, 1.0 / 3.0, f64::NAN, 1500.0]);
        let mut out = Vec::new();
        row.encode(&mut out);
        let text = String::from_utf8(out).unwrap_or_default();
        let fields: Vec<&str> = text.trim_end().split(',').collect();
        assert_eq!(fields.len(), 5);
        assert_eq!(fields[0].parse::<f64>().ok(), Some(0.1));
        assert_eq!(fields[1].parse::<f64>().ok(), Some(-2.5e-7));
        assert_eq!(fields[2].parse::<f64>().ok(), Some(1.0 / 3.0));
        assert!(fields[3].parse::<f64>().is_ok_and(f64::is_nan));
        assert_eq!(fields[4], "1500");
        assert!(text.ends_with('\n'));
    }
}
