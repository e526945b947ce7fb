//! The depot database summarised per site (`wayside-depot report`).

use serde::Serialize;

use crate::DepotError;
use crate::db::StoreUrl;
use crate::sql::{SqlError, Tx, Value, args};

/// One train as the depot received it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TrainRow {
    pub pass_id: String,
    pub message_id: String,
    pub start_time: Option<String>,
    pub train_number: Option<String>,
    pub axle_count: i64,
    pub speed_kmh: Option<f64>,
    pub mass_t: Option<f64>,
    pub alarms: i64,
}

/// What the depot holds for one site.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SiteSummary {
    pub site_id: String,
    pub passes: i64,
    /// Distinct passes (a pass reported under two message IDs would show here).
    pub distinct_passes: i64,
    pub alarms: i64,
    /// Alarms by level name.
    pub alarms_by_level: Vec<(String, i64)>,
    /// `online` or `offline` (the newest health or status message).
    pub status: Option<String>,
    /// Why offline: `shutdown` or `connection_lost` (the last will).
    pub status_reason: Option<String>,
    pub status_time: Option<String>,
    pub outbox_pending: Option<i64>,
    pub latest_trains: Vec<TrainRow>,
}

/// The depot database summarised.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct DepotReport {
    pub sites: Vec<SiteSummary>,
    /// Messages received again (same message ID), by kind.
    pub duplicates: Vec<(String, i64)>,
    /// Rejected messages by reason.
    pub rejected: Vec<(String, i64)>,
}

/// Summarises a depot's store (read-only), with the `latest` newest
/// trains per site.
pub fn report(store: impl Into<StoreUrl>, latest: usize) -> Result<DepotReport, DepotError> {
    let url = store.into();
    crate::db::with_store(&url, Some(1), async |store| {
        let mut s = store.db.session().await?;
        let mut tx = s.begin_read().await?;
        summarise(&mut tx, latest).await
    })
}

async fn pairs(tx: &mut Tx<'_>, sql: &str, args: &[Value]) -> Result<Vec<(String, i64)>, SqlError> {
    let rows = tx.query(sql, args).await?;
    rows.iter().map(|r| Ok((r.get(0)?, r.get(1)?))).collect()
}

async fn summarise(tx: &mut Tx<'_>, latest: usize) -> Result<DepotReport, SqlError> {
    let mut sites = Vec::new();
    let ids = tx
        .query(
            "SELECT site_id FROM messages GROUP BY site_id
             UNION SELECT site_id FROM site_status ORDER BY 1",
            &[],
        )
        .await?;
    for row in ids {
        let site: String = row.get(0)?;
        sites.push(site_summary(tx, site, latest).await?);
    }
    let duplicates = pairs(
        tx,
        "SELECT substr(name, 12), value FROM counters WHERE name LIKE 'duplicates.%' ORDER BY name",
        &[],
    )
    .await?;
    let rejected = pairs(
        tx,
        "SELECT reason, COUNT(*) FROM rejects GROUP BY reason ORDER BY reason",
        &[],
    )
    .await?;
    Ok(DepotReport {
        sites,
        duplicates,
        rejected,
    })
}

async fn site_summary(
    tx: &mut Tx<'_>,
    site: String,
    latest: usize,
) -> Result<SiteSummary, SqlError> {
    let passes = tx
        .scalar(
            "SELECT COUNT(*) FROM passes WHERE site_id = ?1",
            args![&site],
        )
        .await?;
    let distinct_passes = tx
        .scalar(
            "SELECT COUNT(DISTINCT pass_id) FROM passes WHERE site_id = ?1",
            args![&site],
        )
        .await?;
    let alarms = tx
        .scalar(
            "SELECT COUNT(*) FROM alarms WHERE site_id = ?1",
            args![&site],
        )
        .await?;
    let alarms_by_level = pairs(
        tx,
        "SELECT level_name, COUNT(*) FROM alarms WHERE site_id = ?1
         GROUP BY level, level_name ORDER BY level",
        args![&site],
    )
    .await?;
    let status = tx
        .query_opt(
            "SELECT status, reason, time, outbox_pending FROM site_status WHERE site_id = ?1",
            args![&site],
        )
        .await?;
    let rows = tx
        .query(
            "SELECT p.pass_id, p.message_id, p.start_time, p.train_number, p.axle_count, p.speed_kmh, p.mass_t,
                    (SELECT COUNT(*) FROM alarms a WHERE a.pass_id = p.pass_id)
             FROM passes p WHERE p.site_id = ?1
             ORDER BY p.start_time DESC NULLS LAST, p.received_ns DESC LIMIT ?2",
            args![&site, latest as i64],
        )
        .await?;
    let latest_trains = rows
        .iter()
        .map(|r| {
            Ok(TrainRow {
                pass_id: r.get(0)?,
                message_id: r.get(1)?,
                start_time: r.get(2)?,
                train_number: r.get(3)?,
                axle_count: r.get(4)?,
                speed_kmh: r.get(5)?,
                mass_t: r.get(6)?,
                alarms: r.get(7)?,
            })
        })
        .collect::<Result<Vec<_>, SqlError>>()?;
    let (status, status_reason, status_time, outbox_pending) = match status {
        Some(r) => (Some(r.get(0)?), r.get(1)?, Some(r.get(2)?), r.get(3)?),
        None => (None, None, None, None),
    };
    Ok(SiteSummary {
        site_id: site,
        passes,
        distinct_passes,
        alarms,
        alarms_by_level,
        status,
        status_reason,
        status_time,
        outbox_pending,
        latest_trains,
    })
}

/// The report as text, for `wayside-depot report`.
pub fn report_text(r: &DepotReport) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    if r.sites.is_empty() {
        out.push_str("no messages received yet\n");
    }
    for s in &r.sites {
        let levels: Vec<String> = s
            .alarms_by_level
            .iter()
            .map(|(l, n)| format!("{n} {l}"))
            .collect();
        let _ = writeln!(
            out,
            "site {}: {} passes, {} alarms{}",
            s.site_id,
            s.passes,
            s.alarms,
            if levels.is_empty() {
                String::new()
            } else {
                format!(" ({})", levels.join(", "))
            }
        );
        if s.distinct_passes != s.passes {
            let _ = writeln!(
                out,
                "  WARNING: {} reports for {} distinct passes",
                s.passes, s.distinct_passes
            );
        }
        if let (Some(st), Some(t)) = (&s.status, &s.status_time) {
            let _ = write!(out, "  status: {st}");
            if let Some(why) = &s.status_reason
                && st == "offline"
            {
                let _ = write!(out, " ({})", why.replace('_', " "));
            }
            let _ = write!(out, " as of {t}");
            if let Some(p) = s.outbox_pending {
                let _ = write!(out, ", {p} messages waiting at the site");
            }
            out.push('\n');
        }
        if !s.latest_trains.is_empty() {
            let _ = writeln!(
                out,
                "  {:<27}  {:<8}  {:>5}  {:>7}  {:>8}  {:>6}",
                "start", "train", "axles", "km/h", "mass t", "alarms"
            );
            for t in &s.latest_trains {
                let _ = writeln!(
                    out,
                    "  {:<27}  {:<8}  {:>5}  {:>7.1}  {:>8.2}  {:>6}",
                    t.start_time.as_deref().unwrap_or("?"),
                    t.train_number.as_deref().unwrap_or("-"),
                    t.axle_count,
                    t.speed_kmh.unwrap_or(f64::NAN),
                    t.mass_t.unwrap_or(f64::NAN),
                    t.alarms
                );
            }
        }
    }
    let dup: i64 = r.duplicates.iter().map(|d| d.1).sum();
    if dup > 0 {
        let parts: Vec<String> = r
            .duplicates
            .iter()
            .map(|(k, n)| format!("{n} {k}"))
            .collect();
        let _ = writeln!(
            out,
            "duplicates received and ignored: {dup} ({})",
            parts.join(", ")
        );
    }
    let rej: i64 = r.rejected.iter().map(|d| d.1).sum();
    if rej > 0 {
        let parts: Vec<String> = r.rejected.iter().map(|(k, n)| format!("{n} {k}")).collect();
        let _ = writeln!(out, "rejected: {rej} ({})", parts.join(", "));
    }
    out
}
