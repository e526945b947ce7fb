//! Cases in the depot's store: each subject's cases folded again from
//! its stored readings and its people's actions, and the cases listed.

use serde::Serialize;

use super::{Action, ActionKind, Case, CaseKind, Judged, Limits, Profiles, fold};
use crate::db::Store;
use crate::sql::{Row, SqlError, Tx, Value, args};

/// The wheel kinds judged from each wheel's readings, with the column
/// each judges.
pub(super) const WHEEL_KINDS: [(CaseKind, &str); 4] = [
    (CaseKind::WheelImpact, "peak_kn"),
    (CaseKind::HotBearing, "box_above_ambient_k"),
    (CaseKind::HighQp, "qp"),
    (CaseKind::Overload, "vertical_kn"),
];

/// What a rebuild did.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct Rebuilt {
    /// Wheels with an exceedance or an action, folded again.
    pub subjects: u64,
    pub cases: u64,
    pub open: u64,
}

/// A case as listed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CaseRow {
    pub case_id: String,
    pub kind: String,
    pub subject: String,
    pub vehicle_number: String,
    pub state: String,
    pub level: i64,
    pub level_name: String,
    pub acknowledged_level: Option<i64>,
    pub opened_ns: i64,
    pub first_exceedance_ns: i64,
    pub last_exceedance_ns: i64,
    pub closed_ns: Option<i64>,
    pub close_reason: Option<String>,
    pub counts: [i64; 3],
    pub readings: i64,
    pub max_value: Option<f64>,
    pub unit: String,
    /// The next level and when the readings, going on as they have,
    /// reach it (open cases with a significant rise).
    pub predicted_level: Option<i64>,
    pub predicted_ns: Option<i64>,
    pub prediction_basis: Option<String>,
}

/// The lowest limit of a kind, for finding the wheels that reached one.
fn lowest(limits: &Limits, kind: CaseKind) -> f64 {
    (1..=3)
        .filter_map(|l| limits.limit(kind, l))
        .fold(f64::INFINITY, f64::min)
}

/// The level a reading reaches for a kind, judged as a fold judges it:
/// invalid readings and impacts below the speed limit are not judged.
fn judge(
    limits: &Limits,
    kind: CaseKind,
    value: Option<f64>,
    valid: bool,
    speed: Option<f64>,
) -> Option<u8> {
    let slow =
        kind == CaseKind::WheelImpact && speed.is_none_or(|v| v < limits.impact_min_speed_kmh);
    if valid && !slow {
        limits.level(kind, value)
    } else {
        None
    }
}

/// The level a box reaches by being hotter than the other box of its
/// axle (a hot bearing beside a sound one, whatever the weather).
fn differential(limits: &Limits, this: Option<f64>, other: Option<f64>) -> u8 {
    match (this, other, limits.box_differential_k) {
        (Some(a), Some(b), Some(d)) if a - b >= d => 2,
        _ => 0,
    }
}

/// Keys per query of a report's wheels with open cases.
const KEYS_PER_QUERY: usize = 500;

/// Folds again, inside a new report's transaction, the cases of its
/// wheels that reached a limit in it or have a case open: a case follows
/// every reading of its wheel as it is stored. (A late reading that is
/// clean and falls inside a closed case moves that case only at the next
/// rebuild.) On PostgreSQL each wheel is locked for the fold, so two
/// consumers storing reports of one wheel fold it one after the other.
pub(crate) async fn after_report(
    tx: &mut Tx<'_>,
    d: &crate::db::readings::Derived,
    profiles: &Profiles,
) -> Result<(), SqlError> {
    let mut keys: Vec<&str> = Vec::new();
    let mut subjects = std::collections::BTreeSet::new();
    for r in &d.readings {
        let Some((key, number, ..)) = &r.key else {
            continue;
        };
        let vehicle = d
            .vehicles
            .iter()
            .find(|v| v.number.as_ref() == Some(number));
        let limits = profiles.for_vehicle(
            number,
            vehicle.and_then(|v| v.owner.as_deref()),
            vehicle.and_then(|v| v.class.as_deref()),
        );
        keys.push(key);
        let values = [r.peak_kn, r.box_above_ambient_k, r.qp, r.vertical_kn];
        let other_box = d
            .readings
            .iter()
            .find(|o| o.axle_index == r.axle_index && o.rail != r.rail && o.valid)
            .and_then(|o| o.box_above_ambient_k);
        let hot_beside = r.valid && differential(limits, r.box_above_ambient_k, other_box) > 0;
        // A warm box may be the start of a rise (a trend case).
        let warm = r.valid
            && r.box_above_ambient_k
                .is_some_and(|b| b >= limits.bearing_trend.screen_k);
        if hot_beside
            || warm
            || WHEEL_KINDS.iter().zip(values).any(|((kind, _), v)| {
                judge(limits, *kind, v, r.valid, r.speed_kmh).is_some_and(|l| l > 0)
            })
        {
            subjects.insert(key.to_string());
        }
    }
    keys.sort_unstable();
    keys.dedup();
    subjects.extend(open_subjects(tx, &keys).await?);
    for s in subjects {
        refold(tx, &s, profiles).await?;
    }
    super::vehicles::after_report(tx, d, profiles).await
}

/// The subjects among `subjects` (wheel keys or vehicle numbers) with a
/// case open: one query per few hundred.
pub(super) async fn open_subjects(
    tx: &mut Tx<'_>,
    subjects: &[&str],
) -> Result<Vec<String>, SqlError> {
    let mut open = Vec::new();
    for chunk in subjects.chunks(KEYS_PER_QUERY) {
        let marks: Vec<String> = (1..=chunk.len()).map(|i| format!("?{i}")).collect();
        let sql = format!(
            "SELECT DISTINCT subject FROM cases WHERE state = 'open' AND subject IN ({})",
            marks.join(", ")
        );
        let args: Vec<Value> = chunk.iter().map(|k| Value::from(*k)).collect();
        for row in tx.query(&sql, &args).await? {
            open.push(row.get(0)?);
        }
    }
    Ok(open)
}

/// Takes a subject for its fold, on PostgreSQL (ingest, actions,
/// rebuilds and limits loads alike): each fold of it then sees the last
/// one's commit, and their cases' rows cannot collide.
pub(super) async fn lock_subject(tx: &mut Tx<'_>, subject: &str) -> Result<(), SqlError> {
    if tx.is_postgres() {
        tx.exec("SELECT pg_advisory_xact_lock(hashtext(?1))", args![subject])
            .await?;
    }
    Ok(())
}

/// The limits of a vehicle by what the store knows of its owner and class.
pub(super) async fn limits_of<'p>(
    tx: &mut Tx<'_>,
    number: &str,
    profiles: &'p Profiles,
) -> Result<&'p Limits, SqlError> {
    let (owner, class): (Option<String>, Option<String>) = match tx
        .query_opt(
            "SELECT owner, class FROM vehicles WHERE number = ?1",
            args![number],
        )
        .await?
    {
        Some(r) => (r.get(0)?, r.get(1)?),
        None => (None, None),
    };
    Ok(profiles.for_vehicle(number, owner.as_deref(), class.as_deref()))
}

impl Store {
    /// Folds again the cases of every wheel that ever reached a limit or
    /// has a person's action, each wheel in a transaction of its own.
    pub(crate) async fn rebuild_cases(&mut self) -> Result<Rebuilt, SqlError> {
        let mut s = self.db.session().await?;
        let mut tx = s.begin_read().await?;
        let profiles = current_profiles(&mut tx, &mut self.limits).await?;
        // The lowest limit of any profile finds every wheel that may have
        // reached one.
        let mut all = vec![&profiles.default];
        all.extend(profiles.profiles.iter().map(|p| &p.limits));
        // The lowest limit of any profile (none: a bound nothing reaches).
        let lowest_of = |kind| {
            let l = all
                .iter()
                .map(|l| lowest(l, kind))
                .fold(f64::INFINITY, f64::min);
            if l.is_finite() { l } else { f64::MAX }
        };
        let mut sql = String::from(
            "SELECT wheel_key FROM wheel_readings WHERE wheel_key IS NOT NULL AND valid AND (",
        );
        let mut bounds: Vec<Value> = Vec::new();
        for (i, (kind, column)) in WHEEL_KINDS.iter().enumerate() {
            if i > 0 {
                sql.push_str(" OR ");
            }
            sql.push_str(&format!("{column} >= ?{}", i + 1));
            bounds.push(Value::Real(lowest_of(*kind)));
        }
        // A warm box may have been the start of a rise.
        let screen = all
            .iter()
            .map(|l| l.bearing_trend.screen_k)
            .fold(f64::INFINITY, f64::min);
        sql.push_str(&format!(
            " OR box_above_ambient_k >= ?{})",
            bounds.len() + 1
        ));
        bounds.push(Value::Real(screen));
        // Wheels with cases already: a rebuild by higher limits may close
        // or remove them.
        sql.push_str(
            " UNION SELECT subject FROM case_actions WHERE kind <> 'imbalance'
             UNION SELECT subject FROM cases WHERE kind <> 'imbalance' ORDER BY 1",
        );
        let column = |rows: Vec<crate::sql::Row>| -> Result<Vec<String>, SqlError> {
            rows.iter().map(|r| r.get(0)).collect()
        };
        let subjects = column(tx.query(&sql, &bounds).await?)?;
        let vehicles = column(
            tx.query(
                "SELECT vehicle_number FROM vehicle_imbalance WHERE imbalance_percent >= ?1
                 UNION SELECT subject FROM cases WHERE kind = 'imbalance'
                 UNION SELECT subject FROM case_actions WHERE kind = 'imbalance' ORDER BY 1",
                args![lowest_of(CaseKind::Imbalance)],
            )
            .await?,
        )?;
        drop(tx);
        drop(s);
        let mut done = Rebuilt::default();
        let subjects = vehicles
            .into_iter()
            .map(|v| (true, v))
            .chain(subjects.into_iter().map(|w| (false, w)));
        for (vehicle, subject) in subjects {
            let mut s = self.db.session().await?;
            let mut tx = s.begin().await?;
            let cases = if vehicle {
                super::vehicles::refold_vehicle(&mut tx, &subject, &profiles).await?
            } else {
                refold(&mut tx, &subject, &profiles).await?
            };
            tx.commit().await?;
            done.subjects += 1;
            done.cases += cases.len() as u64;
            done.open += cases.iter().filter(|c| c.is_open()).count() as u64;
        }
        Ok(done)
    }

    /// The cases, newest opened first, optionally only open ones, of one
    /// kind or of one vehicle.
    pub(crate) async fn cases(
        &mut self,
        open_only: bool,
        kind: Option<CaseKind>,
        vehicle: Option<&str>,
    ) -> Result<Vec<CaseRow>, SqlError> {
        let mut s = self.db.session().await?;
        let mut tx = s.begin_read().await?;
        let rows = tx
            .query(
                &format!(
                    "{CASE_SELECT}
                 WHERE (?1 = 0 OR state = 'open') AND (?2 = '' OR kind = ?2)
                     AND (?3 = '' OR vehicle_number = ?3)
                 ORDER BY opened_ns DESC, case_id"
                ),
                args![
                    i64::from(open_only),
                    kind.map_or("", CaseKind::as_str),
                    vehicle.unwrap_or_default()
                ],
            )
            .await?;
        rows.iter().map(case_row).collect()
    }
}

/// Every column of a case, in [`case_row`]'s order.
const CASE_SELECT: &str = "SELECT case_id, kind, subject, vehicle_number, state, level, level_name,
    acknowledged_level, opened_ns, first_exceedance_ns, last_exceedance_ns, closed_ns,
    close_reason, count_l1, count_l2, count_l3, readings, max_value, unit, predicted_level,
    predicted_ns, prediction_basis FROM cases";

/// One case by its ID.
pub(super) async fn case_by_id(
    tx: &mut Tx<'_>,
    case_id: &str,
) -> Result<Option<CaseRow>, SqlError> {
    let row = tx
        .query_opt(&format!("{CASE_SELECT} WHERE case_id = ?1"), args![case_id])
        .await?;
    row.map(|r| case_row(&r)).transpose()
}

pub(super) fn case_row(r: &Row) -> Result<CaseRow, SqlError> {
    Ok(CaseRow {
        case_id: r.get(0)?,
        kind: r.get(1)?,
        subject: r.get(2)?,
        vehicle_number: r.get(3)?,
        state: r.get(4)?,
        level: r.get(5)?,
        level_name: r.get(6)?,
        acknowledged_level: r.get(7)?,
        opened_ns: r.get(8)?,
        first_exceedance_ns: r.get(9)?,
        last_exceedance_ns: r.get(10)?,
        closed_ns: r.get(11)?,
        close_reason: r.get(12)?,
        counts: [r.get(13)?, r.get(14)?, r.get(15)?],
        readings: r.get(16)?,
        max_value: r.get(17)?,
        unit: r.get(18)?,
        predicted_level: r.get(19)?,
        predicted_ns: r.get(20)?,
        prediction_basis: r.get(21)?,
    })
}

/// One wheel's cases of every kind, folded from its readings and actions
/// and written in place of the ones stored.
pub(super) async fn refold(
    tx: &mut Tx<'_>,
    subject: &str,
    profiles: &Profiles,
) -> Result<Vec<Case>, SqlError> {
    lock_subject(tx, subject).await?;
    let rows = tx
        .query(
            "SELECT w.time_ns, w.message_id, w.site_id, w.speed_kmh, w.valid, w.vehicle_number,
                 w.peak_kn, w.box_above_ambient_k, w.qp, w.vertical_kn, o.box_above_ambient_k
             FROM wheel_readings w LEFT JOIN wheel_readings o
                 ON o.message_id = w.message_id AND o.axle_index = w.axle_index
                 AND o.time_ns = w.time_ns AND o.rail <> w.rail AND o.valid
             WHERE w.wheel_key = ?1 ORDER BY w.time_ns, w.message_id",
            args![subject],
        )
        .await?;
    let vehicle: String = match rows.first() {
        Some(r) => r.get::<Option<String>>(5)?.unwrap_or_default(),
        None => String::new(),
    };
    let limits = limits_of(tx, &vehicle, profiles).await?;
    let mut all = Vec::new();
    for (k, (kind, _)) in WHEEL_KINDS.iter().enumerate() {
        let mut judged = Vec::with_capacity(rows.len());
        for r in &rows {
            let value: Option<f64> = r.get(6 + k)?;
            let speed: Option<f64> = r.get(3)?;
            let valid: bool = r.get(4)?;
            let mut level = judge(limits, *kind, value, valid, speed);
            if *kind == CaseKind::HotBearing {
                let beside = differential(limits, value, r.get(10)?);
                level = level.map(|l| l.max(beside));
            }
            judged.push(Judged {
                time_ns: r.get(0)?,
                message_id: r.get(1)?,
                site_id: r.get(2)?,
                value,
                base: if *kind == CaseKind::WheelImpact {
                    r.get(9)?
                } else {
                    None
                },
                level,
            });
        }
        if *kind == CaseKind::HotBearing {
            super::mark_trends(&mut judged, limits);
        }
        let actions = actions(tx, *kind, subject).await?;
        let cases = fold(
            *kind,
            subject,
            &judged,
            &actions,
            limits.clean_passes_to_close,
        );
        let predictions = super::predictions(&cases, &judged, limits);
        replace(tx, *kind, subject, &vehicle, &cases, &predictions).await?;
        all.extend(cases);
    }
    Ok(all)
}

pub(super) async fn actions(
    tx: &mut Tx<'_>,
    kind: CaseKind,
    subject: &str,
) -> Result<Vec<Action>, SqlError> {
    let rows = tx
        .query(
            "SELECT time_ns, who, action, repair, comment FROM case_actions
             WHERE kind = ?1 AND subject = ?2 ORDER BY time_ns, action_id",
            args![kind.as_str(), subject],
        )
        .await?;
    let mut out = Vec::with_capacity(rows.len());
    for r in rows {
        let what: String = r.get(2)?;
        let kind = match what.as_str() {
            "acknowledge" => ActionKind::Acknowledge,
            "close" => ActionKind::Close,
            _ => ActionKind::Repair(r.get::<Option<String>>(3)?.unwrap_or(what)),
        };
        out.push(Action {
            time_ns: r.get(0)?,
            who: r.get(1)?,
            kind,
            comment: r.get(4)?,
        });
    }
    Ok(out)
}

/// The stored cases of a subject and kind replaced by `cases`. A case's
/// ID is its kind, subject and opening time: the same on every rebuild
/// of the same history and on both stores. (A late reading that opens
/// it earlier, or new limits, give it a new one.)
pub(super) async fn replace(
    tx: &mut Tx<'_>,
    kind: CaseKind,
    subject: &str,
    vehicle: &str,
    cases: &[Case],
    predictions: &[Option<(u8, i64, String)>],
) -> Result<(), SqlError> {
    tx.exec(
        "DELETE FROM case_events WHERE case_id IN
             (SELECT case_id FROM cases WHERE kind = ?1 AND subject = ?2)",
        args![kind.as_str(), subject],
    )
    .await?;
    tx.exec(
        "DELETE FROM cases WHERE kind = ?1 AND subject = ?2",
        args![kind.as_str(), subject],
    )
    .await?;
    for (c, p) in cases.iter().zip(predictions) {
        let id = format!("{}:{subject}:{}", kind.as_str(), c.opened_ns);
        tx.exec(
            "INSERT INTO cases (case_id, kind, subject, vehicle_number, state, level, level_name,
                 acknowledged_level, opened_ns, first_exceedance_ns, last_exceedance_ns, closed_ns,
                 close_reason, count_l1, count_l2, count_l3, clean_run, readings, max_value,
                 last_value, unit, predicted_level, predicted_ns, prediction_basis)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17,
                 ?18, ?19, ?20, ?21, ?22, ?23, ?24)",
            args![
                &id,
                kind.as_str(),
                subject,
                vehicle,
                if c.is_open() { "open" } else { "closed" },
                i64::from(c.level),
                c.level_name,
                c.acknowledged_level.map(i64::from),
                c.opened_ns,
                c.first_exceedance_ns,
                c.last_exceedance_ns,
                c.closed_ns,
                c.close_reason.map(|r| match r {
                    super::CloseReason::Repair => "repair",
                    super::CloseReason::CleanPasses => "clean_passes",
                    super::CloseReason::Manual => "manual",
                }),
                i64::from(c.counts[0]),
                i64::from(c.counts[1]),
                i64::from(c.counts[2]),
                i64::from(c.clean_run),
                c.readings.len() as i64,
                c.max_value,
                c.last_value,
                kind.unit(),
                p.as_ref().map(|p| i64::from(p.0)),
                p.as_ref().map(|p| p.1),
                p.as_ref().map(|p| p.2.clone()),
            ],
        )
        .await?;
        for (seq, e) in c.events.iter().enumerate() {
            tx.exec(
                "INSERT INTO case_events (case_id, seq, time_ns, what, level, who, comment)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
                args![
                    &id,
                    seq as i64,
                    e.time_ns,
                    e.what,
                    i64::from(e.level),
                    &e.who,
                    &e.comment
                ],
            )
            .await?;
        }
    }
    Ok(())
}

/// The threshold profiles loaded into a store, kept until they change.
#[derive(Debug, Clone, Default)]
pub(crate) struct LimitsCache {
    loaded_ns: Option<i64>,
    profiles: Profiles,
}

/// The store's profiles as of this transaction: the built-in limits
/// until a file is loaded (`wayside-depot limits load`). Stored text that
/// no longer parses (written by a newer build) is logged, and the
/// built-in limits are used.
pub(crate) async fn current_profiles(
    tx: &mut Tx<'_>,
    cache: &mut LimitsCache,
) -> Result<Profiles, SqlError> {
    let row = tx
        .query_opt("SELECT loaded_ns, body FROM limits WHERE id = 1", &[])
        .await?;
    let Some(row) = row else {
        *cache = LimitsCache::default();
        return Ok(cache.profiles.clone());
    };
    let loaded: i64 = row.get(0)?;
    if cache.loaded_ns != Some(loaded) {
        let body: String = row.get(1)?;
        let profiles = Profiles::parse(&body, std::path::Path::new("(the stored limits)"))
            .unwrap_or_else(|e| {
                tracing::error!(error = %crate::consumer::chain(&e), "stored limits unreadable; using the built-in ones");
                Profiles::default()
            });
        *cache = LimitsCache {
            loaded_ns: Some(loaded),
            profiles,
        };
    }
    Ok(cache.profiles.clone())
}

impl Store {
    /// Loads a limits file's text into the store, for every consumer and
    /// command, and folds every case again by it.
    pub(crate) async fn load_limits(
        &mut self,
        body: &str,
        now_ns: i64,
    ) -> Result<Rebuilt, SqlError> {
        {
            let mut s = self.db.session().await?;
            let mut tx = s.begin().await?;
            tx.exec(
                "INSERT INTO limits (id, body, loaded_ns) VALUES (1, ?1, ?2)
                 ON CONFLICT (id) DO UPDATE SET body = excluded.body, loaded_ns = excluded.loaded_ns",
                args![body, now_ns],
            )
            .await?;
            tx.commit().await?;
        }
        self.rebuild_cases().await
    }

    /// The limits text loaded into the store, if any.
    pub(crate) async fn limits_text(&mut self) -> Result<Option<String>, SqlError> {
        let mut s = self.db.session().await?;
        let mut tx = s.begin_read().await?;
        let row = tx
            .query_opt("SELECT body FROM limits WHERE id = 1", &[])
            .await?;
        row.map(|r| r.get(0)).transpose()
    }
}
