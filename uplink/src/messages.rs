//! The messages uplink writes itself (train reports and alarms are written by
//! storage into the outbox): the site's health and its status, both on the
//! retained topic `wayside/<site>/health`. Their JSON Schemas are
//! `schemas/health.v1.schema.json` and `schemas/status.v1.schema.json`.

use serde::{Deserialize, Serialize};
use wayside_types::config::SiteConfig;
use wayside_types::payload::ChannelHealth;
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
pub fn health_message(site: &SiteConfig, h: &ChannelHealth, outbox_pending: i64) -> HealthMessage {
    let n = (h.n_channels as usize).min(h.channel.len());
    let channels = (0..n)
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
        .collect();
    HealthMessage {
        schema: HEALTH_SCHEMA.into(),
        message_id: new_message_id(),
        site_id: site.site.id.clone(),
        status: "online".into(),
        time: format_rfc3339_utc(h.t_ns),
        outbox_pending,
        channels,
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
