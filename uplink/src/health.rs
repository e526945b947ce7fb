//! Builds the messages the uplink writes itself (their types are in
//! `wayside-messages`): the site's health from the stages' snapshots, and
//! its status.

use wayside_messages::{
    ChannelHealthReport, HEALTH_SCHEMA, HealthMessage, STATUS_SCHEMA, StageReport, StatusMessage,
    StatusReason, StorageHealthReport, new_message_id,
};
use wayside_types::config::SiteConfig;
use wayside_types::payload::{ChannelHealth, StageHealth, StorageHealth, storage_state};
use wayside_types::units::{format_rfc3339_utc, now_ns};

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

fn finite(v: f32) -> Option<f64> {
    v.is_finite().then_some(v as f64)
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
        .unwrap_or_else(now_ns);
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
        connection_opened: None,
    }
}

/// A status message made now, to be sent on the connection opened at
/// `opened_ns`. The last will is dated by that connection's opening.
pub fn status_message(
    site: &SiteConfig,
    online: bool,
    reason: StatusReason,
    opened_ns: i64,
) -> StatusMessage {
    let time = if reason == StatusReason::ConnectionLost {
        opened_ns
    } else {
        now_ns()
    };
    StatusMessage {
        schema: STATUS_SCHEMA.into(),
        message_id: new_message_id(),
        site_id: site.site.id.clone(),
        status: if online { "online" } else { "offline" }.into(),
        reason,
        time: format_rfc3339_utc(time),
        connection_opened: Some(format_rfc3339_utc(opened_ns)),
    }
}
