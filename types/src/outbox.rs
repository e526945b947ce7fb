//! The outbox contract between storage (its only writer) and uplink (a
//! reader): the table's name and columns. Storage creates it in its
//! migrations; uplink reads pending messages with [`SELECT_PENDING`] on a
//! read-only connection and reports broker acknowledgements back over
//! iceoryx2 ([`crate::services::OUTBOX_ACKS`]), so that SQLite keeps one writer.

/// Pending messages in send order: alarms (priority 0) before train reports
/// (priority 1), oldest first. Parameter 1: the maximum number of rows.
pub const SELECT_PENDING: &str = "SELECT message_id, topic, payload, retain FROM outbox \
     ORDER BY priority ASC, seq ASC LIMIT ?1";

/// Number of messages waiting for the broker's acknowledgement.
pub const COUNT_PENDING: &str = "SELECT COUNT(*) FROM outbox";

/// Priority of alarm messages (sent first).
pub const PRIORITY_ALARM: i64 = 0;
/// Priority of train reports.
pub const PRIORITY_REPORT: i64 = 1;
/// Priority of health messages.
pub const PRIORITY_HEALTH: i64 = 2;

/// IDs of pending messages in send order (as [`SELECT_PENDING`], without the
/// payloads). Parameter 1: the maximum number of rows.
pub const SELECT_PENDING_IDS: &str = "SELECT message_id FROM outbox \
     ORDER BY priority ASC, seq ASC LIMIT ?1";

/// One pending message by ID: topic, payload, retain. Parameter 1: the ID.
pub const SELECT_MESSAGE: &str = "SELECT topic, payload, retain FROM outbox WHERE message_id = ?1";

/// Whether a message is still pending (1 row) or gone (none). Parameter 1: the ID.
pub const MESSAGE_PENDING: &str = "SELECT 1 FROM outbox WHERE message_id = ?1";
