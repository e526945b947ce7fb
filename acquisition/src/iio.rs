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

mod sysfs;

use std::fmt;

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

/// Why the enabled scan elements cannot be laid out.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ScanLayoutError {
    #[error("scan elements {first} and {second} share index {index}")]
    SharedIndex {
        first: String,
        second: String,
        index: u32,
    },
    #[error("no scan element is enabled")]
    NoElement,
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
    pub fn new(mut elements: Vec<ScanElement>) -> Result<ScanLayout, ScanLayoutError> {
        elements.sort_by_key(|e| e.index);
        if let Some(w) = elements.windows(2).find(|w| w[0].index == w[1].index) {
            return Err(ScanLayoutError::SharedIndex {
                first: w[0].name.clone(),
                second: w[1].name.clone(),
                index: w[0].index,
            });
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
            return Err(ScanLayoutError::NoElement);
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

pub use sysfs::{ElementInfo, IioDeviceDir, IioError};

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
