//! Frame sources: where frames come from. Every source implements
//! [`FrameSource`]; the stage does not care which it reads.
//!
//! - [`CandumpSource`]: a `candump -L` log, as fast as possible or paced to
//!   the recorded timestamps.
//! - [`SocketCanSource`]: live SocketCAN interfaces read with tokio (one task
//!   per bus, error frames enabled).

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use wayside_types::config::SiteConfig;

use crate::assembler::ScanRecord;
use crate::codec::CanId;
use crate::frame::{FrameRecord, LineError, parse_candump_line};
use crate::iio::IioError;

/// What a source produced.
#[derive(Debug, Clone, PartialEq)]
pub enum SourceEvent {
    Frame(FrameRecord),
    /// One sample instant of an IIO device.
    Scan(ScanRecord),
    /// Nothing arrived within the timeout.
    Idle,
    /// The source has ended (end of the log). Live sources never end.
    End,
}

/// A source's health counters.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SourceStats {
    /// Log lines that were not frames.
    pub bad_lines: u64,
    /// Frames from an interface that is not a configured bus.
    pub unknown_bus_frames: u64,
    /// CAN error frames received.
    pub error_frames: u64,
    /// Read errors (interface down, …) that the source recovered from.
    pub read_errors: u64,
    /// Partial scans at the end of an IIO capture.
    pub bad_scans: u64,
}

/// Why a source failed for good.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SourceError {
    #[error("cannot open candump log {path}: {source}")]
    OpenLog {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot read candump log {path} at line {line}: {source}")]
    ReadLog {
        path: PathBuf,
        line: u64,
        source: std::io::Error,
    },
    #[error("cannot start the SocketCAN reader: {0}")]
    Runtime(std::io::Error),
    #[error(transparent)]
    Iio(#[from] IioError),
}

/// A source of samples: CAN frames or IIO scans.
pub trait FrameSource {
    /// Waits at most `timeout` for the next frame.
    fn next_event(&mut self, timeout: Duration) -> Result<SourceEvent, SourceError>;
    /// Health counters so far.
    fn stats(&self) -> SourceStats;
    /// A short description for logs (`candump log x.log`, `socketcan can0,can1`).
    fn describe(&self) -> String;
}

/// How a log is replayed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pace {
    /// As fast as the pipeline takes it.
    AsFastAsPossible,
    /// At the recorded pace (frame times relative to the first frame).
    RealTime,
}

/// Holds recorded samples back until their time has come (relative to the
/// first one).
#[derive(Debug)]
pub(crate) struct Pacer {
    pace: Pace,
    start: Option<(Instant, i64)>,
}

impl Pacer {
    pub(crate) fn new(pace: Pace) -> Pacer {
        Pacer { pace, start: None }
    }

    /// Waits until `t_ns` is due, at most `timeout`; false if it is not due yet.
    pub(crate) fn wait(&mut self, t_ns: i64, timeout: Duration) -> bool {
        if self.pace != Pace::RealTime {
            return true;
        }
        let (t0, first) = *self.start.get_or_insert((Instant::now(), t_ns));
        let due = t0 + Duration::from_nanos(t_ns.saturating_sub(first).max(0) as u64);
        let now = Instant::now();
        if due > now {
            let wait = due - now;
            if wait > timeout {
                std::thread::sleep(timeout);
                return false;
            }
            std::thread::sleep(wait);
        }
        true
    }
}

fn bus_lookup(site: &SiteConfig) -> HashMap<String, usize> {
    let mut m = HashMap::new();
    for (i, b) in site.buses.iter().enumerate() {
        m.insert(b.interface.clone(), i);
        m.insert(b.name.clone(), i);
    }
    m
}

/// A bad log line, kept for the report (the first few only).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BadLine {
    pub line: u64,
    pub error: LineError,
}

/// Reads a `candump -L` log.
#[derive(Debug)]
pub struct CandumpSource {
    path: PathBuf,
    reader: BufReader<File>,
    buses: HashMap<String, usize>,
    pacer: Pacer,
    line_no: u64,
    buf: Vec<u8>,
    pending: Option<FrameRecord>,
    stats: SourceStats,
    /// The first bad lines, with their numbers.
    pub first_bad_lines: Vec<BadLine>,
}

impl CandumpSource {
    pub fn open(path: &Path, site: &SiteConfig, pace: Pace) -> Result<CandumpSource, SourceError> {
        let file = File::open(path).map_err(|source| SourceError::OpenLog {
            path: path.to_path_buf(),
            source,
        })?;
        Ok(CandumpSource {
            path: path.to_path_buf(),
            reader: BufReader::with_capacity(1 << 16, file),
            buses: bus_lookup(site),
            pacer: Pacer::new(pace),
            line_no: 0,
            buf: Vec::new(),
            pending: None,
            stats: SourceStats::default(),
            first_bad_lines: Vec::new(),
        })
    }

    fn read_frame(&mut self) -> Result<Option<FrameRecord>, SourceError> {
        loop {
            self.buf.clear();
            let n = self
                .reader
                .read_until(b'\n', &mut self.buf)
                .map_err(|source| SourceError::ReadLog {
                    path: self.path.clone(),
                    line: self.line_no + 1,
                    source,
                })?;
            if n == 0 {
                return Ok(None);
            }
            self.line_no += 1;
            // Invalid UTF-8 is a garbage line, not the end of the log.
            let Ok(text) = std::str::from_utf8(&self.buf) else {
                self.bad(LineError::Frame);
                continue;
            };
            let line = text.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            match parse_candump_line(line) {
                Ok(l) => {
                    let Some(&bus) = self.buses.get(l.iface) else {
                        self.stats.unknown_bus_frames += 1;
                        continue;
                    };
                    let Some(mut f) = FrameRecord::new(l.t_ns, bus, l.id, &l.payload) else {
                        self.bad(LineError::TooLong(l.payload.len()));
                        continue;
                    };
                    f.fd = l.fd;
                    f.brs = l.brs;
                    return Ok(Some(f));
                }
                Err(e) => self.bad(e),
            }
        }
    }

    fn bad(&mut self, error: LineError) {
        self.stats.bad_lines += 1;
        if self.first_bad_lines.len() < 20 {
            self.first_bad_lines.push(BadLine {
                line: self.line_no,
                error,
            });
        }
    }
}

impl FrameSource for CandumpSource {
    fn next_event(&mut self, timeout: Duration) -> Result<SourceEvent, SourceError> {
        let frame = match self.pending.take() {
            Some(f) => f,
            None => match self.read_frame()? {
                Some(f) => f,
                None => return Ok(SourceEvent::End),
            },
        };
        if !self.pacer.wait(frame.t_ns, timeout) {
            self.pending = Some(frame);
            return Ok(SourceEvent::Idle);
        }
        Ok(SourceEvent::Frame(frame))
    }

    fn stats(&self) -> SourceStats {
        self.stats.clone()
    }

    fn describe(&self) -> String {
        format!("candump log {}", self.path.display())
    }
}

enum LiveMsg {
    Frame(FrameRecord),
    ErrorFrame,
    ReadError,
}

/// Reads live SocketCAN interfaces (one tokio task per configured bus).
///
/// Each task reopens its socket with back-off when the interface goes away or
/// reports an error, so a bus that goes down and comes back is read again
/// without restarting the stage.
#[derive(Debug)]
pub struct SocketCanSource {
    rx: mpsc::Receiver<LiveMsg>,
    interfaces: Vec<String>,
    stats: SourceStats,
    _runtime: std::thread::JoinHandle<()>,
}

impl std::fmt::Debug for LiveMsg {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LiveMsg::Frame(fr) => write!(f, "Frame({})", fr.id),
            LiveMsg::ErrorFrame => f.write_str("ErrorFrame"),
            LiveMsg::ReadError => f.write_str("ReadError"),
        }
    }
}

fn system_time_ns(t: SystemTime) -> i64 {
    t.duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0)
}

impl SocketCanSource {
    /// Starts reading every configured bus.
    pub fn open(site: &SiteConfig) -> Result<SocketCanSource, SourceError> {
        // Bounded: if the stage stalls, the kernel's socket queue (and its
        // overflow counter) takes the excess rather than our memory.
        let (tx, rx) = mpsc::sync_channel::<LiveMsg>(65_536);
        let buses: Vec<(usize, String)> = site
            .buses
            .iter()
            .enumerate()
            .map(|(i, b)| (i, b.interface.clone()))
            .collect();
        let interfaces = buses.iter().map(|(_, n)| n.clone()).collect();
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(SourceError::Runtime)?;
        let handle = std::thread::Builder::new()
            .name("socketcan-rx".into())
            .spawn(move || {
                runtime.block_on(async move {
                    let mut tasks = Vec::new();
                    for (bus, iface) in buses {
                        tasks.push(tokio::spawn(read_bus(bus, iface, tx.clone())));
                    }
                    drop(tx);
                    for t in tasks {
                        let _ = t.await;
                    }
                });
            })
            .map_err(SourceError::Runtime)?;
        Ok(SocketCanSource {
            rx,
            interfaces,
            stats: SourceStats::default(),
            _runtime: handle,
        })
    }
}

async fn read_bus(bus: usize, iface: String, tx: mpsc::SyncSender<LiveMsg>) {
    use socketcan::tokio::CanFdSocket;
    use socketcan::{CanAnyFrame, EmbeddedFrame, Frame, SocketOptions};
    let mut backoff = Duration::from_millis(100);
    loop {
        let sock = match CanFdSocket::open(&iface) {
            Ok(s) => s,
            Err(e) => {
                tracing::warn!(interface = %iface, error = %e, "cannot open CAN interface; retrying");
                if tx.send(LiveMsg::ReadError).is_err() {
                    return;
                }
                tokio::time::sleep(backoff).await;
                backoff = (backoff * 2).min(Duration::from_secs(5));
                continue;
            }
        };
        if let Err(e) = sock.set_error_filter_accept_all() {
            tracing::warn!(interface = %iface, error = %e, "cannot enable CAN error frames");
        }
        // The kernel's receive time of every frame (SO_TIMESTAMPNS): without
        // it a timestamped read fails on every frame.
        if let Err(e) = sock.set_recv_timestamp(true) {
            tracing::warn!(interface = %iface, error = %e, "cannot enable receive timestamps");
        }
        backoff = Duration::from_millis(100);
        loop {
            match sock.read_frame_with_timestamp().await {
                Ok((frame, ts)) => {
                    let t_ns = system_time_ns(ts);
                    let msg = match frame {
                        CanAnyFrame::Normal(d) => {
                            let id = if d.is_extended() {
                                CanId::extended(d.raw_id())
                            } else {
                                CanId::standard(d.raw_id() as u16)
                            };
                            id.and_then(|id| FrameRecord::new(t_ns, bus, id, d.data()))
                                .map(LiveMsg::Frame)
                        }
                        CanAnyFrame::Fd(d) => {
                            let id = if d.is_extended() {
                                CanId::extended(d.raw_id())
                            } else {
                                CanId::standard(d.raw_id() as u16)
                            };
                            id.and_then(|id| FrameRecord::new(t_ns, bus, id, d.data()))
                                .map(|mut f| {
                                    f.fd = true;
                                    f.brs = d.is_brs();
                                    LiveMsg::Frame(f)
                                })
                        }
                        CanAnyFrame::Error(_) => Some(LiveMsg::ErrorFrame),
                        CanAnyFrame::Remote(_) => None,
                    };
                    if let Some(m) = msg
                        && tx.send(m).is_err()
                    {
                        return;
                    }
                }
                Err(e) => {
                    tracing::warn!(interface = %iface, error = %e, "CAN read failed; reopening");
                    if tx.send(LiveMsg::ReadError).is_err() {
                        return;
                    }
                    tokio::time::sleep(backoff).await;
                    break;
                }
            }
        }
    }
}

impl FrameSource for SocketCanSource {
    fn next_event(&mut self, timeout: Duration) -> Result<SourceEvent, SourceError> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.rx.recv_timeout(left) {
                Ok(LiveMsg::Frame(f)) => return Ok(SourceEvent::Frame(f)),
                Ok(LiveMsg::ErrorFrame) => self.stats.error_frames += 1,
                Ok(LiveMsg::ReadError) => self.stats.read_errors += 1,
                Err(mpsc::RecvTimeoutError::Timeout) => return Ok(SourceEvent::Idle),
                Err(mpsc::RecvTimeoutError::Disconnected) => return Ok(SourceEvent::End),
            }
        }
    }

    fn stats(&self) -> SourceStats {
        self.stats.clone()
    }

    fn describe(&self) -> String {
        format!("socketcan {}", self.interfaces.join(","))
    }
}

/// Several sources read as one (a site with CAN buses and IIO devices).
#[derive(Debug)]
pub struct MergedSource {
    sources: Vec<Box<dyn FrameSource + Send>>,
    ended: Vec<bool>,
    next: usize,
}

impl std::fmt::Debug for dyn FrameSource + Send {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.describe())
    }
}

impl MergedSource {
    pub fn new(sources: Vec<Box<dyn FrameSource + Send>>) -> MergedSource {
        let ended = vec![false; sources.len()];
        MergedSource {
            sources,
            ended,
            next: 0,
        }
    }
}

impl FrameSource for MergedSource {
    fn next_event(&mut self, timeout: Duration) -> Result<SourceEvent, SourceError> {
        let n = self.sources.len();
        let live = self.ended.iter().filter(|e| !**e).count().max(1) as u32;
        // First whatever is ready, then a share of the timeout each.
        for wait in [Duration::ZERO, timeout / live] {
            for k in 0..n {
                let i = (self.next + k) % n;
                if self.ended[i] {
                    continue;
                }
                match self.sources[i].next_event(wait)? {
                    SourceEvent::End => self.ended[i] = true,
                    SourceEvent::Idle => {}
                    ev => {
                        self.next = (i + 1) % n;
                        return Ok(ev);
                    }
                }
            }
            if self.ended.iter().all(|e| *e) {
                return Ok(SourceEvent::End);
            }
        }
        Ok(SourceEvent::Idle)
    }

    fn stats(&self) -> SourceStats {
        let mut s = SourceStats::default();
        for src in &self.sources {
            let t = src.stats();
            s.bad_lines += t.bad_lines;
            s.unknown_bus_frames += t.unknown_bus_frames;
            s.error_frames += t.error_frames;
            s.read_errors += t.read_errors;
            s.bad_scans += t.bad_scans;
        }
        s
    }

    fn describe(&self) -> String {
        let d: Vec<String> = self.sources.iter().map(|s| s.describe()).collect();
        d.join(" + ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::site::LoadedSite;

    #[test]
    fn garbage_lines_are_counted_with_their_numbers_and_reading_goes_on() {
        let site = LoadedSite::reference().expect("site").site;
        let path = std::env::temp_dir().join(format!("wayside-src-{}.log", std::process::id()));
        let mut bytes = b"(1.000000) can0 101#0011223344556677\n".to_vec();
        bytes.extend_from_slice(b"this is not a frame\n");
        bytes.extend_from_slice(&[0xFF, 0xFE, b'\n']); // not UTF-8
        bytes.extend_from_slice(b"(1.000500) can9 101#00\n"); // unknown interface
        bytes.extend_from_slice(b"# a comment\n\n");
        bytes.extend_from_slice(b"(1.001000) can1 201#0011223344556677\n");
        std::fs::write(&path, bytes).expect("write");
        let mut src = CandumpSource::open(&path, &site, Pace::AsFastAsPossible).expect("open");
        let mut frames = Vec::new();
        loop {
            match src.next_event(Duration::from_millis(10)).expect("read") {
                SourceEvent::Frame(f) => frames.push(f),
                SourceEvent::Scan(_) | SourceEvent::Idle => {}
                SourceEvent::End => break,
            }
        }
        let _ = std::fs::remove_file(&path);
        assert_eq!(frames.len(), 2);
        assert_eq!(frames[0].bus, 0);
        assert_eq!(frames[1].bus, 1);
        let s = src.stats();
        assert_eq!(s.bad_lines, 2);
        assert_eq!(s.unknown_bus_frames, 1);
        assert_eq!(
            src.first_bad_lines
                .iter()
                .map(|b| b.line)
                .collect::<Vec<_>>(),
            vec![2, 3]
        );
    }

    #[test]
    fn a_missing_log_names_the_file() {
        let site = LoadedSite::reference().expect("site").site;
        let err = CandumpSource::open(Path::new("/nonexistent/x.log"), &site, Pace::RealTime)
            .expect_err("refused");
        assert!(err.to_string().contains("/nonexistent/x.log"));
    }
}
