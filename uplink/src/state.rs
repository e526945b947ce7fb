//! The uplink's state machine: what it publishes and when. It hears the
//! connection's [`Link`]s and the stages' health, and decides: the retained
//! health (or an `online` status) first on each connection, then the
//! outbox in its order within the in-flight window; acknowledgements go on
//! to storage; housekeeping repeats those storage may have missed and drops
//! a connection whose PUBACKs stopped coming; an `offline` status on the
//! way out.
//!
//! Its effects go through [`Client`] (the connection's MQTT client) and
//! [`Storage`] (the outbox and the acknowledgements to storage), so that
//! its decisions are tested without a broker, iceoryx2 or a database.

use std::collections::HashSet;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use rumqttc::{Event, Outgoing, Packet};
use tokio::sync::watch;
use wayside_messages::StatusReason;
use wayside_storage::{OutboxError, OutboxMessage, OutboxReader};
use wayside_types::config::SiteConfig;
use wayside_types::payload::{ChannelHealth, StageHealth, StorageHealth};

use crate::connection::Link;
use crate::health::{health_message, status_message};
use crate::options::{MAX_MESSAGE_BYTES, UplinkStats};
use crate::tracker::{Item, Tracker};

#[cfg(test)]
mod tests;

/// The MQTT client of a connection, as the state machine uses it.
pub(crate) trait Client {
    /// Hands a QoS 1 publish to the client without waiting; false when its
    /// request queue is full (the message goes at the next pump).
    fn try_publish(&self, topic: &str, retain: bool, payload: Vec<u8>) -> bool;
}

/// The outbox as the state machine reads it.
pub(crate) trait Outbox {
    /// IDs of up to `limit` pending messages in send order.
    fn pending_ids(&self, limit: usize) -> Result<Vec<String>, OutboxError>;
    /// A pending message (none: it was removed meanwhile).
    fn message(&self, id: &str) -> Result<Option<OutboxMessage>, OutboxError>;
    /// Whether storage still holds the message.
    fn is_pending(&self, id: &str) -> Result<bool, OutboxError>;
    /// Number of pending messages.
    fn pending(&self) -> Result<i64, OutboxError>;
}

impl Outbox for OutboxReader {
    fn pending_ids(&self, limit: usize) -> Result<Vec<String>, OutboxError> {
        OutboxReader::pending_ids(self, limit)
    }

    fn message(&self, id: &str) -> Result<Option<OutboxMessage>, OutboxError> {
        OutboxReader::message(self, id)
    }

    fn is_pending(&self, id: &str) -> Result<bool, OutboxError> {
        OutboxReader::is_pending(self, id)
    }

    fn pending(&self) -> Result<i64, OutboxError> {
        OutboxReader::len(self)
    }
}

/// Storage as the uplink sees it: the outbox it reads, and the
/// acknowledgements it passes on (storage then removes the row).
pub(crate) trait Storage {
    type Outbox: Outbox;
    /// Opens the outbox; none while the database does not exist or storage
    /// has not yet migrated it.
    fn open_outbox(&self) -> Option<Self::Outbox>;
    /// Passes the broker's acknowledgement of an outbox message on.
    fn ack(&self, message_id: &str);
}

/// How often housekeeping runs at most.
const HOUSEKEEPING_EVERY: Duration = Duration::from_millis(500);
/// How long an acknowledgement waits for storage to remove its row before
/// it is passed on again.
const ACK_AGAIN_AFTER: Duration = Duration::from_secs(2);

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Delivery {
    Unsent,
    InFlight,
    Acked,
}

/// The newest health snapshot as a message.
struct Health {
    id: String,
    message: wayside_messages::HealthMessage,
    state: Delivery,
}

pub(crate) struct Uplink<'a, S: Storage, C: Client> {
    site: &'a SiteConfig,
    stats: &'a UplinkStats,
    storage: S,
    health_topic: String,
    /// The database, for the logs.
    db_path: PathBuf,
    outbox: Option<S::Outbox>,
    tracker: Tracker,
    /// Outbox IDs published at least once and not yet removed (to count re-sends).
    ever_sent: HashSet<String>,
    epoch: u64,
    /// When the current connection was opened (its `connection_opened`).
    opened_ns: i64,
    client: Option<C>,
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

impl<'a, S: Storage, C: Client> Uplink<'a, S, C> {
    /// A state machine with no connection yet, `window` messages in flight
    /// at most.
    pub(crate) fn new(
        site: &'a SiteConfig,
        stats: &'a UplinkStats,
        storage: S,
        health_topic: String,
        window: usize,
    ) -> Self {
        Uplink {
            site,
            stats,
            storage,
            health_topic,
            db_path: site.storage.database_path(),
            outbox: None,
            tracker: Tracker::new(window),
            ever_sent: HashSet::new(),
            epoch: 0,
            opened_ns: 0,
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
        }
    }

    /// Whether the broker has acknowledged the current connection.
    pub(crate) fn connected(&self) -> bool {
        self.connected
    }

    /// The current connection's client.
    pub(crate) fn client(&self) -> Option<&C> {
        self.client.as_ref()
    }

    /// Messages handed to the client and not yet acknowledged.
    pub(crate) fn in_flight(&self) -> usize {
        self.tracker.in_flight()
    }

    /// Whether the broker acknowledged the `offline` status of
    /// [`Uplink::say_farewell`].
    pub(crate) fn farewell_acked(&self) -> bool {
        self.farewell.as_ref().is_some_and(|f| f.1)
    }

    /// Follows the connection task; reports of a connection that is already
    /// gone are ignored.
    pub(crate) fn on_link(&mut self, link: Link<C>) {
        match link {
            Link::Up {
                epoch,
                client,
                opened_ns,
            } => {
                self.epoch = epoch;
                self.opened_ns = opened_ns;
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
            Event::Incoming(Packet::PubAck(ack)) => self.on_puback(ack.pkid),
            _ => {}
        }
    }

    fn on_puback(&mut self, pkid: u16) {
        let Some(done) = self.tracker.on_puback(pkid, Instant::now()) else {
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
                self.storage.ack(&id);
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

    fn publish(&mut self, item: Item, topic: &str, retain: bool, payload: Vec<u8>) -> bool {
        let Some(client) = &self.client else {
            return false;
        };
        if !client.try_publish(topic, retain, payload) {
            return false;
        }
        self.tracker.sent(item, Instant::now());
        true
    }

    /// Keeps a stage's own figures for the next health message; whether
    /// the stage reported for the first time.
    pub(crate) fn stage_figures(&mut self, h: StageHealth) -> bool {
        match self.last_stages.get_mut(h.stage as usize) {
            Some(slot) => slot.replace(h).is_none(),
            None => false,
        }
    }

    /// Keeps storage's report; whether its state changed (a full disk,
    /// space returning), which is logged when it refuses writes.
    pub(crate) fn storage_health(&mut self, s: StorageHealth) -> bool {
        let changed = self.last_storage.is_none_or(|old| old.state != s.state);
        if changed && s.state != wayside_types::payload::storage_state::OK {
            tracing::error!(
                state = s.state,
                sqlite_code = s.sqlite_code,
                "storage refuses writes: health alarm"
            );
        }
        self.last_storage = Some(s);
        changed
    }

    /// A new bridge snapshot (`newest`), storage changing its state or a
    /// stage reporting for the first time (`changed`) makes a new health
    /// message; it replaces the `online` status.
    pub(crate) fn refresh_health(&mut self, newest: Option<ChannelHealth>, changed: bool) {
        if let Some(h) = newest {
            self.last_channels = Some(h);
        } else if !changed {
            return;
        }
        let pending = self
            .outbox
            .as_ref()
            .and_then(|c| c.pending().ok())
            .unwrap_or(0);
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
        self.health = Some(Health {
            id: msg.message_id.clone(),
            message: msg,
            state: Delivery::Unsent,
        });
        self.announce = false;
    }

    /// Publishes what the window has room for: health first (small, and
    /// says the site is online), then the outbox in its order.
    pub(crate) fn pump(&mut self) {
        if !self.connected {
            return;
        }
        let topic = self.health_topic.clone();
        if self.announce && self.tracker.has_room() {
            let msg = status_message(self.site, true, StatusReason::Connected, self.opened_ns);
            let payload = serde_json::to_vec(&msg).unwrap_or_default();
            if self.publish(Item::Health(msg.message_id), &topic, true, payload) {
                self.announce = false;
            }
        }
        if let Some(h) = &self.health
            && h.state == Delivery::Unsent
            && self.tracker.has_room()
        {
            // Stamped with the connection it goes out on, which may be a
            // later one than the snapshot's.
            let mut message = h.message.clone();
            message.connection_opened =
                Some(wayside_types::units::format_rfc3339_utc(self.opened_ns));
            let (id, payload) = (
                h.id.clone(),
                serde_json::to_vec(&message).unwrap_or_default(),
            );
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
            self.outbox = self.storage.open_outbox();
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
    fn pump_outbox(&mut self, conn: &S::Outbox) -> bool {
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
            if !self.publish(Item::Outbox(id.clone()), &topic, retain, payload) {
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
    /// messages, and drops a connection whose PUBACKs stopped coming (by
    /// sending its epoch on `reconnect`); `now` is the current time.
    pub(crate) fn housekeeping(
        &mut self,
        now: Instant,
        ack_timeout: Duration,
        reconnect: &watch::Sender<u64>,
    ) {
        if now.duration_since(self.last_housekeeping) < HOUSEKEEPING_EVERY {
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
                        if self.tracker.ack_due_again(&id, now, ACK_AGAIN_AFTER) {
                            self.storage.ack(&id);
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

    /// Publishes the retained `offline` status of a clean stop (a clean
    /// disconnect suppresses the last will); whether it was handed over.
    pub(crate) fn say_farewell(&mut self) -> bool {
        let msg = status_message(self.site, false, StatusReason::Shutdown, self.opened_ns);
        let payload = serde_json::to_vec(&msg).unwrap_or_default();
        self.farewell = Some((msg.message_id.clone(), false));
        let topic = self.health_topic.clone();
        self.publish(Item::Health(msg.message_id), &topic, true, payload)
    }
}
