//! Uplink: the SQLite outbox published to the depot's MQTT broker.
//!
//! Messages are read from the outbox (read-only; storage is the only writer),
//! published with QoS 1 in outbox order (alarms first), and reported back to
//! storage over iceoryx2 when the broker's PUBACK arrives; storage then
//! deletes the row. The MQTT client's in-memory queue is never trusted as
//! storage: after a reconnect without a resumed session, everything not yet
//! acknowledged is simply read from the outbox and sent again (the depot
//! de-duplicates by message ID).

use std::collections::{HashMap, HashSet, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use rumqttc::{AsyncClient, Event, MqttOptions, Outgoing, Packet, QoS};
use rusqlite::{Connection, OpenFlags};
use wayside_types::config::SiteConfig;
use wayside_types::outbox::SELECT_PENDING;
use wayside_types::payload::OutboxAck;
use wayside_types::services::{self, AckPublisher, DropCounter, OUTBOX_ACKS, PortError};

/// How the stage runs.
#[derive(Debug, Clone)]
pub struct UplinkOptions {
    pub namespace: String,
    /// How often the outbox is read for new messages.
    pub poll_interval: Duration,
    /// An unacknowledged message is published again after this long.
    pub resend_after: Duration,
}

impl UplinkOptions {
    pub fn new(namespace: &str) -> UplinkOptions {
        UplinkOptions {
            namespace: namespace.to_string(),
            poll_interval: Duration::from_millis(50),
            resend_after: Duration::from_secs(30),
        }
    }
}

/// Counters for health reporting.
#[derive(Debug, Default)]
pub struct UplinkStats {
    pub published: AtomicU64,
    pub acknowledged: AtomicU64,
    pub connects: AtomicU64,
    pub connection_errors: AtomicU64,
    pub connected: AtomicBool,
}

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum UplinkError {
    #[error(transparent)]
    Port(#[from] PortError),
    #[error("cannot start the uplink runtime: {0}")]
    Runtime(std::io::Error),
    #[error("cannot read the credentials file {path}: {detail}")]
    Credentials { path: PathBuf, detail: String },
}

struct Pending {
    message_id: String,
    topic: String,
    payload: String,
    retain: bool,
}

fn read_outbox(conn: &Connection, limit: usize) -> rusqlite::Result<Vec<Pending>> {
    let mut st = conn.prepare_cached(SELECT_PENDING)?;
    let rows = st.query_map([limit as i64], |r| {
        Ok(Pending {
            message_id: r.get(0)?,
            topic: r.get(1)?,
            payload: r.get(2)?,
            retain: r.get::<_, i64>(3)? != 0,
        })
    })?;
    rows.collect()
}

fn open_outbox(path: &Path) -> Option<Connection> {
    if !path.exists() {
        return None;
    }
    let conn = Connection::open_with_flags(
        path,
        OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )
    .ok()?;
    conn.busy_timeout(Duration::from_secs(2)).ok()?;
    // The outbox table exists once storage has migrated the database.
    conn.prepare(SELECT_PENDING).ok()?;
    Some(conn)
}

/// Reads `username = "..."` and `password = "..."` from a credentials file.
fn read_credentials(path: &Path) -> Result<(String, String), UplinkError> {
    let err = |detail: String| UplinkError::Credentials {
        path: path.to_path_buf(),
        detail,
    };
    let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
    let value: toml_lite::Table = toml_lite::parse(&text).map_err(err)?;
    let get = |k: &str| {
        value
            .get(k)
            .cloned()
            .ok_or_else(|| err(format!("key `{k}` is missing")))
    };
    Ok((get("username")?, get("password")?))
}

/// A minimal `key = "value"` reader for the credentials file, so that the
/// secret never passes through the site configuration's parser or logs.
mod toml_lite {
    pub type Table = std::collections::HashMap<String, String>;
    pub fn parse(text: &str) -> Result<Table, String> {
        let mut t = Table::new();
        for (n, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let (k, v) = line
                .split_once('=')
                .ok_or_else(|| format!("line {}: expected key = \"value\"", n + 1))?;
            let v = v.trim();
            let v = v
                .strip_prefix('"')
                .and_then(|v| v.strip_suffix('"'))
                .ok_or_else(|| format!("line {}: the value must be in double quotes", n + 1))?;
            t.insert(k.trim().to_string(), v.to_string());
        }
        Ok(t)
    }
}

fn jitter_fraction() -> f64 {
    let n = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    (n % 1000) as f64 / 1000.0
}

struct Tracker {
    /// Published, waiting for a packet id (FIFO as the event loop assigns them).
    awaiting_pkid: VecDeque<String>,
    by_pkid: HashMap<u16, String>,
    sent_at: HashMap<String, Instant>,
    /// Acknowledged by the broker, not yet removed by storage.
    acked: HashMap<String, Instant>,
}

impl Tracker {
    fn new() -> Tracker {
        Tracker {
            awaiting_pkid: VecDeque::new(),
            by_pkid: HashMap::new(),
            sent_at: HashMap::new(),
            acked: HashMap::new(),
        }
    }
    fn forget_in_flight(&mut self) {
        self.awaiting_pkid.clear();
        self.by_pkid.clear();
        self.sent_at.clear();
    }
}

fn send_ack(acks: &AckPublisher, message_id: &str) {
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
            if let Err(e) = s.write_payload(ack).send() {
                tracing::warn!(error = ?e, "cannot pass an acknowledgement to storage");
            }
        }
        Err(e) => tracing::warn!(error = ?e, "cannot pass an acknowledgement to storage"),
    }
}

/// Runs the uplink until `stop`.
pub fn run(
    site: &SiteConfig,
    options: &UplinkOptions,
    stats: Arc<UplinkStats>,
    stop: Arc<AtomicBool>,
) -> Result<(), UplinkError> {
    let node = services::create_node(&options.namespace, "uplink")?;
    let acks_svc = services::open_edge::<OutboxAck>(&node, &OUTBOX_ACKS)?;
    let acks = services::publisher(
        &acks_svc,
        &OUTBOX_ACKS,
        stop.clone(),
        Arc::new(DropCounter::default()),
    )?;

    let u = &site.uplink;
    let client_id = u
        .client_id
        .clone()
        .unwrap_or_else(|| format!("wayside-{}", site.site.id));
    let mut mqtt = MqttOptions::new(client_id, u.host.clone(), u.port);
    mqtt.set_keep_alive(Duration::from_secs(u.keep_alive_s))
        .set_clean_session(false)
        .set_inflight(u.max_inflight)
        .set_max_packet_size(4 << 20, 4 << 20);
    if let Some(path) = &u.credentials_file {
        let (user, pass) = read_credentials(path)?;
        mqtt.set_credentials(user, pass);
    }
    let (client, mut eventloop) = AsyncClient::new(mqtt, 16);
    let db_path = site.storage.database_path();

    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(UplinkError::Runtime)?;
    tracing::info!(broker = %format!("{}:{}", u.host, u.port), "uplink started");
    rt.block_on(async {
        let mut tracker = Tracker::new();
        let mut outbox: Option<Connection> = None;
        let mut connected = false;
        let mut backoff = Duration::from_millis(250);
        let mut tick = tokio::time::interval(options.poll_interval);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        loop {
            wayside_types::liveness::beat(wayside_types::liveness::Stage::Uplink);
            if stop.load(Ordering::Relaxed) || node.wait(Duration::ZERO).is_err() {
                break;
            }
            tokio::select! {
                ev = eventloop.poll() => match ev {
                    Ok(Event::Incoming(Packet::ConnAck(ack))) => {
                        connected = true;
                        backoff = Duration::from_millis(250);
                        stats.connected.store(true, Ordering::Relaxed);
                        stats.connects.fetch_add(1, Ordering::Relaxed);
                        if !ack.session_present {
                            // rumqttc dropped its in-flight queue: the outbox
                            // has everything; send it again.
                            tracker.forget_in_flight();
                        }
                        tracing::info!(session_present = ack.session_present, "connected to the broker");
                    }
                    Ok(Event::Outgoing(Outgoing::Publish(pkid))) => {
                        if pkid != 0 && !tracker.by_pkid.contains_key(&pkid)
                            && let Some(id) = tracker.awaiting_pkid.pop_front()
                        {
                            tracker.by_pkid.insert(pkid, id);
                        }
                    }
                    Ok(Event::Incoming(Packet::PubAck(ack))) => {
                        if let Some(id) = tracker.by_pkid.remove(&ack.pkid) {
                            tracker.sent_at.remove(&id);
                            send_ack(&acks, &id);
                            tracker.acked.insert(id, Instant::now());
                            stats.acknowledged.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                    Ok(_) => {}
                    Err(e) => {
                        if connected {
                            tracing::warn!(error = %e, "broker connection lost");
                        } else {
                            tracing::debug!(error = %e, "broker not reachable");
                        }
                        connected = false;
                        stats.connected.store(false, Ordering::Relaxed);
                        stats.connection_errors.fetch_add(1, Ordering::Relaxed);
                        let wait = backoff.mul_f64(0.75 + 0.5 * jitter_fraction());
                        backoff = (backoff * 2).min(Duration::from_secs(30));
                        let deadline = Instant::now() + wait;
                        while Instant::now() < deadline && !stop.load(Ordering::Relaxed) {
                            // Waiting out a back-off is the loop alive.
                            wayside_types::liveness::beat(wayside_types::liveness::Stage::Uplink);
                            tokio::time::sleep(Duration::from_millis(50)).await;
                        }
                    }
                },
                _ = tick.tick() => {
                    if outbox.is_none() {
                        outbox = open_outbox(&db_path);
                    }
                    let Some(conn) = &outbox else { continue };
                    let rows = match read_outbox(conn, 256) {
                        Ok(r) => r,
                        Err(e) => {
                            tracing::warn!(error = %e, "cannot read the outbox");
                            outbox = None;
                            continue;
                        }
                    };
                    let present: HashSet<&str> = rows.iter().map(|r| r.message_id.as_str()).collect();
                    tracker.acked.retain(|id, _| present.contains(id.as_str()));
                    // Storage may have missed an acknowledgement: repeat it.
                    for (id, at) in tracker.acked.iter_mut() {
                        if at.elapsed() > Duration::from_secs(2) {
                            send_ack(&acks, id);
                            *at = Instant::now();
                        }
                    }
                    // Messages that waited too long for an ack go out again.
                    let stale: Vec<String> = tracker
                        .sent_at
                        .iter()
                        .filter(|(_, at)| at.elapsed() > options.resend_after)
                        .map(|(id, _)| id.clone())
                        .collect();
                    for id in stale {
                        tracker.sent_at.remove(&id);
                        tracker.by_pkid.retain(|_, v| *v != id);
                    }
                    if !connected {
                        continue;
                    }
                    for row in rows {
                        if tracker.sent_at.contains_key(&row.message_id) || tracker.acked.contains_key(&row.message_id) {
                            continue;
                        }
                        if tracker.sent_at.len() >= site.uplink.max_inflight as usize {
                            break;
                        }
                        match client.try_publish(&row.topic, QoS::AtLeastOnce, row.retain, row.payload.into_bytes()) {
                            Ok(()) => {
                                stats.published.fetch_add(1, Ordering::Relaxed);
                                tracker.sent_at.insert(row.message_id.clone(), Instant::now());
                                tracker.awaiting_pkid.push_back(row.message_id);
                            }
                            Err(_) => break, // request queue full: next tick
                        }
                    }
                }
            }
        }
    });
    stats.connected.store(false, Ordering::Relaxed);
    tracing::info!("uplink stopped");
    Ok(())
}
