//! [`IioSource`]: scans from Linux IIO devices' buffered capture, as
//! [`SourceEvent::Scan`]s.
//!
//! One reader per configured device: the sysfs tree gives the layout (and
//! is written to enable the channels and the buffer when the device is
//! `configure`d), the character device gives the scans. The character
//! device may also be a recorded capture (a regular file with the same
//! bytes), replayed as fast as possible or at its recorded pace; the
//! devices' scans are then merged in time order, as a live capture
//! delivers them.

use std::collections::VecDeque;
use std::fs::File;
use std::io::Read as _;
use std::os::fd::AsFd as _;
use std::os::unix::fs::{FileTypeExt as _, OpenOptionsExt as _};
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use wayside_types::config::SiteConfig;
use wayside_types::payload::MAX_BLOCK_CHANNELS;

use crate::assembler::ScanRecord;
use crate::codec::WireFormat;
use crate::iio::{IioDeviceDir, IioError, IioGroup, ScanLayout};
use crate::source::{FrameSource, Pace, Pacer, SourceError, SourceEvent, SourceStats};

/// Bytes read from a device at a time (rounded down to whole scans).
const READ_BYTES: usize = 1 << 16;

/// A partial scan, kept for the report.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BadScan {
    /// The character device or capture file.
    pub path: PathBuf,
    /// Byte offset of the partial scan.
    pub offset: u64,
    /// Bytes present of the scan's size.
    pub bytes: usize,
    pub scan_bytes: usize,
}

impl std::fmt::Display for BadScan {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: partial scan at byte {} ({} of {} bytes)",
            self.path.display(),
            self.offset,
            self.bytes,
            self.scan_bytes
        )
    }
}

#[derive(Debug)]
struct Reader {
    group: u16,
    dir: IioDeviceDir,
    dev_path: PathBuf,
    file: File,
    char_device: bool,
    layout: ScanLayout,
    /// Layout element of each column.
    columns: Vec<usize>,
    /// Device timestamp clock → UNIX epoch.
    clock_offset_ns: i64,
    period_ns: i64,
    buf: Vec<u8>,
    /// File offset of `buf[0]`.
    offset: u64,
    pending: VecDeque<ScanRecord>,
    eof: bool,
    scans: u64,
    /// Time of scan 0 for a device without a timestamp channel.
    anchor_ns: Option<i64>,
    configured: bool,
}

impl Drop for Reader {
    fn drop(&mut self) {
        if self.configured {
            self.dir.disable();
        }
    }
}

fn now_ns() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0)
}

/// ns to add to a timestamp of `clock` to get the UNIX epoch.
fn clock_offset(dir: &IioDeviceDir) -> Result<i64, IioError> {
    use nix::time::{ClockId, clock_gettime};
    let name = dir.timestamp_clock()?;
    let id = match name.as_str() {
        "realtime" | "realtime_coarse" | "tai" => return Ok(0),
        "monotonic" | "monotonic_coarse" => ClockId::CLOCK_MONOTONIC,
        "monotonic_raw" => ClockId::CLOCK_MONOTONIC_RAW,
        "boottime" => ClockId::CLOCK_BOOTTIME,
        other => {
            return Err(IioError::Parse {
                path: dir.path.join("current_timestamp_clock"),
                problem: format!("unknown timestamp clock {other:?}"),
            });
        }
    };
    let t = clock_gettime(id).map_err(|e| IioError::Read {
        path: dir.path.join("current_timestamp_clock"),
        source: std::io::Error::from(e),
    })?;
    Ok(now_ns() - (t.tv_sec() * 1_000_000_000 + t.tv_nsec()))
}

impl Reader {
    fn open(site: &SiteConfig, g: &IioGroup) -> Result<Reader, IioError> {
        let dev = &site.iio_devices[g.device];
        let dir = IioDeviceDir::find(&site.iio.sysfs_root, &dev.device)?;
        let wanted: Vec<&str> = g.columns.iter().map(|c| c.element.as_str()).collect();
        let layout_error = |problem: String| IioError::Layout {
            device: format!("{} ({})", dev.name, dir.name),
            dir: dir.scan_dir(),
            problem,
        };
        if dev.configure {
            dir.configure(&wanted, dev.sample_rate_hz, dev.buffer_scans)?;
        } else if let Some(hz) = dir.sampling_frequency()?
            && (hz - dev.sample_rate_hz).abs() > dev.sample_rate_hz * 1e-3
        {
            return Err(layout_error(format!(
                "runs at {hz} Hz, the configuration says {} Hz",
                dev.sample_rate_hz
            )));
        }
        let all = dir.elements()?;
        for name in &wanted {
            match all.iter().find(|e| e.name == *name) {
                None => {
                    return Err(IioError::NoElement {
                        device: format!("{} ({})", dev.name, dir.name),
                        dir: dir.scan_dir(),
                        channel: (*name).to_string(),
                        available: all.into_iter().map(|e| e.name).collect(),
                    });
                }
                Some(e) if !e.enabled => {
                    return Err(layout_error(format!(
                        "scan element {name} is not enabled (in_{name}_en is 0) and the device is not configured by wayside"
                    )));
                }
                Some(_) => {}
            }
        }
        let layout = dir.layout()?;
        let mut columns = Vec::new();
        for name in &wanted {
            let Some(e) = layout.element(name) else {
                return Err(layout_error(format!("scan element {name} vanished")));
            };
            if layout.elements[e].ty.repeat > 1 {
                return Err(layout_error(format!(
                    "scan element {name} is repeated ({}): one channel is one value",
                    layout.elements[e].ty
                )));
            }
            columns.push(e);
        }
        let clock_offset_ns = if layout.timestamp().is_some() {
            clock_offset(&dir)?
        } else {
            0
        };
        let dev_path = site.iio.dev_root.join(&dir.dev_name);
        let open_error = |source| IioError::OpenDevice {
            path: dev_path.clone(),
            source,
        };
        let meta = std::fs::metadata(&dev_path).map_err(open_error)?;
        let char_device = meta.file_type().is_char_device();
        let mut opts = std::fs::OpenOptions::new();
        opts.read(true);
        if char_device {
            // Read what is there and poll for more, so that one quiet device
            // does not hold the others back.
            opts.custom_flags(nix::fcntl::OFlag::O_NONBLOCK.bits());
        }
        let file = opts.open(&dev_path).map_err(open_error)?;
        Ok(Reader {
            group: g.index,
            dev_path,
            file,
            char_device,
            columns,
            clock_offset_ns,
            period_ns: g.period_ns() as i64,
            buf: Vec::with_capacity(READ_BYTES),
            offset: 0,
            pending: VecDeque::new(),
            eof: false,
            scans: 0,
            anchor_ns: None,
            configured: dev.configure,
            layout,
            dir,
        })
    }

    /// Reads what the device has (a chunk of whole scans) and decodes it.
    /// Returns false when nothing was available.
    fn fill(&mut self, stats: &mut SourceStats, bad: &mut Vec<BadScan>) -> Result<bool, IioError> {
        let scan = self.layout.scan_bytes;
        let have = self.buf.len();
        let want = (READ_BYTES / scan).max(1) * scan;
        self.buf.resize(have + want, 0);
        let n = match self.file.read(&mut self.buf[have..]) {
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                self.buf.truncate(have);
                return Ok(false);
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {
                self.buf.truncate(have);
                return Ok(false);
            }
            Err(source) => {
                self.buf.truncate(have);
                return Err(IioError::ReadDevice {
                    path: self.dev_path.clone(),
                    source,
                });
            }
        };
        self.buf.truncate(have + n);
        if n == 0 {
            self.eof = true;
            if !self.buf.is_empty() {
                stats.bad_scans += 1;
                if bad.len() < 20 {
                    bad.push(BadScan {
                        path: self.dev_path.clone(),
                        offset: self.offset,
                        bytes: self.buf.len(),
                        scan_bytes: scan,
                    });
                }
                self.offset += self.buf.len() as u64;
                self.buf.clear();
            }
            return Ok(false);
        }
        let whole = self.buf.len() / scan * scan;
        for chunk in self.buf[..whole].chunks_exact(scan) {
            let t_ns = match self.layout.timestamp_of(chunk) {
                Some(t) => t.saturating_add(self.clock_offset_ns),
                None => {
                    let anchor = *self.anchor_ns.get_or_insert_with(now_ns);
                    anchor + self.scans as i64 * self.period_ns
                }
            };
            let mut values = [f64::NAN; MAX_BLOCK_CHANNELS];
            let mut saturated = 0u8;
            for (c, &e) in self.columns.iter().enumerate() {
                if let Some((v, sat)) = self.layout.elements[e].physical(chunk) {
                    values[c] = v;
                    if sat {
                        saturated |= 1 << c;
                    }
                }
            }
            self.pending.push_back(ScanRecord {
                t_ns,
                group: self.group,
                values,
                saturated,
            });
            self.scans += 1;
        }
        self.buf.drain(..whole);
        self.offset += whole as u64;
        Ok(true)
    }
}

/// Reads the site's IIO devices.
#[derive(Debug)]
pub struct IioSource {
    readers: Vec<Reader>,
    pacer: Pacer,
    stats: SourceStats,
    /// The first partial scans, with their files and offsets.
    pub first_bad_scans: Vec<BadScan>,
}

impl IioSource {
    /// Opens (and, where configured, sets up) every IIO device of the site.
    /// `pace` applies to recorded captures; a live device is read as it
    /// delivers.
    pub fn open(
        site: &SiteConfig,
        wire: &WireFormat,
        pace: Pace,
    ) -> Result<IioSource, SourceError> {
        let mut readers = Vec::new();
        for g in &wire.iio_groups {
            readers.push(Reader::open(site, g)?);
        }
        Ok(IioSource {
            readers,
            pacer: Pacer::new(pace),
            stats: SourceStats::default(),
            first_bad_scans: Vec::new(),
        })
    }

    /// The layout of each device, in group order (for logs and tests).
    pub fn layouts(&self) -> Vec<(&Path, &ScanLayout)> {
        self.readers
            .iter()
            .map(|r| (r.dev_path.as_path(), &r.layout))
            .collect()
    }

    fn wait_readable(&self, timeout: Duration) -> Result<(), SourceError> {
        use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
        let live: Vec<&Reader> = self
            .readers
            .iter()
            .filter(|r| r.char_device && !r.eof)
            .collect();
        if live.is_empty() {
            return Ok(());
        }
        let mut fds: Vec<PollFd> = live
            .iter()
            .map(|r| PollFd::new(r.file.as_fd(), PollFlags::POLLIN))
            .collect();
        let ms = PollTimeout::try_from(timeout.as_millis().min(60_000) as i32)
            .unwrap_or(PollTimeout::MAX);
        match poll(&mut fds, ms) {
            Ok(_) | Err(nix::errno::Errno::EINTR) => Ok(()),
            Err(e) => Err(SourceError::Iio(IioError::ReadDevice {
                path: live[0].dev_path.clone(),
                source: std::io::Error::from(e),
            })),
        }
    }
}

impl FrameSource for IioSource {
    fn next_event(&mut self, timeout: Duration) -> Result<SourceEvent, SourceError> {
        let mut waited = false;
        loop {
            for r in &mut self.readers {
                // A recorded capture is always readable: keep one scan of
                // each in hand so that the merge is in time order.
                while r.pending.is_empty() && !r.eof {
                    if !r.fill(&mut self.stats, &mut self.first_bad_scans)? {
                        break;
                    }
                }
            }
            let next = self
                .readers
                .iter()
                .enumerate()
                .filter_map(|(i, r)| r.pending.front().map(|s| (s.t_ns, i)))
                .min();
            if let Some((t_ns, i)) = next {
                if !self.pacer.wait(t_ns, timeout) {
                    return Ok(SourceEvent::Idle);
                }
                if let Some(s) = self.readers[i].pending.pop_front() {
                    return Ok(SourceEvent::Scan(s));
                }
            }
            if self.readers.iter().all(|r| r.eof) {
                return Ok(SourceEvent::End);
            }
            if waited {
                return Ok(SourceEvent::Idle);
            }
            self.wait_readable(timeout)?;
            waited = true;
        }
    }

    fn stats(&self) -> SourceStats {
        self.stats.clone()
    }

    fn describe(&self) -> String {
        let devs: Vec<String> = self
            .readers
            .iter()
            .map(|r| format!("{} ({})", r.dev_path.display(), r.dir.name))
            .collect();
        format!("iio {}", devs.join(","))
    }

    fn live(&self) -> bool {
        self.pacer.pace == Pace::RealTime || self.readers.iter().any(|r| r.char_device)
    }
}
