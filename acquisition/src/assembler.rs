//! The I/O-free core of acquisition: frames in, sample blocks and beacon
//! readings out.
//!
//! Each sampled message is a frame group; a frame is one sample instant of its
//! columns. The sequence counter tells lost frames (filled with NaN so that
//! time stays uniform), duplicates and late frames (dropped and counted).

use std::time::Instant;

use serde::Serialize;
use wayside_types::config::Calibration;
use wayside_types::payload::{
    BLOCK_CAPACITY, BeaconEvent, MAX_BLOCK_CHANNELS, SampleBlock, TrainId, block_flags, status,
};

use crate::codec::{Target, WireFormat};
use crate::frame::FrameRecord;

/// A block is closed when full or when it spans this long, whichever is first,
/// so that slow channels (ambient temperature) still flow.
pub const MAX_BLOCK_SPAN_NS: i64 = 250_000_000;

pub use wayside_types::services::LIVE_ROUND_NS;

/// The block span for a live source (a bus, a device, a log at real-time
/// pace), instead of a full block (64 ms at 2 kHz): a round makes three
/// blocks a group. Not longer: the clock that follows the receive times
/// moves a block by at most a quarter period from its predecessor, so
/// longer blocks would follow a late sender more slowly, and groups whose
/// blocks close at different moments would drift apart (a test with the
/// vcan rig's stalling sender: 360 µs apart with 20 ms blocks). Replays as
/// fast as possible keep full blocks (fewer, larger messages).
pub const LIVE_BLOCK_SPAN_NS: i64 = 10_000_000;

/// At the end of a round, blocks that span at least this long are closed; a
/// shorter one (a round cut short by a late wake-up) waits for the next.
pub const ROUND_CLOSE_SPAN_NS: i64 = LIVE_BLOCK_SPAN_NS / 2;

/// A gap longer than this (by the timestamps) restarts the group's timeline
/// instead of filling it with NaN samples.
pub const MAX_FILL_NS: i64 = 2_000_000_000;

/// After a gap, the frames that follow may be held until this many have
/// come (or this long has passed) to tell a delivery stall (they come in a
/// burst), a loss (they come at their pace, where the counter puts them)
/// and a converter's restart (elsewhere) apart; see `Assembler::resolve_held`.
const HOLD_FRAMES: usize = 64;
const HOLD_NS: i64 = 100_000_000;
/// Held frames that come faster than half their pace (over the last this
/// many) are a burst still catching up, and are held on until it ends
/// (this many at most: a stall as long as `MAX_FILL_NS` at 2 kHz).
const BURST_FRAMES: usize = 8;
const MAX_HELD_FRAMES: usize = 4096;
/// A frame whose counter follows its predecessor's by fewer than this many
/// missing frames after a gap of whole laps by the receive times was late,
/// not lost with whole laps (see `judge_gap`).
const STALL_SEQ_SLACK: i64 = 3;

/// A frame whose counter puts it before its predecessor was reordered on
/// the way only if it came soon after it (on CAN, frames of one identifier
/// are never reordered on the bus; an adapter's or a merged capture's
/// buffers shift them by milliseconds). Later, the counter went back: the
/// converter restarted. (For the 10 Hz ambient thermometer, half its
/// counter's lap is 12.8 s, and a restart 1.9 s after its last frame had
/// every frame of the next 12 s dropped as from the past.)
const MAX_REORDER_NS: i64 = 100_000_000;

/// After frames lost by the counter, the frames that follow must come where
/// the counter puts them on the group's clock: the earliest of them (the
/// clock sits at the earliest receive times) within 1/this of a period.
/// A converter that restarted (its power or its firmware) resumes on a
/// counter that has nothing to do with its old clock, anywhere within half
/// a lap of it (64 ms for an 8-bit counter at 2 kHz). Counted on, its
/// samples sat that far from their instants, and a clock that late catches
/// up only at `CLOCK_FOLLOW`'s pace: on the vcan rig a freight train sent
/// 1.8 s after the previous one had every wheel's flat-top window between
/// its wheels (loads of 0 kN instead of 100). Its timeline starts afresh.
const COUNTER_CLOCK_DIVISOR: i64 = 4;

/// A timeline starts at the median of its first frames' receive times (less
/// their sampling offsets), taken over this many frames or this long,
/// whichever comes first. The first frames of a stream are the least
/// trustworthy: a sender or a path that has just started stalls more, and
/// the one frame that got out before a stall would put its group
/// milliseconds before the others, for as long as the path stays late.
const WARMUP_FRAMES: usize = 32;
const WARMUP_NS: i64 = 50_000_000;

/// A block may start at most 1/this of its span (and at most a quarter
/// period) from where its predecessor's spacing puts it: the clock moves by
/// at most 12.5 ms a second, whatever the blocks' lengths.
const SLEW_DIVISOR: i64 = 80;

/// Receive times further than this from the converter's clock re-anchor it.
const MAX_CLOCK_SKEW_NS: i64 = 1_000_000_000;
/// A late receive time pulls the converter's clock 1/this of the way, and
/// by at most period/`MAX_FOLLOW_DIVISOR` per sample: enough to follow a
/// converter whose crystal is 240 ppm slow, little enough that a delivery
/// stall (all latency) barely moves it.
const CLOCK_FOLLOW: i64 = 4096;
const MAX_FOLLOW_DIVISOR: i64 = 4096;

/// What acquisition publishes.
#[derive(Debug, Clone)]
pub enum Output {
    Block(Box<SampleBlock>),
    Beacon(BeaconEvent),
}

/// Counters of everything acquisition saw, accepted or rejected.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct AcquisitionStats {
    pub frames: u64,
    pub decoded_frames: u64,
    pub unknown_id_frames: u64,
    pub short_frames: u64,
    pub lost_frames: u64,
    pub gaps: u64,
    pub timeline_restarts: u64,
    /// Gaps of whole counter laps that were late delivery (a stall, then a
    /// burst), not loss.
    pub delivery_stalls: u64,
    pub duplicate_frames: u64,
    pub late_frames: u64,
    pub saturated_samples: u64,
    pub blocks: u64,
    pub beacon_frames: u64,
    /// IIO scans taken (they count in `frames` and `decoded_frames` too).
    pub scans: u64,
    /// Log lines that were not frames (counted by the log source).
    pub bad_lines: u64,
    /// Partial scans (the end of an IIO capture cut mid-scan).
    pub bad_scans: u64,
    /// Frames whose interface is not a configured bus (log source).
    pub unknown_bus_frames: u64,
    /// Blocks the publisher could not deliver (counted by the stage).
    pub dropped_blocks: u64,
}

/// What the block builder needs to know about a group, CAN or IIO.
#[derive(Debug, Clone)]
struct GroupMeta {
    index: u16,
    period_ns: i64,
    channels: Vec<u16>,
    calibrations: Vec<Calibration>,
    /// Modulus of the frames' sequence counter (`None`: lost samples are
    /// told by the timestamps alone, as for IIO scans).
    seq_modulus: Option<u64>,
}

#[derive(Debug)]
struct GroupState {
    meta: GroupMeta,
    block: Box<SampleBlock>,
    /// The previous sample: its counter (CAN) and its time.
    last_seq: Option<u64>,
    started: bool,
    last_t_ns: i64,
    /// Where the previous block's uniform spacing puts the open block's
    /// start (`None` at the start of a timeline).
    expected_t0: Option<i64>,
    /// How far the clock is known to run ahead of the converter's: the
    /// largest amount a receive time came before it, less what the clock
    /// has since moved back. The clock moves back at a bounded rate (see
    /// `push_sample`); remembering the rest keeps it moving back after the
    /// one early frame, so that every group of the site settles at its
    /// earliest receive times within a second or so, whatever the latency
    /// of the frames that follow. (Without it a group settled only as far
    /// as the frames that each came early by more than its clock, and
    /// groups whose first frames came late by different amounts kept
    /// their skew: 2.4 to 5 ms between the rails on the vcan rig.)
    ahead_ns: i64,
    /// The first frames of a timeline, until its start is known (see
    /// `WARMUP_FRAMES`).
    warmup: Vec<Warm>,
    /// While the warm-up frames are taken: the first one's sample time,
    /// then the samples follow at the nominal period.
    pinned: Option<i64>,
    replaying: bool,
    /// Receive time of the previous sample.
    last_rx_ns: i64,
    /// Frames held back after a gap (see `resolve_held`), and why.
    held: Vec<Held>,
    hold: Hold,
}

/// What a gap in a group's frames is.
enum Gap {
    /// Nothing to judge: the frame is taken as it comes.
    None,
    /// A delivery stall: nothing lost.
    Stall,
    /// Held until the following frames tell.
    Hold(Hold),
}

/// Why frames are held after a gap.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Hold {
    /// Whole counter laps by the receive times: a delivery stall (the
    /// frames come in a burst) or a loss (they come at their pace).
    Laps,
    /// Frames lost by the counter, and the frame after them came away from
    /// where the counter puts it: a moment's latency, or a converter that
    /// restarted (see `COUNTER_CLOCK_DIVISOR`).
    Counted,
}

/// A sample of a timeline's warm-up, with what `push_sample` takes.
#[derive(Debug, Clone, Copy)]
struct Warm {
    t_ns: i64,
    seq: Option<u64>,
    values: [f32; MAX_BLOCK_CHANNELS],
    sat: u8,
    no_laps: bool,
}

/// How many counts `seq` is ahead of `last` on a counter of `modulus`
/// values (its laps folded away).
fn counter_delta(seq: u64, last: u64, modulus: u64) -> u64 {
    if modulus.is_power_of_two() {
        // Every DBC counter (a field of n bits): a mask, not three divisions.
        return seq.wrapping_sub(last) & (modulus - 1);
    }
    (seq % modulus + modulus - last % modulus) % modulus
}

/// Whether a frame whose counter is `delta` ahead of its predecessor's,
/// received `dt` after it, is one from the past (reordered on the way; see
/// `MAX_REORDER_NS`) rather than one after frames lost.
fn is_late(delta: u64, modulus: u64, dt: i64, period: i64) -> bool {
    delta > modulus / 2
        && dt
            < (modulus as i64 / 2)
                .saturating_mul(period)
                .min(MAX_REORDER_NS)
}

/// A decoded frame not yet taken.
#[derive(Debug, Clone, Copy)]
struct Held {
    t_ns: i64,
    seq: u64,
    values: [f32; MAX_BLOCK_CHANNELS],
    sat: u8,
}

/// How many laps of a counter of `modulus` the receive times put between
/// two frames whose counters are `by_seq + 1` apart, when `by_time` samples
/// fit between them by the clock.
fn laps_by_time(by_time: i64, by_seq: i64, modulus: u64) -> i64 {
    let surplus = by_time - by_seq;
    if surplus <= 0 {
        return 0;
    }
    rounded_div(surplus, modulus as i64)
}

/// The whole laps of a counter of `modulus` the receive times put before a
/// frame whose counter is `by_seq + 1` ahead of its predecessor's and which
/// came `dt` after it (see `laps_by_time`).
fn laps_between(by_seq: i64, dt: i64, period: i64, modulus: u64) -> i64 {
    laps_by_time(rounded_div(dt.max(0), period) - 1, by_seq, modulus)
}

/// `n / d` rounded to the nearest integer, halves up, for `n >= 0` and
/// `d > 0`: what `(n as f64 / d as f64).round()` gives, without the float
/// round-trip and the libm call on every frame.
fn rounded_div(n: i64, d: i64) -> i64 {
    let d = d.max(1);
    (n / d) + i64::from(2 * (n % d) >= d)
}

/// One sample instant of an IIO group: physical values (before the site's
/// calibration) in column order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScanRecord {
    /// Sample time, ns since the UNIX epoch (the device's timestamp).
    pub t_ns: i64,
    /// The group's index (see [`IioGroup`](crate::IioGroup)).
    pub group: u16,
    pub values: [f64; MAX_BLOCK_CHANNELS],
    /// Bit per column: the raw value sat at the end of its range.
    pub saturated: u8,
}

/// Frames → blocks.
#[derive(Debug)]
pub struct Assembler {
    wire: WireFormat,
    groups: Vec<GroupState>,
    /// Block numbering, the clock of their closing and the spare blocks.
    blocks: Blocks,
    stats: AcquisitionStats,
    /// Blocks close once they span this long (source time).
    max_span_ns: i64,
    /// Receive time of the last look for groups that went quiet.
    quiet_checked_ns: i64,
}

/// What closing a block needs besides its group.
#[derive(Debug)]
struct Blocks {
    next_seq: u64,
    clock: Instant,
    /// Published blocks handed back ([`Assembler::recycle`]), for the next
    /// ones: a live site closes 600 blocks a second, each 4 KB.
    spare: Vec<Box<SampleBlock>>,
}

/// How often (receive time) the assembler looks for groups that went quiet.
const QUIET_CHECK_NS: i64 = 5_000_000;

impl Assembler {
    pub fn new(wire: WireFormat) -> Assembler {
        let can = wire.groups.iter().map(|g| GroupMeta {
            index: g.index,
            period_ns: g.period_ns() as i64,
            channels: g.columns.iter().map(|c| c.channel.get()).collect(),
            calibrations: g.columns.iter().map(|c| c.calibration).collect(),
            seq_modulus: Some(g.seq_modulus()),
        });
        let iio = wire.iio_groups.iter().map(|g| GroupMeta {
            index: g.index,
            period_ns: g.period_ns() as i64,
            channels: g.columns.iter().map(|c| c.channel.get()).collect(),
            calibrations: g.columns.iter().map(|c| c.calibration).collect(),
            seq_modulus: None,
        });
        let groups = can
            .chain(iio)
            .map(|meta| GroupState {
                block: new_block(&meta, &mut Vec::new()),
                meta,
                last_seq: None,
                started: false,
                last_t_ns: 0,
                expected_t0: None,
                ahead_ns: 0,
                warmup: Vec::new(),
                pinned: None,
                replaying: false,
                last_rx_ns: 0,
                held: Vec::new(),
                hold: Hold::Laps,
            })
            .collect();
        Assembler {
            wire,
            groups,
            blocks: Blocks {
                next_seq: 0,
                clock: Instant::now(),
                spare: Vec::new(),
            },
            stats: AcquisitionStats::default(),
            max_span_ns: MAX_BLOCK_SPAN_NS,
            quiet_checked_ns: i64::MIN,
        }
    }

    /// Takes back a block that was published, to fill again (its samples
    /// are overwritten before they count: a block's columns end at its
    /// `n_samples`).
    pub fn recycle(&mut self, b: Box<SampleBlock>) {
        if self.blocks.spare.len() < MAX_SPARE_BLOCKS {
            self.blocks.spare.push(b);
        }
    }

    /// Closes blocks once they span `span_ns` of source time (at most
    /// [`MAX_BLOCK_SPAN_NS`]; at least one sample period): shorter blocks for
    /// live sources, see [`LIVE_BLOCK_SPAN_NS`].
    pub fn set_max_block_span(&mut self, span_ns: i64) {
        self.max_span_ns = span_ns.clamp(1, MAX_BLOCK_SPAN_NS);
    }

    pub fn wire(&self) -> &WireFormat {
        &self.wire
    }

    pub fn stats(&self) -> &AcquisitionStats {
        &self.stats
    }

    pub fn stats_mut(&mut self) -> &mut AcquisitionStats {
        &mut self.stats
    }

    /// Takes one frame.
    pub fn push(&mut self, f: &FrameRecord, out: &mut Vec<Output>) {
        self.stats.frames += 1;
        match self.wire.target(f.bus, f.id) {
            None => self.stats.unknown_id_frames += 1,
            Some(Target::Beacon) => self.push_beacon(f, out),
            Some(Target::Consist) => self.push_consist(f, out),
            Some(Target::Group(g)) => self.push_frame(g as usize, f, out),
        }
        self.close_quiet_groups(f.t_ns, out);
    }

    /// Closes the open block of every group that has received nothing for
    /// four of its sample periods (at least a block span) by `now_ns`: a
    /// bus that went down while another talks must not hold its last
    /// samples back until it returns, perhaps with the next train, when
    /// they would arrive out of their time.
    fn close_quiet_groups(&mut self, now_ns: i64, out: &mut Vec<Output>) {
        if now_ns.saturating_sub(self.quiet_checked_ns) < QUIET_CHECK_NS {
            return;
        }
        self.quiet_checked_ns = now_ns;
        self.end_all_warm_ups(Some(now_ns), out);
        for state in &mut self.groups {
            let quiet_ns = (4 * state.meta.period_ns).max(self.max_span_ns);
            if state.block.n_samples > 0 && now_ns.saturating_sub(state.last_rx_ns) > quiet_ns {
                close(state, &mut self.blocks, &mut self.stats, out);
            }
        }
    }

    /// Takes one IIO scan.
    pub fn push_scan(&mut self, s: &ScanRecord, out: &mut Vec<Output>) {
        self.stats.frames += 1;
        self.stats.scans += 1;
        let gi = s.group as usize;
        let Some(state) = self.groups.get(gi).filter(|g| g.meta.seq_modulus.is_none()) else {
            self.stats.unknown_id_frames += 1;
            return;
        };
        let mut values = [f32::NAN; MAX_BLOCK_CHANNELS];
        let n = state.meta.calibrations.len();
        for (c, cal) in state.meta.calibrations.iter().enumerate() {
            values[c] = cal.apply(s.values[c]) as f32;
        }
        let sat = s.saturated & ((1u16 << n) - 1) as u8;
        if self.push_sample(gi, s.t_ns, None, &values, sat, false, out) {
            self.stats.saturated_samples += u64::from(sat.count_ones());
        }
        self.close_quiet_groups(s.t_ns, out);
    }

    fn push_beacon(&mut self, f: &FrameRecord, out: &mut Vec<Output>) {
        let Some(spec) = &self.wire.beacon else {
            return;
        };
        let d = f.payload();
        let (Some(op), Some(num), Some(suf), Some(opn)) = (
            spec.operator.decode(d),
            spec.train_number.decode(d),
            spec.suffix.decode(d),
            spec.operation_number.decode(d),
        ) else {
            self.stats.short_frames += 1;
            return;
        };
        self.stats.beacon_frames += 1;
        self.stats.decoded_frames += 1;
        out.push(Output::Beacon(BeaconEvent {
            t_ns: f.t_ns,
            train: TrainId {
                valid: 1,
                operator: op.raw.clamp(0, 255) as u8,
                suffix: suf.raw.clamp(0, 255) as u8,
                vehicle_count: 0,
                train_number: num.raw.clamp(0, u32::MAX as i64) as u32,
                operation_number: opn.raw.clamp(0, u16::MAX as i64) as u16,
                axle_count: 0,
            },
            consist_only: 0,
            _reserved: [0; 7],
        }));
    }

    fn push_consist(&mut self, f: &FrameRecord, out: &mut Vec<Output>) {
        let Some(spec) = &self.wire.consist else {
            return;
        };
        let d = f.payload();
        let (Some(a), Some(v)) = (spec.axle_count.decode(d), spec.vehicle_count.decode(d)) else {
            self.stats.short_frames += 1;
            return;
        };
        self.stats.beacon_frames += 1;
        self.stats.decoded_frames += 1;
        out.push(Output::Beacon(BeaconEvent {
            t_ns: f.t_ns,
            train: TrainId {
                axle_count: a.raw.clamp(0, u16::MAX as i64) as u16,
                vehicle_count: v.raw.clamp(0, 255) as u8,
                ..TrainId::UNIDENTIFIED
            },
            consist_only: 1,
            _reserved: [0; 7],
        }));
    }

    fn push_frame(&mut self, gi: usize, f: &FrameRecord, out: &mut Vec<Output>) {
        let group = &self.wire.groups[gi];
        let d = f.payload();
        let Some(seq) = group.seq.decode(d) else {
            self.stats.short_frames += 1;
            return;
        };
        let mut values = [f32::NAN; MAX_BLOCK_CHANNELS];
        let mut sat = 0u8;
        for (c, col) in group.columns.iter().enumerate() {
            match col.signal.decode(d) {
                Some(v) => {
                    values[c] = col.calibration.apply(v.physical) as f32;
                    if v.saturated {
                        sat |= 1 << c;
                    }
                }
                None => values[c] = f32::NAN,
            }
        }
        let sample = Held {
            t_ns: f.t_ns,
            seq: seq.raw as u64,
            values,
            sat,
        };
        let state = &mut self.groups[gi];
        if !state.held.is_empty() {
            state.held.push(sample);
            self.resolve_held(gi, f.t_ns, false, out);
            return;
        }
        self.take_after_gap(gi, sample, out);
    }

    /// Takes a frame that may follow a gap of whole counter laps: a stall
    /// (nothing lost), a loss, or held until the next frames tell.
    fn take_after_gap(&mut self, gi: usize, sample: Held, out: &mut Vec<Output>) -> bool {
        match self.judge_gap(gi, &sample) {
            Gap::None => self.take_held(gi, sample, false, out),
            Gap::Stall => {
                self.stats.delivery_stalls += 1;
                self.take_held(gi, sample, true, out)
            }
            // Lost, or only late (a stall of the path, then a burst)? Does
            // the counter still follow the converter's clock? The next
            // frames say.
            Gap::Hold(why) => {
                let state = &mut self.groups[gi];
                state.held.push(sample);
                state.hold = why;
                true
            }
        }
    }

    fn take_held(&mut self, gi: usize, h: Held, no_laps: bool, out: &mut Vec<Output>) -> bool {
        let taken = self.push_sample(gi, h.t_ns, Some(h.seq), &h.values, h.sat, no_laps, out);
        if taken {
            self.stats.saturated_samples += u64::from(h.sat.count_ones());
        }
        taken
    }

    /// What the gap before a frame is, by its counter and receive time:
    /// whole laps of the counter, or frames lost by the counter.
    ///
    /// A path that stalls and then delivers late (a loaded machine, a USB
    /// adapter) keeps the counter running on: the frame after the stall
    /// follows its predecessor by one, or by the few frames the stall really
    /// lost. An outage ends on any counter value, so it ends within
    /// `STALL_SEQ_SLACK` of a lap boundary only that fraction of the time in
    /// the counter's modulus; otherwise the next frames decide.
    ///
    /// A frame after frames lost by the counter that came where the counter
    /// puts it is taken; otherwise the next frames decide whether the
    /// counter still follows the converter's clock.
    fn judge_gap(&self, gi: usize, h: &Held) -> Gap {
        let state = &self.groups[gi];
        let (Some(last), Some(modulus)) = (state.last_seq, state.meta.seq_modulus) else {
            return Gap::None;
        };
        if !state.started {
            return Gap::None;
        }
        let period = state.meta.period_ns;
        let dt = h.t_ns.saturating_sub(state.last_rx_ns);
        let delta = counter_delta(h.seq, last, modulus);
        if delta == 0 || is_late(delta, modulus, dt, period) || !(0..=MAX_FILL_NS).contains(&dt) {
            return Gap::None;
        }
        let by_seq = delta as i64 - 1;
        if laps_between(by_seq, dt, period, modulus) != 0 {
            if by_seq < STALL_SEQ_SLACK {
                Gap::Stall
            } else {
                Gap::Hold(Hold::Laps)
            }
        } else if by_seq > 0
            && self
                .clock_mismatch(gi, std::slice::from_ref(h), true)
                .is_some()
        {
            Gap::Hold(Hold::Counted)
        } else {
            Gap::None
        }
    }

    /// Whether the first frames after a gap came away from where the
    /// counter puts them on the group's clock, and by how much: the earliest
    /// of them, less its place, beyond 1/`COUNTER_CLOCK_DIVISOR` of a period
    /// either way (a converter that ran on cannot send a sample before it
    /// took it; negative: before it). The frames lost are the counter's,
    /// with whole laps by the receive times if `laps` (as `push_sample`
    /// counts them), without them otherwise (a delivery stall). `None`
    /// where they came where it puts them, and for a group without a
    /// counter.
    fn clock_mismatch(&self, gi: usize, frames: &[Held], laps: bool) -> Option<i64> {
        let state = &self.groups[gi];
        let (Some(last), Some(modulus), Some(first)) =
            (state.last_seq, state.meta.seq_modulus, frames.first())
        else {
            return None;
        };
        let period = state.meta.period_ns;
        let by_seq = counter_delta(first.seq, last, modulus) as i64 - 1;
        let laps = if laps {
            laps_between(
                by_seq,
                first.t_ns.saturating_sub(state.last_rx_ns),
                period,
                modulus,
            )
        } else {
            0
        };
        let missing = by_seq + laps * modulus as i64;
        let mut place = state
            .last_t_ns
            .saturating_add(missing.saturating_add(1).saturating_mul(period));
        let mut prev = first.seq;
        let mut earliest = first.t_ns.saturating_sub(place);
        for f in &frames[1..] {
            let d = counter_delta(f.seq, prev, modulus);
            // A duplicate or a frame from the past has no place of its own.
            if d == 0 || d > modulus / 2 {
                continue;
            }
            place = place.saturating_add(d as i64 * period);
            prev = f.seq;
            earliest = earliest.min(f.t_ns.saturating_sub(place));
        }
        (earliest.abs() > period / COUNTER_CLOCK_DIVISOR).then_some(earliest)
    }

    /// Starts group `gi`'s timeline afresh before the frames held after a
    /// gap, which its counter does not place on its clock: they warm a new
    /// one up, as at the start of the stream. `off_by_ns`: how far from
    /// their place they came (see `clock_mismatch`).
    fn restart_after_gap(
        &mut self,
        gi: usize,
        held: &[Held],
        off_by_ns: i64,
        out: &mut Vec<Output>,
    ) {
        let state = &mut self.groups[gi];
        tracing::warn!(
            group = state.meta.index,
            gap_ms = held
                .first()
                .map_or(0, |h| h.t_ns.saturating_sub(state.last_rx_ns) / 1_000_000),
            off_by_us = off_by_ns / 1_000,
            "the frames after a gap are not where their counter puts them on the \
             converter's clock (did it restart?): the group's timeline starts afresh"
        );
        close(state, &mut self.blocks, &mut self.stats, out);
        state.started = false;
        state.expected_t0 = None;
        state.ahead_ns = 0;
        self.stats.timeline_restarts += 1;
        self.stats.gaps += 1;
    }

    /// Decides the frames held after a gap once enough have come (or
    /// `force`, or the hold has lasted long enough by `now_ns`), and while
    /// they come in a burst, once it has ended: frames that waited come
    /// faster than their pace until they have caught up.
    ///
    /// After whole counter laps, frames that caught up with the group's
    /// clock as their counter puts them without the laps were delivered
    /// late after a stall, and nothing was lost but what the counter says.
    /// Otherwise frames were lost, and are counted so if the counter still
    /// places the frames that follow on the group's clock; if it does not
    /// (a converter that restarted), the group's timeline starts afresh
    /// with them.
    fn resolve_held(&mut self, gi: usize, now_ns: i64, force: bool, out: &mut Vec<Output>) {
        let state = &self.groups[gi];
        let (Some(first), Some(last)) = (state.held.first(), state.held.last()) else {
            return;
        };
        let n = state.held.len();
        let modulus = state.meta.seq_modulus.unwrap_or(u64::MAX);
        let recent = &state.held[n.saturating_sub(BURST_FRAMES)..];
        let steps: i64 = recent
            .windows(2)
            .map(|w| counter_delta(w[1].seq, w[0].seq, modulus))
            .filter(|&d| d <= modulus / 2)
            .map(|d| d as i64)
            .sum();
        let span = last.t_ns.saturating_sub(recent[0].t_ns);
        let bursting = steps > 0 && span.saturating_mul(2) < steps * state.meta.period_ns;
        let catching_up =
            bursting && n < MAX_HELD_FRAMES && now_ns.saturating_sub(last.t_ns) < HOLD_NS;
        let due = force
            || ((n >= HOLD_FRAMES || now_ns.saturating_sub(first.t_ns) >= HOLD_NS) && !catching_up);
        if !due {
            return;
        }
        let gap_ms = first.t_ns.saturating_sub(state.last_rx_ns) / 1_000_000;
        let held = std::mem::take(&mut self.groups[gi].held);
        let stall =
            self.groups[gi].hold == Hold::Laps && self.clock_mismatch(gi, &held, false).is_none();
        if stall {
            self.stats.delivery_stalls += 1;
            tracing::info!(
                group = self.groups[gi].meta.index,
                gap_ms,
                "frames delivered late after a stall (counted by their counter, nothing lost)"
            );
        } else if let Some(off_by_ns) = self.clock_mismatch(gi, &held, true) {
            self.restart_after_gap(gi, &held, off_by_ns, out);
        }
        for (k, h) in held.into_iter().enumerate() {
            self.take_held(gi, h, k == 0 && stall, out);
        }
    }

    fn resolve_all_held(&mut self, now_ns: Option<i64>, out: &mut Vec<Output>) {
        for gi in 0..self.groups.len() {
            match now_ns {
                Some(t) => self.resolve_held(gi, t, false, out),
                None => self.resolve_held(gi, 0, true, out),
            }
        }
    }

    /// One sample instant of group `gi` received at `t_ns`. Returns whether
    /// the caller is to count it as taken (not a duplicate or late arrival,
    /// nor taken and counted on the way). `no_laps`: a gap is
    /// known to be a delivery stall, whatever the receive times say.
    #[allow(clippy::too_many_arguments)] // one sample's fields and where it goes
    fn push_sample(
        &mut self,
        gi: usize,
        t_ns: i64,
        seq: Option<u64>,
        values: &[f32; MAX_BLOCK_CHANNELS],
        sat: u8,
        no_laps: bool,
        out: &mut Vec<Output>,
    ) -> bool {
        let state = &mut self.groups[gi];
        let period = state.meta.period_ns;
        let warm = || Warm {
            t_ns,
            seq,
            values: *values,
            sat,
            no_laps,
        };
        if !state.started && !state.replaying {
            return self.warm_up(gi, warm(), out);
        }

        // How many samples are missing before this one?
        let mut missing = 0i64;
        let mut restarted = false;
        if state.started {
            // Gaps are told by receive time against receive time (the
            // sample clock may sit a little ahead of a late frame).
            let dt = t_ns.saturating_sub(state.last_rx_ns);
            let step = match (seq, state.last_seq, state.meta.seq_modulus) {
                (Some(seq), Some(last), Some(modulus)) => {
                    let delta = counter_delta(seq, last, modulus);
                    if delta == 0 {
                        Step::Duplicate
                    } else if is_late(delta, modulus, dt, period) {
                        // A frame from the past (reordered on the way): its
                        // slot is already filled or published.
                        Step::Late
                    } else {
                        Step::Ahead {
                            by_seq: Some((delta as i64 - 1, modulus)),
                        }
                    }
                }
                // No counter: the timestamps alone tell duplicates (the same
                // instant) and late arrivals (an earlier one).
                _ if dt <= -(period / 2) => Step::Late,
                _ if dt < period / 2 => Step::Duplicate,
                _ => Step::Ahead { by_seq: None },
            };
            match step {
                Step::Duplicate => {
                    self.stats.duplicate_frames += 1;
                    return false;
                }
                Step::Late => {
                    self.stats.late_frames += 1;
                    return false;
                }
                Step::Ahead { by_seq } => {
                    if !(0..=MAX_FILL_NS).contains(&dt) {
                        close(state, &mut self.blocks, &mut self.stats, out);
                        state.block.t0_ns = t_ns;
                        restarted = true;
                        state.started = false;
                        self.stats.timeline_restarts += 1;
                        self.stats.gaps += 1;
                    } else {
                        missing = match by_seq {
                            // The counter wraps; the timestamps say how many laps.
                            Some((by_seq, modulus)) => {
                                let laps = if no_laps {
                                    0
                                } else {
                                    laps_between(by_seq, dt, period, modulus)
                                };
                                if laps > 0 {
                                    tracing::warn!(
                                        group = state.meta.index,
                                        laps,
                                        gap_ms = dt / 1_000_000,
                                        "frames lost for whole laps of the sequence counter (told by the receive times)"
                                    );
                                }
                                by_seq + laps * modulus as i64
                            }
                            None => (rounded_div(dt, period) - 1).max(0),
                        };
                    }
                }
            }
        }
        if restarted && !self.groups[gi].replaying {
            let state = &mut self.groups[gi];
            state.expected_t0 = None;
            state.ahead_ns = 0;
            return self.warm_up(gi, warm(), out);
        }
        if missing > 0 {
            self.stats.gaps += 1;
            self.stats.lost_frames += missing as u64;
            for _ in 0..missing {
                let state = &mut self.groups[gi];
                append(state, None, period);
                if state.block.n_samples as usize == BLOCK_CAPACITY {
                    close(state, &mut self.blocks, &mut self.stats, out);
                }
            }
        }
        let state = &mut self.groups[gi];
        // The sample's time follows the converter's clock, which the receive
        // times only estimate: they are late by bus arbitration, driver and
        // scheduling latency, never early. So a receive time before the
        // clock moves it back (all the way, over the following samples if
        // need be: `ahead_ns`), a later one moves it forward by a small
        // fraction: the clock sits at the earliest receive times. The open
        // block stays uniformly spaced (its start moves with the clock),
        // within a quarter period of where its predecessor's spacing puts
        // it, so that consumers can lay blocks end to end.
        let mut t_sample = t_ns;
        if state.replaying && state.started && !restarted {
            // A warm-up frame after the first: at the nominal spacing.
            t_sample = state.last_t_ns.saturating_add(period);
        } else if state.started && !restarted {
            let predicted = state.last_t_ns.saturating_add(period);
            let err = t_ns.saturating_sub(predicted);
            if err < -MAX_CLOCK_SKEW_NS {
                // Received long before it can have been sampled: the receive
                // clock was stepped back. Start a new timeline.
                close(state, &mut self.blocks, &mut self.stats, out);
                state.expected_t0 = None;
                state.ahead_ns = 0;
                self.stats.timeline_restarts += 1;
            } else {
                state.ahead_ns = state.ahead_ns.max(-err);
                let t = if state.ahead_ns > 0 {
                    predicted - state.ahead_ns
                } else {
                    predicted + (err / CLOCK_FOLLOW).min((period / MAX_FOLLOW_DIVISOR).max(1))
                };
                let i = i64::from(state.block.n_samples);
                let mut t0 = t - i * period;
                if let Some(e) = state.expected_t0 {
                    // By time, not by block: groups whose blocks close at
                    // different moments move alike.
                    let reach = (period / 4).min((i + 1) * period / SLEW_DIVISOR).max(1);
                    t0 = t0.clamp(e - reach, e + reach);
                }
                t_sample = t0 + i * period;
                state.ahead_ns = (state.ahead_ns - (predicted - t_sample)).max(0);
            }
        } else {
            if let Some(t0) = state.pinned.take() {
                t_sample = t0;
            }
            state.expected_t0 = None;
            state.ahead_ns = 0;
        }
        let i = i64::from(state.block.n_samples);
        state.block.t0_ns = t_sample - i * period;
        append(state, Some((values, sat)), period);
        state.last_rx_ns = t_ns;
        state.last_seq = seq;
        state.started = true;
        state.last_t_ns = t_sample;
        self.stats.decoded_frames += 1;
        let span = t_sample.saturating_sub(state.block.t0_ns);
        if state.block.n_samples as usize == BLOCK_CAPACITY || span >= self.max_span_ns {
            close(state, &mut self.blocks, &mut self.stats, out);
        }
        true
    }

    /// Holds one of a timeline's first frames; once there are enough (or
    /// the first is old enough), starts the timeline.
    fn warm_up(&mut self, gi: usize, w: Warm, out: &mut Vec<Output>) -> bool {
        let first = self.groups[gi].warmup.first().map(|f| f.t_ns);
        if first.is_some_and(|t| w.t_ns.saturating_sub(t) >= WARMUP_NS) {
            // Came long after the others: they start the timeline alone,
            // and this frame is judged as any after a gap.
            self.end_warm_up(gi, out);
            let Some(seq) = w.seq else {
                return self.push_sample(gi, w.t_ns, None, &w.values, w.sat, w.no_laps, out);
            };
            let h = Held {
                t_ns: w.t_ns,
                seq,
                values: w.values,
                sat: w.sat,
            };
            // Its saturation is counted where it is taken, not by our caller.
            self.take_after_gap(gi, h, out);
            return false;
        }
        let state = &mut self.groups[gi];
        state.warmup.push(w);
        if state.warmup.len() >= WARMUP_FRAMES {
            self.end_warm_up(gi, out);
        }
        true
    }

    /// Starts a group's timeline from its warm-up frames: the first sample
    /// at the median of their receive times less their sampling offsets,
    /// the others at the nominal period after it.
    fn end_warm_up(&mut self, gi: usize, out: &mut Vec<Output>) {
        let state = &mut self.groups[gi];
        let frames = std::mem::take(&mut state.warmup);
        let Some(first) = frames.first() else {
            return;
        };
        let period = state.meta.period_ns;
        // Each frame's sample index after the first: by the counter where
        // there is one (duplicates and frames from the past count nothing),
        // by the receive times otherwise.
        let mut offsets = Vec::with_capacity(frames.len());
        let mut index = 0i64;
        let mut prev = first;
        for f in &frames {
            let step = match (f.seq, prev.seq, state.meta.seq_modulus) {
                (Some(s), Some(p), Some(m)) if m > 0 => {
                    let d = counter_delta(s, p, m);
                    if d > m / 2 { 0 } else { d as i64 }
                }
                _ => (f.t_ns.saturating_sub(prev.t_ns) as f64 / period as f64)
                    .round()
                    .max(0.0) as i64,
            };
            if step > 0 || std::ptr::eq(f, first) {
                index = index.saturating_add(step);
                offsets.push(f.t_ns.saturating_sub(index.saturating_mul(period)));
                prev = f;
            }
        }
        offsets.sort_unstable();
        state.pinned = Some(offsets[offsets.len() / 2]);
        state.replaying = true;
        // (Their saturation was counted when they were held.)
        for f in frames {
            self.push_sample(gi, f.t_ns, f.seq, &f.values, f.sat, f.no_laps, out);
        }
        let state = &mut self.groups[gi];
        state.replaying = false;
        state.pinned = None;
    }

    fn end_all_warm_ups(&mut self, now_ns: Option<i64>, out: &mut Vec<Output>) {
        for gi in 0..self.groups.len() {
            let due = match (now_ns, self.groups[gi].warmup.first()) {
                (_, None) => false,
                (None, Some(_)) => true,
                (Some(now), Some(f)) => now.saturating_sub(f.t_ns) >= WARMUP_NS,
            };
            if due {
                self.end_warm_up(gi, out);
            }
        }
    }

    /// Closes every block whose newest sample was received longer than the
    /// block span before `now_ns` (a receive time: for a group that has gone
    /// quiet).
    pub fn flush_older_than(&mut self, now_ns: i64, out: &mut Vec<Output>) {
        self.resolve_all_held(Some(now_ns), out);
        self.end_all_warm_ups(Some(now_ns), out);
        for state in &mut self.groups {
            if state.block.n_samples > 0
                && now_ns.saturating_sub(state.last_rx_ns) > MAX_BLOCK_SPAN_NS
            {
                close(state, &mut self.blocks, &mut self.stats, out);
            }
        }
    }

    /// The end of a round of a live source: closes every open block that
    /// spans at least `min_span_ns` (from its first sample to its last).
    /// Held frames and warm-ups keep their own rules.
    pub fn close_blocks_spanning(&mut self, min_span_ns: i64, out: &mut Vec<Output>) {
        for state in &mut self.groups {
            let n = i64::from(state.block.n_samples);
            if n > 0 && (n - 1).saturating_mul(state.meta.period_ns) >= min_span_ns {
                close(state, &mut self.blocks, &mut self.stats, out);
            }
        }
    }

    /// Closes every open block.
    pub fn flush(&mut self, out: &mut Vec<Output>) {
        self.resolve_all_held(None, out);
        self.end_all_warm_ups(None, out);
        for state in &mut self.groups {
            if state.block.n_samples > 0 {
                close(state, &mut self.blocks, &mut self.stats, out);
            }
        }
    }

    /// Closes every open block and appends the end-of-stream marker.
    pub fn finish(&mut self, out: &mut Vec<Output>) {
        self.end_stream(block_flags::END_OF_STREAM, out);
    }

    /// [`Assembler::finish`] when the source is stopped, not at its end: the
    /// marker says so, and a train still on the site is cut short.
    pub fn finish_stopped(&mut self, out: &mut Vec<Output>) {
        self.end_stream(block_flags::END_OF_STREAM | block_flags::STOPPED, out);
    }

    fn end_stream(&mut self, flags: u16, out: &mut Vec<Output>) {
        self.flush(out);
        let mut eos = Box::new(SampleBlock::empty());
        eos.seq = self.blocks.next_seq;
        self.blocks.next_seq += 1;
        eos.group = u16::MAX;
        eos.flags = flags;
        eos.t0_ns = self.groups.iter().map(|g| g.last_t_ns).max().unwrap_or(0);
        eos.mono_ns = self.blocks.clock.elapsed().as_nanos() as u64;
        out.push(Output::Block(eos));
    }
}

enum Step {
    Duplicate,
    Late,
    /// Forward; with a counter, how many it says are missing (and its modulus).
    Ahead {
        by_seq: Option<(i64, u64)>,
    },
}

/// Blocks kept for reuse, at most.
const MAX_SPARE_BLOCKS: usize = 64;

/// An empty block of a group: a recycled one if there is one.
fn new_block(g: &GroupMeta, spare: &mut Vec<Box<SampleBlock>>) -> Box<SampleBlock> {
    let mut b = match spare.pop() {
        Some(mut b) => {
            // The header and the status bits start again; the samples are
            // written before `n_samples` counts them.
            b.seq = 0;
            b.t0_ns = 0;
            b.mono_ns = 0;
            b.n_samples = 0;
            b.flags = 0;
            b.channels = [0; MAX_BLOCK_CHANNELS];
            b.status = [0; MAX_BLOCK_CHANNELS];
            b
        }
        None => Box::new(SampleBlock::empty()),
    };
    b.group = g.index;
    b.period_ns = g.period_ns as u64;
    b.n_channels = g.channels.len() as u16;
    for (c, ch) in g.channels.iter().enumerate() {
        b.channels[c] = *ch;
    }
    b
}

fn append(state: &mut GroupState, values: Option<(&[f32; MAX_BLOCK_CHANNELS], u8)>, period: i64) {
    let n_cols = state.meta.channels.len();
    let b = &mut state.block;
    let i = b.n_samples as usize;
    if i == 0 && values.is_none() {
        // A block that starts with lost frames: its first sample is one
        // period after the last one received.
        b.t0_ns = state.last_t_ns.saturating_add(period);
    }
    for c in 0..n_cols {
        match values {
            Some((v, sat)) => {
                b.samples[c][i] = v[c];
                if sat & (1 << c) != 0 {
                    b.status[c] |= status::SATURATED;
                }
                if v[c].is_nan() {
                    b.status[c] |= status::MISSING;
                }
            }
            None => {
                b.samples[c][i] = f32::NAN;
                b.status[c] |= status::MISSING;
            }
        }
    }
    b.n_samples += 1;
    if values.is_none() {
        state.last_t_ns = state.last_t_ns.saturating_add(period);
    }
}

fn close(
    state: &mut GroupState,
    blocks: &mut Blocks,
    stats: &mut AcquisitionStats,
    out: &mut Vec<Output>,
) {
    let mut fresh = new_block(&state.meta, &mut blocks.spare);
    std::mem::swap(&mut state.block, &mut fresh);
    if fresh.n_samples == 0 {
        return;
    }
    state.expected_t0 = Some(
        fresh
            .t0_ns
            .saturating_add(i64::from(fresh.n_samples) * state.meta.period_ns),
    );
    fresh.seq = blocks.next_seq;
    blocks.next_seq += 1;
    fresh.mono_ns = blocks.clock.elapsed().as_nanos() as u64;
    stats.blocks += 1;
    out.push(Output::Block(fresh));
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::codec::CanId;
    use crate::site::LoadedSite;

    pub(crate) fn wire() -> WireFormat {
        LoadedSite::reference().expect("reference").wire
    }

    #[test]
    fn counter_differences_agree_for_masked_and_divided_moduli() {
        for modulus in [16u64, 256, 65_536, 1 << 32] {
            for (seq, last) in [
                (0, 0),
                (3, 1),
                (1, 3),
                (modulus - 1, 0),
                (0, modulus - 1),
                (5 * modulus + 2, modulus + 7),
            ] {
                let divided = (seq % modulus + modulus - last % modulus) % modulus;
                assert_eq!(
                    counter_delta(seq, last, modulus),
                    divided,
                    "{seq} {last} {modulus}"
                );
            }
        }
        assert_eq!(counter_delta(2, 9, 10), 3);
    }

    #[test]
    fn integer_rounding_matches_the_float_rounding_it_replaced() {
        // Periods of the reference site (2 kHz, 10 Hz) and odd ones, gaps
        // up to the fill limit, the halves included.
        for d in [500_000i64, 100_000_000, 333_333, 7, 1] {
            let mut n = 0i64;
            while n <= MAX_FILL_NS {
                for m in [n, n + d / 2, n + d / 2 + 1, n + d - 1] {
                    let float = (m as f64 / d as f64).round() as i64;
                    assert_eq!(rounded_div(m, d), float, "{m} / {d}");
                }
                n += d * 997 + 13;
            }
        }
        for (by_time, by_seq, modulus) in [(10, 3, 16), (200, 3, 256), (3, 10, 16), (137, 9, 256)] {
            let float = ((by_time - by_seq) as f64 / modulus as f64)
                .round()
                .max(0.0) as i64;
            assert_eq!(laps_by_time(by_time, by_seq, modulus), float);
        }
    }

    /// A frame of group `gi` with counter `seq` at `t_ns`, every column at `value`.
    pub(crate) fn frame(w: &WireFormat, gi: usize, seq: u64, t_ns: i64, value: f64) -> FrameRecord {
        let g = &w.groups[gi];
        let mut d = vec![0u8; g.len];
        g.seq.insert_raw(&mut d, (seq % g.seq_modulus()) as i64);
        for c in &g.columns {
            c.signal.encode(&mut d, c.calibration.invert(value));
        }
        FrameRecord::new(t_ns, g.bus, g.id, &d).expect("fits")
    }

    pub(crate) fn blocks(out: &[Output]) -> Vec<&SampleBlock> {
        out.iter()
            .filter_map(|o| match o {
                Output::Block(b) => Some(b.as_ref()),
                Output::Beacon(_) => None,
            })
            .collect()
    }

    /// A block handed back after publishing is filled again from scratch:
    /// no status bit, sample or header field of its past use shows.
    #[test]
    fn a_recycled_block_starts_clean() {
        let w = wire();
        let period = w.groups[0].period_ns() as i64;
        let start = 1_000_000_000i64;
        let mut a = Assembler::new(w.clone());
        a.set_max_block_span(LIVE_BLOCK_SPAN_NS);
        let mut out = Vec::new();
        // One frame lost after the warm-up: its block says MISSING.
        for k in (0..80u64).filter(|&k| k != 50) {
            a.push(&frame(&w, 0, k, start + k as i64 * period, 50.0), &mut out);
        }
        let mut used = Vec::new();
        for o in out.drain(..) {
            if let Output::Block(b) = o {
                used.push(b.as_ref() as *const SampleBlock);
                a.recycle(b);
            }
        }
        assert!(used.len() >= 2, "{} blocks", used.len());
        for k in 80..160u64 {
            a.push(&frame(&w, 0, k, start + k as i64 * period, 20.0), &mut out);
        }
        // (The block open at the hand-over holds samples of both.)
        let b: Vec<&SampleBlock> = blocks(&out)
            .into_iter()
            .filter(|x| x.t0_ns >= start + 80 * period)
            .collect();
        assert!(b.len() >= 2);
        assert!(
            b.iter().any(|x| used.contains(&(*x as *const SampleBlock))),
            "no block was reused"
        );
        let lsb = w.groups[0].columns[0].signal.factor * w.groups[0].columns[0].calibration.gain;
        for x in &b {
            assert_eq!(
                x.status, [0; MAX_BLOCK_CHANNELS],
                "status of a reused block"
            );
            assert_eq!(x.flags, 0);
            assert_eq!(x.group, w.groups[0].index);
            assert_eq!(x.n_channels as usize, w.groups[0].columns.len());
            for c in 0..x.n_channels as usize {
                assert!(
                    x.column(c)
                        .iter()
                        .all(|&v| ((v as f64) - 20.0).abs() <= lsb / 2.0 + 1e-6),
                    "column {c}: {:?}",
                    x.column(c)
                );
            }
        }
        let seqs: Vec<u64> = b.iter().map(|x| x.seq).collect();
        assert!(seqs.windows(2).all(|p| p[1] == p[0] + 1), "{seqs:?}");
    }

    #[test]
    fn full_blocks_carry_calibrated_samples_in_order() {
        let w = wire();
        let period = w.groups[0].period_ns() as i64;
        let mut a = Assembler::new(w.clone());
        let mut out = Vec::new();
        for k in 0..(BLOCK_CAPACITY as u64 + 10) {
            a.push(
                &frame(&w, 0, k, 1_000_000_000 + k as i64 * period, 50.0),
                &mut out,
            );
        }
        let b = blocks(&out);
        assert_eq!(b.len(), 1);
        assert_eq!(b[0].n_samples as usize, BLOCK_CAPACITY);
        assert_eq!(b[0].t0_ns, 1_000_000_000);
        assert_eq!(b[0].n_channels as usize, w.groups[0].columns.len());
        // 50 kN through the DBC quantisation: within half a count.
        let lsb_kn = w.groups[0].columns[0].signal.factor * w.groups[0].columns[0].calibration.gain;
        assert!(
            b[0].column(0)
                .iter()
                .all(|&v| ((v as f64) - 50.0).abs() <= lsb_kn / 2.0 + 1e-6)
        );
        assert_eq!(b[0].status[0], 0);
    }

    #[test]
    fn lost_frames_become_nan_and_are_counted_across_counter_wraps() {
        let w = wire();
        let period = w.groups[0].period_ns() as i64;
        let mut a = Assembler::new(w.clone());
        let mut out = Vec::new();
        // 0..10, then 300 frames missing (more than one counter lap), then 10 more.
        for k in (0..10).chain(310..320) {
            a.push(&frame(&w, 0, k, k as i64 * period + 1, 20.0), &mut out);
        }
        a.flush(&mut out);
        assert_eq!(a.stats().lost_frames, 300);
        assert_eq!(a.stats().gaps, 1);
        let total: usize = blocks(&out).iter().map(|b| b.n_samples as usize).sum();
        assert_eq!(total, 320, "time stays uniform");
        let nan: usize = blocks(&out)
            .iter()
            .map(|b| b.column(0).iter().filter(|v| v.is_nan()).count())
            .sum();
        assert_eq!(nan, 300);
        assert!(
            blocks(&out)
                .iter()
                .any(|b| b.status[0] & status::MISSING != 0)
        );
    }

    #[test]
    fn duplicates_late_frames_and_unknown_ids_are_counted_not_fatal() {
        let w = wire();
        let period = w.groups[0].period_ns() as i64;
        let mut a = Assembler::new(w.clone());
        let mut out = Vec::new();
        a.push(&frame(&w, 0, 5, 5 * period, 10.0), &mut out);
        a.push(&frame(&w, 0, 5, 5 * period, 10.0), &mut out);
        a.push(&frame(&w, 0, 6, 6 * period, 10.0), &mut out);
        a.push(&frame(&w, 0, 4, 6 * period + 10, 10.0), &mut out);
        let unknown =
            FrameRecord::new(0, 0, CanId::standard(0x7E0).expect("id"), &[1, 2]).expect("f");
        a.push(&unknown, &mut out);
        let short = FrameRecord::new(0, w.groups[0].bus, w.groups[0].id, &[]).expect("f");
        a.push(&short, &mut out);
        // (A timeline's first frames are judged once it starts.)
        a.flush(&mut out);
        let s = a.stats();
        assert_eq!(s.duplicate_frames, 1);
        assert_eq!(s.late_frames, 1);
        assert_eq!(s.unknown_id_frames, 1);
        assert_eq!(s.short_frames, 1);
        assert_eq!(s.decoded_frames, 2);
    }

    #[test]
    fn receive_jitter_does_not_reach_the_sample_times() {
        let w = wire();
        let period = w.groups[0].period_ns() as i64;
        let mut a = Assembler::new(w.clone());
        let mut out = Vec::new();
        // Frames sampled every period from t = 1 s; the first frame of every
        // block arrives 300 µs late (a burst of driver latency).
        for k in 0..(3 * BLOCK_CAPACITY as u64) {
            let late = if k % BLOCK_CAPACITY as u64 == 0 {
                300_000
            } else {
                0
            };
            let t = 1_000_000_000 + k as i64 * period + late;
            a.push(&frame(&w, 0, k, t, 10.0), &mut out);
        }
        let b = blocks(&out);
        assert_eq!(b.len(), 3);
        for (i, blk) in b.iter().enumerate().skip(1) {
            let nominal = 1_000_000_000 + (i * BLOCK_CAPACITY) as i64 * period;
            assert!(
                (blk.t0_ns - nominal).abs() < 50_000,
                "block {i}: {} ns off its sampling instant",
                blk.t0_ns - nominal
            );
        }
        assert_eq!(a.stats().lost_frames, 0);
    }

    #[test]
    fn groups_whose_first_frames_came_late_settle_on_their_earliest_frames() {
        // As on the vcan rig: one sender for three groups that stalled
        // 5 ms after its very first frame (so that one group starts on time
        // and the others late), and then falls behind (up to 24 ms) and
        // catches up, again and again, on time only briefly each time.
        // Every group must settle at its sampling instants, or the rails'
        // crib windows are milliseconds apart (on the rig: 2.4 to 5 ms, and
        // the wheel loads 0.5 % low).
        let w = wire();
        let period = w.groups[0].period_ns() as i64;
        let mut a = Assembler::new(w.clone());
        a.set_max_block_span(LIVE_BLOCK_SPAN_NS);
        let mut out = Vec::new();
        let start = 1_000_000_000i64;
        let phase = |g: usize| g as i64 * 40_000;
        let mut sent = i64::MIN;
        for k in 0..6000u64 {
            // A frame's cost: slower than the frames come for 600 periods,
            // then much faster (catching up).
            let cost = if k % 1000 < 600 { 180_000 } else { 50_000 };
            for g in 0..3 {
                let sampled = start + k as i64 * period + phase(g);
                sent = if k == 0 && g == 1 {
                    sampled + 5_000_000
                } else {
                    sampled.max(sent.saturating_add(cost))
                };
                a.push(&frame(&w, g, k, sent, 10.0), &mut out);
            }
        }
        // Each block's error against its sampling instant, by group and
        // block start (in periods), from the second second on.
        let mut errors: Vec<std::collections::BTreeMap<i64, i64>> = vec![Default::default(); 3];
        for b in blocks(&out) {
            let g = w
                .groups
                .iter()
                .position(|x| x.index == b.group)
                .expect("group");
            let k = ((b.t0_ns - start - phase(g)) as f64 / period as f64).round() as i64;
            if k >= 2000 {
                errors[g].insert(k, b.t0_ns - (start + k * period + phase(g)));
            }
        }
        let worst = errors
            .iter()
            .flat_map(|e| e.values())
            .map(|e| e.abs())
            .max()
            .expect("blocks");
        let mut skew = 0;
        for (k, e0) in &errors[0] {
            for e in &errors[1..] {
                if let Some(x) = e.range(k - 10..=k + 10).next() {
                    skew = skew.max((x.1 - e0).abs());
                }
            }
        }
        assert!(skew < 30_000, "the groups' clocks {skew} ns apart");
        // The clocks follow a late sender forward a little (a converter's
        // crystal may be slow); they must do so together.
        assert!(
            worst < 200_000,
            "blocks up to {worst} ns off their sampling instants"
        );
        assert_eq!(a.stats().lost_frames, 0);
    }

    #[test]
    fn a_stall_right_after_the_first_frame_loses_nothing() {
        // The first frame, then the path stalls for 200 ms (more than a lap
        // of the counter by the receive times) and delivers the rest in a
        // burst, counters running on: a stall, not laps lost.
        let w = wire();
        let period = w.groups[0].period_ns() as i64;
        let mut a = Assembler::new(w.clone());
        let mut out = Vec::new();
        a.push(&frame(&w, 0, 0, 1_000_000_000, 10.0), &mut out);
        for k in 1..600u64 {
            let sampled = 1_000_000_000 + k as i64 * period;
            let t = sampled.max(1_200_000_000 + k as i64 * 5_000);
            a.push(&frame(&w, 0, k, t, 10.0), &mut out);
        }
        a.flush(&mut out);
        assert_eq!(a.stats().lost_frames, 0);
        assert_eq!(a.stats().decoded_frames, 600);
        let n: usize = blocks(&out).iter().map(|b| b.n_samples as usize).sum();
        assert_eq!(n, 600);
    }

    #[test]
    fn blocks_lie_end_to_end_whatever_the_receive_latency() {
        // Receive latency of 0–3 ms (six periods), with stalls that deliver
        // a burst late, as a loaded machine does (frames still arrive in
        // order): each block still starts within a quarter period of where
        // its predecessor's spacing ends, and the clock sits at the earliest
        // receive times.
        let w = wire();
        let period = w.groups[0].period_ns() as i64;
        let mut a = Assembler::new(w.clone());
        let mut out = Vec::new();
        let mut x = 12345u64;
        let mut stall_until = 0i64;
        let mut prev = 0i64;
        let mut min_latency = i64::MAX;
        for k in 0..(20 * BLOCK_CAPACITY as u64) {
            // splitmix64
            x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = x;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            let sampled = 5_000_000_000 + k as i64 * period;
            if k % 700 == 350 {
                stall_until = sampled + 40_000_000;
            }
            let latency = (z % 3_000_000) as i64;
            let t = (sampled + latency).max(stall_until).max(prev);
            prev = t;
            min_latency = min_latency.min(t - sampled);
            a.push(&frame(&w, 0, k, t, 10.0), &mut out);
        }
        let b = blocks(&out);
        assert_eq!(b.len(), 20);
        for pair in b.windows(2) {
            let end = pair[0].t0_ns + i64::from(pair[0].n_samples) * period;
            assert!(
                (pair[1].t0_ns - end).abs() <= period / 4,
                "block {} starts {} ns from its predecessor's end",
                pair[1].seq,
                pair[1].t0_ns - end
            );
        }
        let last = b[b.len() - 1];
        let nominal = 5_000_000_000 + 19 * BLOCK_CAPACITY as i64 * period;
        let lag = last.t0_ns - nominal;
        assert!(
            (min_latency - period / 4..min_latency + 250_000).contains(&lag),
            "{lag} ns from the sampling instant (earliest receive {min_latency} ns after)"
        );
        assert_eq!(a.stats().lost_frames, 0);
        assert_eq!(a.stats().timeline_restarts, 0);
    }

    fn stalled(lost_in_stall: u64) -> (AcquisitionStats, Vec<Output>, i64) {
        let w = wire();
        let period = w.groups[0].period_ns() as i64;
        let mut a = Assembler::new(w.clone());
        let mut out = Vec::new();
        let t0 = 1_000_000_000i64;
        let stall_at = 1000u64;
        let stall_ns = 300_000_000;
        let mut burst_t = t0 + stall_at as i64 * period + stall_ns;
        for k in (0..3000u64).filter(|k| !(stall_at..stall_at + lost_in_stall).contains(k)) {
            let due = t0 + k as i64 * period;
            let t = if k < stall_at {
                due
            } else {
                // 50 µs apart until caught up.
                burst_t = (burst_t + 50_000).max(due);
                burst_t.max(due)
            };
            a.push(&frame(&w, 0, k, t, 5.0), &mut out);
        }
        a.flush(&mut out);
        (a.stats().clone(), out, period)
    }

    #[test]
    fn a_stalled_path_that_delivers_late_in_a_burst_loses_nothing() {
        // The path stalls for 300 ms (more than two laps of the 8-bit
        // counter at 2 kHz), then delivers the queued frames in a burst: the
        // counter says nothing was lost, and nothing is filled in.
        let (s, out, period) = stalled(0);
        assert_eq!(s.lost_frames, 0, "{s:?}");
        assert_eq!(s.delivery_stalls, 1);
        assert_eq!(s.decoded_frames, 3000);
        // A stall that also lost a few frames: the burst after it tells.
        let (s5, _, _) = stalled(5);
        assert_eq!((s5.lost_frames, s5.delivery_stalls), (5, 1), "{s5:?}");
        let b = blocks(&out);
        let total: usize = b.iter().map(|b| b.n_samples as usize).sum();
        assert_eq!(total, 3000);
        assert!(b.iter().all(|b| b.status[0] & status::MISSING == 0));
        for pair in b.windows(2) {
            let end = pair[0].t0_ns + i64::from(pair[0].n_samples) * period;
            assert!((pair[1].t0_ns - end).abs() <= period / 4);
        }
    }

    /// Samples of group `gi` in `out` as (time, value), in order.
    fn samples_of(out: &[Output], gi: usize, w: &WireFormat) -> Vec<(i64, f32)> {
        let period = w.groups[gi].period_ns() as i64;
        let index = w.groups[gi].index;
        blocks(out)
            .into_iter()
            .filter(|b| b.group == index)
            .flat_map(|b| {
                (0..b.n_samples as usize)
                    .map(move |i| (b.t0_ns + i as i64 * period, b.samples[0][i]))
            })
            .collect()
    }

    /// A converter that restarts resumes on a counter that has nothing to do
    /// with its old clock: wherever that counter would put its frames, they
    /// start a new timeline at their own times, and nothing is counted lost.
    #[test]
    fn a_converter_that_restarted_after_a_silence_starts_a_new_timeline() {
        let w = wire();
        let period = w.groups[0].period_ns() as i64;
        let t0 = 3_000_000_000i64;
        // Silences from a few laps to just under the fill limit, and new
        // counters before and after where the old one would have come.
        for (silence_ns, first_seq) in [
            (1_796_000_000i64, 0u64),
            (1_796_000_000, 200),
            (250_000_000, 77),
            (1_000_123_000, 130),
            (40_017_000, 3),
        ] {
            let mut a = Assembler::new(w.clone());
            let mut out = Vec::new();
            for k in 0..2000u64 {
                a.push(&frame(&w, 0, k, t0 + k as i64 * period, 1.0), &mut out);
            }
            let resumed = t0 + 1999 * period + silence_ns;
            for j in 0..2000u64 {
                a.push(
                    &frame(&w, 0, first_seq + j, resumed + j as i64 * period, 2.0),
                    &mut out,
                );
            }
            a.flush(&mut out);
            let case = format!("silence {silence_ns} ns, counter {first_seq}");
            let s = a.stats();
            assert_eq!(s.timeline_restarts, 1, "{case}: {s:?}");
            assert_eq!(s.lost_frames, 0, "{case}: {s:?}");
            assert_eq!(s.decoded_frames, 4000, "{case}: {s:?}");
            let after: Vec<(i64, f32)> = samples_of(&out, 0, &w)
                .into_iter()
                .filter(|x| x.1 > 1.5)
                .collect();
            assert_eq!(after.len(), 2000, "{case}");
            for (j, (t, _)) in after.iter().enumerate() {
                assert_eq!(*t, resumed + j as i64 * period, "{case}: sample {j}");
            }
        }
    }

    /// A converter that ran on through a bus outage keeps its timeline: the
    /// frames after it come where the counter (and the laps the receive
    /// times tell) put them, late by the path's latency at most.
    #[test]
    fn frames_lost_while_the_converter_ran_on_are_counted_whatever_the_latency() {
        let w = wire();
        let period = w.groups[0].period_ns() as i64;
        let t0 = 3_000_000_000i64;
        for lost in [5u64, 120, 3000] {
            let mut a = Assembler::new(w.clone());
            let mut out = Vec::new();
            let mut n = 0u64;
            for k in (0..2000u64).chain(2000 + lost..4000 + lost) {
                // Up to 300 us of latency, the same sequence every run.
                let latency = (k * 7919 % 13) as i64 * 25_000;
                a.push(
                    &frame(&w, 0, k, t0 + k as i64 * period + latency, 1.0),
                    &mut out,
                );
                n += 1;
            }
            a.flush(&mut out);
            let s = a.stats();
            assert_eq!(s.timeline_restarts, 0, "{lost} lost: {s:?}");
            assert_eq!(s.lost_frames, lost, "{lost} lost: {s:?}");
            assert_eq!(s.decoded_frames, n);
            let all = samples_of(&out, 0, &w);
            assert_eq!(all.len() as u64, n + lost);
            // One timeline throughout, within a quarter period of the truth.
            for (k, (t, _)) in all.iter().enumerate() {
                let truth = t0 + k as i64 * period;
                assert!(
                    (t - truth).abs() <= period / 4,
                    "{lost} lost: sample {k} at {t}, sampled at {truth}"
                );
            }
        }
    }

    /// The 10 Hz ambient thermometer's counter laps in 25.6 s: one that
    /// restarted 2 s after its last frame, on a counter behind the old one,
    /// is not taken for frames from the past.
    #[test]
    fn a_slow_converter_restarted_on_an_earlier_counter_is_not_dropped_as_late() {
        let w = wire();
        let gi = w
            .groups
            .iter()
            .position(|g| g.period_ns() == 100_000_000)
            .expect("the reference site has a 10 Hz group");
        let period = w.groups[gi].period_ns() as i64;
        let t0 = 3_000_000_000i64;
        let mut a = Assembler::new(w.clone());
        let mut out = Vec::new();
        for k in 0..119u64 {
            a.push(&frame(&w, gi, k, t0 + k as i64 * period, 20.0), &mut out);
        }
        let resumed = t0 + 118 * period + 1_852_000_000;
        for j in 0..100u64 {
            a.push(
                &frame(&w, gi, j, resumed + j as i64 * period, 21.0),
                &mut out,
            );
        }
        a.flush(&mut out);
        let s = a.stats();
        assert_eq!(
            (s.late_frames, s.lost_frames, s.timeline_restarts),
            (0, 0, 1),
            "{s:?}"
        );
        let after: Vec<i64> = samples_of(&out, gi, &w)
            .into_iter()
            .filter(|x| x.1 > 20.5)
            .map(|x| x.0)
            .collect();
        assert_eq!(after.len(), 100);
        assert_eq!(after[0], resumed);
    }

    #[test]
    fn laps_lost_on_the_bus_are_still_filled_when_frames_resume_at_their_pace() {
        let w = wire();
        let period = w.groups[0].period_ns() as i64;
        let mut a = Assembler::new(w.clone());
        let mut out = Vec::new();
        // 600 frames (two laps and more) lost; the rest arrives on time.
        for k in (0..100u64).chain(700..800) {
            a.push(
                &frame(&w, 0, k, 7_000_000_000 + k as i64 * period, 5.0),
                &mut out,
            );
        }
        a.flush(&mut out);
        assert_eq!(a.stats().lost_frames, 600);
        assert_eq!(a.stats().delivery_stalls, 0);
        let total: usize = blocks(&out).iter().map(|b| b.n_samples as usize).sum();
        assert_eq!(total, 800);
    }

    #[test]
    fn a_receive_clock_stepped_back_starts_a_new_timeline() {
        let w = wire();
        let period = w.groups[0].period_ns() as i64;
        let mut a = Assembler::new(w.clone());
        let mut out = Vec::new();
        for k in 0..10u64 {
            a.push(
                &frame(&w, 0, k, 10_000_000_000 + k as i64 * period, 1.0),
                &mut out,
            );
        }
        // The wall clock is stepped back 5 s (NTP); the counter runs on.
        for k in 10..20u64 {
            a.push(
                &frame(&w, 0, k, 5_000_000_000 + k as i64 * period, 1.0),
                &mut out,
            );
        }
        a.flush(&mut out);
        let b = blocks(&out);
        assert_eq!(a.stats().timeline_restarts, 1);
        assert_eq!(b.len(), 2);
        assert_eq!(b[1].t0_ns, 5_000_000_000 + 10 * period);
        assert_eq!((b[0].n_samples, b[1].n_samples), (10, 10));
    }

    #[test]
    fn end_of_stream_flushes_and_marks() {
        let w = wire();
        let mut a = Assembler::new(w.clone());
        let mut out = Vec::new();
        a.push(&frame(&w, 1, 0, 1000, 1.0), &mut out);
        a.finish(&mut out);
        let b = blocks(&out);
        assert_eq!(b.len(), 2);
        assert_eq!(b[0].n_samples, 1);
        assert!(b[1].is_end_of_stream());
        assert!(b[1].seq > b[0].seq);
    }

    #[test]
    fn beacon_frames_decode_to_train_ids() {
        let w = wire();
        let spec = w.beacon.clone().expect("beacon");
        let mut d = vec![0u8; spec.len];
        spec.operator.insert_raw(&mut d, 3);
        spec.train_number.insert_raw(&mut d, 1234);
        spec.suffix.insert_raw(&mut d, b'M' as i64);
        spec.operation_number.insert_raw(&mut d, 56);
        let mut a = Assembler::new(w);
        let mut out = Vec::new();
        a.push(
            &FrameRecord::new(7, spec.bus, spec.id, &d).expect("f"),
            &mut out,
        );
        match out.as_slice() {
            [Output::Beacon(b)] => {
                assert_eq!(b.train.train_number_text().as_deref(), Some("1234M"));
                assert_eq!(b.train.operator, 3);
                assert_eq!(b.train.operation_number, 56);
                assert_eq!(b.t_ns, 7);
            }
            other => panic!("expected one beacon, got {other:?}"),
        }
    }
}
