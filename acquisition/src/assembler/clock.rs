//! Each group's sample clock, which follows the converter's from the
//! receive times, and the warm-up that starts a timeline.

use wayside_types::payload::MAX_BLOCK_CHANNELS;

use super::blocks::close;
use super::gaps::{Held, counter_delta};
use super::{Assembler, Output};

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

/// A sample of a timeline's warm-up, with what `push_sample` takes.
#[derive(Debug, Clone, Copy)]
pub(super) struct Warm {
    pub(super) t_ns: i64,
    pub(super) seq: Option<u64>,
    pub(super) values: [f32; MAX_BLOCK_CHANNELS],
    pub(super) sat: u8,
    pub(super) no_laps: bool,
}

impl Assembler {
    /// Holds one of a timeline's first frames; once there are enough (or
    /// the first is old enough), starts the timeline.
    pub(super) fn warm_up(&mut self, gi: usize, w: Warm, out: &mut Vec<Output>) -> bool {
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

    pub(super) fn end_all_warm_ups(&mut self, now_ns: Option<i64>, out: &mut Vec<Output>) {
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

    /// The time of group `gi`'s sample received at `t_ns`, on the group's
    /// clock; `restarted`: its timeline has just restarted.
    pub(super) fn sample_time(
        &mut self,
        gi: usize,
        t_ns: i64,
        restarted: bool,
        out: &mut Vec<Output>,
    ) -> i64 {
        let state = &mut self.groups[gi];
        let period = state.meta.period_ns;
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
        t_sample
    }
}

#[cfg(test)]
mod tests;
