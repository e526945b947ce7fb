//! Uplink: the SQLite outbox published to the depot's MQTT broker.
//!
//! Messages are read from the outbox (read-only; storage is the only writer)
//! and published with QoS 1 in outbox order: alarms before train reports,
//! oldest first, at most `max_inflight` unacknowledged at a time. When the
//! broker's PUBACK for a message arrives, uplink reports it to storage over
//! iceoryx2 and storage deletes the row; until then the row *is* the message.
//!
//! The MQTT client's in-memory queue is never trusted as storage. Every
//! connection gets a fresh rumqttc event loop, and when a connection ends
//! everything it had not acknowledged is simply read from the outbox and sent
//! again on the next one (the same message ID each time, so the depot
//! de-duplicates). Reconnects back off exponentially with random jitter; a
//! connection whose oldest message waits longer than `ack_timeout_s` for its
//! PUBACK is dropped and made again. The session is persistent (clean
//! session off, a stable client ID).
//!
//! The site's health goes to `wayside/<site>/health`, retained: the newest
//! bridge-health snapshot of the pass detector (`wayside/health/v1`), or an
//! `online` status (`wayside/status/v1`) on connecting before the first
//! snapshot, and `offline` when the uplink stops. The broker publishes the
//! last will, an `offline` status, when the connection is lost.

mod health;
mod tracker;

use std::collections::HashSet;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use rumqttc::{
    AsyncClient, Event, LastWill, MqttOptions, Outgoing, Packet, QoS, TlsConfiguration, Transport,
};
use tokio::sync::{mpsc, watch};
use wayside_messages::{StatusReason, TopicKind};
use wayside_storage::{OutboxError, OutboxMessage, OutboxReader};
use wayside_types::config::SiteConfig;
use wayside_types::payload::{ChannelHealth, OutboxAck, StageHealth, StorageHealth};
use wayside_types::services::{
    self, AckPublisher, DropCounter, HEALTH, HealthSubscriber, OUTBOX_ACKS, PortError,
    STORAGE_HEALTH, StageHealthSubscriber, StorageHealthSubscriber,
};

pub use health::{health_message, status_message, storage_report};
pub use wayside_messages::{Credentials, SecurityError, TlsFiles, tls_client_config};

use tracker::{Item, Tracker};

/// Largest message uplink publishes (train reports are far smaller); a
/// larger one stays in the outbox and is reported.
pub const MAX_MESSAGE_BYTES: usize = 16 << 20;

/// How the stage runs.
#[derive(Debug, Clone)]
pub struct UplinkOptions {
    pub namespace: String,
    /// The loop's tick: stop check, health, acknowledgement housekeeping.
    /// Messages do not wait for it: storage's outbox bell and the broker's
    /// acknowledgements wake the loop themselves. 250 ms; at 20 ms the
    /// ticks alone took 0.3 % of a core.
    pub poll_interval: Duration,
    /// How often the outbox is read when storage has not rung its bell
    /// (storage rings [`services::OUTBOX_BELL`] after each commit, so this
    /// is only the fallback).
    pub outbox_poll: Duration,
}

impl UplinkOptions {
    pub fn new(namespace: &str) -> UplinkOptions {
        UplinkOptions {
            namespace: namespace.to_string(),
            poll_interval: Duration::from_millis(250),
            outbox_poll: Duration::from_secs(1),
        }
    }
}

/// Counters for health reporting and tests.
#[derive(Debug, Default)]
pub struct UplinkStats {
    /// Outbox messages handed to the MQTT client (including re-sends).
    pub published: AtomicU64,
    /// Outbox messages published again (their first attempt was not acknowledged).
    pub resent: AtomicU64,
    /// Outbox messages acknowledged by the broker (PUBACK).
    pub acknowledged: AtomicU64,
    /// Health and status messages acknowledged by the broker.
    pub health_acknowledged: AtomicU64,
    pub connects: AtomicU64,
    pub connection_errors: AtomicU64,
    /// Connections dropped because a PUBACK took longer than `ack_timeout_s`.
    pub ack_timeouts: AtomicU64,
    /// Outbox messages larger than [`MAX_MESSAGE_BYTES`] (kept, not sent).
    pub oversized: AtomicU64,
    /// Sum and maximum of publish-to-PUBACK times, µs.
    pub ack_latency_us_sum: AtomicU64,
    pub ack_latency_us_max: AtomicU64,
    pub connected: AtomicBool,
    /// When the broker last acknowledged a message, ns since the UNIX epoch
    /// (0: never).
    pub last_ack_ns: AtomicI64,
}

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum UplinkError {
    #[error(transparent)]
    Port(#[from] PortError),
    #[error("cannot start the uplink runtime: {0}")]
    Runtime(std::io::Error),
    #[error(transparent)]
    Security(#[from] SecurityError),
    #[error("iceoryx2 {service}: {detail}")]
    Transport {
        service: &'static str,
        detail: String,
    },
}

/// `base` ± 25 %.
fn jittered(base: Duration) -> Duration {
    base.mul_f64(0.75 + 0.5 * rand::random::<f64>())
}

fn send_ack(acks: &AckPublisher, bell: &services::Ringer, message_id: &str) {
    let Ok(id) = uuid::Uuid::parse_str(message_id) else {
        tracing::warn!(
            message_id,
            "outbox message id is not a UUID; cannot acknowledge"
        );
        return;
    };
    let ack = OutboxAck {
        message_id: *id.as_bytes(),
        acked_mono_ns: 0,
    };
    match acks.loan_uninit() {
        Ok(s) => {
            match s.write_payload(ack).send() {
                // Storage sleeps until there is work.
                Ok(_) => bell.ring(),
                Err(e) => tracing::warn!(error = ?e, "cannot pass an acknowledgement to storage"),
            }
        }
        Err(e) => tracing::warn!(error = ?e, "cannot pass an acknowledgement to storage"),
    }
}

/// What the connection task reports.
enum Link {
    /// A new connection attempt with its client.
    Up {
        epoch: u64,
        client: AsyncClient,
    },
    Event {
        epoch: u64,
        event: Event,
    },
    /// The attempt or connection ended.
    Down {
        epoch: u64,
        error: String,
        was_connected: bool,
    },
}

/// Everything the connection task needs to make connections.
struct Connector {
    base: MqttOptions,
    site: SiteConfig,
    health_topic: String,
    request_capacity: usize,
    min_backoff: Duration,
    max_backoff: Duration,
}

impl Connector {
    fn options(&self) -> MqttOptions {
        let mut opts = self.base.clone();
        // A fresh will (and so a fresh message ID) for every connection.
        let will = status_message(&self.site, false, StatusReason::ConnectionLost);
        let payload = serde_json::to_vec(&will).unwrap_or_default();
        opts.set_last_will(LastWill::new(
            self.health_topic.clone(),
            payload,
            QoS::AtLeastOnce,
            true,
        ));
        opts
    }
}

/// Owns the rumqttc event loop of each connection; polls it without ever
/// being cancelled mid-packet by the stage's other work.
async fn drive(
    conn: Connector,
    tx: mpsc::UnboundedSender<Link>,
    mut shutdown: watch::Receiver<bool>,
    mut reconnect: watch::Receiver<u64>,
) {
    let mut backoff = conn.min_backoff;
    let mut epoch = 0u64;
    while !*shutdown.borrow() {
        epoch += 1;
        let (client, mut eventloop) = AsyncClient::new(conn.options(), conn.request_capacity);
        if tx.send(Link::Up { epoch, client }).is_err() {
            return;
        }
        let mut was_connected = false;
        let error = loop {
            tokio::select! {
                ev = eventloop.poll() => match ev {
                    Ok(event) => {
                        if matches!(event, Event::Incoming(Packet::ConnAck(_))) {
                            was_connected = true;
                            backoff = conn.min_backoff;
                        }
                        if tx.send(Link::Event { epoch, event }).is_err() {
                            return;
                        }
                    }
                    Err(e) => break e.to_string(),
                },
                r = reconnect.changed() => {
                    if r.is_err() {
                        break "stopping".to_string();
                    }
                    if *reconnect.borrow_and_update() == epoch {
                        break "no acknowledgement in time".to_string();
                    }
                }
                _ = shutdown.changed() => break "stopping".to_string(),
            }
        };
        drop(eventloop);
        if tx
            .send(Link::Down {
                epoch,
                error,
                was_connected,
            })
            .is_err()
        {
            return;
        }
        // Stopping: the change that ended the connection has been seen, so
        // `changed()` below would not fire again and the back-off would be
        // slept out.
        if *shutdown.borrow() {
            return;
        }
        let wait = jittered(backoff);
        backoff = (backoff * 2).min(conn.max_backoff);
        tokio::select! {
            _ = tokio::time::sleep(wait) => {}
            _ = shutdown.changed() => return,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Delivery {
    Unsent,
    InFlight,
    Acked,
}

/// The newest health snapshot as a message.
struct Health {
    id: String,
    payload: String,
    state: Delivery,
}

struct Uplink<'a> {
    site: &'a SiteConfig,
    stats: &'a UplinkStats,
    acks: &'a AckPublisher,
    storage_bell: &'a services::Ringer,
    health_topic: String,
    db_path: std::path::PathBuf,
    outbox: Option<OutboxReader>,
    tracker: Tracker,
    /// Outbox IDs published at least once and not yet removed (to count re-sends).
    ever_sent: HashSet<String>,
    epoch: u64,
    client: Option<AsyncClient>,
    connected: bool,
    health: Option<Health>,
    /// The newest bridge snapshot and storage report the health message is made of.
    last_channels: Option<ChannelHealth>,
    last_storage: Option<StorageHealth>,
    /// Each stage's last own report, by stage number.
    last_stages: [Option<StageHealth>; 5],
    /// An `online` status to announce on this connection (no snapshot yet).
    announce: bool,
    /// ID of the `offline` status sent on stopping, and whether it was acknowledged.
    farewell: Option<(String, bool)>,
    outbox_warned: bool,
    last_housekeeping: Instant,
}

impl Uplink<'_> {
    fn on_link(&mut self, link: Link) {
        match link {
            Link::Up { epoch, client } => {
                self.epoch = epoch;
                self.client = Some(client);
                self.connected = false;
            }
            Link::Event { epoch, event } if epoch == self.epoch => self.on_event(event),
            Link::Down {
                epoch,
                error,
                was_connected,
            } if epoch == self.epoch => {
                if was_connected {
                    tracing::warn!(%error, in_flight = self.tracker.in_flight(), "broker connection lost; unacknowledged messages will be sent again");
                } else {
                    tracing::info!(%error, "broker not reachable");
                }
                self.connected = false;
                self.client = None;
                self.tracker.connection_lost();
                self.stats.connected.store(false, Ordering::Relaxed);
                self.stats.connection_errors.fetch_add(1, Ordering::Relaxed);
                if let Some(h) = &mut self.health
                    && h.state == Delivery::InFlight
                {
                    h.state = Delivery::Unsent;
                }
            }
            _ => {} // a connection that is already gone
        }
    }

    fn on_event(&mut self, event: Event) {
        match event {
            Event::Incoming(Packet::ConnAck(ack)) => {
                self.connected = true;
                self.stats.connected.store(true, Ordering::Relaxed);
                self.stats.connects.fetch_add(1, Ordering::Relaxed);
                // The broker may have restarted without its state: say again
                // that the site is online (the retained health).
                match &mut self.health {
                    Some(h) => h.state = Delivery::Unsent,
                    None => self.announce = true,
                }
                tracing::info!(
                    session_present = ack.session_present,
                    "connected to the broker"
                );
            }
            Event::Outgoing(Outgoing::Publish(pkid)) => self.tracker.on_publish(pkid),
            Event::Outgoing(Outgoing::AwaitAck(pkid)) => self.tracker.on_await_ack(pkid),
            Event::Incoming(Packet::PubAck(ack)) => {
                let Some(done) = self.tracker.on_puback(ack.pkid, Instant::now()) else {
                    return;
                };
                let us = done.latency.as_micros() as u64;
                self.stats.last_ack_ns.store(
                    std::time::SystemTime::now()
                        .duration_since(std::time::UNIX_EPOCH)
                        .map_or(0, |d| d.as_nanos() as i64),
                    Ordering::Relaxed,
                );
                self.stats
                    .ack_latency_us_sum
                    .fetch_add(us, Ordering::Relaxed);
                self.stats
                    .ack_latency_us_max
                    .fetch_max(us, Ordering::Relaxed);
                match done.item {
                    Item::Outbox(id) => {
                        send_ack(self.acks, self.storage_bell, &id);
                        self.stats.acknowledged.fetch_add(1, Ordering::Relaxed);
                    }
                    Item::Health(id) => {
                        self.stats
                            .health_acknowledged
                            .fetch_add(1, Ordering::Relaxed);
                        if let Some(h) = &mut self.health
                            && h.id == id
                            && h.state == Delivery::InFlight
                        {
                            h.state = Delivery::Acked;
                        }
                        if let Some((fid, acked)) = &mut self.farewell
                            && *fid == id
                        {
                            *acked = true;
                        }
                    }
                }
            }
            _ => {}
        }
    }

    fn publish(&mut self, item: Item, topic: &str, retain: bool, payload: Vec<u8>) -> bool {
        let Some(client) = &self.client else {
            return false;
        };
        match client.try_publish(topic, QoS::AtLeastOnce, retain, payload) {
            Ok(()) => {
                self.tracker.sent(item, Instant::now());
                true
            }
            Err(e) => {
                tracing::debug!(error = %e, "the MQTT client's request queue is full");
                false
            }
        }
    }

    /// Takes the newest health snapshot, if the detector sent one, and the
    /// newest storage report; a new snapshot, or storage changing its state
    /// (a full disk, space returning), makes a new health message.
    fn take_health(
        &mut self,
        sub: &HealthSubscriber,
        storage: &StorageHealthSubscriber,
        stages: &StageHealthSubscriber,
    ) {
        // The stages' own figures go out with the next health message.
        loop {
            match stages.receive() {
                Ok(Some(s)) => {
                    let h = *s.payload();
                    if let Some(slot) = self.last_stages.get_mut(h.stage as usize) {
                        *slot = Some(h);
                    }
                }
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!(error = ?e, "cannot receive the stages' figures");
                    break;
                }
            }
        }
        let mut newest: Option<ChannelHealth> = None;
        loop {
            match sub.receive() {
                Ok(Some(s)) => newest = Some(*s.payload()),
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!(error = ?e, "cannot receive health snapshots");
                    break;
                }
            }
        }
        let mut storage_changed = false;
        loop {
            match storage.receive() {
                Ok(Some(s)) => {
                    let s = *s.payload();
                    if self.last_storage.is_none_or(|old| old.state != s.state) {
                        storage_changed = true;
                        if s.state != wayside_types::payload::storage_state::OK {
                            tracing::error!(
                                state = s.state,
                                sqlite_code = s.sqlite_code,
                                "storage refuses writes: health alarm"
                            );
                        }
                    }
                    self.last_storage = Some(s);
                }
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!(error = ?e, "cannot receive storage health");
                    break;
                }
            }
        }
        if let Some(h) = newest {
            self.last_channels = Some(h);
        } else if !storage_changed {
            return;
        }
        let pending = self.outbox.as_ref().and_then(|c| c.len().ok()).unwrap_or(0);
        let msg = health_message(
            self.site,
            self.last_channels.as_ref(),
            self.last_storage.as_ref(),
            &self
                .last_stages
                .iter()
                .flatten()
                .copied()
                .collect::<Vec<_>>(),
            pending,
        );
        match serde_json::to_string(&msg) {
            Ok(payload) => {
                self.health = Some(Health {
                    id: msg.message_id,
                    payload,
                    state: Delivery::Unsent,
                });
                self.announce = false;
            }
            Err(e) => tracing::warn!(error = %e, "cannot encode a health message"),
        }
    }

    /// Publishes what the window has room for: health first (small, and
    /// says the site is online), then the outbox in its order.
    fn pump(&mut self) {
        if !self.connected {
            return;
        }
        let topic = self.health_topic.clone();
        if self.announce && self.tracker.has_room() {
            let msg = status_message(self.site, true, StatusReason::Connected);
            let payload = serde_json::to_vec(&msg).unwrap_or_default();
            if self.publish(Item::Health(msg.message_id), &topic, true, payload) {
                self.announce = false;
            }
        }
        if let Some(h) = &self.health
            && h.state == Delivery::Unsent
            && self.tracker.has_room()
        {
            let (id, payload) = (h.id.clone(), h.payload.clone().into_bytes());
            if self.publish(Item::Health(id), &topic, true, payload)
                && let Some(h) = &mut self.health
            {
                h.state = Delivery::InFlight;
            }
        }
        if !self.tracker.has_room() {
            return;
        }
        if self.outbox.is_none() {
            self.outbox = OutboxReader::open(&self.db_path);
        }
        let Some(conn) = self.outbox.take() else {
            return;
        };
        let keep = self.pump_outbox(&conn);
        if keep {
            self.outbox = Some(conn);
        }
    }

    /// Returns false if the connection failed and must be reopened.
    fn pump_outbox(&mut self, conn: &OutboxReader) -> bool {
        let limit = self.tracker.in_flight() + self.tracker.acked_ids().len() + 64;
        let ids = match conn.pending_ids(limit) {
            Ok(ids) => ids,
            Err(e) => return self.outbox_error(e),
        };
        for id in ids {
            if !self.tracker.has_room() {
                break;
            }
            if self.tracker.is_busy(&id) {
                continue;
            }
            let OutboxMessage {
                topic,
                payload,
                retain,
            } = match conn.message(&id) {
                Ok(Some(m)) => m,
                Ok(None) => continue, // removed meanwhile
                Err(e) => return self.outbox_error(e),
            };
            if payload.len() > MAX_MESSAGE_BYTES {
                if self.ever_sent.insert(id.clone()) {
                    self.stats.oversized.fetch_add(1, Ordering::Relaxed);
                    tracing::error!(message_id = %id, bytes = payload.len(), limit = MAX_MESSAGE_BYTES, "outbox message too large to publish; it stays in the outbox");
                }
                continue;
            }
            if !self.publish(
                Item::Outbox(id.clone()),
                &topic,
                retain,
                payload.into_bytes(),
            ) {
                break;
            }
            self.stats.published.fetch_add(1, Ordering::Relaxed);
            if !self.ever_sent.insert(id) {
                self.stats.resent.fetch_add(1, Ordering::Relaxed);
            }
        }
        self.outbox_warned = false;
        true
    }

    fn outbox_error(&mut self, e: OutboxError) -> bool {
        if !self.outbox_warned {
            tracing::warn!(error = %e, db = %self.db_path.display(), "cannot read the outbox; retrying");
            self.outbox_warned = true;
        }
        false
    }

    /// Repeats acknowledgements storage may have missed, forgets removed
    /// messages, and drops a connection whose PUBACKs stopped coming.
    fn housekeeping(&mut self, ack_timeout: Duration, reconnect: &watch::Sender<u64>) {
        let now = Instant::now();
        if now.duration_since(self.last_housekeeping) < Duration::from_millis(500) {
            return;
        }
        self.last_housekeeping = now;
        if let Some(conn) = self.outbox.take() {
            let mut ok = true;
            for id in self.tracker.acked_ids() {
                match conn.is_pending(&id) {
                    Ok(false) => {
                        self.tracker.removed(&id);
                        self.ever_sent.remove(&id);
                    }
                    Ok(true) => {
                        if self.tracker.ack_due_again(&id, now, Duration::from_secs(2)) {
                            send_ack(self.acks, self.storage_bell, &id);
                        }
                    }
                    Err(e) => {
                        ok = self.outbox_error(e);
                        break;
                    }
                }
            }
            if ok {
                self.outbox = Some(conn);
            }
        }
        if self.connected
            && let Some(oldest) = self.tracker.oldest_in_flight()
            && now.duration_since(oldest) > ack_timeout
        {
            tracing::warn!(
                waited_s = now.duration_since(oldest).as_secs(),
                "no PUBACK from the broker in time; reconnecting"
            );
            self.stats.ack_timeouts.fetch_add(1, Ordering::Relaxed);
            self.connected = false;
            let _ = reconnect.send(self.epoch);
        }
    }
}

fn mqtt_options(site: &SiteConfig) -> Result<MqttOptions, UplinkError> {
    let u = &site.uplink;
    let client_id = u
        .client_id
        .clone()
        .unwrap_or_else(|| format!("wayside-{}", site.site.id));
    let mut mqtt = MqttOptions::new(client_id, u.host.clone(), u.port);
    mqtt.set_keep_alive(Duration::from_secs(u.keep_alive_s))
        .set_clean_session(false)
        .set_inflight(u.max_inflight)
        .set_max_packet_size(MAX_MESSAGE_BYTES + 4096, MAX_MESSAGE_BYTES + 4096);
    if let Some(path) = &u.credentials_file {
        let c = Credentials::from_file(path)?;
        mqtt.set_credentials(c.username, c.password);
    }
    if u.tls {
        let files = TlsFiles {
            ca_file: u.ca_file.clone().unwrap_or_default(),
            client: u.client_cert_file.clone().zip(u.client_key_file.clone()),
        };
        let config = tls_client_config(&files)?;
        mqtt.set_transport(Transport::tls_with_config(TlsConfiguration::Rustls(config)));
    }
    Ok(mqtt)
}

/// Runs the uplink until `stop` (or SIGINT/SIGTERM).
pub fn run(
    site: &SiteConfig,
    options: &UplinkOptions,
    stats: Arc<UplinkStats>,
    stop: Arc<AtomicBool>,
) -> Result<(), UplinkError> {
    let base = mqtt_options(site)?;
    let node = services::create_node(&options.namespace, "uplink")?;
    let acks_svc = services::open_edge::<OutboxAck>(&node, &OUTBOX_ACKS)?;
    let acks = services::publisher(
        &acks_svc,
        &OUTBOX_ACKS,
        stop.clone(),
        Arc::new(DropCounter::default()),
    )?;
    let health_svc = services::open_edge::<ChannelHealth>(&node, &HEALTH)?;
    let health_sub = services::subscriber(&health_svc, &HEALTH)?;
    let storage_svc = services::open_edge::<StorageHealth>(&node, &STORAGE_HEALTH)?;
    let storage_sub = services::subscriber(&storage_svc, &STORAGE_HEALTH)?;
    let stages_svc = services::open_edge::<StageHealth>(&node, &services::STAGE_HEALTH)?;
    let stages_sub = services::subscriber(&stages_svc, &services::STAGE_HEALTH)?;
    let mut report =
        services::StageReporter::new(&node, wayside_types::liveness::Stage::Uplink, stop.clone())?;
    let storage_bell = services::ringer(&node, &services::STORAGE_BELL)?;
    // Rung on the way out to wake the bell's thread.
    let own_bell = services::ringer(&node, &services::OUTBOX_BELL)?;
    // Storage's outbox bell, heard by a thread of its own (iceoryx2 ports
    // stay on the thread that made them) and passed to the runtime.
    let outbox_rang = Arc::new(tokio::sync::Notify::new());
    let bell_stop = Arc::new(AtomicBool::new(false));
    let bell_thread = {
        let (ns, rang, halt) = (
            options.namespace.clone(),
            outbox_rang.clone(),
            bell_stop.clone(),
        );
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let t = std::thread::Builder::new()
            .name("uplink-bell".into())
            .spawn(move || {
                let listener = services::create_node(&ns, "uplink-bell").and_then(|node| {
                    Ok((
                        services::bell_listener(&node, &services::OUTBOX_BELL)?,
                        node,
                    ))
                });
                let (listener, _node) = match listener {
                    Ok(x) => {
                        let _ = ready_tx.send(Ok(()));
                        x
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                // The stage rings its own bell on the way out.
                while !halt.load(Ordering::Relaxed) {
                    if listener.wait(Duration::from_secs(1)) {
                        rang.notify_one();
                    }
                }
            })
            .map_err(UplinkError::Runtime)?;
        match ready_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                let _ = t.join();
                return Err(e.into());
            }
            Err(_) => tracing::warn!("the outbox bell's thread ended; the outbox is polled"),
        }
        t
    };

    let u = &site.uplink;
    let health_topic = wayside_messages::topic(&u.topic_prefix, &site.site.id, TopicKind::Health);
    let connector = Connector {
        base,
        site: site.clone(),
        health_topic: health_topic.clone(),
        request_capacity: u.max_inflight as usize + 16,
        min_backoff: Duration::from_millis(u.reconnect_min_ms),
        max_backoff: Duration::from_millis(u.reconnect_max_ms),
    };
    let ack_timeout = Duration::from_secs(u.ack_timeout_s);

    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(UplinkError::Runtime)?;
    tracing::info!(broker = %format!("{}://{}:{}", if u.tls { "mqtts" } else { "mqtt" }, u.host, u.port), "uplink started");
    rt.block_on(async {
        let (tx, mut rx) = mpsc::unbounded_channel();
        let (shutdown_tx, shutdown_rx) = watch::channel(false);
        let (reconnect_tx, reconnect_rx) = watch::channel(0u64);
        let driver = tokio::spawn(drive(connector, tx, shutdown_rx, reconnect_rx));
        let mut up = Uplink {
            site,
            stats: &stats,
            acks: &acks,
            storage_bell: &storage_bell,
            health_topic,
            db_path: site.storage.database_path(),
            outbox: None,
            tracker: Tracker::new(u.max_inflight as usize),
            ever_sent: HashSet::new(),
            epoch: 0,
            client: None,
            connected: false,
            health: None,
            last_channels: None,
            last_storage: None,
            last_stages: [None; 5],
            announce: false,
            farewell: None,
            outbox_warned: false,
            last_housekeeping: Instant::now(),
        };
        let mut tick = tokio::time::interval(options.poll_interval);
        let mut last_pump = Instant::now();
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        loop {
            tokio::select! {
                link = rx.recv() => match link {
                    Some(l) => up.on_link(l),
                    None => break,
                },
                _ = outbox_rang.notified() => {
                    up.pump();
                    last_pump = Instant::now();
                }
                _ = tick.tick() => {
                    wayside_types::liveness::beat(wayside_types::liveness::Stage::Uplink);
                    if stop.load(Ordering::Relaxed) || !services::wait(&node, Duration::ZERO) {
                        break;
                    }
                    up.take_health(&health_sub, &storage_sub, &stages_sub);
                    if last_pump.elapsed() >= options.outbox_poll {
                        up.pump();
                        last_pump = Instant::now();
                    }
                    up.housekeeping(ack_timeout, &reconnect_tx);
                    if report.due() {
                        let h = &mut report.health;
                        h.received = stats.published.load(Ordering::Relaxed);
                        h.sent = stats.acknowledged.load(Ordering::Relaxed);
                        h.backlog = up.tracker.in_flight() as u64;
                        h.connected = u8::from(up.connected);
                        h.last_ack_ns = stats.last_ack_ns.load(Ordering::Relaxed);
                    }
                    report.publish_if_due();
                }
            }
        }
        // Say goodbye: a retained `offline` (a clean disconnect suppresses
        // the last will), then DISCONNECT; both bounded in time.
        if up.connected {
            let msg = status_message(site, false, StatusReason::Shutdown);
            let payload = serde_json::to_vec(&msg).unwrap_or_default();
            up.farewell = Some((msg.message_id.clone(), false));
            let topic = up.health_topic.clone();
            if up.publish(Item::Health(msg.message_id), &topic, true, payload) {
                // A loaded broker may take a while to acknowledge.
                let deadline = tokio::time::Instant::now() + Duration::from_secs(5);
                while up.connected && !up.farewell.as_ref().is_some_and(|f| f.1) {
                    match tokio::time::timeout_at(deadline, rx.recv()).await {
                        Ok(Some(l)) => up.on_link(l),
                        _ => break,
                    }
                }
            }
            if let Some(c) = &up.client
                && c.try_disconnect().is_ok()
            {
                // Until the DISCONNECT is out: closing the socket before it
                // makes the broker publish the last will (a lost connection).
                let deadline = tokio::time::Instant::now() + Duration::from_secs(5);
                while let Ok(Some(l)) = tokio::time::timeout_at(deadline, rx.recv()).await {
                    if matches!(
                        l,
                        Link::Event {
                            event: Event::Outgoing(Outgoing::Disconnect),
                            ..
                        } | Link::Down { .. }
                    ) {
                        break;
                    }
                }
            }
        }
        let _ = shutdown_tx.send(true);
        let _ = tokio::time::timeout(Duration::from_secs(2), driver).await;
    });
    bell_stop.store(true, Ordering::Relaxed);
    own_bell.ring();
    let _ = bell_thread.join();
    stats.connected.store(false, Ordering::Relaxed);
    tracing::info!("uplink stopped");
    Ok(())
}
