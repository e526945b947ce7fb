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

fn parse_timestamp(s: &str) -> Option<i64> {
    let inner = s.strip_prefix('(')?.strip_suffix(')')?;
    let (sec, frac) = inner.split_once('.').unwrap_or((inner, "0"));
    if sec.is_empty() || frac.is_empty() || frac.len() > 9 {
        return None;
    }
    if !sec.bytes().all(|b| b.is_ascii_digit()) || !frac.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let secs: i64 = sec.parse().ok()?;
    let mut nanos: i64 = frac.parse().ok()?;
    for _ in frac.len()..9 {
        nanos *= 10;
    }
    secs.checked_mul(1_000_000_000)?.checked_add(nanos)
}

fn nibble(c: u8) -> Option<u8> {
    match c {
        b'0'..=b'9' => Some(c - b'0'),
        b'a'..=b'f' => Some(c - b'a' + 10),
        b'A'..=b'F' => Some(c - b'A' + 10),
        _ => None,
    }
}

/// Hex pairs into bytes; `Err(n)` for a payload of `n` bytes, too long to hold.
fn parse_hex(s: &str) -> Option<Result<LinePayload, usize>> {
    let b = s.as_bytes();
    if !b.len().is_multiple_of(2) {
        return None;
    }
    let n = b.len() / 2;
    let mut p = LinePayload {
        bytes: [0; MAX_PAYLOAD],
        len: 0,
    };
    if n > MAX_PAYLOAD {
        return b.iter().all(|&c| nibble(c).is_some()).then_some(Err(n));
    }
    for (i, pair) in b.chunks_exact(2).enumerate() {
        p.bytes[i] = nibble(pair[0])? << 4 | nibble(pair[1])?;
    }
    p.len = n as u8;
    Some(Ok(p))
}

/// Parses one `candump -L` line: `(1700000000.123456) can0 123#11223344`,
/// extended `1ABCDEF0#...`, CAN FD `123##1...` (flags nibble, then data).
pub fn parse_candump_line(line: &str) -> Result<LogLine<'_>, LineError> {
    let mut parts = line.split_ascii_whitespace();
    let t_ns = parts
        .next()
        .and_then(parse_timestamp)
        .ok_or(LineError::Timestamp)?;
    let iface = parts.next().ok_or(LineError::Interface)?;
    let frame = parts.next().ok_or(LineError::Frame)?;
    let (id_text, rest) = frame.split_once('#').ok_or(LineError::Frame)?;
    let raw =
        u32::from_str_radix(id_text, 16).map_err(|_| LineError::Identifier(id_text.into()))?;
    let id = match id_text.len() {
        3 => CanId::standard(raw as u16),
        8 if raw & 0x2000_0000 != 0 => return Err(LineError::NotData),
        8 => CanId::extended(raw),
        _ => None,
    }
    .ok_or_else(|| LineError::Identifier(id_text.into()))?;
    let (fd, brs, hex) = if let Some(fd_rest) = rest.strip_prefix('#') {
        let mut chars = fd_rest.chars();
        let flags = chars
            .next()
            .and_then(|c| c.to_digit(16))
            .ok_or_else(|| LineError::Payload(fd_rest.into()))?;
        (true, flags & 1 != 0, chars.as_str())
    } else {
        if rest.starts_with('R') {
            return Err(LineError::NotData);
        }
        (false, false, rest)
    };
    let payload = parse_hex(hex)
        .ok_or_else(|| LineError::Payload(hex.into()))?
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
