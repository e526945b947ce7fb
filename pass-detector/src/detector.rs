//! The I/O-free pass detector: sample blocks and beacon readings in, pass
//! boundaries, axles and vehicles out.
//!
//! Every vertical crib bridge is a wheel sensor: a wheel inside the crib
//! window raises it by the wheel load. Each channel runs a hysteresis
//! comparator on its zero-tracked signal; the time a wheel is over the crib
//! centre is the midpoint of the interpolated up- and down-crossings of the
//! switch-on level (exact for a symmetric pulse at constant speed). The k-th
//! pulse of every channel is the k-th axle; its times over the stations give
//! speed (a least-squares fit of time against position) and direction.

use std::collections::VecDeque;

use wayside_types::config::{self, ChannelKind, Formation, SiteConfig};
use wayside_types::payload::{
    BeaconEvent, ChannelHealth, DetectorEvent, DetectorEventKind, MAX_HEALTH_CHANNELS,
    MAX_STATIONS, SampleBlock, TrainId, block_flags, counter_trust, result_flags,
};
use wayside_types::units::kmh_to_mps;

/// Pulses a channel may lag the others before it is treated as not working.
const LAG_LIMIT: usize = 3;
/// The signal must stay below the switch-off level this long to end a pulse.
const OFF_DEBOUNCE_NS: i64 = 5_000_000;
/// Below this speed a braking train may be about to stop on the site.
const STOPPING_MPS: f64 = 30.0 / 3.6;

/// Telegrams closer than this belong to one reading (readers repeat at
/// ~10 Hz); after a longer gap a telegram announces a new train.
const BEACON_REPEAT_NS: i64 = 2_000_000_000;
/// The centre time of a pulse whose timing is not trusted.
const NO_TIME: i64 = i64::MIN;
/// A wheel in a crib this long means the train is standing.
const STANDING_NS: i64 = 2_000_000_000;
/// A bridge silent this long while others report is left out of the time
/// horizon (see `Detector::horizon`).
const SILENT_NS: i64 = 2_000_000_000;

/// Bogies of a train's axles, as (first axle index, axle count): consecutive
/// axles at most `bogie_max_m` apart.
fn bogies(axles: &[AxleInfo], bogie_max_m: f64) -> Vec<(usize, usize)> {
    let mut bogies: Vec<(usize, usize)> = Vec::new();
    for (i, a) in axles.iter().enumerate() {
        match bogies.last_mut() {
            Some((_, c)) if i > 0 && a.spacing_m <= bogie_max_m => *c += 1,
            _ => bogies.push((i, 1)),
        }
    }
    bogies
}

/// Vehicles of a train's axles: two bogies to a vehicle.
fn vehicle_count(axles: &[AxleInfo], bogie_max_m: f64) -> usize {
    bogies(axles, bogie_max_m).len().div_ceil(2)
}

/// The vehicle events of `pass` not yet announced, called when every bogie
/// of the pass's axles is complete (an axle farther than `bogie_max_m` is
/// about to follow, the train has run on past its last one, or the pass
/// ends): the vehicles of two bogies, and with `at_end` a last vehicle of
/// one bogie too. Axles are only ever appended to a pass, so the vehicles
/// announced during the train are the ones its end forms. The run-on waits
/// twice a bogie's length at the slowest of the last axles' speeds, and the
/// next axle's spacing is its time behind the last one at their mean speed,
/// so an axle that comes after the run-on is always spaced beyond a bogie.
/// Were a vehicle formed otherwise at the end all the same, the pass end
/// announces it again, under the same index, and its results replace the
/// first ones.
fn announce_vehicles(
    pass: &mut OpenPass,
    bogie_max_m: f64,
    at_end: bool,
    out: &mut Vec<DetectorEvent>,
) {
    let mut bogies = bogies(&pass.axles, bogie_max_m);
    if !at_end && bogies.len() % 2 == 1 {
        // The next axle may begin this vehicle's second bogie.
        bogies.pop();
    }
    for (vi, pair) in bogies.chunks(2).enumerate() {
        let first = pair[0].0;
        let count: usize = pair.iter().map(|b| b.1).sum();
        match pass.announced.get(vi) {
            Some(&a) if a == (first, count) => continue,
            Some(&(was_first, was_count)) => {
                tracing::warn!(
                    vehicle = vi + 1,
                    was_first = was_first + 1,
                    was_count,
                    first = first + 1,
                    count,
                    "a vehicle announced before the pass end is formed otherwise: announced again"
                );
                pass.announced[vi] = (first, count);
            }
            None => pass.announced.push((first, count)),
        }
        let mut ev = DetectorEvent::new(
            DetectorEventKind::Vehicle,
            pass.id,
            pass.axles[first].t_first,
        );
        ev.vehicle_index = vi as u32 + 1;
        ev.axle_index = first as u32 + 1;
        ev.axle_count = count as u32;
        ev.train = pass.train;
        out.push(ev);
    }
}

/// The consist a pass is checked against.
#[derive(Debug, Clone, Copy)]
struct ExpectedConsist {
    axles: usize,
    /// 0: not announced.
    vehicles: usize,
    /// From the roster (`[[formation]]`), not from a telegram.
    booked: bool,
}

/// A pass whose announced axles have all crossed is closed once every crib
/// has been quiet this long: the last pulse has settled, and the analysers
/// have a short quiet window after the train for the bridges' zeros.
const CONSIST_CLOSE_QUIET_NS: i64 = 200_000_000;

/// Hard limit on how long a pass may stay quiet before it is closed anyway.
const MAX_QUIET_NS: i64 = 600_000_000_000;

/// Detector tuning that is not site configuration yet.
#[derive(Debug, Clone, Default)]
pub struct DetectorOptions {
    /// Overrides the site's `detection.bogie_max_axle_spacing_m`.
    pub bogie_max_axle_spacing_m: Option<f64>,
}

#[derive(Debug, Clone)]
struct ChannelState {
    rail: Option<wayside_types::Rail>,
    station: usize,
    zero: f64,
    zero_init: bool,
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
    zero_start: f64,
    noise_ms: f64,
    /// When the signal last dropped below the switch-off level (debounce).
    below_since: Option<i64>,
    /// Samples were missing while the wheel was in the crib: the pulse counts,
    /// but its timing is not trusted.
    damaged: bool,
    last_off_t: i64,
    latest_t: i64,
}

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
/// (`sync_ns`, see [`Detector::new`]), and again after any sign that it
/// went wrong (more axles reached the site than were counted in, the rails
/// of a station disagreeing on the net count). A still section may still
/// hold a train standing at a signal, so the count closes no pass until a
/// train from its side has shown it right: its pass ended (by the quiet
/// rule) with every axle counted in accounted for, and none more.
#[derive(Debug, Clone)]
struct CounterState {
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
}

/// A completed pulse whose direction is not known yet (a wheel that stood in a crib).
#[derive(Debug, Clone, Copy)]
struct PendingPulse {
    channel: usize,
    station: usize,
    t_up: i64,
    t_down: i64,
    damaged: bool,
}

#[derive(Debug, Clone)]
struct OpenPass {
    id: [u8; 16],
    start_t: i64,
    /// The train moves against its initial direction (after a reversal).
    reversed: bool,
    pending: Vec<PendingPulse>,
    last_completion_t: i64,
    /// +1/−1: the initial direction along increasing station position.
    initial_direction: i8,
    reversals: u32,
    last_beacon_t: i64,
    emitted_axles: usize,
    axles: Vec<AxleInfo>,
    /// Vehicles already announced, as (first axle index, axle count): each
    /// as soon as its second bogie was known complete (the next vehicle's
    /// first axle, or the train having run on twice a bogie's length).
    announced: Vec<(usize, usize)>,
    train: TrainId,
    flags: u32,
}

#[derive(Debug, Clone)]
struct AxleInfo {
    t_first: i64,
    /// Time over each station (`None` where the station did not time it).
    times: Vec<Option<i64>>,
    speed_mps: f64,
    direction: i8,
    spacing_m: f64,
}

/// Counters for health reporting.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct DetectorStats {
    pub blocks: u64,
    pub samples: u64,
    pub passes: u64,
    pub axles: u64,
    pub beacons: u64,
    /// Beacons that no pass claimed within the window.
    pub orphan_beacons: u64,
    /// Passes whose channels disagreed on the axle count.
    pub count_disagreements: u64,
    /// Passes closed as soon as the consist telegram's axles had crossed.
    pub consist_closes: u64,
    /// Passes closed as soon as the booked formation's axles had crossed.
    pub formation_closes: u64,
    /// Pulses whose wheel left while the channel's samples were missing.
    pub pulses_cut_by_gaps: u64,
    /// Passes that formed no axle (pulses on too few bridges: noise, or
    /// bridges back from an outage in the middle of a train).
    pub passes_without_axles: u64,
    /// Passes closed as soon as the approach axle counter's axles had all
    /// reached the site.
    pub counter_closes: u64,
    /// Times an axle counter's section was found not to add up (more axles
    /// reached the site than were counted in, or its count went back).
    pub counter_resets: u64,
    /// Times an axle counter came to be trusted: a train from its side
    /// ended with its section empty by the count.
    pub counter_trusts: u64,
}

/// Generates pass IDs. Production uses UUID v7 (time-ordered); tests may
/// inject a deterministic generator.
pub type PassIdGen = Box<dyn FnMut(i64) -> [u8; 16] + Send>;

/// The pass detector.
pub struct Detector {
    stations_x: Vec<f64>,
    channels: Vec<ChannelState>,
    /// Site channel index → position in `channels`.
    lookup: Vec<Option<usize>>,
    counters: Vec<CounterState>,
    /// Site channel index → position in `counters`.
    counter_lookup: Vec<Option<usize>>,
    /// Site channels reported in the health snapshot besides the vertical
    /// bridges (every sampled channel: lateral bridges, accelerometers,
    /// scanners, counters, ambient), with their newest sample's time.
    others: Vec<(usize, i64)>,
    /// Site channel index → position in `others`.
    other_lookup: Vec<Option<usize>>,
    on_kn: f64,
    off_kn: f64,
    quiet_ns: i64,
    /// Close a pass once its consist telegram's axles have crossed.
    close_on_consist: bool,
    /// The roster (`[[formation]]`).
    formations: Vec<Formation>,
    /// A train closed on its booked formation runs this far on first.
    formation_close_gap_m: f64,
    /// Time of the first sample of any bridge.
    first_t: Option<i64>,
    beacon_window_ns: i64,
    min_valid_mps: f64,
    tau_s: f64,
    max_axle_gap_m: f64,
    standstill_timeout_ns: i64,
    bogie_max_m: f64,
    #[allow(dead_code)]
    options: DetectorOptions,
    beacons: VecDeque<BeaconEvent>,
    pass: Option<OpenPass>,
    new_id: PassIdGen,
    stats: DetectorStats,
    /// When the last pass ended.
    last_close_t: i64,
}

impl std::fmt::Debug for Detector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Detector")
            .field("stations_x", &self.stations_x)
            .field("channels", &self.channels.len())
            .field("pass_open", &self.pass.is_some())
            .field("stats", &self.stats)
            .finish()
    }
}

/// A new random-and-time-ordered pass ID.
pub fn uuid_v7_pass_id(_t_ns: i64) -> [u8; 16] {
    *uuid::Uuid::now_v7().as_bytes()
}

impl Detector {
    pub fn new(site: &SiteConfig, options: DetectorOptions, new_id: PassIdGen) -> Detector {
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
        let mut counters = Vec::new();
        let mut counter_lookup = vec![None; site.channels.len()];
        let d = &site.detection;
        let first_station = site.stations.first().map_or(0.0, |s| s.position_m);
        for c in site.channels_of(ChannelKind::AxleCounter) {
            let Some(x) = c.position_m else { continue };
            counter_lookup[c.index.as_usize()] = Some(counters.len());
            counters.push(CounterState {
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
        let mut others = Vec::new();
        let mut other_lookup = vec![None; site.channels.len()];
        for c in site
            .channels
            .iter()
            .filter(|c| !matches!(c.kind, ChannelKind::VerticalBridge | ChannelKind::Beacon))
        {
            other_lookup[c.index.as_usize()] = Some(others.len());
            others.push((c.index.as_usize(), i64::MIN));
        }
        Detector {
            stations_x: site.stations.iter().map(|s| s.position_m).collect(),
            channels,
            lookup,
            others,
            other_lookup,
            counters,
            counter_lookup,
            on_kn: d.wheel_on_kn,
            off_kn: d.wheel_off_kn,
            quiet_ns: d.pass_end_quiet_ms as i64 * 1_000_000,
            close_on_consist: d.close_on_consist,
            formations: site.formations.clone(),
            formation_close_gap_m: d.formation_close_gap_m,
            first_t: None,
            beacon_window_ns: (d.beacon_window_s * 1e9) as i64,
            min_valid_mps: kmh_to_mps(d.min_valid_speed_kmh),
            tau_s: d.zero_tracking_tau_s,
            max_axle_gap_m: d.max_axle_gap_m,
            standstill_timeout_ns: (d.standstill_timeout_s * 1e9) as i64,
            bogie_max_m: options
                .bogie_max_axle_spacing_m
                .unwrap_or(d.bogie_max_axle_spacing_m),
            options,
            beacons: VecDeque::new(),
            pass: None,
            new_id,
            stats: DetectorStats::default(),
            last_close_t: i64::MIN,
        }
    }

    pub fn stats(&self) -> &DetectorStats {
        &self.stats
    }

    /// The source time up to which every reporting bridge has samples.
    pub fn time_ns(&self) -> i64 {
        self.horizon()
    }

    /// The bridges' zeros, their drift since start and their noise.
    pub fn health(&self) -> ChannelHealth {
        let mut h = ChannelHealth::empty();
        h.t_ns = self.horizon();
        for (i, (site_index, ch)) in self
            .lookup
            .iter()
            .enumerate()
            .filter_map(|(si, l)| l.map(|ci| (si, &self.channels[ci])))
            .take(MAX_HEALTH_CHANNELS)
            .enumerate()
        {
            h.channel[i] = site_index as u16;
            if ch.zero_init {
                h.zero_kn[i] = ch.zero as f32;
                h.drift_kn[i] = (ch.zero - ch.zero_start) as f32;
                h.noise_kn[i] = ch.noise_ms.max(0.0).sqrt() as f32;
            }
            h.latest_t_ns[i] = ch.latest_t;
            h.n_channels = i as u32 + 1;
        }
        // The other sampled channels: whether they talk, and the counters'
        // sections.
        for &(site_index, latest_t) in &self.others {
            let i = h.n_channels as usize;
            if i >= MAX_HEALTH_CHANNELS {
                break;
            }
            h.channel[i] = site_index as u16;
            h.latest_t_ns[i] = latest_t;
            if let Some(c) = self
                .counter_lookup
                .get(site_index)
                .copied()
                .flatten()
                .map(|k| &self.counters[k])
            {
                h.counter_trust[i] = match c.trust {
                    CounterTrust::Unknown => counter_trust::UNKNOWN,
                    CounterTrust::Counting => counter_trust::COUNTING,
                    CounterTrust::Trusted => counter_trust::TRUSTED,
                };
                h.section_axles[i] = c.section.clamp(i32::MIN as i64, i32::MAX as i64) as i32;
            }
            h.n_channels = i as u32 + 1;
        }
        h
    }

    /// Whether a train is on the site.
    pub fn pass_open(&self) -> bool {
        self.pass.is_some()
    }

    /// A consist telegram: its counts belong to the identification read with
    /// it (the newest one within a second), or to the train on the site.
    fn push_consist(&mut self, b: &BeaconEvent) {
        let (axles, vehicles) = (b.train.axle_count, b.train.vehicle_count);
        if let Some(q) = self
            .beacons
            .iter_mut()
            .rev()
            .find(|q| (b.t_ns - q.t_ns).abs() <= 1_000_000_000)
        {
            q.train.axle_count = axles;
            q.train.vehicle_count = vehicles;
            return;
        }
        if let Some(p) = &mut self.pass
            && (b.t_ns - p.last_beacon_t).abs() <= 1_000_000_000
        {
            p.train.axle_count = axles;
            p.train.vehicle_count = vehicles;
        }
    }

    /// Takes a beacon reading.
    pub fn push_beacon(&mut self, b: &BeaconEvent) {
        if b.consist_only != 0 {
            self.push_consist(b);
            return;
        }
        self.stats.beacons += 1;
        if let Some(p) = &mut self.pass {
            // A telegram during the pass belongs to the train on the site
            // (readers repeat it while the train passes), unless that train
            // has its own: then it announces the next train.
            if !p.train.is_identified() {
                p.train = b.train;
                p.last_beacon_t = b.t_ns;
                return;
            }
            // The same telegram again soon after: the reader repeating it.
            if p.train.same_train(&b.train) && b.t_ns - p.last_beacon_t < BEACON_REPEAT_NS {
                p.last_beacon_t = b.t_ns;
                return;
            }
        }
        self.beacons.push_back(*b);
        while self.beacons.len() > 64 {
            self.beacons.pop_front();
        }
    }

    fn orphan(&mut self, b: &BeaconEvent, out: &mut Vec<DetectorEvent>) {
        self.stats.orphan_beacons += 1;
        let mut ev = DetectorEvent::new(DetectorEventKind::OrphanBeacon, [0; 16], b.t_ns);
        ev.train = b.train;
        out.push(ev);
    }

    /// Beacons older than the window with no train on the site announced
    /// nothing.
    fn expire_beacons(&mut self, now: i64, everything: bool, out: &mut Vec<DetectorEvent>) {
        if self.pass.is_some() && !everything {
            return;
        }
        let mut expired: Vec<BeaconEvent> = Vec::new();
        let window = self.beacon_window_ns;
        self.beacons.retain(|b| {
            if everything || now.saturating_sub(b.t_ns) > window {
                if !expired.iter().any(|o| o.train.same_train(&b.train)) {
                    expired.push(*b);
                }
                false
            } else {
                true
            }
        });
        for b in expired {
            self.orphan(&b, out);
        }
    }

    /// Takes a sample block; appends the events it completes to `out`.
    pub fn push(&mut self, block: &SampleBlock, out: &mut Vec<DetectorEvent>) {
        if block.is_end_of_stream() {
            if block.flags & block_flags::STOPPED != 0 {
                self.finish_stopped(out);
            } else {
                self.finish(out);
            }
            self.expire_beacons(block.t0_ns, true, out);
            out.push(DetectorEvent::new(
                DetectorEventKind::EndOfStream,
                [0; 16],
                block.t0_ns,
            ));
            return;
        }
        let cols: Vec<(usize, usize)> = (0..block.n_channels as usize)
            .filter_map(|col| {
                self.lookup
                    .get(block.channels[col] as usize)
                    .copied()
                    .flatten()
                    .map(|ci| (col, ci))
            })
            .collect();
        let mut touched = !cols.is_empty();
        if block.n_samples > 0 {
            let newest = block.time_of(block.n_samples as usize - 1);
            for col in 0..block.n_channels as usize {
                if let Some(k) = self
                    .other_lookup
                    .get(block.channels[col] as usize)
                    .copied()
                    .flatten()
                {
                    let t = &mut self.others[k].1;
                    *t = (*t).max(newest);
                }
            }
        }
        for col in 0..block.n_channels as usize {
            let Some(k) = self
                .counter_lookup
                .get(block.channels[col] as usize)
                .copied()
                .flatten()
            else {
                continue;
            };
            touched = true;
            let c = &mut self.counters[k];
            for i in 0..block.n_samples as usize {
                c.sample(block.time_of(i), block.samples[col][i] as f64);
            }
            // A section not counted, still for so long, with no train on the
            // site, that whatever was counted in has arrived: it is taken
            // as empty, and counted from now on. A counted one keeps its
            // count however long it is still: the axles in it may be a
            // train standing at a signal.
            if !c.counting()
                && self.pass.is_none()
                && c.latest_t.saturating_sub(c.last_change_t) >= c.sync_ns
                && c.latest_t.saturating_sub(self.last_close_t) >= c.sync_ns
            {
                tracing::info!(counter = %c.id, "approach axle counter counting: its section has been still long enough to be taken as empty; its count ends passes once a train from its side has shown it right");
                c.section = 0;
                c.trust = CounterTrust::Counting;
            }
            // With no train on the site, a section cannot hold fewer than
            // no axles: the count went back (an evaluator restarted, or
            // counted a wheel out that it never counted in).
            if c.counting() && self.pass.is_none() && c.section < 0 {
                c.trust = CounterTrust::Unknown;
                self.stats.counter_resets += 1;
                tracing::warn!(
                    counter = %c.id,
                    axles = c.section,
                    "an approach counter's section holds fewer than no axles; it is not trusted until it is next found empty and a train has shown its count right"
                );
            }
        }
        // Sample by sample across the block's channels, so that pulses end
        // in time order (the order of crossings carries the direction).
        for i in 0..block.n_samples as usize {
            let t = block.time_of(i);
            for &(col, ci) in &cols {
                let v = block.samples[col][i];
                self.sample(ci, t, v as f64, block.period_ns, out);
            }
        }
        self.stats.samples += (block.n_samples as usize * cols.len()) as u64;
        if touched {
            self.stats.blocks += 1;
            self.emit_ready_axles(out);
            self.check_end(out);
            let now = self.horizon();
            if now != i64::MIN && !self.beacons.is_empty() {
                self.expire_beacons(now, false, out);
            }
        }
    }

    fn sample(&mut self, ci: usize, t: i64, v: f64, period_ns: u64, out: &mut Vec<DetectorEvent>) {
        self.first_t.get_or_insert(t);
        let ch = &mut self.channels[ci];
        ch.latest_t = t;
        if !v.is_finite() {
            if ch.on {
                ch.damaged = true;
            }
            return;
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
            } else if self.pass.is_none() && x.abs() < self.off_kn {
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
            self.stats.pulses_cut_by_gaps += 1;
            self.end_pulse(ci, t, x, left_by, left_by, true);
            return;
        } else {
            if ch.last_value > self.on_kn && x <= self.on_kn {
                ch.t_down = interpolate(ch.last_t, ch.last_value, t, x, self.on_kn);
            }
            if x < self.off_kn {
                // The wheel has left only once the signal stays low: a flat's
                // impact can unload the wheel for a millisecond mid-crib.
                let since = *ch.below_since.get_or_insert(t);
                if t - since >= OFF_DEBOUNCE_NS {
                    self.end_pulse(ci, t, x, since, t, false);
                    return;
                }
            } else {
                ch.below_since = None;
            }
        }
        ch.last_value = x;
        ch.last_t = t;
        if started && self.pass.is_none() {
            self.open_pass(t, out);
        }
    }

    /// Ends channel `ci`'s pulse at sample (`t`, `x`): the wheel left at
    /// `left_t` (the pulse's down time if no fall was seen) and the site's
    /// activity is dated `off_t`; `damaged` forces the timing untrusted.
    fn end_pulse(&mut self, ci: usize, t: i64, x: f64, left_t: i64, off_t: i64, damaged: bool) {
        let ch = &mut self.channels[ci];
        ch.on = false;
        ch.below_since = None;
        if ch.t_down < ch.t_up {
            ch.t_down = left_t;
        }
        ch.last_off_t = off_t;
        let (t_up, t_down, station) = (ch.t_up, ch.t_down, ch.station);
        let damaged = std::mem::take(&mut ch.damaged) || damaged;
        ch.last_value = x;
        ch.last_t = t;
        self.pulse_done(ci, station, t_up, t_down, damaged);
    }

    /// A channel's pulse is complete: decide which way the wheel crossed the
    /// crib and count it.
    fn pulse_done(&mut self, ci: usize, station: usize, t_up: i64, t_down: i64, damaged: bool) {
        let Some(pass) = &mut self.pass else {
            // A pulse outside a pass (one that began before the stream did).
            return;
        };
        pass.last_completion_t = pass.last_completion_t.max(t_down);
        let p = PendingPulse {
            channel: ci,
            station,
            t_up,
            t_down,
            damaged,
        };
        self.resolve_held(&p);
        if t_down - t_up > STANDING_NS {
            // A wheel stood in this crib: it may have left the way it came.
            // The next pulse on this rail next door tells.
            if let Some(pass) = &mut self.pass {
                pass.pending.push(p);
            }
            return;
        }
        let backward = self.classify(&p);
        self.count(p, backward);
    }

    /// The count of the live channel on the same rail `step` stations
    /// forward (+1) or back (−1) of `p`, in the initial direction of travel.
    fn neighbour_pos(&self, p: &PendingPulse, step: i64) -> Option<i64> {
        let d0 = self.pass.as_ref().map(|x| x.initial_direction).unwrap_or(0);
        let st = p.station as i64 + step * d0 as i64;
        let rail = self.channels[p.channel].rail;
        self.channels
            .iter()
            .enumerate()
            .find(|(i, c)| c.station as i64 == st && c.rail == rail && self.is_live(*i))
            .map(|(_, c)| c.pos)
    }

    /// Which way a wheel crossed: the counts along a rail must stay
    /// consistent with at most one axle between adjacent stations (they are
    /// closer than any two axles). Forward needs an axle waiting upstream
    /// (or, at the entry station, none inside); backward needs one that has
    /// passed downstream (or, at the exit, none between). When both are
    /// possible the train keeps its direction. Returns whether it is backward.
    fn classify(&mut self, p: &PendingPulse) -> bool {
        let Some(pass) = &self.pass else { return false };
        if pass.initial_direction == 0 {
            return false;
        }
        let reversed = pass.reversed;
        let pos = self.channels[p.channel].pos;
        let up = self.neighbour_pos(p, -1);
        let down = self.neighbour_pos(p, 1);
        let forward_ok = match (up, down) {
            (Some(u), _) => u > pos,
            (None, Some(d)) => pos <= d,
            (None, None) => true,
        };
        let backward_ok = pos > 0
            && match (down, up) {
                (Some(d), _) => pos > d,
                (None, Some(u)) => u == pos,
                (None, None) => true,
            };
        let backward = match (forward_ok, backward_ok) {
            (true, false) => false,
            (false, true) => true,
            _ => reversed,
        };
        if backward != reversed
            && let Some(pass) = &mut self.pass
        {
            pass.reversed = backward;
            pass.reversals += 1;
        }
        backward
    }

    /// Settles wheels that stood in a crib, now that `next` has come on the
    /// same rail: a pulse next door after it tells which side the wheel
    /// left by (the side it came in by is where the train came from).
    fn resolve_held(&mut self, next: &PendingPulse) {
        let Some(pass) = &mut self.pass else { return };
        if pass.pending.is_empty() {
            return;
        }
        let rail = self.channels[next.channel].rail;
        let d0 = pass.initial_direction as i64;
        let (mine, rest): (Vec<PendingPulse>, Vec<PendingPulse>) =
            pass.pending.drain(..).partition(|h| {
                self.channels[h.channel].rail == rail && h.t_down <= next.t_up + OFF_DEBOUNCE_NS
            });
        pass.pending = rest;
        let came_forward = !pass.reversed;
        for h in mine {
            let step = (next.station as i64 - h.station as i64) * d0;
            if step.abs() == 1 && d0 != 0 {
                let left_forward = step > 0;
                if left_forward == came_forward {
                    // Through the crib: one crossing the way it was going.
                    self.count(h, !came_forward);
                }
                // Otherwise it turned back inside the crib: no crossing.
            } else {
                // The next pulse is elsewhere: the wheel left the site. From
                // the station it entered by, it turned back (no crossing);
                // from the other end, it went through.
                let up = self.neighbour_pos(&h, -1);
                let down = self.neighbour_pos(&h, 1);
                let entry_side = if came_forward {
                    up.is_none()
                } else {
                    down.is_none()
                };
                let exit_side = if came_forward {
                    down.is_none()
                } else {
                    up.is_none()
                };
                if exit_side {
                    self.count(h, !came_forward);
                } else if !entry_side {
                    let backward = self.classify(&h);
                    self.count(h, backward);
                }
            }
        }
    }

    /// Settles every held pulse (at the end of a pass).
    fn settle_held(&mut self) {
        let held = self
            .pass
            .as_mut()
            .map(|p| std::mem::take(&mut p.pending))
            .unwrap_or_default();
        for h in held {
            let backward = self.classify(&h);
            self.count(h, backward);
        }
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

    fn count(&mut self, p: PendingPulse, reversed: bool) {
        let ch = &mut self.channels[p.channel];
        if reversed {
            ch.pos -= 1;
        } else {
            ch.pos += 1;
            // Only a crossing no axle has made yet is a new axle: after a
            // reversal and a second change of direction, axles re-cross.
            if ch.pos > ch.pulses.len() as i64 {
                ch.pulses.push(if p.damaged {
                    NO_TIME
                } else {
                    (p.t_up + p.t_down) / 2
                });
            }
        }
    }

    fn open_pass(&mut self, t: i64, out: &mut Vec<DetectorEvent>) {
        // A new train: forget the previous pass's pulses.
        for ch in &mut self.channels {
            if !ch.on {
                ch.pulses.clear();
                ch.pos = 0;
            }
        }
        let claimed = self
            .beacons
            .iter()
            .rev()
            .find(|b| b.t_ns <= t && t - b.t_ns <= self.beacon_window_ns)
            .copied();
        let train = claimed.map(|b| b.train).unwrap_or(TrainId::UNIDENTIFIED);
        let beacon_t = claimed.map(|b| b.t_ns).unwrap_or(i64::MIN / 2);
        // Every telegram up to now is used up: the claimed one (and its
        // repeats) belongs to this train, and older ones to no train.
        let mut orphans = Vec::new();
        self.beacons.retain(|b| {
            if b.t_ns > t {
                return true;
            }
            if !b.train.same_train(&train)
                && !orphans
                    .iter()
                    .any(|o: &BeaconEvent| o.train.same_train(&b.train))
            {
                orphans.push(*b);
            }
            false
        });
        for o in orphans {
            self.orphan(&o, out);
        }
        let id = (self.new_id)(t);
        let mut ev = DetectorEvent::new(DetectorEventKind::PassStart, id, t);
        ev.train = train;
        if !train.is_identified() {
            ev.flags |= result_flags::UNIDENTIFIED;
        }
        out.push(ev);
        self.stats.passes += 1;
        self.pass = Some(OpenPass {
            id,
            start_t: t,
            reversed: false,
            pending: Vec::new(),
            last_completion_t: t,
            initial_direction: 0,
            reversals: 0,
            last_beacon_t: beacon_t,
            emitted_axles: 0,
            axles: Vec::new(),
            announced: Vec::new(),
            train,
            flags: 0,
        });
    }

    /// Channels that are working (have seen pulses in this pass).
    fn live_channels(&self) -> Vec<usize> {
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

    fn emit_ready_axles(&mut self, out: &mut Vec<DetectorEvent>) {
        let live = self.live_channels();
        if live.is_empty() {
            return;
        }
        let ready = live
            .iter()
            .map(|&i| self.channels[i].pulses.len())
            .min()
            .unwrap_or(0);
        self.emit_axles_up_to(ready, &live, 0, out);
    }

    fn emit_axles_up_to(
        &mut self,
        n: usize,
        live: &[usize],
        extra_flags: u32,
        out: &mut Vec<DetectorEvent>,
    ) {
        let Some(pass) = &self.pass else { return };
        let mut k = pass.emitted_axles;
        while k < n {
            let mut sums = vec![(0i128, 0u32); self.stations_x.len()];
            for &ci in live {
                let ch = &self.channels[ci];
                if let Some(&t) = ch.pulses.get(k).filter(|&&t| t != NO_TIME) {
                    sums[ch.station].0 += t as i128;
                    sums[ch.station].1 += 1;
                }
            }
            let times: Vec<Option<i64>> = sums
                .iter()
                .map(|&(s, c)| (c > 0).then(|| (s / c as i128) as i64))
                .collect();
            let mut ev = self.axle_event(k, &times);
            ev.flags |= extra_flags;
            let Some(pass) = &mut self.pass else { return };
            // Timed at one station only (frames lost at the others): the
            // axle runs at the speed and in the direction of the one before
            // it, and reached the first station when that speed says.
            if let (Some(prev), [(s, t)]) = (
                pass.axles.last(),
                times
                    .iter()
                    .enumerate()
                    .filter_map(|(s, t)| t.map(|t| (s, t)))
                    .collect::<Vec<_>>()
                    .as_slice(),
            ) && prev.speed_mps > 0.0
                && prev.direction != 0
            {
                let entry = if prev.direction > 0 {
                    self.stations_x[0]
                } else {
                    self.stations_x[self.stations_x.len() - 1]
                };
                let run_s = (self.stations_x[*s] - entry).abs() / prev.speed_mps;
                ev.t_ns = t - (run_s * 1e9) as i64;
                ev.speed_mps = prev.speed_mps as f32;
                ev.direction = prev.direction;
                ev.flags &= !result_flags::DIRECTION_UNKNOWN;
                if prev.speed_mps >= self.min_valid_mps {
                    ev.flags &= !result_flags::LOW_SPEED;
                }
            }
            // Spacing: the distance covered between the two axles' times over
            // the same stations, at their mean speed (the trapezoid rule, so
            // acceleration between them is accounted for).
            let spacing = pass.axles.last().map(|prev| {
                let dts: Vec<f64> = prev
                    .times
                    .iter()
                    .zip(&times)
                    .filter_map(|(a, b)| Some((b.as_ref()? - a.as_ref()?) as f64 * 1e-9))
                    .collect();
                let dt = if dts.is_empty() {
                    (ev.t_ns - prev.t_first) as f64 * 1e-9
                } else {
                    dts.iter().sum::<f64>() / dts.len() as f64
                };
                0.5 * (prev.speed_mps + ev.speed_mps as f64) * dt.abs()
            });
            ev.spacing_m = spacing.unwrap_or(0.0) as f32;
            // Against an axle at least 1 s earlier: speed differences of
            // close axles are mostly timing noise.
            let reference = pass
                .axles
                .iter()
                .rev()
                .find(|a| (ev.t_ns - a.t_first).abs() >= 1_000_000_000);
            ev.acceleration_mps2 = f32::NAN;
            if let Some(prev) = reference {
                let dt = (ev.t_ns - prev.t_first) as f64 * 1e-9;
                if dt.abs() > 1e-3 {
                    ev.acceleration_mps2 =
                        ((ev.speed_mps as f64 - prev.speed_mps) / dt.abs()) as f32;
                }
            }
            // An axle farther than a bogie from the one before completes
            // that one's bogie: a vehicle whose two bogies are now complete
            // goes out before the axle, so that the analysers judge it as
            // soon as its own axles are in.
            // (As stored: the spacing the bogies are formed from.)
            if spacing.is_some() && ev.spacing_m as f64 > self.bogie_max_m {
                announce_vehicles(pass, self.bogie_max_m, false, out);
            }
            pass.axles.push(AxleInfo {
                t_first: ev.t_ns,
                times: times.clone(),
                speed_mps: ev.speed_mps as f64,
                direction: ev.direction,
                spacing_m: ev.spacing_m as f64,
            });
            pass.emitted_axles = k + 1;
            if pass.initial_direction == 0 {
                pass.initial_direction = ev.direction;
            }
            ev.train = pass.train;
            out.push(ev);
            self.stats.axles += 1;
            k += 1;
        }
    }

    fn axle_event(&self, k: usize, times: &[Option<i64>]) -> DetectorEvent {
        let pass_id = self.pass.as_ref().map(|p| p.id).unwrap_or([0; 16]);
        let pts: Vec<(f64, f64)> = times
            .iter()
            .enumerate()
            .filter_map(|(s, t)| t.map(|t| (self.stations_x[s], t as f64 * 1e-9)))
            .collect();
        let first_t = pts.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
        let mut ev = DetectorEvent::new(DetectorEventKind::Axle, pass_id, (first_t * 1e9) as i64);
        ev.axle_index = k as u32 + 1;
        ev.n_stations = self.stations_x.len().min(MAX_STATIONS) as u32;
        for (s, t) in times.iter().enumerate().take(MAX_STATIONS) {
            ev.station_t_ns[s] = t.unwrap_or(DetectorEvent::NO_TIME);
        }
        if pts.len() < times.len() {
            ev.flags |= result_flags::INCOMPLETE_STATIONS;
        }
        // Least-squares slope of time against position: dt/dx = 1/v.
        if pts.len() >= 2 {
            let n = pts.len() as f64;
            let mx = pts.iter().map(|p| p.0).sum::<f64>() / n;
            let mt = pts.iter().map(|p| p.1).sum::<f64>() / n;
            let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
            let sxt: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - mt)).sum();
            if sxx > 0.0 && sxt != 0.0 {
                let slope = sxt / sxx;
                let v = 1.0 / slope;
                ev.speed_mps = v.abs() as f32;
                ev.direction = if v > 0.0 { 1 } else { -1 };
            } else {
                ev.flags |= result_flags::DIRECTION_UNKNOWN;
            }
        } else {
            ev.flags |= result_flags::DIRECTION_UNKNOWN;
        }
        if (ev.speed_mps as f64) < self.min_valid_mps {
            ev.flags |= result_flags::LOW_SPEED;
        }
        ev
    }

    /// The time up to which every channel has reported samples.
    /// The time up to which every talking bridge has reported. A bridge
    /// that has said nothing for [`SILENT_NS`] while others talk (its bus
    /// is silent, its converter dead) is left out, so that a silent bus
    /// neither holds a pass open for ever nor stops the health reports
    /// that show it.
    fn horizon(&self) -> i64 {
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

    fn check_end(&mut self, out: &mut Vec<DetectorEvent>) {
        let now = self.horizon();
        let Some(pass) = &self.pass else { return };
        if now == i64::MIN {
            return;
        }
        // Slowest recent axle: the gap to the next axle may be long.
        let v = pass
            .axles
            .iter()
            .rev()
            .take(4)
            .map(|a| a.speed_mps)
            .fold(f64::INFINITY, f64::min);
        let gap_ns = if v.is_finite() && v > 0.05 {
            (self.max_axle_gap_m / v * 1e9) as i64
        } else {
            self.quiet_ns
        };
        if self.channels.iter().any(|c| c.on) {
            return;
        }
        let last_off = self
            .channels
            .iter()
            .map(|c| c.last_off_t)
            .max()
            .unwrap_or(i64::MIN);
        if last_off == i64::MIN {
            return;
        }
        let quiet = now.saturating_sub(last_off);
        // The train has left when every working crib has seen the same net
        // number of axles (none stands between stations).
        let live = self.live_channels();
        let balanced = live
            .windows(2)
            .all(|w| self.channels[w[0]].pos == self.channels[w[1]].pos);
        let pending = self.pass.as_ref().is_some_and(|p| !p.pending.is_empty());
        // A train that was braking may be standing just beyond the site and
        // come back: wait for it as long as a standstill may last.
        let braking = self.pass.as_ref().is_some_and(|p| {
            let n = p.axles.len();
            if n < 2 {
                return false;
            }
            let (a, b) = (&p.axles[n.saturating_sub(4)], &p.axles[n - 1]);
            let dt = (b.t_first - a.t_first) as f64 * 1e-9;
            let decel = if dt.abs() > 1e-3 {
                (a.speed_mps - b.speed_mps) / dt.abs()
            } else {
                0.0
            };
            // Slowing so that it would stop within the longest axle gap.
            b.speed_mps < STOPPING_MPS
                && decel > 0.01
                && b.speed_mps * b.speed_mps / (2.0 * decel) < self.max_axle_gap_m
        });
        // The last bogie is complete once the train has run on twice a
        // bogie's length past its last axle with no wheel on a crib: a
        // vehicle it completes need not wait for the pass end (the train's
        // last one above all, whose end is not known yet).
        if !braking && balanced && !pending && v.is_finite() && v > 0.05 {
            let run_on_ns = CONSIST_CLOSE_QUIET_NS.max((2.0 * self.bogie_max_m / v * 1e9) as i64);
            let bogie_max_m = self.bogie_max_m;
            let all_emitted = |p: &OpenPass| {
                live.iter()
                    .all(|&i| self.channels[i].pulses.len() == p.emitted_axles)
            };
            if quiet >= run_on_ns
                && let Some(p) = self.pass.as_ref()
                && p.reversals == 0
                && all_emitted(p)
                && let Some(p) = self.pass.as_mut()
            {
                announce_vehicles(p, bogie_max_m, false, out);
            }
        }
        let wait = if braking {
            self.standstill_timeout_ns.max(gap_ns)
        } else {
            self.quiet_ns.max(gap_ns)
        };
        // A consist telegram announced the axle count (or the roster books
        // one for the train the beacon named), and every working crib has
        // counted exactly that many axles going one way: the train has
        // left, and its report need not wait for the quiet time. A braking
        // train may still come back; it waits as before.
        let expected = self
            .pass
            .as_ref()
            .filter(|p| self.close_on_consist && p.reversals == 0)
            .and_then(|p| self.expected_consist(&p.train));
        let (announced, announced_vehicles) = expected.map_or((0, 0), |e| (e.axles, e.vehicles));
        // A booked formation is what was planned, not what the train says
        // of itself: before closing, wait until a vehicle coupled on that
        // was not booked would have shown its first axle.
        let settle = match expected {
            Some(e) if e.booked => {
                if !(v.is_finite() && v > 0.05) {
                    i64::MAX
                } else {
                    CONSIST_CLOSE_QUIET_NS.max((self.formation_close_gap_m / v * 1e9) as i64)
                }
            }
            _ => CONSIST_CLOSE_QUIET_NS,
        };
        let complete = announced > 0
            && !braking
            && balanced
            && !pending
            && !live.is_empty()
            && live
                .iter()
                .all(|&i| self.channels[i].pulses.len() == announced)
            && quiet >= settle
            && self.pass.as_ref().is_some_and(|p| {
                // The vehicles formed so far must be the announced ones too
                // (axles not yet emitted are the ones just counted).
                announced_vehicles == 0
                    || (p.emitted_axles == announced
                        && vehicle_count(&p.axles, self.bogie_max_m) == announced_vehicles)
            });
        // No telegram or booking: the approach counters on the side the
        // train came from tell when its last axle has reached the site.
        // A telegram or booking that still expects axles overrules it.
        let counted_in = !complete
            && expected.is_none()
            && !braking
            && balanced
            && !pending
            && quiet >= CONSIST_CLOSE_QUIET_NS
            && self.counted_in_axles_arrived(&live, last_off);
        let complete = complete || counted_in;
        // Counts that do not balance (a wheel may stand between cribs) or
        // pulses still held wait as long as a train may stand on the site;
        // then the pass ends. A train that stopped and reversed out can
        // leave them so for good, and waiting longer would let the next
        // train run into its pass (seen with the library as one log).
        let unsettled = self.standstill_timeout_ns.max(wait);
        if complete
            || (quiet >= wait && balanced && !pending)
            || quiet >= unsettled
            || quiet >= MAX_QUIET_NS.max(wait)
        {
            self.settle_held();
            if counted_in {
                self.stats.counter_closes += 1;
            } else if complete {
                if expected.is_some_and(|e| e.booked) {
                    self.stats.formation_closes += 1;
                } else {
                    self.stats.consist_closes += 1;
                }
            }
            self.close_pass(now, 0, out);
        }
    }

    /// Whether every axle the approach counters on the open pass's entry side
    /// counted in has crossed every working crib (`live`), with at least
    /// one such counter trusted and reporting up to `last_off`, when the
    /// last wheel left the cribs (an axle following within the counter's
    /// distance would have been counted before the last one reached the
    /// site).
    fn counted_in_axles_arrived(&self, live: &[usize], last_off: i64) -> bool {
        let Some(p) = self.pass.as_ref() else {
            return false;
        };
        if p.reversals != 0 || p.initial_direction == 0 || live.is_empty() {
            return false;
        }
        let n = self.channels[live[0]].pulses.len();
        if n == 0 || live.iter().any(|&i| self.channels[i].pulses.len() != n) {
            return false;
        }
        let low_side = p.initial_direction > 0;
        let mut reporting = self
            .counters
            .iter()
            .filter(|c| {
                c.low_side == low_side && c.trust == CounterTrust::Trusted && c.latest_t >= last_off
            })
            .peekable();
        reporting.peek().is_some() && reporting.all(|c| c.section == n as i64)
    }

    /// The net axles that crossed the end station on one side of the site
    /// in the pass's initial direction, if its working cribs agree.
    fn station_net(&self, live: &[usize], low_side: bool) -> Option<i64> {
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

    /// The axles and vehicles a train should have: those its consist
    /// telegram announced, else those the roster books for it.
    fn expected_consist(&self, train: &TrainId) -> Option<ExpectedConsist> {
        if train.has_consist() {
            return Some(ExpectedConsist {
                axles: train.axle_count as usize,
                vehicles: train.vehicle_count as usize,
                booked: false,
            });
        }
        if !train.is_identified() {
            return None;
        }
        let f = config::booking(
            &self.formations,
            train.operator,
            train.train_number,
            train.suffix,
        )?;
        Some(ExpectedConsist {
            axles: f.axles as usize,
            vehicles: f.vehicles as usize,
            booked: true,
        })
    }

    /// Ends an open pass at the end of the stream.
    pub fn finish(&mut self, out: &mut Vec<DetectorEvent>) {
        let truncated = self.channels.iter().any(|c| c.on);
        self.finish_with(truncated, out);
    }

    /// Ends an open pass when the source was stopped: the train may still
    /// be on the site, so the pass is truncated.
    pub fn finish_stopped(&mut self, out: &mut Vec<DetectorEvent>) {
        self.finish_with(true, out);
    }

    fn finish_with(&mut self, truncated: bool, out: &mut Vec<DetectorEvent>) {
        if self.pass.is_some() {
            self.settle_held();
            let flags = if truncated {
                result_flags::TRUNCATED
            } else {
                0
            };
            let start = self.pass.as_ref().map(|p| p.start_t).unwrap_or(0);
            let t = self.horizon().max(start);
            self.close_pass(t, flags, out);
        }
    }

    fn close_pass(&mut self, end_t: i64, flags: u32, out: &mut Vec<DetectorEvent>) {
        // Axle count: the most common pulse count among working channels.
        let live = self.live_channels();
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
        if counts.first() != counts.last() {
            self.stats.count_disagreements += 1;
        }
        let agreeing: Vec<usize> = live
            .iter()
            .copied()
            .filter(|&i| self.channels[i].pulses.len() <= n)
            .collect();
        self.emit_axles_up_to(n, &agreeing, 0, out);
        let Some(mut pass) = self.pass.take() else {
            return;
        };
        pass.flags |= flags;
        let n_axles = pass.axles.len();
        if n_axles == 0 {
            // Not a train: the analysers drop the pass (its end still goes
            // out, so that nothing waits for it).
            self.stats.passes_without_axles += 1;
        }

        // Vehicles: bogies from short spacings, two bogies to a vehicle (those
        // not yet announced during the train).
        announce_vehicles(&mut pass, self.bogie_max_m, true, out);

        // The beacon's consist (or the booked formation) against what
        // crossed the site (a train that reversed shows only the axles that
        // reached it).
        if let Some(e) = self.expected_consist(&pass.train)
            && pass.reversals == 0
        {
            let vehicles = pass.announced.len();
            if e.axles != n_axles || (e.vehicles > 0 && e.vehicles != vehicles) {
                pass.flags |= result_flags::CONSIST_MISMATCH;
            }
        }
        // The approach counters' sections: the pass's net axles came out of
        // the one on its entry side and went into the other (a train that
        // reversed out took back what it brought). Where the cribs of the
        // station next to a counter disagree, or more axles came out of a
        // section than went in, it is not counted until it is next still
        // long enough to be empty. A train that ran through from a
        // counter's side and left its section empty shows its count right.
        let forward = pass.initial_direction > 0;
        for k in 0..self.counters.len() {
            let low_side = self.counters[k].low_side;
            let net = self.station_net(&live, low_side);
            let c = &mut self.counters[k];
            if !c.counting() {
                continue;
            }
            let entry = low_side == forward;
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
                        self.stats.counter_trusts += 1;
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
                self.stats.counter_resets += 1;
                tracing::warn!(
                    counter = %c.id,
                    uncounted = -c.section,
                    "more axles reached the site than an approach counter counted in; it is not trusted until its section is next found empty and a train has shown its count right"
                );
            }
        }
        self.last_close_t = end_t;
        let mut ev = DetectorEvent::new(DetectorEventKind::PassEnd, pass.id, end_t);
        ev.axle_count = n_axles as u32;
        ev.train = pass.train;
        ev.flags = pass.flags;
        if !pass.train.is_identified() {
            ev.flags |= result_flags::UNIDENTIFIED;
        }
        if let (Some(f), Some(l)) = (pass.axles.first(), pass.axles.last()) {
            ev.first_axle_t_ns = f.t_first;
            ev.last_axle_t_ns = l.t_first;
        } else {
            ev.first_axle_t_ns = pass.start_t;
            ev.last_axle_t_ns = pass.start_t;
        }
        if n_axles > 0 {
            ev.speed_mps =
                (pass.axles.iter().map(|a| a.speed_mps).sum::<f64>() / n_axles as f64) as f32;
            let dir: i32 = pass.axles.iter().map(|a| a.direction as i32).sum();
            ev.direction = dir.signum() as i8;
            if (ev.speed_mps as f64) < self.min_valid_mps {
                ev.flags |= result_flags::LOW_SPEED;
            }
        }
        out.push(ev);
        for ch in &mut self.channels {
            ch.pulses.clear();
            ch.pos = 0;
        }
    }
}

fn mode(sorted: &[usize]) -> Option<usize> {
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
fn interpolate(t0: i64, v0: f64, t1: i64, v1: f64, level: f64) -> i64 {
    if t0 == 0 || v1 == v0 {
        return t1;
    }
    let f = ((level - v0) / (v1 - v0)).clamp(0.0, 1.0);
    t0 + ((t1 - t0) as f64 * f) as i64
}

#[cfg(test)]
mod tests {
    use super::*;

    use wayside_types::REFERENCE_SITE_TOML;
    use wayside_types::payload::BLOCK_CAPACITY;

    fn site() -> SiteConfig {
        SiteConfig::from_toml_str(REFERENCE_SITE_TOML, std::path::Path::new(".")).expect("site")
    }

    /// Blocks of every vertical bridge with `signal(channel, t_s)` as value.
    fn feed(
        det: &mut Detector,
        site: &SiteConfig,
        seconds: f64,
        signal: impl Fn(usize, f64) -> f64,
    ) -> Vec<DetectorEvent> {
        let period = 500_000i64; // 2 kHz
        let verticals: Vec<usize> = site
            .channels_of(ChannelKind::VerticalBridge)
            .map(|c| c.index.as_usize())
            .collect();
        let mut out = Vec::new();
        let n_blocks = (seconds * 2000.0 / BLOCK_CAPACITY as f64) as i64;
        for k in 0..n_blocks {
            for chunk in verticals.chunks(4) {
                let mut b = SampleBlock::empty();
                b.t0_ns = k * BLOCK_CAPACITY as i64 * period;
                b.period_ns = period as u64;
                b.n_channels = chunk.len() as u16;
                b.n_samples = BLOCK_CAPACITY as u16;
                for (c, &ch) in chunk.iter().enumerate() {
                    b.channels[c] = ch as u16;
                    for i in 0..BLOCK_CAPACITY {
                        let t = (b.t0_ns + i as i64 * period) as f64 * 1e-9;
                        b.samples[c][i] = signal(ch, t) as f32;
                    }
                }
                det.push(&b, &mut out);
            }
        }
        out
    }

    #[test]
    fn noise_mains_and_drift_alone_never_make_a_pass() {
        let site = site();
        let mut det = Detector::new(&site, DetectorOptions::default(), Box::new(|_| [1; 16]));
        // Deterministic pseudo-random noise (xorshift), 1.5 kN RMS-ish, plus
        // 2 kN of 50 Hz pickup and a slow zero drift of 5 kN over the run.
        let noise = |ch: usize, t: f64| {
            let mut x = ((t * 2000.0) as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (ch as u64 + 1);
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let u = (x % 10_000) as f64 / 10_000.0 - 0.5;
            3.0 * u + 2.0 * (2.0 * std::f64::consts::PI * 50.0 * t).sin() + 5.0 * t / 30.0 + 1.0
        };
        let out = feed(&mut det, &site, 30.0, noise);
        assert!(
            out.is_empty(),
            "phantom events: {:?}",
            out.iter().map(|e| e.kind).collect::<Vec<_>>()
        );
        assert_eq!(det.stats().axles, 0);
    }

    #[test]
    fn two_wheelsets_give_two_axles_with_speed_and_direction() {
        let site = site();
        let mut det = Detector::new(&site, DetectorOptions::default(), Box::new(|_| [2; 16]));
        let xs: Vec<(usize, f64)> = site
            .channels_of(ChannelKind::VerticalBridge)
            .map(|c| (c.index.as_usize(), c.position_m.unwrap_or(0.0)))
            .collect();
        let v = 20.0; // m/s, towards decreasing position
        let signal = |ch: usize, t: f64| {
            let x_ch = xs
                .iter()
                .find(|(i, _)| *i == ch)
                .map(|p| p.1)
                .unwrap_or(0.0);
            // Axles at 10 m and 12.5 m behind the front; front at x = 30 m at t = 1 s.
            [0.0, 2.5]
                .iter()
                .map(|off| {
                    let x = 30.0 - v * (t - 1.0) + off;
                    if (x - x_ch).abs() < 0.15 { 80.0 } else { 0.0 }
                })
                .sum()
        };
        let out = feed(&mut det, &site, 8.0, signal);
        let axles: Vec<&DetectorEvent> = out
            .iter()
            .filter(|e| e.event_kind() == Some(DetectorEventKind::Axle))
            .collect();
        assert_eq!(axles.len(), 2);
        for a in &axles {
            assert_eq!(a.direction, -1);
            assert!(
                (a.speed_mps as f64 - v).abs() / v < 0.005,
                "{}",
                a.speed_mps
            );
        }
        assert!(
            (axles[1].spacing_m - 2.5).abs() < 0.05,
            "{}",
            axles[1].spacing_m
        );
        let end = out
            .iter()
            .find(|e| e.event_kind() == Some(DetectorEventKind::PassEnd))
            .expect("end");
        assert_eq!(end.axle_count, 2);
        assert!(end.flags & result_flags::UNIDENTIFIED != 0);
    }

    #[test]
    fn a_beacon_with_no_train_is_reported() {
        let site = site();
        let mut det = Detector::new(&site, DetectorOptions::default(), Box::new(|_| [3; 16]));
        let train = TrainId {
            valid: 1,
            train_number: 77,
            ..TrainId::UNIDENTIFIED
        };
        det.push_beacon(&BeaconEvent {
            t_ns: 1_000_000_000,
            train,
            consist_only: 0,
            _reserved: [0; 7],
        });
        let out = feed(&mut det, &site, 70.0, |_, _| 0.0);
        let orphans: Vec<_> = out
            .iter()
            .filter(|e| e.event_kind() == Some(DetectorEventKind::OrphanBeacon))
            .collect();
        assert_eq!(orphans.len(), 1);
        assert_eq!(orphans[0].train, train);
        assert!(
            !out.iter()
                .any(|e| e.event_kind() == Some(DetectorEventKind::PassStart))
        );
    }

    #[test]
    fn zero_drift_and_noise_are_reported_in_health() {
        let site = site();
        let mut det = Detector::new(&site, DetectorOptions::default(), Box::new(|_| [4; 16]));
        // 2 kN offset drifting by 3 kN over 60 s of quiet track, ±0.5 kN noise.
        let _ = feed(&mut det, &site, 60.0, |ch, t| {
            let n =
                (((t * 2000.0) as u64 * 7919 + ch as u64 * 104_729) % 1000) as f64 / 1000.0 - 0.5;
            2.0 + 3.0 * t / 60.0 + n
        });
        let h = det.health();
        // The eight vertical bridges come first; then every other sampled
        // channel (all but the beacon reader), which this feed leaves
        // without a sample, and whose zero is not tracked.
        assert_eq!(h.n_channels as usize, site.channels.len() - 1);
        for i in 8..h.n_channels as usize {
            let ch = &site.channels[h.channel[i] as usize];
            assert_ne!(ch.kind, ChannelKind::VerticalBridge, "{}", ch.id);
            assert_eq!(h.latest_t_ns[i], i64::MIN, "{}", ch.id);
            assert!(h.zero_kn[i].is_nan(), "{}", ch.id);
            let counter = ch.kind == ChannelKind::AxleCounter;
            assert_eq!(
                h.counter_trust[i] == counter_trust::UNKNOWN,
                counter,
                "{}",
                ch.id
            );
        }
        for i in 0..8 {
            assert_eq!(
                site.channels[h.channel[i] as usize].kind,
                ChannelKind::VerticalBridge
            );
            assert!((h.zero_kn[i] - 5.0).abs() < 0.3, "zero {}", h.zero_kn[i]);
            assert!((h.drift_kn[i] - 3.0).abs() < 0.5, "drift {}", h.drift_kn[i]);
            assert!(
                h.noise_kn[i] > 0.1 && h.noise_kn[i] < 0.6,
                "noise {}",
                h.noise_kn[i]
            );
        }
    }

    #[test]
    fn an_axle_timed_at_one_station_only_runs_at_the_speed_of_the_one_before() {
        let site = site();
        let x: Vec<f64> = site
            .channels
            .iter()
            .map(|c| c.position_m.unwrap_or(0.0))
            .collect();
        let station = |ch: usize| {
            site.stations
                .iter()
                .position(|s| s.channels.iter().any(|c| c.as_usize() == ch))
        };
        // Four axles at 20 m/s, the first reaching position 0 at 1 s; the
        // third one's samples are lost while it is in every crib but those
        // of the third station.
        let v = 20.0;
        let offsets = [0.0, 2.5, 14.0, 16.5];
        let mut det = Detector::new(&site, DetectorOptions::default(), Box::new(|_| [2; 16]));
        let out = feed(&mut det, &site, 8.0, |ch, t| {
            let mut load = 0.0;
            for (k, off) in offsets.iter().enumerate() {
                let u = v * (t - 1.0) - off - x[ch];
                if u.abs() < 0.15 {
                    if k == 2 && station(ch) != Some(2) && u.abs() < 0.05 {
                        return f64::NAN;
                    }
                    load += 60.0;
                }
            }
            load
        });
        let axles: Vec<&DetectorEvent> = out
            .iter()
            .filter(|e| e.event_kind() == Some(DetectorEventKind::Axle))
            .collect();
        assert_eq!(axles.len(), 4);
        let third = axles[2];
        let timed = (0..third.n_stations as usize)
            .filter(|&s| third.station_t_ns[s] != DetectorEvent::NO_TIME)
            .count();
        assert_eq!(timed, 1, "{:?}", third.station_t_ns);
        assert!((third.speed_mps - 20.0).abs() < 0.2, "{}", third.speed_mps);
        assert_eq!(third.direction, 1);
        assert_eq!(third.flags & result_flags::DIRECTION_UNKNOWN, 0);
        assert_ne!(third.flags & result_flags::INCOMPLETE_STATIONS, 0);
        // At the first station (0.3 m) when the speed says.
        let first_t = 1.0 + (14.0 + site.stations[0].position_m) / v;
        assert!(
            (third.t_ns as f64 * 1e-9 - first_t).abs() < 1e-3,
            "{} against {first_t}",
            third.t_ns as f64 * 1e-9
        );
        assert!((third.spacing_m - 11.5).abs() < 0.05, "{}", third.spacing_m);
    }

    #[test]
    fn mode_prefers_the_majority() {
        assert_eq!(mode(&[16, 16, 16, 15]), Some(16));
        assert_eq!(mode(&[15, 16]), Some(16));
        assert_eq!(mode(&[]), None);
    }

    #[test]
    fn interpolation_is_linear() {
        assert_eq!(interpolate(1000, 0.0, 2000, 10.0, 5.0), 1500);
    }
}
