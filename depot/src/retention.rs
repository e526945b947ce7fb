//! How long the depot keeps waveform files: by the event time of their
//! pass (its first sample), not by when they arrived, so that a backlog
//! uplinked after an outage ages from when it was measured. Reports and
//! wheel readings are kept: they are small, and they are the history.

use std::time::{Duration, SystemTime, UNIX_EPOCH};

use serde::Serialize;

use crate::DepotError;
use crate::db::{Store, StoreUrl};
use crate::sql::{SqlError, args};
use crate::time::{days_from_civil, format_utc_ms};

/// How many days of waveform files to keep; at least one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WaveformRetention {
    days: u32,
}

impl WaveformRetention {
    /// `None` for 0 days: keeping nothing is not a retention, and a typo
    /// must not empty the store.
    pub fn days(days: u32) -> Option<WaveformRetention> {
        (days > 0).then_some(WaveformRetention { days })
    }

    /// The retention as a duration.
    pub fn duration(self) -> Duration {
        Duration::from_secs(u64::from(self.days) * 86_400)
    }
}

/// What a prune deleted.
#[derive(Debug, Clone, Serialize, PartialEq, Eq)]
pub struct Pruned {
    /// Waveform files deleted.
    pub waveforms: u64,
    /// Their size.
    pub bytes: u64,
    /// Files of passes before this time (UTC) were deleted.
    pub before: String,
}

impl Store {
    /// Deletes the waveform files of passes older than `keep` at `now`.
    /// Waveforms whose time is unknown (a file of no channels) are kept.
    /// On PostgreSQL a month wholly past the retention is dropped as a
    /// partition, and rows are deleted only from the month it cuts.
    pub(crate) async fn prune(
        &mut self,
        keep: WaveformRetention,
        now: SystemTime,
    ) -> Result<Pruned, SqlError> {
        let now_ns = now
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX));
        let keep_ns = i64::try_from(keep.duration().as_nanos()).unwrap_or(i64::MAX);
        let before = now_ns.saturating_sub(keep_ns);
        let pg = self.db.is_postgres();
        let mut s = self.db.session().await?;
        let mut tx = s.begin().await?;
        // One member of a group prunes at a time; the others find the
        // work done. Dropping a month waits for no more than 10 s for the
        // inserts under way, so as not to stall new ones behind it.
        if pg {
            let free: bool = tx
                .scalar("SELECT pg_try_advisory_xact_lock(?1)", args![PRUNE_LOCK])
                .await?;
            if !free {
                return Ok(Pruned {
                    waveforms: 0,
                    bytes: 0,
                    before: format_utc_ms(before),
                });
            }
            tx.batch("SET LOCAL lock_timeout = '10s'").await?;
        }
        let row = tx
            .query_opt(
                "SELECT COUNT(*), CAST(COALESCE(SUM(bytes), 0) AS BIGINT) FROM waveforms
                 WHERE pass_start_ns < ?1",
                args![before],
            )
            .await?
            .unwrap_or(crate::sql::Row(Vec::new()));
        let (waveforms, bytes): (i64, i64) = (row.get(0)?, row.get(1)?);
        if pg {
            let parts = tx
                .query(
                    "SELECT c.relname FROM pg_inherits i JOIN pg_class c ON c.oid = i.inhrelid
                     WHERE i.inhparent = 'waveforms'::regclass",
                    &[],
                )
                .await?;
            for r in parts {
                let name: String = r.get(0)?;
                if month_end_ns(&name).is_some_and(|end| end <= before) {
                    tx.batch(&format!("DROP TABLE {name}")).await?;
                    // Dropped with the table: a partition made again for
                    // a late file must be made anew.
                    crate::db::forget_months();
                }
            }
        }
        tx.exec(
            "DELETE FROM waveforms WHERE pass_start_ns < ?1",
            args![before],
        )
        .await?;
        tx.commit().await?;
        Ok(Pruned {
            waveforms: waveforms as u64,
            bytes: bytes as u64,
            before: format_utc_ms(before),
        })
    }
}

/// Any number, to serialise the prunes of a group's members.
const PRUNE_LOCK: i64 = 0x7761_7973_6964_6532;

/// The end of the month a partition named `…_y2026m12` holds, in ns.
fn month_end_ns(name: &str) -> Option<i64> {
    let (_, ym) = name.rsplit_once("_y")?;
    let (y, m) = ym.split_once('m')?;
    let (y, m): (i64, i64) = (y.parse().ok()?, m.parse().ok()?);
    let (ny, nm) = if m == 12 { (y + 1, 1) } else { (y, m + 1) };
    Some(days_from_civil(ny, nm, 1) * 86_400_000_000_000)
}

/// Deletes from the depot's store the waveform files of passes older
/// than `keep` at `now` (`wayside-depot prune`); the consumer does the
/// same hourly with `--waveform-retention-days`. SQLite reuses the freed
/// pages for new files; the file itself does not shrink.
pub fn prune_waveforms(
    store: impl Into<StoreUrl>,
    keep: WaveformRetention,
    now: SystemTime,
) -> Result<Pruned, DepotError> {
    let url = store.into();
    crate::db::with_store(&url, None, async |store| store.prune(keep, now).await)
}
