//! The storage stage: results from the analysers into SQLite, broker
//! acknowledgements from uplink out of the outbox, and the samples that
//! post-mortem plots need.
//!
//! Two threads:
//! - the **sampler** owns storage's subscriber on the samples service and
//!   copies every block into an in-memory ring ([`SampleRing`]); it does no
//!   I/O, so a slow or full disk never stalls acquisition through it;
//! - the **writer** (the calling thread) receives results into a queue, cuts
//!   raw windows and pass traces from the ring as soon as their samples are
//!   there, and writes the queue head-first. A write the database refuses
//!   (disk full, I/O error) leaves the queue in place: results keep being
//!   received and held in memory (up to `max_queued_mb`), a health report
//!   says so, and writing resumes, in order, when the database takes writes
//!   again.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use iceoryx2::port::update_connections::UpdateConnections as _;
use wayside_types::config::SiteConfig;
use wayside_types::payload::{
    ChannelHealth, OutboxAck, ResultKind, ResultMessage, SampleBlock, StorageHealth, storage_state,
};
use wayside_types::services::{
    self, AckSubscriber, DropCounter, HEALTH, HealthSubscriber, OUTBOX_ACKS, PortError, RESULTS,
    SAMPLES, STORAGE_HEALTH, StorageHealthPublisher,
};
use wayside_types::units::now_ns;

use crate::db::{HealthEvent, StorageError, Store, free_bytes, uuid_text};
use crate::samples::{
    ChannelTrace, RawWindow, SampleRing, WindowSpec, alarm_window, cut_windows, pass_trace,
    trace_channels, trace_range,
};

/// How the stage runs.
#[derive(Debug, Clone, Default)]
pub struct StageOptions {
    pub namespace: String,
    /// Raised once the end-of-stream marker has been stored behind every
    /// result (replay uses it to know that everything is in the database).
    pub drained: Option<Arc<AtomicBool>>,
}

/// Counters for health reporting.
#[derive(Debug, Default)]
pub struct StorageStats {
    pub axles: AtomicU64,
    pub vehicles: AtomicU64,
    pub passes: AtomicU64,
    pub alarms: AtomicU64,
    pub acks: AtomicU64,
    pub write_errors: AtomicU64,
    /// Sample blocks the sampler copied into the ring.
    pub sample_blocks: AtomicU64,
    /// Raw windows stored, and their sample bytes.
    pub raw_windows: AtomicU64,
    pub raw_window_bytes: AtomicU64,
    /// Pass traces stored (one per bridge), and their bytes.
    pub traces: AtomicU64,
    pub trace_bytes: AtomicU64,
    /// Passes stored without a trace because memory was short while the
    /// database refused writes.
    pub traces_skipped: AtomicU64,
    /// Results received and not yet written.
    pub queued: AtomicU64,
    /// Whether the database currently refuses writes for want of space.
    pub disk_full: AtomicBool,
    /// Times the database started refusing writes.
    pub refusals: AtomicU64,
    /// Acknowledgements dropped (the message is simply sent again).
    pub acks_dropped: AtomicU64,
    /// Health snapshots not stored (the next one replaces them).
    pub health_dropped: AtomicU64,
    pub retention_runs: AtomicU64,
    pub passes_deleted: AtomicU64,
}

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum StorageStageError {
    #[error(transparent)]
    Port(#[from] PortError),
    #[error(transparent)]
    Storage(#[from] StorageError),
    #[error("iceoryx2 {service}: {detail}")]
    Transport {
        service: &'static str,
        detail: String,
    },
    #[error("cannot start the storage sampler thread: {0}")]
    Thread(std::io::Error),
}

/// A result waiting to be written, with the samples it keeps.
struct Queued {
    r: ResultMessage,
    /// Samples still to be cut from the ring (None once cut or not needed).
    capture: Option<Capture>,
    windows: Vec<RawWindow>,
    traces: Vec<ChannelTrace>,
}

enum Capture {
    Window { spec: WindowSpec, until: Instant },
    Trace { until: Instant },
}

impl Queued {
    fn bytes(&self) -> u64 {
        (std::mem::size_of::<Queued>()
            + self
                .windows
                .iter()
                .map(|w| w.samples.len() * 4)
                .sum::<usize>()
            + self
                .traces
                .iter()
                .map(|t| t.minmax.len() * 2)
                .sum::<usize>()) as u64
    }
}

/// How long a capture waits for its samples to reach the ring (they come
/// from the same publisher as the analysers' and are normally there first).
const CAPTURE_WAIT: Duration = Duration::from_secs(2);
/// Acknowledgements held while the database refuses writes; beyond, they are
/// dropped (uplink sends the message again and the depot de-duplicates).
const MAX_QUEUED_ACKS: usize = 65_536;
/// Results written per pass of the stage's loop.
const WRITE_BATCH: usize = 64;

/// Retry back-off while the database refuses writes.
const RETRY_MIN: Duration = Duration::from_millis(250);
const RETRY_MAX: Duration = Duration::from_secs(5);
/// How often a refusal is logged again, and health is reported at the least.
const REFUSAL_LOG_EVERY: Duration = Duration::from_secs(60);
const HEALTH_EVERY: Duration = Duration::from_secs(5);
/// The longest storage sleeps between turns when idle: alarms, train
/// reports and acknowledgements wake it at once (the analysers and uplink
/// ring [`services::STORAGE_BELL`]); per-axle and per-vehicle results,
/// health snapshots, retention and a signal are taken at the next turn.
const IDLE_WAIT: Duration = Duration::from_millis(100);
/// The sampler's sleep at live pace: about 140 of the 512 blocks its queue
/// holds. Raw windows and traces wait for it, but their alarms and reports
/// have gone out already.
const SAMPLER_SLEEP: Duration = Duration::from_millis(200);
/// The sleep while the database is awaited.
const SHORT_WAIT: Duration = Duration::from_millis(20);
/// The sleep for a while after the end-of-stream marker came (a replay's
/// stop follows: it is seen this soon).
const ENDED_WAIT: Duration = Duration::from_millis(5);
/// How long a stopping stage goes on writing what it holds.
const STOP_DRAIN: Duration = Duration::from_secs(5);
/// An I/O error with less than this free on the data directory's file
/// system counts as a full disk (SQLite reports ENOSPC on its shared-memory
/// index as an I/O error).
const LOW_SPACE_BYTES: u64 = 1 << 20;

struct Refusal {
    since_wall_ns: i64,
    since: Instant,
    next_try: Instant,
    backoff: Duration,
    last_log: Instant,
    disk_full: bool,
    code: i32,
    error: String,
}

/// Counts the raw windows and traces a result carries as stored.
fn count_samples(q: &Queued, stats: &StorageStats) {
    stats
        .raw_windows
        .fetch_add(q.windows.len() as u64, Ordering::Relaxed);
    stats.raw_window_bytes.fetch_add(
        q.windows.iter().map(|w| w.samples.len() as u64 * 4).sum(),
        Ordering::Relaxed,
    );
    stats
        .traces
        .fetch_add(q.traces.len() as u64, Ordering::Relaxed);
    stats.trace_bytes.fetch_add(
        q.traces.iter().map(|t| t.minmax.len() as u64 * 2).sum(),
        Ordering::Relaxed,
    );
}

/// What writing one result did: told (counted and logged) once its batch
/// has committed, since a batch that fails leaves nothing behind.
enum Written {
    Nothing,
    Axle,
    Vehicle,
    /// A train report, queued for uplink under this message ID.
    Pass(String),
    /// An alarm, queued for uplink under this message ID.
    Alarm(String),
}

/// Stores one result (inside the turn's batch).
fn write_one(store: &mut Store, q: &Queued) -> Result<Written, StorageError> {
    let r = &q.r;
    Ok(match r.result_kind() {
        Some(ResultKind::Axle) => {
            store.record_axle(r)?;
            Written::Axle
        }
        Some(ResultKind::Vehicle) => {
            store.record_vehicle(r)?;
            Written::Vehicle
        }
        // A result replayed from the results service's history after a
        // restart, already stored before the crash, is not stored twice.
        Some(ResultKind::Pass) if store.pass_is_complete(r)? => Written::Nothing,
        Some(ResultKind::Alarm) if store.alarm_is_recorded(r)? => Written::Nothing,
        Some(ResultKind::Pass) => Written::Pass(store.complete_pass_with_trace(r, &q.traces)?),
        Some(ResultKind::Alarm) => Written::Alarm(store.record_alarm_with_windows(r, &q.windows)?),
        Some(ResultKind::EndOfStream) | None => Written::Nothing,
    })
}

/// Counts and logs a result whose batch has committed; true when it queued
/// a message for uplink (a train report or an alarm).
fn tell(q: &Queued, w: &Written, stats: &StorageStats) -> bool {
    let r = &q.r;
    match w {
        Written::Nothing => false,
        Written::Axle => {
            stats.axles.fetch_add(1, Ordering::Relaxed);
            false
        }
        Written::Vehicle => {
            stats.vehicles.fetch_add(1, Ordering::Relaxed);
            false
        }
        Written::Pass(id) => {
            stats.passes.fetch_add(1, Ordering::Relaxed);
            count_samples(q, stats);
            tracing::info!(
                pass_id = %uuid_text(&r.pass_id),
                train = r.train.train_number_text().unwrap_or_default(),
                message_id = %id,
                axles = r.axle_count,
                "pass stored"
            );
            true
        }
        Written::Alarm(id) => {
            stats.alarms.fetch_add(1, Ordering::Relaxed);
            count_samples(q, stats);
            tracing::warn!(
                pass_id = %uuid_text(&r.pass_id),
                train = r.train.train_number_text().unwrap_or_default(),
                message_id = %id,
                kind = wayside_types::payload::alarm_codes::name(r.alarm.code),
                level = r.alarm.level,
                axle = r.axle_index,
                value = r.alarm.value,
                windows = q.windows.len(),
                "alarm"
            );
            true
        }
    }
}

/// The sampler thread: storage's subscriber on the samples service, feeding
/// the ring. Never touches the disk.
fn sampler(
    namespace: String,
    ring: Arc<Mutex<SampleRing>>,
    stats: Arc<StorageStats>,
    stop: Arc<AtomicBool>,
    ready: std::sync::mpsc::Sender<Result<(), StorageStageError>>,
) {
    let setup = || -> Result<_, StorageStageError> {
        let node = services::create_node(&namespace, "storage-samples")?;
        let svc = services::open_edge::<SampleBlock>(&node, &SAMPLES)?;
        let sub = services::subscriber(&svc, &SAMPLES)?;
        let _ = sub.update_connections();
        Ok((node, sub))
    };
    let (node, sub) = match setup() {
        Ok(x) => {
            let _ = ready.send(Ok(()));
            x
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    // Alarms and reports are stored without waiting for their samples
    // (their windows and traces follow), so the sampler sleeps longer than
    // the detector at live pace.
    let mut poll = services::SamplePoll::relaxed_to(SAMPLER_SLEEP);
    while !stop.load(Ordering::Relaxed) {
        // Up to 64 blocks into the ring under one lock, each straight from
        // its shared-memory sample (no copy of the 4 KB block).
        let mut taken = 0usize;
        {
            let mut ring = match ring.lock() {
                Ok(g) => g,
                Err(p) => p.into_inner(),
            };
            while taken < 64 {
                match sub.receive() {
                    Ok(Some(s)) => {
                        ring.push(s.payload());
                        taken += 1;
                    }
                    Ok(None) => break,
                    Err(e) => {
                        tracing::error!(error = ?e, "storage sampler: cannot receive samples; raw windows stop");
                        return;
                    }
                }
            }
        }
        poll.took(taken);
        if taken == 0 {
            // It sleeps only when no block is waiting (services::SamplePoll).
            if !services::wait(&node, poll.sleep()) {
                break;
            }
            continue;
        }
        stats
            .sample_blocks
            .fetch_add(taken as u64, Ordering::Relaxed);
    }
}

struct Writer<'a> {
    site: &'a SiteConfig,
    /// None while the database cannot be opened (a full disk at start).
    store: Option<Store>,
    stats: Arc<StorageStats>,
    ring: Arc<Mutex<SampleRing>>,
    queue: VecDeque<Queued>,
    /// Alarms and passes already written (and queued for uplink) whose raw
    /// windows or traces still wait for their samples: an alarm goes out as
    /// soon as it arrives, not once the axle has left the site.
    later: VecDeque<Queued>,
    /// The end-of-stream marker was written while `later` still held samples.
    end_pending: bool,
    queued_bytes: u64,
    pending_captures: usize,
    acks: VecDeque<String>,
    /// Axle times of the passes in flight (for vehicle alarm windows).
    axle_times: HashMap<[u8; 16], Vec<(u32, i64)>>,
    refusal: Option<Refusal>,
    events: Vec<HealthEvent>,
    drained: Option<Arc<AtomicBool>>,
    health_pub: Option<StorageHealthPublisher>,
    last_health: Instant,
    last_state: u8,
    outbox_len: u64,
    /// Rung after rows were committed to the outbox.
    outbox_bell: Option<services::Ringer>,
    db_bytes: u64,
    next_retention: Instant,
}

impl Writer<'_> {
    /// Takes a result from the analysers.
    fn accept(&mut self, r: ResultMessage) {
        let until = Instant::now() + CAPTURE_WAIT;
        let capture = match r.result_kind() {
            Some(ResultKind::Axle) => {
                let times = self.axle_times.entry(r.pass_id).or_default();
                times.retain(|(i, _)| *i != r.axle_index);
                times.push((r.axle_index, r.t_ns));
                None
            }
            Some(ResultKind::Alarm) => {
                let last_axle = r.axle_index + r.axle_count.saturating_sub(1);
                let last_t = self
                    .axle_times
                    .get(&r.pass_id)
                    .and_then(|v| v.iter().find(|(i, _)| *i == last_axle))
                    .map(|(_, t)| *t);
                Some(Capture::Window {
                    spec: alarm_window(self.site, &r, last_t),
                    until,
                })
            }
            Some(ResultKind::Pass) => {
                self.axle_times.remove(&r.pass_id);
                if self.site.storage.pass_trace_points == 0 {
                    None
                } else if self.queued_bytes > self.site.storage.max_queued_bytes / 2 {
                    self.stats.traces_skipped.fetch_add(1, Ordering::Relaxed);
                    None
                } else {
                    Some(Capture::Trace { until })
                }
            }
            _ => None,
        };
        if capture.is_some() {
            self.pending_captures += 1;
        }
        let q = Queued {
            r,
            capture,
            windows: Vec::new(),
            traces: Vec::new(),
        };
        self.queued_bytes += q.bytes();
        self.queue.push_back(q);
        self.stats
            .queued
            .store(self.queue.len() as u64, Ordering::Relaxed);
    }

    /// Cuts the samples of queued results once they are in the ring (or
    /// their wait is over: then whatever the ring holds).
    fn capture(&mut self) {
        if self.pending_captures == 0 {
            return;
        }
        let ring = match self.ring.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        };
        let now = Instant::now();
        let bridges = trace_channels(self.site);
        let mut done = 0;
        let mut added = 0u64;
        for q in self.queue.iter_mut().chain(self.later.iter_mut()) {
            let ready = match &q.capture {
                None => continue,
                Some(Capture::Window { spec, until }) => {
                    now >= *until || ring.ended() || covers(&ring, &spec.channels, spec.to_ns)
                }
                Some(Capture::Trace { until }) => {
                    now >= *until || ring.ended() || covers(&ring, &bridges, trace_range(&q.r).1)
                }
            };
            if !ready {
                continue;
            }
            let before = q.bytes();
            match q.capture.take() {
                Some(Capture::Window { spec, .. }) => {
                    q.windows = cut_windows(&ring, &spec);
                    if q.windows.is_empty() {
                        tracing::warn!(
                            pass_id = %uuid_text(&q.r.pass_id),
                            axle = q.r.axle_index,
                            "no samples left in the ring for the alarm's raw window"
                        );
                    }
                }
                Some(Capture::Trace { .. }) => q.traces = pass_trace(self.site, &ring, &q.r),
                None => {}
            }
            added += q.bytes() - before;
            done += 1;
        }
        drop(ring);
        self.pending_captures -= done;
        self.queued_bytes += added;
    }

    /// Cuts every pending capture from what the ring holds now.
    fn capture_all_now(&mut self) {
        for q in self.queue.iter_mut().chain(self.later.iter_mut()) {
            match &mut q.capture {
                Some(Capture::Window { until, .. }) | Some(Capture::Trace { until }) => {
                    *until = Instant::now();
                }
                None => {}
            }
        }
        self.capture();
    }

    fn refused(&mut self, e: &StorageError) {
        self.stats.write_errors.fetch_add(1, Ordering::Relaxed);
        let now = Instant::now();
        let disk_full = e.is_disk_full()
            || (e.is_transient()
                && free_bytes(&self.site.storage.data_dir).is_some_and(|b| b < LOW_SPACE_BYTES));
        match &mut self.refusal {
            Some(r) => {
                r.backoff = (r.backoff * 2).min(RETRY_MAX);
                r.next_try = now + r.backoff;
                r.error = e.to_string();
                if now.duration_since(r.last_log) >= REFUSAL_LOG_EVERY {
                    r.last_log = now;
                    tracing::error!(
                        error = %e,
                        queued = self.queue.len(),
                        queued_mb = self.queued_bytes as f64 / 1e6,
                        for_s = now.duration_since(r.since).as_secs(),
                        "the database still refuses writes; results are held in memory"
                    );
                }
            }
            None => {
                self.stats.refusals.fetch_add(1, Ordering::Relaxed);
                if disk_full {
                    tracing::error!(
                        db = %self.site.storage.database_path().display(),
                        error = %e,
                        free_bytes = free_bytes(&self.site.storage.data_dir).unwrap_or(0),
                        queued = self.queue.len(),
                        "the disk is full: results are held in memory and written when space returns; acquisition and analysis go on"
                    );
                } else {
                    tracing::error!(
                        db = %self.site.storage.database_path().display(),
                        error = %e,
                        queued = self.queue.len(),
                        "cannot write to the database: results are held in memory and the write retried; acquisition and analysis go on"
                    );
                }
                self.refusal = Some(Refusal {
                    since_wall_ns: now_ns(),
                    since: now,
                    next_try: now + RETRY_MIN,
                    backoff: RETRY_MIN,
                    last_log: now,
                    disk_full,
                    code: e.sqlite_code().unwrap_or(0),
                    error: e.to_string(),
                });
            }
        }
        self.stats.disk_full.store(
            self.refusal.as_ref().is_some_and(|r| r.disk_full),
            Ordering::Relaxed,
        );
        self.publish_health(true);
    }

    fn resumed(&mut self, written: usize) {
        let Some(r) = self.refusal.take() else {
            return;
        };
        let secs = r.since.elapsed().as_secs_f64();
        tracing::info!(
            for_s = secs,
            written,
            queued = self.queue.len(),
            "the database takes writes again; held results are being written"
        );
        self.events.push(HealthEvent {
            t_ns: r.since_wall_ns,
            end_ns: Some(now_ns()),
            source: "storage".into(),
            kind: if r.disk_full { "disk_full" } else { "write_error" }.into(),
            level: "alarm".into(),
            detail: format!(
                "the database refused writes for {secs:.1} s ({}); results were held in memory and written afterwards",
                r.error
            ),
            value: Some(secs),
        });
        self.stats.disk_full.store(false, Ordering::Relaxed);
        self.publish_health(true);
    }

    /// Writes what is ready, head first, until the queue is empty, its head
    /// waits for samples, or the database refuses.
    fn write(&mut self) {
        if self
            .refusal
            .as_ref()
            .is_some_and(|r| Instant::now() < r.next_try)
        {
            return;
        }
        if self.store.is_none() {
            match Store::open(self.site) {
                Ok(s) => {
                    tracing::info!(db = %s.path().display(), "database opened");
                    self.store = Some(s);
                }
                Err(e) => {
                    self.refused(&e);
                    return;
                }
            }
        }
        let Some(store) = self.store.as_mut() else {
            return;
        };
        // The head of the queue, up to a bounded batch, in one transaction:
        // one sync of the log for all of it. The batch is bounded so that
        // acknowledgements (and new results) are taken between batches in
        // a busy stream: an acknowledged row left in the outbox is sent
        // again after a crash. Results leave the queue only once their
        // batch has committed; a batch the database refuses leaves nothing
        // behind, and is written again when it takes writes.
        let mut done: Vec<Written> = Vec::new();
        let mut failed = None;
        if !self.queue.is_empty() {
            failed = store.begin_batch().err();
        }
        if failed.is_none() && !self.queue.is_empty() {
            for q in self.queue.iter().take(WRITE_BATCH) {
                match write_one(store, q) {
                    Ok(w) => done.push(w),
                    Err(e) => {
                        failed = Some(e);
                        break;
                    }
                }
            }
            match failed {
                None => failed = store.commit_batch().err(),
                Some(_) => store.rollback_batch(),
            }
        }
        if failed.is_some() {
            done.clear();
        }
        let written = done.len();
        // Messages queued for uplink by this turn.
        let mut for_uplink = 0;
        for w in done {
            let Some(q) = self.queue.pop_front() else {
                break;
            };
            for_uplink += usize::from(tell(&q, &w, &self.stats));
            if q.capture.is_some() {
                // The alarm or train report is written (and queued for
                // uplink); its samples follow once they are in the ring.
                self.later.push_back(q);
                continue;
            }
            self.queued_bytes = self.queued_bytes.saturating_sub(q.bytes());
            if q.r.result_kind() == Some(ResultKind::EndOfStream) {
                self.end_pending = true;
            }
        }
        // Samples of results already written, in any order they are ready,
        // in one transaction.
        if failed.is_none() && self.later.iter().any(|q| q.capture.is_none()) {
            let mut stored = Vec::new();
            failed = store.begin_batch().err();
            if failed.is_none() {
                for (i, q) in self.later.iter().enumerate() {
                    if q.capture.is_some() {
                        continue;
                    }
                    let done = match q.r.result_kind() {
                        Some(ResultKind::Alarm) => store.record_raw_windows(&q.r, &q.windows),
                        Some(ResultKind::Pass) => store.record_pass_traces(&q.r, &q.traces),
                        _ => Ok(()),
                    };
                    if let Err(e) = done {
                        failed = Some(e);
                        break;
                    }
                    stored.push(i);
                }
                match failed {
                    None => failed = store.commit_batch().err(),
                    Some(_) => store.rollback_batch(),
                }
            }
            if failed.is_none() {
                for &i in stored.iter().rev() {
                    if let Some(q) = self.later.remove(i) {
                        count_samples(&q, &self.stats);
                        self.queued_bytes = self.queued_bytes.saturating_sub(q.bytes());
                    }
                }
            }
        }
        if self.end_pending
            && self.later.is_empty()
            && let Some(flag) = &self.drained
        {
            flag.store(true, Ordering::SeqCst);
            self.end_pending = false;
        }
        self.stats.queued.store(
            (self.queue.len() + self.later.len()) as u64,
            Ordering::Relaxed,
        );
        match failed {
            Some(e) => {
                self.refused(&e);
                return;
            }
            None if self.refusal.is_some() => self.resumed(written),
            None => {}
        }
        let Some(store) = self.store.as_mut() else {
            return;
        };
        let mut failed = None;
        // Acknowledged messages and health events, in one transaction.
        let mut acked = 0;
        let mut events = 0;
        if !self.acks.is_empty() || !self.events.is_empty() {
            failed = store.begin_batch().err();
            if failed.is_none() {
                for id in &self.acks {
                    if let Err(e) = store.ack(id) {
                        tracing::warn!(error = %e, message_id = %id, "cannot remove an acknowledged message");
                        failed = Some(e);
                        break;
                    }
                    acked += 1;
                }
                if failed.is_none() {
                    for ev in &self.events {
                        if let Err(e) = store.record_health_event(ev) {
                            failed = Some(e);
                            break;
                        }
                        events += 1;
                    }
                }
                match failed {
                    None => failed = store.commit_batch().err(),
                    Some(_) => store.rollback_batch(),
                }
            }
            if failed.is_some() {
                (acked, events) = (0, 0);
            }
            self.acks.drain(..acked);
            self.events.drain(..events);
            self.stats.acks.fetch_add(acked as u64, Ordering::Relaxed);
        }
        if written > 0 || acked > 0 {
            self.outbox_len = store.outbox_len().unwrap_or(0).max(0) as u64;
        }
        if for_uplink > 0
            && let Some(b) = &self.outbox_bell
        {
            // Uplink sleeps until the outbox has rows for it (per-axle and
            // per-vehicle rows are not sent on).
            b.ring();
        }
        if let Some(e) = failed {
            self.refused(&e);
        }
    }

    /// Queues the acknowledgements the uplink has sent; whether there were any.
    fn take_acks(&mut self, acks: &AckSubscriber) -> Result<bool, StorageStageError> {
        let mut any = false;
        while let Some(a) = acks.receive().map_err(|e| StorageStageError::Transport {
            service: OUTBOX_ACKS.name,
            detail: format!("{e:?}"),
        })? {
            any = true;
            if self.acks.len() < MAX_QUEUED_ACKS {
                self.acks.push_back(uuid_text(&a.payload().message_id));
            } else {
                self.stats.acks_dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
        Ok(any)
    }

    /// Stores the bridge-health snapshots the detector has sent; whether
    /// there were any.
    fn take_health(&mut self, health: &HealthSubscriber) -> Result<bool, StorageStageError> {
        let mut any = false;
        while let Some(h) = health.receive().map_err(|e| StorageStageError::Transport {
            service: HEALTH.name,
            detail: format!("{e:?}"),
        })? {
            any = true;
            let snapshot = *h.payload();
            drop(h);
            self.store_health_snapshot(&snapshot);
        }
        Ok(any)
    }

    fn store_health_snapshot(&mut self, h: &ChannelHealth) {
        if self.refusal.is_some() {
            self.stats.health_dropped.fetch_add(1, Ordering::Relaxed);
            return;
        }
        let Some(store) = self.store.as_mut() else {
            self.stats.health_dropped.fetch_add(1, Ordering::Relaxed);
            return;
        };
        if let Err(e) = store.record_health(h) {
            self.stats.health_dropped.fetch_add(1, Ordering::Relaxed);
            self.refused(&e);
        }
    }

    fn retention(&mut self) {
        if self.refusal.is_some() || Instant::now() < self.next_retention {
            return;
        }
        self.next_retention =
            Instant::now() + Duration::from_secs(self.site.storage.retention_interval_s);
        let Some(store) = self.store.as_mut() else {
            return;
        };
        self.stats.retention_runs.fetch_add(1, Ordering::Relaxed);
        match store.apply_retention(now_ns()) {
            Ok(out) => {
                self.db_bytes = out.bytes_after;
                let deleted = out.passes_deleted_by_age + out.passes_deleted_by_size;
                self.stats
                    .passes_deleted
                    .fetch_add(deleted, Ordering::Relaxed);
                if out.deleted_anything() {
                    tracing::info!(
                        by_age = out.passes_deleted_by_age,
                        by_size = out.passes_deleted_by_size,
                        traces = out.traces_deleted,
                        kept_for_uplink = out.kept_waiting_for_uplink,
                        mb_after = out.bytes_after as f64 / 1e6,
                        "retention"
                    );
                    self.events.push(HealthEvent {
                        t_ns: now_ns(),
                        end_ns: None,
                        source: "storage".into(),
                        kind: "retention".into(),
                        level: "info".into(),
                        detail: format!(
                            "deleted {} passes by age, {} by size and {} traces; {} kept waiting for uplink; {:.1} MB live",
                            out.passes_deleted_by_age,
                            out.passes_deleted_by_size,
                            out.traces_deleted,
                            out.kept_waiting_for_uplink,
                            out.bytes_after as f64 / 1e6
                        ),
                        value: Some(deleted as f64),
                    });
                }
                if out.bytes_after > self.site.storage.max_database_bytes {
                    tracing::warn!(
                        kept_for_uplink = out.kept_waiting_for_uplink,
                        mb = out.bytes_after as f64 / 1e6,
                        "the database is over its size limit with passes that still wait for uplink"
                    );
                    self.events.push(HealthEvent {
                        t_ns: now_ns(),
                        end_ns: None,
                        source: "storage".into(),
                        kind: "over_size_limit".into(),
                        level: "warning".into(),
                        detail: format!(
                            "{:.1} MB live, above the {:.1} MB limit: {} passes still wait for uplink",
                            out.bytes_after as f64 / 1e6,
                            self.site.storage.max_database_bytes as f64 / 1e6,
                            out.kept_waiting_for_uplink
                        ),
                        value: Some(out.bytes_after as f64),
                    });
                }
            }
            Err(e) => {
                tracing::warn!(error = %e, "retention failed; retried at the next interval");
                if e.is_disk_full() {
                    self.refused(&e);
                }
            }
        }
    }

    fn publish_health(&mut self, now: bool) {
        let state = match &self.refusal {
            None => storage_state::OK,
            Some(r) if r.disk_full => storage_state::DISK_FULL,
            Some(_) => storage_state::WRITE_ERROR,
        };
        if !now && state == self.last_state && self.last_health.elapsed() < HEALTH_EVERY {
            return;
        }
        self.last_state = state;
        self.last_health = Instant::now();
        if self.refusal.is_none()
            && let Some(Ok(b)) = self.store.as_ref().map(Store::database_bytes)
        {
            self.db_bytes = b;
        }
        let h = StorageHealth {
            t_ns: now_ns(),
            state,
            _reserved: [0; 3],
            sqlite_code: self.refusal.as_ref().map(|r| r.code).unwrap_or(0),
            refused_since_ns: self.refusal.as_ref().map(|r| r.since_wall_ns).unwrap_or(0),
            queued_results: self.queue.len() as u64,
            queued_bytes: self.queued_bytes,
            outbox_len: self.outbox_len,
            database_bytes: self.db_bytes,
            write_errors: self.stats.write_errors.load(Ordering::Relaxed),
            disk_free_bytes: free_bytes(&self.site.storage.data_dir).unwrap_or(u64::MAX),
        };
        if let Some(p) = &self.health_pub
            && let Ok(s) = p.loan_uninit()
        {
            let _ = s.write_payload(h).send();
        }
    }
}

/// Whether every channel holds samples up to `to_ns` (a channel without any
/// sample, a silent bus, is not waited for).
fn covers(ring: &SampleRing, channels: &[usize], to_ns: i64) -> bool {
    channels
        .iter()
        .all(|&c| ring.horizon_ns(&[c]).is_none_or(|end| end >= to_ns))
}

/// Runs storage until `stop`.
pub fn run(
    site: &SiteConfig,
    options: &StageOptions,
    stats: Arc<StorageStats>,
    stop: Arc<AtomicBool>,
) -> Result<(), StorageStageError> {
    // A database that cannot be opened for a reason that may pass (a full
    // disk, an I/O error) is opened later: results are held meanwhile. One
    // that is too new, not WAL, or corrupt stops the stage with its error.
    let (store, open_error) = match Store::open(site) {
        Ok(s) => (Some(s), None),
        Err(e) if e.is_transient() => (None, Some(e)),
        Err(e) => return Err(e.into()),
    };
    let node = services::create_node(&options.namespace, "storage")?;
    let results_svc = services::open_edge::<ResultMessage>(&node, &RESULTS)?;
    let acks_svc = services::open_edge::<OutboxAck>(&node, &OUTBOX_ACKS)?;
    let results = services::subscriber(&results_svc, &RESULTS)?;
    let acks = services::subscriber(&acks_svc, &OUTBOX_ACKS)?;
    let health_svc = services::open_edge::<ChannelHealth>(&node, &HEALTH)?;
    let health = services::subscriber(&health_svc, &HEALTH)?;
    let storage_health_svc = services::open_edge::<StorageHealth>(&node, &STORAGE_HEALTH)?;
    let health_pub = services::publisher(
        &storage_health_svc,
        &STORAGE_HEALTH,
        stop.clone(),
        Arc::new(DropCounter::default()),
    )?;
    let _ = results.update_connections();
    let _ = acks.update_connections();
    let storage_bell = services::bell_listener(&node, &services::STORAGE_BELL)?;
    let mut report =
        services::StageReporter::new(&node, wayside_types::liveness::Stage::Storage, stop.clone())?;

    let ring = Arc::new(Mutex::new(SampleRing::new(
        site.channels.len(),
        site.storage.sample_ring_s,
    )));
    let sampler_stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let sampler_thread = {
        let (ns, ring, stats, stop) = (
            options.namespace.clone(),
            ring.clone(),
            stats.clone(),
            sampler_stop.clone(),
        );
        std::thread::Builder::new()
            .name("storage-samples".into())
            .spawn(move || sampler(ns, ring, stats, stop, ready_tx))
            .map_err(StorageStageError::Thread)?
    };
    // Subscribed before we report started, so that acquisition (which waits
    // for its consumers) does not publish past the ring.
    match ready_rx.recv() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => {
            let _ = sampler_thread.join();
            return Err(e);
        }
        Err(_) => {
            let _ = sampler_thread.join();
            return Err(StorageStageError::Transport {
                service: SAMPLES.name,
                detail: "the sampler thread ended before subscribing".into(),
            });
        }
    }
    tracing::info!(db = %site.storage.database_path().display(), "storage started");

    let mut w = Writer {
        site,
        store,
        stats: stats.clone(),
        ring,
        queue: VecDeque::new(),
        later: VecDeque::new(),
        end_pending: false,
        queued_bytes: 0,
        pending_captures: 0,
        acks: VecDeque::new(),
        axle_times: HashMap::new(),
        refusal: None,
        events: Vec::new(),
        drained: options.drained.clone(),
        health_pub: Some(health_pub),
        last_health: Instant::now(),
        last_state: u8::MAX,
        outbox_len: 0,
        outbox_bell: Some(services::ringer(&node, &services::OUTBOX_BELL)?),
        db_bytes: 0,
        // The first run soon after start, then at the configured interval.
        next_retention: Instant::now() + Duration::from_secs(5),
    };
    if let Some(Ok(n)) = w.store.as_ref().map(Store::outbox_len) {
        w.outbox_len = n.max(0) as u64;
    }
    match open_error {
        Some(e) => w.refused(&e),
        None => w.publish_health(true),
    }
    let transport = |service: &'static str| {
        move |e: String| StorageStageError::Transport { service, detail: e }
    };
    let result = (|| -> Result<(), StorageStageError> {
        let mut shutdown = services::Shutdown::new(stop.clone());
        // After a stop, the results up to the end-of-stream marker are taken.
        let mut ended = false;
        let mut ended_at: Option<Instant> = None;
        while !shutdown.finished(ended) {
            wayside_types::liveness::beat(wayside_types::liveness::Stage::Storage);
            let mut busy = false;
            // Take results while memory allows; beyond it the lossless
            // results edge pushes back on the analysers.
            while w.queued_bytes < site.storage.max_queued_bytes {
                let Some(s) = results
                    .receive()
                    .map_err(|e| transport(RESULTS.name)(format!("{e:?}")))?
                else {
                    break;
                };
                busy = true;
                let r = *s.payload();
                drop(s);
                // (A restarted acquisition stage streams on after its marker.)
                ended = r.result_kind() == Some(ResultKind::EndOfStream);
                ended_at = ended.then(Instant::now);
                report.health.received += 1;
                w.accept(r);
            }
            busy |= w.take_acks(&acks)?;
            busy |= w.take_health(&health)?;
            w.capture();
            let before = w.queue.len();
            w.write();
            busy |= w.queue.len() != before;
            w.retention();
            w.publish_health(false);
            if report.due() {
                // Outbox rows made: one per train report and per alarm.
                report.health.sent =
                    w.stats.passes.load(Ordering::Relaxed) + w.stats.alarms.load(Ordering::Relaxed);
                report.health.backlog = (w.queue.len() + w.later.len()) as u64;
                report.health.dropped = w.stats.acks_dropped.load(Ordering::Relaxed)
                    + w.stats.health_dropped.load(Ordering::Relaxed);
            }
            report.publish_if_due();
            let idle = if ended_at.is_some_and(|t| t.elapsed() < services::DRAIN_LIMIT) {
                ENDED_WAIT
            } else if w.refusal.is_some() {
                SHORT_WAIT
            } else {
                // The analysers ring when they send an alarm, a train report
                // or the end of a stream; per-axle and per-vehicle results,
                // acknowledgements and health snapshots wait for the next
                // turn.
                IDLE_WAIT
            };
            if !busy && let Some(p) = &w.health_pub {
                // A `wayside status` that subscribed gets the last report now.
                let _ = p.update_connections();
            }
            if !busy {
                // A signal is seen here (and the loop drains).
                shutdown.idle_on(&node, &storage_bell, idle);
            }
        }
        Ok(())
    })();
    sampler_stop.store(true, Ordering::Relaxed);
    let _ = sampler_thread.join();
    // Health snapshots and acknowledgements that came with the stream's end.
    let _ = w.take_health(&health);
    let _ = w.take_acks(&acks);
    // A bounded drain: what is held is written if the database lets us.
    let deadline = Instant::now() + STOP_DRAIN;
    while (!w.queue.is_empty() || !w.later.is_empty() || !w.acks.is_empty())
        && Instant::now() < deadline
    {
        w.capture_all_now();
        w.write();
        if w.refusal.is_some() {
            std::thread::sleep(RETRY_MIN);
        }
    }
    if !w.queue.is_empty() || !w.later.is_empty() {
        tracing::error!(
            queued = w.queue.len(),
            "storage stopped with results it could not write"
        );
    }
    tracing::info!("storage stopped");
    result
}
