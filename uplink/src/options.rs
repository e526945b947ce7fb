//! How the uplink runs, and what it counts.

use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64};
use std::time::Duration;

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
    ///
    /// [`services::OUTBOX_BELL`]: wayside_types::services::OUTBOX_BELL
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
