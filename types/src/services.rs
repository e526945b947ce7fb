//! The iceoryx2 services between the stages, their QoS, and how ports are made.
//!
//! Every edge is declared once here with its buffer sizes and its loss policy;
//! `ARCHITECTURE.md` explains each choice. iceoryx2's defaults (buffer 2,
//! oldest overwritten) would silently lose data, so every service sets its QoS
//! explicitly and disables safe overflow.

use std::fmt::Debug;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::PortFactory as _;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

use crate::payload::{
    BeaconEvent, BusHealth, ChannelHealth, DetectorEvent, OutboxAck, ResultMessage, SampleBlock,
    StageHealth, StorageHealth,
};

/// The iceoryx2 service flavour used by all stages (inter-process; each stage
/// thread creates its own node, so ports never cross threads).
pub type Svc = ipc::Service;

/// How one edge behaves when its consumer falls behind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WhenFull {
    /// The producer waits for the consumer (the edge is lossless). `None` waits
    /// for as long as it takes (replay); `Some(ms)` gives up after that long,
    /// counts a drop and carries on (live acquisition must not stall the bus).
    Block { give_up_after_ms: Option<u64> },
    /// The newest sample is dropped and counted; only for edges whose loss is
    /// repaired downstream (acks: an unacknowledged message is simply sent again).
    DropNewest,
}

/// One edge of the pipeline.
#[derive(Debug, Clone, Copy)]
pub struct Edge {
    pub name: &'static str,
    /// Samples a subscriber may hold before the publisher must wait.
    pub subscriber_buffer: usize,
    /// Samples kept for late subscribers.
    pub history: usize,
    pub max_publishers: usize,
    pub max_subscribers: usize,
    pub when_full: WhenFull,
}

/// Acquisition → pass detector, analysers, storage's sampler. About 600
/// blocks/s at the reference site (six groups, 10 ms blocks); 512 blocks is
/// 0.85 s of slack.
pub const SAMPLES: Edge = Edge {
    name: "wayside/samples/v1",
    subscriber_buffer: 512,
    history: 0,
    max_publishers: 2,
    max_subscribers: 8,
    when_full: WhenFull::Block {
        give_up_after_ms: None,
    },
};

/// Acquisition → pass detector: beacon readings.
pub const BEACONS: Edge = Edge {
    name: "wayside/beacons/v1",
    subscriber_buffer: 256,
    history: 0,
    max_publishers: 2,
    max_subscribers: 8,
    when_full: WhenFull::Block {
        give_up_after_ms: None,
    },
};

/// Pass detector → analysers: pass boundaries, axles, vehicles.
pub const DETECTOR_EVENTS: Edge = Edge {
    name: "wayside/detector-events/v1",
    subscriber_buffer: 4096,
    history: 0,
    max_publishers: 1,
    max_subscribers: 8,
    when_full: WhenFull::Block {
        give_up_after_ms: None,
    },
};

/// Analysers → storage: axle, vehicle and pass results. History 1024: a
/// storage stage restarted after a crash receives the results it missed
/// (or held unwritten when it died) and skips those it had stored.
pub const RESULTS: Edge = Edge {
    name: "wayside/results/v1",
    subscriber_buffer: 4096,
    history: 1024,
    max_publishers: 1,
    max_subscribers: 8,
    when_full: WhenFull::Block {
        give_up_after_ms: None,
    },
};

/// Uplink → storage: broker acknowledgements. Loss-tolerant: a lost ack only
/// means the message is sent again, and the depot de-duplicates by ID.
pub const OUTBOX_ACKS: Edge = Edge {
    name: "wayside/outbox-acks/v1",
    subscriber_buffer: 4096,
    history: 0,
    max_publishers: 2,
    max_subscribers: 4,
    when_full: WhenFull::DropNewest,
};

/// Pass detector → storage (and `wayside status`): bridge zeros, drift and
/// noise, every sampled channel's newest sample, the approach counters'
/// sections. Periodic; a lost snapshot is replaced by the next one.
pub const HEALTH: Edge = Edge {
    name: "wayside/channel-health/v2",
    subscriber_buffer: 64,
    history: 1,
    max_publishers: 2,
    max_subscribers: 8,
    when_full: WhenFull::DropNewest,
};

/// Storage → uplink (and `wayside status`): whether the database takes
/// writes. History 1 so that a late subscriber sees the current state; a lost
/// report is replaced by the next one.
pub const STORAGE_HEALTH: Edge = Edge {
    name: "wayside/storage-health/v1",
    subscriber_buffer: 16,
    history: 1,
    max_publishers: 2,
    max_subscribers: 8,
    when_full: WhenFull::DropNewest,
};

/// Acquisition → storage, uplink, tools: the CAN buses' state and counters.
/// Sent on every fault change and every second; a lost snapshot is replaced
/// by the next one, and the last one is kept for late subscribers.
pub const BUS_HEALTH: Edge = Edge {
    name: "wayside/bus-health/v1",
    subscriber_buffer: 64,
    history: 1,
    max_publishers: 2,
    max_subscribers: 8,
    when_full: WhenFull::DropNewest,
};

/// Every stage → tools: each stage's own figures ([`StageHealth`]), every
/// second. One publisher per stage, each keeping its last report.
pub const STAGE_HEALTH: Edge = Edge {
    name: "wayside/stage-health/v1",
    subscriber_buffer: 64,
    history: 1,
    max_publishers: 16,
    max_subscribers: 8,
    when_full: WhenFull::DropNewest,
};

/// Errors while setting up iceoryx2 ports.
/// An iceoryx2 error of whichever operation failed (their types differ by
/// operation), kept as the cause of a [`PortError`].
pub type IceoryxError = Box<dyn std::error::Error + Send + Sync>;

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PortError {
    #[error("invalid iceoryx2 namespace {0:?} (use letters, digits, '-' and '_')")]
    Namespace(String),
    #[error("cannot create iceoryx2 node {name:?}")]
    Node {
        name: String,
        #[source]
        source: IceoryxError,
    },
    #[error("cannot open iceoryx2 service {service}")]
    Service {
        service: &'static str,
        #[source]
        source: IceoryxError,
    },
    #[error("cannot create a port on {service}")]
    Port {
        service: &'static str,
        #[source]
        source: IceoryxError,
    },
    #[error("cannot open the bell {bell} (file {path})")]
    Bell {
        bell: &'static str,
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// The iceoryx2 configuration for a namespace: stages of one appliance share a
/// namespace, and tests run side by side in namespaces of their own.
pub fn iceoryx_config(namespace: &str) -> Result<Config, PortError> {
    if namespace.is_empty()
        || namespace.len() > 40
        || !namespace
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    {
        return Err(PortError::Namespace(namespace.to_string()));
    }
    let mut cfg = Config::default();
    let prefix = format!("wayside_{namespace}_");
    cfg.global.prefix = FileName::new(prefix.as_bytes())
        .map_err(|_| PortError::Namespace(namespace.to_string()))?;
    Ok(cfg)
}

/// Creates a node for one stage in a namespace.
pub fn create_node(namespace: &str, stage: &str) -> Result<Node<Svc>, PortError> {
    let cfg = iceoryx_config(namespace)?;
    let name = NodeName::new(stage).map_err(|e| PortError::Node {
        name: stage.to_string(),
        source: Box::new(e),
    })?;
    NodeBuilder::new()
        .name(&name)
        .config(&cfg)
        .create::<Svc>()
        .map_err(|e| PortError::Node {
            name: stage.to_string(),
            source: Box::new(e),
        })
}

/// What [`clean_dead_nodes`] found.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Cleanup {
    /// Dead nodes (of crashed or SIGKILLed processes) whose resources were removed.
    pub removed: usize,
    /// Dead nodes that could not be cleaned (another process was at it, or permissions).
    pub failed: usize,
    /// Nodes still alive in the namespace.
    pub alive: usize,
}

/// Removes the iceoryx2 resources that processes of a namespace left when
/// they died without cleaning up (a crash, `kill -9`): their nodes, ports and
/// shared memory. Stages call this at start so that a restarted stage neither
/// trips over its dead predecessor's ports nor leaves its subscriber queue
/// counted by the publishers.
pub fn clean_dead_nodes(namespace: &str) -> Result<Cleanup, PortError> {
    let cfg = iceoryx_config(namespace)?;
    let mut c = Cleanup::default();
    Node::<Svc>::list(&cfg, |state| {
        match state {
            NodeState::Dead(view) => {
                match view.blocking_remove_stale_resources(Duration::from_millis(500)) {
                    Ok(()) => c.removed += 1,
                    Err(_) => c.failed += 1,
                }
            }
            NodeState::Alive(_) => c.alive += 1,
            _ => {}
        }
        CallbackProgression::Continue
    })
    .map_err(|e| PortError::Node {
        name: "cleanup".into(),
        source: Box::new(e),
    })?;
    Ok(c)
}

/// Opens (or creates) the service of an edge with its declared QoS.
pub fn open_edge<T: Debug + ZeroCopySend>(
    node: &Node<Svc>,
    edge: &Edge,
) -> Result<PortFactory<Svc, T, ()>, PortError> {
    let name = service_name(edge.name)?;
    open_or_create_retrying(edge.name, || {
        node.service_builder(&name)
            .publish_subscribe::<T>()
            .subscriber_max_buffer_size(edge.subscriber_buffer)
            .history_size(edge.history)
            .enable_safe_overflow(false)
            .max_publishers(edge.max_publishers)
            .max_subscribers(edge.max_subscribers)
            .max_nodes(32)
            .open_or_create()
    })
}

fn service_name(name: &'static str) -> Result<ServiceName, PortError> {
    name.try_into().map_err(|e| PortError::Service {
        service: name,
        source: Box::new(e),
    })
}

/// Runs `open` until it succeeds, for about a second: another stage
/// creating (or the last one removing) a service at the same moment makes
/// `open_or_create` fail transiently (seen as `DoesNotExist` under load).
fn open_or_create_retrying<F, E: std::error::Error + Send + Sync + 'static>(
    service: &'static str,
    mut open: impl FnMut() -> Result<F, E>,
) -> Result<F, PortError> {
    let mut attempt = 0;
    loop {
        match open() {
            Ok(f) => return Ok(f),
            Err(e) if attempt >= 50 => {
                return Err(PortError::Service {
                    service,
                    source: Box::new(e),
                });
            }
            Err(_) => {
                attempt += 1;
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    }
}

/// Set once a SIGTERM or SIGINT has reached the process.
static TERMINATION: AtomicBool = AtomicBool::new(false);

/// Sleeps on `node` for `cycle`; false once the process has been asked to
/// terminate (SIGTERM, SIGINT).
///
/// iceoryx2 reports a termination request to the first `Node::wait` of the
/// process that sees it and then forgets it, so a thread that saw it and
/// ended quietly (storage's sampler) left every other stage of the process
/// running: the daemon then ignored its SIGTERM. The first sighting is
/// latched here for every stage and thread; all loops wait through this.
pub fn wait(node: &Node<Svc>, cycle: Duration) -> bool {
    if TERMINATION.load(Ordering::SeqCst) {
        return false;
    }
    if node.wait(cycle).is_err() {
        TERMINATION.store(true, Ordering::SeqCst);
        return false;
    }
    !TERMINATION.load(Ordering::SeqCst)
}

/// Whether the process has been asked to terminate (see [`wait`]).
pub fn termination_requested() -> bool {
    TERMINATION.load(Ordering::SeqCst)
}

/// How long a stopping stage goes on taking what its upstream still sends.
pub const DRAIN_LIMIT: Duration = Duration::from_secs(3);

/// A stage's way out after a stop (its flag or a signal). Acquisition
/// sends the end-of-stream marker when it stops; each stage downstream goes
/// on until the marker has come through it (at most [`DRAIN_LIMIT`], for an
/// upstream that died), so that the train on the site when the daemon was
/// stopped is closed, analysed and stored, not dropped on the way.
#[derive(Debug)]
pub struct Shutdown {
    stop: Arc<AtomicBool>,
    since: Option<Instant>,
    /// When the node last looked for a signal in [`Shutdown::idle_on`].
    signals_seen: Option<Instant>,
}

/// How long [`Shutdown::idle_on`] goes without asking the node for a signal
/// while its bell keeps ringing (a signal that comes while the stage sleeps
/// ends the sleep and is seen at once).
const SIGNAL_CHECK_EVERY: Duration = Duration::from_millis(100);

impl Shutdown {
    pub fn new(stop: Arc<AtomicBool>) -> Shutdown {
        Shutdown {
            stop,
            since: None,
            signals_seen: None,
        }
    }

    /// Whether a stop has been asked for.
    pub fn requested(&self) -> bool {
        self.stop.load(Ordering::Relaxed) || termination_requested()
    }

    /// Whether the stage's loop ends now; `drained`: the end-of-stream
    /// marker has come through since the stage last took data.
    pub fn finished(&mut self, drained: bool) -> bool {
        if !self.requested() {
            return false;
        }
        if drained {
            return true;
        }
        let since = *self.since.get_or_insert_with(Instant::now);
        since.elapsed() >= DRAIN_LIMIT
    }

    /// An idle turn of a consumer that `bell` wakes: until it rings or
    /// `cycle` has passed, or a short plain sleep while draining after a
    /// stop. A wait that ends without a ring (a timeout, or a signal) asks
    /// the node for a signal; one that a ring ended does so only every
    /// `SIGNAL_CHECK_EVERY` (100 ms): asking takes two locks and a system call,
    /// which was 8 % of the detector's CPU at 50 rings a second.
    pub fn idle_on(&mut self, node: &Node<Svc>, bell: &BellListener, cycle: Duration) {
        if self.requested() {
            self.idle(node, Duration::from_millis(2));
            return;
        }
        let rang = bell.wait(cycle);
        let due = self
            .signals_seen
            .is_none_or(|t| t.elapsed() >= SIGNAL_CHECK_EVERY);
        if !rang || due {
            self.signals_seen = Some(Instant::now());
            let _ = wait(node, Duration::ZERO);
        }
    }

    /// An idle turn of `cycle`: on the node until a stop is asked for (a
    /// signal ends the node's wait), then a plain sleep while draining.
    pub fn idle(&self, node: &Node<Svc>, cycle: Duration) {
        if self.requested() || !wait(node, cycle) {
            std::thread::sleep(cycle.clamp(Duration::from_millis(1), Duration::from_millis(5)));
        }
    }
}

/// How long a consumer of sample blocks that need not look at every round
/// (storage's sampler, whose raw windows follow their alarms; the
/// analysers, whom the detector's events wake) sleeps when it finds none
/// waiting.
///
/// At live pace it sleeps its own long sleep ([`SamplePoll::relaxed_to`]:
/// storage's sampler 200 ms, the analysers 100 ms) once it has seen live
/// traffic. When the
/// blocks come in a rush (a replay), a long sleep lets the queue fill and
/// stalls acquisition on its backpressure (the library replay took 4.6
/// instead of 2.9 CPU-s with a 10 ms poll), so after a turn that took
/// [`SamplePoll::RUSH_BLOCKS`] or more it polls at 2 ms. It steps down
/// from a rush through [`SamplePoll::LIVE`], never straight to its long
/// sleep, and counts a rush by the blocks the sleep before could have
/// brought at live pace: a replay must not find it asleep with the queue
/// full.
#[derive(Debug)]
pub struct SamplePoll {
    taken: usize,
    /// The sleep after live traffic.
    settled: Duration,
    last: Duration,
}

impl Default for SamplePoll {
    fn default() -> SamplePoll {
        SamplePoll {
            taken: 0,
            settled: Self::LIVE,
            last: Self::LIVE,
        }
    }
}

impl SamplePoll {
    /// The sleep at live pace.
    pub const LIVE: Duration = Duration::from_millis(10);
    /// The sleep after a rush.
    pub const RUSH: Duration = Duration::from_millis(2);
    /// Blocks taken between two sleeps that make a rush (a live site sends
    /// about 7 in 10 ms), and per millisecond of the sleep before.
    pub const RUSH_BLOCKS: usize = 20;
    pub const RUSH_BLOCKS_PER_MS: usize = 2;
    /// A consumer that need not look at every round: it sleeps `settled`
    /// after live traffic (a live site sends about 60 blocks in 100 ms; the
    /// sample queue holds 512).
    pub fn relaxed_to(settled: Duration) -> SamplePoll {
        SamplePoll {
            settled,
            ..SamplePoll::default()
        }
    }

    /// Counts blocks taken since the last sleep.
    pub fn took(&mut self, blocks: usize) {
        self.taken += blocks;
    }

    /// The next sleep, starting a new count.
    pub fn sleep(&mut self) -> Duration {
        let rush_at =
            Self::RUSH_BLOCKS.max(Self::RUSH_BLOCKS_PER_MS * self.last.as_millis() as usize);
        let next = if self.taken >= rush_at {
            Self::RUSH
        } else if self.taken == 0 || self.last == Self::RUSH {
            Self::LIVE
        } else {
            self.settled
        };
        self.taken = 0;
        self.last = next;
        next
    }
}

/// Drop counters shared between a publisher's backpressure handler and its stage.
#[derive(Debug, Default)]
pub struct DropCounter {
    pub dropped: AtomicU64,
}

/// Creates a publisher that follows the edge's [`WhenFull`] policy. A blocked
/// send also gives up when `stop` is raised, so shutdown never hangs on a dead
/// consumer.
pub fn publisher<T: Debug + ZeroCopySend>(
    service: &PortFactory<Svc, T, ()>,
    edge: &Edge,
    stop: Arc<AtomicBool>,
    drops: Arc<DropCounter>,
) -> Result<Publisher<Svc, T, ()>, PortError> {
    let builder = service.publisher_builder().max_loaned_samples(4);
    let builder = match edge.when_full {
        WhenFull::Block { give_up_after_ms } => builder
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(move |info: &BackpressureInfo| {
                let too_long = give_up_after_ms
                    .is_some_and(|ms| info.elapsed_time > Duration::from_millis(ms));
                if stop.load(Ordering::Relaxed) || too_long {
                    drops.dropped.fetch_add(1, Ordering::Relaxed);
                    BackpressureAction::DiscardData
                } else {
                    if info.retries % 64 == 63 {
                        std::thread::sleep(Duration::from_micros(200));
                    }
                    BackpressureAction::Retry
                }
            }),
        WhenFull::DropNewest => builder
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .set_backpressure_handler(move |_info: &BackpressureInfo| {
                drops.dropped.fetch_add(1, Ordering::Relaxed);
                BackpressureAction::DiscardData
            }),
    };
    builder.create().map_err(|e| PortError::Port {
        service: edge.name,
        source: Box::new(e),
    })
}

/// Creates a subscriber on an edge.
pub fn subscriber<T: Debug + ZeroCopySend>(
    service: &PortFactory<Svc, T, ()>,
    edge: &Edge,
) -> Result<Subscriber<Svc, T, ()>, PortError> {
    service
        .subscriber_builder()
        .buffer_size(edge.subscriber_buffer)
        .create()
        .map_err(|e| PortError::Port {
            service: edge.name,
            source: Box::new(e),
        })
}

/// Waits until at least `n` subscribers are attached to a service (so that a
/// lossless edge does not publish into the void while its consumers start).
/// Returns the number seen when it gave up or succeeded.
pub fn wait_for_subscribers<T: Debug + ZeroCopySend>(
    node: &Node<Svc>,
    service: &PortFactory<Svc, T, ()>,
    n: usize,
    timeout: Duration,
    stop: &AtomicBool,
) -> usize {
    let start = Instant::now();
    loop {
        let seen = service.dynamic_config().number_of_subscribers();
        if seen >= n || start.elapsed() >= timeout || stop.load(Ordering::Relaxed) {
            return seen;
        }
        if !wait(node, Duration::from_millis(10)) {
            stop.store(true, Ordering::Relaxed);
            return seen;
        }
    }
}

/// Keeps a stage that has ended with its stream until the consumers of its
/// outputs have left the services (`subscribers` counts them, and may
/// update the publishers' connections), at most [`DRAIN_LIMIT`] or until a
/// termination signal.
///
/// iceoryx2 connects a subscriber to a publisher when the subscriber next
/// receives (or updates its connections): one that slept through the whole
/// life of a publisher never learns of it, and what was sent to it goes
/// with the publisher. A short replay's stage can start, send everything
/// and end within one idle wait of its consumer (storage sleeps up to
/// 100 ms between turns). Once connected, a consumer keeps what it was sent
/// after the publisher has gone. Returns whether they left (rather than
/// the limit or a signal ending the wait).
pub fn linger_for_consumers(node: &Node<Svc>, mut subscribers: impl FnMut() -> usize) -> bool {
    let until = Instant::now() + DRAIN_LIMIT;
    loop {
        if subscribers() == 0 {
            return true;
        }
        if Instant::now() >= until || !wait(node, Duration::from_millis(5)) {
            return false;
        }
    }
}

/// The number of subscribers currently attached to a service.
pub fn subscriber_count<T: Debug + ZeroCopySend>(service: &PortFactory<Svc, T, ()>) -> usize {
    service.dynamic_config().number_of_subscribers()
}

/// Type aliases for the stage ports.
pub type SamplePublisher = Publisher<Svc, SampleBlock, ()>;
pub type SampleSubscriber = Subscriber<Svc, SampleBlock, ()>;
pub type BeaconPublisher = Publisher<Svc, BeaconEvent, ()>;
pub type BeaconSubscriber = Subscriber<Svc, BeaconEvent, ()>;
pub type DetectorPublisher = Publisher<Svc, DetectorEvent, ()>;
pub type DetectorSubscriber = Subscriber<Svc, DetectorEvent, ()>;
pub type ResultPublisher = Publisher<Svc, ResultMessage, ()>;
pub type ResultSubscriber = Subscriber<Svc, ResultMessage, ()>;
pub type AckPublisher = Publisher<Svc, OutboxAck, ()>;
pub type AckSubscriber = Subscriber<Svc, OutboxAck, ()>;
pub type HealthPublisher = Publisher<Svc, ChannelHealth, ()>;
pub type HealthSubscriber = Subscriber<Svc, ChannelHealth, ()>;
pub type StorageHealthPublisher = Publisher<Svc, StorageHealth, ()>;
pub type StorageHealthSubscriber = Subscriber<Svc, StorageHealth, ()>;
pub type BusHealthPublisher = Publisher<Svc, BusHealth, ()>;
pub type BusHealthSubscriber = Subscriber<Svc, BusHealth, ()>;
pub type StageHealthPublisher = Publisher<Svc, StageHealth, ()>;
pub type StageHealthSubscriber = Subscriber<Svc, StageHealth, ()>;

/// A stage's [`StageHealth`] reporter: publishes at most once a second.
#[derive(Debug)]
pub struct StageReporter {
    publisher: StageHealthPublisher,
    last: Option<Instant>,
    last_connections: Instant,
    pub health: StageHealth,
}

impl StageReporter {
    pub fn new(
        node: &Node<Svc>,
        stage: crate::liveness::Stage,
        stop: Arc<AtomicBool>,
    ) -> Result<StageReporter, PortError> {
        let svc = open_edge::<StageHealth>(node, &STAGE_HEALTH)?;
        let publisher = publisher(&svc, &STAGE_HEALTH, stop, Arc::new(DropCounter::default()))?;
        Ok(StageReporter {
            publisher,
            last: None,
            last_connections: Instant::now(),
            health: StageHealth::new(stage),
        })
    }

    /// Whether a report is due (a second since the last one).
    pub fn due(&self) -> bool {
        self.last
            .is_none_or(|t| t.elapsed() >= Duration::from_secs(1))
    }

    /// Publishes the current figures if a report is due (call it every
    /// turn of the stage's loop). Loss-tolerant: a failed send is replaced
    /// by the next report. Between reports, a `wayside status` that
    /// subscribed meanwhile gets the last one within 100 ms.
    pub fn publish_if_due(&mut self) {
        use iceoryx2::port::update_connections::UpdateConnections as _;
        if self.due() {
            self.last = Some(Instant::now());
            self.health.t_ns = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos() as i64);
            if let Ok(s) = self.publisher.loan_uninit() {
                let _ = s.write_payload(self.health).send();
            }
        } else if self.last_connections.elapsed() >= Duration::from_millis(100) {
            self.last_connections = Instant::now();
            let _ = self.publisher.update_connections();
        }
    }
}

/// Quiets iceoryx2's own logger (it logs failures at debug level, which our
/// error types already report). `IOX2_LOG_LEVEL` overrides.
pub fn quiet_iceoryx_logs() {
    set_log_level_from_env_or(LogLevel::Error);
}

/// A doorbell beside an edge: a shared counter ([`crate::bell`]) its
/// producer rings after sending, so that the consumer sleeps until there is
/// work instead of polling. A ring that comes while the consumer is busy is kept for its
/// next wait, so none is lost; a consumer still looks at its edges after a
/// timeout of its own.
#[derive(Debug, Clone, Copy)]
pub struct Bell {
    pub name: &'static str,
}

/// A live source (a bus, a log at real-time pace) hands its frames over in
/// rounds this long: the SocketCAN readers drain their sockets and the
/// candump pacer releases what is due once a round. At the end of each
/// round acquisition closes the blocks it filled and rings
/// [`SAMPLES_BELL`] once, so the detector wakes about 33 times a second
/// at live pace, and a sample reaches it at most a round (plus the work)
/// after it was taken.
///
/// 30 ms, not 20: each wake-up of a stage costs more than the work it
/// wakes for at live pace (the caches are cold again), and with 20 ms
/// rounds the five stages used 2.0–2.15 % of a core for the reference
/// site, at the 2 % budget; 30 ms rounds took 11 % off that. The alarm
/// latency pays for it: p99 39.8 ms against 32.0 ms, within its 50 ms
/// budget (`BENCHMARKS.md`, session 15).
pub const LIVE_ROUND_NS: i64 = 30_000_000;

/// Acquisition → pass detector: a round of sample blocks (or beacon
/// readings) was published. Acquisition rings once a live round (about 33
/// times a second), or every few dozen blocks in a replay.
pub const SAMPLES_BELL: Bell = Bell {
    name: "wayside/samples-bell/v1",
};

/// Pass detector → analysers: detector events were published. The
/// analysers have no use for a block until an event asks for it, so they
/// sleep until this rings (their samples wait in the queue), and wake at
/// the live round's pace only while an event waits for samples still to
/// come.
pub const EVENTS_BELL: Bell = Bell {
    name: "wayside/events-bell/v1",
};

/// How long the detector sleeps at most when the samples bell does not
/// ring: its periodic duties (stage reports, late subscribers) wait for it.
pub const BELL_IDLE: Duration = Duration::from_millis(100);

/// Analysers and uplink → storage: results, or acknowledgements, were sent.
pub const STORAGE_BELL: Bell = Bell {
    name: "wayside/storage-bell/v1",
};

/// Storage → uplink: rows were committed to the outbox.
pub const OUTBOX_BELL: Bell = Bell {
    name: "wayside/outbox-bell/v1",
};

/// Where a bell's file lives: iceoryx2's shared-memory directory, under the
/// node's namespace prefix, so that namespaces (tests side by side) have
/// bells of their own.
fn bell_path(node: &Node<Svc>, bell: &Bell) -> std::path::PathBuf {
    let prefix = String::from_utf8_lossy(node.config().global.prefix.as_bytes()).into_owned();
    std::path::Path::new(BELL_DIR).join(format!("{prefix}{}.bell", bell.name.replace('/', "_")))
}

/// The directory of the bells' files (POSIX shared memory on Linux).
const BELL_DIR: &str = "/dev/shm";

fn open_bell(node: &Node<Svc>, bell: &Bell) -> Result<crate::bell::SharedBell, PortError> {
    let path = bell_path(node, bell);
    crate::bell::SharedBell::open(&path).map_err(|source| PortError::Bell {
        bell: bell.name,
        path,
        source,
    })
}

/// The producer's side of a [`Bell`].
#[derive(Debug)]
pub struct Ringer {
    bell: crate::bell::SharedBell,
}

impl Ringer {
    /// Wakes the bell's listeners (no system call when none sleeps).
    pub fn ring(&self) {
        self.bell.ring();
    }
}

/// Creates the producer's side of a bell.
pub fn ringer(node: &Node<Svc>, bell: &Bell) -> Result<Ringer, PortError> {
    Ok(Ringer {
        bell: open_bell(node, bell)?,
    })
}

/// The consumer's side of a [`Bell`].
#[derive(Debug)]
pub struct BellListener {
    bell: crate::bell::SharedBell,
    /// The count of rings this listener has seen.
    seen: AtomicU32,
}

impl BellListener {
    /// Sleeps until the bell rings or `timeout` has passed (or a signal
    /// comes); true if it rang. A ring since the last wait ends it at once,
    /// and all rings that came meanwhile are taken.
    pub fn wait(&self, timeout: Duration) -> bool {
        let seen = self.seen.load(Ordering::Relaxed);
        let mut now = self.bell.rings();
        if now == seen {
            now = self.bell.sleep_while(seen, timeout);
        }
        self.seen.store(now, Ordering::Relaxed);
        now != seen
    }
}

/// Creates the consumer's side of a bell. Rings before this are not its.
pub fn bell_listener(node: &Node<Svc>, bell: &Bell) -> Result<BellListener, PortError> {
    let bell = open_bell(node, bell)?;
    let seen = AtomicU32::new(bell.rings());
    Ok(BellListener { bell, seen })
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEST_EDGE: Edge = Edge {
        name: "wayside/test-linger/v1",
        subscriber_buffer: 16,
        history: 0,
        max_publishers: 2,
        max_subscribers: 2,
        when_full: WhenFull::Block {
            give_up_after_ms: None,
        },
    };

    /// A namespace of this test process's own.
    fn namespace(tag: &str) -> String {
        format!("u{}-{tag}", std::process::id())
    }

    /// A publisher that sends `n` values on a service a subscriber has
    /// joined but not yet received from, then lingers or not, and ends.
    fn publish_and_end(
        ns: &str,
        n: u64,
        linger: bool,
        sent: std::sync::mpsc::Sender<()>,
    ) -> std::thread::JoinHandle<bool> {
        let ns = ns.to_string();
        std::thread::spawn(move || {
            let node = create_node(&ns, "producer").expect("node");
            let svc = open_edge::<u64>(&node, &TEST_EDGE).expect("service");
            let stop = Arc::new(AtomicBool::new(false));
            let p = publisher(&svc, &TEST_EDGE, stop, Arc::default()).expect("publisher");
            for v in 0..n {
                p.send_copy(v).expect("send");
            }
            let _ = sent.send(());
            linger && linger_for_consumers(&node, || subscriber_count(&svc))
        })
    }

    /// A consumer's node and its subscriber, joined before any publisher.
    fn consumer(ns: &str) -> (Node<Svc>, Subscriber<Svc, u64, ()>) {
        let node = create_node(ns, "consumer").expect("node");
        let svc = open_edge::<u64>(&node, &TEST_EDGE).expect("service");
        let sub = subscriber(&svc, &TEST_EDGE).expect("subscriber");
        (node, sub)
    }

    fn received(sub: &Subscriber<Svc, u64, ()>) -> Vec<u64> {
        let mut got = Vec::new();
        while let Some(s) = sub.receive().expect("receive") {
            got.push(*s.payload());
        }
        got
    }

    #[test]
    fn a_subscriber_that_slept_through_a_publishers_life_gets_nothing_from_it() {
        // Why stages ending with their stream linger: iceoryx2 connects a
        // subscriber to a publisher when the subscriber next receives.
        let ns = namespace("gone");
        let (_node, sub) = consumer(&ns);
        let (tx, _rx) = std::sync::mpsc::channel();
        assert!(!publish_and_end(&ns, 3, false, tx).join().expect("producer"));
        assert_eq!(received(&sub), Vec::<u64>::new());
    }

    #[test]
    fn a_lingering_publisher_ends_once_its_consumer_has_taken_everything_and_left() {
        let ns = namespace("linger");
        let (_node, sub) = consumer(&ns);
        let (tx, rx) = std::sync::mpsc::channel();
        let producer = publish_and_end(&ns, 3, true, tx);
        // The consumer sleeps through the sends, as storage between turns.
        rx.recv_timeout(Duration::from_secs(10))
            .expect("the producer sent");
        std::thread::sleep(Duration::from_millis(50));
        assert_eq!(received(&sub), vec![0, 1, 2]);
        assert!(
            !producer.is_finished(),
            "the publisher waits for its consumer"
        );
        drop(sub);
        assert!(
            producer.join().expect("producer"),
            "it saw the consumer leave"
        );
    }

    #[test]
    fn sample_poll_sleeps_the_live_span_unless_blocks_came_in_a_rush() {
        let mut p = SamplePoll::default();
        assert_eq!(p.sleep(), SamplePoll::LIVE);
        // A live site: a few blocks per turn.
        p.took(7);
        assert_eq!(p.sleep(), SamplePoll::LIVE);
        // A replay: a queue's worth between two sleeps, over several turns.
        for _ in 0..4 {
            p.took(6);
        }
        assert_eq!(p.sleep(), SamplePoll::RUSH);
        // The count starts again after each sleep.
        assert_eq!(p.sleep(), SamplePoll::LIVE);
        // A relaxed consumer: the live span until it sees live traffic,
        // then the long sleep; 50 ms of a live site is no rush, a replay is;
        // out of a rush through the live span.
        let settled = Duration::from_millis(50);
        let mut r = SamplePoll::relaxed_to(settled);
        assert_eq!(r.sleep(), SamplePoll::LIVE);
        r.took(7);
        assert_eq!(r.sleep(), settled);
        r.took(35);
        assert_eq!(r.sleep(), settled);
        r.took(64);
        r.took(64);
        assert_eq!(r.sleep(), SamplePoll::RUSH);
        r.took(5);
        assert_eq!(r.sleep(), SamplePoll::LIVE);
        r.took(30);
        assert_eq!(r.sleep(), SamplePoll::RUSH);
        assert_eq!(r.sleep(), SamplePoll::LIVE);
    }
}
