//! The wire formats between a site and the depot: every message a site
//! uplinks, the topics they travel on, their JSON Schemas and versions.
//!
//! Each message is versioned JSON with a `schema` field naming its schema
//! and version (`wayside/train-report/v2`, …) and a globally unique
//! `message_id` the depot de-duplicates by. Storage builds train reports and
//! alarms, the uplink health and status messages, and the depot checks and
//! stores all of them; this crate is what they share, and it depends on no
//! other part of the project. With the `validate` feature it also compiles
//! the schemas and checks received messages (`Validator::check`); with
//! `tls`, it reads the broker's TLS material and the credentials file that
//! a site's uplink and the depot both connect with. Broker addresses
//! ([`parse_broker`]) are shared by both.
//!
//! ```
//! use wayside_messages::{MessageKind, Topic, TopicKind, topic};
//! let t = topic("wayside", "S-01", TopicKind::Pass);
//! let parsed = Topic::parse(&t).unwrap();
//! assert_eq!(parsed.site_id, "S-01");
//! assert_eq!(
//!     MessageKind::on_topic(parsed.kind, "wayside/train-report/v2"),
//!     Some(MessageKind::TrainReport)
//! );
//! // Reports from sites not yet upgraded are still accepted.
//! assert_eq!(
//!     MessageKind::on_topic(parsed.kind, "wayside/train-report/v1"),
//!     Some(MessageKind::TrainReport)
//! );
//! ```

mod alarm;
mod broker;
mod health;
mod schema;
#[cfg(feature = "tls")]
mod tls;
mod topic;
mod train_report;
#[cfg(feature = "waveform")]
mod waveform;

pub use alarm::{ALARM_SCHEMA, AlarmMessage};
pub use broker::{BrokerAddress, BrokerUrlError, parse_broker, parse_broker_url};
pub use health::{
    ChannelHealthReport, HEALTH_SCHEMA, HEALTH_SCHEMA_V1, HealthMessage, STATUS_SCHEMA,
    STATUS_SCHEMA_V1, StageReport, StatusMessage, StatusReason, StorageHealthReport,
};
#[cfg(feature = "validate")]
pub use schema::{Checked, InvalidMessage, SchemaError, Validator};
pub use schema::{Rejection, schema_text, schema_text_of};
#[cfg(feature = "tls")]
pub use tls::{Credentials, SecurityError, TlsFiles, tls_client_config};
pub use topic::{
    DEFAULT_TOPIC_PREFIX, MessageKind, Topic, TopicError, TopicKind, every_site, topic,
};
pub use train_report::{
    AxleReport, BogieReport, Methods, TRAIN_REPORT_SCHEMA, TRAIN_REPORT_SCHEMA_V1, TrainInfo,
    TrainReport, Validity, VehicleReport, WheelReport,
};

#[cfg(feature = "waveform")]
pub use waveform::{
    WAVEFORM_SCHEMA, Waveform, WaveformChannel, WaveformError, WaveformHeader, WaveformWriter,
};

/// A new message ID: a UUIDv7 (time-ordered, 74 random bits), so that IDs
/// are unique across sites without coordination.
pub fn new_message_id() -> String {
    uuid::Uuid::now_v7().to_string()
}
