//! The depot's store: its schema (versioned migrations), and storing an
//! accepted message with everything derived from it in one transaction,
//! idempotent on the message ID, on SQLite or PostgreSQL.

mod migrations;
mod pg_schema;
pub(crate) mod readings;
#[cfg(test)]
mod tests;
mod url;

use std::path::Path;
use std::time::Duration;

use wayside_messages::{Checked, MessageKind, Rejection, Waveform};

use crate::DepotError;
use crate::sql::{Db, SqlError, Tx, args};
use readings::ReportError;

pub(crate) use pg_schema::forget_months;
pub use url::{StoreUrl, StoreUrlError};

fn now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0)
}

/// Connections a consumer's pool keeps: it stores one message at a time,
/// and prunes between messages, so a few are plenty.
const POOL_SIZE: usize = 4;

/// An open store and where it is.
#[derive(Debug)]
pub(crate) struct Store {
    pub(crate) url: StoreUrl,
    pub(crate) db: Db,
    /// The threshold profiles the store holds, as last read.
    pub(crate) limits: crate::cases::LimitsCache,
}

impl Store {
    pub(crate) fn error(&self, source: SqlError) -> DepotError {
        DepotError::Db {
            store: self.url.to_string(),
            source,
        }
    }

    /// Opens the store for a consumer (or a prune): creates or upgrades
    /// its schema. PostgreSQL is waited for while it is not reachable
    /// yet, up to `wait`, so that a depot may start before its server.
    pub(crate) async fn open(url: &StoreUrl, wait: Duration) -> Result<Store, DepotError> {
        match url {
            StoreUrl::Sqlite(path) => {
                let mut conn = open_sqlite(path, false)?;
                migrations::migrate(&mut conn)
                    .await
                    .map_err(|source| DepotError::Db {
                        store: url.to_string(),
                        source,
                    })?;
                Ok(Store {
                    url: url.clone(),
                    db: Db::Lite(conn),
                    limits: Default::default(),
                })
            }
            StoreUrl::Postgres(u) => {
                let pool = crate::sql::pg_connect(u, POOL_SIZE).map_err(|source| {
                    DepotError::PgConfig {
                        store: url.to_string(),
                        source,
                    }
                })?;
                let mut store = Store {
                    url: url.clone(),
                    db: Db::Pg(pool),
                    limits: Default::default(),
                };
                let deadline = tokio::time::Instant::now() + wait;
                loop {
                    match store.migrate_pg().await {
                        Ok(found) if found > pg_schema::VERSION => {
                            return Err(DepotError::TooNew {
                                store: url.to_string(),
                                found,
                                known: pg_schema::VERSION,
                            });
                        }
                        Ok(_) => return Ok(store),
                        Err(e) if e.is_transient() && tokio::time::Instant::now() < deadline => {
                            tracing::warn!(store = %url, error = %crate::consumer::chain(&e), "store not reachable yet");
                            tokio::time::sleep(Duration::from_millis(500)).await;
                        }
                        Err(e) => return Err(store.error(e)),
                    }
                }
            }
        }
    }

    /// The version found before migrating.
    async fn migrate_pg(&mut self) -> Result<i64, SqlError> {
        let mut s = self.db.session().await?;
        let mut tx = s.begin().await?;
        let found = pg_schema::migrate(&mut tx).await?;
        tx.commit().await?;
        Ok(found)
    }

    /// Opens the store for a query that needs the tables of schema
    /// `version`: a store no consumer of this build has opened yet is
    /// refused with what to do, not with "no such table".
    pub(crate) async fn open_for_reading(
        url: &StoreUrl,
        version: i64,
    ) -> Result<Store, DepotError> {
        let mut store = match url {
            StoreUrl::Sqlite(path) => Store {
                url: url.clone(),
                db: Db::Lite(open_sqlite(path, true)?),
                limits: Default::default(),
            },
            StoreUrl::Postgres(u) => Store {
                url: url.clone(),
                db: Db::Pg(crate::sql::pg_connect(u, 1).map_err(|source| {
                    DepotError::PgConfig {
                        store: url.to_string(),
                        source,
                    }
                })?),
                limits: Default::default(),
            },
        };
        let found = store.version().await.map_err(|e| store.error(e))?;
        if found < version {
            return Err(DepotError::TooOld {
                store: url.to_string(),
                found,
                needed: version,
            });
        }
        Ok(store)
    }

    async fn version(&mut self) -> Result<i64, SqlError> {
        let pg = self.db.is_postgres();
        let mut s = self.db.session().await?;
        let mut tx = s.begin_read().await?;
        if pg {
            pg_schema::version(&mut tx).await
        } else {
            tx.scalar("PRAGMA user_version", &[]).await
        }
    }
}

/// Opens a SQLite file: read-only as it is, or for writing in WAL mode
/// with every commit on disk before it returns.
fn open_sqlite(path: &Path, read_only: bool) -> Result<rusqlite::Connection, DepotError> {
    let store = || StoreUrl::Sqlite(path.to_path_buf()).to_string();
    let db = |source: rusqlite::Error| DepotError::Db {
        store: store(),
        source: source.into(),
    };
    let conn = if read_only {
        if !path.exists() {
            return Err(db(rusqlite::Error::SqliteFailure(
                rusqlite::ffi::Error::new(rusqlite::ffi::SQLITE_CANTOPEN),
                Some("no such database file".into()),
            )));
        }
        rusqlite::Connection::open_with_flags(path, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
    } else {
        rusqlite::Connection::open(path)
    }
    .map_err(db)?;
    conn.busy_timeout(Duration::from_secs(5)).map_err(db)?;
    if read_only {
        return Ok(conn);
    }
    let version: i64 = conn
        .query_row("PRAGMA user_version", [], |r| r.get(0))
        .map_err(db)?;
    if version > migrations::VERSION {
        return Err(DepotError::TooNew {
            store: store(),
            found: version,
            known: migrations::VERSION,
        });
    }
    let mode: String = conn
        .pragma_update_and_check(None, "journal_mode", "WAL", |r| r.get(0))
        .map_err(db)?;
    if !mode.eq_ignore_ascii_case("wal") {
        return Err(DepotError::NotWal {
            store: store(),
            got: mode,
        });
    }
    // FULL: a message is acknowledged to the broker only after its commit
    // is on disk, so a power cut cannot lose an acknowledged message.
    conn.pragma_update(None, "synchronous", "FULL")
        .map_err(db)?;
    Ok(conn)
}

/// What storing a message did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Stored {
    New,
    Duplicate,
}

async fn bump(tx: &mut Tx<'_>, name: &str) -> Result<(), SqlError> {
    tx.exec(
        "INSERT INTO counters (name, value) VALUES (?1, 1)
         ON CONFLICT (name) DO UPDATE SET value = counters.value + 1",
        args![name],
    )
    .await?;
    Ok(())
}

/// The event time a waveform is kept by: its earliest first sample (the
/// site's clock, like the report's times), `None` for a file of no
/// channels.
pub(crate) fn first_sample_ns(w: &Waveform) -> Option<i64> {
    w.channels.iter().map(|c| c.t0_ns).min()
}

/// Why a checked message was not stored.
#[derive(Debug, thiserror::Error)]
pub(crate) enum StoreError {
    /// The store failed: the message may be delivered again.
    #[error(transparent)]
    Db(#[from] SqlError),
    /// The message contradicts itself: it is rejected as invalid.
    #[error(transparent)]
    Report(#[from] ReportError),
}

impl Store {
    /// The server's name for the partition cache (PostgreSQL only).
    fn server(&self) -> String {
        self.url.to_string()
    }

    /// Makes the month partitions the rows at `times` go to.
    async fn partitions(&mut self, table: &str, times: &[i64]) -> Result<(), SqlError> {
        if !self.db.is_postgres() {
            return Ok(());
        }
        let server = self.server();
        let mut months: Vec<i64> = times
            .iter()
            .map(|t| pg_schema::month_bounds(*t).0)
            .collect();
        months.sort_unstable();
        months.dedup();
        let mut s = self.db.session().await?;
        for m in months {
            pg_schema::ensure_month(&mut s, &server, table, m).await?;
        }
        Ok(())
    }

    /// Stores a checked waveform file as received (`payload`), once per
    /// message ID, dated by its first sample for retention.
    pub(crate) async fn store_waveform(
        &mut self,
        w: &Waveform,
        payload: &[u8],
    ) -> Result<Stored, SqlError> {
        let start = first_sample_ns(w);
        self.partitions("waveforms", start.as_slice()).await?;
        let mut s = self.db.session().await?;
        let mut tx = s.begin().await?;
        let n = tx
            .exec(
                "INSERT INTO waveform_ids (message_id) VALUES (?1) ON CONFLICT DO NOTHING",
                args![&w.message_id],
            )
            .await?;
        if n == 0 {
            bump(&mut tx, "duplicates.waveform").await?;
            tx.commit().await?;
            return Ok(Stored::Duplicate);
        }
        tx.exec(
            "INSERT INTO waveforms (message_id, site_id, pass_id, received_ns, channels, bytes,
                 payload, pass_start_ns)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
            args![
                &w.message_id,
                &w.site_id,
                &w.pass_id,
                now_ns(),
                w.channels.len() as i64,
                payload.len() as i64,
                payload,
                start,
            ],
        )
        .await?;
        tx.commit().await?;
        Ok(Stored::New)
    }

    /// Stores a checked message and everything derived from it (a train
    /// report's vehicles and wheel readings) in one transaction, once per
    /// message ID.
    pub(crate) async fn store(
        &mut self,
        topic: &str,
        a: &Checked,
        payload: &str,
    ) -> Result<Stored, StoreError> {
        let m = &a.message;
        let id = m["message_id"].as_str().unwrap_or_default();
        // Derived before the transaction: a report refused here leaves no
        // trace but its reject.
        let derived = match a.kind {
            MessageKind::TrainReport => Some(readings::derive(m)?),
            _ => None,
        };
        if let Some(d) = &derived {
            let times: Vec<i64> = d.readings.iter().map(|r| r.time_ns).collect();
            self.partitions("wheel_readings", &times).await?;
        }
        let now = now_ns();
        let limits = &mut self.limits;
        let mut s = self.db.session().await.map_err(StoreError::Db)?;
        let mut tx = s.begin().await?;
        let n = tx
            .exec(
                "INSERT INTO messages (message_id, site_id, kind, topic, received_ns, payload)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6) ON CONFLICT DO NOTHING",
                args![id, &a.site_id, a.kind.as_str(), topic, now, payload],
            )
            .await?;
        if n == 0 {
            bump(&mut tx, &format!("duplicates.{}", a.kind.as_str())).await?;
            // A site sends its health snapshot again on each new
            // connection under the same ID, stamped with that connection:
            // the copy still says the site is up on it.
            if matches!(a.kind, MessageKind::Health | MessageKind::Status) {
                upsert_status(&mut tx, id, a, now).await?;
            }
            tx.commit().await?;
            return Ok(Stored::Duplicate);
        }
        match a.kind {
            MessageKind::TrainReport => {
                insert_pass(&mut tx, id, a, now).await?;
                if let Some(d) = &derived {
                    readings::insert(&mut tx, d).await?;
                    fold_cases(&mut tx, d, limits).await?;
                }
            }
            MessageKind::Alarm => insert_alarm(&mut tx, id, a, now).await?,
            MessageKind::Health | MessageKind::Status => {
                upsert_status(&mut tx, id, a, now).await?;
            }
        }
        tx.commit().await?;
        Ok(Stored::New)
    }

    /// Keeps a rejected message's reason (not the message).
    pub(crate) async fn record_reject(
        &mut self,
        topic: &str,
        r: &Rejection,
        bytes: usize,
    ) -> Result<(), SqlError> {
        // Keep the detail short: it may quote a hostile payload.
        let detail: String = r.detail.chars().take(300).collect();
        let mut s = self.db.session().await?;
        let mut tx = s.begin().await?;
        tx.exec(
            "INSERT INTO rejects (received_ns, topic, reason, detail, bytes) VALUES (?1, ?2, ?3, ?4, ?5)",
            args![now_ns(), topic, r.reason, detail, bytes as i64],
        )
        .await?;
        tx.commit().await
    }
}

async fn insert_alarm(tx: &mut Tx<'_>, id: &str, a: &Checked, now: i64) -> Result<(), SqlError> {
    let m = &a.message;
    let s = |k: &str| m[k].as_str().map(str::to_string);
    let f = |k: &str| m[k].as_f64();
    let i = |k: &str| m[k].as_i64();
    tx.exec(
        "INSERT INTO alarms (message_id, site_id, pass_id, received_ns, time, kind, level, level_name,
             axle_index, vehicle_index, rail, side, value, limit_value, unit, train_number)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16)",
        args![
            id,
            &a.site_id,
            s("pass_id"),
            now,
            s("time"),
            s("kind"),
            i("level"),
            s("level_name"),
            i("axle_index"),
            i("vehicle_index"),
            s("rail"),
            s("side"),
            f("value"),
            f("limit"),
            s("unit"),
            m["train"]["train_number"].as_str(),
        ],
    )
    .await?;
    Ok(())
}

/// A site's status is its newest health or status message by event time:
/// by the connection it was sent on (`connection_opened`), the last will
/// after everything else of its connection, then its time. Two messages
/// of which one does not say its connection (a version 1 site) keep
/// arrival order.
async fn upsert_status(tx: &mut Tx<'_>, id: &str, a: &Checked, now: i64) -> Result<(), SqlError> {
    let m = &a.message;
    let s = |k: &str| m[k].as_str().map(str::to_string);
    let time_ns = m["time"].as_str().and_then(crate::time::parse_utc_ns);
    let will = m["reason"].as_str() == Some("connection_lost");
    let opened = match m["connection_opened"].as_str() {
        Some(t) => crate::time::parse_utc_ns(t),
        // A version 1 will is dated by the connection it guards.
        None if will => time_ns,
        None => None,
    };
    tx.exec(
        "INSERT INTO site_status (site_id, status, reason, time, outbox_pending, message_id,
             received_ns, time_ns, connection_opened_ns, last_of_connection)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)
         ON CONFLICT (site_id) DO UPDATE SET status = excluded.status, reason = excluded.reason,
             time = excluded.time, outbox_pending = excluded.outbox_pending,
             message_id = excluded.message_id, received_ns = excluded.received_ns,
             time_ns = excluded.time_ns, connection_opened_ns = excluded.connection_opened_ns,
             last_of_connection = excluded.last_of_connection
         WHERE excluded.connection_opened_ns IS NULL OR site_status.connection_opened_ns IS NULL
             OR excluded.time_ns IS NULL OR site_status.time_ns IS NULL
             OR (excluded.connection_opened_ns, excluded.last_of_connection, excluded.time_ns,
                 excluded.message_id)
                > (site_status.connection_opened_ns, site_status.last_of_connection,
                   site_status.time_ns, site_status.message_id)",
        args![
            &a.site_id,
            s("status"),
            s("reason"),
            s("time"),
            m["outbox_pending"].as_i64(),
            id,
            now,
            time_ns,
            opened,
            will,
        ],
    )
    .await?;
    Ok(())
}

/// The report's wheels' cases, folded in a savepoint of the report's
/// transaction: cases are derived and can be rebuilt, so a fold that
/// fails for any reason of its own is logged and undone, and never costs
/// the report itself. A failure of the store is the report's too (its
/// transaction would fail at commit), and is returned.
async fn fold_cases(
    tx: &mut Tx<'_>,
    d: &readings::Derived,
    limits: &mut crate::cases::LimitsCache,
) -> Result<(), SqlError> {
    tx.batch("SAVEPOINT cases").await?;
    let folded = async {
        let profiles = crate::cases::current_profiles(tx, limits).await?;
        crate::cases::after_report(tx, d, &profiles).await
    }
    .await;
    match folded {
        Ok(()) => tx.batch("RELEASE SAVEPOINT cases").await,
        Err(e) if e.is_transient() => Err(e),
        Err(e) => {
            tracing::error!(message_id = %d.message_id, error = %crate::consumer::chain(&e),
                "cannot fold the report's cases; the report is stored, run `wayside-depot cases rebuild`");
            tx.batch("ROLLBACK TO SAVEPOINT cases").await
        }
    }
}

/// A train report's row in `passes`.
async fn insert_pass(tx: &mut Tx<'_>, id: &str, a: &Checked, now: i64) -> Result<(), SqlError> {
    let m = &a.message;
    let s = |k: &str| m[k].as_str().map(str::to_string);
    let f = |k: &str| m[k].as_f64();
    let i = |k: &str| m[k].as_i64();
    tx.exec(
        "INSERT INTO passes (message_id, site_id, pass_id, received_ns, identified, train_number,
             start_time, end_time, direction, speed_kmh, axle_count, vehicle_count, mass_t, valid)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14)",
        args![
            id,
            &a.site_id,
            s("pass_id"),
            now,
            m["train"]["identified"].as_bool().unwrap_or(false),
            m["train"]["train_number"].as_str(),
            s("start_time"),
            s("end_time"),
            s("direction"),
            f("speed_kmh"),
            i("axle_count"),
            i("vehicle_count"),
            f("mass_t"),
            m["validity"]["valid"].as_bool().unwrap_or(false),
        ],
    )
    .await?;
    Ok(())
}

/// Runs `work` on the store at `url` on a runtime of its own (the
/// commands are not async): opened for writing, its schema made or
/// upgraded, with `min_version` `None`; else read-only, refused below
/// schema `min_version`.
pub(crate) fn with_store<T>(
    url: &StoreUrl,
    min_version: Option<i64>,
    work: impl AsyncFnOnce(&mut Store) -> Result<T, SqlError>,
) -> Result<T, DepotError> {
    crate::sql::block_on(async {
        let mut store = match min_version {
            None => Store::open(url, Duration::ZERO).await?,
            Some(v) => Store::open_for_reading(url, v).await?,
        };
        let r = work(&mut store).await;
        r.map_err(|e| store.error(e))
    })
    .map_err(DepotError::Runtime)?
}

/// The stored waveform file of a site's pass, if one came.
pub fn waveform_of_pass(
    store: impl Into<StoreUrl>,
    site_id: &str,
    pass_id: &str,
) -> Result<Option<Vec<u8>>, DepotError> {
    let url = store.into();
    with_store(&url, Some(2), async |store| {
        store.waveform_of_pass(site_id, pass_id).await
    })
}

impl Store {
    pub(crate) async fn waveform_of_pass(
        &mut self,
        site_id: &str,
        pass_id: &str,
    ) -> Result<Option<Vec<u8>>, SqlError> {
        let mut s = self.db.session().await?;
        let mut tx = s.begin_read().await?;
        let row = tx
            .query_opt(
                "SELECT payload FROM waveforms WHERE site_id = ?1 AND pass_id = ?2
                 ORDER BY received_ns LIMIT 1",
                args![site_id, pass_id],
            )
            .await?;
        row.map(|r| r.get(0)).transpose()
    }
}
