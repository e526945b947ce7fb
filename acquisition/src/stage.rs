//! The acquisition stage: a frame source bound to the iceoryx2 sample and
//! beacon services.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::port::{LoanError, SendError};
use wayside_types::payload::{BeaconEvent, BusHealth, SampleBlock};
use wayside_types::services::{self, BEACONS, BUS_HEALTH, DropCounter, PortError, SAMPLES};

use crate::assembler::{AcquisitionStats, Assembler, Output};
use crate::codec::WireFormat;
use crate::frame::FrameRecord;
use crate::source::{FrameSource, SourceError, SourceEvent};

/// The loop reads the clock (for its 20 ms housekeeping) at most once in
/// this many turns.
const CHECK_EVERY_TURNS: u32 = 16;

/// Frames one turn of the loop takes at most, when they are at hand: what
/// they complete is published at the end of the turn (a run of 64 frames
/// takes about 10 µs in a replay; live, a turn has the few frames due).
const FRAME_RUN: usize = 64;

/// In a rush (a replay), the consumers are woken once this many blocks
/// and beacon readings have been published since the last time; at live
/// pace, once a round (see [`Driver::drained`]).
const RING_EVERY: usize = 32;

/// How the stage runs.
#[derive(Debug, Clone)]
pub struct AcquisitionOptions {
    /// iceoryx2 namespace shared by the stages of one appliance.
    pub namespace: String,
    /// Before publishing, wait this long for the pass detector and the
    /// analysers to subscribe (so that a replay loses nothing at start).
    pub wait_for_consumers: Duration,
    /// Sample-service subscribers to wait for.
    pub expected_consumers: usize,
    /// At the end of a log, stay until the consumers have left (a replay,
    /// whose stages all end with the stream; see
    /// [`services::linger_for_consumers`]). Consumers that run on have long
    /// been connected.
    pub linger_at_end: bool,
}

/// Why the stage stopped with an error.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AcquisitionError {
    #[error(transparent)]
    Port(#[from] PortError),
    #[error(transparent)]
    Source(#[from] SourceError),
    #[error("cannot loan a sample to publish on {service}")]
    Loan {
        service: &'static str,
        source: LoanError,
    },
    #[error("cannot publish on {service}")]
    Publish {
        service: &'static str,
        source: SendError,
    },
}

/// Reads `source` until it ends or `stop` is raised, publishing sample blocks
/// and beacon readings. Returns the counters.
// Long: the loop shares its ports, bell, counters and clocks with the set-up
// and the report at the end.
pub fn run(
    wire: WireFormat,
    source: &mut dyn FrameSource,
    options: &AcquisitionOptions,
    stop: Arc<AtomicBool>,
) -> Result<AcquisitionStats, AcquisitionError> {
    let node = services::create_node(&options.namespace, "acquisition")?;
    let sample_service = services::open_edge::<SampleBlock>(&node, &SAMPLES)?;
    let beacon_service = services::open_edge::<BeaconEvent>(&node, &BEACONS)?;
    let drops = Arc::new(DropCounter::default());
    let samples = services::publisher(&sample_service, &SAMPLES, stop.clone(), drops.clone())?;
    let beacons = services::publisher(&beacon_service, &BEACONS, stop.clone(), drops.clone())?;
    let health_service = services::open_edge::<BusHealth>(&node, &BUS_HEALTH)?;
    let health_drops = Arc::new(DropCounter::default());
    let health = services::publisher(&health_service, &BUS_HEALTH, stop.clone(), health_drops)?;
    let mut report = services::StageReporter::new(
        &node,
        wayside_types::liveness::Stage::Acquisition,
        stop.clone(),
    )?;

    let seen = services::wait_for_subscribers(
        &node,
        &sample_service,
        options.expected_consumers,
        options.wait_for_consumers,
        &stop,
    );
    if seen < options.expected_consumers {
        tracing::warn!(
            seen,
            expected = options.expected_consumers,
            "starting before all consumers subscribed to the sample service"
        );
    }
    use iceoryx2::port::update_connections::UpdateConnections as _;
    let _ = samples.update_connections();
    let _ = beacons.update_connections();

    tracing::info!(source = %source.describe(), "acquisition started");
    let mut driver = Driver::new(wire);
    if source.live() {
        driver.set_live();
    }
    let mut last_health: Option<BusHealth> = None;
    let mut out = Vec::with_capacity(16);
    let mut last_check = Instant::now();
    let started = Instant::now();

    // The consumers (detector, analysers) sleep until this rings.
    let bell = services::ringer(&node, &services::SAMPLES_BELL)?;
    let mut unrung = 0usize;
    let mut ring_if = |published: usize, now: bool| {
        unrung += published;
        if unrung > 0 && (now || unrung >= RING_EVERY) {
            bell.ring();
            unrung = 0;
        }
    };

    // Published blocks go back to the assembler to be filled again.
    let mut sent_blocks: Vec<Box<SampleBlock>> = Vec::with_capacity(16);
    let publish = |out: &mut Vec<Output>,
                   sent_blocks: &mut Vec<Box<SampleBlock>>|
     -> Result<usize, AcquisitionError> {
        let n = out.len();
        for o in out.drain(..) {
            match o {
                Output::Block(b) => {
                    let s = samples
                        .loan_uninit()
                        .map_err(|source| AcquisitionError::Loan {
                            service: SAMPLES.name,
                            source,
                        })?;
                    s.write_payload(*b)
                        .send()
                        .map_err(|source| AcquisitionError::Publish {
                            service: SAMPLES.name,
                            source,
                        })?;
                    sent_blocks.push(b);
                }
                Output::Beacon(ev) => {
                    let s = beacons
                        .loan_uninit()
                        .map_err(|source| AcquisitionError::Loan {
                            service: BEACONS.name,
                            source,
                        })?;
                    s.write_payload(ev)
                        .send()
                        .map_err(|source| AcquisitionError::Publish {
                            service: BEACONS.name,
                            source,
                        })?;
                }
            }
        }
        Ok(n)
    };

    // Turns since the clock was last read. A replay makes millions of
    // turns a second: the clock is read every few dozen frames, or after a
    // turn that found nothing (a live source between its frames).
    let mut unchecked_turns = 0u32;
    // The source came to its end (a log), rather than the stage being stopped.
    let mut source_ended = false;
    loop {
        wayside_types::liveness::beat(wayside_types::liveness::Stage::Acquisition);
        unchecked_turns += 1;
        let check = unchecked_turns >= CHECK_EVERY_TURNS || driver.idle;
        if check {
            unchecked_turns = 0;
        }
        if check && last_check.elapsed() >= Duration::from_millis(20) {
            last_check = Instant::now();
            // Not every frame: the clock reads would cost more than the frame.
            if report.due() {
                let s = driver.asm.stats();
                report.health.received = s.frames + s.scans;
                report.health.sent = s.blocks;
                report.health.dropped = drops.dropped.load(Ordering::Relaxed);
            }
            report.publish_if_due();
            if !services::wait(&node, Duration::ZERO) {
                stop.store(true, Ordering::Relaxed);
            }
        }
        if stop.load(Ordering::Relaxed) {
            // The end-of-stream marker tells the stages downstream that
            // nothing follows: the pass on the site is closed and stored.
            driver.asm.finish_stopped(&mut out);
            let n = publish(&mut out, &mut sent_blocks)?;
            ring_if(n, true);
            break;
        }
        let more = driver.step(source, Duration::from_millis(50), &mut out)?;
        let n = if out.is_empty() {
            0
        } else {
            publish(&mut out, &mut sent_blocks)?
        };
        // Once a round, or when the stream ends.
        ring_if(n, driver.drained() || !more);
        for b in sent_blocks.drain(..) {
            driver.asm.recycle(b);
        }
        if let Some(h) = source.bus_health() {
            // Loss-tolerant (the next snapshot replaces it): a failure is logged, not fatal.
            match health.loan_uninit() {
                Ok(s) => {
                    if let Err(e) = s.write_payload(h).send() {
                        tracing::debug!("bus health not sent: {e:?}");
                    }
                }
                Err(e) => tracing::debug!("bus health not sent: {e:?}"),
            }
            last_health = Some(h);
        }
        if !more {
            source_ended = true;
            break;
        }
    }

    let mut stats = driver.stats(source);
    stats.dropped_blocks = drops.dropped.load(Ordering::Relaxed);
    tracing::info!(
        frames = stats.frames,
        blocks = stats.blocks,
        bad_lines = stats.bad_lines,
        unknown_ids = stats.unknown_id_frames,
        lost_frames = stats.lost_frames,
        timeline_restarts = stats.timeline_restarts,
        delivery_stalls = stats.delivery_stalls,
        dropped_blocks = stats.dropped_blocks,
        elapsed_s = started.elapsed().as_secs_f64(),
        "acquisition finished"
    );
    if let Some(h) = last_health {
        for i in 0..h.n_buses as usize {
            tracing::info!(
                bus = i,
                frames = h.frames[i],
                fd_frames = h.fd_frames[i],
                error_frames = h.error_frames[i],
                bus_off = h.bus_off[i],
                error_passive = h.error_passive[i],
                kernel_drops = h.kernel_drops[i],
                read_errors = h.read_errors[i],
                reopens = h.reopens[i],
                silences = h.silences[i],
                faults = %wayside_types::payload::bus_faults::names(h.faults[i]),
                "CAN bus health at stop"
            );
        }
    }
    if source_ended && options.linger_at_end {
        // Until the detector, the analysers and storage's sampler have taken
        // the last blocks.
        let left = services::linger_for_consumers(&node, || {
            services::subscriber_count(&sample_service)
                + services::subscriber_count(&beacon_service)
        });
        if !left {
            tracing::debug!("ended with consumers still subscribed after the drain limit");
        }
    }
    Ok(stats)
}

/// The stage's loop without its transport: a source read into an
/// [`Assembler`]. The stage publishes what [`Driver::step`] produces; tests
/// and tools collect it.
#[derive(Debug)]
pub struct Driver {
    asm: Assembler,
    latest_ns: i64,
    /// The last step found nothing to take.
    idle: bool,
    /// The last step took everything that was at hand: the source's round
    /// is over (or it had none).
    drained: bool,
    /// A frame the last step found at hand beyond its run: the next step
    /// starts with it.
    carry: Option<FrameRecord>,
    /// The source is live: blocks close at the end of each round
    /// ([`crate::ROUND_CLOSE_SPAN_NS`]) and after [`crate::LIVE_BLOCK_SPAN_NS`].
    live: bool,
}

impl Driver {
    pub fn new(wire: WireFormat) -> Driver {
        Driver {
            asm: Assembler::new(wire),
            latest_ns: i64::MIN,
            idle: false,
            drained: false,
            carry: None,
            live: false,
        }
    }

    /// For a live source: short blocks, closed at the end of each round.
    pub fn set_live(&mut self) {
        self.live = true;
        self.asm
            .set_max_block_span(crate::assembler::LIVE_BLOCK_SPAN_NS);
    }

    /// Whether the last step took everything that was at hand (the end of
    /// a live round: what it completed is best announced now).
    pub fn drained(&self) -> bool {
        self.drained
    }

    /// Takes the source's next event (waiting at most `timeout`) and appends
    /// what it completes to `out`. Returns false once the source has ended
    /// (the end-of-stream marker is then in `out`).
    pub fn step(
        &mut self,
        source: &mut dyn FrameSource,
        timeout: Duration,
        out: &mut Vec<Output>,
    ) -> Result<bool, SourceError> {
        let event = match self.carry.take() {
            Some(f) => SourceEvent::Frame(f),
            None => source.next_event(timeout)?,
        };
        self.idle = matches!(event, SourceEvent::Idle);
        self.drained = true;
        match event {
            SourceEvent::Frame(f) => {
                self.latest_ns = self.latest_ns.max(f.t_ns);
                self.asm.push(&f, out);
                // And the frames due right after it, up to a run's worth;
                // one more tells whether the round is over.
                let (asm, latest) = (&mut self.asm, &mut self.latest_ns);
                let taken = source.take_ready(FRAME_RUN - 1, &mut |f| {
                    *latest = (*latest).max(f.t_ns);
                    asm.push(f, out);
                })?;
                if let Some((_, more)) = taken {
                    self.drained = !more;
                    return Ok(self.end_of_step(out));
                }
                for k in 1..=FRAME_RUN {
                    let Some(f) = source.next_ready_frame()? else {
                        break;
                    };
                    if k == FRAME_RUN {
                        self.carry = Some(f);
                        self.drained = false;
                        break;
                    }
                    self.latest_ns = self.latest_ns.max(f.t_ns);
                    self.asm.push(&f, out);
                }
            }
            SourceEvent::Scan(s) => {
                self.latest_ns = self.latest_ns.max(s.t_ns);
                self.asm.push_scan(&s, out);
            }
            SourceEvent::Idle => {
                if self.latest_ns != i64::MIN {
                    self.asm.flush_older_than(self.latest_ns, out);
                }
            }
            SourceEvent::End => {
                self.asm.finish(out);
                return Ok(false);
            }
        }
        Ok(self.end_of_step(out))
    }

    /// A live round's end closes its blocks. True: the source goes on.
    fn end_of_step(&mut self, out: &mut Vec<Output>) -> bool {
        if self.live && self.drained {
            self.asm
                .close_blocks_spanning(crate::assembler::ROUND_CLOSE_SPAN_NS, out);
        }
        true
    }

    /// Closes the open blocks (on stop).
    pub fn stop(&mut self, out: &mut Vec<Output>) {
        self.asm.flush(out);
    }

    /// The assembler's counters with the source's.
    pub fn stats(&self, source: &dyn FrameSource) -> AcquisitionStats {
        let src = source.stats();
        let mut stats = self.asm.stats().clone();
        stats.bad_lines = src.bad_lines;
        stats.bad_scans = src.bad_scans;
        stats.unknown_bus_frames = src.unknown_bus_frames;
        stats
    }

    /// Reads a source that ends (a log, a capture) to its end.
    pub fn collect(
        wire: WireFormat,
        source: &mut dyn FrameSource,
    ) -> Result<(Vec<Output>, AcquisitionStats), SourceError> {
        let mut d = Driver::new(wire);
        let mut out = Vec::new();
        while d.step(source, Duration::from_millis(50), &mut out)? {}
        let stats = d.stats(source);
        Ok((out, stats))
    }
}

#[cfg(test)]
mod tests {
    use std::collections::VecDeque;

    use super::*;
    use crate::assembler::tests::{blocks, frame, wire};
    use crate::source::SourceStats;

    /// A live source that hands its frames over in rounds, as the pacer
    /// and the SocketCAN readers do: the first of a round comes as an
    /// event, the rest are at hand until the round is over.
    struct Rounds {
        rounds: VecDeque<Vec<FrameRecord>>,
        current: VecDeque<FrameRecord>,
    }

    impl FrameSource for Rounds {
        fn next_event(&mut self, _timeout: Duration) -> Result<SourceEvent, SourceError> {
            if self.current.is_empty() {
                match self.rounds.pop_front() {
                    Some(r) => self.current = r.into(),
                    None => return Ok(SourceEvent::End),
                }
            }
            Ok(match self.current.pop_front() {
                Some(f) => SourceEvent::Frame(f),
                None => SourceEvent::Idle,
            })
        }
        fn next_ready_frame(&mut self) -> Result<Option<FrameRecord>, SourceError> {
            Ok(self.current.pop_front())
        }
        fn stats(&self) -> SourceStats {
            SourceStats::default()
        }
        fn describe(&self) -> String {
            "rounds".into()
        }
        fn live(&self) -> bool {
            true
        }
    }

    /// Three 2 kHz groups in rounds of 20 ms (120 frames, more than a
    /// step's run), one of them cut to 3 ms by a late wake-up. At the end
    /// of every full round each group's samples are all in closed blocks,
    /// none longer than the live span; the short round's few samples wait
    /// for the next instead of making a block of their own; nothing is
    /// lost.
    #[test]
    fn a_live_round_ends_with_its_blocks_closed() {
        let w = wire();
        let period = w.groups[0].period_ns() as i64;
        let start = 1_000_000_000i64;
        let ends_ms = [20, 40, 60, 80, 100, 103, 120, 140, 160, 180, 200];
        let mut rounds = VecDeque::new();
        let mut sent = Vec::new();
        let mut k = 0u64;
        for end_ms in ends_ms {
            let end = start + end_ms * 1_000_000;
            let mut round = Vec::new();
            while start + k as i64 * period < end {
                for g in 0..3 {
                    round.push(frame(
                        &w,
                        g,
                        k,
                        start + k as i64 * period + g as i64 * 40_000,
                        10.0,
                    ));
                }
                k += 1;
            }
            sent.push(k);
            rounds.push_back(round);
        }
        let mut source = Rounds {
            rounds,
            current: VecDeque::new(),
        };
        let mut driver = Driver::new(w.clone());
        driver.set_live();
        let mut out = Vec::new();
        let mut round = 0;
        let mut cut_steps = 0;
        while driver
            .step(&mut source, Duration::ZERO, &mut out)
            .expect("step")
        {
            if !driver.drained() {
                cut_steps += 1;
                continue;
            }
            let closed: Vec<u64> = (0..3)
                .map(|g| {
                    blocks(&out)
                        .iter()
                        .filter(|b| b.group == w.groups[g].index)
                        .map(|b| u64::from(b.n_samples))
                        .sum()
                })
                .collect();
            if round >= 1 && ends_ms[round] != 103 {
                assert_eq!(closed, vec![sent[round]; 3], "round {round}");
            }
            if ends_ms[round] == 103 {
                assert!(
                    closed.iter().all(|&c| c < sent[round]),
                    "the 3 ms round made blocks of its own: {closed:?} of {}",
                    sent[round]
                );
            }
            round += 1;
        }
        assert_eq!(round, ends_ms.len());
        assert!(cut_steps > 0, "no round was longer than a step's run");
        let all = blocks(&out);
        let data: Vec<_> = all.iter().filter(|b| b.n_samples > 0).collect();
        for b in &data {
            let span = (i64::from(b.n_samples) - 1) * period;
            assert!(span <= crate::LIVE_BLOCK_SPAN_NS, "a block spans {span} ns");
        }
        for g in 0..3 {
            let n: u64 = data
                .iter()
                .filter(|b| b.group == w.groups[g].index)
                .map(|b| u64::from(b.n_samples))
                .sum();
            assert_eq!(n, k, "group {g}");
        }
    }
}
