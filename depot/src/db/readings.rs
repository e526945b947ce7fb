//! What the depot derives from a train report: one row per vehicle of the
//! pass, one wheel reading per wheel, and the vehicles and wheels named by
//! their numbers and keys.
//!
//! Deriving is a pure function of the report ([`derive`]), checked before
//! anything is written, so that a report whose identity contradicts itself
//! is rejected rather than half-stored; [`insert`] writes the result inside
//! the caller's transaction. Everything "first" or "last" is by event time
//! (the report's times), so reports may arrive in any order.

use std::collections::HashSet;

use serde::Deserialize as _;
use wayside_messages::TrainReport;
use wayside_vehicle::{VehicleNumber, VehicleNumberError, WheelKey, WheelKeyError};

use crate::sql::{SqlError, Tx, Value, args};
use crate::time::parse_utc_ns;

/// A train report the depot cannot derive readings from, although its
/// schema accepted it: the message is rejected as invalid.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub(crate) enum ReportError {
    #[error("not a train report: {0}")]
    Shape(#[from] serde_json::Error),
    #[error("{path}: {text:?} is not a UTC time")]
    Time { path: String, text: String },
    #[error("{path}: {number:?}: {error}")]
    Number {
        path: String,
        number: String,
        error: VehicleNumberError,
    },
    #[error("{path}: {key:?}: {error}")]
    Key {
        path: String,
        key: String,
        error: WheelKeyError,
    },
    #[error("{path}: {what}")]
    Inconsistent { path: String, what: String },
}

/// One vehicle of a pass.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct VehiclePass {
    pub position: i64,
    /// Event time: the vehicle's first axle over the site, else the
    /// pass's start; `None` only for a vehicle of no axles in a pass
    /// without a start time.
    pub time: Option<(String, i64)>,
    pub number: Option<String>,
    pub class: Option<String>,
    pub owner: Option<String>,
    pub orientation: Option<String>,
    pub identity_source: Option<String>,
    pub tag_reads: Option<i64>,
    pub axle_count: i64,
    pub load_kn: Option<f64>,
    pub mass_t: Option<f64>,
    /// Left/right imbalance, percent (kept with the vehicle's cases).
    pub imbalance_percent: Option<f64>,
}

/// One wheel of one pass.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Reading {
    pub axle_index: i64,
    pub rail: String,
    pub time: String,
    pub time_ns: i64,
    pub speed_kmh: Option<f64>,
    pub vehicle_position: Option<i64>,
    pub axle_in_vehicle: Option<i64>,
    pub side: Option<String>,
    /// With the key's vehicle number, axle and side letter.
    pub key: Option<(String, String, u8, char)>,
    pub vertical_kn: Option<f64>,
    pub peak_kn: Option<f64>,
    pub lateral_kn: Option<f64>,
    pub qp: Option<f64>,
    pub impact_kn: Option<f64>,
    pub box_above_ambient_k: Option<f64>,
    pub accel_peak_mps2: Option<f64>,
    pub valid: bool,
    pub flags: String,
}

/// Everything derived from one train report.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Derived {
    pub message_id: String,
    pub site_id: String,
    pub pass_id: String,
    pub train_number: Option<String>,
    pub direction: Option<String>,
    pub vehicles: Vec<VehiclePass>,
    pub readings: Vec<Reading>,
}

fn event_time(path: String, text: &str) -> Result<i64, ReportError> {
    parse_utc_ns(text).ok_or_else(|| ReportError::Time {
        path,
        text: text.to_string(),
    })
}

/// Derives the vehicles and wheel readings of a train report of either
/// version (a version 1 report has no names: every key is null).
pub(crate) fn derive(message: &serde_json::Value) -> Result<Derived, ReportError> {
    let r = TrainReport::deserialize(message)?;
    let start = match &r.start_time {
        Some(t) => Some((t.clone(), event_time("/start_time".into(), t)?)),
        None => None,
    };
    let mut vehicles = Vec::with_capacity(r.vehicles.len());
    for (i, v) in r.vehicles.iter().enumerate() {
        let number = match &v.number {
            Some(n) => Some(
                VehicleNumber::parse(n)
                    .map_err(|error| ReportError::Number {
                        path: format!("/vehicles/{i}/number"),
                        number: n.clone(),
                        error,
                    })?
                    .compact(),
            ),
            None => None,
        };
        let first_axle = r
            .axles
            .iter()
            .enumerate()
            .find(|(_, a)| a.vehicle == Some(v.index));
        let time = match first_axle {
            Some((j, a)) => Some((
                a.time.clone(),
                event_time(format!("/axles/{j}/time"), &a.time)?,
            )),
            None => start.clone(),
        };
        vehicles.push(VehiclePass {
            // A version 1 report has no position: its vehicles are indexed
            // in the order they passed, which is what position means.
            position: v.position.unwrap_or(v.index),
            time,
            number,
            class: v.class.clone(),
            owner: v.owner.clone(),
            orientation: v.orientation.clone(),
            identity_source: v.identity_source.clone(),
            tag_reads: v.tag_reads,
            axle_count: v.axle_count,
            load_kn: v.load_kn,
            mass_t: v.mass_t,
            imbalance_percent: v.imbalance_percent,
        });
    }
    let readings = readings(&r, &vehicles)?;
    Ok(Derived {
        message_id: r.message_id,
        site_id: r.site_id,
        pass_id: r.pass_id,
        train_number: r.train.train_number,
        direction: r.direction,
        vehicles,
        readings,
    })
}

/// The wheel readings, each key checked against its vehicle and axle: a
/// key that names another vehicle or axle would file the reading under
/// the wrong wheel for good.
fn readings(r: &TrainReport, vehicles: &[VehiclePass]) -> Result<Vec<Reading>, ReportError> {
    let mut out = Vec::new();
    let mut seen = HashSet::new();
    for (a, axle) in r.axles.iter().enumerate() {
        let at = |what: &str| format!("/axles/{a}{what}");
        let t = event_time(at("/time"), &axle.time)?;
        let vehicle = axle
            .vehicle
            .and_then(|index| r.vehicles.iter().position(|v| v.index == index))
            .map(|i| &vehicles[i]);
        for (w, wheel) in axle.wheels.iter().enumerate() {
            let path = at(&format!("/wheels/{w}"));
            if !seen.insert((axle.index, wheel.rail.clone())) {
                return Err(ReportError::Inconsistent {
                    path,
                    what: format!(
                        "a second wheel of axle {} on rail {}",
                        axle.index, wheel.rail
                    ),
                });
            }
            let key = match &wheel.key {
                Some(text) => Some(checked_key(&path, text, vehicle, axle.axle_in_vehicle)?),
                None => None,
            };
            out.push(Reading {
                axle_index: axle.index,
                rail: wheel.rail.clone(),
                time: axle.time.clone(),
                time_ns: t,
                speed_kmh: axle.speed_kmh,
                vehicle_position: vehicle.map(|v| v.position),
                axle_in_vehicle: axle.axle_in_vehicle,
                side: wheel.side.clone(),
                key,
                vertical_kn: wheel.vertical_kn,
                peak_kn: wheel.peak_kn,
                lateral_kn: wheel.lateral_kn,
                qp: wheel.derailment_coefficient,
                impact_kn: wheel.impact_kn,
                box_above_ambient_k: wheel.box_above_ambient_k,
                accel_peak_mps2: wheel.accel_peak_mps2,
                valid: wheel.valid,
                flags: wheel.flags.join(","),
            });
        }
    }
    Ok(out)
}

fn checked_key(
    path: &str,
    text: &str,
    vehicle: Option<&VehiclePass>,
    axle_in_vehicle: Option<i64>,
) -> Result<(String, String, u8, char), ReportError> {
    let key = WheelKey::parse_key_text(text).map_err(|error| ReportError::Key {
        path: format!("{path}/key"),
        key: text.to_string(),
        error,
    })?;
    let number = key.vehicle().compact();
    let inconsistent = |what: String| ReportError::Inconsistent {
        path: format!("{path}/key"),
        what,
    };
    if vehicle.and_then(|v| v.number.as_deref()) != Some(number.as_str()) {
        return Err(inconsistent(format!(
            "key {text} names vehicle {number}, the axle's vehicle is {}",
            vehicle
                .and_then(|v| v.number.clone())
                .unwrap_or_else(|| "unnamed".into())
        )));
    }
    if axle_in_vehicle != Some(i64::from(key.axle())) {
        return Err(inconsistent(format!(
            "key {text} names axle {}, the axle is {:?} from the A end",
            key.axle(),
            axle_in_vehicle
        )));
    }
    Ok((text.to_string(), number, key.axle(), key.side().letter()))
}

/// Writes what [`derive`] found, inside the transaction that stores the
/// report's message: one multi-row statement per table, so that a report
/// of a hundred wheels costs PostgreSQL a handful of round trips, not a
/// few hundred.
///
/// Vehicles and wheels are written in the order of their names, so that
/// two consumers storing reports of the same vehicles at once take their
/// row locks in one order and cannot deadlock.
pub(crate) async fn insert(tx: &mut Tx<'_>, d: &Derived) -> Result<(), SqlError> {
    let passes: Vec<Vec<Value>> = d
        .vehicles
        .iter()
        .map(|v| {
            args![
                &d.message_id,
                v.position,
                &d.site_id,
                &d.pass_id,
                v.time.as_ref().map(|t| t.0.clone()),
                v.time.as_ref().map(|t| t.1),
                &d.train_number,
                &d.direction,
                &v.number,
                &v.orientation,
                &v.identity_source,
                v.tag_reads,
                v.axle_count,
                v.load_kn,
                v.mass_t,
            ]
            .to_vec()
        })
        .collect();
    insert_rows(
        tx,
        "INSERT INTO vehicle_passes (message_id, position, site_id, pass_id, time, time_ns,
             train_number, direction, vehicle_number, orientation, identity_source, tag_reads,
             axle_count, load_kn, mass_t) VALUES ",
        &passes,
        " ON CONFLICT DO NOTHING",
    )
    .await?;
    let mut named: Vec<_> = d
        .vehicles
        .iter()
        .filter_map(|v| Some((v.number.as_ref()?, v.time.as_ref()?, v)))
        .collect();
    named.sort_by(|a, b| a.0.cmp(b.0).then(a.1.1.cmp(&b.1.1)));
    // One row per number: a statement may not update a row twice.
    named.dedup_by(|a, b| a.0 == b.0);
    let vehicles: Vec<Vec<Value>> = named
        .iter()
        .map(|(number, (text, ns), v)| {
            args![*number, &v.class, &v.owner, text, *ns, text, *ns].to_vec()
        })
        .collect();
    insert_rows(tx, VEHICLES_INSERT, &vehicles, VEHICLES_UPSERT).await?;
    let mut keys: Vec<_> = d.readings.iter().filter_map(|r| r.key.as_ref()).collect();
    keys.sort_by(|a, b| a.0.cmp(&b.0));
    keys.dedup_by(|a, b| a.0 == b.0);
    let wheels: Vec<Vec<Value>> = keys
        .iter()
        .map(|(key, number, axle, side)| {
            args![key, number, i64::from(*axle), side.to_string()].to_vec()
        })
        .collect();
    insert_rows(
        tx,
        "INSERT INTO wheels (wheel_key, vehicle_number, axle_in_vehicle, side) VALUES ",
        &wheels,
        " ON CONFLICT DO NOTHING",
    )
    .await?;
    let readings: Vec<Vec<Value>> = d.readings.iter().map(|r| reading_row(d, r)).collect();
    insert_rows(tx, READINGS_INSERT, &readings, " ON CONFLICT DO NOTHING").await
}

const VEHICLES_INSERT: &str = "INSERT INTO vehicles (number, class, owner, first_seen, \
    first_seen_ns, last_seen, last_seen_ns) VALUES ";

/// A vehicle's class and owner come from its latest pass by event time,
/// and its first and last sightings widen with every pass, whatever order
/// the passes arrive in.
const VEHICLES_UPSERT: &str = " ON CONFLICT (number) DO UPDATE SET
    class = CASE WHEN excluded.last_seen_ns >= vehicles.last_seen_ns
        THEN COALESCE(excluded.class, vehicles.class) ELSE COALESCE(vehicles.class, excluded.class) END,
    owner = CASE WHEN excluded.last_seen_ns >= vehicles.last_seen_ns
        THEN COALESCE(excluded.owner, vehicles.owner) ELSE COALESCE(vehicles.owner, excluded.owner) END,
    first_seen = CASE WHEN excluded.first_seen_ns < vehicles.first_seen_ns
        THEN excluded.first_seen ELSE vehicles.first_seen END,
    first_seen_ns = CASE WHEN excluded.first_seen_ns < vehicles.first_seen_ns
        THEN excluded.first_seen_ns ELSE vehicles.first_seen_ns END,
    last_seen = CASE WHEN excluded.last_seen_ns > vehicles.last_seen_ns
        THEN excluded.last_seen ELSE vehicles.last_seen END,
    last_seen_ns = CASE WHEN excluded.last_seen_ns > vehicles.last_seen_ns
        THEN excluded.last_seen_ns ELSE vehicles.last_seen_ns END";

const READINGS_INSERT: &str = "INSERT INTO wheel_readings (message_id, axle_index, rail, site_id, \
    pass_id, time, time_ns, train_number, direction, speed_kmh, vehicle_number, vehicle_position, \
    orientation, identity_source, axle_in_vehicle, side, wheel_key, vertical_kn, peak_kn, \
    lateral_kn, qp, impact_kn, box_above_ambient_k, accel_peak_mps2, valid, flags) VALUES ";

/// Arguments per statement at most: far below both engines' limits
/// (SQLite 32,766, PostgreSQL 65,535), and a whole report of usual length
/// in one statement.
const MAX_ARGS: usize = 4096;

/// `head` + `(?1, ?2, …), (…)` + `tail` for every row, in as few
/// statements as the argument limit allows.
pub(crate) async fn insert_rows(
    tx: &mut Tx<'_>,
    head: &str,
    rows: &[Vec<Value>],
    tail: &str,
) -> Result<(), SqlError> {
    let Some(columns) = rows.first().map(Vec::len) else {
        return Ok(());
    };
    for chunk in rows.chunks((MAX_ARGS / columns).max(1)) {
        let mut sql = String::from(head);
        let mut n = 0;
        for (r, row) in chunk.iter().enumerate() {
            sql.push_str(if r == 0 { "(" } else { ", (" });
            for c in 0..row.len() {
                n += 1;
                if c > 0 {
                    sql.push_str(", ");
                }
                sql.push_str(&format!("?{n}"));
            }
            sql.push(')');
        }
        sql.push_str(tail);
        let values: Vec<Value> = chunk.iter().flatten().cloned().collect();
        tx.exec(&sql, &values).await?;
    }
    Ok(())
}

fn reading_row(d: &Derived, r: &Reading) -> Vec<Value> {
    let vehicle = r
        .vehicle_position
        .and_then(|p| d.vehicles.iter().find(|v| v.position == p));
    args![
        &d.message_id,
        r.axle_index,
        &r.rail,
        &d.site_id,
        &d.pass_id,
        &r.time,
        r.time_ns,
        &d.train_number,
        &d.direction,
        r.speed_kmh,
        vehicle.and_then(|v| v.number.clone()),
        r.vehicle_position,
        vehicle.and_then(|v| v.orientation.clone()),
        vehicle.and_then(|v| v.identity_source.clone()),
        r.axle_in_vehicle,
        &r.side,
        r.key.as_ref().map(|k| k.0.clone()),
        r.vertical_kn,
        r.peak_kn,
        r.lateral_kn,
        r.qp,
        r.impact_kn,
        r.box_above_ambient_k,
        r.accel_peak_mps2,
        r.valid,
        &r.flags,
    ]
    .to_vec()
}
