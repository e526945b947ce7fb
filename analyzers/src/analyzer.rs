//! The I/O-free analyser core: sample blocks and detector events in, axle,
//! vehicle and pass results out.
//!
//! Vertical wheel load (quasi-static): for every crib bridge, the median of
//! the zero-corrected samples in the central half of the crib window (the flat
//! top of the box the wheel draws), then the mean over the cribs of the rail.
//! The zero is the median of a quiet window just before the train (the
//! bridge's zero drifts slowly; it is never re-zeroed during a pass). The
//! dynamic peak is the highest sample over the full crib windows.

use std::cell::RefCell;
use std::collections::VecDeque;

use crate::accel::{self, Envelope};

use wayside_types::config::{ChannelKind, QpRule, SiteConfig, Thresholds};
use wayside_types::payload::{
    AlarmInfo, DetectorEvent, DetectorEventKind, ResultKind, ResultMessage, SampleBlock,
    WheelResult, alarm_codes, result_flags, wheel_flags,
};
use wayside_types::units::{Rail, kn_to_tonnes};

/// Samples kept per channel, seconds (covers the slowest axle of a long
/// train, plus the quiet window before it).
const RING_SECONDS: f64 = 120.0;
/// Quiet window used for the zero: from 1.5 s to 0.3 s before the first
/// wheel, and again from 1.5 s to 0.2 s before the pass ends (which is
/// usually the detector's quiet time after the last wheel left; see
/// `correct_zero` for a pass closed early).
const ZERO_WINDOW_NS: (i64, i64) = (1_500_000_000, 300_000_000);
const ZERO_AFTER_NS: (i64, i64) = (1_500_000_000, 200_000_000);
/// The shortest quiet window after a train that gives it a zero.
const MIN_ZERO_AFTER_NS: i64 = 100_000_000;
/// Beyond a crib's ends, a wheel still loads it over about a rail height
/// (the load spreads through the rail; `sim-rig/PHYSICS.md`), with margin.
const LOAD_SPREAD_M: f64 = 0.3;
/// A channel this far behind the newest one has gone silent.
const SILENT_NS: i64 = 2_000_000_000;
/// Half the axlebox zone a scanner reads (the simulator's and a typical
/// scanner's gate), m.
const BOX_GATE_HALF_M: f64 = 0.075;
/// Fraction of the crib length treated as the flat top, centred.
const FLAT_TOP_FRACTION: f64 = 0.5;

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
struct Ring {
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
    fn new(period_ns: i64) -> Ring {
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

    /// Time just after the newest sample.
    fn end_t(&self) -> i64 {
        match self.segments.back() {
            Some(&(i, t)) => t + (self.end_index() - i) as i64 * self.period_ns,
            None => 0,
        }
    }

    fn push_block(&mut self, t0: i64, values: &[f32]) {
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
    fn window_t(&self, from: i64, to: i64) -> Vec<(i64, f64)> {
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
    fn window(&self, from: i64, to: i64) -> Vec<f64> {
        self.window_t(from, to).into_iter().map(|s| s.1).collect()
    }
}

#[derive(Debug, Clone)]
struct Crib {
    site_index: usize,
    rail: Rail,
    station: usize,
    length_m: f64,
    x_m: f64,
}

#[derive(Debug, Clone, Default)]
struct PassState {
    id: [u8; 16],
    /// Zero of every channel from the quiet window before the train, and the
    /// time it stands for.
    zero: Vec<f64>,
    zero_t: i64,
    axles: Vec<ResultMessage>,
    axle_events: Vec<DetectorEvent>,
    vehicle_events: Vec<DetectorEvent>,
}

/// Counters for health reporting.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct AnalyzerStats {
    pub axles: u64,
    pub vehicles: u64,
    pub passes: u64,
    pub wheels_without_data: u64,
    /// Passes the detector ended without an axle (not reported).
    pub passes_without_axles: u64,
    /// Axles whose loads did not match their detection
    /// ([`result_flags::IMPLAUSIBLE_LOADS`]), as published at the pass end.
    pub implausible_axles: u64,
}

/// The analyser.
#[derive(Debug)]
pub struct Analyzer {
    cribs: Vec<Crib>,
    /// Lateral bridges (same crib geometry as the vertical ones).
    laterals: Vec<Crib>,
    /// Axlebox scanners: (site channel, rail, position m).
    scanners: Vec<(usize, Rail, f64)>,
    ambient: Option<usize>,
    /// Rail accelerometers: (site channel, rail, position m, sample rate Hz).
    accels: Vec<(usize, Rail, f64, f64)>,
    envelope: RefCell<Envelope>,
    wheel_diameter_m: f64,
    stations_x: Vec<f64>,
    min_qp_load_kn: f64,
    /// The detector's threshold for a wheel in a crib.
    wheel_on_kn: f64,
    th: Thresholds,
    /// Cross-talk per rail: vertical reads a·Q, lateral reads b·P.
    crosstalk: [(f64, f64); 2],
    /// Site channel index → ring.
    rings: Vec<Option<Ring>>,
    pending: VecDeque<DetectorEvent>,
    pass: Option<PassState>,
    ended: bool,
    stats: AnalyzerStats,
}

impl Analyzer {
    pub fn new(site: &SiteConfig) -> Analyzer {
        let mut cribs = Vec::new();
        let mut rings = vec![None; site.channels.len()];
        for (si, st) in site.stations.iter().enumerate() {
            for &ci in &st.channels {
                let Some(ch) = site.channel(ci) else { continue };
                if ch.kind != ChannelKind::VerticalBridge {
                    continue;
                }
                cribs.push(Crib {
                    site_index: ci.as_usize(),
                    rail: ch.rail.unwrap_or(Rail::A),
                    station: si,
                    length_m: ch.crib_length_m.unwrap_or(0.3),
                    x_m: ch.position_m.unwrap_or(0.0),
                });
                let period = (1e9 / ch.sample_rate_hz).round() as i64;
                rings[ci.as_usize()] = Some(Ring::new(period));
            }
        }
        let mut laterals = Vec::new();
        let mut scanners = Vec::new();
        let mut ambient = None;
        let mut accels = Vec::new();
        for ch in &site.channels {
            let period = (1e9 / ch.sample_rate_hz.max(1e-3)).round() as i64;
            match ch.kind {
                ChannelKind::LateralBridge => {
                    laterals.push(Crib {
                        site_index: ch.index.as_usize(),
                        rail: ch.rail.unwrap_or(Rail::A),
                        station: usize::MAX,
                        length_m: ch.crib_length_m.unwrap_or(0.3),
                        x_m: ch.position_m.unwrap_or(0.0),
                    });
                }
                ChannelKind::AxleboxScanner => {
                    scanners.push((
                        ch.index.as_usize(),
                        ch.rail.unwrap_or(Rail::A),
                        ch.position_m.unwrap_or(0.0),
                    ));
                }
                ChannelKind::AmbientTemperature => ambient = Some(ch.index.as_usize()),
                ChannelKind::RailAccelerometer => accels.push((
                    ch.index.as_usize(),
                    ch.rail.unwrap_or(Rail::A),
                    ch.position_m.unwrap_or(0.0),
                    ch.sample_rate_hz,
                )),
                _ => continue,
            }
            rings[ch.index.as_usize()] = Some(Ring::new(period));
        }
        Analyzer {
            cribs,
            laterals,
            scanners,
            ambient,
            accels,
            envelope: RefCell::new(Envelope::new()),
            wheel_diameter_m: site.detection.nominal_wheel_diameter_m,
            stations_x: site.stations.iter().map(|s| s.position_m).collect(),
            min_qp_load_kn: site.thresholds.min_vertical_for_qp_kn,
            wheel_on_kn: site.detection.wheel_on_kn,
            th: site.thresholds.clone(),
            crosstalk: [
                site.crosstalk.for_rail(Rail::A),
                site.crosstalk.for_rail(Rail::B),
            ],
            rings,
            pending: VecDeque::new(),
            pass: None,
            ended: false,
            stats: AnalyzerStats::default(),
        }
    }

    pub fn stats(&self) -> &AnalyzerStats {
        &self.stats
    }

    /// Takes a sample block; results it unblocks go to `out`.
    pub fn push_block(&mut self, b: &SampleBlock, out: &mut Vec<ResultMessage>) {
        if b.is_end_of_stream() {
            self.ended = true;
        } else {
            // A restarted acquisition stage streams on after its marker.
            self.ended = false;
            for col in 0..b.n_channels as usize {
                if let Some(Some(ring)) = self.rings.get_mut(b.channels[col] as usize) {
                    ring.push_block(b.t0_ns, b.column(col));
                }
            }
        }
        self.drain(out);
    }

    /// Detector events waiting for their samples.
    pub fn pending_events(&self) -> usize {
        self.pending.len()
    }

    /// Takes a detector event; results it completes go to `out`.
    pub fn push_event(&mut self, ev: &DetectorEvent, out: &mut Vec<ResultMessage>) {
        self.pending.push_back(*ev);
        self.drain(out);
    }

    /// The time up to which every crib channel has samples.
    fn horizon(&self) -> i64 {
        // Every channel with samples must have caught up; a channel that has
        // fallen silent (a dead bus) does not hold the results back.
        // The ambient temperature (10 Hz, read as a 30 s median) need not be
        // current: waiting for its next sample held every axle's results back
        // by up to its sample period (the alarm latency's tail).
        // Two passes over the rings instead of collecting their ends: this
        // runs for every block and event (the allocation was 7 % of the
        // analysers' CPU at live pace).
        let ends = || {
            self.rings
                .iter()
                .enumerate()
                .filter(|(i, _)| Some(*i) != self.ambient)
                .filter_map(|(_, r)| r.as_ref())
                .filter(|r| !r.data.is_empty())
                .map(|r| r.end_t())
        };
        let newest = ends().max().unwrap_or(i64::MIN);
        ends()
            .filter(|&e| newest - e < SILENT_NS)
            .min()
            .unwrap_or(i64::MIN)
    }

    /// Time until which the samples for an event must be in.
    fn needs_until(&self, ev: &DetectorEvent) -> i64 {
        match ev.event_kind() {
            Some(DetectorEventKind::Axle) => {
                let v = (ev.speed_mps as f64).max(0.05);
                let half = self.cribs.iter().map(|c| c.length_m).fold(0.3, f64::max) / 2.0;
                let margin = (half / v * 1e9) as i64 + 1_000_000;
                let cribs = ev.station_t_ns[..ev.n_stations as usize]
                    .iter()
                    .copied()
                    .filter(|&t| t != DetectorEvent::NO_TIME)
                    .max()
                    .unwrap_or(ev.t_ns);
                // The scanners may stand beyond the cribs.
                let scanners = self
                    .scanners
                    .iter()
                    .filter_map(|s| self.time_at(ev, s.2))
                    .max()
                    .unwrap_or(i64::MIN);
                // The rail accelerometers' revolution windows reach beyond
                // the last crib (in the decreasing direction, half a wheel
                // circumference past it): their evidence is added to the
                // corrected axles at the pass end, so that an axle's alarms
                // do not wait for it (60 ms at 75 km/h).
                cribs.max(scanners).saturating_add(margin)
            }
            Some(DetectorEventKind::PassStart) => ev.t_ns,
            // The corrected axles carry the accelerometers' evidence.
            Some(DetectorEventKind::PassEnd) => self
                .pass
                .as_ref()
                .filter(|p| p.id == ev.pass_id)
                .map_or(i64::MIN, |p| {
                    p.axle_events
                        .iter()
                        .map(|a| self.accel_needs(a))
                        .max()
                        .unwrap_or(i64::MIN)
                }),
            _ => i64::MIN,
        }
    }

    /// Time until which the accelerometers' samples for an axle must be in.
    fn accel_needs(&self, ev: &DetectorEvent) -> i64 {
        let reach = accel::half_window_m(self.wheel_diameter_m);
        self.accels
            .iter()
            .filter_map(|a| {
                let t1 = self.time_at(ev, a.2 - reach)?;
                let t2 = self.time_at(ev, a.2 + reach)?;
                Some(t1.max(t2) + (accel::PAD_S * 1e9) as i64)
            })
            .max()
            .unwrap_or(i64::MIN)
    }

    fn drain(&mut self, out: &mut Vec<ResultMessage>) {
        let horizon = self.horizon();
        while let Some(ev) = self.pending.front() {
            if !self.ended && self.needs_until(ev) > horizon {
                break;
            }
            let Some(ev) = self.pending.pop_front() else {
                break;
            };
            self.handle(&ev, out);
        }
    }

    fn handle(&mut self, ev: &DetectorEvent, out: &mut Vec<ResultMessage>) {
        match ev.event_kind() {
            Some(DetectorEventKind::PassStart) => {
                let zero =
                    self.rings
                        .iter()
                        .map(|r| {
                            r.as_ref()
                                .map(|r| {
                                    median(&mut r.window(
                                        ev.t_ns - ZERO_WINDOW_NS.0,
                                        ev.t_ns - ZERO_WINDOW_NS.1,
                                    ))
                                    .unwrap_or(0.0)
                                })
                                .unwrap_or(0.0)
                        })
                        .collect();
                self.pass = Some(PassState {
                    id: ev.pass_id,
                    zero,
                    zero_t: ev
                        .t_ns
                        .saturating_sub((ZERO_WINDOW_NS.0 + ZERO_WINDOW_NS.1) / 2),
                    axles: Vec::new(),
                    axle_events: Vec::new(),
                    vehicle_events: Vec::new(),
                });
            }
            Some(DetectorEventKind::Axle) => {
                // Published at once (alarms must not wait for the train) with
                // the zero from before the train; corrected at the pass end.
                let zero = self
                    .pass
                    .as_ref()
                    .map(|p| p.zero.clone())
                    .unwrap_or_default();
                let r = self.axle(ev, &|ch, _t| zero.get(ch).copied().unwrap_or(0.0));
                self.stats.wheels_without_data += r
                    .wheels
                    .iter()
                    .filter(|w| w.flags & wheel_flags::NO_DATA != 0)
                    .count() as u64;
                if let Some(p) = self.pass.as_mut().filter(|p| p.id == ev.pass_id) {
                    p.axles.push(r);
                    p.axle_events.push(*ev);
                }
                self.stats.axles += 1;
                out.push(r);
                // Alarms go out with the axle, before the train has left.
                for a in self.axle_alarms(&r) {
                    out.push(a);
                }
            }
            Some(DetectorEventKind::Vehicle) => {
                // Judged at once, from its axles as first published (the
                // detector announces a vehicle once its bogies are known
                // complete: the next vehicle's first axle, or the train's
                // run-on past it; so a shifted load is reported before a
                // long train has left), and summed again at the pass end
                // from the corrected axles.
                let th = self.th.imbalance_percent;
                if let Some(p) = self.pass.as_mut().filter(|p| p.id == ev.pass_id) {
                    let vr = vehicle_result(ev, &p.axles);
                    out.push(vr);
                    if vr.imbalance_percent as f64 >= th {
                        out.push(alarm(
                            &vr,
                            alarm_codes::VEHICLE_IMBALANCE,
                            2,
                            255,
                            vr.imbalance_percent,
                            th as f32,
                        ));
                    }
                    // A vehicle announced again (formed otherwise at the
                    // pass end) replaces its first announcement.
                    match p
                        .vehicle_events
                        .iter_mut()
                        .find(|v| v.vehicle_index == ev.vehicle_index)
                    {
                        Some(v) => *v = *ev,
                        None => {
                            p.vehicle_events.push(*ev);
                            self.stats.vehicles += 1;
                        }
                    }
                }
            }
            // Pulses that formed no axle are not a train: nothing to report
            // (the detector logs them).
            Some(DetectorEventKind::PassEnd) if ev.axle_count == 0 => {
                self.pass = None;
                self.stats.passes_without_axles += 1;
            }
            Some(DetectorEventKind::PassEnd) => {
                let mut r = ResultMessage::new(ResultKind::Pass, ev.pass_id);
                r.t_ns = ev.t_ns;
                r.flags = ev.flags;
                r.axle_count = ev.axle_count;
                r.direction = ev.direction;
                r.speed_mps = ev.speed_mps;
                r.start_t_ns = ev.first_axle_t_ns;
                r.end_t_ns = ev.t_ns;
                r.train = ev.train;
                if let Some(mut p) = self.pass.take() {
                    self.correct_zero(&mut p, ev.t_ns, out);
                    // The corrected vehicles replace the first ones; their
                    // alarms went out with them (as an axle's do).
                    for v in &p.vehicle_events {
                        let mut vr = vehicle_result(v, &p.axles);
                        // The train as the pass end knows it (its beacon
                        // may have come after the vehicle was announced).
                        vr.train = ev.train;
                        out.push(vr);
                    }
                    // Train-relative outliers: a box far above the median of
                    // its side of the train (absolute alarms already raised
                    // are not repeated).
                    for rail in 0..2 {
                        let plausible = || {
                            p.axles
                                .iter()
                                .filter(|a| a.flags & result_flags::IMPLAUSIBLE_LOADS == 0)
                        };
                        let mut temps: Vec<f64> = plausible()
                            .map(|a| a.wheels[rail].box_above_ambient_k as f64)
                            .filter(|t| t.is_finite())
                            .collect();
                        let Some(med) = median(&mut temps) else {
                            continue;
                        };
                        for a in plausible() {
                            let t = a.wheels[rail].box_above_ambient_k as f64;
                            if t.is_finite()
                                && t - med >= self.th.hot_box_outlier_k
                                && t < self.th.hot_box_above_ambient_k[0]
                            {
                                out.push(alarm(
                                    a,
                                    alarm_codes::HOT_BOX_OUTLIER,
                                    1,
                                    rail as u8,
                                    (t - med) as f32,
                                    self.th.hot_box_outlier_k as f32,
                                ));
                            }
                        }
                    }
                    for a in &p.axles {
                        for (k, w) in a.wheels.iter().enumerate() {
                            r.rail_load_kn[k] += w.vertical_kn;
                        }
                    }
                    // A wheel without any measurement leaves the train's
                    // totals incomplete: said in the report, not hidden.
                    if p.axles
                        .iter()
                        .any(|a| a.wheels.iter().any(|w| w.flags & wheel_flags::NO_DATA != 0))
                    {
                        r.flags |= result_flags::DATA_GAP;
                    }
                    // An axle timed over the whole site whose loads
                    // contradict its detection: the measurement chain has
                    // gone wrong (an axle that reached only the first
                    // stations before its train reversed is flagged
                    // itself, but says nothing of the chain).
                    let partial =
                        result_flags::INCOMPLETE_STATIONS | result_flags::DIRECTION_UNKNOWN;
                    let implausible = p
                        .axles
                        .iter()
                        .filter(|a| {
                            a.flags & result_flags::IMPLAUSIBLE_LOADS != 0 && a.flags & partial == 0
                        })
                        .count();
                    if implausible > 0 {
                        r.flags |= result_flags::IMPLAUSIBLE_LOADS;
                        self.stats.implausible_axles += implausible as u64;
                    }
                }
                r.total_load_kn = r.rail_load_kn[0] + r.rail_load_kn[1];
                r.mass_t = kn_to_tonnes(r.total_load_kn as f64) as f32;
                self.stats.passes += 1;
                out.push(r);
            }
            Some(DetectorEventKind::EndOfStream) => {
                out.push(ResultMessage::new(ResultKind::EndOfStream, [0; 16]));
            }
            // Not a result of the analysers (the detector logs it).
            Some(DetectorEventKind::OrphanBeacon) | None => {}
        }
    }

    /// Re-evaluates every axle of a finished pass with the zero interpolated
    /// between the quiet windows before and after the train (bridge zeros
    /// drift with temperature during a long train) and publishes the
    /// corrected values, which replace the first ones.
    fn correct_zero(&mut self, p: &mut PassState, end_t: i64, out: &mut Vec<ResultMessage>) {
        // The quiet track after the train: the window before the pass end,
        // but never reaching back to the last wheel. A pass closed on its
        // consist telegram ends a fraction of a second after its last axle,
        // so its window is short (or, for a slow train, absent: the zero
        // from before the train stands).
        let half = self.cribs.iter().map(|c| c.length_m).fold(0.3, f64::max) / 2.0;
        let last_exit = p.axle_events.last().map_or(i64::MIN, |ev| {
            let v = (ev.speed_mps as f64).max(0.05);
            let t = ev.station_t_ns[..ev.n_stations as usize]
                .iter()
                .copied()
                .filter(|&t| t != DetectorEvent::NO_TIME)
                .max()
                .unwrap_or(ev.t_ns);
            t.saturating_add(((half + LOAD_SPREAD_M) / v * 1e9) as i64)
        });
        let from = end_t.saturating_sub(ZERO_AFTER_NS.0).max(last_exit);
        let mut to = end_t.saturating_sub(ZERO_AFTER_NS.1);
        if to.saturating_sub(from) < MIN_ZERO_AFTER_NS {
            to = end_t;
        }
        let usable = to.saturating_sub(from) >= MIN_ZERO_AFTER_NS;
        let after: Vec<Option<f64>> = self
            .rings
            .iter()
            .map(|r| {
                r.as_ref()
                    .filter(|_| usable)
                    .and_then(|r| median(&mut r.window(from, to)))
            })
            .collect();
        let t_after = from + (to - from) / 2;
        let (z0, t0) = (p.zero.clone(), p.zero_t);
        let zero_at = |ch: usize, t: i64| -> f64 {
            let before = z0.get(ch).copied().unwrap_or(0.0);
            match after.get(ch).copied().flatten() {
                Some(z1) if t_after > t0 => {
                    let f = (t.saturating_sub(t0) as f64 / t_after.saturating_sub(t0) as f64)
                        .clamp(0.0, 1.0);
                    before + f * (z1 - before)
                }
                _ => before,
            }
        };
        let events = p.axle_events.clone();
        let mut corrected = Vec::with_capacity(events.len());
        for ev in &events {
            let r = self.axle(ev, &zero_at);
            corrected.push(r);
        }
        // An impact the accelerometer heard belongs to the wheel nearest it:
        // a wheel whose neighbour on the same rail heard far more was hearing
        // the neighbour.
        for k in 0..corrected.len() {
            for rail in 0..2 {
                let own = corrected[k].wheels[rail].accel_peak_mps2;
                let louder = [k.wrapping_sub(1), k + 1].into_iter().any(|j| {
                    corrected
                        .get(j)
                        .is_some_and(|n| n.wheels[rail].accel_peak_mps2 > 2.0 * own)
                });
                if louder {
                    corrected[k].wheels[rail].flags &= !wheel_flags::ACCEL_IMPACT;
                }
            }
        }
        for (old, new) in p.axles.iter_mut().zip(corrected) {
            // Only where the samples are still in the ring.
            if new
                .wheels
                .iter()
                .all(|w| w.flags & wheel_flags::NO_DATA == 0)
                || old
                    .wheels
                    .iter()
                    .any(|w| w.flags & wheel_flags::NO_DATA != 0)
            {
                *old = new;
                out.push(new);
            }
        }
    }

    /// The alarms one axle raises.
    fn axle_alarms(&self, r: &ResultMessage) -> Vec<ResultMessage> {
        let th = &self.th;
        let mut out = Vec::new();
        if r.flags & result_flags::IMPLAUSIBLE_LOADS != 0 {
            return out;
        }
        let level = |v: f64, levels: &[f64]| levels.iter().filter(|l| v >= **l).count() as u8;
        let nadal = th.nadal_limit();
        let mut box_alarm = false;
        for (k, w) in r.wheels.iter().enumerate() {
            if w.flags & wheel_flags::NO_DATA != 0 {
                continue;
            }
            let rail = k as u8;
            let lv = level(w.vertical_kn as f64, &th.wheel_load_kn);
            if lv > 0 {
                out.push(alarm(
                    r,
                    alarm_codes::WHEEL_LOAD,
                    lv,
                    rail,
                    w.vertical_kn,
                    th.wheel_load_kn[lv as usize - 1] as f32,
                ));
            }
            // Derailment coefficient: the configured rule's value against its
            // limit; the advisory level against the same value.
            let (qp, qp_limit) = match th.qp_rule {
                QpRule::QuasiStatic => (
                    w.derailment_coefficient as f64,
                    th.derailment_coefficient[1],
                ),
                QpRule::JapanShortEvent => (w.qp_peak as f64, w.qp_limit as f64),
                QpRule::En14363SlidingMean => {
                    (w.qp_sliding_mean as f64, th.derailment_coefficient[1])
                }
            };
            if qp.is_finite() && qp_limit.is_finite() {
                let lq = if qp >= qp_limit {
                    3
                } else if qp >= th.derailment_coefficient[0] {
                    1
                } else {
                    0
                };
                if lq > 0 {
                    out.push(alarm(
                        r,
                        alarm_codes::DERAILMENT_COEFFICIENT,
                        lq,
                        rail,
                        qp as f32,
                        if lq == 3 {
                            qp_limit as f32
                        } else {
                            th.derailment_coefficient[0] as f32
                        },
                    ));
                }
            }
            // Flange climb index against Nadal, from the sustained ratio (the
            // sliding mean under EN 14363, the quasi-static value otherwise):
            // a short flange hit does not climb.
            let sustained = if th.qp_rule == QpRule::En14363SlidingMean {
                w.qp_sliding_mean as f64
            } else {
                w.derailment_coefficient as f64
            };
            if sustained.is_finite() && sustained / nadal >= 1.0 {
                out.push(alarm(
                    r,
                    alarm_codes::FLANGE_CLIMB,
                    3,
                    rail,
                    (sustained / nadal) as f32,
                    1.0,
                ));
            }
            // Wheel flat: the impact level by its peak, at least advisory
            // when the dynamic ratio and the increment say so.
            if w.dynamic_ratio.is_finite() {
                let mut lf = level(w.peak_kn as f64, &th.impact_peak_kn);
                // The limit the peak crossed: the level's peak load, or for
                // the advisory by dynamic ratio and increment, the peak those
                // stand for on this wheel.
                let mut limit = if lf > 0 {
                    th.impact_peak_kn[lf as usize - 1]
                } else {
                    0.0
                };
                if lf == 0
                    && w.dynamic_ratio as f64 >= th.flat_dynamic_ratio
                    && w.impact_kn as f64 >= th.flat_impact_increment_kn
                {
                    lf = 1;
                    let p = w.vertical_kn as f64;
                    limit = (p * th.flat_dynamic_ratio).max(p + th.flat_impact_increment_kn);
                }
                if lf > 0 {
                    out.push(alarm(
                        r,
                        alarm_codes::WHEEL_FLAT,
                        lf,
                        rail,
                        w.peak_kn,
                        limit as f32,
                    ));
                }
            }
            let t = w.box_above_ambient_k as f64;
            if t.is_finite() && t >= th.hot_box_above_ambient_k[0] {
                let lb = if t >= th.hot_box_above_ambient_k[1] {
                    3
                } else {
                    2
                };
                let limit = th.hot_box_above_ambient_k[lb as usize - 2];
                out.push(alarm(
                    r,
                    alarm_codes::HOT_BOX,
                    lb,
                    rail,
                    t as f32,
                    limit as f32,
                ));
                box_alarm = true;
            }
        }
        let (ta, tb) = (
            r.wheels[0].box_above_ambient_k as f64,
            r.wheels[1].box_above_ambient_k as f64,
        );
        if !box_alarm
            && ta.is_finite()
            && tb.is_finite()
            && (ta - tb).abs() >= th.hot_box_differential_k
        {
            let rail = if ta > tb { 0 } else { 1 };
            out.push(alarm(
                r,
                alarm_codes::HOT_BOX_DIFFERENTIAL,
                2,
                rail,
                (ta - tb).abs() as f32,
                th.hot_box_differential_k as f32,
            ));
        }
        let u = r.unloading_ratio as f64;
        if u.is_finite() && u >= th.unloading_ratio[0] {
            let lu = if u >= th.unloading_ratio[1] { 3 } else { 1 };
            out.push(alarm(
                r,
                alarm_codes::UNLOADING,
                lu,
                r.unloaded_rail,
                u as f32,
                th.unloading_ratio[if lu == 3 { 1 } else { 0 }] as f32,
            ));
        }
        if r.imbalance_percent.is_finite() && r.imbalance_percent as f64 >= th.imbalance_percent {
            out.push(alarm(
                r,
                alarm_codes::AXLE_IMBALANCE,
                2,
                255,
                r.imbalance_percent,
                th.imbalance_percent as f32,
            ));
        }
        out
    }

    /// When the axle was (or will be) at track position `x`: the line
    /// through its times over the stations.
    fn time_at(&self, ev: &DetectorEvent, x: f64) -> Option<i64> {
        let pts: Vec<(f64, f64)> = self
            .stations_x
            .iter()
            .zip(&ev.station_t_ns[..ev.n_stations as usize])
            .filter(|(_, t)| **t != DetectorEvent::NO_TIME)
            .map(|(x, t)| (*x, (*t - ev.t_ns) as f64 * 1e-9))
            .collect();
        let n = pts.len() as f64;
        if pts.len() < 2 {
            return None;
        }
        let mx = pts.iter().map(|p| p.0).sum::<f64>() / n;
        let mt = pts.iter().map(|p| p.1).sum::<f64>() / n;
        let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
        let sxt: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - mt)).sum();
        if sxx <= 0.0 {
            return None;
        }
        let slope = sxt / sxx;
        let dt = mt + slope * (x - mx);
        // A standing or badly timed axle puts the position out of reach.
        (dt.is_finite() && dt.abs() < 600.0).then(|| ev.t_ns + (dt * 1e9) as i64)
    }

    /// The flat-top median of one bridge for an axle at time `t`.
    fn bridge_top(&self, c: &Crib, t: i64, v: f64, zero: f64) -> Option<f64> {
        let ring = self.rings[c.site_index].as_ref()?;
        let half_top = (FLAT_TOP_FRACTION * c.length_m / 2.0 / v * 1e9) as i64;
        let mut top: Vec<f64> = ring
            .window(t - half_top, t + half_top)
            .into_iter()
            .map(|x| x - zero)
            .collect();
        if top.is_empty() {
            // Very fast wheel: the nearest sample.
            let p = ring.period_ns / 2 + 1;
            top = ring
                .window(t - p, t + p)
                .into_iter()
                .map(|x| x - zero)
                .collect();
        }
        median(&mut top)
    }

    /// The ambient temperature (median of what the ring holds).
    fn ambient_c(&self) -> Option<f64> {
        let ring = self.rings[self.ambient?].as_ref()?;
        median(&mut ring.window(ring.end_t() - 30_000_000_000, ring.end_t()))
    }

    fn axle(&self, ev: &DetectorEvent, zero: &dyn Fn(usize, i64) -> f64) -> ResultMessage {
        let mut r = ResultMessage::new(ResultKind::Axle, ev.pass_id);
        r.t_ns = ev.t_ns;
        r.flags = ev.flags;
        r.axle_index = ev.axle_index;
        r.direction = ev.direction;
        r.speed_mps = ev.speed_mps;
        r.spacing_m = ev.spacing_m;
        r.acceleration_mps2 = ev.acceleration_mps2;
        r.train = ev.train;
        let v = (ev.speed_mps as f64).max(0.05);
        let dir = if ev.direction < 0 { -1.0 } else { 1.0 };
        for rail in [Rail::A, Rail::B] {
            let mut tops = Vec::new();
            let mut seen_cribs: Vec<(f64, f64)> = Vec::new();
            let mut peak = f64::NEG_INFINITY;
            let mut configured = 0u16;
            for c in self.cribs.iter().filter(|c| c.rail == rail) {
                configured += 1;
                let t = ev
                    .station_t_ns
                    .get(c.station)
                    .copied()
                    .unwrap_or(DetectorEvent::NO_TIME);
                if t == DetectorEvent::NO_TIME {
                    continue;
                }
                let Some(ring) = &self.rings[c.site_index] else {
                    continue;
                };
                let z = zero(c.site_index, t);
                let half = (c.length_m / 2.0 / v * 1e9) as i64;
                peak = peak.max(true_peak(&ring.window(t - half, t + half)) - z);
                if let Some(m) = self.bridge_top(c, t, v, z) {
                    tops.push(m);
                    seen_cribs.push((c.x_m, c.length_m));
                }
            }
            let w = &mut r.wheels[rail.index()];
            if tops.is_empty() {
                w.flags |= wheel_flags::NO_DATA;
                continue;
            }
            if (tops.len() as u16) < configured {
                w.flags |= wheel_flags::PARTIAL;
            }
            let fused = if tops.len() >= 3 {
                median(&mut tops).unwrap_or(0.0)
            } else {
                tops.iter().sum::<f64>() / tops.len() as f64
            };
            let peak = peak.max(fused);
            let flat_valid = v * 3.6 >= self.th.flat_min_speed_kmh && fused > 1.0;
            *w = WheelResult {
                vertical_kn: fused as f32,
                peak_kn: peak as f32,
                impact_kn: if flat_valid {
                    (peak - fused) as f32
                } else {
                    f32::NAN
                },
                dynamic_ratio: if flat_valid {
                    (peak / fused) as f32
                } else {
                    f32::NAN
                },
                lateral_kn: f32::NAN,
                derailment_coefficient: f32::NAN,
                box_above_ambient_k: f32::NAN,
                n_cribs: tops.len() as u16,
                coverage: coverage(&seen_cribs, std::f64::consts::PI * self.wheel_diameter_m)
                    as f32,
                flags: w.flags,
                ..WheelResult::EMPTY
            };
        }
        // Lateral force: the lateral bridges' flat tops, fused per rail; the
        // derailment coefficient only above the minimum vertical load.
        for rail in [Rail::A, Rail::B] {
            let mut tops = Vec::new();
            // Flat-top samples: (time, track position of the wheel, reading).
            let mut trace: Vec<(i64, f64, f64)> = Vec::new();
            for c in self.laterals.iter().filter(|c| c.rail == rail) {
                let Some(t) = self.time_at(ev, c.x_m) else {
                    continue;
                };
                let z = zero(c.site_index, t);
                if let Some(m) = self.bridge_top(c, t, v, z) {
                    tops.push(m);
                    // Unfiltered: a short flange hit lasts only a few samples.
                    let samples = self.flat_top_samples(c, t, v, z);
                    trace.extend(
                        samples
                            .into_iter()
                            .map(|(ts, q)| (ts, c.x_m + dir * v * (ts - t) as f64 * 1e-9, q)),
                    );
                }
            }
            let w = &mut r.wheels[rail.index()];
            if tops.is_empty() {
                continue;
            }
            let q_m = tops.iter().sum::<f64>() / tops.len() as f64;
            // Undo the bridges' cross-talk: [P_m, Q_m] = [[1, a], [b, 1]]·[P, Q].
            let (a, b) = self.crosstalk[rail.index()];
            let det = 1.0 - a * b;
            let p_m = w.vertical_kn as f64;
            let measured = w.flags & wheel_flags::NO_DATA == 0;
            let unmix = |q: f64| {
                if measured && det.abs() > 1e-6 {
                    (q - b * p_m) / det
                } else {
                    q
                }
            };
            if measured && det.abs() > 1e-6 {
                let p = (p_m - a * q_m) / det;
                if p_m != 0.0 {
                    w.peak_kn = (w.peak_kn as f64 * p / p_m) as f32;
                }
                w.vertical_kn = p as f32;
            }
            w.lateral_kn = unmix(q_m) as f32;
            if !(measured && (w.vertical_kn as f64) >= self.min_qp_load_kn) {
                w.flags |= wheel_flags::LIGHT_WHEEL;
                continue;
            }
            let p = w.vertical_kn as f64;
            w.derailment_coefficient = w.lateral_kn / w.vertical_kn;
            let ratios: Vec<(i64, f64, f64)> = trace
                .into_iter()
                .map(|(t, x, q)| (t, x, unmix(q) / p))
                .collect();
            let qp = evaluate_qp(&ratios, &self.th);
            w.qp_peak = qp.peak as f32;
            w.qp_event_ms = (qp.event_s * 1e3) as f32;
            w.qp_limit = qp.limit as f32;
            w.qp_sliding_mean = qp.sliding_mean as f32;
            if qp.unbounded {
                w.flags |= wheel_flags::QP_EVENT_UNBOUNDED;
            }
        }
        // Rail accelerometers: the impact evidence of the wheel nearest them.
        if v * 3.6 >= self.th.flat_min_speed_kmh {
            let reach = accel::half_window_m(self.wheel_diameter_m);
            for &(ch, rail, x, rate) in &self.accels {
                let (Some(ta), Some(tb), Some(ring)) = (
                    self.time_at(ev, x - reach),
                    self.time_at(ev, x + reach),
                    self.rings[ch].as_ref(),
                ) else {
                    continue;
                };
                let (t0, t1) = (ta.min(tb), ta.max(tb));
                let pad = (accel::PAD_S * 1e9) as i64;
                if ring.end_t() < t1 + pad {
                    // Not all in yet: judged with the corrected axle at the
                    // pass end.
                    continue;
                }
                let samples = ring.window_t(t0 - pad, t1 + pad);
                if samples.len() < 16 {
                    continue;
                }
                let values: Vec<f64> = samples.iter().map(|s| s.1).collect();
                let env = self.envelope.borrow_mut().envelope(&values, rate);
                let peak = samples
                    .iter()
                    .zip(&env)
                    .filter(|((t, _), _)| (t0..=t1).contains(t))
                    .map(|(_, e)| *e)
                    .fold(f64::NAN, f64::max);
                let w = &mut r.wheels[rail.index()];
                w.accel_peak_mps2 = peak as f32;
                if peak >= self.th.flat_rail_acceleration_mps2 {
                    w.flags |= wheel_flags::ACCEL_IMPACT;
                }
            }
        }
        // Axlebox temperature: the hottest reading while the box is in the
        // scanner's gate (from the axle's position and speed); readings
        // outside the gate (wheels, brake discs) are not box temperatures.
        let ambient = self.ambient_c();
        for &(ch, rail, x) in &self.scanners {
            let (Some(t), Some(amb), Some(ring)) =
                (self.time_at(ev, x), ambient, self.rings[ch].as_ref())
            else {
                continue;
            };
            let half = (BOX_GATE_HALF_M / v * 1e9) as i64;
            let hottest = ring
                .window(t - half, t + half)
                .into_iter()
                .fold(f64::NEG_INFINITY, f64::max);
            if hottest.is_finite() {
                r.wheels[rail.index()].box_above_ambient_k = (hottest - amb) as f32;
            }
        }
        let (a, b) = (
            r.wheels[0].vertical_kn as f64,
            r.wheels[1].vertical_kn as f64,
        );
        let measured = r.wheels.iter().all(|w| w.flags & wheel_flags::NO_DATA == 0);
        // The detector saw this axle on these bridges (a crib above
        // wheel_on_kn); if both wheels together read less than that, the
        // windows missed the wheels: the samples' timing or the wiring has
        // gone wrong. Flagged, and kept out of imbalances and alarms.
        if measured && a + b < self.wheel_on_kn {
            for w in &mut r.wheels {
                w.flags |= wheel_flags::IMPLAUSIBLE;
            }
            r.flags |= result_flags::IMPLAUSIBLE_LOADS;
        } else if measured && a + b > 0.0 {
            r.imbalance_percent = (100.0 * (a - b).abs() / (a + b)) as f32;
            r.unloading_ratio = ((a - b).abs() / (a + b)) as f32;
            r.unloaded_rail = if a < b { 0 } else { 1 };
        }
        r
    }

    /// The zero-corrected samples of a bridge's flat top for an axle at `t`.
    fn flat_top_samples(&self, c: &Crib, t: i64, v: f64, zero: f64) -> Vec<(i64, f64)> {
        let Some(ring) = self.rings[c.site_index].as_ref() else {
            return Vec::new();
        };
        let half_top = (FLAT_TOP_FRACTION * c.length_m / 2.0 / v * 1e9) as i64;
        ring.window_t(t - half_top, t + half_top)
            .into_iter()
            .map(|(t, x)| (t, x - zero))
            .collect()
    }
}

/// An alarm raised by an axle or vehicle result.
fn alarm(
    r: &ResultMessage,
    code: u16,
    level: u8,
    rail: u8,
    value: f32,
    limit: f32,
) -> ResultMessage {
    let mut a = *r;
    a.kind = ResultKind::Alarm as u32;
    a.alarm = AlarmInfo {
        code,
        level,
        rail,
        value,
        limit,
    };
    a
}

/// A vehicle's loads from its axles.
fn vehicle_result(ev: &DetectorEvent, axles: &[ResultMessage]) -> ResultMessage {
    let mut r = ResultMessage::new(ResultKind::Vehicle, ev.pass_id);
    r.t_ns = ev.t_ns;
    r.vehicle_index = ev.vehicle_index;
    r.axle_index = ev.axle_index;
    r.axle_count = ev.axle_count;
    r.direction = ev.direction;
    r.train = ev.train;
    let first = ev.axle_index as usize;
    let last = first + ev.axle_count as usize;
    for a in axles
        .iter()
        .filter(|a| (a.axle_index as usize) >= first && (a.axle_index as usize) < last)
    {
        for (k, w) in a.wheels.iter().enumerate() {
            r.rail_load_kn[k] += w.vertical_kn;
        }
        r.speed_mps += a.speed_mps / ev.axle_count.max(1) as f32;
    }
    r.total_load_kn = r.rail_load_kn[0] + r.rail_load_kn[1];
    r.mass_t = kn_to_tonnes(r.total_load_kn as f64) as f32;
    let complete = axles
        .iter()
        .filter(|a| (a.axle_index as usize) >= first && (a.axle_index as usize) < last)
        .all(|a| {
            a.flags & result_flags::IMPLAUSIBLE_LOADS == 0
                && a.wheels.iter().all(|w| w.flags & wheel_flags::NO_DATA == 0)
        });
    if r.total_load_kn > 0.0 && complete {
        r.imbalance_percent =
            100.0 * (r.rail_load_kn[0] - r.rail_load_kn[1]).abs() / r.total_load_kn;
    }
    // Per bogie (the vehicle's leading and trailing halves): left/right and
    // diagonal (twist) imbalance, leading A + trailing B against leading B +
    // trailing A, and the unloading ratio; the vehicle keeps the worst
    // bogie's diagonal imbalance and unloading.
    let mine: Vec<&ResultMessage> = axles
        .iter()
        .filter(|a| (a.axle_index as usize) >= first && (a.axle_index as usize) < last)
        .collect();
    let half = mine.len() / 2;
    let mut worst = f32::NAN;
    let mut worst_unloading = f32::NAN;
    if half >= 2 && complete {
        for (k, bogie) in [&mine[..half], &mine[half..]].into_iter().enumerate() {
            let (lead, trail) = (bogie[0], bogie[bogie.len() - 1]);
            let sum_a: f32 = bogie.iter().map(|a| a.wheels[0].vertical_kn).sum();
            let sum_b: f32 = bogie.iter().map(|a| a.wheels[1].vertical_kn).sum();
            let total = sum_a + sum_b;
            let d = (lead.wheels[0].vertical_kn + trail.wheels[1].vertical_kn)
                - (lead.wheels[1].vertical_kn + trail.wheels[0].vertical_kn);
            if total > 0.0 {
                let pct = 100.0 * d.abs() / total;
                worst = if worst.is_nan() { pct } else { worst.max(pct) };
                r.bogie_imbalance_percent[k] = 100.0 * (sum_a - sum_b).abs() / total;
                r.bogie_diagonal_percent[k] = pct;
                let u = (sum_a - sum_b).abs() / total;
                r.bogie_unloading_ratio[k] = u;
                if worst_unloading.is_nan() || u > worst_unloading {
                    worst_unloading = u;
                    r.unloaded_rail = if sum_a < sum_b { 0 } else { 1 };
                }
            }
        }
    }
    r.unloading_ratio = worst_unloading;
    r.diagonal_imbalance_percent = worst;
    r
}

/// Half-width of the Lanczos kernel and the upsampling factor of
/// [`true_peak`].
const LANCZOS_A: i32 = 4;
const UPSAMPLE: i32 = 8;

/// The highest value of a band-limited signal between its samples: the
/// samples are interpolated (Lanczos, a = 4) at 1/8 of a sample period
/// around the highest sample. A short impact through the bridge amplifier's
/// bandwidth (a quarter of the sample rate) spans only a few samples, and the
/// highest sample can miss its crest by a quarter of a period.
fn true_peak(x: &[f64]) -> f64 {
    let Some((i, &m)) = x.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)) else {
        return f64::NEG_INFINITY;
    };
    let lanczos = |u: f64| -> f64 {
        if u == 0.0 {
            1.0
        } else if u.abs() >= LANCZOS_A as f64 {
            0.0
        } else {
            let pu = std::f64::consts::PI * u;
            LANCZOS_A as f64 * pu.sin() * (pu / LANCZOS_A as f64).sin() / (pu * pu)
        }
    };
    let mut best = m;
    for k in -UPSAMPLE..=UPSAMPLE {
        let pos = i as f64 + k as f64 / UPSAMPLE as f64;
        let lo = (pos.floor() as i64 - LANCZOS_A as i64 + 1).max(0) as usize;
        let hi = ((pos.floor() as i64 + LANCZOS_A as i64) as usize).min(x.len() - 1);
        if hi < lo
            || lo == 0 && pos < (LANCZOS_A - 1) as f64
            || hi == x.len() - 1 && pos > (x.len() as i32 - LANCZOS_A) as f64
        {
            // Too near the window's edge for the kernel: the samples only.
            continue;
        }
        let v: f64 = (lo..=hi).map(|j| x[j] * lanczos(pos - j as f64)).sum();
        best = best.max(v);
    }
    best
}

/// The fraction of a wheel's circumference that rolled over the given crib
/// windows `(centre, length)`: each window covers an arc of its length, at
/// the window's position modulo the circumference.
fn coverage(cribs: &[(f64, f64)], circumference: f64) -> f64 {
    if cribs.is_empty() || circumference <= 0.0 {
        return 0.0;
    }
    // Arcs as intervals on [0, C), split where they wrap.
    let mut arcs: Vec<(f64, f64)> = Vec::new();
    for &(x, l) in cribs {
        if l >= circumference {
            return 1.0;
        }
        let a = (x - l / 2.0).rem_euclid(circumference);
        let b = a + l;
        if b <= circumference {
            arcs.push((a, b));
        } else {
            arcs.push((a, circumference));
            arcs.push((0.0, b - circumference));
        }
    }
    arcs.sort_by(|p, q| p.0.total_cmp(&q.0));
    let mut covered = 0.0;
    let mut cur: Option<(f64, f64)> = None;
    for (a, b) in arcs {
        cur = match cur {
            Some((ca, cb)) if a <= cb => Some((ca, cb.max(b))),
            Some((ca, cb)) => {
                covered += cb - ca;
                Some((a, b))
            }
            None => Some((a, b)),
        };
    }
    if let Some((ca, cb)) = cur {
        covered += cb - ca;
    }
    (covered / circumference).min(1.0)
}

/// What the derailment-coefficient rules make of one wheel's ratio trace.
#[derive(Debug, Clone, Copy, PartialEq)]
struct QpEvaluation {
    peak: f64,
    /// Upper bound of the time above the base limit, s (0: never above;
    /// infinite: the event reached the end of the measured zone).
    event_s: f64,
    unbounded: bool,
    /// The Japanese short-event limit for this event.
    limit: f64,
    /// Highest sliding-window mean.
    sliding_mean: f64,
}

/// Evaluates a trace of `(time ns, track position m, lateral/vertical)`
/// samples from the lateral bridges' flat tops.
///
/// Japanese short-event rule: the limit is the base limit, or
/// coefficient / t for an event shorter than the rule's maximum duration t.
/// The site sees the wheel only over its crib windows, so an event's
/// duration is bounded by the nearest samples below the limit on either side;
/// an event that reaches the first or last sample may have lasted longer, and
/// the base limit applies (conservative).
///
/// EN 14363-style sliding mean: the mean of the ratio over every window of
/// the configured length (stepped along the measured zone); when the zone is
/// shorter than a window, the one window holding all of it.
fn evaluate_qp(trace: &[(i64, f64, f64)], th: &Thresholds) -> QpEvaluation {
    let base = th.derailment_coefficient[1];
    let mut by_t: Vec<(i64, f64)> = trace.iter().map(|s| (s.0, s.2)).collect();
    by_t.sort_by_key(|s| s.0);
    let peak = by_t.iter().map(|s| s.1).fold(f64::NAN, f64::max);
    let above: Vec<usize> = (0..by_t.len()).filter(|&i| by_t[i].1 > base).collect();
    let (event_s, unbounded) = match (above.first(), above.last()) {
        (Some(&i1), Some(&i2)) => {
            if i1 == 0 || i2 + 1 >= by_t.len() {
                (f64::INFINITY, true)
            } else {
                ((by_t[i2 + 1].0 - by_t[i1 - 1].0) as f64 * 1e-9, false)
            }
        }
        _ => (0.0, false),
    };
    let limit = if event_s > 0.0 && event_s < th.qp_short_event_max_s {
        th.qp_short_event_coefficient_s / event_s
    } else {
        base
    };
    let mut by_x: Vec<(f64, f64)> = trace.iter().map(|s| (s.1, s.2)).collect();
    by_x.sort_by(|a, b| a.0.total_cmp(&b.0));
    let sliding_mean = match (by_x.first(), by_x.last()) {
        (Some(&(x0, _)), Some(&(x1, _))) if x1 - x0 > th.qp_sliding_window_m => {
            let mut best = f64::NAN;
            let mut start = x0;
            while start + th.qp_sliding_window_m <= x1 + 1e-9 {
                let end = start + th.qp_sliding_window_m;
                let inside: Vec<f64> = by_x
                    .iter()
                    .filter(|s| s.0 >= start && s.0 <= end)
                    .map(|s| s.1)
                    .collect();
                if !inside.is_empty() {
                    best = best.max(inside.iter().sum::<f64>() / inside.len() as f64);
                }
                start += th.qp_sliding_step_m;
            }
            best
        }
        (Some(_), Some(_)) => by_x.iter().map(|s| s.1).sum::<f64>() / by_x.len() as f64,
        _ => f64::NAN,
    };
    QpEvaluation {
        peak,
        event_s,
        unbounded,
        limit,
        sliding_mean,
    }
}

fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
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

    #[test]
    fn a_pass_that_formed_no_axle_is_not_reported() {
        let site = SiteConfig::from_toml_str(
            wayside_types::REFERENCE_SITE_TOML,
            std::path::Path::new("/etc/wayside"),
        )
        .expect("reference site");
        let mut an = Analyzer::new(&site);
        let mut out = Vec::new();
        let mut eos = SampleBlock::empty();
        eos.flags = wayside_types::payload::block_flags::END_OF_STREAM;
        an.push_block(&eos, &mut out);
        let id = [7; 16];
        an.push_event(
            &DetectorEvent::new(DetectorEventKind::PassStart, id, 1_000),
            &mut out,
        );
        let end = DetectorEvent::new(DetectorEventKind::PassEnd, id, 2_000);
        an.push_event(&end, &mut out);
        assert!(out.is_empty(), "{out:?}");
        assert_eq!(an.stats().passes_without_axles, 1);
        assert_eq!(an.stats().passes, 0);
        // The same pass with an axle counted is reported.
        let mut end = end;
        end.axle_count = 1;
        an.push_event(
            &DetectorEvent::new(DetectorEventKind::PassStart, id, 3_000),
            &mut out,
        );
        an.push_event(&end, &mut out);
        assert_eq!(
            out.iter()
                .filter(|r| r.result_kind() == Some(ResultKind::Pass))
                .count(),
            1
        );
    }

    fn thresholds() -> Thresholds {
        SiteConfig::from_toml_str(
            wayside_types::REFERENCE_SITE_TOML,
            std::path::Path::new("/etc/wayside"),
        )
        .expect("reference site")
        .thresholds
    }

    #[test]
    fn coverage_is_the_union_of_the_window_arcs() {
        let c = 2.0;
        // Two 0.3 m windows 2 m apart land on the same arc.
        assert!((coverage(&[(0.5, 0.3), (2.5, 0.3)], c) - 0.15).abs() < 1e-12);
        // Overlapping and wrapping arcs.
        assert!((coverage(&[(0.1, 0.4), (0.3, 0.4)], c) - 0.3).abs() < 1e-12);
        assert!((coverage(&[(1.9, 0.4)], c) - 0.2).abs() < 1e-12);
        assert_eq!(coverage(&[], c), 0.0);
        assert_eq!(coverage(&[(0.0, 3.0)], c), 1.0);
    }

    /// A trace at 0.5 ms steps over two cribs 0.6 m apart at 25 m/s.
    fn trace(f: impl Fn(i64) -> f64) -> Vec<(i64, f64, f64)> {
        let mut v = Vec::new();
        for crib in [0i64, 24_000_000] {
            for k in -6..=6 {
                let t = crib + k * 500_000;
                v.push((t, t as f64 * 25e-9, f(t)));
            }
        }
        v
    }

    #[test]
    fn short_event_rule_bounds_the_event_by_the_samples_around_it() {
        let th = thresholds();
        // Above 0.8 for three samples inside the first crib's flat top.
        let ev = evaluate_qp(
            &trace(|t| {
                if (-500_000..=500_000).contains(&t) {
                    1.2
                } else {
                    0.3
                }
            }),
            &th,
        );
        assert_eq!(ev.peak, 1.2);
        assert!(!ev.unbounded);
        assert!((ev.event_s - 0.002).abs() < 1e-12, "{ev:?}");
        assert!((ev.limit - 0.04 / 0.002).abs() < 1e-9);
        // Reaching the end of the zone: unbounded, the base limit applies.
        let ev = evaluate_qp(&trace(|t| if t > 20_000_000 { 1.2 } else { 0.3 }), &th);
        assert!(ev.unbounded && ev.event_s.is_infinite() && ev.limit == 0.8);
        // Never above: no event, base limit.
        let ev = evaluate_qp(&trace(|_| 0.5), &th);
        assert_eq!((ev.event_s, ev.limit, ev.unbounded), (0.0, 0.8, false));
        assert!((ev.sliding_mean - 0.5).abs() < 1e-12);
    }

    #[test]
    fn sliding_mean_steps_along_a_zone_longer_than_the_window() {
        let mut th = thresholds();
        th.qp_sliding_window_m = 0.5;
        th.qp_sliding_step_m = 0.1;
        // 0.2 on the first crib (x ≈ 0), 0.6 on the second (x ≈ 0.6 m).
        let ev = evaluate_qp(&trace(|t| if t > 10_000_000 { 0.6 } else { 0.2 }), &th);
        assert!((ev.sliding_mean - 0.6).abs() < 1e-12, "{ev:?}");
        // With the zone inside one window: the mean of everything.
        let ev = evaluate_qp(
            &trace(|t| if t > 10_000_000 { 0.6 } else { 0.2 }),
            &thresholds(),
        );
        assert!((ev.sliding_mean - 0.4).abs() < 1e-12, "{ev:?}");
    }

    #[test]
    fn true_peak_finds_the_crest_between_samples() {
        // A 500 Hz tone at 2 kHz, sampled 45 degrees off its crest.
        let x: Vec<f64> = (0..40)
            .map(|i| (std::f64::consts::PI / 2.0 * i as f64 + std::f64::consts::PI / 4.0).cos())
            .collect();
        let sampled = x.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        assert!((sampled - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-3);
        let p = true_peak(&x);
        assert!(p > 0.97 && p < 1.03, "{p}");
        assert_eq!(true_peak(&[]), f64::NEG_INFINITY);
        assert_eq!(true_peak(&[3.0]), 3.0);
    }

    #[test]
    fn median_of_even_and_odd() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&mut [4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(median(&mut []), None);
    }
}
