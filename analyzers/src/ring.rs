//! The sample rings: every channel the analysers read, the last two minutes
//! of it, for the windows a wheel's measures ask for by detector time.

use std::collections::VecDeque;

/// Samples kept per channel, seconds (covers the slowest axle of a long
/// train, plus the quiet window before it).
const RING_SECONDS: f64 = 120.0;

/// One channel's recent samples, each at the time its block gave it.
///
/// The detector times a sample by its block (`t0_ns + i * period`), and a
/// live source's blocks are not exactly end to end: the acquisition clock
/// follows the receive times, so a block may start a fraction of a period
/// from where its predecessor's spacing puts it. The ring keeps every
/// block's own start, so that a window asked for by a detector time holds
/// the samples the detector saw at those times. (Laying the blocks end to
/// end instead let the two drift apart by up to half a period, which moves
/// a wheel's flat-top window by as much.)
#[derive(Debug, Clone)]
pub(crate) struct Ring {
    period_ns: i64,
    /// Samples, oldest first; `data[0]` has the running index `first`.
    data: VecDeque<f32>,
    first: u64,
    /// Where the blocks start: (running index, time), oldest first. The
    /// first segment may start before `first` (its head was dropped).
    segments: VecDeque<(u64, i64)>,
    capacity: usize,
}

impl Ring {
    pub(crate) fn new(period_ns: i64) -> Ring {
        let capacity = (RING_SECONDS * 1e9 / period_ns.max(1) as f64) as usize;
        Ring {
            period_ns,
            data: VecDeque::with_capacity(capacity.min(1 << 20)),
            first: 0,
            segments: VecDeque::new(),
            capacity,
        }
    }

    /// Running index just after the newest sample.
    fn end_index(&self) -> u64 {
        self.first + self.data.len() as u64
    }

    pub(crate) fn period_ns(&self) -> i64 {
        self.period_ns
    }

    pub(crate) fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Time just after the newest sample.
    pub(crate) fn end_t(&self) -> i64 {
        match self.segments.back() {
            Some(&(i, t)) => t + (self.end_index() - i) as i64 * self.period_ns,
            None => 0,
        }
    }

    pub(crate) fn push_block(&mut self, t0: i64, values: &[f32]) {
        let mut values = values;
        let mut t0 = t0;
        if self.data.is_empty() {
            self.segments.clear();
        } else {
            let gap = (t0 - self.end_t()) as f64 / self.period_ns as f64;
            let gap = gap.round() as i64;
            if gap < 0 && -gap < values.len() as i64 && -gap <= 4 {
                // A block that overlaps the previous one by a sample or two
                // (receive-time jitter on a live bus): the samples already
                // held are kept, the rest appended.
                values = &values[(-gap) as usize..];
                t0 += -gap * self.period_ns;
            } else if !(0..=(self.capacity as i64)).contains(&gap) {
                // Timeline restart: start afresh.
                self.first = self.end_index();
                self.data.clear();
                self.segments.clear();
            } else {
                for _ in 0..gap {
                    self.data.push_back(f32::NAN);
                }
            }
        }
        if values.is_empty() {
            return;
        }
        self.segments.push_back((self.end_index(), t0));
        self.data.extend(values.iter().copied());
        while self.data.len() > self.capacity {
            self.data.pop_front();
            self.first += 1;
        }
        while self.segments.len() > 1 && self.segments[1].0 <= self.first {
            self.segments.pop_front();
        }
    }

    /// Finite samples with times in `[from, to]`, with their times.
    pub(crate) fn window_t(&self, from: i64, to: i64) -> Vec<(i64, f64)> {
        let mut out = Vec::new();
        if self.data.is_empty() || to < from {
            return out;
        }
        let p = self.period_ns;
        // The segment holding `from`; blocks start at most a fraction of a
        // period out of order, so one segment earlier is enough.
        let k0 = self
            .segments
            .partition_point(|&(_, t)| t <= from)
            .saturating_sub(2);
        let mut next = self.first;
        for k in k0..self.segments.len() {
            let (s, t) = self.segments[k];
            if t > to {
                break;
            }
            let e = self
                .segments
                .get(k + 1)
                .map_or(self.end_index(), |&(i, _)| i);
            let lo = s as i64 + (from - t).div_euclid(p) + i64::from((from - t).rem_euclid(p) != 0);
            let hi = s as i64 + (to - t).div_euclid(p);
            let lo = lo.max(s.max(next) as i64);
            let hi = hi.min(e as i64 - 1);
            for i in lo..=hi {
                let v = self.data[(i as u64 - self.first) as usize];
                if v.is_finite() {
                    out.push((t + (i - s as i64) * p, f64::from(v)));
                }
            }
            next = next.max(e);
        }
        out
    }

    /// Finite samples with times in `[from, to]`.
    pub(crate) fn window(&self, from: i64, to: i64) -> Vec<f64> {
        self.window_t(from, to).into_iter().map(|s| s.1).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ring_windows_by_time() {
        let mut r = Ring::new(1000);
        r.push_block(10_000, &[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(r.window(11_000, 12_000), vec![2.0, 3.0]);
        // A gap of two samples is filled with NaN and skipped.
        r.push_block(16_000, &[7.0]);
        assert_eq!(r.window(13_000, 16_000), vec![4.0, 7.0]);
        assert_eq!(r.end_t(), 17_000);
        // A one-sample overlap keeps the ring (live receive jitter).
        r.push_block(16_000, &[7.0, 8.0]);
        assert_eq!(r.window(13_000, 17_000), vec![4.0, 7.0, 8.0]);
        assert_eq!(r.end_t(), 18_000);
        // A jump back in time starts afresh.
        r.push_block(1_000, &[1.0]);
        assert_eq!(r.end_t(), 2_000);
    }

    #[test]
    fn ring_samples_keep_the_times_their_blocks_gave_them() {
        // A live clock moves each block a little (here 300 of a 1000 ns
        // period, then back): the detector timed the samples by their
        // blocks, and so must the windows.
        let mut r = Ring::new(1000);
        r.push_block(10_000, &[1.0, 2.0, 3.0]);
        r.push_block(13_300, &[4.0, 5.0, 6.0]);
        r.push_block(16_600, &[7.0, 8.0]);
        r.push_block(18_200, &[9.0]);
        let times: Vec<i64> = r.window_t(0, 100_000).iter().map(|s| s.0).collect();
        assert_eq!(
            times,
            [
                10_000, 11_000, 12_000, 13_300, 14_300, 15_300, 16_600, 17_600, 18_200
            ]
        );
        assert_eq!(r.window(13_100, 15_300), vec![4.0, 5.0, 6.0]);
        assert_eq!(r.window(15_400, 16_599), Vec::<f64>::new());
        assert_eq!(r.end_t(), 19_200);
        // Old samples drop out with their blocks' times.
        let mut small = Ring::new(1000);
        small.capacity = 4;
        for k in 0..10 {
            small.push_block(k * 2_100, &[k as f32, k as f32 + 0.5]);
        }
        assert_eq!(small.window_t(0, 100_000).len(), 4);
        assert_eq!(small.window_t(0, 100_000)[0], (16_800, 8.0));
        assert_eq!(small.end_t(), 20_900);
    }
}
