//! The alarm message (`wayside/alarm/v1`, on `<prefix>/<site>/alarm`).

use serde::{Deserialize, Serialize};

use crate::TrainInfo;

/// Schema name and version of an alarm message.
pub const ALARM_SCHEMA: &str = "wayside/alarm/v1";

/// One alarm (uplink message `wayside/alarm/v1`), sent as soon as it is
/// raised, ahead of the train report. Its JSON Schema is
/// `schemas/alarm.v1.schema.json`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct AlarmMessage {
    pub schema: String,
    pub message_id: String,
    pub site_id: String,
    pub pass_id: String,
    pub time: String,
    pub train: TrainInfo,
    pub kind: String,
    /// 1 advisory, 2 maintenance (or stop and inspect), 3 stop / critical.
    pub level: u8,
    pub level_name: String,
    pub axle_index: Option<u32>,
    pub vehicle_index: Option<u32>,
    pub rail: Option<String>,
    pub side: Option<String>,
    pub value: f64,
    pub limit: f64,
    pub unit: String,
    pub speed_kmh: f64,
}
