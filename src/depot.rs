//! The depot consumer: the reference for what a depot receives.
//!
//! It subscribes to every site (`wayside/+/#`) with a persistent session and
//! QoS 1, checks every message against the JSON Schema of its kind (the
//! schemas in `schemas/`, built in), de-duplicates by message ID and stores
//! what it accepts in a SQLite database of its own. A message is
//! acknowledged (PUBACK, sent by hand) only once it is committed, so a depot
//! that dies loses nothing: the broker delivers it again. A malformed,
//! oversized or unexpected message is counted, logged and recorded in the
//! `rejects` table — and acknowledged, so that the broker does not deliver it
//! forever; it never stops the consumer.
//!
//! [`report`] summarises the database per site: passes, alarms, status and
//! the latest trains (`wayside depot report`).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use rumqttc::{
    AsyncClient, Event, MqttOptions, Packet, Publish, QoS, SubscribeReasonCode, TlsConfiguration,
    Transport,
};
use rusqlite::{Connection, OptionalExtension as _, params};
use serde::Serialize;
use serde_json::Value;
use wayside_types::config::BrokerAddress;
use wayside_uplink::{Credentials, SecurityError, TlsFiles, tls_client_config};

/// Largest message accepted by default; anything larger is rejected.
pub const DEFAULT_MAX_MESSAGE_BYTES: usize = 1 << 20;

/// The schemas the depot checks messages against (the files in `schemas/`).
const SCHEMAS: [(&str, &str); 4] = [
    (
        "wayside/train-report/v1",
        include_str!("../schemas/train-report.v1.schema.json"),
    ),
    (
        "wayside/alarm/v1",
        include_str!("../schemas/alarm.v1.schema.json"),
    ),
    (
        "wayside/health/v1",
        include_str!("../schemas/health.v1.schema.json"),
    ),
    (
        "wayside/status/v1",
        include_str!("../schemas/status.v1.schema.json"),
    ),
];

/// How the depot consumer connects and where it stores.
#[derive(Debug, Clone)]
pub struct DepotOptions {
    pub broker: BrokerAddress,
    pub db: PathBuf,
    /// Stable client ID: the broker keeps the session (and queues messages
    /// for it while the depot is away) under this name.
    pub client_id: String,
    pub topic_filter: String,
    pub max_message_bytes: usize,
    pub credentials: Option<Credentials>,
    /// Needed for an `mqtts://` broker.
    pub tls: Option<TlsFiles>,
    pub reconnect_min: Duration,
    pub reconnect_max: Duration,
}

impl DepotOptions {
    pub fn new(broker: BrokerAddress, db: PathBuf) -> DepotOptions {
        DepotOptions {
            broker,
            db,
            client_id: "wayside-depot".into(),
            topic_filter: "wayside/+/#".into(),
            max_message_bytes: DEFAULT_MAX_MESSAGE_BYTES,
            credentials: None,
            tls: None,
            reconnect_min: Duration::from_millis(100),
            reconnect_max: Duration::from_secs(10),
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
    #[error("depot database {path}: {source}")]
    Db {
        path: PathBuf,
        source: rusqlite::Error,
    },
    #[error("depot database {path}: journal_mode is {got:?}, expected \"wal\"")]
    NotWal { path: PathBuf, got: String },
    #[error("depot database {path} has schema version {found}, newer than this build's {known}")]
    TooNew {
        path: PathBuf,
        found: i64,
        known: i64,
    },
    #[error("an mqtts:// broker needs --ca-file")]
    NoCa,
    #[error(transparent)]
    Security(#[from] SecurityError),
    #[error("cannot start the depot runtime: {0}")]
    Runtime(std::io::Error),
    #[error("built-in schema {0}: {1}")]
    Schema(&'static str, String),
}

const MIGRATIONS: &[&str] = &[
    // 1: every accepted message, the passes and alarms in columns, the
    // sites' status, rejects and counters.
    "CREATE TABLE messages (
        message_id TEXT PRIMARY KEY,
        site_id TEXT NOT NULL,
        kind TEXT NOT NULL CHECK (kind IN ('train_report', 'alarm', 'health', 'status')),
        topic TEXT NOT NULL,
        received_ns INTEGER NOT NULL,
        payload TEXT NOT NULL
    );
    CREATE TABLE passes (
        message_id TEXT PRIMARY KEY REFERENCES messages(message_id),
        site_id TEXT NOT NULL,
        pass_id TEXT NOT NULL,
        received_ns INTEGER NOT NULL,
        identified INTEGER NOT NULL,
        train_number TEXT,
        start_time TEXT,
        end_time TEXT,
        direction TEXT,
        speed_kmh REAL,
        axle_count INTEGER NOT NULL,
        vehicle_count INTEGER NOT NULL,
        mass_t REAL,
        valid INTEGER NOT NULL
    );
    CREATE INDEX passes_by_site ON passes(site_id, start_time);
    CREATE TABLE alarms (
        message_id TEXT PRIMARY KEY REFERENCES messages(message_id),
        site_id TEXT NOT NULL,
        pass_id TEXT NOT NULL,
        received_ns INTEGER NOT NULL,
        time TEXT NOT NULL,
        kind TEXT NOT NULL,
        level INTEGER NOT NULL,
        level_name TEXT NOT NULL,
        axle_index INTEGER,
        vehicle_index INTEGER,
        rail TEXT,
        side TEXT,
        value REAL,
        limit_value REAL,
        unit TEXT,
        train_number TEXT
    );
    CREATE INDEX alarms_by_pass ON alarms(pass_id);
    CREATE TABLE site_status (
        site_id TEXT PRIMARY KEY,
        status TEXT NOT NULL,
        reason TEXT,
        time TEXT NOT NULL,
        outbox_pending INTEGER,
        message_id TEXT NOT NULL,
        received_ns INTEGER NOT NULL
    );
    CREATE TABLE rejects (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        received_ns INTEGER NOT NULL,
        topic TEXT NOT NULL,
        reason TEXT NOT NULL,
        detail TEXT NOT NULL,
        bytes INTEGER NOT NULL
    );
    CREATE TABLE counters (
        name TEXT PRIMARY KEY,
        value INTEGER NOT NULL
    );",
];

fn now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0)
}

fn open_db(path: &Path, read_only: bool) -> Result<Connection, DepotError> {
    let db = |source| DepotError::Db {
        path: path.to_path_buf(),
        source,
    };
    let conn = if read_only {
        if !path.exists() {
            return Err(db(rusqlite::Error::SqliteFailure(
                rusqlite::ffi::Error::new(rusqlite::ffi::SQLITE_CANTOPEN),
                Some("no such database file".into()),
            )));
        }
        Connection::open_with_flags(path, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
    } else {
        Connection::open(path)
    }
    .map_err(db)?;
    conn.busy_timeout(Duration::from_secs(5)).map_err(db)?;
    if read_only {
        return Ok(conn);
    }
    let mode: String = conn
        .pragma_update_and_check(None, "journal_mode", "WAL", |r| r.get(0))
        .map_err(db)?;
    if !mode.eq_ignore_ascii_case("wal") {
        return Err(DepotError::NotWal {
            path: path.to_path_buf(),
            got: mode,
        });
    }
    // FULL: a message is acknowledged to the broker only after its commit
    // is on disk, so a power cut cannot lose an acknowledged message.
    conn.pragma_update(None, "synchronous", "FULL")
        .map_err(db)?;
    let mut conn = conn;
    let version: i64 = conn
        .query_row("PRAGMA user_version", [], |r| r.get(0))
        .map_err(db)?;
    let known = MIGRATIONS.len() as i64;
    if version > known {
        return Err(DepotError::TooNew {
            path: path.to_path_buf(),
            found: version,
            known,
        });
    }
    for (i, m) in MIGRATIONS.iter().enumerate().skip(version as usize) {
        let tx = conn.transaction().map_err(db)?;
        tx.execute_batch(m).map_err(db)?;
        tx.pragma_update(None, "user_version", (i + 1) as i64)
            .map_err(db)?;
        tx.commit().map_err(db)?;
    }
    Ok(conn)
}

/// What kind of message a topic carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    TrainReport,
    Alarm,
    Health,
    Status,
}

impl Kind {
    fn as_str(self) -> &'static str {
        match self {
            Kind::TrainReport => "train_report",
            Kind::Alarm => "alarm",
            Kind::Health => "health",
            Kind::Status => "status",
        }
    }
}

/// Why a message was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rejection {
    /// `oversized`, `topic`, `not_json`, `schema`, `invalid` or `site_mismatch`.
    pub reason: &'static str,
    pub detail: String,
}

fn reject(reason: &'static str, detail: impl Into<String>) -> Rejection {
    Rejection {
        reason,
        detail: detail.into(),
    }
}

/// A message that passed every check.
#[derive(Debug)]
struct Accepted {
    site_id: String,
    kind: Kind,
    message: Value,
}

/// Compiled schemas by schema name.
struct Schemas(Vec<(&'static str, jsonschema::Validator)>);

impl Schemas {
    fn load() -> Result<Schemas, DepotError> {
        let mut v = Vec::new();
        for (name, text) in SCHEMAS {
            let schema: Value =
                serde_json::from_str(text).map_err(|e| DepotError::Schema(name, e.to_string()))?;
            let validator = jsonschema::validator_for(&schema)
                .map_err(|e| DepotError::Schema(name, e.to_string()))?;
            v.push((name, validator));
        }
        Ok(Schemas(v))
    }

    fn get(&self, name: &str) -> Option<&jsonschema::Validator> {
        self.0.iter().find(|(n, _)| *n == name).map(|(_, v)| v)
    }
}

/// The checks, in order: size, topic, JSON, schema name for the topic,
/// the schema itself, the site named by the topic.
fn check(
    schemas: &Schemas,
    topic: &str,
    payload: &[u8],
    max_bytes: usize,
) -> Result<Accepted, Rejection> {
    if payload.len() > max_bytes {
        return Err(reject(
            "oversized",
            format!("{} bytes, more than {max_bytes}", payload.len()),
        ));
    }
    let parts: Vec<&str> = topic.split('/').collect();
    let [_, site, leaf] = parts.as_slice() else {
        return Err(reject(
            "topic",
            "expected <prefix>/<site>/<pass|alarm|health>",
        ));
    };
    if !matches!(*leaf, "pass" | "alarm" | "health") || site.is_empty() {
        return Err(reject(
            "topic",
            "expected <prefix>/<site>/<pass|alarm|health>",
        ));
    }
    let message: Value = serde_json::from_slice(payload)
        .map_err(|e| reject("not_json", format!("not JSON: {e}")))?;
    let schema = message.get("schema").and_then(Value::as_str).unwrap_or("");
    let kind = match (*leaf, schema) {
        ("pass", "wayside/train-report/v1") => Kind::TrainReport,
        ("alarm", "wayside/alarm/v1") => Kind::Alarm,
        ("health", "wayside/health/v1") => Kind::Health,
        ("health", "wayside/status/v1") => Kind::Status,
        _ => {
            return Err(reject(
                "schema",
                format!("schema {schema:?} is not one carried on /{leaf}"),
            ));
        }
    };
    let Some(validator) = schemas.get(schema) else {
        return Err(reject("schema", format!("no schema {schema:?}")));
    };
    if let Err(e) = validator.validate(&message) {
        return Err(reject(
            "invalid",
            format!("{schema}: {e} at {}", e.instance_path()),
        ));
    }
    let site_id = message["site_id"].as_str().unwrap_or("");
    if site_id != *site {
        return Err(reject(
            "site_mismatch",
            format!("site_id {site_id:?} on the topic of site {site:?}"),
        ));
    }
    Ok(Accepted {
        site_id: site_id.to_string(),
        kind,
        message,
    })
}

/// What storing a message did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stored {
    New,
    Duplicate,
}

fn bump(tx: &rusqlite::Transaction<'_>, name: &str) -> rusqlite::Result<()> {
    tx.execute(
        "INSERT INTO counters (name, value) VALUES (?1, 1)
         ON CONFLICT(name) DO UPDATE SET value = value + 1",
        [name],
    )?;
    Ok(())
}

fn store(
    conn: &mut Connection,
    topic: &str,
    a: &Accepted,
    payload: &str,
) -> rusqlite::Result<Stored> {
    let m = &a.message;
    let id = m["message_id"].as_str().unwrap_or_default();
    let now = now_ns();
    let tx = conn.transaction()?;
    let n = tx.execute(
        "INSERT OR IGNORE INTO messages (message_id, site_id, kind, topic, received_ns, payload)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
        params![id, a.site_id, a.kind.as_str(), topic, now, payload],
    )?;
    if n == 0 {
        bump(&tx, &format!("duplicates.{}", a.kind.as_str()))?;
        tx.commit()?;
        return Ok(Stored::Duplicate);
    }
    let s = |k: &str| m[k].as_str().map(str::to_string);
    let f = |k: &str| m[k].as_f64();
    let i = |k: &str| m[k].as_i64();
    match a.kind {
        Kind::TrainReport => {
            tx.execute(
                "INSERT INTO passes (message_id, site_id, pass_id, received_ns, identified, train_number,
                     start_time, end_time, direction, speed_kmh, axle_count, vehicle_count, mass_t, valid)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14)",
                params![
                    id,
                    a.site_id,
                    s("pass_id"),
                    now,
                    m["train"]["identified"].as_bool().unwrap_or(false),
                    m["train"]["train_number"].as_str(),
                    s("start_time"),
                    s("end_time"),
                    s("direction"),
                    f("speed_kmh"),
                    i("axle_count"),
                    i("vehicle_count"),
                    f("mass_t"),
                    m["validity"]["valid"].as_bool().unwrap_or(false),
                ],
            )?;
        }
        Kind::Alarm => {
            tx.execute(
                "INSERT INTO alarms (message_id, site_id, pass_id, received_ns, time, kind, level, level_name,
                     axle_index, vehicle_index, rail, side, value, limit_value, unit, train_number)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16)",
                params![
                    id,
                    a.site_id,
                    s("pass_id"),
                    now,
                    s("time"),
                    s("kind"),
                    i("level"),
                    s("level_name"),
                    i("axle_index"),
                    i("vehicle_index"),
                    s("rail"),
                    s("side"),
                    f("value"),
                    f("limit"),
                    s("unit"),
                    m["train"]["train_number"].as_str(),
                ],
            )?;
        }
        Kind::Health | Kind::Status => {
            tx.execute(
                "INSERT INTO site_status (site_id, status, reason, time, outbox_pending, message_id, received_ns)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)
                 ON CONFLICT(site_id) DO UPDATE SET status = ?2, reason = ?3, time = ?4,
                     outbox_pending = ?5, message_id = ?6, received_ns = ?7",
                params![
                    a.site_id,
                    s("status"),
                    s("reason"),
                    s("time"),
                    i("outbox_pending"),
                    id,
                    now
                ],
            )?;
        }
    }
    tx.commit()?;
    Ok(Stored::New)
}

fn record_reject(
    conn: &Connection,
    topic: &str,
    r: &Rejection,
    bytes: usize,
) -> rusqlite::Result<()> {
    // Keep the detail short: it may quote a hostile payload.
    let detail: String = r.detail.chars().take(300).collect();
    conn.execute(
        "INSERT INTO rejects (received_ns, topic, reason, detail, bytes) VALUES (?1, ?2, ?3, ?4, ?5)",
        params![now_ns(), topic, r.reason, detail, bytes as i64],
    )?;
    Ok(())
}

/// The consumer's state between messages.
struct Consumer {
    conn: Connection,
    schemas: Schemas,
    max_bytes: usize,
    stats: Arc<DepotStats>,
}

impl Consumer {
    /// Checks and stores one message; true if it may be acknowledged.
    fn handle(&mut self, p: &Publish) -> bool {
        self.stats.received.fetch_add(1, Ordering::Relaxed);
        let topic = p.topic.as_str();
        match check(&self.schemas, topic, &p.payload, self.max_bytes) {
            Ok(a) => {
                // `check` parsed it as JSON, so it is UTF-8.
                let payload = String::from_utf8_lossy(&p.payload);
                match store(&mut self.conn, topic, &a, &payload) {
                    Ok(Stored::New) => {
                        self.stats.stored.fetch_add(1, Ordering::Relaxed);
                        tracing::debug!(topic, kind = a.kind.as_str(), "stored");
                        true
                    }
                    Ok(Stored::Duplicate) => {
                        self.stats.duplicates.fetch_add(1, Ordering::Relaxed);
                        tracing::debug!(topic, "duplicate message ignored");
                        true
                    }
                    Err(e) => {
                        // Not acknowledged: the broker delivers it again.
                        self.stats.store_errors.fetch_add(1, Ordering::Relaxed);
                        tracing::error!(error = %e, topic, "cannot store a message; it will be delivered again");
                        false
                    }
                }
            }
            Err(r) => {
                self.stats.rejected.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(topic, reason = r.reason, detail = %r.detail.chars().take(200).collect::<String>(), bytes = p.payload.len(), "message rejected");
                if let Err(e) = record_reject(&self.conn, topic, &r, p.payload.len()) {
                    tracing::error!(error = %e, "cannot record a rejected message");
                }
                true
            }
        }
    }
}

fn mqtt_options(o: &DepotOptions) -> Result<MqttOptions, DepotError> {
    let mut m = MqttOptions::new(o.client_id.clone(), o.broker.host.clone(), o.broker.port);
    // Big enough to read (and reject) oversized messages rather than drop
    // the connection on them, which would make the broker deliver them
    // again and again.
    let limit = (o.max_message_bytes * 16).max(64 << 20);
    m.set_keep_alive(Duration::from_secs(15))
        .set_clean_session(false)
        .set_manual_acks(true)
        .set_max_packet_size(limit, limit);
    if let Some(c) = &o.credentials {
        m.set_credentials(c.username.clone(), c.password.clone());
    }
    if o.broker.tls {
        let files = o.tls.as_ref().ok_or(DepotError::NoCa)?;
        m.set_transport(Transport::tls_with_config(TlsConfiguration::Rustls(
            tls_client_config(files)?,
        )));
    }
    Ok(m)
}

async fn stopped(stop: &AtomicBool) {
    while !stop.load(Ordering::Relaxed) {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Runs the consumer until `stop` is raised.
pub fn run(
    options: &DepotOptions,
    stats: Arc<DepotStats>,
    stop: Arc<AtomicBool>,
) -> Result<(), DepotError> {
    let mqtt = mqtt_options(options)?;
    let mut consumer = Consumer {
        conn: open_db(&options.db, false)?,
        schemas: Schemas::load()?,
        max_bytes: options.max_message_bytes,
        stats: stats.clone(),
    };
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(DepotError::Runtime)?;
    tracing::info!(broker = %format!("{}:{}", options.broker.host, options.broker.port), db = %options.db.display(), filter = %options.topic_filter, "depot consumer started");
    rt.block_on(async {
        let mut backoff = options.reconnect_min;
        'connections: while !stop.load(Ordering::Relaxed) {
            // A fresh event loop per connection: acknowledgements of a
            // dropped connection must not go out on the next one.
            let (client, mut eventloop) = AsyncClient::new(mqtt.clone(), 4096);
            loop {
                let ev = tokio::select! {
                    ev = eventloop.poll() => ev,
                    _ = stopped(&stop) => break 'connections,
                };
                match ev {
                    Ok(Event::Incoming(Packet::ConnAck(ack))) => {
                        backoff = options.reconnect_min;
                        stats.connects.fetch_add(1, Ordering::Relaxed);
                        tracing::info!(session_present = ack.session_present, "depot connected");
                        if let Err(e) = client.try_subscribe(&options.topic_filter, QoS::AtLeastOnce) {
                            tracing::error!(error = %e, "cannot subscribe");
                        }
                    }
                    Ok(Event::Incoming(Packet::SubAck(ack))) => {
                        if ack.return_codes.iter().all(|c| matches!(c, SubscribeReasonCode::Success(_))) {
                            stats.subscribed.fetch_add(1, Ordering::Relaxed);
                        } else {
                            tracing::error!(filter = %options.topic_filter, "the broker refused the subscription");
                        }
                    }
                    Ok(Event::Incoming(Packet::Publish(p))) => {
                        if consumer.handle(&p) && let Err(e) = client.try_ack(&p) {
                            tracing::warn!(error = %e, "cannot acknowledge; the broker will deliver the message again");
                        }
                    }
                    Ok(_) => {}
                    Err(e) => {
                        tracing::warn!(error = %e, "depot connection lost");
                        break;
                    }
                }
            }
            drop(eventloop);
            let wait = backoff.mul_f64(0.75 + 0.5 * rand::random::<f64>());
            backoff = (backoff * 2).min(options.reconnect_max);
            tokio::select! {
                _ = tokio::time::sleep(wait) => {}
                _ = stopped(&stop) => break,
            }
        }
    });
    tracing::info!(
        received = stats.received.load(Ordering::Relaxed),
        stored = stats.stored.load(Ordering::Relaxed),
        duplicates = stats.duplicates.load(Ordering::Relaxed),
        rejected = stats.rejected.load(Ordering::Relaxed),
        "depot consumer stopped"
    );
    Ok(())
}

/// One train as the depot received it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TrainRow {
    pub pass_id: String,
    pub message_id: String,
    pub start_time: Option<String>,
    pub train_number: Option<String>,
    pub axle_count: i64,
    pub speed_kmh: Option<f64>,
    pub mass_t: Option<f64>,
    pub alarms: i64,
}

/// What the depot holds for one site.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SiteSummary {
    pub site_id: String,
    pub passes: i64,
    /// Distinct passes (a pass reported under two message IDs would show here).
    pub distinct_passes: i64,
    pub alarms: i64,
    /// Alarms by level name.
    pub alarms_by_level: Vec<(String, i64)>,
    /// `online` or `offline` (the newest health or status message).
    pub status: Option<String>,
    /// Why offline: `shutdown` or `connection_lost` (the last will).
    pub status_reason: Option<String>,
    pub status_time: Option<String>,
    pub outbox_pending: Option<i64>,
    pub latest_trains: Vec<TrainRow>,
}

/// The depot database summarised.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct DepotReport {
    pub sites: Vec<SiteSummary>,
    /// Messages received again (same message ID), by kind.
    pub duplicates: Vec<(String, i64)>,
    /// Rejected messages by reason.
    pub rejected: Vec<(String, i64)>,
}

/// Summarises a depot database (read-only), with the `latest` newest trains per site.
pub fn report(db: &Path, latest: usize) -> Result<DepotReport, DepotError> {
    let conn = open_db(db, true)?;
    let e = |source| DepotError::Db {
        path: db.to_path_buf(),
        source,
    };
    let pairs = |sql: &str, arg: Option<&str>| -> Result<Vec<(String, i64)>, DepotError> {
        let mut st = conn.prepare(sql).map_err(e)?;
        let map = |r: &rusqlite::Row<'_>| Ok((r.get::<_, String>(0)?, r.get::<_, i64>(1)?));
        let rows = match arg {
            Some(a) => st.query_map([a], map),
            None => st.query_map([], map),
        }
        .map_err(e)?;
        rows.collect::<Result<Vec<_>, _>>().map_err(e)
    };
    let mut sites = Vec::new();
    let ids: Vec<String> = {
        let mut st = conn
            .prepare(
                "SELECT site_id FROM messages GROUP BY site_id
                 UNION SELECT site_id FROM site_status ORDER BY 1",
            )
            .map_err(e)?;
        st.query_map([], |r| r.get(0))
            .map_err(e)?
            .collect::<Result<_, _>>()
            .map_err(e)?
    };
    for site in ids {
        let count = |sql: &str| -> Result<i64, DepotError> {
            conn.query_row(sql, [&site], |r| r.get(0)).map_err(e)
        };
        let passes = count("SELECT COUNT(*) FROM passes WHERE site_id = ?1")?;
        let distinct_passes =
            count("SELECT COUNT(DISTINCT pass_id) FROM passes WHERE site_id = ?1")?;
        let alarms = count("SELECT COUNT(*) FROM alarms WHERE site_id = ?1")?;
        let alarms_by_level = pairs(
            "SELECT level_name, COUNT(*) FROM alarms WHERE site_id = ?1 GROUP BY level ORDER BY level",
            Some(&site),
        )?;
        let status: Option<(String, Option<String>, String, Option<i64>)> = conn
            .query_row(
                "SELECT status, reason, time, outbox_pending FROM site_status WHERE site_id = ?1",
                [&site],
                |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)),
            )
            .optional()
            .map_err(e)?;
        let mut st = conn
            .prepare(
                "SELECT p.pass_id, p.message_id, p.start_time, p.train_number, p.axle_count, p.speed_kmh, p.mass_t,
                        (SELECT COUNT(*) FROM alarms a WHERE a.pass_id = p.pass_id)
                 FROM passes p WHERE p.site_id = ?1
                 ORDER BY p.start_time DESC, p.received_ns DESC LIMIT ?2",
            )
            .map_err(e)?;
        let latest_trains = st
            .query_map(params![site, latest as i64], |r| {
                Ok(TrainRow {
                    pass_id: r.get(0)?,
                    message_id: r.get(1)?,
                    start_time: r.get(2)?,
                    train_number: r.get(3)?,
                    axle_count: r.get(4)?,
                    speed_kmh: r.get(5)?,
                    mass_t: r.get(6)?,
                    alarms: r.get(7)?,
                })
            })
            .map_err(e)?
            .collect::<Result<Vec<_>, _>>()
            .map_err(e)?;
        let (status, status_reason, status_time, outbox_pending) = match status {
            Some((s, why, t, p)) => (Some(s), why, Some(t), p),
            None => (None, None, None, None),
        };
        sites.push(SiteSummary {
            site_id: site,
            passes,
            distinct_passes,
            alarms,
            alarms_by_level,
            status,
            status_reason,
            status_time,
            outbox_pending,
            latest_trains,
        });
    }
    let duplicates = pairs(
        "SELECT substr(name, 12), value FROM counters WHERE name LIKE 'duplicates.%' ORDER BY name",
        None,
    )?;
    let rejected = pairs(
        "SELECT reason, COUNT(*) FROM rejects GROUP BY reason ORDER BY reason",
        None,
    )?;
    Ok(DepotReport {
        sites,
        duplicates,
        rejected,
    })
}

/// The report as text, for `wayside depot report`.
pub fn report_text(r: &DepotReport) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    if r.sites.is_empty() {
        out.push_str("no messages received yet\n");
    }
    for s in &r.sites {
        let levels: Vec<String> = s
            .alarms_by_level
            .iter()
            .map(|(l, n)| format!("{n} {l}"))
            .collect();
        let _ = writeln!(
            out,
            "site {}: {} passes, {} alarms{}",
            s.site_id,
            s.passes,
            s.alarms,
            if levels.is_empty() {
                String::new()
            } else {
                format!(" ({})", levels.join(", "))
            }
        );
        if s.distinct_passes != s.passes {
            let _ = writeln!(
                out,
                "  WARNING: {} reports for {} distinct passes",
                s.passes, s.distinct_passes
            );
        }
        if let (Some(st), Some(t)) = (&s.status, &s.status_time) {
            let _ = write!(out, "  status: {st}");
            if let Some(why) = &s.status_reason
                && st == "offline"
            {
                let _ = write!(out, " ({})", why.replace('_', " "));
            }
            let _ = write!(out, " as of {t}");
            if let Some(p) = s.outbox_pending {
                let _ = write!(out, ", {p} messages waiting at the site");
            }
            out.push('\n');
        }
        if !s.latest_trains.is_empty() {
            let _ = writeln!(
                out,
                "  {:<27}  {:<8}  {:>5}  {:>7}  {:>8}  {:>6}",
                "start", "train", "axles", "km/h", "mass t", "alarms"
            );
            for t in &s.latest_trains {
                let _ = writeln!(
                    out,
                    "  {:<27}  {:<8}  {:>5}  {:>7.1}  {:>8.2}  {:>6}",
                    t.start_time.as_deref().unwrap_or("?"),
                    t.train_number.as_deref().unwrap_or("-"),
                    t.axle_count,
                    t.speed_kmh.unwrap_or(f64::NAN),
                    t.mass_t.unwrap_or(f64::NAN),
                    t.alarms
                );
            }
        }
    }
    let dup: i64 = r.duplicates.iter().map(|d| d.1).sum();
    if dup > 0 {
        let parts: Vec<String> = r
            .duplicates
            .iter()
            .map(|(k, n)| format!("{n} {k}"))
            .collect();
        let _ = writeln!(
            out,
            "duplicates received and ignored: {dup} ({})",
            parts.join(", ")
        );
    }
    let rej: i64 = r.rejected.iter().map(|d| d.1).sum();
    if rej > 0 {
        let parts: Vec<String> = r.rejected.iter().map(|(k, n)| format!("{n} {k}")).collect();
        let _ = writeln!(out, "rejected: {rej} ({})", parts.join(", "));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn alarm(site: &str) -> Value {
        serde_json::json!({
            "schema": "wayside/alarm/v1",
            "message_id": "0190a000-0000-7000-8000-000000000001",
            "site_id": site,
            "pass_id": "0190a000-0000-7000-8000-0000000000ff",
            "time": "2026-01-01T00:00:01.5Z",
            "train": {"identified": true, "operator": 9, "train_number": "8103", "operation_number": 55},
            "kind": "wheel_flat", "level": 2, "level_name": "maintenance",
            "axle_index": 12, "vehicle_index": 4, "rail": "A", "side": "left",
            "value": 210.0, "limit": 180.0, "unit": "kN", "speed_kmh": 60.0
        })
    }

    #[test]
    fn checks_reject_with_a_reason_and_accept_a_valid_alarm() {
        let schemas = Schemas::load().expect("schemas");
        let ok = serde_json::to_vec(&alarm("K12")).expect("json");
        let a = check(&schemas, "wayside/K12/alarm", &ok, 1 << 20).expect("valid");
        assert_eq!(a.kind, Kind::Alarm);
        let reason = |topic: &str, payload: &[u8], max: usize| {
            check(&schemas, topic, payload, max)
                .expect_err("rejected")
                .reason
        };
        assert_eq!(reason("wayside/K12/alarm", &ok, 100), "oversized");
        assert_eq!(reason("wayside/K12/other", &ok, 1 << 20), "topic");
        assert_eq!(reason("wayside/K12", &ok, 1 << 20), "topic");
        assert_eq!(
            reason("wayside/K12/alarm", b"\xff\xfe{", 1 << 20),
            "not_json"
        );
        assert_eq!(reason("wayside/K12/pass", &ok, 1 << 20), "schema");
        assert_eq!(reason("wayside/K99/alarm", &ok, 1 << 20), "site_mismatch");
        let mut bad = alarm("K12");
        bad["level"] = serde_json::json!(7);
        let bad = serde_json::to_vec(&bad).expect("json");
        let r = check(&schemas, "wayside/K12/alarm", &bad, 1 << 20).expect_err("invalid");
        assert_eq!(r.reason, "invalid");
        assert!(r.detail.contains("/level"), "{}", r.detail);
    }

    #[test]
    fn a_message_is_stored_once_and_its_duplicate_counted() {
        let dir = tempfile::tempdir().expect("tmp");
        let db = dir.path().join("depot.db");
        let mut conn = open_db(&db, false).expect("open");
        let schemas = Schemas::load().expect("schemas");
        let text = serde_json::to_string(&alarm("K12")).expect("json");
        let a = check(&schemas, "wayside/K12/alarm", text.as_bytes(), 1 << 20).expect("valid");
        assert_eq!(
            store(&mut conn, "wayside/K12/alarm", &a, &text).expect("store"),
            Stored::New
        );
        assert_eq!(
            store(&mut conn, "wayside/K12/alarm", &a, &text).expect("store"),
            Stored::Duplicate
        );
        drop(conn);
        let r = report(&db, 5).expect("report");
        assert_eq!(r.sites.len(), 1);
        assert_eq!(r.sites[0].alarms, 1);
        assert_eq!(
            r.sites[0].alarms_by_level,
            vec![("maintenance".to_string(), 1)]
        );
        assert_eq!(r.duplicates, vec![("alarm".to_string(), 1)]);
        assert!(report_text(&r).contains("site K12: 0 passes, 1 alarms (1 maintenance)"));
    }
}
