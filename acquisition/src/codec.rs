//! The CAN wire format, built at run time from the DBC file and the site
//! configuration: which frame carries which channels, where each signal sits,
//! its scaling, and what the buses must carry.
//!
//! The DBC is the single source of truth; this module only interprets it. The
//! simulator encodes with the same [`WireFormat`] that acquisition decodes with.

use std::collections::HashMap;

use can_dbc::{ByteOrder, Dbc, Message, MessageId, MultiplexIndicator, Signal, ValueType};
use wayside_types::ChannelIndex;
use wayside_types::config::{Calibration, ChannelKind, SiteConfig};
use wayside_types::payload::MAX_BLOCK_CHANNELS;

use crate::iio::IioGroup;

/// Name of the sequence-counter signal every sampled message carries.
pub const SEQ_SIGNAL: &str = "Seq";

/// Signals a beacon consist message must carry.
pub const CONSIST_SIGNALS: [&str; 2] = ["AxleCount", "VehicleCount"];

/// Signals the beacon message must carry.
pub const BEACON_SIGNALS: [&str; 4] = ["Operator", "TrainNumber", "TrainSuffix", "OperationNumber"];

/// Beacon frames per second assumed for the bus-load budget (readers repeat the
/// telegram while the train approaches).
pub const BEACON_BUDGET_HZ: f64 = 20.0;

/// A CAN identifier as it appears on the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct CanId {
    pub raw: u32,
    pub extended: bool,
}

impl CanId {
    pub fn standard(raw: u16) -> Option<CanId> {
        (raw <= 0x7FF).then_some(CanId {
            raw: raw as u32,
            extended: false,
        })
    }
    pub fn extended(raw: u32) -> Option<CanId> {
        (raw <= 0x1FFF_FFFF).then_some(CanId {
            raw,
            extended: true,
        })
    }
    fn from_dbc(id: MessageId) -> CanId {
        match id {
            MessageId::Standard(r) => CanId {
                raw: r as u32,
                extended: false,
            },
            MessageId::Extended(r) => CanId {
                raw: r,
                extended: true,
            },
        }
    }
}

impl std::fmt::Display for CanId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.extended {
            write!(f, "{:08X}", self.raw)
        } else {
            write!(f, "{:03X}", self.raw)
        }
    }
}

/// Where one signal sits in a frame and how it scales.
#[derive(Debug, Clone, PartialEq)]
pub struct SignalSpec {
    pub name: String,
    pub start_bit: u32,
    pub size: u32,
    pub little_endian: bool,
    pub signed: bool,
    pub factor: f64,
    pub offset: f64,
    pub unit: String,
}

/// A decoded signal value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decoded {
    pub physical: f64,
    pub raw: i64,
    /// The raw value sits at the end of its representable range.
    pub saturated: bool,
}

impl SignalSpec {
    fn from_dbc(s: &Signal) -> SignalSpec {
        SignalSpec {
            name: s.name.clone(),
            start_bit: s.start_bit as u32,
            size: s.size as u32,
            little_endian: s.byte_order == ByteOrder::LittleEndian,
            signed: s.value_type == ValueType::Signed,
            factor: s.factor,
            offset: s.offset,
            unit: s.unit.clone(),
        }
    }

    /// The bit positions (payload bit index, LSB of byte 0 = 0) from the
    /// signal's most significant bit to its least significant bit.
    fn bit_positions(&self) -> Vec<u32> {
        let mut out = Vec::with_capacity(self.size as usize);
        if self.little_endian {
            for i in (0..self.size).rev() {
                out.push(self.start_bit + i);
            }
        } else {
            // Motorola: start bit is the MSB; bits run down within a byte and
            // continue at bit 7 of the next byte.
            let mut pos = self.start_bit;
            for _ in 0..self.size {
                out.push(pos);
                if pos.is_multiple_of(8) {
                    pos += 15;
                } else {
                    pos -= 1;
                }
            }
        }
        out
    }

    /// Highest payload byte this signal touches, plus one.
    pub fn bytes_needed(&self) -> usize {
        self.bit_positions()
            .iter()
            .map(|&b| b as usize / 8 + 1)
            .max()
            .unwrap_or(0)
    }

    fn raw_range(&self) -> (i64, i64) {
        if self.signed {
            let half = 1i64 << (self.size - 1);
            (-half, half - 1)
        } else {
            (0, ((1u128 << self.size) - 1) as i64)
        }
    }

    /// Reads the signal from a payload, or `None` if the payload is too short.
    pub fn decode(&self, data: &[u8]) -> Option<Decoded> {
        let unsigned: u64 = if self.little_endian && data.len() <= 8 && self.size < 64 {
            // A classic frame: one 64-bit word.
            let end = self.start_bit + self.size;
            if end as usize > data.len() * 8 {
                return None;
            }
            let mut buf = [0u8; 8];
            buf[..data.len()].copy_from_slice(data);
            (u64::from_le_bytes(buf) >> self.start_bit) & ((1u64 << self.size) - 1)
        } else if self.little_endian && data.len() <= 16 {
            let end = self.start_bit + self.size;
            if end as usize > data.len() * 8 {
                return None;
            }
            let mut buf = [0u8; 16];
            buf[..data.len()].copy_from_slice(data);
            let word = u128::from_le_bytes(buf);
            let mask = if self.size == 64 {
                u64::MAX as u128
            } else {
                (1u128 << self.size) - 1
            };
            ((word >> self.start_bit) & mask) as u64
        } else {
            let mut v = 0u64;
            for pos in self.bit_positions() {
                let byte = *data.get(pos as usize / 8)?;
                v = (v << 1) | ((byte >> (pos % 8)) & 1) as u64;
            }
            v
        };
        let raw = if self.signed && self.size < 64 {
            // Sign extension by shifts: no overflow at any width (the
            // subtraction it replaced overflowed for 63-bit signals).
            let unused = 64 - self.size;
            ((unsigned << unused) as i64) >> unused
        } else {
            unsigned as i64
        };
        let (lo, hi) = self.raw_range();
        Some(Decoded {
            physical: raw as f64 * self.factor + self.offset,
            raw,
            saturated: raw == lo || raw == hi,
        })
    }

    /// The raw value for a physical value, rounded and clamped to the signal's
    /// range (so an over-range input saturates as a real converter would).
    pub fn raw_for(&self, physical: f64) -> i64 {
        let (lo, hi) = self.raw_range();
        if !physical.is_finite() {
            return if physical > 0.0 { hi } else { lo };
        }
        let r = ((physical - self.offset) / self.factor).round();
        (r.max(lo as f64).min(hi as f64)) as i64
    }

    /// Writes a raw value into a payload (which must be long enough).
    pub fn insert_raw(&self, data: &mut [u8], raw: i64) {
        let bits = raw as u64;
        if self.little_endian
            && data.len() <= 16
            && (self.start_bit + self.size) as usize <= data.len() * 8
        {
            let mut buf = [0u8; 16];
            buf[..data.len()].copy_from_slice(data);
            let mut word = u128::from_le_bytes(buf);
            let mask = if self.size == 64 {
                u64::MAX as u128
            } else {
                (1u128 << self.size) - 1
            };
            word &= !(mask << self.start_bit);
            word |= ((bits as u128) & mask) << self.start_bit;
            let n = data.len();
            data.copy_from_slice(&word.to_le_bytes()[..n]);
            return;
        }
        let positions = self.bit_positions();
        let n = positions.len();
        for (i, pos) in positions.into_iter().enumerate() {
            let bit = (bits >> (n - 1 - i)) & 1;
            let byte = &mut data[pos as usize / 8];
            let mask = 1u8 << (pos % 8);
            if bit == 1 {
                *byte |= mask;
            } else {
                *byte &= !mask;
            }
        }
    }

    /// Encodes a physical value into a payload.
    pub fn encode(&self, data: &mut [u8], physical: f64) {
        self.insert_raw(data, self.raw_for(physical));
    }
}

/// One calibrated column of a frame group.
#[derive(Debug, Clone, PartialEq)]
pub struct Column {
    pub channel: ChannelIndex,
    pub kind: ChannelKind,
    pub signal: SignalSpec,
    pub calibration: Calibration,
}

/// A sampled DBC message: one frame is one sample instant of its columns.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameGroup {
    pub index: u16,
    pub bus: usize,
    pub message: String,
    pub id: CanId,
    /// Payload length from the DBC.
    pub len: usize,
    pub seq: SignalSpec,
    pub columns: Vec<Column>,
    pub sample_rate_hz: f64,
}

impl FrameGroup {
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.sample_rate_hz).round() as u64
    }
    /// Modulus of the sequence counter.
    pub fn seq_modulus(&self) -> u64 {
        1u64 << self.seq.size
    }
}

/// The beacon message.
#[derive(Debug, Clone, PartialEq)]
pub struct BeaconSpec {
    pub bus: usize,
    pub id: CanId,
    pub len: usize,
    pub seq: SignalSpec,
    pub operator: SignalSpec,
    pub train_number: SignalSpec,
    pub suffix: SignalSpec,
    pub operation_number: SignalSpec,
}

/// The beacon's consist telegram (optional).
#[derive(Debug, Clone, PartialEq)]
pub struct ConsistSpec {
    pub bus: usize,
    pub id: CanId,
    pub len: usize,
    pub axle_count: SignalSpec,
    pub vehicle_count: SignalSpec,
}

/// Estimated load of one bus.
#[derive(Debug, Clone, PartialEq)]
pub struct BusLoad {
    pub bus: usize,
    pub name: String,
    pub frames_per_s: f64,
    /// Worst-case (maximum bit stuffing) fraction of the bus time used.
    pub load_fraction: f64,
    pub max_load_fraction: f64,
}

/// What the decoder knows about the wire.
#[derive(Debug, Clone)]
pub struct WireFormat {
    pub groups: Vec<FrameGroup>,
    /// Groups read from IIO devices, numbered after the CAN groups.
    pub iio_groups: Vec<IioGroup>,
    pub beacon: Option<BeaconSpec>,
    pub consist: Option<ConsistSpec>,
    /// (bus, identifier) → target, sorted: a binary search over a site's
    /// few dozen identifiers costs less than hashing every frame's key.
    by_id: Vec<((usize, CanId), Target)>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    Group(u16),
    Beacon,
    Consist,
}

/// A problem relating the site configuration to the DBC.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WireProblem {
    /// Site-configuration key (or `dbc` for problems of the DBC itself).
    pub key: String,
    pub problem: String,
}

impl std::fmt::Display for WireProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "key `{}`: {}", self.key, self.problem)
    }
}

/// Why a wire format could not be built.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum WireError {
    #[error("the DBC file does not parse: {0}")]
    Dbc(String),
    #[error("{} problem(s) between the site configuration and the DBC:\n  {}", .0.len(), .0.iter().map(|p| p.to_string()).collect::<Vec<_>>().join("\n  "))]
    Mismatch(Vec<WireProblem>),
}

impl WireError {
    pub fn problems(&self) -> Vec<WireProblem> {
        match self {
            WireError::Dbc(e) => vec![WireProblem {
                key: "can.dbc_file".into(),
                problem: e.clone(),
            }],
            WireError::Mismatch(p) => p.clone(),
        }
    }
}

fn find_message<'a>(dbc: &'a Dbc, name: &str) -> Option<&'a Message> {
    dbc.messages.iter().find(|m| m.name == name)
}

fn plain_signal<'a>(m: &'a Message, name: &str) -> Result<&'a Signal, String> {
    let s = m
        .signals
        .iter()
        .find(|s| s.name == name)
        .ok_or_else(|| format!("message {} has no signal {name:?}", m.name))?;
    if s.multiplexer_indicator != MultiplexIndicator::Plain {
        return Err(format!(
            "signal {}.{name} is multiplexed; sampled channels need plain signals",
            m.name
        ));
    }
    if s.size == 0 || s.size > 64 {
        return Err(format!(
            "signal {}.{name} has an unsupported size of {} bits",
            m.name, s.size
        ));
    }
    if s.factor == 0.0 || !s.factor.is_finite() {
        return Err(format!(
            "signal {}.{name} has a zero or invalid factor",
            m.name
        ));
    }
    Ok(s)
}

fn check_fits(m: &Message, spec: &SignalSpec, fd: bool) -> Result<(), String> {
    let need = spec.bytes_needed();
    if need > m.size as usize {
        return Err(format!(
            "signal {}.{} needs {need} bytes but the message is {} bytes",
            m.name, spec.name, m.size
        ));
    }
    let max = if fd { 64 } else { 8 };
    if m.size as usize > max {
        return Err(format!(
            "message {} is {} bytes, more than a {} frame carries",
            m.name,
            m.size,
            if fd { "CAN FD" } else { "classic CAN" }
        ));
    }
    Ok(())
}

impl WireFormat {
    /// Parses DBC text and binds it to the site's channels.
    pub fn build(dbc_text: &str, site: &SiteConfig) -> Result<WireFormat, WireError> {
        let dbc = Dbc::try_from(dbc_text).map_err(|e| WireError::Dbc(e.to_string()))?;
        let mut problems = Vec::new();
        let mut push = |key: String, problem: String| problems.push(WireProblem { key, problem });
        let mut groups: Vec<FrameGroup> = Vec::new();
        let mut beacon = None;
        let mut consist = None;

        // IIO channels are read from their device, not decoded from frames.
        for ch in site.channels.iter().filter(|c| c.iio.is_none()) {
            let i = ch.index.as_usize();
            let bus_fd = site.buses.get(ch.bus).is_some_and(|b| b.fd);
            let Some(msg) = find_message(&dbc, &ch.message) else {
                push(
                    format!("channel[{i}].message"),
                    format!("the DBC has no message named {:?}", ch.message),
                );
                continue;
            };
            if ch.kind == ChannelKind::Beacon
                && let Some(name) = &ch.consist_message
            {
                match find_message(&dbc, name) {
                    None => push(
                        format!("channel[{i}].consist_message"),
                        format!("the DBC has no message named {name:?}"),
                    ),
                    Some(cm) => {
                        let specs: Vec<Result<SignalSpec, String>> = CONSIST_SIGNALS
                            .iter()
                            .map(|n| plain_signal(cm, n).map(SignalSpec::from_dbc))
                            .collect();
                        match (&specs[0], &specs[1]) {
                            (Ok(a), Ok(v)) => {
                                consist = Some(ConsistSpec {
                                    bus: ch.bus,
                                    id: CanId::from_dbc(cm.id),
                                    len: cm.size as usize,
                                    axle_count: a.clone(),
                                    vehicle_count: v.clone(),
                                })
                            }
                            (Err(e), _) | (_, Err(e)) => {
                                push(format!("channel[{i}].consist_message"), e.clone())
                            }
                        }
                    }
                }
            }
            if ch.kind == ChannelKind::Beacon {
                let mut specs = Vec::new();
                for name in std::iter::once(SEQ_SIGNAL).chain(BEACON_SIGNALS) {
                    match plain_signal(msg, name).map(SignalSpec::from_dbc) {
                        Ok(s) => match check_fits(msg, &s, bus_fd) {
                            Ok(()) => specs.push(s),
                            Err(e) => push(format!("channel[{i}].message"), e),
                        },
                        Err(e) => push(format!("channel[{i}].message"), e),
                    }
                }
                if let Ok([seq, operator, train_number, suffix, operation_number]) =
                    <[SignalSpec; 5]>::try_from(specs)
                {
                    beacon = Some(BeaconSpec {
                        bus: ch.bus,
                        id: CanId::from_dbc(msg.id),
                        len: msg.size as usize,
                        seq,
                        operator,
                        train_number,
                        suffix,
                        operation_number,
                    });
                }
                continue;
            }
            let Some(signal_name) = ch.signal.as_deref() else {
                continue;
            };
            let signal = match plain_signal(msg, signal_name) {
                Ok(s) => SignalSpec::from_dbc(s),
                Err(e) => {
                    push(format!("channel[{i}].signal"), e);
                    continue;
                }
            };
            if let Err(e) = check_fits(msg, &signal, bus_fd) {
                push(format!("channel[{i}].signal"), e);
                continue;
            }
            let id = CanId::from_dbc(msg.id);
            let pos = groups
                .iter()
                .position(|g| g.bus == ch.bus && g.message == ch.message);
            let g = match pos {
                Some(p) => &mut groups[p],
                None => {
                    let seq = match plain_signal(msg, SEQ_SIGNAL) {
                        Ok(s) if s.value_type == ValueType::Unsigned && s.size <= 16 => {
                            SignalSpec::from_dbc(s)
                        }
                        Ok(_) => {
                            push(
                                format!("channel[{i}].message"),
                                format!(
                                    "{}.{SEQ_SIGNAL} must be an unsigned counter of at most 16 bits",
                                    msg.name
                                ),
                            );
                            continue;
                        }
                        Err(e) => {
                            push(
                                format!("channel[{i}].message"),
                                format!("{e} (every sampled message needs a {SEQ_SIGNAL} counter)"),
                            );
                            continue;
                        }
                    };
                    groups.push(FrameGroup {
                        index: groups.len() as u16,
                        bus: ch.bus,
                        message: ch.message.clone(),
                        id,
                        len: msg.size as usize,
                        seq,
                        columns: Vec::new(),
                        sample_rate_hz: ch.sample_rate_hz,
                    });
                    let last = groups.len() - 1;
                    &mut groups[last]
                }
            };
            if g.columns.iter().any(|c| c.signal.name == signal.name) {
                push(
                    format!("channel[{i}].signal"),
                    format!(
                        "signal {}.{} is already bound to another channel",
                        msg.name, signal.name
                    ),
                );
                continue;
            }
            if g.columns.len() >= MAX_BLOCK_CHANNELS {
                push(
                    format!("channel[{i}].message"),
                    format!(
                        "message {} carries more than {MAX_BLOCK_CHANNELS} channels",
                        msg.name
                    ),
                );
                continue;
            }
            g.columns.push(Column {
                channel: ch.index,
                kind: ch.kind,
                signal,
                calibration: ch.calibration,
            });
        }

        // One identifier per bus may mean only one thing.
        let mut by_id = HashMap::new();
        for g in &groups {
            if by_id
                .insert((g.bus, g.id), Target::Group(g.index))
                .is_some()
            {
                push(
                    format!("channel (message {})", g.message),
                    format!(
                        "CAN ID {} is bound twice on bus {}",
                        g.id, site.buses[g.bus].name
                    ),
                );
            }
        }
        if let Some(b) = &beacon
            && by_id.insert((b.bus, b.id), Target::Beacon).is_some()
        {
            push(
                "channel (beacon)".into(),
                format!("the beacon's CAN ID {} is also a sampled message", b.id),
            );
        }

        if let Some(c) = &consist
            && by_id.insert((c.bus, c.id), Target::Consist).is_some()
        {
            push(
                "channel (beacon consist)".into(),
                format!("the consist telegram's CAN ID {} is already used", c.id),
            );
        }
        let iio_groups = IioGroup::from_site(site, groups.len() as u16);
        let mut by_id: Vec<_> = by_id.into_iter().collect();
        by_id.sort_unstable_by_key(|(k, _)| *k);
        let wire = WireFormat {
            groups,
            iio_groups,
            beacon,
            consist,
            by_id,
        };
        for load in wire.bus_loads(site) {
            if load.load_fraction > load.max_load_fraction {
                push(
                    format!("bus[{}]", load.bus),
                    format!(
                        "bus {} would carry {:.0} frames/s, a worst-case load of {:.1} %, above its max_load_fraction of {:.1} %; lower sample rates, pack more samples per frame or use another bus",
                        load.name,
                        load.frames_per_s,
                        load.load_fraction * 100.0,
                        load.max_load_fraction * 100.0
                    ),
                );
            }
        }
        if problems.is_empty() {
            Ok(wire)
        } else {
            Err(WireError::Mismatch(problems))
        }
    }

    /// What a frame with this identifier on this bus is.
    pub fn target(&self, bus: usize, id: CanId) -> Option<Target> {
        self.by_id
            .binary_search_by_key(&(bus, id), |(k, _)| *k)
            .ok()
            .map(|i| self.by_id[i].1)
    }

    /// The group a channel belongs to, with its column.
    pub fn column_of(&self, channel: ChannelIndex) -> Option<(&FrameGroup, usize)> {
        self.groups.iter().find_map(|g| {
            g.columns
                .iter()
                .position(|c| c.channel == channel)
                .map(|col| (g, col))
        })
    }

    /// Worst-case load of every configured bus.
    pub fn bus_loads(&self, site: &SiteConfig) -> Vec<BusLoad> {
        site.buses
            .iter()
            .enumerate()
            .map(|(i, bus)| {
                let mut frames = 0.0;
                let mut busy_s = 0.0;
                let mut add = |rate: f64, len: usize, id: CanId| {
                    frames += rate;
                    busy_s += rate
                        * frame_time_s(
                            len,
                            id.extended,
                            bus.fd,
                            bus.bitrate_bps,
                            bus.data_bitrate_bps,
                        );
                };
                for g in self.groups.iter().filter(|g| g.bus == i) {
                    add(g.sample_rate_hz, g.len, g.id);
                }
                if let Some(b) = self.beacon.as_ref().filter(|b| b.bus == i) {
                    add(BEACON_BUDGET_HZ, b.len, b.id);
                }
                if let Some(c) = self.consist.as_ref().filter(|c| c.bus == i) {
                    add(BEACON_BUDGET_HZ, c.len, c.id);
                }
                BusLoad {
                    bus: i,
                    name: bus.name.clone(),
                    frames_per_s: frames,
                    load_fraction: busy_s,
                    max_load_fraction: bus.max_load_fraction,
                }
            })
            .collect()
    }
}

/// Worst-case time one frame occupies the bus, seconds.
///
/// Classic CAN: 47 bits of frame overhead plus the payload for an 11-bit ID
/// (67 for 29-bit), plus the most stuff bits the stuffed region can need
/// (one per four bits after the first). CAN FD: the arbitration phase at the
/// nominal rate and the data phase (payload, DLC, stuff count and CRC, with the
/// same 1-in-4 worst-case stuffing) at the data rate; an approximation within a
/// few bits of the exact figure.
pub fn frame_time_s(
    len: usize,
    extended: bool,
    fd: bool,
    bitrate: u32,
    data_bitrate: Option<u32>,
) -> f64 {
    let n = len as f64;
    if !fd {
        let (overhead, stuffed) = if extended { (67.0, 54.0) } else { (47.0, 34.0) };
        let stuff = ((stuffed + 8.0 * n - 1.0) / 4.0).floor();
        (overhead + 8.0 * n + stuff) / bitrate as f64
    } else {
        let arb_bits = if extended { 41.0 } else { 22.0 } * 1.25 + 13.0; // + ACK, EOF, IFS
        let crc = if len <= 16 { 17.0 } else { 21.0 };
        let data_bits = (8.0 * n + 4.0 + 4.0 + crc + 2.0) * 1.25;
        arb_bits / bitrate as f64 + data_bits / data_bitrate.unwrap_or(bitrate) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(start: u32, size: u32, le: bool, signed: bool) -> SignalSpec {
        SignalSpec {
            name: "s".into(),
            start_bit: start,
            size,
            little_endian: le,
            signed,
            factor: 1.0,
            offset: 0.0,
            unit: String::new(),
        }
    }

    #[test]
    fn intel_signed_round_trip() {
        let s = spec(8, 14, true, true);
        let mut d = [0u8; 8];
        for v in [-8192i64, -1, 0, 1, 4000, 8191] {
            s.insert_raw(&mut d, v);
            assert_eq!(s.decode(&d).map(|x| x.raw), Some(v));
        }
    }

    #[test]
    fn intel_layout_matches_hand_computation() {
        // 0x1234 at bit 8, 16 bits little-endian: byte1 = 0x34, byte2 = 0x12.
        let s = spec(8, 16, true, false);
        let mut d = [0u8; 3];
        s.insert_raw(&mut d, 0x1234);
        assert_eq!(d, [0x00, 0x34, 0x12]);
    }

    #[test]
    fn motorola_layout_matches_hand_computation() {
        // Motorola 16-bit signal with MSB at bit 7: byte0 = high byte, byte1 = low.
        let s = spec(7, 16, false, false);
        let mut d = [0u8; 2];
        s.insert_raw(&mut d, 0xABCD);
        assert_eq!(d, [0xAB, 0xCD]);
        assert_eq!(s.decode(&d).map(|x| x.raw), Some(0xABCD));
    }

    #[test]
    fn saturation_is_flagged_and_clamped() {
        let mut s = spec(0, 8, true, true);
        s.factor = 0.5;
        assert_eq!(s.raw_for(1000.0), 127);
        let mut d = [0u8; 1];
        s.encode(&mut d, 1000.0);
        let dec = s.decode(&d).expect("fits");
        assert!(dec.saturated);
        assert_eq!(dec.physical, 63.5);
    }

    #[test]
    fn a_classic_payload_decodes_as_the_same_bits_in_a_longer_one() {
        // The one-word path (payloads up to 8 bytes) against the two-word
        // one (the same bytes and one more), every little-endian layout.
        let mut x = 0x9E37_79B9_7F4A_7C15u64;
        for start in 0..64u32 {
            for size in 1..=(64 - start).min(63) {
                for signed in [false, true] {
                    x = x.rotate_left(17).wrapping_mul(0xBF58_476D_1CE4_E5B9) ^ 0x94D0_49BB;
                    let s = spec(start, size, true, signed);
                    let short = x.to_le_bytes();
                    let mut long = [0u8; 9];
                    long[..8].copy_from_slice(&short);
                    long[8] = 0xA5;
                    let (a, b) = (s.decode(&short), s.decode(&long));
                    assert_eq!(a, b, "start {start} size {size} signed {signed}");
                    assert!(a.is_some());
                }
            }
        }
    }

    #[test]
    fn short_payload_is_refused() {
        let s = spec(8, 16, true, false);
        assert_eq!(s.decode(&[0u8; 2]), None);
    }

    #[test]
    fn classic_frame_time() {
        // 8-byte standard frame, worst case 135 bits at 1 Mbit/s.
        let t = frame_time_s(8, false, false, 1_000_000, None);
        assert!((t - 135e-6).abs() < 1e-9, "{t}");
    }
}
