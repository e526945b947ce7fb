//! The site's health (`wayside/health/v2`) and status (`wayside/status/v2`),
//! both on the retained topic `<prefix>/<site>/health`; the uplink writes
//! them itself. Their JSON Schemas are `schemas/health.v2.schema.json` and
//! `schemas/status.v2.schema.json`; version 2 adds `connection_opened`, by
//! which the depot orders a site's status whatever order its messages
//! arrive in. The depot still accepts version 1.

use serde::{Deserialize, Serialize};

/// Schema name and version of the health message.
pub const HEALTH_SCHEMA: &str = "wayside/health/v2";
/// The health message before `connection_opened`.
pub const HEALTH_SCHEMA_V1: &str = "wayside/health/v1";
/// Schema name and version of the status message (and the last will).
pub const STATUS_SCHEMA: &str = "wayside/status/v2";
/// The status message before `connection_opened`.
pub const STATUS_SCHEMA_V1: &str = "wayside/status/v1";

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
    /// When the connection it was sent on was opened (version 2; stamped
    /// as it is sent, since a snapshot may go out on a later connection).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub connection_opened: Option<String>,
}

/// A stage's own figures (its `StageHealth` snapshot).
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
    /// When the connection it was sent on (for the last will: the one it
    /// guards) was opened (version 2).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub connection_opened: Option<String>,
}
