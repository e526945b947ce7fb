//! Every message's JSON Schema (the files in `schemas/`, embedded), and
//! the checks a received message must pass.

#[cfg(feature = "validate")]
use serde_json::Value;

use crate::MessageKind;
#[cfg(feature = "validate")]
use crate::{Topic, TopicKind};

/// The JSON Schema text of each message kind's current version.
pub fn schema_text(kind: MessageKind) -> &'static str {
    schema_text_of(kind.schema()).unwrap_or_default()
}

/// The JSON Schema text of a schema name and version the depot accepts
/// (`wayside/train-report/v1`, ...); `None` for any other name.
pub fn schema_text_of(schema: &str) -> Option<&'static str> {
    Some(match schema {
        crate::TRAIN_REPORT_SCHEMA => include_str!("../../schemas/train-report.v2.schema.json"),
        crate::TRAIN_REPORT_SCHEMA_V1 => include_str!("../../schemas/train-report.v1.schema.json"),
        crate::ALARM_SCHEMA => include_str!("../../schemas/alarm.v1.schema.json"),
        crate::HEALTH_SCHEMA => include_str!("../../schemas/health.v2.schema.json"),
        crate::HEALTH_SCHEMA_V1 => include_str!("../../schemas/health.v1.schema.json"),
        crate::STATUS_SCHEMA => include_str!("../../schemas/status.v2.schema.json"),
        crate::STATUS_SCHEMA_V1 => include_str!("../../schemas/status.v1.schema.json"),
        _ => return None,
    })
}

/// A shipped schema that does not compile.
#[cfg(feature = "validate")]
#[derive(Debug, thiserror::Error)]
pub enum SchemaError {
    #[error("schema {0}: not JSON")]
    Json(&'static str, #[source] serde_json::Error),
    #[error("schema {0}: {1}")]
    Compile(&'static str, String),
}

/// A message that breaks its schema: the first violation and where it is.
#[cfg(feature = "validate")]
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{schema}: {detail}")]
pub struct InvalidMessage {
    pub schema: &'static str,
    pub detail: String,
}

/// Why a received message was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rejection {
    /// `oversized`, `topic`, `not_json`, `schema`, `invalid` or `site_mismatch`.
    pub reason: &'static str,
    pub detail: String,
}

#[cfg(feature = "validate")]
fn reject(reason: &'static str, detail: impl Into<String>) -> Rejection {
    Rejection {
        reason,
        detail: detail.into(),
    }
}

/// A message that passed every check.
#[cfg(feature = "validate")]
#[derive(Debug)]
pub struct Checked {
    pub site_id: String,
    pub kind: MessageKind,
    pub message: Value,
}

/// The compiled schemas of every version of every message kind the depot
/// accepts.
#[cfg(feature = "validate")]
#[derive(Debug)]
pub struct Validator(Vec<(&'static str, jsonschema::Validator)>);

#[cfg(feature = "validate")]
impl Validator {
    /// Compiles the shipped schemas.
    pub fn new() -> Result<Validator, SchemaError> {
        let mut v = Vec::new();
        for kind in MessageKind::ALL {
            for &name in kind.accepted_schemas() {
                let text = schema_text_of(name).unwrap_or_default();
                let schema: Value =
                    serde_json::from_str(text).map_err(|e| SchemaError::Json(name, e))?;
                let validator = jsonschema::validator_for(&schema)
                    .map_err(|e| SchemaError::Compile(name, e.to_string()))?;
                v.push((name, validator));
            }
        }
        Ok(Validator(v))
    }

    /// Checks a message against the schema its `schema` field names, which
    /// must be one its kind accepts; the error names the first violation
    /// and where it is.
    pub fn validate(&self, kind: MessageKind, message: &Value) -> Result<(), InvalidMessage> {
        let named = message.get("schema").and_then(Value::as_str).unwrap_or("");
        let schema = kind
            .accepted_schemas()
            .iter()
            .copied()
            .find(|s| *s == named)
            .unwrap_or(kind.schema());
        let Some((_, v)) = self.0.iter().find(|(s, _)| *s == schema) else {
            return Err(InvalidMessage {
                schema,
                detail: "no compiled schema".into(),
            });
        };
        v.validate(message).map_err(|e| InvalidMessage {
            schema,
            detail: format!("{e} at {}", e.instance_path()),
        })
    }

    /// The checks, in order: size, topic, JSON, schema name for the topic,
    /// the schema itself, the site named by the topic.
    pub fn check(
        &self,
        topic: &str,
        payload: &[u8],
        max_bytes: usize,
    ) -> Result<Checked, Rejection> {
        if payload.len() > max_bytes {
            return Err(reject(
                "oversized",
                format!("{} bytes, more than {max_bytes}", payload.len()),
            ));
        }
        let topic = Topic::parse(topic)
            .map_err(|_| reject("topic", "expected <prefix>/<site>/<pass|alarm|health>"))?;
        let message: Value = serde_json::from_slice(payload)
            .map_err(|e| reject("not_json", format!("not JSON: {e}")))?;
        let schema = message.get("schema").and_then(Value::as_str).unwrap_or("");
        let Some(kind) = MessageKind::on_topic(topic.kind, schema) else {
            return Err(reject(
                "schema",
                format!(
                    "schema {schema:?} is not one carried on /{}",
                    TopicKind::leaf(topic.kind)
                ),
            ));
        };
        if let Err(e) = self.validate(kind, &message) {
            return Err(reject("invalid", e.to_string()));
        }
        let site_id = message["site_id"].as_str().unwrap_or("");
        if site_id != topic.site_id {
            return Err(reject(
                "site_mismatch",
                format!(
                    "site_id {site_id:?} on the topic of site {:?}",
                    topic.site_id
                ),
            ));
        }
        Ok(Checked {
            site_id: site_id.to_string(),
            kind,
            message,
        })
    }
}
