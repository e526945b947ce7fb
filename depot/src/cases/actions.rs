//! People's actions on cases: acknowledge, close, repair.

use super::store::{case_by_id, current_profiles, refold};
use super::vehicles::refold_vehicle;
use super::{ActionKind, CaseKind, CaseRow};
use crate::db::Store;
use crate::sql::{SqlError, args};

/// A person's action on a case, as the command gives it.
#[derive(Debug, Clone, PartialEq)]
pub struct Act {
    pub case_id: String,
    pub who: String,
    pub kind: ActionKind,
    pub comment: Option<String>,
    pub time_ns: i64,
    pub recorded_ns: i64,
}

/// Why an action was not taken.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ActError {
    #[error("no case {0:?}")]
    NoSuchCase(String),
    #[error("case {0} is closed")]
    Closed(String),
    #[error("case {case}: {when} is before it opened ({opened}) or in the future")]
    Time {
        case: String,
        when: String,
        opened: String,
    },
    #[error("case {case}: a {repair} does not end a {kind} case")]
    RepairDoesNotApply {
        case: String,
        repair: String,
        kind: String,
    },
    #[error(transparent)]
    Depot(#[from] crate::DepotError),
}

/// How far ahead of the depot's clock an action may be dated.
const CLOCK_SKEW_NS: i64 = 300_000_000_000;

/// The kinds of case a repair ends: a wheel's tread and load by a wheel
/// or wheelset, its box by a bearing or wheelset.
fn repaired(repair: &str) -> &'static [CaseKind] {
    match repair {
        "bearing_change" => &[CaseKind::HotBearing],
        "load_corrected" => &[CaseKind::Imbalance, CaseKind::Overload],
        "wheelset_change" => &[
            CaseKind::WheelImpact,
            CaseKind::HighQp,
            CaseKind::Overload,
            CaseKind::HotBearing,
        ],
        _ => &[CaseKind::WheelImpact, CaseKind::HighQp, CaseKind::Overload],
    }
}

impl Store {
    /// Records a person's action on an open case and folds its wheel
    /// again, in one transaction; the case as it is after.
    pub(crate) async fn act(&mut self, a: &Act) -> Result<Result<CaseRow, ActError>, SqlError> {
        let mut s = self.db.session().await?;
        let mut tx = s.begin().await?;
        let profiles = current_profiles(&mut tx, &mut self.limits).await?;
        let Some(row) = tx
            .query_opt(
                "SELECT kind, subject, state, opened_ns FROM cases WHERE case_id = ?1",
                args![&a.case_id],
            )
            .await?
        else {
            return Ok(Err(ActError::NoSuchCase(a.case_id.clone())));
        };
        let (kind, subject, state, opened): (String, String, String, i64) =
            (row.get(0)?, row.get(1)?, row.get(2)?, row.get(3)?);
        if state != "open" {
            return Ok(Err(ActError::Closed(a.case_id.clone())));
        }
        // An action dated before the case would act on another one; one
        // dated ahead would swallow readings still to come.
        if a.time_ns < opened || a.time_ns > a.recorded_ns.saturating_add(CLOCK_SKEW_NS) {
            return Ok(Err(ActError::Time {
                case: a.case_id.clone(),
                when: crate::time::format_utc_ms(a.time_ns),
                opened: crate::time::format_utc_ms(opened),
            }));
        }
        if let ActionKind::Repair(r) = &a.kind
            && !repaired(r).iter().any(|k| k.as_str() == kind)
        {
            return Ok(Err(ActError::RepairDoesNotApply {
                case: a.case_id.clone(),
                repair: r.clone(),
                kind,
            }));
        }
        let (action, repair, kinds): (&str, Option<&str>, Vec<String>) = match &a.kind {
            ActionKind::Acknowledge => ("acknowledge", None, vec![kind.clone()]),
            ActionKind::Close => ("close", None, vec![kind.clone()]),
            ActionKind::Repair(r) => (
                "repair",
                Some(r.as_str()),
                repaired(r).iter().map(|k| k.as_str().to_string()).collect(),
            ),
        };
        for k in kinds {
            tx.exec(
                "INSERT INTO case_actions (action_id, kind, subject, time_ns, recorded_ns, who,
                     action, repair, comment)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9) ON CONFLICT DO NOTHING",
                args![
                    format!("{k}:{subject}:{}:{action}:{}", a.time_ns, a.who),
                    &k,
                    &subject,
                    a.time_ns,
                    a.recorded_ns,
                    &a.who,
                    action,
                    repair,
                    &a.comment,
                ],
            )
            .await?;
        }
        if kind == CaseKind::Imbalance.as_str() {
            refold_vehicle(&mut tx, &subject, &profiles).await?;
        } else {
            refold(&mut tx, &subject, &profiles).await?;
        }
        // The case keeps its ID (its opening does not move).
        let after = case_by_id(&mut tx, &a.case_id).await?;
        tx.commit().await?;
        match after {
            Some(c) => Ok(Ok(c)),
            None => Ok(Err(ActError::NoSuchCase(a.case_id.clone()))),
        }
    }
}
