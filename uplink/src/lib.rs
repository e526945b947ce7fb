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
//! bridge-health snapshot of the pass detector (`wayside/health/v2`), or an
//! `online` status (`wayside/status/v2`) on connecting before the first
//! snapshot, and `offline` when the uplink stops. The broker publishes the
//! last will, an `offline` status, when the connection is lost.

mod connection;
mod error;
mod health;
mod options;
mod stage;
mod state;
mod tracker;

pub use error::UplinkError;
pub use health::{health_message, status_message, storage_report};
pub use options::{MAX_MESSAGE_BYTES, UplinkOptions, UplinkStats};
pub use stage::run;
pub use wayside_messages::{Credentials, SecurityError, TlsFiles, tls_client_config};
