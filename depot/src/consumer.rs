//! The consumer: one persistent MQTT session, each message checked, stored
//! and only then acknowledged.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use wayside_messages::{BrokerAddress, Credentials, SecurityError, TlsFiles};
use wayside_messages::{Rejection, SchemaError, Topic, TopicKind, Validator, Waveform};

use crate::db::{Store, StoreError, StoreUrl, Stored};
use crate::link::{Incoming, Link, MqttVersion, Options};
use crate::retention::WaveformRetention;
use crate::sql::SqlError;

/// Largest message accepted by default; anything larger is rejected.
pub const DEFAULT_MAX_MESSAGE_BYTES: usize = 1 << 20;

/// How the depot consumer connects and where it stores.
#[derive(Debug, Clone)]
pub struct DepotOptions {
    pub broker: BrokerAddress,
    /// Where accepted messages are stored: a SQLite file (the default)
    /// or a PostgreSQL database.
    pub store: StoreUrl,
    /// Stable client ID: the broker keeps the session (and queues messages
    /// for it while the depot is away) under this name. Each consumer of
    /// a shared group needs its own, kept across its restarts.
    pub client_id: String,
    pub topic_filter: String,
    /// Share the subscription with every consumer of this group
    /// (`$share/GROUP/FILTER`, MQTT 5): the broker gives each message to
    /// one of them. Needs [`MqttVersion::V5`].
    pub share_group: Option<String>,
    pub mqtt_version: MqttVersion,
    pub max_message_bytes: usize,
    pub credentials: Option<Credentials>,
    /// Needed for an `mqtts://` broker.
    pub tls: Option<TlsFiles>,
    pub reconnect_min: Duration,
    pub reconnect_max: Duration,
    /// Waveform files of passes older than this are deleted, at start and
    /// every [`PRUNE_INTERVAL`]; `None` keeps them all.
    pub waveform_retention: Option<WaveformRetention>,
}

/// How often the consumer prunes waveforms under a retention: often enough
/// that the store overshoots its retention by at most this.
pub const PRUNE_INTERVAL: Duration = Duration::from_secs(3600);

impl DepotOptions {
    pub fn new(broker: BrokerAddress, store: impl Into<StoreUrl>) -> DepotOptions {
        DepotOptions {
            broker,
            store: store.into(),
            client_id: "wayside-depot".into(),
            topic_filter: wayside_messages::every_site(wayside_messages::DEFAULT_TOPIC_PREFIX),
            share_group: None,
            mqtt_version: MqttVersion::V311,
            max_message_bytes: DEFAULT_MAX_MESSAGE_BYTES,
            credentials: None,
            tls: None,
            reconnect_min: Duration::from_millis(100),
            reconnect_max: Duration::from_secs(10),
            waveform_retention: None,
        }
    }
}

impl DepotOptions {
    /// The filter subscribed to: the topic filter, shared if in a group.
    pub fn subscription(&self) -> String {
        match &self.share_group {
            Some(g) => format!("$share/{g}/{}", self.topic_filter),
            None => self.topic_filter.clone(),
        }
    }
}

/// Counters of a running consumer.
#[derive(Debug, Default)]
pub struct DepotStats {
    pub received: AtomicU64,
    pub stored: AtomicU64,
    pub duplicates: AtomicU64,
    pub rejected: AtomicU64,
    pub connects: AtomicU64,
    /// Subscriptions the broker granted (one per connection).
    pub subscribed: AtomicU64,
    pub store_errors: AtomicU64,
}

/// Why the consumer could not run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DepotError {
    #[error("depot store {store}")]
    Db {
        store: String,
        #[source]
        source: SqlError,
    },
    #[error("depot store {store}")]
    PgConfig {
        store: String,
        #[source]
        source: crate::sql::PgConfigError,
    },
    #[error("depot store {store}: journal_mode is {got:?}, expected \"wal\"")]
    NotWal { store: String, got: String },
    #[error("depot store {store} has schema version {found}, newer than this build's {known}")]
    TooNew {
        store: String,
        found: i64,
        known: i64,
    },
    #[error(
        "depot store {store} has schema version {found}, older than the {needed} this \
         query needs: run `wayside-depot consume` (or `prune`) on it once to upgrade it"
    )]
    TooOld {
        store: String,
        found: i64,
        needed: i64,
    },
    #[error("an mqtts:// broker needs --ca-file")]
    NoCa,
    #[error("a shared subscription (--share) needs MQTT 5 (--mqtt-version 5)")]
    ShareNeedsV5,
    #[error(transparent)]
    Security(#[from] SecurityError),
    #[error("cannot start the depot runtime")]
    Runtime(#[source] std::io::Error),
    #[error("the built-in message schemas")]
    Schema(#[from] SchemaError),
}

/// The consumer's state between messages.
struct Consumer<'s> {
    store: Store,
    schemas: Validator,
    max_bytes: usize,
    stats: Arc<DepotStats>,
    retention: Option<WaveformRetention>,
    stop: &'s AtomicBool,
}

/// An error with its causes, for a log line.
pub(crate) fn chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        text.push_str(": ");
        text.push_str(&s.to_string());
        source = s.source();
    }
    text
}

/// The longest wait between two tries of a message the store refused.
const RETRY_MAX: Duration = Duration::from_secs(5);

/// What became of a message the consumer took.
enum Outcome {
    Stored(Stored),
    Rejected(Rejection),
}

impl Consumer<'_> {
    /// Checks and stores one message; true if it may be acknowledged.
    ///
    /// A store that fails for a reason that may pass (its server
    /// restarting, a lock, a full disk) is tried again in place, with a
    /// growing pause, until it takes the message or the consumer is
    /// stopped: the next message must not overtake it, and the broker
    /// would deliver it again only after a reconnect. A failure that the
    /// same message would meet again is a reject, kept, and acknowledged.
    async fn handle(&mut self, topic: &str, payload: &[u8]) -> bool {
        self.stats.received.fetch_add(1, Ordering::Relaxed);
        let mut pause = Duration::from_millis(50);
        loop {
            match self.try_handle(topic, payload).await {
                Ok(Outcome::Stored(Stored::New)) => {
                    self.stats.stored.fetch_add(1, Ordering::Relaxed);
                    tracing::debug!(topic, "stored");
                    return true;
                }
                Ok(Outcome::Stored(Stored::Duplicate)) => {
                    self.stats.duplicates.fetch_add(1, Ordering::Relaxed);
                    tracing::debug!(topic, "duplicate message ignored");
                    return true;
                }
                Ok(Outcome::Rejected(r)) => {
                    self.reject(topic, &r, payload.len()).await;
                    return true;
                }
                Err(e) if e.is_transient() => {
                    self.stats.store_errors.fetch_add(1, Ordering::Relaxed);
                    tracing::warn!(error = %chain(&e), topic, retry_in_ms = pause.as_millis() as u64, "cannot store a message; trying again");
                    if self.stop.load(Ordering::Relaxed) {
                        return false;
                    }
                    tokio::time::sleep(pause).await;
                    pause = (pause * 2).min(RETRY_MAX);
                }
                Err(e) => {
                    self.stats.store_errors.fetch_add(1, Ordering::Relaxed);
                    let r = Rejection {
                        reason: "unstorable",
                        detail: chain(&e),
                    };
                    self.reject(topic, &r, payload.len()).await;
                    return true;
                }
            }
        }
    }

    async fn try_handle(&mut self, topic: &str, payload: &[u8]) -> Result<Outcome, SqlError> {
        if Topic::parse(topic).is_ok_and(|t| t.kind == TopicKind::Waveform) {
            return self.handle_waveform(topic, payload).await;
        }
        let a = match self.schemas.check(topic, payload, self.max_bytes) {
            Ok(a) => a,
            Err(r) => return Ok(Outcome::Rejected(r)),
        };
        // `check` parsed it as JSON, so it is UTF-8.
        let text = String::from_utf8_lossy(payload);
        match self.store.store(topic, &a, &text).await {
            Ok(s) => Ok(Outcome::Stored(s)),
            Err(StoreError::Report(e)) => Ok(Outcome::Rejected(Rejection {
                reason: "invalid",
                detail: e.to_string(),
            })),
            Err(StoreError::Db(e)) => {
                if e.is_missing_partition() {
                    crate::db::forget_months();
                }
                Err(e)
            }
        }
    }

    /// Deletes what is past the retention. A failure is logged and
    /// retried at the next prune: it must not stop the consumer.
    async fn prune(&mut self) {
        let Some(keep) = self.retention else { return };
        match self.store.prune(keep, std::time::SystemTime::now()).await {
            Ok(p) if p.waveforms > 0 => {
                tracing::info!(waveforms = p.waveforms, bytes = p.bytes, before = %p.before, "old waveforms deleted");
            }
            Ok(_) => {}
            Err(e) => tracing::error!(error = %chain(&e), "cannot delete old waveforms"),
        }
    }

    /// Counts, logs and records a rejected message (which is then
    /// acknowledged: delivering it again would not make it valid).
    async fn reject(&mut self, topic: &str, r: &Rejection, bytes: usize) {
        self.stats.rejected.fetch_add(1, Ordering::Relaxed);
        tracing::warn!(topic, reason = r.reason, detail = %r.detail.chars().take(200).collect::<String>(), bytes, "message rejected");
        if let Err(e) = self.store.record_reject(topic, r, bytes).await {
            tracing::error!(error = %chain(&e), "cannot record a rejected message");
        }
    }

    /// A waveform file: binary, so it is checked as an Arrow file of the
    /// waveform schema (not as JSON) from the site its topic names.
    async fn handle_waveform(&mut self, topic: &str, payload: &[u8]) -> Result<Outcome, SqlError> {
        let site = Topic::parse(topic).map(|t| t.site_id).unwrap_or_default();
        if payload.len() > MAX_WAVEFORM_BYTES {
            return Ok(Outcome::Rejected(Rejection {
                reason: "oversized",
                detail: format!("{} bytes, more than {MAX_WAVEFORM_BYTES}", payload.len()),
            }));
        }
        let w = match Waveform::from_arrow_ipc(payload) {
            Ok(w) if w.site_id == site => w,
            Ok(w) => {
                return Ok(Outcome::Rejected(Rejection {
                    reason: "site_mismatch",
                    detail: format!("site_id {:?} on the topic of site {site:?}", w.site_id),
                }));
            }
            Err(e) => {
                return Ok(Outcome::Rejected(Rejection {
                    reason: "invalid",
                    detail: format!("{e:#}"),
                }));
            }
        };
        let stored = self.store.store_waveform(&w, payload).await?;
        tracing::debug!(topic, pass_id = %w.pass_id, bytes = payload.len(), "waveform");
        Ok(Outcome::Stored(stored))
    }
}

/// Largest waveform file accepted: the site's uplink sends at most 16 MiB.
pub const MAX_WAVEFORM_BYTES: usize = 16 << 20;

async fn stopped(stop: &AtomicBool) {
    while !stop.load(Ordering::Relaxed) {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// How long a starting consumer waits for its PostgreSQL server.
const STORE_WAIT: Duration = Duration::from_secs(60);

/// Runs the consumer until `stop` is raised.
pub fn run(
    options: &DepotOptions,
    stats: Arc<DepotStats>,
    stop: Arc<AtomicBool>,
) -> Result<(), DepotError> {
    if options.share_group.is_some() && options.mqtt_version != MqttVersion::V5 {
        return Err(DepotError::ShareNeedsV5);
    }
    let mqtt = Options::new(options)?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(DepotError::Runtime)?;
    rt.block_on(async {
        let mut consumer = Consumer {
            store: Store::open(&options.store, STORE_WAIT).await?,
            schemas: Validator::new()?,
            max_bytes: options.max_message_bytes,
            stats: stats.clone(),
            retention: options.waveform_retention,
            stop: &stop,
        };
        consumer.prune().await;
        tracing::info!(broker = %format!("{}:{}", options.broker.host, options.broker.port), store = %options.store, filter = %options.subscription(), client_id = %options.client_id, "depot consumer started");
        let mut backoff = options.reconnect_min;
        let mut prune_every = tokio::time::interval_at(tokio::time::Instant::now() + PRUNE_INTERVAL, PRUNE_INTERVAL);
        prune_every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let filter = options.subscription();
        'connections: while !stop.load(Ordering::Relaxed) {
            let mut link = Link::new(&mqtt);
            loop {
                let ev = tokio::select! {
                    ev = link.poll() => ev,
                    _ = stopped(&stop) => break 'connections,
                    _ = prune_every.tick(), if consumer.retention.is_some() => {
                        consumer.prune().await;
                        continue;
                    }
                };
                match ev {
                    Ok(Incoming::Connected { session_present }) => {
                        backoff = options.reconnect_min;
                        stats.connects.fetch_add(1, Ordering::Relaxed);
                        tracing::info!(session_present, "depot connected");
                        if let Err(e) = link.subscribe(&filter) {
                            tracing::error!(error = %e, "cannot subscribe");
                        }
                    }
                    Ok(Incoming::Subscribed { granted: true }) => {
                        stats.subscribed.fetch_add(1, Ordering::Relaxed);
                        tracing::info!(filter = %filter, "depot subscribed");
                    }
                    Ok(Incoming::Subscribed { granted: false }) => {
                        tracing::error!(filter = %filter, "the broker refused the subscription");
                    }
                    Ok(Incoming::Message(m)) => {
                        if consumer.handle(&m.topic(), m.payload()).await && let Err(e) = link.ack(&m) {
                            tracing::warn!(error = %e, "cannot acknowledge; the broker will deliver the message again");
                        }
                    }
                    Ok(Incoming::Other) => {}
                    Err(e) => {
                        tracing::warn!(error = %e, "depot connection lost");
                        break;
                    }
                }
            }
            drop(link);
            let wait = backoff.mul_f64(0.75 + 0.5 * rand::random::<f64>());
            backoff = (backoff * 2).min(options.reconnect_max);
            tokio::select! {
                _ = tokio::time::sleep(wait) => {}
                _ = stopped(&stop) => break,
            }
        }
        Ok::<(), DepotError>(())
    })?;
    tracing::info!(
        received = stats.received.load(Ordering::Relaxed),
        stored = stats.stored.load(Ordering::Relaxed),
        duplicates = stats.duplicates.load(Ordering::Relaxed),
        rejected = stats.rejected.load(Ordering::Relaxed),
        "depot consumer stopped"
    );
    Ok(())
}
