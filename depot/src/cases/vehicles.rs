//! Vehicle cases: a vehicle's left/right imbalance across passes.

use super::store::{actions, limits_of, lock_subject, open_subjects, replace};
use super::{Case, CaseKind, Judged, Profiles, fold};
use crate::sql::{SqlError, Tx, Value, args};

/// A report's named vehicles' imbalance, kept (one statement), and each
/// vehicle whose imbalance reaches a limit or has a case open folded
/// again.
pub(super) async fn after_report(
    tx: &mut Tx<'_>,
    d: &crate::db::readings::Derived,
    profiles: &Profiles,
) -> Result<(), SqlError> {
    let mut rows: Vec<Vec<Value>> = Vec::new();
    let mut numbers: Vec<&str> = Vec::new();
    let mut fold_again = std::collections::BTreeSet::new();
    for v in &d.vehicles {
        let (Some(number), Some((_, t)), Some(imbalance)) =
            (&v.number, &v.time, v.imbalance_percent)
        else {
            continue;
        };
        rows.push(args![&d.message_id, v.position, number, &d.site_id, *t, imbalance].to_vec());
        numbers.push(number);
        let limits = profiles.for_vehicle(number, v.owner.as_deref(), v.class.as_deref());
        if limits
            .level(CaseKind::Imbalance, Some(imbalance))
            .is_some_and(|l| l > 0)
        {
            fold_again.insert(number.clone());
        }
    }
    crate::db::readings::insert_rows(
        tx,
        "INSERT INTO vehicle_imbalance (message_id, position, vehicle_number, site_id, time_ns,
             imbalance_percent) VALUES ",
        &rows,
        " ON CONFLICT DO NOTHING",
    )
    .await?;
    numbers.sort_unstable();
    numbers.dedup();
    fold_again.extend(open_subjects(tx, &numbers).await?);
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
    lock_subject(tx, number).await?;
    let limits = limits_of(tx, number, profiles).await?;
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
            base: None,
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
    let predictions = super::predictions(&cases, &judged, limits);
    replace(tx, kind, number, number, &cases, &predictions).await?;
    Ok(cases)
}
