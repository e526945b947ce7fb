//! The messages uplink writes itself (train reports and alarms are written by
//! storage into the outbox): the site's health and its status, both on the
//! retained topic `wayside/<site>/health`. Their JSON Schemas are
//! `schemas/health.v1.schema.json` and `schemas/status.v1.schema.json`.

use serde::{Deserialize, Serialize};
use wayside_types::config::SiteConfig;
use wayside_types::payload::{ChannelHealth, StageHealth, StorageHealth, storage_state};
use wayside_types::units::format_rfc3339_utc;

/// Schema name and version of the health message.
pub const HEALTH_SCHEMA: &str = "wayside/health/v1";
/// Schema name and version of the status message (and the last will).
pub const STATUS_SCHEMA: &str = "wayside/status/v1";

/// The site is up: its bridges as the pass detector sees them and the
/// uplink's backlog.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct HealthMessage {
    pub schema: String,
    pub message_id: String,
    pub site_id: String,
    /// Always `"online"`: a health message is only sent by a running site.
    pub status: String,
    /// Time of the snapshot (the measurement clock).
    pub time: String,
    /// Messages in the outbox, waiting for the broker, when the snapshot was taken.
    pub outbox_pending: i64,
    pub channels: Vec<ChannelHealthReport>,
    /// Whether the site's database takes writes (null until storage reported).
    pub storage: Option<StorageHealthReport>,
    /// Each stage's own figures, as it last reported them (every second).
    #[serde(default)]
    pub stages: Vec<StageReport>,
}

/// A stage's own figures ([`StageHealth`]).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct StageReport {
    /// `acquisition`, `pass-detector`, `analyzers`, `storage` or `uplink`.
    pub stage: String,
    pub pid: u32,
    /// When the stage made the report (wall clock).
    pub time: String,
    /// Inputs taken since the stage started.
    pub received: u64,
    /// Outputs sent since the stage started.
    pub sent: u64,
    /// Outputs its publishers dropped.
    pub dropped: u64,
    /// Work held when it reported.
    pub backlog: u64,
    /// Uplink only: connected to the broker.
    pub connected: Option<bool>,
    /// Uplink only: the broker's last acknowledgement (null: none yet).
    pub last_ack: Option<String>,
}

/// The report of a [`StageHealth`].
pub fn stage_report(h: &StageHealth) -> StageReport {
    let uplink = h.stage == wayside_types::liveness::Stage::Uplink as u8;
    StageReport {
        stage: wayside_types::liveness::Stage::name_of(h.stage).into(),
        pid: h.pid,
        time: format_rfc3339_utc(h.t_ns),
        received: h.received,
        sent: h.sent,
        dropped: h.dropped,
        backlog: h.backlog,
        connected: uplink.then_some(h.connected != 0),
        last_ack: (uplink && h.last_ack_ns != 0).then(|| format_rfc3339_utc(h.last_ack_ns)),
    }
}

/// Storage's own health: a full disk or failing writes are a health alarm
/// that does not depend on the database.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct StorageHealthReport {
    /// `ok`, `disk_full` or `write_error`.
    pub state: String,
    /// Since when writes are refused (null when they are not).
    pub refused_since: Option<String>,
    /// SQLite's extended result code of the last failed write.
    pub sqlite_code: Option<i32>,
    /// Results held in memory, not yet written.
    pub queued_results: u64,
    pub outbox_len: u64,
    pub database_bytes: u64,
    /// Free space on the data directory's file system (null: unknown).
    pub disk_free_bytes: Option<u64>,
    pub write_errors: u64,
}

/// The report of a storage health snapshot.
pub fn storage_report(s: &StorageHealth) -> StorageHealthReport {
    StorageHealthReport {
        state: match s.state {
            storage_state::OK => "ok",
            storage_state::DISK_FULL => "disk_full",
            _ => "write_error",
        }
        .into(),
        refused_since: (s.refused_since_ns != 0).then(|| format_rfc3339_utc(s.refused_since_ns)),
        sqlite_code: (s.sqlite_code != 0).then_some(s.sqlite_code),
        queued_results: s.queued_results,
        outbox_len: s.outbox_len,
        database_bytes: s.database_bytes,
        disk_free_bytes: (s.disk_free_bytes != u64::MAX).then_some(s.disk_free_bytes),
        write_errors: s.write_errors,
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ChannelHealthReport {
    pub channel_id: String,
    /// Current zero (offset) of the calibrated signal, kN.
    pub zero_kn: Option<f64>,
    /// Change of the zero since the detector started, kN.
    pub drift_kn: Option<f64>,
    /// RMS of the zero-corrected signal while the site is quiet, kN.
    pub noise_kn: Option<f64>,
    /// Time of the channel's newest sample; null if it never delivered one.
    pub latest_sample_time: Option<String>,
}

/// Why a status message was sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StatusReason {
    /// The uplink connected (and has no health snapshot yet).
    Connected,
    /// The uplink is stopping.
    Shutdown,
    /// The broker lost the connection (the last will).
    ConnectionLost,
}

/// `online` or `offline`, and why.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct StatusMessage {
    pub schema: String,
    pub message_id: String,
    pub site_id: String,
    pub status: String,
    pub reason: StatusReason,
    /// When the message was made (for the last will: when the connection it
    /// guards was opened).
    pub time: String,
}

fn finite(v: f32) -> Option<f64> {
    v.is_finite().then_some(v as f64)
}

fn wall_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0)
}

/// A new message ID: a UUIDv7 (time-ordered, 74 random bits).
pub(crate) fn new_message_id() -> String {
    uuid::Uuid::now_v7().to_string()
}

/// The health message of a detector snapshot.
pub fn health_message(
    site: &SiteConfig,
    h: Option<&ChannelHealth>,
    storage: Option<&StorageHealth>,
    stages: &[StageHealth],
    outbox_pending: i64,
) -> HealthMessage {
    let channels = h
        .map(|h| {
            let n = (h.n_channels as usize).min(h.channel.len());
            (0..n)
                .filter_map(|i| {
                    let ch = site.channels.get(h.channel[i] as usize)?;
                    Some(ChannelHealthReport {
                        channel_id: ch.id.clone(),
                        zero_kn: finite(h.zero_kn[i]),
                        drift_kn: finite(h.drift_kn[i]),
                        noise_kn: finite(h.noise_kn[i]),
                        latest_sample_time: (h.latest_t_ns[i] != i64::MIN)
                            .then(|| format_rfc3339_utc(h.latest_t_ns[i])),
                    })
                })
                .collect()
        })
        .unwrap_or_default();
    let t_ns = h
        .map(|h| h.t_ns)
        .or(storage.map(|s| s.t_ns))
        .unwrap_or_else(wall_ns);
    HealthMessage {
        schema: HEALTH_SCHEMA.into(),
        message_id: new_message_id(),
        site_id: site.site.id.clone(),
        status: "online".into(),
        time: format_rfc3339_utc(t_ns),
        outbox_pending,
        channels,
        storage: storage.map(storage_report),
        stages: stages.iter().map(stage_report).collect(),
    }
}

/// A status message made now.
pub fn status_message(site: &SiteConfig, online: bool, reason: StatusReason) -> StatusMessage {
    StatusMessage {
        schema: STATUS_SCHEMA.into(),
        message_id: new_message_id(),
        site_id: site.site.id.clone(),
        status: if online { "online" } else { "offline" }.into(),
        reason,
        time: format_rfc3339_utc(wall_ns()),
    }
}
