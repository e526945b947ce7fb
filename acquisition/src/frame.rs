//! CAN frames as acquisition sees them, and the `candump -L` log format.
//!
//! The log parser is our own rather than `socketcan::dump`: a trackside log
//! must survive garbage lines (a torn write at power loss, a hand edit), and we
//! need each bad line counted with its line number while reading carries on;
//! we also accept the timestamps of other tools (fewer than six fractional
//! digits). The writer emits exactly what `candump -L` writes.

use std::fmt::Write as _;

use crate::codec::CanId;

/// Largest payload (CAN FD).
pub const MAX_PAYLOAD: usize = 64;

/// One received (or simulated) CAN frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameRecord {
    /// Receive time, ns since the UNIX epoch (kernel timestamp or log time).
    pub t_ns: i64,
    /// Index of the bus in the site configuration.
    pub bus: usize,
    pub id: CanId,
    pub fd: bool,
    /// CAN FD bit-rate switch flag.
    pub brs: bool,
    pub len: u8,
    pub data: [u8; MAX_PAYLOAD],
}

impl FrameRecord {
    /// A record to be filled (ID 0, no payload).
    pub const EMPTY: FrameRecord = FrameRecord {
        t_ns: 0,
        bus: 0,
        id: CanId {
            raw: 0,
            extended: false,
        },
        fd: false,
        brs: false,
        len: 0,
        data: [0; MAX_PAYLOAD],
    };

    pub fn new(t_ns: i64, bus: usize, id: CanId, payload: &[u8]) -> Option<FrameRecord> {
        if payload.len() > MAX_PAYLOAD {
            return None;
        }
        let mut data = [0u8; MAX_PAYLOAD];
        data[..payload.len()].copy_from_slice(payload);
        Some(FrameRecord {
            t_ns,
            bus,
            id,
            fd: payload.len() > 8,
            brs: payload.len() > 8,
            len: payload.len() as u8,
            data,
        })
    }

    pub fn payload(&self) -> &[u8] {
        &self.data[..self.len as usize]
    }

    /// The `candump -L` line for this frame on interface `iface`.
    pub fn to_candump_line(&self, iface: &str) -> String {
        let mut s = String::with_capacity(48 + 2 * self.len as usize);
        let secs = self.t_ns.div_euclid(1_000_000_000);
        let micros = self.t_ns.rem_euclid(1_000_000_000) / 1000;
        let _ = write!(s, "({secs}.{micros:06}) {iface} {}#", self.id);
        if self.fd {
            let flags = if self.brs { 1 } else { 0 };
            let _ = write!(s, "#{flags:X}");
        }
        for b in self.payload() {
            let _ = write!(s, "{b:02X}");
        }
        s
    }
}

/// A line of a log that is not a frame.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum LineError {
    #[error("no `(seconds.fraction)` timestamp")]
    Timestamp,
    #[error("no interface name")]
    Interface,
    #[error("no `ID#DATA` frame")]
    Frame,
    #[error("bad CAN identifier {0:?} (3 hex digits standard, 8 extended)")]
    Identifier(String),
    #[error("bad payload hex {0:?}")]
    Payload(String),
    #[error("payload of {0} bytes is longer than the frame type allows")]
    TooLong(usize),
    #[error("remote and error frames carry no samples")]
    NotData,
}

/// A parsed log line: interface name and frame fields (bus not yet resolved).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogLine<'a> {
    pub t_ns: i64,
    pub iface: &'a str,
    pub id: CanId,
    pub fd: bool,
    pub brs: bool,
    pub payload: LinePayload,
}

/// A log line's data bytes, held inline (no allocation per line: a log is
/// millions of lines).
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct LinePayload {
    bytes: [u8; MAX_PAYLOAD],
    len: u8,
}

impl std::ops::Deref for LinePayload {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        &self.bytes[..self.len as usize]
    }
}

impl std::fmt::Debug for LinePayload {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list().entries(self.iter()).finish()
    }
}

/// The value of an ASCII hex digit, or `INVALID`.
const INVALID: u8 = 0xFF;
const HEX: [u8; 256] = {
    let mut t = [INVALID; 256];
    let mut i = 0;
    while i < 10 {
        t[b'0' as usize + i] = i as u8;
        i += 1;
    }
    let mut i = 0;
    while i < 6 {
        t[b'a' as usize + i] = 10 + i as u8;
        t[b'A' as usize + i] = 10 + i as u8;
        i += 1;
    }
    t
};

fn lossy(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// The run of decimal digits in `s` from `at` on, at most `max` (≤ 18) of
/// them: its value and length.
#[inline]
fn decimal_run(s: &[u8], at: usize, max: usize) -> (i64, usize) {
    let mut v = 0i64;
    let mut n = 0;
    while n < max {
        match s.get(at + n) {
            Some(&c) if c.is_ascii_digit() => v = v * 10 + i64::from(c - b'0'),
            _ => break,
        }
        n += 1;
    }
    (v, n)
}

/// The run of hex digits in `s` from `at` on, at most 8 of them: its value
/// and length.
#[inline]
fn hex_run(s: &[u8], at: usize) -> (u32, usize) {
    let mut v = 0u32;
    let mut n = 0;
    while n < 8 {
        let d = s.get(at + n).map_or(INVALID, |&c| HEX[c as usize]);
        if d == INVALID {
            break;
        }
        v = v << 4 | u32::from(d);
        n += 1;
    }
    (v, n)
}

const POW10: [i64; 10] = [
    1,
    10,
    100,
    1_000,
    10_000,
    100_000,
    1_000_000,
    10_000_000,
    100_000_000,
    1_000_000_000,
];

/// Seconds with `digits` fractional digits `frac`, in ns.
fn timestamp_ns(secs: i64, frac: i64, digits: usize) -> Option<i64> {
    secs.checked_mul(1_000_000_000)?
        .checked_add(frac * POW10[9 - digits])
}

/// `(seconds.fraction)` with up to nine fractional digits, or `(seconds)`.
fn parse_timestamp(s: &[u8]) -> Option<i64> {
    let inner = s.strip_prefix(b"(")?.strip_suffix(b")")?;
    let (sec, frac) = match inner.iter().position(|&b| b == b'.') {
        Some(dot) => (&inner[..dot], &inner[dot + 1..]),
        None => (inner, &b"0"[..]),
    };
    // More than 18 digits of seconds overflow the nanoseconds anyway.
    let (secs, n_sec) = decimal_run(sec, 0, 18);
    let (nanos, n_frac) = decimal_run(frac, 0, 9);
    if n_sec == 0 || n_sec != sec.len() || n_frac == 0 || n_frac != frac.len() {
        return None;
    }
    timestamp_ns(secs, nanos, n_frac)
}

/// Hex pairs into bytes; `Err(n)` for a payload of `n` bytes, too long to hold.
fn parse_hex(b: &[u8]) -> Option<Result<LinePayload, usize>> {
    if !b.len().is_multiple_of(2) {
        return None;
    }
    let n = b.len() / 2;
    if n > MAX_PAYLOAD {
        return b
            .iter()
            .all(|&c| HEX[c as usize] != INVALID)
            .then_some(Err(n));
    }
    let mut p = LinePayload {
        bytes: [0; MAX_PAYLOAD],
        len: n as u8,
    };
    for (out, pair) in p.bytes.iter_mut().zip(b.chunks_exact(2)) {
        let (hi, lo) = (HEX[pair[0] as usize], HEX[pair[1] as usize]);
        if (hi | lo) & 0xF0 != 0 {
            return None;
        }
        *out = hi << 4 | lo;
    }
    Some(Ok(p))
}

/// The next token of ASCII-whitespace-separated `s` from `*at` on.
fn token<'a>(s: &'a [u8], at: &mut usize) -> Option<&'a [u8]> {
    let mut i = *at;
    while i < s.len() && s[i].is_ascii_whitespace() {
        i += 1;
    }
    let start = i;
    while i < s.len() && !s[i].is_ascii_whitespace() {
        i += 1;
    }
    *at = i;
    (i > start).then(|| &s[start..i])
}

/// Parses one `candump -L` line: `(1700000000.123456) can0 123#11223344`,
/// extended `1ABCDEF0#...`, CAN FD `123##1...` (flags nibble, then data).
pub fn parse_candump_line(line: &str) -> Result<LogLine<'_>, LineError> {
    parse_candump_bytes(line.as_bytes())
}

/// [`parse_candump_line`] on the raw bytes of a line (a log is read without
/// UTF-8 validation of every line; only the interface name must be text).
/// Whitespace around the line and between its fields is ASCII whitespace;
/// anything after the frame field is ignored, as `candump -L` writes none.
pub fn parse_candump_bytes(line: &[u8]) -> Result<LogLine<'_>, LineError> {
    let mut at = 0;
    let t_ns = token(line, &mut at)
        .and_then(parse_timestamp)
        .ok_or(LineError::Timestamp)?;
    let iface = token(line, &mut at)
        .and_then(|t| std::str::from_utf8(t).ok())
        .ok_or(LineError::Interface)?;
    let frame = token(line, &mut at).ok_or(LineError::Frame)?;
    let hash = frame
        .iter()
        .position(|&b| b == b'#')
        .ok_or(LineError::Frame)?;
    let (id_text, rest) = (&frame[..hash], &frame[hash + 1..]);
    let bad_id = || LineError::Identifier(lossy(id_text));
    let (raw, n) = hex_run(id_text, 0);
    if n != id_text.len() || (n != 3 && n != 8) {
        return Err(bad_id());
    }
    let id = match id_text.len() {
        3 => CanId::standard(raw as u16),
        _ if raw & 0x2000_0000 != 0 => return Err(LineError::NotData),
        _ => CanId::extended(raw),
    }
    .ok_or_else(bad_id)?;
    let (fd, brs, hex) = if let Some(fd_rest) = rest.strip_prefix(b"#") {
        let flags = fd_rest
            .first()
            .map(|&c| HEX[c as usize])
            .filter(|&d| d != INVALID)
            .ok_or_else(|| LineError::Payload(lossy(fd_rest)))?;
        (true, flags & 1 != 0, &fd_rest[1..])
    } else {
        if rest.starts_with(b"R") {
            return Err(LineError::NotData);
        }
        (false, false, rest)
    };
    let payload = parse_hex(hex)
        .ok_or_else(|| LineError::Payload(lossy(hex)))?
        .map_err(LineError::TooLong)?;
    let max = if fd { 64 } else { 8 };
    if payload.len() > max {
        return Err(LineError::TooLong(payload.len()));
    }
    Ok(LogLine {
        t_ns,
        iface,
        id,
        fd,
        brs,
        payload,
    })
}

/// Interface and bus names of a site's buses and their indices. A site has
/// a handful: a scan of names packed into words beats hashing each line's.
#[derive(Debug, Clone)]
pub(crate) struct BusNames {
    /// (name, bus), and each name packed little-endian into a word with
    /// its length (names up to 8 bytes; longer ones compare as bytes).
    names: Vec<(String, usize)>,
    packed: Vec<(Option<u64>, usize)>,
}

impl BusNames {
    pub(crate) fn new(names: Vec<(String, usize)>) -> BusNames {
        let packed = names
            .iter()
            .map(|(n, _)| (pack(n.as_bytes()), n.len()))
            .collect();
        BusNames { names, packed }
    }

    /// The bus named `name`.
    #[inline]
    pub(crate) fn find(&self, name: &[u8]) -> Option<usize> {
        match pack(name) {
            Some(w) => self
                .packed
                .iter()
                .position(|&(p, len)| p == Some(w) && len == name.len())
                .map(|k| self.names[k].1),
            None => self
                .names
                .iter()
                .find_map(|(n, b)| (n.as_bytes() == name).then_some(*b)),
        }
    }
}

/// Up to 8 bytes as one little-endian word.
#[inline]
fn pack(s: &[u8]) -> Option<u64> {
    if s.len() > 8 {
        return None;
    }
    let mut w = 0u64;
    for (k, &b) in s.iter().enumerate() {
        w |= u64::from(b) << (8 * k);
    }
    Some(w)
}

/// The line `candump -L` writes, `(seconds.fraction) iface ID#DATA` and its
/// newline, read in one pass where it lies in the read buffer `buf`, the
/// frame written straight into `f`, a record the caller keeps (a log replay
/// parses millions of lines: the record is not moved about for each).
/// Returns the bytes the line took (its newline included), or `None` for any
/// other line (other spacing, a comment, an unknown interface, a line not
/// whole in `buf`, an error), and then `f` holds nothing of use: the general
/// parser [`parse_candump_bytes`] reads the line and says what it is. Where
/// this accepts a line, `f` is what the general parser gives, whatever it
/// held before.
pub(crate) fn parse_canonical_line_into(
    buf: &[u8],
    buses: &BusNames,
    f: &mut FrameRecord,
) -> Option<usize> {
    let at = |i: usize| buf.get(i).copied().unwrap_or(0);
    if at(0) != b'(' {
        return None;
    }
    let (secs, n_sec) = decimal_run(buf, 1, 18);
    let mut i = 1 + n_sec;
    if n_sec == 0 || at(i) != b'.' {
        return None;
    }
    i += 1;
    let (frac, digits) = decimal_run(buf, i, 9);
    i += digits;
    if digits == 0 || at(i) != b')' || at(i + 1) != b' ' {
        return None;
    }
    let t_ns = timestamp_ns(secs, frac, digits)?;
    i += 2;
    let iface_start = i;
    while at(i) > b' ' {
        i += 1;
    }
    let iface = &buf[iface_start..i];
    if at(i) != b' ' {
        return None;
    }
    let bus = buses.find(iface)?;
    i += 1;
    let (raw, n_id) = hex_run(buf, i);
    i += n_id;
    let id = match n_id {
        3 => CanId::standard(raw as u16)?,
        8 if raw & 0x2000_0000 == 0 => CanId::extended(raw)?,
        _ => return None,
    };
    if at(i) != b'#' {
        return None;
    }
    i += 1;
    let (fd, brs) = if at(i) == b'#' {
        let flags = HEX[at(i + 1) as usize];
        if flags == INVALID {
            return None;
        }
        i += 2;
        (true, flags & 1 != 0)
    } else {
        (false, false)
    };
    let max = if fd { MAX_PAYLOAD } else { 8 };
    f.t_ns = t_ns;
    f.bus = bus;
    f.id = id;
    f.fd = fd;
    f.brs = brs;
    let mut len = 0;
    loop {
        let hi = HEX[at(i) as usize];
        if hi == INVALID {
            break;
        }
        let lo = HEX[at(i + 1) as usize];
        if lo == INVALID || len == max {
            return None;
        }
        f.data[len] = hi << 4 | lo;
        len += 1;
        i += 2;
    }
    // Bytes beyond the payload read as zero, as in a record made new.
    f.data[len..].fill(0);
    f.len = len as u8;
    match (at(i), at(i + 1)) {
        (b'\n', _) => Some(i + 1),
        (b'\r', b'\n') => Some(i + 2),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_classic_line() {
        let l = parse_candump_line("(1700000000.123456) can0 101#0011223344556677").expect("valid");
        assert_eq!(l.t_ns, 1_700_000_000_123_456_000);
        assert_eq!(l.iface, "can0");
        assert_eq!(l.id, CanId::standard(0x101).expect("std"));
        assert_eq!(*l.payload, [0, 0x11, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77]);
        assert!(!l.fd);
    }

    #[test]
    fn parses_extended_and_fd_lines() {
        let l = parse_candump_line("(1.5) vcan1 1ABCDEF0#01").expect("valid");
        assert_eq!(l.id, CanId::extended(0x1ABC_DEF0).expect("ext"));
        assert_eq!(l.t_ns, 1_500_000_000);
        let l =
            parse_candump_line("(2.000001) can0 123##1000102030405060708090A0B").expect("valid");
        assert!(l.fd && l.brs);
        assert_eq!(l.payload.len(), 12);
    }

    #[test]
    fn rejects_garbage_with_a_reason() {
        assert_eq!(parse_candump_line("hello"), Err(LineError::Timestamp));
        assert_eq!(parse_candump_line("(1.0) can0"), Err(LineError::Frame));
        assert!(matches!(
            parse_candump_line("(1.0) can0 12#00"),
            Err(LineError::Identifier(_))
        ));
        assert!(matches!(
            parse_candump_line("(1.0) can0 123#0"),
            Err(LineError::Payload(_))
        ));
        assert_eq!(
            parse_candump_line("(1.0) can0 123#000000000000000000"),
            Err(LineError::TooLong(9))
        );
        assert_eq!(
            parse_candump_line("(1.0) can0 123#R"),
            Err(LineError::NotData)
        );
    }

    #[test]
    fn reads_bytes_with_any_ascii_spacing_and_refuses_what_is_not_hex() {
        let l = parse_candump_bytes(b" \t(5.25)\tcan1   123#A0b1 trailing\r").expect("valid");
        assert_eq!(l.t_ns, 5_250_000_000);
        assert_eq!(l.iface, "can1");
        assert_eq!(*l.payload, [0xA0, 0xB1]);
        assert_eq!(
            parse_candump_bytes(b"(7) can0 123#").map(|l| l.t_ns),
            Ok(7_000_000_000)
        );
        assert_eq!(
            parse_candump_bytes(b"(99999999999999999999.0) can0 123#00"),
            Err(LineError::Timestamp)
        );
        assert_eq!(
            parse_candump_bytes(b"(1.0000000001) can0 123#00"),
            Err(LineError::Timestamp)
        );
        assert_eq!(
            parse_candump_bytes(b"(1.2.3) can0 123#00"),
            Err(LineError::Timestamp)
        );
        assert_eq!(
            parse_candump_bytes(b"(1.5) \xFF 123#00"),
            Err(LineError::Interface)
        );
        assert!(matches!(
            parse_candump_bytes(b"(1.5) can0 +12#00"),
            Err(LineError::Identifier(_))
        ));
        assert!(matches!(
            parse_candump_bytes(b"(1.5) can0 12G#00"),
            Err(LineError::Identifier(_))
        ));
        assert!(matches!(
            parse_candump_bytes(b"(1.5) can0 123#0G"),
            Err(LineError::Payload(_))
        ));
        assert!(matches!(
            parse_candump_bytes(b"(1.5) can0 123##X00"),
            Err(LineError::Payload(_))
        ));
        assert_eq!(
            parse_candump_bytes(b"(1.5) can0 800#00").map(|_| ()),
            Err(LineError::Identifier("800".into()))
        );
        assert_eq!(
            parse_candump_bytes(b"(1.5) can0 3FFFFFFF#00").map(|_| ()),
            Err(LineError::NotData)
        );
        let long = format!("(1.5) can0 123##0{}", "00".repeat(65));
        assert_eq!(
            parse_candump_bytes(long.as_bytes()),
            Err(LineError::TooLong(65))
        );
        // Every byte value through the writer and back.
        let id = CanId::extended(0x1234_5678).expect("ext");
        let data: Vec<u8> = (0..=255u8).collect();
        for chunk in data.chunks(64) {
            let f = FrameRecord::new(42_000_001_000, 0, id, chunk).expect("fits");
            let line = f.to_candump_line("vcan0");
            let back = parse_candump_line(&line).expect("valid");
            assert_eq!(*back.payload, *chunk);
            assert_eq!((back.id, back.t_ns, back.fd), (id, f.t_ns, true));
        }
    }

    #[test]
    fn writes_what_it_reads() {
        let id = CanId::standard(0x101).expect("std");
        let f = FrameRecord::new(1_700_000_000_000_500_000, 0, id, &[1, 2, 3]).expect("fits");
        let line = f.to_candump_line("can0");
        assert_eq!(line, "(1700000000.000500) can0 101#010203");
        let back = parse_candump_line(&line).expect("valid");
        assert_eq!(back.t_ns, f.t_ns);
        assert_eq!(*back.payload, [1, 2, 3]);
    }
}
