//! The sequence counter: lost, duplicate and late frames, gaps of whole
//! counter laps, and the frames held after a gap until the ones that follow
//! tell whether it was a delivery stall, a loss or a converter's restart.

use wayside_types::payload::MAX_BLOCK_CHANNELS;

use super::blocks::{GroupState, close};
use super::{Assembler, MAX_FILL_NS, Output};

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
pub(super) enum Hold {
    /// Whole counter laps by the receive times: a delivery stall (the
    /// frames come in a burst) or a loss (they come at their pace).
    Laps,
    /// Frames lost by the counter, and the frame after them came away from
    /// where the counter puts it: a moment's latency, or a converter that
    /// restarted (see `COUNTER_CLOCK_DIVISOR`).
    Counted,
}

/// How many counts `seq` is ahead of `last` on a counter of `modulus`
/// values (its laps folded away).
pub(super) fn counter_delta(seq: u64, last: u64, modulus: u64) -> u64 {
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
pub(super) struct Held {
    pub(super) t_ns: i64,
    pub(super) seq: u64,
    pub(super) values: [f32; MAX_BLOCK_CHANNELS],
    pub(super) sat: u8,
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

impl Assembler {
    /// Takes a frame that may follow a gap of whole counter laps: a stall
    /// (nothing lost), a loss, or held until the next frames tell.
    pub(super) fn take_after_gap(
        &mut self,
        gi: usize,
        sample: Held,
        out: &mut Vec<Output>,
    ) -> bool {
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
    /// with whole laps by the receive times if `laps` (as `missing_before`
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
    pub(super) fn resolve_held(
        &mut self,
        gi: usize,
        now_ns: i64,
        force: bool,
        out: &mut Vec<Output>,
    ) {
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

    pub(super) fn resolve_all_held(&mut self, now_ns: Option<i64>, out: &mut Vec<Output>) {
        for gi in 0..self.groups.len() {
            match now_ns {
                Some(t) => self.resolve_held(gi, t, false, out),
                None => self.resolve_held(gi, 0, true, out),
            }
        }
    }

    /// How many samples are missing before group `gi`'s sample received
    /// at `t_ns` with counter `seq`, and whether its timeline restarts
    /// instead (a gap longer than `MAX_FILL_NS`: the open block is closed).
    /// `None` for a duplicate or a late arrival (counted). `no_laps`: a gap
    /// is known to be a delivery stall, whatever the receive times say.
    pub(super) fn missing_before(
        &mut self,
        gi: usize,
        t_ns: i64,
        seq: Option<u64>,
        no_laps: bool,
        out: &mut Vec<Output>,
    ) -> Option<(i64, bool)> {
        let state = &mut self.groups[gi];
        if !state.started {
            return Some((0, false));
        }
        let period = state.meta.period_ns;
        // Gaps are told by receive time against receive time (the
        // sample clock may sit a little ahead of a late frame).
        let dt = t_ns.saturating_sub(state.last_rx_ns);
        match step(state, seq, dt) {
            Step::Duplicate => {
                self.stats.duplicate_frames += 1;
                None
            }
            Step::Late => {
                self.stats.late_frames += 1;
                None
            }
            Step::Ahead { .. } if !(0..=MAX_FILL_NS).contains(&dt) => {
                close(state, &mut self.blocks, &mut self.stats, out);
                state.block.t0_ns = t_ns;
                state.started = false;
                self.stats.timeline_restarts += 1;
                self.stats.gaps += 1;
                Some((0, true))
            }
            // The counter wraps; the timestamps say how many laps.
            Step::Ahead {
                by_seq: Some((by_seq, modulus)),
            } => {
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
                Some((by_seq + laps * modulus as i64, false))
            }
            Step::Ahead { by_seq: None } => Some(((rounded_div(dt, period) - 1).max(0), false)),
        }
    }
}

/// What a sample is against its group's previous one.
enum Step {
    Duplicate,
    Late,
    /// Forward; with a counter, how many it says are missing (and its modulus).
    Ahead {
        by_seq: Option<(i64, u64)>,
    },
}

/// What a sample received `dt` after its group's previous one, with
/// counter `seq`, is.
fn step(state: &GroupState, seq: Option<u64>, dt: i64) -> Step {
    let period = state.meta.period_ns;
    match (seq, state.last_seq, state.meta.seq_modulus) {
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
    }
}

#[cfg(test)]
mod tests;
