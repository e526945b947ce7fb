//! Each group's blocks: appending samples (and the NaN of lost ones),
//! closing a block when full, when it spans long enough or when its group
//! goes quiet, and flushing them all at the end.

use std::time::Instant;

use wayside_types::config::Calibration;
use wayside_types::payload::{
    BLOCK_CAPACITY, MAX_BLOCK_CHANNELS, SampleBlock, block_flags, status,
};

use super::clock::Warm;
use super::gaps::{Held, Hold};
use super::{AcquisitionStats, Assembler, MAX_BLOCK_SPAN_NS, Output};

/// How often (receive time) the assembler looks for groups that went quiet.
const QUIET_CHECK_NS: i64 = 5_000_000;

/// Blocks kept for reuse, at most.
pub(super) const MAX_SPARE_BLOCKS: usize = 64;

/// What the block builder needs to know about a group, CAN or IIO.
#[derive(Debug, Clone)]
pub(super) struct GroupMeta {
    pub(super) index: u16,
    pub(super) period_ns: i64,
    pub(super) channels: Vec<u16>,
    pub(super) calibrations: Vec<Calibration>,
    /// Modulus of the frames' sequence counter (`None`: lost samples are
    /// told by the timestamps alone, as for IIO scans).
    pub(super) seq_modulus: Option<u64>,
}

#[derive(Debug)]
pub(super) struct GroupState {
    pub(super) meta: GroupMeta,
    pub(super) block: Box<SampleBlock>,
    /// The previous sample: its counter (CAN) and its time.
    pub(super) last_seq: Option<u64>,
    pub(super) started: bool,
    pub(super) last_t_ns: i64,
    /// Where the previous block's uniform spacing puts the open block's
    /// start (`None` at the start of a timeline).
    pub(super) expected_t0: Option<i64>,
    /// How far the clock is known to run ahead of the converter's: the
    /// largest amount a receive time came before it, less what the clock
    /// has since moved back. The clock moves back at a bounded rate (see
    /// `Assembler::sample_time`); remembering the rest keeps it moving back
    /// after the one early frame, so that every group of the site settles
    /// at its earliest receive times within a second or so, whatever the
    /// latency of the frames that follow. (Without it a group settled only
    /// as far as the frames that each came early by more than its clock,
    /// and groups whose first frames came late by different amounts kept
    /// their skew: 2.4 to 5 ms between the rails on the vcan rig.)
    pub(super) ahead_ns: i64,
    /// The first frames of a timeline, until its start is known (see
    /// `WARMUP_FRAMES`).
    pub(super) warmup: Vec<Warm>,
    /// While the warm-up frames are taken: the first one's sample time,
    /// then the samples follow at the nominal period.
    pub(super) pinned: Option<i64>,
    pub(super) replaying: bool,
    /// Receive time of the previous sample.
    pub(super) last_rx_ns: i64,
    /// Frames held back after a gap (see `Assembler::resolve_held`), and why.
    pub(super) held: Vec<Held>,
    pub(super) hold: Hold,
}

/// What closing a block needs besides its group.
#[derive(Debug)]
pub(super) struct Blocks {
    pub(super) next_seq: u64,
    pub(super) clock: Instant,
    /// Published blocks handed back ([`Assembler::recycle`]), for the next
    /// ones: a live site closes 600 blocks a second, each 4 KB.
    pub(super) spare: Vec<Box<SampleBlock>>,
}

impl Assembler {
    /// Appends `missing` lost samples (NaN) to group `gi`'s blocks.
    pub(super) fn fill_missing(&mut self, gi: usize, missing: i64, out: &mut Vec<Output>) {
        self.stats.gaps += 1;
        self.stats.lost_frames += missing as u64;
        for _ in 0..missing {
            let state = &mut self.groups[gi];
            let period = state.meta.period_ns;
            append(state, None, period);
            if state.block.n_samples as usize == BLOCK_CAPACITY {
                close(state, &mut self.blocks, &mut self.stats, out);
            }
        }
    }

    /// Appends a sample received at `t_ns` to group `gi`'s open block at
    /// `t_sample` (the block's start moves with it), closing the block
    /// once full or spanning long enough.
    #[allow(clippy::too_many_arguments)] // one sample's fields and where it goes
    pub(super) fn append_sample(
        &mut self,
        gi: usize,
        t_ns: i64,
        seq: Option<u64>,
        t_sample: i64,
        values: &[f32; MAX_BLOCK_CHANNELS],
        sat: u8,
        out: &mut Vec<Output>,
    ) {
        let state = &mut self.groups[gi];
        let period = state.meta.period_ns;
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
    }

    /// Closes the open block of every group that has received nothing for
    /// four of its sample periods (at least a block span) by `now_ns`: a
    /// bus that went down while another talks must not hold its last
    /// samples back until it returns, perhaps with the next train, when
    /// they would arrive out of their time.
    pub(super) fn close_quiet_groups(&mut self, now_ns: i64, out: &mut Vec<Output>) {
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

/// An empty block of a group: a recycled one if there is one.
pub(super) fn new_block(g: &GroupMeta, spare: &mut Vec<Box<SampleBlock>>) -> Box<SampleBlock> {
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

/// Publishes the group's open block, if it holds samples, and opens a
/// fresh one.
pub(super) fn close(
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
