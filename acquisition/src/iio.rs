//! Linux IIO buffered capture: the channel layout from sysfs, the samples
//! from the character device.
//!
//! An IIO ADC samples all its enabled channels together; one *scan* is one
//! sample instant of each. The kernel describes where every channel sits in
//! a scan under `scan_elements/` (or `buffer0/`): `in_<ch>_en` (enabled),
//! `in_<ch>_index` (order in the scan) and `in_<ch>_type`, of the form
//! `[be|le]:[s|u|f]bits/storagebits[Xrepeat]>>shift`. Each element starts at
//! a multiple of its own size and the scan is padded to a multiple of its
//! largest element (the kernel's `iio_compute_scan_bytes`). A channel's value
//! is `(raw + offset) × scale` with `in_<ch>_offset` and `in_<ch>_scale`
//! (per channel or shared by its type, `in_voltage_scale`); the scan's
//! timestamp channel carries ns in the clock named by
//! `current_timestamp_clock`. Sources: the kernel's
//! `Documentation/ABI/testing/sysfs-bus-iio` and `Documentation/iio/iio_devbuf.rst`.
//!
//! [`IioGroup`] is the pure part (which site channels a device carries,
//! built from the configuration); [`ScanType`] and [`ScanLayout`] decode
//! scans; [`IioDeviceDir`] reads (and, when asked, writes) the sysfs tree.

use std::fmt;
use std::path::{Path, PathBuf};

use wayside_types::ChannelIndex;
use wayside_types::config::{Calibration, ChannelKind, SiteConfig};

/// One device's channels: a frame group whose frames are scans.
#[derive(Debug, Clone, PartialEq)]
pub struct IioGroup {
    /// Group index (after the CAN groups) carried by the device's blocks.
    pub index: u16,
    /// Index into the site's `iio_devices`.
    pub device: usize,
    /// The configured device name.
    pub name: String,
    pub columns: Vec<IioColumn>,
    pub sample_rate_hz: f64,
}

/// One calibrated column of an IIO group.
#[derive(Debug, Clone, PartialEq)]
pub struct IioColumn {
    pub channel: ChannelIndex,
    pub kind: ChannelKind,
    /// Scan element name (`voltage0`).
    pub element: String,
    pub calibration: Calibration,
}

impl IioGroup {
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.sample_rate_hz).round() as u64
    }

    /// The groups of every configured IIO device that some channel reads,
    /// numbered from `first_index`; columns in configuration order.
    pub fn from_site(site: &SiteConfig, first_index: u16) -> Vec<IioGroup> {
        let mut groups: Vec<IioGroup> = Vec::new();
        for (d, dev) in site.iio_devices.iter().enumerate() {
            let columns: Vec<IioColumn> = site
                .channels
                .iter()
                .filter_map(|c| {
                    let io = c.iio.as_ref().filter(|io| io.device == d)?;
                    Some(IioColumn {
                        channel: c.index,
                        kind: c.kind,
                        element: io.channel.clone(),
                        calibration: c.calibration,
                    })
                })
                .collect();
            if columns.is_empty() {
                continue;
            }
            groups.push(IioGroup {
                index: first_index + groups.len() as u16,
                device: d,
                name: dev.name.clone(),
                columns,
                sample_rate_hz: dev.sample_rate_hz,
            });
        }
        groups
    }
}

/// How a scan element's bits are to be read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SampleFormat {
    Signed,
    Unsigned,
    /// IEEE 754 (32 or 64 bits).
    Float,
}

/// A scan element's storage: `le:s16/16>>0`, `be:u24/32>>8`, `le:s16/16X4>>0`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScanType {
    pub big_endian: bool,
    pub format: SampleFormat,
    /// Bits that carry the value.
    pub bits: u8,
    /// Bits the value occupies in the scan (8, 16, 32 or 64).
    pub storage_bits: u8,
    /// Values stored one after the other (1 unless `Xn` is given).
    pub repeat: u8,
    /// Right shift before the value bits are masked out.
    pub shift: u8,
}

/// Why a `_type` attribute could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0} (expected [be|le]:[s|u|f]BITS/STORAGEBITS[Xrepeat][>>shift])")]
pub struct ScanTypeError(String);

impl std::str::FromStr for ScanType {
    type Err = ScanTypeError;

    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let bad = |what: &str| ScanTypeError(format!("{what} in {text:?}"));
        let s = text.trim();
        let (endian, rest) = s.split_once(':').ok_or_else(|| bad("no endianness"))?;
        let big_endian = match endian {
            "be" => true,
            "le" => false,
            _ => return Err(bad("endianness is neither be nor le")),
        };
        let mut chars = rest.chars();
        let format = match chars.next() {
            Some('s') => SampleFormat::Signed,
            Some('u') => SampleFormat::Unsigned,
            Some('f') => SampleFormat::Float,
            _ => return Err(bad("sign is neither s, u nor f")),
        };
        let rest = chars.as_str();
        let (sizes, shift) = match rest.split_once(">>") {
            Some((a, b)) => (a, b.parse::<u8>().map_err(|_| bad("bad shift"))?),
            None => (rest, 0),
        };
        let (bits, storage) = sizes.split_once('/').ok_or_else(|| bad("no '/'"))?;
        let (storage, repeat) = match storage.split_once('X') {
            Some((a, r)) => (a, r.parse::<u8>().map_err(|_| bad("bad repeat"))?),
            None => (storage, 1),
        };
        let bits: u8 = bits.parse().map_err(|_| bad("bad bit count"))?;
        let storage_bits: u8 = storage.parse().map_err(|_| bad("bad storage bit count"))?;
        if ![8, 16, 32, 64].contains(&storage_bits) {
            return Err(bad("storage bits must be 8, 16, 32 or 64"));
        }
        if bits == 0 || u32::from(bits) + u32::from(shift) > u32::from(storage_bits) {
            return Err(bad("bits plus shift exceed the storage"));
        }
        if format == SampleFormat::Float && (bits != storage_bits || !(bits == 32 || bits == 64)) {
            return Err(bad("a float is 32 or 64 bits filling its storage"));
        }
        Ok(ScanType {
            big_endian,
            format,
            bits,
            storage_bits,
            repeat: repeat.max(1),
            shift,
        })
    }
}

impl fmt::Display for ScanType {
    /// As the kernel prints it.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let e = if self.big_endian { "be" } else { "le" };
        let s = match self.format {
            SampleFormat::Signed => 's',
            SampleFormat::Unsigned => 'u',
            SampleFormat::Float => 'f',
        };
        write!(f, "{e}:{s}{}/{}", self.bits, self.storage_bits)?;
        if self.repeat > 1 {
            write!(f, "X{}", self.repeat)?;
        }
        write!(f, ">>{}", self.shift)
    }
}

impl ScanType {
    /// Bytes of one stored value.
    pub fn storage_bytes(&self) -> usize {
        usize::from(self.storage_bits) / 8
    }

    /// Bytes the element occupies (all repeats).
    pub fn element_bytes(&self) -> usize {
        self.storage_bytes() * usize::from(self.repeat)
    }

    /// The raw integer range of the value bits.
    pub fn raw_range(&self) -> (i64, i64) {
        match self.format {
            SampleFormat::Signed => {
                let half = 1i128 << (self.bits - 1);
                (-half as i64, (half - 1) as i64)
            }
            SampleFormat::Unsigned | SampleFormat::Float => {
                (0, ((1u128 << self.bits) - 1).min(i64::MAX as u128) as i64)
            }
        }
    }

    fn word(&self, bytes: &[u8]) -> u64 {
        let mut w = 0u64;
        if self.big_endian {
            for b in bytes {
                w = (w << 8) | u64::from(*b);
            }
        } else {
            for b in bytes.iter().rev() {
                w = (w << 8) | u64::from(*b);
            }
        }
        w
    }

    /// The integer of value `rep` of the element starting at `bytes`
    /// (shifted, masked and sign-extended; `None` for floats or too few bytes).
    pub fn read_int(&self, bytes: &[u8], rep: usize) -> Option<i64> {
        if self.format == SampleFormat::Float {
            return None;
        }
        let n = self.storage_bytes();
        let at = rep * n;
        let word = self.word(bytes.get(at..at + n)?);
        let mask = if self.bits == 64 {
            u64::MAX
        } else {
            (1u64 << self.bits) - 1
        };
        let v = (word >> self.shift) & mask;
        Some(match self.format {
            SampleFormat::Signed if self.bits < 64 && v & (1 << (self.bits - 1)) != 0 => {
                v as i64 - (1i64 << self.bits)
            }
            _ => v as i64,
        })
    }

    /// Reads value `rep` of the element starting at `bytes`: the raw value
    /// (an integer, or a float's value) and whether it sits at the end of
    /// the converter's range.
    pub fn read(&self, bytes: &[u8], rep: usize) -> Option<RawSample> {
        if self.format == SampleFormat::Float {
            let n = self.storage_bytes();
            let at = rep * n;
            let word = self.word(bytes.get(at..at + n)?);
            let v = if self.bits == 32 {
                f64::from(f32::from_bits(word as u32))
            } else {
                f64::from_bits(word)
            };
            return Some(RawSample {
                value: v,
                saturated: false,
            });
        }
        let raw = self.read_int(bytes, rep)?;
        let (lo, hi) = self.raw_range();
        Some(RawSample {
            value: raw as f64,
            saturated: raw == lo || raw == hi,
        })
    }

    /// Writes a raw integer (clamped to the range) as value `rep` of the
    /// element at `bytes` (the inverse of [`ScanType::read`]; used to record
    /// captures).
    pub fn write(&self, bytes: &mut [u8], rep: usize, raw: i64) {
        let n = self.storage_bytes();
        let at = rep * n;
        let Some(dst) = bytes.get_mut(at..at + n) else {
            return;
        };
        let word: u64 = if self.format == SampleFormat::Float {
            if self.bits == 32 {
                u64::from((raw as f32).to_bits())
            } else {
                (raw as f64).to_bits()
            }
        } else {
            let (lo, hi) = self.raw_range();
            let mask = if self.bits == 64 {
                u64::MAX
            } else {
                (1u64 << self.bits) - 1
            };
            ((raw.clamp(lo, hi) as u64) & mask) << self.shift
        };
        for (i, b) in dst.iter_mut().enumerate() {
            let k = if self.big_endian { n - 1 - i } else { i };
            *b = (word >> (8 * k)) as u8;
        }
    }
}

/// A value read from a scan, before offset and scale.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawSample {
    pub value: f64,
    pub saturated: bool,
}

/// One enabled scan element.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanElement {
    /// Name without `in_` (`voltage0`, `timestamp`).
    pub name: String,
    pub index: u32,
    pub ty: ScanType,
    /// Byte offset in the scan.
    pub offset_bytes: usize,
    /// `in_<name>_scale` (1 if the device has none).
    pub scale: f64,
    /// `in_<name>_offset` (0 if the device has none).
    pub offset: f64,
}

impl ScanElement {
    /// The element's value in the channel's unit: `(raw + offset) × scale`.
    pub fn physical(&self, scan: &[u8]) -> Option<(f64, bool)> {
        let r = self.ty.read(scan.get(self.offset_bytes..)?, 0)?;
        Some(((r.value + self.offset) * self.scale, r.saturated))
    }

    /// The raw value that reads back as `physical` (rounded).
    pub fn raw_for(&self, physical: f64) -> i64 {
        (physical / self.scale - self.offset).round() as i64
    }
}

/// Where every enabled element sits in a scan.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanLayout {
    /// Enabled elements in scan order.
    pub elements: Vec<ScanElement>,
    /// Bytes per scan.
    pub scan_bytes: usize,
}

impl ScanLayout {
    /// Lays out the enabled elements (`offset_bytes` is filled in) the way
    /// the kernel does.
    pub fn new(mut elements: Vec<ScanElement>) -> Result<ScanLayout, String> {
        elements.sort_by_key(|e| e.index);
        if let Some(w) = elements.windows(2).find(|w| w[0].index == w[1].index) {
            return Err(format!(
                "scan elements {} and {} share index {}",
                w[0].name, w[1].name, w[0].index
            ));
        }
        let mut at = 0usize;
        let mut largest = 1usize;
        for e in &mut elements {
            let len = e.ty.element_bytes();
            at = at.div_ceil(len) * len;
            e.offset_bytes = at;
            at += len;
            largest = largest.max(len);
        }
        let scan_bytes = at.div_ceil(largest) * largest;
        if scan_bytes == 0 {
            return Err("no scan element is enabled".into());
        }
        Ok(ScanLayout {
            elements,
            scan_bytes,
        })
    }

    pub fn element(&self, name: &str) -> Option<usize> {
        self.elements.iter().position(|e| e.name == name)
    }

    /// The timestamp element, if enabled.
    pub fn timestamp(&self) -> Option<usize> {
        self.element("timestamp")
    }

    /// The timestamp of a scan (ns in the device's timestamp clock).
    pub fn timestamp_of(&self, scan: &[u8]) -> Option<i64> {
        let e = &self.elements[self.timestamp()?];
        e.ty.read_int(scan.get(e.offset_bytes..)?, 0)
    }
}

// ---------------------------------------------------------------------------
// sysfs
// ---------------------------------------------------------------------------

/// What went wrong with an IIO device; every variant names the file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum IioError {
    #[error(
        "no IIO device {wanted:?} under {root} (found: {})",
        if found.is_empty() { "none".to_string() } else { found.join(", ") }
    )]
    NoDevice {
        root: PathBuf,
        wanted: String,
        found: Vec<String>,
    },
    #[error("cannot read {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write {value:?} to {path}: {source}")]
    Write {
        path: PathBuf,
        value: String,
        source: std::io::Error,
    },
    #[error("{path}: {problem}")]
    Parse { path: PathBuf, problem: String },
    #[error("IIO device {device} ({dir}) has no scan element {channel:?} (it has: {})", available.join(", "))]
    NoElement {
        device: String,
        dir: PathBuf,
        channel: String,
        available: Vec<String>,
    },
    #[error("IIO device {device} ({dir}): {problem}")]
    Layout {
        device: String,
        dir: PathBuf,
        problem: String,
    },
    #[error("cannot open the IIO character device {path}: {source}")]
    OpenDevice {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot read the IIO character device {path}: {source}")]
    ReadDevice {
        path: PathBuf,
        source: std::io::Error,
    },
}

fn read_text(path: &Path) -> Result<String, IioError> {
    std::fs::read_to_string(path)
        .map(|s| s.trim().to_string())
        .map_err(|source| IioError::Read {
            path: path.to_path_buf(),
            source,
        })
}

fn read_opt(path: &Path) -> Result<Option<String>, IioError> {
    match std::fs::read_to_string(path) {
        Ok(s) => Ok(Some(s.trim().to_string())),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(source) => Err(IioError::Read {
            path: path.to_path_buf(),
            source,
        }),
    }
}

fn parse_num<T: std::str::FromStr>(path: &Path, text: &str) -> Result<T, IioError> {
    text.parse::<T>().map_err(|_| IioError::Parse {
        path: path.to_path_buf(),
        problem: format!("{text:?} is not a number"),
    })
}

fn write_text(path: &Path, value: &str) -> Result<(), IioError> {
    std::fs::write(path, value).map_err(|source| IioError::Write {
        path: path.to_path_buf(),
        value: value.to_string(),
        source,
    })
}

/// A scan element as sysfs describes it (enabled or not).
#[derive(Debug, Clone, PartialEq)]
pub struct ElementInfo {
    pub name: String,
    pub enabled: bool,
    pub index: u32,
    pub ty: ScanType,
}

/// One device's sysfs directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IioDeviceDir {
    /// `…/iio:deviceN`.
    pub path: PathBuf,
    /// `iio:deviceN` (also the character device's name).
    pub dev_name: String,
    /// The `name` attribute (the driver's name for the part).
    pub name: String,
}

impl IioDeviceDir {
    /// Finds a device by its `name` attribute or its `iio:deviceN` directory.
    pub fn find(root: &Path, wanted: &str) -> Result<IioDeviceDir, IioError> {
        let entries = std::fs::read_dir(root).map_err(|source| IioError::Read {
            path: root.to_path_buf(),
            source,
        })?;
        let mut found = Vec::new();
        let mut dirs: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("iio:device"))
            })
            .collect();
        dirs.sort();
        for path in dirs {
            let dev_name = path
                .file_name()
                .and_then(|n| n.to_str())
                .unwrap_or_default()
                .to_string();
            let name = read_opt(&path.join("name"))?.unwrap_or_default();
            if dev_name == wanted || name == wanted {
                return Ok(IioDeviceDir {
                    path,
                    dev_name,
                    name,
                });
            }
            found.push(format!("{dev_name} ({name})"));
        }
        Err(IioError::NoDevice {
            root: root.to_path_buf(),
            wanted: wanted.to_string(),
            found,
        })
    }

    /// The directory holding the scan elements: `buffer0/` on current
    /// kernels, `scan_elements/` on older ones (still there as a legacy
    /// alias).
    pub fn scan_dir(&self) -> PathBuf {
        let legacy = self.path.join("scan_elements");
        if legacy.is_dir() {
            legacy
        } else {
            self.path.join("buffer0")
        }
    }

    /// The buffer's attribute directory (`buffer/` or `buffer0/`).
    pub fn buffer_dir(&self) -> PathBuf {
        let legacy = self.path.join("buffer");
        if legacy.is_dir() {
            legacy
        } else {
            self.path.join("buffer0")
        }
    }

    /// Every scan element of the device, in index order.
    pub fn elements(&self) -> Result<Vec<ElementInfo>, IioError> {
        let dir = self.scan_dir();
        let entries = std::fs::read_dir(&dir).map_err(|source| IioError::Read {
            path: dir.clone(),
            source,
        })?;
        let mut names: Vec<String> = entries
            .filter_map(|e| e.ok())
            .filter_map(|e| e.file_name().to_str().map(str::to_string))
            .filter_map(|n| {
                n.strip_prefix("in_")
                    .and_then(|n| n.strip_suffix("_en"))
                    .map(str::to_string)
            })
            .collect();
        names.sort();
        let mut out = Vec::new();
        for name in names {
            let en_path = dir.join(format!("in_{name}_en"));
            let en: u32 = parse_num(&en_path, &read_text(&en_path)?)?;
            let idx_path = dir.join(format!("in_{name}_index"));
            let index: u32 = parse_num(&idx_path, &read_text(&idx_path)?)?;
            let ty_path = dir.join(format!("in_{name}_type"));
            let ty = read_text(&ty_path)?
                .parse::<ScanType>()
                .map_err(|e| IioError::Parse {
                    path: ty_path.clone(),
                    problem: e.to_string(),
                })?;
            out.push(ElementInfo {
                name,
                enabled: en != 0,
                index,
                ty,
            });
        }
        out.sort_by_key(|e| e.index);
        Ok(out)
    }

    /// `in_<name>_<attr>`, else the attribute shared by the channel's type
    /// (`in_voltage_scale` for `voltage3`, `in_voltage-voltage_scale` for
    /// `voltage0-voltage1`).
    fn channel_attr(&self, name: &str, attr: &str) -> Result<Option<f64>, IioError> {
        let shared: String = name.chars().filter(|c| !c.is_ascii_digit()).collect();
        for n in [name, shared.as_str()] {
            let path = self.path.join(format!("in_{n}_{attr}"));
            if let Some(text) = read_opt(&path)? {
                return parse_num(&path, &text).map(Some);
            }
        }
        Ok(None)
    }

    /// The layout of the enabled elements with their scales and offsets.
    pub fn layout(&self) -> Result<ScanLayout, IioError> {
        let mut elements = Vec::new();
        for e in self.elements()?.into_iter().filter(|e| e.enabled) {
            let (scale, offset) = if e.name == "timestamp" {
                (1.0, 0.0)
            } else {
                (
                    self.channel_attr(&e.name, "scale")?.unwrap_or(1.0),
                    self.channel_attr(&e.name, "offset")?.unwrap_or(0.0),
                )
            };
            elements.push(ScanElement {
                name: e.name,
                index: e.index,
                ty: e.ty,
                offset_bytes: 0,
                scale,
                offset,
            });
        }
        ScanLayout::new(elements).map_err(|problem| IioError::Layout {
            device: self.name.clone(),
            dir: self.scan_dir(),
            problem,
        })
    }

    /// The clock of the timestamp channel (`realtime` unless the device
    /// says otherwise).
    pub fn timestamp_clock(&self) -> Result<String, IioError> {
        Ok(read_opt(&self.path.join("current_timestamp_clock"))?
            .unwrap_or_else(|| "realtime".into()))
    }

    /// The device's sampling frequency attribute, if it has one.
    pub fn sampling_frequency_path(&self) -> Option<PathBuf> {
        ["sampling_frequency", "in_voltage_sampling_frequency"]
            .into_iter()
            .map(|n| self.path.join(n))
            .find(|p| p.exists())
    }

    /// Sets the device up for buffered capture of `wanted` (plus the
    /// timestamp, when the device has one): the buffer is disabled, exactly
    /// these elements enabled, the rate and buffer length written and read
    /// back, and the buffer enabled.
    pub fn configure(
        &self,
        wanted: &[&str],
        sample_rate_hz: f64,
        buffer_scans: u32,
    ) -> Result<(), IioError> {
        let enable = self.buffer_dir().join("enable");
        write_text(&enable, "0")?;
        let elements = self.elements()?;
        for w in wanted {
            if !elements.iter().any(|e| e.name == *w) {
                return Err(IioError::NoElement {
                    device: self.name.clone(),
                    dir: self.scan_dir(),
                    channel: (*w).to_string(),
                    available: elements.iter().map(|e| e.name.clone()).collect(),
                });
            }
        }
        let dir = self.scan_dir();
        for e in &elements {
            let on = e.name == "timestamp" || wanted.contains(&e.name.as_str());
            let path = dir.join(format!("in_{}_en", e.name));
            write_text(&path, if on { "1" } else { "0" })?;
            let back: u32 = parse_num(&path, &read_text(&path)?)?;
            if (back != 0) != on {
                return Err(IioError::Parse {
                    path,
                    problem: format!("wrote {}, the device kept {back}", u8::from(on)),
                });
            }
        }
        if let Some(path) = self.sampling_frequency_path() {
            write_text(&path, &format_rate(sample_rate_hz))?;
            let back: f64 = parse_num(&path, &read_text(&path)?)?;
            if (back - sample_rate_hz).abs() > sample_rate_hz * 1e-3 {
                return Err(IioError::Parse {
                    path,
                    problem: format!(
                        "the device runs at {back} Hz, not the configured {sample_rate_hz} Hz"
                    ),
                });
            }
        }
        write_text(&self.buffer_dir().join("length"), &buffer_scans.to_string())?;
        write_text(&enable, "1")
    }

    /// Stops the capture (best effort, at shutdown).
    pub fn disable(&self) {
        let _ = std::fs::write(self.buffer_dir().join("enable"), "0");
    }

    /// The configured rate as the device reports it, if it can.
    pub fn sampling_frequency(&self) -> Result<Option<f64>, IioError> {
        match self.sampling_frequency_path() {
            Some(p) => {
                let t = read_text(&p)?;
                parse_num(&p, &t).map(Some)
            }
            None => Ok(None),
        }
    }
}

fn format_rate(hz: f64) -> String {
    if hz.fract() == 0.0 {
        format!("{}", hz as u64)
    } else {
        format!("{hz}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ty(s: &str) -> ScanType {
        s.parse().expect("valid type")
    }

    #[test]
    fn scan_types_parse_and_print_as_the_kernel_does() {
        for s in [
            "le:s16/16>>0",
            "be:u24/32>>8",
            "le:s12/16>>4",
            "le:s64/64>>0",
            "le:s16/16X4>>0",
            "be:f32/32>>0",
        ] {
            assert_eq!(ty(s).to_string(), s);
        }
        let t = ty("be:u24/32>>8");
        assert!(t.big_endian);
        assert_eq!((t.bits, t.storage_bits, t.shift, t.repeat), (24, 32, 8, 1));
        assert_eq!(ty("le:s16/16X3>>0").element_bytes(), 6);
        // The shift is optional in older kernels' output.
        assert_eq!(ty("le:u12/16").shift, 0);
    }

    #[test]
    fn bad_scan_types_say_what_is_wrong() {
        for (s, what) in [
            ("xx:s16/16>>0", "endianness"),
            ("le:q16/16>>0", "sign"),
            ("le:s16>>0", "'/'"),
            ("le:s16/12>>0", "storage bits"),
            ("le:s16/16>>4", "exceed"),
            ("le:s0/16>>0", "exceed"),
            ("le:f16/16>>0", "float"),
            ("le:s16/16Xz>>0", "repeat"),
            ("", "endianness"),
        ] {
            let e = s.parse::<ScanType>().expect_err(s).to_string();
            assert!(e.contains(what), "{s}: {e}");
        }
    }

    #[test]
    fn values_read_back_what_was_written_with_sign_shift_and_endianness() {
        for (s, raws) in [
            ("le:s16/16>>0", vec![-32768, -1, 0, 1234, 32767]),
            ("be:u24/32>>8", vec![0, 1, 8_388_608, 16_777_215]),
            ("be:s24/32>>8", vec![-8_388_608, -5, 0, 8_388_607]),
            ("le:s12/16>>4", vec![-2048, -1, 0, 2047]),
            ("le:u16/16>>0", vec![0, 32768, 65535]),
        ] {
            let t = ty(s);
            let (lo, hi) = t.raw_range();
            for raw in raws {
                let mut b = vec![0xAAu8; t.storage_bytes()];
                t.write(&mut b, 0, raw);
                let r = t.read(&b, 0).expect("fits");
                assert_eq!(r.value, raw as f64, "{s} {raw}");
                assert_eq!(r.saturated, raw == lo || raw == hi, "{s} {raw}");
            }
        }
        // The bits around a shifted value are other data, not the value.
        let t = ty("be:s24/32>>8");
        let r = t.read(&[0xFF, 0xFF, 0xFE, 0x7F], 0).expect("fits");
        assert_eq!(r.value, -2.0);
        let t = ty("le:u12/16>>4");
        assert_eq!(t.read(&[0x0F, 0x12], 0).expect("fits").value, 0x120 as f64);
    }

    #[test]
    fn elements_align_to_their_size_and_the_scan_to_the_largest() {
        let el = |name: &str, index: u32, t: &str| ScanElement {
            name: name.into(),
            index,
            ty: ty(t),
            offset_bytes: 0,
            scale: 1.0,
            offset: 0.0,
        };
        // Three 16-bit values then a timestamp: 6 bytes padded to 8.
        let l = ScanLayout::new(vec![
            el("timestamp", 8, "le:s64/64>>0"),
            el("voltage2", 2, "le:s16/16>>0"),
            el("voltage0", 0, "le:s16/16>>0"),
            el("voltage5", 5, "le:s16/16>>0"),
        ])
        .expect("layout");
        let offsets: Vec<(&str, usize)> = l
            .elements
            .iter()
            .map(|e| (e.name.as_str(), e.offset_bytes))
            .collect();
        assert_eq!(
            offsets,
            vec![
                ("voltage0", 0),
                ("voltage2", 2),
                ("voltage5", 4),
                ("timestamp", 8)
            ]
        );
        assert_eq!(l.scan_bytes, 16);
        // An 8-bit element before a 32-bit one leaves a 3-byte hole; the
        // scan ends padded to 4.
        let l = ScanLayout::new(vec![
            el("a", 0, "le:u8/8>>0"),
            el("b", 1, "be:s24/32>>8"),
            el("c", 2, "le:u8/8>>0"),
        ])
        .expect("layout");
        assert_eq!(
            l.elements
                .iter()
                .map(|e| e.offset_bytes)
                .collect::<Vec<_>>(),
            vec![0, 4, 8]
        );
        assert_eq!(l.scan_bytes, 12);
        // A repeated element occupies all its repeats.
        let l = ScanLayout::new(vec![
            el("quat", 0, "le:s16/16X4>>0"),
            el("temp", 1, "le:s16/16>>0"),
        ])
        .expect("layout");
        assert_eq!(l.elements[1].offset_bytes, 8);
        assert_eq!(l.scan_bytes, 16);
        assert!(ScanLayout::new(vec![el("a", 1, "le:u8/8>>0"), el("b", 1, "le:u8/8>>0")]).is_err());
        assert!(ScanLayout::new(Vec::new()).is_err());
    }

    #[test]
    fn physical_values_apply_offset_then_scale() {
        let e = ScanElement {
            name: "voltage0".into(),
            index: 0,
            ty: ty("le:u16/16>>0"),
            offset_bytes: 0,
            scale: 0.078125,
            offset: -32768.0,
        };
        let mut b = [0u8; 2];
        e.ty.write(&mut b, 0, e.raw_for(100.0));
        let (v, sat) = e.physical(&b).expect("fits");
        assert!((v - 100.0).abs() <= 0.078125 / 2.0, "{v}");
        assert!(!sat);
    }
}
