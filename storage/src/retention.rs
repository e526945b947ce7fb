//! Retention: passes older than `retention_days`, and above
//! `max_database_mb` first the oldest pass traces and then the oldest passes,
//! are deleted. A pass with a row in the outbox (its train report or one of
//! its alarms, still waiting for the broker's acknowledgement) is never
//! touched, nor is a pass still open (its train report is not written yet)
//! unless it is past the age limit.

use rusqlite::{Connection, params};
use serde::Serialize;

use crate::db::{StorageError, Store, live_bytes};

/// What one retention run did.
#[derive(Debug, Default, Clone, PartialEq, Eq, Serialize)]
pub struct RetentionOutcome {
    pub passes_deleted_by_age: u64,
    pub passes_deleted_by_size: u64,
    pub traces_deleted: u64,
    pub raw_windows_deleted: u64,
    pub health_rows_deleted: u64,
    /// Passes past a limit that were kept because they wait for uplink.
    pub kept_waiting_for_uplink: u64,
    pub bytes_before: u64,
    pub bytes_after: u64,
    /// Bytes of the database file (and its WAL) after the run.
    pub file_bytes_after: u64,
}

impl RetentionOutcome {
    pub fn deleted_anything(&self) -> bool {
        self.passes_deleted_by_age
            + self.passes_deleted_by_size
            + self.traces_deleted
            + self.health_rows_deleted
            > 0
    }
}

/// A pass no outbox row refers to.
const NOT_WAITING: &str = "NOT EXISTS (SELECT 1 FROM outbox o WHERE o.pass_id = p.pass_id)";
/// The pass's age: the later of its source time and the time it was stored
/// (a wrong source clock must not make fresh passes look old).
const PASS_TIME: &str = "MAX(COALESCE(p.start_ns, p.stored_ns), p.stored_ns)";

/// Passes deleted per transaction (short transactions keep the writer responsive).
const BATCH: i64 = 50;
/// Above the size limit, retention deletes down to this fraction of it.
const SIZE_TARGET: f64 = 0.9;

fn delete_passes(conn: &mut Connection, ids: &[String]) -> rusqlite::Result<u64> {
    let tx = conn.transaction()?;
    let mut windows = 0;
    for id in ids {
        windows += tx.execute("DELETE FROM raw_windows WHERE pass_id = ?1", [id])? as u64;
        tx.execute("DELETE FROM pass_traces WHERE pass_id = ?1", [id])?;
        tx.execute("DELETE FROM alarms WHERE pass_id = ?1", [id])?;
        tx.execute("DELETE FROM wheels WHERE pass_id = ?1", [id])?;
        tx.execute("DELETE FROM axles WHERE pass_id = ?1", [id])?;
        tx.execute("DELETE FROM vehicles WHERE pass_id = ?1", [id])?;
        tx.execute("DELETE FROM passes WHERE pass_id = ?1", [id])?;
    }
    tx.commit()?;
    Ok(windows)
}

fn ids(conn: &Connection, sql: &str, p: impl rusqlite::Params) -> rusqlite::Result<Vec<String>> {
    let mut st = conn.prepare(sql)?;
    st.query_map(p, |r| r.get(0))?.collect()
}

fn file_bytes(store: &Store) -> u64 {
    let p = store.path();
    let mut wal = p.as_os_str().to_os_string();
    wal.push("-wal");
    [p.to_path_buf(), wal.into()]
        .iter()
        .filter_map(|f| std::fs::metadata(f).ok())
        .map(|m| m.len())
        .sum()
}

impl Store {
    /// Applies retention as of `now_ns` (wall clock).
    pub fn apply_retention(&mut self, now_ns: i64) -> Result<RetentionOutcome, StorageError> {
        let path = self.path().to_path_buf();
        let sq = move |source| StorageError::Sqlite {
            path: path.clone(),
            source,
        };
        let days = self.site().storage.retention_days as i64;
        let limit = self.site().storage.max_database_bytes;
        let cutoff = now_ns.saturating_sub(days * 86_400 * 1_000_000_000);
        let mut out = RetentionOutcome::default();
        let conn = self.conn();
        out.bytes_before = live_bytes(conn).map_err(&sq)?;

        // By age.
        loop {
            let batch = ids(
                conn,
                &format!(
                    "SELECT p.pass_id FROM passes p WHERE {PASS_TIME} < ?1 AND {NOT_WAITING}
                     ORDER BY {PASS_TIME} LIMIT ?2"
                ),
                params![cutoff, BATCH],
            )
            .map_err(&sq)?;
            if batch.is_empty() {
                break;
            }
            out.raw_windows_deleted += delete_passes(conn, &batch).map_err(&sq)?;
            out.passes_deleted_by_age += batch.len() as u64;
        }
        let mut kept: u64 = conn
            .query_row(
                &format!("SELECT COUNT(*) FROM passes p WHERE {PASS_TIME} < ?1"),
                [cutoff],
                |r| r.get::<_, i64>(0),
            )
            .map_err(&sq)? as u64;
        out.health_rows_deleted += conn
            .execute("DELETE FROM channel_health WHERE t_ns < ?1", [cutoff])
            .map_err(&sq)? as u64;
        out.health_rows_deleted += conn
            .execute("DELETE FROM health_events WHERE t_ns < ?1", [cutoff])
            .map_err(&sq)? as u64;

        // By size: traces first (a convenience for plots), then whole passes.
        let target = (limit as f64 * SIZE_TARGET) as u64;
        if live_bytes(conn).map_err(&sq)? > limit {
            while live_bytes(conn).map_err(&sq)? > target {
                let n = conn
                    .execute(
                        &format!(
                            "DELETE FROM pass_traces WHERE pass_id IN (
                               SELECT p.pass_id FROM passes p
                               WHERE p.status = 'complete' AND {NOT_WAITING}
                                 AND EXISTS (SELECT 1 FROM pass_traces t WHERE t.pass_id = p.pass_id)
                               ORDER BY {PASS_TIME} LIMIT ?1)"
                        ),
                        [BATCH],
                    )
                    .map_err(&sq)?;
                if n == 0 {
                    break;
                }
                out.traces_deleted += n as u64;
            }
            let mut newest_deleted: Option<i64> = None;
            while live_bytes(conn).map_err(&sq)? > target {
                let batch: Vec<(String, i64)> = {
                    let mut st = conn
                        .prepare(&format!(
                            "SELECT p.pass_id, {PASS_TIME} FROM passes p
                             WHERE p.status = 'complete' AND {NOT_WAITING}
                             ORDER BY {PASS_TIME} LIMIT ?1"
                        ))
                        .map_err(&sq)?;
                    st.query_map([BATCH.min(10)], |r| Ok((r.get(0)?, r.get(1)?)))
                        .map_err(&sq)?
                        .collect::<Result<_, _>>()
                        .map_err(&sq)?
                };
                if batch.is_empty() {
                    break;
                }
                newest_deleted = batch.iter().map(|b| b.1).max().max(newest_deleted);
                let ids: Vec<String> = batch.into_iter().map(|b| b.0).collect();
                out.raw_windows_deleted += delete_passes(conn, &ids).map_err(&sq)?;
                out.passes_deleted_by_size += ids.len() as u64;
            }
            if let Some(t) = newest_deleted {
                out.health_rows_deleted += conn
                    .execute("DELETE FROM channel_health WHERE t_ns < ?1", [t])
                    .map_err(&sq)? as u64;
            }
            if live_bytes(conn).map_err(&sq)? > limit {
                let waiting = conn
                    .query_row(
                        &format!("SELECT COUNT(*) FROM passes p WHERE NOT ({NOT_WAITING})"),
                        [],
                        |r| r.get::<_, i64>(0),
                    )
                    .map_err(&sq)? as u64;
                kept = kept.max(waiting);
            }
        }
        out.kept_waiting_for_uplink = kept;
        if out.deleted_anything() {
            // Hand the freed pages back to the file system (new databases use
            // incremental auto-vacuum; on older ones this does nothing), and
            // fold the WAL back so that the file shrinks now.
            conn.execute_batch("PRAGMA incremental_vacuum;")
                .map_err(&sq)?;
            let _ = conn.query_row("PRAGMA wal_checkpoint(TRUNCATE)", [], |_| Ok(()));
        }
        out.bytes_after = live_bytes(conn).map_err(&sq)?;
        out.file_bytes_after = file_bytes(self);
        Ok(out)
    }
}
