//! The vertical crib bridges as wheel sensors: each channel's comparator
//! and zero, its pulses' times, and which way each wheel crossed its crib.

use wayside_types::config::{ChannelKind, SiteConfig};
use wayside_types::payload::SampleBlock;

mod direction;

/// Pulses a channel may lag the others before it is treated as not working.
const LAG_LIMIT: usize = 3;
/// The signal must stay below the switch-off level this long to end a pulse.
const OFF_DEBOUNCE_NS: i64 = 5_000_000;
/// The centre time of a pulse whose timing is not trusted.
pub(super) const NO_TIME: i64 = i64::MIN;
/// A wheel in a crib this long means the train is standing.
const STANDING_NS: i64 = 2_000_000_000;
/// A bridge silent this long while others report is left out of the time
/// horizon (see `Cribs::horizon`).
const SILENT_NS: i64 = 2_000_000_000;

#[derive(Debug, Clone)]
pub(super) struct ChannelState {
    rail: Option<wayside_types::Rail>,
    pub(super) station: usize,
    pub(super) zero: f64,
    pub(super) zero_init: bool,
    on: bool,
    last_value: f64,
    last_t: i64,
    t_up: i64,
    t_down: i64,
    /// Centre times of the forward crossings of the current pass, by axle.
    pulses: Vec<i64>,
    /// Net axles past this crib in the initial direction of travel.
    pos: i64,
    /// The zero when the channel first reported, and the quiet-time mean
    /// square of the zero-corrected signal (noise).
    pub(super) zero_start: f64,
    pub(super) noise_ms: f64,
    /// When the signal last dropped below the switch-off level (debounce).
    below_since: Option<i64>,
    /// Samples were missing while the wheel was in the crib: the pulse counts,
    /// but its timing is not trusted.
    damaged: bool,
    last_off_t: i64,
    pub(super) latest_t: i64,
}

/// A completed pulse whose direction is not known yet (a wheel that stood in a crib).
#[derive(Debug, Clone, Copy)]
pub(super) struct PendingPulse {
    channel: usize,
    station: usize,
    t_up: i64,
    t_down: i64,
    damaged: bool,
}

/// What a sample did to its channel's pulse.
#[derive(Debug)]
pub(super) enum Edge {
    None,
    /// A wheel came into the crib.
    Rose,
    /// The wheel left.
    Fell(PendingPulse),
    /// The samples stopped while a wheel was in the crib and resumed low:
    /// the wheel left unseen.
    CutByGap(PendingPulse),
}

/// The pass's axle count by the cribs (see `Cribs::axle_count`).
#[derive(Debug)]
pub(super) struct AxleCount {
    pub(super) n: usize,
    /// The working channels did not all count the same.
    pub(super) disagreement: bool,
    /// The working channels that counted no more than `n`.
    pub(super) agreeing: Vec<usize>,
}

/// The vertical crib bridges of every station.
#[derive(Debug)]
pub(super) struct Cribs {
    pub(super) stations_x: Vec<f64>,
    pub(super) channels: Vec<ChannelState>,
    /// Site channel index → position in `channels`.
    pub(super) lookup: Vec<Option<usize>>,
    on_kn: f64,
    off_kn: f64,
    tau_s: f64,
    /// Time of the first sample of any bridge.
    first_t: Option<i64>,
}

impl Cribs {
    pub(super) fn new(site: &SiteConfig) -> Cribs {
        let mut channels = Vec::new();
        let mut lookup = vec![None; site.channels.len()];
        for (si, st) in site.stations.iter().enumerate() {
            for &ci in &st.channels {
                if site.channel(ci).map(|c| c.kind) == Some(ChannelKind::VerticalBridge) {
                    lookup[ci.as_usize()] = Some(channels.len());
                    channels.push(ChannelState {
                        rail: site.channel(ci).and_then(|c| c.rail),
                        station: si,
                        zero: 0.0,
                        zero_init: false,
                        on: false,
                        last_value: 0.0,
                        last_t: 0,
                        t_up: 0,
                        t_down: 0,
                        pulses: Vec::new(),
                        pos: 0,
                        below_since: None,
                        zero_start: f64::NAN,
                        noise_ms: f64::NAN,
                        damaged: false,
                        last_off_t: i64::MIN,
                        latest_t: i64::MIN,
                    });
                }
            }
        }
        let d = &site.detection;
        Cribs {
            stations_x: site.stations.iter().map(|s| s.position_m).collect(),
            channels,
            lookup,
            on_kn: d.wheel_on_kn,
            off_kn: d.wheel_off_kn,
            tau_s: d.zero_tracking_tau_s,
            first_t: None,
        }
    }

    /// The block's columns that are bridges, as (column, channel).
    pub(super) fn columns(&self, block: &SampleBlock) -> Vec<(usize, usize)> {
        (0..block.n_channels as usize)
            .filter_map(|col| {
                self.lookup
                    .get(block.channels[col] as usize)
                    .copied()
                    .flatten()
                    .map(|ci| (col, ci))
            })
            .collect()
    }

    /// One sample of channel `ci`; `no_pass`: no train is on the site (the
    /// zero is tracked only then).
    pub(super) fn sample(
        &mut self,
        ci: usize,
        t: i64,
        v: f64,
        period_ns: u64,
        no_pass: bool,
    ) -> Edge {
        self.first_t.get_or_insert(t);
        let ch = &mut self.channels[ci];
        ch.latest_t = t;
        if !v.is_finite() {
            if ch.on {
                ch.damaged = true;
            }
            return Edge::None;
        }
        if !ch.zero_init {
            ch.zero = v;
            ch.zero_start = v;
            ch.noise_ms = 0.0;
            ch.zero_init = true;
        }
        let x = v - ch.zero;
        let mut started = false;
        if !ch.on {
            if x > self.on_kn {
                ch.on = true;
                // A rise right after missing samples has no trustworthy edge.
                ch.damaged = t - ch.last_t > 2 * period_ns as i64;
                ch.t_up = interpolate(ch.last_t, ch.last_value, t, x, self.on_kn);
                ch.t_down = t;
                started = true;
            } else if no_pass && x.abs() < self.off_kn {
                // Quiet: track the zero (never while a train is on the site,
                // where a standing wheel may hold a crib).
                let alpha = (period_ns as f64 * 1e-9 / self.tau_s).min(1.0);
                ch.zero += alpha * x;
                ch.noise_ms += alpha * (x * x - ch.noise_ms);
            }
        } else if x < self.off_kn && t - ch.last_t > OFF_DEBOUNCE_NS {
            // The samples stopped while a wheel was in the crib (its bus went
            // down) and resume low: the wheel left unseen, after the last
            // sample before the gap. Ending the pulse now, at the resumption,
            // would date the site's last activity to whenever the bus came
            // back, possibly the next train, which then ran into this pass.
            let left_by = ch.last_t;
            return Edge::CutByGap(self.end_pulse(ci, t, x, left_by, left_by, true));
        } else {
            if ch.last_value > self.on_kn && x <= self.on_kn {
                ch.t_down = interpolate(ch.last_t, ch.last_value, t, x, self.on_kn);
            }
            if x < self.off_kn {
                // The wheel has left only once the signal stays low: a flat's
                // impact can unload the wheel for a millisecond mid-crib.
                let since = *ch.below_since.get_or_insert(t);
                if t - since >= OFF_DEBOUNCE_NS {
                    return Edge::Fell(self.end_pulse(ci, t, x, since, t, false));
                }
            } else {
                ch.below_since = None;
            }
        }
        ch.last_value = x;
        ch.last_t = t;
        if started { Edge::Rose } else { Edge::None }
    }

    /// Ends channel `ci`'s pulse at sample (`t`, `x`): the wheel left at
    /// `left_t` (the pulse's down time if no fall was seen) and the site's
    /// activity is dated `off_t`; `damaged` forces the timing untrusted.
    fn end_pulse(
        &mut self,
        ci: usize,
        t: i64,
        x: f64,
        left_t: i64,
        off_t: i64,
        damaged: bool,
    ) -> PendingPulse {
        let ch = &mut self.channels[ci];
        ch.on = false;
        ch.below_since = None;
        if ch.t_down < ch.t_up {
            ch.t_down = left_t;
        }
        ch.last_off_t = off_t;
        let damaged = std::mem::take(&mut ch.damaged) || damaged;
        ch.last_value = x;
        ch.last_t = t;
        PendingPulse {
            channel: ci,
            station: ch.station,
            t_up: ch.t_up,
            t_down: ch.t_down,
            damaged,
        }
    }

    /// Whether a wheel is in any crib.
    pub(super) fn any_on(&self) -> bool {
        self.channels.iter().any(|c| c.on)
    }

    /// When a wheel last left a crib (`i64::MIN`: none has yet).
    pub(super) fn last_off(&self) -> i64 {
        self.channels
            .iter()
            .map(|c| c.last_off_t)
            .max()
            .unwrap_or(i64::MIN)
    }

    /// The pulses channel `i` has counted in this pass.
    pub(super) fn pulses(&self, i: usize) -> usize {
        self.channels[i].pulses.len()
    }

    /// Whether every channel of `live` has counted `n` pulses.
    pub(super) fn all_counted(&self, live: &[usize], n: usize) -> bool {
        live.iter().all(|&i| self.channels[i].pulses.len() == n)
    }

    /// Whether every crib of `live` has seen the same net number of axles
    /// (none stands between stations).
    pub(super) fn balanced(&self, live: &[usize]) -> bool {
        live.windows(2)
            .all(|w| self.channels[w[0]].pos == self.channels[w[1]].pos)
    }

    /// Forgets the pulses of the previous pass (of every channel, or of
    /// those with no wheel in the crib: a new train's first wheel is one).
    pub(super) fn forget_pulses(&mut self, keep_wheels_on: bool) {
        for ch in &mut self.channels {
            if !(keep_wheels_on && ch.on) {
                ch.pulses.clear();
                ch.pos = 0;
            }
        }
    }

    /// The time up to which every talking bridge has reported. A bridge
    /// that has said nothing for [`SILENT_NS`] while others talk (its bus
    /// is silent, its converter dead) is left out, so that a silent bus
    /// neither holds a pass open for ever nor stops the health reports
    /// that show it.
    pub(super) fn horizon(&self) -> i64 {
        let newest = self
            .channels
            .iter()
            .map(|c| c.latest_t)
            .max()
            .unwrap_or(i64::MIN);
        if newest == i64::MIN {
            return i64::MIN;
        }
        let talking = self
            .channels
            .iter()
            .map(|c| c.latest_t)
            .filter(|&t| t != i64::MIN && newest - t <= SILENT_NS)
            .min();
        // Until a silent bridge has been quiet that long, wait for it.
        let waiting = self
            .channels
            .iter()
            .any(|c| c.latest_t == i64::MIN || newest - c.latest_t > SILENT_NS)
            && self.first_t.is_none_or(|f| newest - f <= SILENT_NS);
        if waiting {
            return i64::MIN;
        }
        talking.unwrap_or(newest)
    }

    /// Whether a channel is keeping up with the others (not dead or noisy).
    fn is_live(&self, i: usize) -> bool {
        let max = self
            .channels
            .iter()
            .map(|c| c.pulses.len())
            .max()
            .unwrap_or(0);
        self.channels[i].pulses.len() + LAG_LIMIT >= max
    }

    /// Channels that are working (have seen pulses in this pass).
    pub(super) fn live_channels(&self) -> Vec<usize> {
        let max = self
            .channels
            .iter()
            .map(|c| c.pulses.len())
            .max()
            .unwrap_or(0);
        if max == 0 {
            return Vec::new();
        }
        // A channel far behind the others is dead or noisy; it does not hold
        // up the rest. (Stations are closer together than three axles can be,
        // so a working channel is never more than two pulses behind.)
        (0..self.channels.len())
            .filter(|&i| self.channels[i].pulses.len() + LAG_LIMIT >= max)
            .collect()
    }

    /// Axle `k`'s time over each station: the mean of its pulses' centre
    /// times on the channels of `live` (`None` where none timed it).
    pub(super) fn axle_times(&self, k: usize, live: &[usize]) -> Vec<Option<i64>> {
        let mut sums = vec![(0i128, 0u32); self.stations_x.len()];
        for &ci in live {
            let ch = &self.channels[ci];
            if let Some(&t) = ch.pulses.get(k).filter(|&&t| t != NO_TIME) {
                sums[ch.station].0 += t as i128;
                sums[ch.station].1 += 1;
            }
        }
        sums.iter()
            .map(|&(s, c)| (c > 0).then(|| (s / c as i128) as i64))
            .collect()
    }

    /// The pass's axle count: the most common pulse count among the working
    /// channels `live`.
    pub(super) fn axle_count(&self, live: &[usize]) -> AxleCount {
        let mut counts: Vec<usize> = live
            .iter()
            .map(|&i| self.channels[i].pulses.len())
            .collect();
        counts.sort_unstable();
        // Most channels agree; but an axle that reached only the first
        // stations before the train reversed is real when both rails of a
        // station saw it (a phantom pulse is one channel's).
        let by_station = (0..self.stations_x.len())
            .filter_map(|st| {
                let lens: Vec<usize> = live
                    .iter()
                    .filter(|&&i| self.channels[i].station == st)
                    .map(|&i| self.channels[i].pulses.len())
                    .collect();
                (lens.len() >= 2).then(|| lens.iter().copied().min().unwrap_or(0))
            })
            .max()
            .unwrap_or(0);
        let n = mode(&counts).unwrap_or(0).max(by_station);
        AxleCount {
            n,
            disagreement: counts.first() != counts.last(),
            agreeing: live
                .iter()
                .copied()
                .filter(|&i| self.channels[i].pulses.len() <= n)
                .collect(),
        }
    }

    /// The net axles that crossed the end station on one side of the site
    /// in the pass's initial direction, if its working cribs agree.
    pub(super) fn station_net(&self, live: &[usize], low_side: bool) -> Option<i64> {
        let station = if low_side {
            0
        } else {
            self.stations_x.len().saturating_sub(1)
        };
        let mut net = live
            .iter()
            .filter(|&&i| self.channels[i].station == station)
            .map(|&i| self.channels[i].pos);
        let first = net.next()?;
        net.all(|x| x == first).then_some(first)
    }
}

/// The most common of sorted counts.
pub(super) fn mode(sorted: &[usize]) -> Option<usize> {
    let mut best = None;
    let mut best_n = 0;
    let mut i = 0;
    while i < sorted.len() {
        let mut j = i;
        while j < sorted.len() && sorted[j] == sorted[i] {
            j += 1;
        }
        // Ties go to the larger count (a missed pulse is likelier than a phantom).
        if j - i >= best_n {
            best_n = j - i;
            best = Some(sorted[i]);
        }
        i = j;
    }
    best
}

/// Time at which the line from (t0, v0) to (t1, v1) crosses `level`.
pub(super) fn interpolate(t0: i64, v0: f64, t1: i64, v1: f64, level: f64) -> i64 {
    if t0 == 0 || v1 == v0 {
        return t1;
    }
    let f = ((level - v0) / (v1 - v0)).clamp(0.0, 1.0);
    t0 + ((t1 - t0) as f64 * f) as i64
}
