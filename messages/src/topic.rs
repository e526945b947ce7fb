//! The topic layout: `<prefix>/<site>/<leaf>`, one leaf per kind of message.

use crate::{
    ALARM_SCHEMA, HEALTH_SCHEMA, HEALTH_SCHEMA_V1, STATUS_SCHEMA, STATUS_SCHEMA_V1,
    TRAIN_REPORT_SCHEMA, TRAIN_REPORT_SCHEMA_V1,
};

/// The topic prefix of a site that configures none.
pub const DEFAULT_TOPIC_PREFIX: &str = "wayside";

/// The last level of a topic: what it carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TopicKind {
    /// Train reports.
    Pass,
    /// Alarms, sent as soon as they are raised.
    Alarm,
    /// The retained health and status messages.
    Health,
    /// Each pass's waveform file (binary: Apache Arrow IPC, not JSON).
    Waveform,
}

impl TopicKind {
    /// The topic's last level.
    pub fn leaf(self) -> &'static str {
        match self {
            TopicKind::Pass => "pass",
            TopicKind::Alarm => "alarm",
            TopicKind::Health => "health",
            TopicKind::Waveform => "waveform",
        }
    }

    /// The kind of a topic's last level.
    pub fn from_leaf(leaf: &str) -> Option<TopicKind> {
        [
            TopicKind::Pass,
            TopicKind::Alarm,
            TopicKind::Health,
            TopicKind::Waveform,
        ]
        .into_iter()
        .find(|k| k.leaf() == leaf)
    }
}

/// Every kind of message a site uplinks, with its schema name and version.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MessageKind {
    TrainReport,
    Alarm,
    Health,
    Status,
}

impl MessageKind {
    /// Every kind.
    pub const ALL: [MessageKind; 4] = [
        MessageKind::TrainReport,
        MessageKind::Alarm,
        MessageKind::Health,
        MessageKind::Status,
    ];

    /// The name the depot stores it under (`train_report`, `alarm`, `health`, `status`).
    pub fn as_str(self) -> &'static str {
        match self {
            MessageKind::TrainReport => "train_report",
            MessageKind::Alarm => "alarm",
            MessageKind::Health => "health",
            MessageKind::Status => "status",
        }
    }

    /// Its schema name and version, the `schema` field of every message.
    pub fn schema(self) -> &'static str {
        match self {
            MessageKind::TrainReport => TRAIN_REPORT_SCHEMA,
            MessageKind::Alarm => ALARM_SCHEMA,
            MessageKind::Health => HEALTH_SCHEMA,
            MessageKind::Status => STATUS_SCHEMA,
        }
    }

    /// The topic it travels on.
    pub fn topic_kind(self) -> TopicKind {
        match self {
            MessageKind::TrainReport => TopicKind::Pass,
            MessageKind::Alarm => TopicKind::Alarm,
            MessageKind::Health | MessageKind::Status => TopicKind::Health,
        }
    }

    /// Every schema version the depot accepts for it, the current one
    /// ([`MessageKind::schema`]) first.
    pub fn accepted_schemas(self) -> &'static [&'static str] {
        match self {
            MessageKind::TrainReport => &[TRAIN_REPORT_SCHEMA, TRAIN_REPORT_SCHEMA_V1],
            MessageKind::Alarm => &[ALARM_SCHEMA],
            MessageKind::Health => &[HEALTH_SCHEMA, HEALTH_SCHEMA_V1],
            MessageKind::Status => &[STATUS_SCHEMA, STATUS_SCHEMA_V1],
        }
    }

    /// The kind of a message with this schema on this topic (none: the
    /// schema is not one that topic carries).
    pub fn on_topic(topic: TopicKind, schema: &str) -> Option<MessageKind> {
        MessageKind::ALL
            .into_iter()
            .find(|k| k.topic_kind() == topic && k.accepted_schemas().contains(&schema))
    }
}

/// The topic of a site's messages of one kind.
pub fn topic(prefix: &str, site_id: &str, kind: TopicKind) -> String {
    format!("{prefix}/{site_id}/{}", kind.leaf())
}

/// The filter that subscribes to every site under `prefix`.
pub fn every_site(prefix: &str) -> String {
    format!("{prefix}/+/#")
}

/// A topic taken apart.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Topic<'a> {
    pub prefix: &'a str,
    pub site_id: &'a str,
    pub kind: TopicKind,
}

/// A topic that is not `<prefix>/<site>/<pass|alarm|health>`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("topic {0:?}: expected <prefix>/<site>/<pass|alarm|health|waveform>")]
pub struct TopicError(pub String);

impl<'a> Topic<'a> {
    /// Takes a topic apart.
    pub fn parse(topic: &'a str) -> Result<Topic<'a>, TopicError> {
        let parts: Vec<&str> = topic.split('/').collect();
        let bad = || TopicError(topic.to_string());
        let [prefix, site_id, leaf] = parts.as_slice() else {
            return Err(bad());
        };
        let kind = TopicKind::from_leaf(leaf).ok_or_else(bad)?;
        if site_id.is_empty() {
            return Err(bad());
        }
        Ok(Topic {
            prefix,
            site_id,
            kind,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_topic_round_trips_and_a_foreign_one_is_refused() {
        let t = topic("wayside", "S-01", TopicKind::Alarm);
        assert_eq!(t, "wayside/S-01/alarm");
        let p = Topic::parse(&t).expect("parses");
        assert_eq!(
            (p.prefix, p.site_id, p.kind),
            ("wayside", "S-01", TopicKind::Alarm)
        );
        let w = topic("wayside", "S-01", TopicKind::Waveform);
        assert_eq!(Topic::parse(&w).map(|p| p.kind), Ok(TopicKind::Waveform));
        for bad in [
            "wayside/S-01",
            "wayside//pass",
            "wayside/S-01/commands",
            "a/b/c/pass",
        ] {
            assert!(Topic::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn each_schema_belongs_to_one_topic() {
        assert_eq!(
            MessageKind::on_topic(TopicKind::Health, STATUS_SCHEMA),
            Some(MessageKind::Status)
        );
        assert_eq!(MessageKind::on_topic(TopicKind::Pass, ALARM_SCHEMA), None);
        for k in MessageKind::ALL {
            assert_eq!(MessageKind::on_topic(k.topic_kind(), k.schema()), Some(k));
        }
    }
}
