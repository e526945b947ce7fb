//! Vehicle cases: a vehicle's left/right imbalance across passes.

use super::store::{actions, replace};
use super::{Case, CaseKind, Judged, Profiles, fold};
use crate::sql::{SqlError, Tx, args};

/// A report's named vehicles' imbalance, kept, and each vehicle whose
/// imbalance reaches a limit or has a case open folded again.
pub(super) async fn after_report(
    tx: &mut Tx<'_>,
    d: &crate::db::readings::Derived,
    profiles: &Profiles,
) -> Result<(), SqlError> {
    let mut fold_again = std::collections::BTreeSet::new();
    for v in &d.vehicles {
        let (Some(number), Some((_, t)), Some(imbalance)) =
            (&v.number, &v.time, v.imbalance_percent)
        else {
            continue;
        };
        tx.exec(
            "INSERT INTO vehicle_imbalance (message_id, position, vehicle_number, site_id, time_ns,
                 imbalance_percent) VALUES (?1, ?2, ?3, ?4, ?5, ?6) ON CONFLICT DO NOTHING",
            args![&d.message_id, v.position, number, &d.site_id, *t, imbalance],
        )
        .await?;
        let limits = profiles.for_vehicle(number, v.owner.as_deref(), v.class.as_deref());
        let open: i64 = tx
            .scalar(
                "SELECT COUNT(*) FROM cases WHERE subject = ?1 AND state = 'open'",
                args![number],
            )
            .await?;
        if open > 0
            || limits
                .level(CaseKind::Imbalance, Some(imbalance))
                .is_some_and(|l| l > 0)
        {
            fold_again.insert(number.clone());
        }
    }
    for number in fold_again {
        refold_vehicle(tx, &number, profiles).await?;
    }
    Ok(())
}

/// One vehicle's imbalance cases, folded from its stored imbalances and
/// actions and written in place of the ones stored.
pub(super) async fn refold_vehicle(
    tx: &mut Tx<'_>,
    number: &str,
    profiles: &Profiles,
) -> Result<Vec<Case>, SqlError> {
    if tx.is_postgres() {
        tx.exec("SELECT pg_advisory_xact_lock(hashtext(?1))", args![number])
            .await?;
    }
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
    let limits = profiles.for_vehicle(number, owner.as_deref(), class.as_deref());
    let rows = tx
        .query(
            "SELECT time_ns, message_id, site_id, imbalance_percent FROM vehicle_imbalance
             WHERE vehicle_number = ?1 ORDER BY time_ns, message_id",
            args![number],
        )
        .await?;
    let mut judged = Vec::with_capacity(rows.len());
    for r in &rows {
        let value: Option<f64> = r.get(3)?;
        judged.push(Judged {
            time_ns: r.get(0)?,
            message_id: r.get(1)?,
            site_id: r.get(2)?,
            value,
            level: limits.level(CaseKind::Imbalance, value),
        });
    }
    let kind = CaseKind::Imbalance;
    let actions = actions(tx, kind, number).await?;
    let cases = fold(
        kind,
        number,
        &judged,
        &actions,
        limits.clean_passes_to_close,
    );
    let predictions: Vec<_> = cases
        .iter()
        .map(|c| super::predict(c, &judged, limits))
        .collect();
    replace(tx, kind, number, number, &cases, &predictions).await?;
    Ok(cases)
}
