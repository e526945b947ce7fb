//! The depot's questions of its readings beyond cases: one case's
//! detail, the weighings site health rests on, the Q/P of a site.

use serde::Serialize;

use super::CaseRow;
use super::store::{WHEEL_KINDS, case_by_id};
use crate::db::Store;
use crate::sql::{SqlError, args};

impl Store {
    /// Every named vehicle's weighing between two times.
    pub(crate) async fn weighings(
        &mut self,
        since_ns: i64,
        until_ns: i64,
    ) -> Result<Vec<super::sites::Weighing>, SqlError> {
        let mut s = self.db.session().await?;
        let mut tx = s.begin_read().await?;
        let rows = tx
            .query(
                "SELECT vehicle_number, site_id, time_ns, load_kn FROM vehicle_passes
                 WHERE vehicle_number IS NOT NULL AND load_kn IS NOT NULL
                     AND time_ns >= ?1 AND time_ns < ?2",
                args![since_ns, until_ns],
            )
            .await?;
        rows.iter()
            .map(|r| {
                Ok(super::sites::Weighing {
                    vehicle: r.get(0)?,
                    site_id: r.get(1)?,
                    time_ns: r.get(2)?,
                    load_kn: r.get(3)?,
                })
            })
            .collect()
    }
}

impl Store {
    /// A site's valid Q/P readings between two times, with each wheel's
    /// vehicle class.
    pub(crate) async fn qp_readings(
        &mut self,
        site_id: &str,
        since_ns: i64,
        until_ns: i64,
    ) -> Result<Vec<super::subtract::QpReading>, SqlError> {
        let mut s = self.db.session().await?;
        let mut tx = s.begin_read().await?;
        let rows = tx
            .query(
                "SELECT w.time_ns, v.class, w.direction, w.rail,
                     CASE WHEN w.orientation = 'b_leading'
                         THEN p.axle_count + 1 - w.axle_in_vehicle
                         ELSE w.axle_in_vehicle END,
                     w.qp
                 FROM wheel_readings w LEFT JOIN vehicles v ON v.number = w.vehicle_number
                 LEFT JOIN vehicle_passes p
                     ON p.message_id = w.message_id AND p.position = w.vehicle_position
                 WHERE w.site_id = ?1 AND w.time_ns >= ?2 AND w.time_ns < ?3
                     AND w.valid AND w.qp IS NOT NULL",
                args![site_id, since_ns, until_ns],
            )
            .await?;
        rows.iter()
            .map(|r| {
                Ok(super::subtract::QpReading {
                    time_ns: r.get(0)?,
                    class: r.get(1)?,
                    direction: r.get(2)?,
                    rail: r.get(3)?,
                    running_axle: r.get(4)?,
                    qp: r.get(5)?,
                })
            })
            .collect()
    }
}

/// One case with its history: what happened to it and the readings it
/// rests on.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CaseDetail {
    pub case: CaseRow,
    pub events: Vec<CaseEventRow>,
    /// The wheel's readings of the case's kind from its opening to its
    /// closing (or now).
    pub readings: Vec<CaseReading>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CaseEventRow {
    pub time_ns: i64,
    pub what: String,
    pub level: i64,
    pub who: String,
    pub comment: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CaseReading {
    pub time_ns: i64,
    pub site_id: String,
    pub pass_id: String,
    pub speed_kmh: Option<f64>,
    pub value: Option<f64>,
    pub valid: bool,
}

impl Store {
    /// A case by its ID, with its events and readings.
    pub(crate) async fn case_detail(
        &mut self,
        case_id: &str,
    ) -> Result<Option<CaseDetail>, SqlError> {
        let mut s = self.db.session().await?;
        let mut tx = s.begin_read().await?;
        let Some(case) = case_by_id(&mut tx, case_id).await? else {
            return Ok(None);
        };
        let events = tx
            .query(
                "SELECT time_ns, what, level, who, comment FROM case_events
                 WHERE case_id = ?1 ORDER BY seq",
                args![case_id],
            )
            .await?
            .iter()
            .map(|r| {
                Ok(CaseEventRow {
                    time_ns: r.get(0)?,
                    what: r.get(1)?,
                    level: r.get(2)?,
                    who: r.get(3)?,
                    comment: r.get(4)?,
                })
            })
            .collect::<Result<_, SqlError>>()?;
        let column = WHEEL_KINDS
            .iter()
            .find(|(k, _)| k.as_str() == case.kind)
            .map_or("peak_kn", |(_, c)| *c);
        let rows = tx
            .query(
                &format!(
                    "SELECT time_ns, site_id, pass_id, speed_kmh, {column}, valid FROM wheel_readings
                     WHERE wheel_key = ?1 AND time_ns >= ?2 AND time_ns <= ?3
                     ORDER BY time_ns, message_id"
                ),
                args![&case.subject, case.opened_ns, case.closed_ns.unwrap_or(i64::MAX)],
            )
            .await?;
        let readings = rows
            .iter()
            .map(|r| {
                Ok(CaseReading {
                    time_ns: r.get(0)?,
                    site_id: r.get(1)?,
                    pass_id: r.get(2)?,
                    speed_kmh: r.get(3)?,
                    value: r.get(4)?,
                    valid: r.get(5)?,
                })
            })
            .collect::<Result<_, SqlError>>()?;
        Ok(Some(CaseDetail {
            case,
            events,
            readings,
        }))
    }
}
