//! The approach axle counters: the axles each has counted in that have not
//! reached the cribs yet, and how far its count is trusted.

use wayside_types::config::{ChannelKind, SiteConfig};
use wayside_types::payload::{SampleBlock, counter_trust};

use super::DetectorStats;
use super::cribs::Cribs;
use super::pass::OpenPass;

/// An approach axle counter, and the axles it has counted in that have not
/// reached the cribs yet.
///
/// The section between the counter and the site is counted like a signal
/// box's axle-counter section: axles the counter sees heading for the site
/// enter it, those it sees heading away leave it, and a pass takes out (or,
/// on the far side, puts in) the net axles that crossed the site's station
/// nearest the counter. When every axle counted in has reached the site,
/// the next axle is beyond the counter, farther behind than
/// `max_axle_gap_m` (the configuration keeps counters that far out): the
/// train has ended.
///
/// What was in the section when counting began is not known, so counting
/// starts once the section has been still long enough to be empty
/// (`sync_ns`, see [`Counters::new`]), and again after any sign that it
/// went wrong (more axles reached the site than were counted in, the rails
/// of a station disagreeing on the net count). A still section may still
/// hold a train standing at a signal, so the count closes no pass until a
/// train from its side has shown it right: its pass ended (by the quiet
/// rule) with every axle counted in accounted for, and none more.
#[derive(Debug, Clone)]
pub(super) struct CounterState {
    /// The channel's ID, for the log.
    id: String,
    /// Below the first station (a train travelling towards increasing
    /// position reaches it before the site), else above the last.
    low_side: bool,
    /// The last count read (16-bit, wrapping).
    last_raw: Option<i64>,
    /// Axles between the counter and the site, not counting the open pass.
    section: i64,
    trust: CounterTrust,
    /// No axle counted in could still be on its way after this long: the
    /// time a train at the lowest valid speed takes from the counter to the
    /// site, plus the quiet time.
    sync_ns: i64,
    latest_t: i64,
    /// The last change of the count (or the first sample).
    last_change_t: i64,
}

/// How far an approach counter's section count is trusted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum CounterTrust {
    /// Not known: what is in the section is not known.
    Unknown,
    /// Taken as empty after it was still long enough, and counted since;
    /// not yet shown right by a train.
    Counting,
    /// A train from the counter's side ended with the section empty by its
    /// count: the count closes passes.
    Trusted,
}

impl CounterState {
    fn counting(&self) -> bool {
        self.trust != CounterTrust::Unknown
    }

    fn sample(&mut self, t: i64, v: f64) {
        if !v.is_finite() {
            return;
        }
        self.latest_t = t;
        let raw = v.round() as i64;
        if self.last_raw.is_none() {
            self.last_change_t = t;
        }
        if let Some(prev) = self.last_raw.replace(raw) {
            let delta = (raw - prev + 32_768).rem_euclid(65_536) - 32_768;
            if delta != 0 {
                // The count is signed along increasing position.
                self.section += if self.low_side { delta } else { -delta };
                self.last_change_t = t;
            }
        }
    }

    /// The trust as the health snapshot carries it.
    pub(super) fn trust_code(&self) -> u8 {
        match self.trust {
            CounterTrust::Unknown => counter_trust::UNKNOWN,
            CounterTrust::Counting => counter_trust::COUNTING,
            CounterTrust::Trusted => counter_trust::TRUSTED,
        }
    }

    /// The section's axles, as the health snapshot carries them.
    pub(super) fn section_axles(&self) -> i32 {
        self.section.clamp(i32::MIN as i64, i32::MAX as i64) as i32
    }
}

/// The site's approach axle counters (those with a position).
#[derive(Debug)]
pub(super) struct Counters {
    list: Vec<CounterState>,
    /// Site channel index → position in `list`.
    lookup: Vec<Option<usize>>,
}

impl Counters {
    /// A counter's section is taken as empty once it has been still for
    /// the site's counter trust time at its position.
    pub(super) fn new(site: &SiteConfig) -> Counters {
        let mut list = Vec::new();
        let mut lookup = vec![None; site.channels.len()];
        let first_station = site.stations.first().map_or(0.0, |s| s.position_m);
        for c in site.channels_of(ChannelKind::AxleCounter) {
            let Some(x) = c.position_m else { continue };
            lookup[c.index.as_usize()] = Some(list.len());
            list.push(CounterState {
                id: c.id.clone(),
                low_side: x < first_station,
                last_raw: None,
                section: 0,
                trust: CounterTrust::Unknown,
                sync_ns: (site.counter_trust_s(x) * 1e9) as i64,
                latest_t: i64::MIN,
                last_change_t: i64::MIN,
            });
        }
        Counters { list, lookup }
    }

    /// The counter of site channel `site_index`, if it is one.
    pub(super) fn of_channel(&self, site_index: usize) -> Option<&CounterState> {
        self.lookup
            .get(site_index)
            .copied()
            .flatten()
            .map(|k| &self.list[k])
    }

    /// Takes the block's counter columns; `no_pass`: no train is on the
    /// site, the last of which left at `last_close_t`. Returns whether the
    /// block had any.
    pub(super) fn take_block(
        &mut self,
        block: &SampleBlock,
        no_pass: bool,
        last_close_t: i64,
        stats: &mut DetectorStats,
    ) -> bool {
        let mut any = false;
        for col in 0..block.n_channels as usize {
            let Some(k) = self
                .lookup
                .get(block.channels[col] as usize)
                .copied()
                .flatten()
            else {
                continue;
            };
            any = true;
            let c = &mut self.list[k];
            for i in 0..block.n_samples as usize {
                c.sample(block.time_of(i), block.samples[col][i] as f64);
            }
            // A section not counted, still for so long, with no train on the
            // site, that whatever was counted in has arrived: it is taken
            // as empty, and counted from now on. A counted one keeps its
            // count however long it is still: the axles in it may be a
            // train standing at a signal.
            if !c.counting()
                && no_pass
                && c.latest_t.saturating_sub(c.last_change_t) >= c.sync_ns
                && c.latest_t.saturating_sub(last_close_t) >= c.sync_ns
            {
                tracing::info!(counter = %c.id, "approach axle counter counting: its section has been still long enough to be taken as empty; its count ends passes once a train from its side has shown it right");
                c.section = 0;
                c.trust = CounterTrust::Counting;
            }
            // With no train on the site, a section cannot hold fewer than
            // no axles: the count went back (an evaluator restarted, or
            // counted a wheel out that it never counted in).
            if c.counting() && no_pass && c.section < 0 {
                c.trust = CounterTrust::Unknown;
                stats.counter_resets += 1;
                tracing::warn!(
                    counter = %c.id,
                    axles = c.section,
                    "an approach counter's section holds fewer than no axles; it is not trusted until it is next found empty and a train has shown its count right"
                );
            }
        }
        any
    }

    /// Whether every axle the approach counters on the open pass's entry
    /// side counted in has crossed every working crib (`live`), with at
    /// least one such counter trusted and reporting up to `last_off`, when
    /// the last wheel left the cribs (an axle following within the
    /// counter's distance would have been counted before the last one
    /// reached the site).
    pub(super) fn counted_in_axles_arrived(
        &self,
        cribs: &Cribs,
        p: &OpenPass,
        live: &[usize],
        last_off: i64,
    ) -> bool {
        if p.reversals != 0 || p.initial_direction == 0 || live.is_empty() {
            return false;
        }
        let n = cribs.pulses(live[0]);
        if n == 0 || !cribs.all_counted(live, n) {
            return false;
        }
        let low_side = p.initial_direction > 0;
        let mut reporting = self
            .list
            .iter()
            .filter(|c| {
                c.low_side == low_side && c.trust == CounterTrust::Trusted && c.latest_t >= last_off
            })
            .peekable();
        reporting.peek().is_some() && reporting.all(|c| c.section == n as i64)
    }

    /// Books the ended `pass` into the sections: its net axles came out of
    /// the one on its entry side and went into the other (a train that
    /// reversed out took back what it brought). Where the cribs of the
    /// station next to a counter disagree, or more axles came out of a
    /// section than went in, it is not counted until it is next still long
    /// enough to be empty. A train that ran through from a counter's side
    /// and left its section empty shows its count right.
    pub(super) fn pass_ended(
        &mut self,
        cribs: &Cribs,
        pass: &OpenPass,
        live: &[usize],
        stats: &mut DetectorStats,
    ) {
        let forward = pass.initial_direction > 0;
        for c in &mut self.list {
            let net = cribs.station_net(live, c.low_side);
            if !c.counting() {
                continue;
            }
            let entry = c.low_side == forward;
            match net {
                _ if pass.initial_direction == 0 => {}
                Some(net) => {
                    c.section += if entry { -net } else { net };
                    if entry
                        && net > 0
                        && pass.reversals == 0
                        && c.section == 0
                        && c.trust == CounterTrust::Counting
                    {
                        c.trust = CounterTrust::Trusted;
                        stats.counter_trusts += 1;
                        tracing::info!(
                            counter = %c.id,
                            axles = net,
                            "approach axle counter trusted: a train from its side counted in exactly the axles that reached the site"
                        );
                    }
                }
                None => {
                    c.trust = CounterTrust::Unknown;
                    tracing::warn!(
                        counter = %c.id,
                        "the cribs next to an approach counter disagree on the axles that crossed; the counter is not trusted until its section is next found empty and a train has shown its count right"
                    );
                }
            }
            if c.section < 0 {
                c.trust = CounterTrust::Unknown;
                stats.counter_resets += 1;
                tracing::warn!(
                    counter = %c.id,
                    uncounted = -c.section,
                    "more axles reached the site than an approach counter counted in; it is not trusted until its section is next found empty and a train has shown its count right"
                );
            }
        }
    }
}
