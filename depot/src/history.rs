//! A wheel's and a vehicle's history across passes and sites
//! (`wayside-depot wheel`, `wayside-depot vehicle`), in event-time order.

use serde::Serialize;
use wayside_vehicle::{VehicleNumber, VehicleNumberError, WheelKey, WheelKeyError};

use crate::DepotError;
use crate::db::StoreUrl;
use crate::sql::{Row, SqlError, Tx, args};

/// The schema version that holds the wheel readings.
const READINGS_VERSION: i64 = 3;

/// Why a history could not be given.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum HistoryError {
    /// The key is not `vehicle:axle:side`.
    #[error("{key:?} is not a wheel key (vehicle number:axle from the A end:L or R)")]
    BadKey {
        key: String,
        #[source]
        error: WheelKeyError,
    },
    /// The key's vehicle part is no vehicle number. (Apart from
    /// [`BadKey`](Self::BadKey) so that the cause is told once.)
    #[error("{key:?} is not a wheel key: its vehicle number is not one")]
    BadKeyNumber {
        key: String,
        #[source]
        error: VehicleNumberError,
    },
    /// The number is neither a European Vehicle Number nor an AAR mark
    /// and number.
    #[error("{number:?} is not a vehicle number")]
    BadNumber {
        number: String,
        #[source]
        error: VehicleNumberError,
    },
    #[error(transparent)]
    Depot(#[from] DepotError),
}

/// A wheel key as a person may type it: the vehicle number with or
/// without its spaces and dash (`94 80 0423 001-7:4:R`), the side in
/// either case; the answer is the key's stored (compact) text.
pub fn parse_wheel_key(text: &str) -> Result<String, HistoryError> {
    let bad = |error| HistoryError::BadKey {
        key: text.to_string(),
        error,
    };
    let fields: Vec<&str> = text.trim().split(':').collect();
    let [vehicle, axle, side] = fields[..] else {
        return Err(bad(WheelKeyError::Fields {
            found: fields.len(),
        }));
    };
    let vehicle = VehicleNumber::parse(vehicle).map_err(|error| HistoryError::BadKeyNumber {
        key: text.to_string(),
        error,
    })?;
    let compact = format!(
        "{}:{}:{}",
        vehicle.compact(),
        axle.trim(),
        side.trim().to_ascii_uppercase()
    );
    WheelKey::parse_key_text(&compact)
        .map(|k| k.to_key_text())
        .map_err(bad)
}

/// A vehicle number as a person may type it (`94 80 0423 001-7`,
/// `TTGX 123456`), as stored (`948004230017`).
pub fn parse_vehicle_number(text: &str) -> Result<String, HistoryError> {
    VehicleNumber::parse(text)
        .map(|n| n.compact())
        .map_err(|error| HistoryError::BadNumber {
            number: text.to_string(),
            error,
        })
}

/// One reading of a wheel: one pass over one site.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct WheelReading {
    /// When the axle was over the site (the report's axle time, UTC).
    pub time: String,
    pub site_id: String,
    pub pass_id: String,
    pub message_id: String,
    pub train_number: Option<String>,
    pub direction: Option<String>,
    pub speed_kmh: Option<f64>,
    /// The vehicle's place in the train, 1 for the first over the site.
    pub vehicle_position: Option<i64>,
    pub orientation: Option<String>,
    pub identity_source: Option<String>,
    /// The axle's place in the train.
    pub axle_index: i64,
    pub rail: String,
    pub vertical_kn: Option<f64>,
    pub peak_kn: Option<f64>,
    pub lateral_kn: Option<f64>,
    /// Derailment coefficient Q/P.
    pub qp: Option<f64>,
    pub impact_kn: Option<f64>,
    pub box_above_ambient_k: Option<f64>,
    pub accel_peak_mps2: Option<f64>,
    pub valid: bool,
}

/// Every reading of one wheel, oldest first.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct WheelHistory {
    pub key: String,
    pub readings: Vec<WheelReading>,
}

/// Runs a query of the store at `url` (schema [`READINGS_VERSION`] at
/// least) in one read transaction.
fn read<T>(
    url: &StoreUrl,
    f: impl for<'t> AsyncFnOnce(&mut Tx<'t>) -> Result<T, SqlError>,
) -> Result<T, HistoryError> {
    crate::db::with_store(url, Some(READINGS_VERSION), async |store| {
        let mut s = store.db.session().await?;
        let mut tx = s.begin_read().await?;
        f(&mut tx).await
    })
    .map_err(HistoryError::Depot)
}

fn reading(r: &Row) -> Result<WheelReading, SqlError> {
    Ok(WheelReading {
        time: r.get(0)?,
        site_id: r.get(1)?,
        pass_id: r.get(2)?,
        message_id: r.get(3)?,
        train_number: r.get(4)?,
        direction: r.get(5)?,
        speed_kmh: r.get(6)?,
        vehicle_position: r.get(7)?,
        orientation: r.get(8)?,
        identity_source: r.get(9)?,
        axle_index: r.get(10)?,
        rail: r.get(11)?,
        vertical_kn: r.get(12)?,
        peak_kn: r.get(13)?,
        lateral_kn: r.get(14)?,
        qp: r.get(15)?,
        impact_kn: r.get(16)?,
        box_above_ambient_k: r.get(17)?,
        accel_peak_mps2: r.get(18)?,
        valid: r.get(19)?,
    })
}

/// Every reading of the wheel `key` (see [`parse_wheel_key`] for the
/// spellings accepted), across passes and sites, in event-time order. A
/// wheel the depot never saw has an empty history.
pub fn wheel_history(store: impl Into<StoreUrl>, key: &str) -> Result<WheelHistory, HistoryError> {
    let key = parse_wheel_key(key)?;
    let readings = read(&store.into(), async |tx| {
        let rows = tx
            .query(
                "SELECT time, site_id, pass_id, message_id, train_number, direction, speed_kmh,
                     vehicle_position, orientation, identity_source, axle_index, rail, vertical_kn,
                     peak_kn, lateral_kn, qp, impact_kn, box_above_ambient_k, accel_peak_mps2, valid
                 FROM wheel_readings WHERE wheel_key = ?1
                 ORDER BY time_ns, site_id, pass_id, message_id",
                args![&key],
            )
            .await?;
        rows.iter().map(reading).collect::<Result<Vec<_>, _>>()
    })?;
    Ok(WheelHistory { key, readings })
}

/// One pass of a vehicle.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct VehiclePass {
    /// When its first axle was over the site (UTC).
    pub time: Option<String>,
    pub site_id: String,
    pub pass_id: String,
    pub message_id: String,
    pub train_number: Option<String>,
    pub direction: Option<String>,
    /// Place in the train, 1 for the first vehicle over the site.
    pub position: i64,
    pub orientation: Option<String>,
    /// `tag`, `roster` or `none`.
    pub identity_source: Option<String>,
    pub tag_reads: Option<i64>,
    pub axle_count: i64,
    pub load_kn: Option<f64>,
    pub mass_t: Option<f64>,
    /// The keys of the wheels read in this pass, A end first.
    pub wheel_keys: Vec<String>,
}

/// A vehicle and its passes, oldest first.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct VehicleHistory {
    pub number: String,
    pub class: Option<String>,
    pub owner: Option<String>,
    pub first_seen: Option<String>,
    pub last_seen: Option<String>,
    /// Every wheel of the vehicle the depot has readings of.
    pub wheel_keys: Vec<String>,
    pub passes: Vec<VehiclePass>,
}

/// The vehicle `number` (spaces and dashes allowed) and each of its
/// passes, in event-time order. A vehicle the depot never saw has no
/// passes.
pub fn vehicle_history(
    store: impl Into<StoreUrl>,
    number: &str,
) -> Result<VehicleHistory, HistoryError> {
    let number = parse_vehicle_number(number)?;
    read(&store.into(), async |tx| {
        let seen = tx
            .query_opt(
                "SELECT class, owner, first_seen, last_seen FROM vehicles WHERE number = ?1",
                args![&number],
            )
            .await?;
        let (class, owner, first_seen, last_seen) = match seen {
            Some(r) => (r.get(0)?, r.get(1)?, Some(r.get(2)?), Some(r.get(3)?)),
            None => (None, None, None, None),
        };
        let wheel_keys = strings(
            tx,
            "SELECT wheel_key FROM wheels WHERE vehicle_number = ?1
             ORDER BY axle_in_vehicle, side",
            args![&number],
        )
        .await?;
        let mut passes = vehicle_passes(tx, &number).await?;
        for p in &mut passes {
            p.wheel_keys = strings(
                tx,
                "SELECT wheel_key FROM wheel_readings
                 WHERE message_id = ?1 AND vehicle_position = ?2 AND wheel_key IS NOT NULL
                 ORDER BY axle_in_vehicle, wheel_key",
                args![&p.message_id, p.position],
            )
            .await?;
        }
        Ok(VehicleHistory {
            number: number.clone(),
            class,
            owner,
            first_seen,
            last_seen,
            wheel_keys,
            passes,
        })
    })
}

async fn vehicle_passes(tx: &mut Tx<'_>, number: &str) -> Result<Vec<VehiclePass>, SqlError> {
    let rows = tx
        .query(
            "SELECT time, site_id, pass_id, message_id, train_number, direction, position,
                 orientation, identity_source, tag_reads, axle_count, load_kn, mass_t
             FROM vehicle_passes WHERE vehicle_number = ?1
             ORDER BY time_ns NULLS FIRST, site_id, pass_id, message_id",
            args![number],
        )
        .await?;
    rows.iter()
        .map(|r| {
            Ok(VehiclePass {
                time: r.get(0)?,
                site_id: r.get(1)?,
                pass_id: r.get(2)?,
                message_id: r.get(3)?,
                train_number: r.get(4)?,
                direction: r.get(5)?,
                position: r.get(6)?,
                orientation: r.get(7)?,
                identity_source: r.get(8)?,
                tag_reads: r.get(9)?,
                axle_count: r.get(10)?,
                load_kn: r.get(11)?,
                mass_t: r.get(12)?,
                wheel_keys: Vec::new(),
            })
        })
        .collect()
}

async fn strings(
    tx: &mut Tx<'_>,
    sql: &str,
    args: &[crate::sql::Value],
) -> Result<Vec<String>, SqlError> {
    let rows = tx.query(sql, args).await?;
    rows.iter().map(|r| r.get(0)).collect()
}
