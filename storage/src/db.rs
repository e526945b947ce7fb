//! The SQLite database: opening (WAL verified), migrations, writes, queries.

use std::path::{Path, PathBuf};

use rusqlite::{Connection, OpenFlags, OptionalExtension, params};
use serde::Serialize;
use wayside_types::config::{SiteConfig, TravelDirection};
use wayside_types::payload::{ResultMessage, counter_trust, result_flags, wheel_flags};
use wayside_types::units::{Rail, Side, mps_to_kmh, now_ns};

use crate::outbox::{COUNT_PENDING, PRIORITY_ALARM, PRIORITY_REPORT};
use crate::report;
use crate::samples::{ChannelTrace, RawWindow};

/// One schema migration: its version number and its SQL.
#[derive(Debug, Clone, Copy)]
struct Migration {
    version: i64,
    sql: &'static str,
}

const fn m(version: i64, sql: &'static str) -> Migration {
    Migration { version, sql }
}

/// Schema migrations, applied in order of their version. Each applied version
/// is recorded in `schema_migrations` (and the highest in `PRAGMA
/// user_version`), so the numbers need not be contiguous: a migration merged
/// later with a lower number than one already applied is still applied.
/// Never edit a released migration: add a new one.
const MIGRATIONS: &[Migration] = &[
    // 1: passes, vehicles, axles, wheels and the uplink outbox.
    m(
        1,
        "CREATE TABLE passes (
        pass_id TEXT PRIMARY KEY,
        site_id TEXT NOT NULL,
        status TEXT NOT NULL CHECK (status IN ('open', 'complete')),
        start_ns INTEGER,
        end_ns INTEGER,
        direction TEXT,
        speed_kmh REAL,
        axle_count INTEGER,
        vehicle_count INTEGER,
        train_identified INTEGER NOT NULL DEFAULT 0,
        operator INTEGER,
        train_number TEXT,
        operation_number INTEGER,
        total_load_kn REAL,
        mass_t REAL,
        load_rail_a_kn REAL,
        load_rail_b_kn REAL,
        flags INTEGER NOT NULL DEFAULT 0,
        stored_ns INTEGER NOT NULL
    );
    CREATE INDEX passes_by_time ON passes(start_ns);
    CREATE TABLE vehicles (
        pass_id TEXT NOT NULL REFERENCES passes(pass_id),
        vehicle_index INTEGER NOT NULL,
        first_axle INTEGER NOT NULL,
        axle_count INTEGER NOT NULL,
        load_kn REAL,
        mass_t REAL,
        load_rail_a_kn REAL,
        load_rail_b_kn REAL,
        PRIMARY KEY (pass_id, vehicle_index)
    );
    CREATE TABLE axles (
        pass_id TEXT NOT NULL REFERENCES passes(pass_id),
        axle_index INTEGER NOT NULL,
        t_ns INTEGER NOT NULL,
        speed_kmh REAL,
        direction TEXT,
        spacing_m REAL,
        vehicle_index INTEGER,
        flags INTEGER NOT NULL DEFAULT 0,
        PRIMARY KEY (pass_id, axle_index)
    );
    CREATE TABLE wheels (
        pass_id TEXT NOT NULL,
        axle_index INTEGER NOT NULL,
        rail TEXT NOT NULL CHECK (rail IN ('A', 'B')),
        side TEXT CHECK (side IN ('left', 'right')),
        vertical_kn REAL,
        peak_kn REAL,
        n_cribs INTEGER,
        flags INTEGER NOT NULL DEFAULT 0,
        method TEXT NOT NULL,
        PRIMARY KEY (pass_id, axle_index, rail),
        FOREIGN KEY (pass_id, axle_index) REFERENCES axles(pass_id, axle_index)
    );
    CREATE TABLE outbox (
        seq INTEGER PRIMARY KEY AUTOINCREMENT,
        message_id TEXT NOT NULL UNIQUE,
        kind TEXT NOT NULL,
        topic TEXT NOT NULL,
        payload TEXT NOT NULL,
        retain INTEGER NOT NULL DEFAULT 0,
        priority INTEGER NOT NULL,
        created_ns INTEGER NOT NULL
    );
    CREATE INDEX outbox_order ON outbox(priority, seq);",
    ),
    // 2: lateral force, derailment coefficient, axlebox temperature and
    // left/right imbalance (with the convention stored beside it).
    m(
        2,
        "ALTER TABLE wheels ADD COLUMN lateral_kn REAL;
    ALTER TABLE wheels ADD COLUMN derailment_coefficient REAL;
    ALTER TABLE wheels ADD COLUMN box_above_ambient_k REAL;
    ALTER TABLE axles ADD COLUMN imbalance_percent REAL;
    ALTER TABLE vehicles ADD COLUMN imbalance_percent REAL;
    ALTER TABLE vehicles ADD COLUMN diagonal_imbalance_percent REAL;
    ALTER TABLE vehicles ADD COLUMN imbalance_convention TEXT;",
    ),
    // 3: alarms.
    m(
        3,
        "CREATE TABLE alarms (
        message_id TEXT PRIMARY KEY,
        pass_id TEXT NOT NULL REFERENCES passes(pass_id),
        t_ns INTEGER NOT NULL,
        kind TEXT NOT NULL,
        level INTEGER NOT NULL,
        axle_index INTEGER,
        vehicle_index INTEGER,
        rail TEXT,
        side TEXT,
        value REAL,
        limit_value REAL,
        stored_ns INTEGER NOT NULL
    );
    CREATE INDEX alarms_by_pass ON alarms(pass_id);",
    ),
    // 4: acceleration per axle.
    m(4, "ALTER TABLE axles ADD COLUMN acceleration_mps2 REAL;"),
    // 5: bridge health (zero, drift, noise) as the pass detector tracks it.
    m(
        5,
        "CREATE TABLE channel_health (
        t_ns INTEGER NOT NULL,
        channel_id TEXT NOT NULL,
        zero_kn REAL,
        drift_kn REAL,
        noise_kn REAL,
        latest_sample_ns INTEGER,
        PRIMARY KEY (t_ns, channel_id)
    );",
    ),
    // 6: impact measures, derailment-coefficient rules, coverage and
    // accelerometer evidence per wheel; unloading ratio per axle; per-bogie
    // imbalance, twist and unloading per vehicle.
    m(
        6,
        "ALTER TABLE wheels ADD COLUMN impact_kn REAL;
    ALTER TABLE wheels ADD COLUMN dynamic_ratio REAL;
    ALTER TABLE wheels ADD COLUMN qp_peak REAL;
    ALTER TABLE wheels ADD COLUMN qp_event_ms REAL;
    ALTER TABLE wheels ADD COLUMN qp_limit REAL;
    ALTER TABLE wheels ADD COLUMN qp_sliding_mean REAL;
    ALTER TABLE wheels ADD COLUMN coverage REAL;
    ALTER TABLE wheels ADD COLUMN accel_peak_mps2 REAL;
    ALTER TABLE axles ADD COLUMN unloading_ratio REAL;
    ALTER TABLE axles ADD COLUMN unloaded_rail TEXT;
    ALTER TABLE vehicles ADD COLUMN unloading_ratio REAL;
    ALTER TABLE vehicles ADD COLUMN bogie1_imbalance_percent REAL;
    ALTER TABLE vehicles ADD COLUMN bogie2_imbalance_percent REAL;
    ALTER TABLE vehicles ADD COLUMN bogie1_diagonal_percent REAL;
    ALTER TABLE vehicles ADD COLUMN bogie2_diagonal_percent REAL;
    ALTER TABLE vehicles ADD COLUMN bogie1_unloading_ratio REAL;
    ALTER TABLE vehicles ADD COLUMN bogie2_unloading_ratio REAL;",
    ),
    // 7: the pass an outbox row belongs to, so that retention can tell which
    // passes still wait for uplink without parsing payloads.
    m(
        7,
        "ALTER TABLE outbox ADD COLUMN pass_id TEXT;
    UPDATE outbox SET pass_id = json_extract(payload, '$.pass_id')
        WHERE kind IN ('train_report', 'alarm') AND json_valid(payload);
    CREATE INDEX outbox_by_pass ON outbox(pass_id);",
    ),
    // 8: raw sample windows of alarmed wheels (little-endian f32, NaN where a
    // sample was lost) and each pass's decimated bridge trace (per bin the
    // minimum then the maximum as little-endian i16 codes; value = code *
    // scale; -32768 = no sample in the bin).
    m(
        8,
        "CREATE TABLE raw_windows (
        pass_id TEXT NOT NULL REFERENCES passes(pass_id),
        channel_id TEXT NOT NULL,
        t0_ns INTEGER NOT NULL,
        first_axle INTEGER NOT NULL,
        last_axle INTEGER NOT NULL,
        rail TEXT,
        period_ns INTEGER NOT NULL,
        n_samples INTEGER NOT NULL,
        samples BLOB NOT NULL,
        PRIMARY KEY (pass_id, channel_id, t0_ns)
    );
    CREATE TABLE pass_traces (
        pass_id TEXT NOT NULL REFERENCES passes(pass_id),
        channel_id TEXT NOT NULL,
        t0_ns INTEGER NOT NULL,
        bin_ns INTEGER NOT NULL,
        n_bins INTEGER NOT NULL,
        scale REAL NOT NULL,
        minmax BLOB NOT NULL,
        PRIMARY KEY (pass_id, channel_id)
    );
    CREATE INDEX passes_by_stored ON passes(stored_ns);",
    ),
    // 9: health events of the appliance itself (disk full, retention).
    m(
        9,
        "CREATE TABLE health_events (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        t_ns INTEGER NOT NULL,
        end_ns INTEGER,
        source TEXT NOT NULL,
        kind TEXT NOT NULL,
        level TEXT NOT NULL CHECK (level IN ('info', 'warning', 'alarm')),
        detail TEXT NOT NULL,
        value REAL
    );
    CREATE INDEX health_events_by_time ON health_events(t_ns);",
    ),
    // 10: every sampled channel in the health snapshots (not only the
    // vertical bridges), and the approach axle counters' sections.
    m(
        10,
        "ALTER TABLE channel_health ADD COLUMN counter_trust TEXT;
    ALTER TABLE channel_health ADD COLUMN section_axles INTEGER;",
    ),
];

/// How imbalance is expressed: |ΣL − ΣR| / (ΣL + ΣR) (deviation from the
/// mean; the other convention, (L − R)/mean, is twice as large).
pub const IMBALANCE_CONVENTION: &str = "abs(L-R)/(L+R)";

fn rail_text(rail: u8) -> Option<&'static str> {
    match rail {
        0 => Some("A"),
        1 => Some("B"),
        _ => None,
    }
}

fn finite(v: f32) -> Option<f64> {
    v.is_finite().then_some(v as f64)
}

/// Bytes free for us on the file system holding `path` (None if unknown).
pub fn free_bytes(path: &Path) -> Option<u64> {
    let st = rustix::fs::statvfs(path).ok()?;
    Some(st.f_bavail.saturating_mul(st.f_frsize))
}

/// Bytes of a database's live pages: (pages − free pages) × page size.
pub(crate) fn live_bytes(conn: &Connection) -> rusqlite::Result<u64> {
    let pages: i64 = conn.query_row("PRAGMA page_count", [], |r| r.get(0))?;
    let free: i64 = conn.query_row("PRAGMA freelist_count", [], |r| r.get(0))?;
    let size: i64 = conn.query_row("PRAGMA page_size", [], |r| r.get(0))?;
    Ok(((pages - free).max(0) * size) as u64)
}

/// A health event of the appliance, as stored in `health_events`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HealthEvent {
    /// When it began (wall clock, ns since the UNIX epoch).
    pub t_ns: i64,
    /// When it ended, for a condition that lasted.
    pub end_ns: Option<i64>,
    /// The stage that raised it.
    pub source: String,
    pub kind: String,
    /// `info`, `warning` or `alarm`.
    pub level: String,
    pub detail: String,
    pub value: Option<f64>,
}

/// Errors of the database.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum StorageError {
    #[error("cannot create the data directory {path}: {source}")]
    DataDir {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("database {path}: {source}")]
    Sqlite {
        path: PathBuf,
        source: rusqlite::Error,
    },
    #[error("database {path}: journal_mode is {got:?}, expected \"wal\"")]
    NotWal { path: PathBuf, got: String },
    #[error(
        "database {path} has schema version {found}, newer than this build's {known}; refusing to touch it"
    )]
    TooNew {
        path: PathBuf,
        found: i64,
        known: i64,
    },
    #[error("database {path}: cannot encode the report: {source}")]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
}

impl StorageError {
    /// SQLite's extended result code, if SQLite raised the error.
    pub fn sqlite_code(&self) -> Option<i32> {
        match self {
            StorageError::Sqlite {
                source: rusqlite::Error::SqliteFailure(e, _),
                ..
            } => Some(e.extended_code),
            _ => None,
        }
    }

    /// Whether the failure may pass by itself (space returning, a disk
    /// coming back): I/O errors, a full disk, a busy or unopenable file. A
    /// database that is too new, not in WAL mode, or corrupt is not.
    pub fn is_transient(&self) -> bool {
        use rusqlite::ErrorCode as C;
        match self {
            StorageError::DataDir { .. } => true,
            StorageError::Sqlite {
                source: rusqlite::Error::SqliteFailure(e, _),
                ..
            } => matches!(
                e.code,
                C::DiskFull
                    | C::SystemIoFailure
                    | C::CannotOpen
                    | C::DatabaseBusy
                    | C::DatabaseLocked
                    | C::OutOfMemory
                    | C::ReadOnly
            ),
            _ => false,
        }
    }

    /// Whether the write failed for want of space: the file system is full
    /// (SQLite reports ENOSPC as `SQLITE_FULL`) or the database reached its
    /// page limit.
    pub fn is_disk_full(&self) -> bool {
        match self {
            StorageError::Sqlite {
                source: rusqlite::Error::SqliteFailure(e, _),
                ..
            } => e.code == rusqlite::ErrorCode::DiskFull,
            StorageError::DataDir { source, .. } => {
                source.kind() == std::io::ErrorKind::StorageFull
            }
            _ => false,
        }
    }
}

/// The single-writer store.
#[derive(Debug)]
pub struct Store {
    conn: Connection,
    path: PathBuf,
    pub(crate) site: SiteConfig,
}

/// Text form of a pass/message UUID.
pub fn uuid_text(bytes: &[u8; 16]) -> String {
    uuid::Uuid::from_bytes(*bytes).to_string()
}

pub(crate) fn direction_text(d: i8) -> Option<&'static str> {
    match d {
        1 => Some(TravelDirection::Increasing.as_str()),
        -1 => Some(TravelDirection::Decreasing.as_str()),
        _ => None,
    }
}

fn side_of(site: &SiteConfig, rail: Rail, direction: i8) -> Option<Side> {
    let dir = match direction {
        1 => TravelDirection::Increasing,
        -1 => TravelDirection::Decreasing,
        _ => return None,
    };
    Some(if site.site.left_rail(dir) == rail {
        Side::Left
    } else {
        Side::Right
    })
}

/// Opens a database file and applies the connection settings every user of
/// it needs: WAL (verified), busy timeout, foreign keys.
fn open_connection(path: &Path, read_only: bool) -> Result<Connection, StorageError> {
    let sq = |source| StorageError::Sqlite {
        path: path.to_path_buf(),
        source,
    };
    let flags = if read_only {
        OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX
    } else {
        OpenFlags::SQLITE_OPEN_READ_WRITE
            | OpenFlags::SQLITE_OPEN_CREATE
            | OpenFlags::SQLITE_OPEN_NO_MUTEX
    };
    let conn = Connection::open_with_flags(path, flags).map_err(sq)?;
    conn.busy_timeout(std::time::Duration::from_secs(5))
        .map_err(sq)?;
    if !read_only {
        // A new database gets incremental auto-vacuum, so that retention can
        // hand freed pages back to the file system (it can only be chosen
        // before the first table exists).
        let empty: bool = conn
            .query_row("SELECT NOT EXISTS (SELECT 1 FROM sqlite_master)", [], |r| {
                r.get(0)
            })
            .map_err(sq)?;
        if empty {
            conn.pragma_update(None, "auto_vacuum", "INCREMENTAL")
                .map_err(sq)?;
        }
        let mode: String = conn
            .pragma_update_and_check(None, "journal_mode", "WAL", |r| r.get(0))
            .map_err(sq)?;
        if !mode.eq_ignore_ascii_case("wal") {
            return Err(StorageError::NotWal {
                path: path.to_path_buf(),
                got: mode,
            });
        }
        // FULL: every commit is on disk before we report it stored. Commits
        // are few (storage's loop writes a turn's results in one; see
        // Store::begin_batch), and a trackside PC loses power.
        conn.pragma_update(None, "synchronous", "FULL")
            .map_err(sq)?;
        // The WAL file is cut back to this after a checkpoint instead of
        // keeping its largest size (it matters on a nearly full disk).
        conn.pragma_update(None, "journal_size_limit", 16 * 1024 * 1024)
            .map_err(sq)?;
    }
    conn.pragma_update(None, "foreign_keys", "ON").map_err(sq)?;
    Ok(conn)
}

impl Store {
    /// Opens (creating if needed) the database of a site and migrates it.
    pub fn open(site: &SiteConfig) -> Result<Store, StorageError> {
        let dir = &site.storage.data_dir;
        std::fs::create_dir_all(dir).map_err(|source| StorageError::DataDir {
            path: dir.clone(),
            source,
        })?;
        Store::open_path(&site.storage.database_path(), site.clone())
    }

    /// Opens a database at an explicit path.
    pub fn open_path(path: &Path, site: SiteConfig) -> Result<Store, StorageError> {
        let mut conn = open_connection(path, false)?;
        migrate(&mut conn, path)?;
        // Every statement the writer runs stays prepared (rusqlite keeps 16
        // by default, fewer than the writer has: parsing them again was a
        // tenth of storage's CPU at live pace).
        conn.set_prepared_statement_cache_capacity(64);
        Ok(Store {
            conn,
            path: path.to_path_buf(),
            site,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn sq(&self) -> impl Fn(rusqlite::Error) -> StorageError + '_ {
        move |source| StorageError::Sqlite {
            path: self.path.clone(),
            source,
        }
    }

    /// Starts a batch: what is written until [`Store::commit_batch`] is one
    /// transaction, so one sync of the write-ahead log makes it durable
    /// (each `record_*` is then a savepoint inside it; outside a batch it is
    /// its own transaction). Storage's loop writes a turn's results so: a
    /// train's end brings its corrected axles and vehicles, its report and
    /// its alarms at once, and a sync each cost 0.5–1 ms and about a tenth
    /// of the stage's CPU.
    pub fn begin_batch(&mut self) -> Result<(), StorageError> {
        // A batch whose rollback failed is still open: drop it first, or
        // no batch could begin again.
        self.rollback_batch();
        self.conn
            .execute_batch("BEGIN IMMEDIATE")
            .map_err(self.sq())
    }

    /// Commits the batch begun by [`Store::begin_batch`].
    pub fn commit_batch(&mut self) -> Result<(), StorageError> {
        let done = self
            .conn
            .prepare_cached("COMMIT")
            .and_then(|mut st| st.execute([]))
            .map(drop)
            .map_err(self.sq());
        if done.is_err() {
            self.rollback_batch();
        }
        done
    }

    /// Drops the batch begun by [`Store::begin_batch`]: nothing of it stays.
    pub fn rollback_batch(&mut self) {
        if !self.conn.is_autocommit()
            && let Err(e) = self.conn.execute_batch("ROLLBACK")
        {
            tracing::warn!(error = %e, "cannot roll back a batch of writes");
        }
    }

    /// Stores one axle and its wheels (creating the pass row on its first axle).
    pub fn record_axle(&mut self, r: &ResultMessage) -> Result<(), StorageError> {
        let pass_id = uuid_text(&r.pass_id);
        let site_id = self.site.site.id.clone();
        let path = self.path.clone();
        let sq = move |source| StorageError::Sqlite {
            path: path.clone(),
            source,
        };
        let tx = self.conn.savepoint().map_err(&sq)?;
        tx.prepare_cached(
            "INSERT OR IGNORE INTO passes (pass_id, site_id, status, start_ns, flags, stored_ns)
             VALUES (?1, ?2, 'open', ?3, 0, ?4)",
        )
        .map_err(&sq)?
        .execute(params![pass_id, site_id, r.t_ns, now_ns()])
        .map_err(&sq)?;
        tx.prepare_cached(
            "INSERT OR REPLACE INTO axles (pass_id, axle_index, t_ns, speed_kmh, direction, spacing_m, flags, imbalance_percent,
                 acceleration_mps2, unloading_ratio, unloaded_rail)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)",
        )
        .map_err(&sq)?
        .execute(params![
                pass_id,
                r.axle_index,
                r.t_ns,
                mps_to_kmh(r.speed_mps as f64),
                direction_text(r.direction),
                r.spacing_m as f64,
                r.flags,
                finite(r.imbalance_percent),
                finite(r.acceleration_mps2),
                finite(r.unloading_ratio),
                rail_text(r.unloaded_rail),
            ],
        )
        .map_err(&sq)?;
        for rail in [Rail::A, Rail::B] {
            let w = &r.wheels[rail.index()];
            let no_data = w.flags & wheel_flags::NO_DATA != 0;
            tx.prepare_cached(
                "INSERT OR REPLACE INTO wheels (pass_id, axle_index, rail, side, vertical_kn, peak_kn, n_cribs, flags, method,
                     lateral_kn, derailment_coefficient, box_above_ambient_k, impact_kn, dynamic_ratio,
                     qp_peak, qp_event_ms, qp_limit, qp_sliding_mean, coverage, accel_peak_mps2)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17, ?18, ?19, ?20)",
            )
            .map_err(&sq)?
            .execute(params![
                    pass_id,
                    r.axle_index,
                    rail.as_str(),
                    side_of(&self.site, rail, r.direction).map(|s| s.as_str()),
                    (!no_data).then_some(w.vertical_kn as f64),
                    (!no_data).then_some(w.peak_kn as f64),
                    w.n_cribs,
                    w.flags,
                    wayside_types::methods::VERTICAL_LOAD,
                    finite(w.lateral_kn),
                    finite(w.derailment_coefficient),
                    finite(w.box_above_ambient_k),
                    finite(w.impact_kn),
                    finite(w.dynamic_ratio),
                    finite(w.qp_peak),
                    finite(w.qp_event_ms),
                    finite(w.qp_limit),
                    finite(w.qp_sliding_mean),
                    finite(w.coverage),
                    finite(w.accel_peak_mps2),
                ],
            )
            .map_err(&sq)?;
        }
        tx.commit().map_err(&sq)
    }

    /// Stores one vehicle and tags its axles.
    pub fn record_vehicle(&mut self, r: &ResultMessage) -> Result<(), StorageError> {
        let pass_id = uuid_text(&r.pass_id);
        let path = self.path.clone();
        let sq = move |source| StorageError::Sqlite {
            path: path.clone(),
            source,
        };
        let tx = self.conn.savepoint().map_err(&sq)?;
        let exists: Option<i64> = tx
            .prepare_cached("SELECT 1 FROM passes WHERE pass_id = ?1")
            .and_then(|mut st| st.query_row([&pass_id], |r| r.get(0)).optional())
            .map_err(&sq)?;
        if exists.is_none() {
            // A vehicle of a pass none of whose axles arrived: keep the pass.
            tx.prepare_cached(
                "INSERT INTO passes (pass_id, site_id, status, start_ns, flags, stored_ns)
                 VALUES (?1, ?2, 'open', ?3, 0, ?4)",
            )
            .map_err(&sq)?
            .execute(params![pass_id, self.site.site.id, r.t_ns, now_ns()])
            .map_err(&sq)?;
        }
        tx.prepare_cached(
            "INSERT OR REPLACE INTO vehicles (pass_id, vehicle_index, first_axle, axle_count, load_kn, mass_t, load_rail_a_kn, load_rail_b_kn,
                 imbalance_percent, diagonal_imbalance_percent, imbalance_convention, unloading_ratio,
                 bogie1_imbalance_percent, bogie2_imbalance_percent, bogie1_diagonal_percent, bogie2_diagonal_percent,
                 bogie1_unloading_ratio, bogie2_unloading_ratio)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17, ?18)",
        )
        .map_err(&sq)?
        .execute(params![
                pass_id,
                r.vehicle_index,
                r.axle_index,
                r.axle_count,
                r.total_load_kn as f64,
                r.mass_t as f64,
                r.rail_load_kn[0] as f64,
                r.rail_load_kn[1] as f64,
                finite(r.imbalance_percent),
                finite(r.diagonal_imbalance_percent),
                IMBALANCE_CONVENTION,
                finite(r.unloading_ratio),
                finite(r.bogie_imbalance_percent[0]),
                finite(r.bogie_imbalance_percent[1]),
                finite(r.bogie_diagonal_percent[0]),
                finite(r.bogie_diagonal_percent[1]),
                finite(r.bogie_unloading_ratio[0]),
                finite(r.bogie_unloading_ratio[1]),
            ],
        )
        .map_err(&sq)?;
        tx.prepare_cached(
            "UPDATE axles SET vehicle_index = ?2 WHERE pass_id = ?1 AND axle_index >= ?3 AND axle_index < ?4",
        )
        .map_err(&sq)?
        .execute(params![
                pass_id,
                r.vehicle_index,
                r.axle_index,
                r.axle_index + r.axle_count
            ],
        )
        .map_err(&sq)?;
        tx.commit().map_err(&sq)
    }

    /// Completes a pass and queues its train report for uplink, in one
    /// transaction. Returns the report's message ID.
    pub fn complete_pass(&mut self, r: &ResultMessage) -> Result<String, StorageError> {
        self.complete_pass_with_trace(r, &[])
    }

    /// [`Store::complete_pass`], storing the pass's decimated bridge trace
    /// in the same transaction.
    pub fn complete_pass_with_trace(
        &mut self,
        r: &ResultMessage,
        traces: &[ChannelTrace],
    ) -> Result<String, StorageError> {
        let pass_id = uuid_text(&r.pass_id);
        let path = self.path.clone();
        let sq = move |source| StorageError::Sqlite {
            path: path.clone(),
            source,
        };
        let train = &r.train;
        let tx = self.conn.savepoint().map_err(&sq)?;
        tx.prepare_cached(
            "INSERT OR IGNORE INTO passes (pass_id, site_id, status, start_ns, flags, stored_ns)
             VALUES (?1, ?2, 'open', ?3, 0, ?4)",
        )
        .map_err(&sq)?
        .execute(params![pass_id, self.site.site.id, r.start_t_ns, now_ns()])
        .map_err(&sq)?;
        let vehicles: i64 = tx
            .query_row(
                "SELECT COUNT(*) FROM vehicles WHERE pass_id = ?1",
                [&pass_id],
                |row| row.get(0),
            )
            .map_err(&sq)?;
        tx.prepare_cached("UPDATE passes SET status = 'complete', start_ns = ?2, end_ns = ?3, direction = ?4, speed_kmh = ?5,
                 axle_count = ?6, vehicle_count = ?7, train_identified = ?8, operator = ?9, train_number = ?10,
                 operation_number = ?11, total_load_kn = ?12, mass_t = ?13, load_rail_a_kn = ?14,
                 load_rail_b_kn = ?15, flags = ?16
             WHERE pass_id = ?1").map_err(&sq)?.execute(params![
                pass_id,
                r.start_t_ns,
                r.end_t_ns,
                direction_text(r.direction),
                mps_to_kmh(r.speed_mps as f64),
                r.axle_count,
                vehicles,
                train.is_identified() as i64,
                train.is_identified().then_some(train.operator as i64),
                train.train_number_text(),
                train.is_identified().then_some(train.operation_number as i64),
                r.total_load_kn as f64,
                r.mass_t as f64,
                r.rail_load_kn[0] as f64,
                r.rail_load_kn[1] as f64,
                r.flags | if train.is_identified() { 0 } else { result_flags::UNIDENTIFIED },
            ],
        )
        .map_err(&sq)?;
        let message_id = wayside_messages::new_message_id();
        let report = report::train_report(&tx, &self.site, &pass_id, &message_id).map_err(&sq)?;
        let payload = serde_json::to_string(&report).map_err(|source| StorageError::Json {
            path: self.path.clone(),
            source,
        })?;
        let topic = wayside_messages::topic(
            &self.site.uplink.topic_prefix,
            &self.site.site.id,
            wayside_messages::TopicKind::Pass,
        );
        tx.prepare_cached("INSERT INTO outbox (message_id, kind, topic, payload, retain, priority, created_ns, pass_id)
             VALUES (?1, 'train_report', ?2, ?3, 0, ?4, ?5, ?6)").map_err(&sq)?.execute(params![message_id, topic, payload, PRIORITY_REPORT, now_ns(), pass_id],
        )
        .map_err(&sq)?;
        for t in traces {
            let Some(ch) = self.site.channels.get(t.channel) else {
                continue;
            };
            tx.prepare_cached("INSERT OR REPLACE INTO pass_traces (pass_id, channel_id, t0_ns, bin_ns, n_bins, scale, minmax)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)").map_err(&sq)?.execute(params![
                    pass_id,
                    ch.id,
                    t.t0_ns,
                    t.bin_ns,
                    t.n_bins() as i64,
                    t.scale as f64,
                    t.to_blob()
                ],
            )
            .map_err(&sq)?;
        }
        tx.commit().map_err(&sq)?;
        Ok(message_id)
    }

    /// Stores an alarm and queues it for uplink ahead of train reports, in one
    /// transaction. Returns its message ID.
    pub fn record_alarm(&mut self, r: &ResultMessage) -> Result<String, StorageError> {
        self.record_alarm_with_windows(r, &[])
    }

    /// [`Store::record_alarm`], keeping the alarmed wheel's raw sample
    /// windows in the same transaction (a window several alarms share is
    /// kept once).
    pub fn record_alarm_with_windows(
        &mut self,
        r: &ResultMessage,
        windows: &[RawWindow],
    ) -> Result<String, StorageError> {
        let pass_id = uuid_text(&r.pass_id);
        let path = self.path.clone();
        let sq = move |source| StorageError::Sqlite {
            path: path.clone(),
            source,
        };
        let message_id = wayside_messages::new_message_id();
        let a = &r.alarm;
        let rail = match a.rail {
            0 => Some(Rail::A),
            1 => Some(Rail::B),
            _ => None,
        };
        let side = rail.and_then(|rl| side_of(&self.site, rl, r.direction));
        let kind = wayside_types::payload::alarm_codes::name(a.code);
        let tx = self.conn.savepoint().map_err(&sq)?;
        tx.prepare_cached(
            "INSERT OR IGNORE INTO passes (pass_id, site_id, status, start_ns, flags, stored_ns)
             VALUES (?1, ?2, 'open', ?3, 0, ?4)",
        )
        .map_err(&sq)?
        .execute(params![pass_id, self.site.site.id, r.t_ns, now_ns()])
        .map_err(&sq)?;
        tx.prepare_cached("INSERT INTO alarms (message_id, pass_id, t_ns, kind, level, axle_index, vehicle_index, rail, side, value, limit_value, stored_ns)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12)").map_err(&sq)?.execute(params![
                message_id,
                pass_id,
                r.t_ns,
                kind,
                a.level,
                (r.result_kind() == Some(wayside_types::ResultKind::Alarm) && r.axle_index > 0).then_some(r.axle_index),
                (r.vehicle_index > 0).then_some(r.vehicle_index),
                rail.map(|x| x.as_str()),
                side.map(|x| x.as_str()),
                a.value as f64,
                a.limit as f64,
                now_ns()
            ],
        )
        .map_err(&sq)?;
        let msg = report::alarm_message(&self.site, r, &message_id, &pass_id, kind, rail, side);
        let payload = serde_json::to_string(&msg).map_err(|source| StorageError::Json {
            path: self.path.clone(),
            source,
        })?;
        let topic = wayside_messages::topic(
            &self.site.uplink.topic_prefix,
            &self.site.site.id,
            wayside_messages::TopicKind::Alarm,
        );
        tx.prepare_cached("INSERT INTO outbox (message_id, kind, topic, payload, retain, priority, created_ns, pass_id)
             VALUES (?1, 'alarm', ?2, ?3, 0, ?4, ?5, ?6)").map_err(&sq)?.execute(params![
                message_id,
                topic,
                payload,
                PRIORITY_ALARM,
                now_ns(),
                pass_id
            ],
        )
        .map_err(&sq)?;
        for w in windows {
            let Some(ch) = self.site.channels.get(w.channel) else {
                continue;
            };
            tx.prepare_cached("INSERT OR IGNORE INTO raw_windows (pass_id, channel_id, t0_ns, first_axle, last_axle, rail, period_ns, n_samples, samples)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)").map_err(&sq)?.execute(params![
                    pass_id,
                    ch.id,
                    w.t0_ns,
                    w.first_axle,
                    w.last_axle,
                    ch.rail.map(|r| r.as_str()),
                    w.period_ns,
                    w.samples.len() as i64,
                    w.to_blob()
                ],
            )
            .map_err(&sq)?;
        }
        tx.commit().map_err(&sq)?;
        Ok(message_id)
    }

    /// Whether the pass of `r` is stored as complete.
    pub fn pass_is_complete(&self, r: &ResultMessage) -> Result<bool, StorageError> {
        let path = self.path.clone();
        self.conn
            .prepare_cached(
                "SELECT COUNT(*) FROM passes WHERE pass_id = ?1 AND status = 'complete'",
            )
            .and_then(|mut st| st.query_row([uuid_text(&r.pass_id)], |row| row.get::<_, i64>(0)))
            .map(|n| n > 0)
            .map_err(|source| StorageError::Sqlite { path, source })
    }

    /// Whether the alarm `r` (same pass, time, kind and rail) is stored.
    pub fn alarm_is_recorded(&self, r: &ResultMessage) -> Result<bool, StorageError> {
        let path = self.path.clone();
        let rail = match r.alarm.rail {
            0 => Some("A"),
            1 => Some("B"),
            _ => None,
        };
        self.conn
            .prepare_cached(
                "SELECT COUNT(*) FROM alarms WHERE pass_id = ?1 AND t_ns = ?2 AND kind = ?3
                 AND rail IS ?4 AND axle_index IS ?5 AND vehicle_index IS ?6",
            )
            .and_then(|mut st| {
                st.query_row(
                    params![
                        uuid_text(&r.pass_id),
                        r.t_ns,
                        wayside_types::payload::alarm_codes::name(r.alarm.code),
                        rail,
                        (r.axle_index > 0).then_some(r.axle_index),
                        (r.vehicle_index > 0).then_some(r.vehicle_index)
                    ],
                    |row| row.get::<_, i64>(0),
                )
            })
            .map(|n| n > 0)
            .map_err(|source| StorageError::Sqlite { path, source })
    }

    /// Stores the raw sample windows of an alarm already recorded (they are
    /// cut once the axle has left the site; the alarm does not wait for them).
    pub fn record_raw_windows(
        &mut self,
        r: &ResultMessage,
        windows: &[RawWindow],
    ) -> Result<(), StorageError> {
        if windows.is_empty() {
            return Ok(());
        }
        let pass_id = uuid_text(&r.pass_id);
        let path = self.path.clone();
        let sq = move |source| StorageError::Sqlite {
            path: path.clone(),
            source,
        };
        let tx = self.conn.savepoint().map_err(&sq)?;
        for w in windows {
            let Some(ch) = self.site.channels.get(w.channel) else {
                continue;
            };
            tx.prepare_cached("INSERT OR IGNORE INTO raw_windows (pass_id, channel_id, t0_ns, first_axle, last_axle, rail, period_ns, n_samples, samples)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)").map_err(&sq)?.execute(params![
                    pass_id,
                    ch.id,
                    w.t0_ns,
                    w.first_axle,
                    w.last_axle,
                    ch.rail.map(|r| r.as_str()),
                    w.period_ns,
                    w.samples.len() as i64,
                    w.to_blob()
                ],
            )
            .map_err(&sq)?;
        }
        tx.commit().map_err(&sq)
    }

    /// Stores the decimated traces of a pass already completed.
    pub fn record_pass_traces(
        &mut self,
        r: &ResultMessage,
        traces: &[ChannelTrace],
    ) -> Result<(), StorageError> {
        if traces.is_empty() {
            return Ok(());
        }
        let pass_id = uuid_text(&r.pass_id);
        let path = self.path.clone();
        let sq = move |source| StorageError::Sqlite {
            path: path.clone(),
            source,
        };
        let tx = self.conn.savepoint().map_err(&sq)?;
        for t in traces {
            let Some(ch) = self.site.channels.get(t.channel) else {
                continue;
            };
            tx.prepare_cached("INSERT OR REPLACE INTO pass_traces (pass_id, channel_id, t0_ns, bin_ns, n_bins, scale, minmax)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)").map_err(&sq)?.execute(params![
                    pass_id,
                    ch.id,
                    t.t0_ns,
                    t.bin_ns,
                    t.n_bins() as i64,
                    t.scale as f64,
                    t.to_blob()
                ],
            )
            .map_err(&sq)?;
        }
        tx.commit().map_err(&sq)
    }

    /// Stores a bridge-health snapshot.
    pub fn record_health(
        &mut self,
        h: &wayside_types::payload::ChannelHealth,
    ) -> Result<(), StorageError> {
        let path = self.path.clone();
        let sq = move |source| StorageError::Sqlite {
            path: path.clone(),
            source,
        };
        let tx = self.conn.savepoint().map_err(&sq)?;
        for i in 0..(h.n_channels as usize).min(h.channel.len()) {
            let Some(ch) = self.site.channels.get(h.channel[i] as usize) else {
                continue;
            };
            let counter = h.counter_trust[i] != counter_trust::NONE;
            tx.prepare_cached("INSERT OR REPLACE INTO channel_health (t_ns, channel_id, zero_kn, drift_kn, noise_kn, latest_sample_ns, counter_trust, section_axles)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)").map_err(&sq)?.execute(params![
                    h.t_ns,
                    ch.id,
                    finite(h.zero_kn[i]),
                    finite(h.drift_kn[i]),
                    finite(h.noise_kn[i]),
                    (h.latest_t_ns[i] != i64::MIN).then_some(h.latest_t_ns[i]),
                    counter.then(|| counter_trust::name(h.counter_trust[i])),
                    counter.then_some(h.section_axles[i]),
                ],
            )
            .map_err(&sq)?;
        }
        tx.commit().map_err(&sq)
    }

    /// Removes an acknowledged message from the outbox. Returns whether it was there.
    pub fn ack(&mut self, message_id: &str) -> Result<bool, StorageError> {
        let n = self
            .conn
            .prepare_cached("DELETE FROM outbox WHERE message_id = ?1")
            .and_then(|mut st| st.execute([message_id]))
            .map_err(self.sq())?;
        Ok(n > 0)
    }

    /// Records a health event of the appliance (disk full, retention, ...).
    pub fn record_health_event(&mut self, e: &HealthEvent) -> Result<(), StorageError> {
        self.conn
            .execute(
                "INSERT INTO health_events (t_ns, end_ns, source, kind, level, detail, value)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
                params![
                    e.t_ns, e.end_ns, e.source, e.kind, e.level, e.detail, e.value
                ],
            )
            .map_err(self.sq())?;
        Ok(())
    }

    /// Bytes of the database's live pages (what the size limit measures).
    pub fn database_bytes(&self) -> Result<u64, StorageError> {
        live_bytes(&self.conn).map_err(self.sq())
    }

    /// The connection (tests and retention).
    pub(crate) fn conn(&mut self) -> &mut Connection {
        &mut self.conn
    }

    pub(crate) fn site(&self) -> &SiteConfig {
        &self.site
    }

    /// Messages waiting for the broker.
    pub fn outbox_len(&self) -> Result<i64, StorageError> {
        self.conn
            .prepare_cached(COUNT_PENDING)
            .and_then(|mut st| st.query_row([], |r| r.get(0)))
            .map_err(self.sq())
    }
}

fn migrate(conn: &mut Connection, path: &Path) -> Result<(), StorageError> {
    let sq = |source| StorageError::Sqlite {
        path: path.to_path_buf(),
        source,
    };
    let version: i64 = conn
        .query_row("PRAGMA user_version", [], |r| r.get(0))
        .map_err(sq)?;
    let known = schema_version();
    if version > known {
        return Err(StorageError::TooNew {
            path: path.to_path_buf(),
            found: version,
            known,
        });
    }
    let has_table: bool = conn
        .query_row(
            "SELECT EXISTS (SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'schema_migrations')",
            [],
            |r| r.get(0),
        )
        .map_err(sq)?;
    if !has_table {
        // Databases from before the table: `user_version` counted the
        // contiguous migrations 1..=version.
        let tx = conn.transaction().map_err(sq)?;
        tx.execute_batch(
            "CREATE TABLE schema_migrations (version INTEGER PRIMARY KEY, applied_ns INTEGER NOT NULL);",
        )
        .map_err(sq)?;
        for m in MIGRATIONS.iter().filter(|m| m.version <= version) {
            tx.execute(
                "INSERT INTO schema_migrations (version, applied_ns) VALUES (?1, ?2)",
                params![m.version, now_ns()],
            )
            .map_err(sq)?;
        }
        tx.commit().map_err(sq)?;
    }
    let applied: Vec<i64> = {
        let mut st = conn
            .prepare("SELECT version FROM schema_migrations ORDER BY version")
            .map_err(sq)?;
        st.query_map([], |r| r.get(0))
            .map_err(sq)?
            .collect::<Result<_, _>>()
            .map_err(sq)?
    };
    if let Some(&unknown) = applied
        .iter()
        .find(|v| !MIGRATIONS.iter().any(|m| m.version == **v))
    {
        return Err(StorageError::TooNew {
            path: path.to_path_buf(),
            found: unknown,
            known,
        });
    }
    let mut todo: Vec<&Migration> = MIGRATIONS
        .iter()
        .filter(|m| !applied.contains(&m.version))
        .collect();
    todo.sort_by_key(|m| m.version);
    for m in todo {
        let tx = conn.transaction().map_err(sq)?;
        tx.execute_batch(m.sql).map_err(sq)?;
        tx.execute(
            "INSERT INTO schema_migrations (version, applied_ns) VALUES (?1, ?2)",
            params![m.version, now_ns()],
        )
        .map_err(sq)?;
        let highest: i64 = tx
            .query_row("SELECT MAX(version) FROM schema_migrations", [], |r| {
                r.get(0)
            })
            .map_err(sq)?;
        tx.pragma_update(None, "user_version", highest)
            .map_err(sq)?;
        tx.commit().map_err(sq)?;
    }
    Ok(())
}

/// The schema version this build creates (its highest migration).
pub fn schema_version() -> i64 {
    MIGRATIONS.iter().map(|m| m.version).max().unwrap_or(0)
}

/// One stored pass, as listed by `wayside passes`.
#[derive(Debug, Clone, Serialize)]
pub struct PassRow {
    pub pass_id: String,
    pub site_id: String,
    pub status: String,
    pub start: Option<String>,
    pub direction: Option<String>,
    pub speed_kmh: Option<f64>,
    pub axle_count: Option<i64>,
    pub vehicle_count: Option<i64>,
    pub train_identified: bool,
    pub train_number: Option<String>,
    pub operator: Option<i64>,
    pub operation_number: Option<i64>,
    pub total_load_kn: Option<f64>,
    pub mass_t: Option<f64>,
    pub uplink_pending: bool,
    /// Alarms the pass raised.
    pub alarm_count: i64,
}

/// A channel's newest health figures: (channel ID, zero kN, drift kN, noise kN).
pub type HealthRow = (String, Option<f64>, Option<f64>, Option<f64>);

/// Read-only access for queries (`wayside passes`, the demo summary, tests).
#[derive(Debug)]
pub struct Reader {
    pub(crate) conn: Connection,
    pub(crate) path: PathBuf,
}

impl Reader {
    pub fn open(path: &Path) -> Result<Reader, StorageError> {
        if !path.exists() {
            return Err(StorageError::Sqlite {
                path: path.to_path_buf(),
                source: rusqlite::Error::SqliteFailure(
                    rusqlite::ffi::Error::new(rusqlite::ffi::SQLITE_CANTOPEN),
                    Some("no such database file".into()),
                ),
            });
        }
        Ok(Reader {
            conn: open_connection(path, true)?,
            path: path.to_path_buf(),
        })
    }

    pub(crate) fn sq(&self) -> impl Fn(rusqlite::Error) -> StorageError + '_ {
        move |source| StorageError::Sqlite {
            path: self.path.clone(),
            source,
        }
    }

    /// Every pass, oldest first.
    pub fn passes(&self) -> Result<Vec<PassRow>, StorageError> {
        self.passes_filtered(&crate::PassFilter::default())
    }

    /// The train report of a stored pass, built from its rows.
    pub fn report(
        &self,
        site: &SiteConfig,
        pass_id: &str,
    ) -> Result<wayside_messages::TrainReport, StorageError> {
        report::train_report(&self.conn, site, pass_id, "").map_err(self.sq())
    }

    /// The stored report payload still waiting in the outbox, if any.
    pub fn outbox_len(&self) -> Result<i64, StorageError> {
        self.conn
            .query_row(COUNT_PENDING, [], |r| r.get(0))
            .map_err(self.sq())
    }

    /// The newest health figures of every channel.
    pub fn latest_health(&self) -> Result<Vec<HealthRow>, StorageError> {
        let mut st = self
            .conn
            .prepare(
                "SELECT channel_id, zero_kn, drift_kn, noise_kn FROM channel_health h
                 WHERE t_ns = (SELECT MAX(t_ns) FROM channel_health WHERE channel_id = h.channel_id)
                 ORDER BY channel_id",
            )
            .map_err(self.sq())?;
        let rows = st
            .query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)))
            .map_err(self.sq())?;
        rows.collect::<Result<Vec<_>, _>>().map_err(self.sq())
    }

    /// Number of complete passes.
    pub fn complete_passes(&self) -> Result<i64, StorageError> {
        self.conn
            .query_row(
                "SELECT COUNT(*) FROM passes WHERE status = 'complete'",
                [],
                |r| r.get(0),
            )
            .map_err(self.sq())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use wayside_types::REFERENCE_SITE_TOML;
    use wayside_types::payload::{ResultKind, TrainId};

    fn site_in(dir: &Path) -> SiteConfig {
        let mut s = SiteConfig::from_toml_str(REFERENCE_SITE_TOML, Path::new(".")).expect("site");
        s.override_data_dir(dir.to_path_buf());
        s
    }

    fn tmp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("wayside-db-{tag}-{}", uuid::Uuid::new_v4()));
        std::fs::create_dir_all(&d).expect("tmp");
        d
    }

    fn axle(pass: [u8; 16], index: u32, load: f32) -> ResultMessage {
        let mut r = ResultMessage::new(ResultKind::Axle, pass);
        r.axle_index = index;
        r.t_ns = 1_000 + index as i64;
        r.direction = 1;
        r.speed_mps = 20.0;
        r.wheels[0].vertical_kn = load;
        r.wheels[1].vertical_kn = load + 1.0;
        r
    }

    #[test]
    fn open_sets_and_verifies_wal_and_migrates_once() {
        let dir = tmp("wal");
        let site = site_in(&dir);
        drop(Store::open(&site).expect("open"));
        let store = Store::open(&site).expect("reopen is a no-op migration");
        let mode: String = store
            .conn
            .query_row("PRAGMA journal_mode", [], |r| r.get(0))
            .expect("pragma");
        assert_eq!(mode, "wal");
        let v: i64 = store
            .conn
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .expect("v");
        assert_eq!(v, schema_version());
        drop(store);
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn a_database_from_before_the_migrations_table_gets_only_the_missing_migrations() {
        let dir = tmp("legacy");
        let site = site_in(&dir);
        let path = site.storage.database_path();
        // The old runner: migrations 1..=5 in order, counted by user_version.
        {
            let mut c = Connection::open(&path).expect("raw");
            for m in MIGRATIONS.iter().filter(|m| m.version <= 5) {
                let tx = c.transaction().expect("tx");
                tx.execute_batch(m.sql).expect("migration");
                tx.pragma_update(None, "user_version", m.version)
                    .expect("v");
                tx.commit().expect("commit");
            }
            c.execute(
                "INSERT INTO outbox (message_id, kind, topic, payload, priority, created_ns)
                 VALUES ('m1', 'alarm', 't', '{\"pass_id\": \"p1\"}', 0, 1)",
                [],
            )
            .expect("legacy outbox row");
        }
        let mut store = Store::open(&site).expect("migrates");
        let applied: Vec<i64> = {
            let mut st = store
                .conn()
                .prepare("SELECT version FROM schema_migrations ORDER BY version")
                .expect("prepare");
            st.query_map([], |r| r.get(0))
                .expect("query")
                .collect::<Result<_, _>>()
                .expect("rows")
        };
        let all: Vec<i64> = MIGRATIONS.iter().map(|m| m.version).collect();
        assert_eq!(applied, all);
        // Migration 7 filled the new column from the payload.
        let pass: Option<String> = store
            .conn()
            .query_row(
                "SELECT pass_id FROM outbox WHERE message_id = 'm1'",
                [],
                |r| r.get(0),
            )
            .expect("row");
        assert_eq!(pass.as_deref(), Some("p1"));
        drop(store);
        // A version this build does not know is refused, whatever the gap.
        let c = Connection::open(&path).expect("raw");
        c.execute("INSERT INTO schema_migrations VALUES (6000, 0)", [])
            .expect("unknown version");
        drop(c);
        let err = Store::open(&site).expect_err("refused");
        assert!(
            matches!(err, StorageError::TooNew { found: 6000, .. }),
            "{err}"
        );
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn a_full_database_reports_disk_full_and_takes_writes_again_when_space_returns() {
        let dir = tmp("full");
        let site = site_in(&dir);
        let mut store = Store::open(&site).expect("open");
        let pages: i64 = store
            .conn
            .query_row("PRAGMA page_count", [], |r| r.get(0))
            .expect("pages");
        // SQLite's page limit stands in for the file system here; the
        // end-to-end test fills a real tmpfs.
        let _: i64 = store
            .conn
            .query_row(&format!("PRAGMA max_page_count = {}", pages + 3), [], |r| {
                r.get(0)
            })
            .expect("limit");
        let pass = [9u8; 16];
        let mut err = None;
        for i in 1..=2000 {
            if let Err(e) = store.record_axle(&axle(pass, i, 60.0)) {
                err = Some((i, e));
                break;
            }
        }
        let (failed_at, err) = err.expect("the database filled up");
        assert!(err.is_disk_full(), "{err}");
        assert_eq!(
            err.sqlite_code().map(|c| c & 0xff),
            Some(rusqlite::ffi::SQLITE_FULL)
        );
        let text = err.to_string();
        assert!(
            text.contains("wayside.db") && text.contains("full"),
            "{text}"
        );
        // The failed axle left nothing behind (its transaction rolled back).
        let n: i64 = store
            .conn
            .query_row(
                "SELECT COUNT(*) FROM axles WHERE axle_index = ?1",
                [failed_at],
                |r| r.get(0),
            )
            .expect("count");
        assert_eq!(n, 0);
        let _: i64 = store
            .conn
            .query_row("PRAGMA max_page_count = 1000000", [], |r| r.get(0))
            .expect("limit");
        store
            .record_axle(&axle(pass, failed_at, 60.0))
            .expect("space returned");
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn a_batch_is_one_transaction_that_a_refused_write_leaves_no_part_of() {
        let dir = tmp("batch");
        let site = site_in(&dir);
        let mut store = Store::open(&site).expect("open");
        let pass = [7u8; 16];
        let count = |store: &Store| -> i64 {
            store
                .conn
                .query_row("SELECT COUNT(*) FROM axles", [], |r| r.get(0))
                .expect("count")
        };
        store.begin_batch().expect("begin");
        for i in 1..=3 {
            store.record_axle(&axle(pass, i, 60.0)).expect("axle");
        }
        store.commit_batch().expect("commit");
        assert_eq!(count(&store), 3);
        // A batch that fills the database part-way: none of it is kept.
        let pages: i64 = store
            .conn
            .query_row("PRAGMA page_count", [], |r| r.get(0))
            .expect("pages");
        let _: i64 = store
            .conn
            .query_row(&format!("PRAGMA max_page_count = {}", pages + 3), [], |r| {
                r.get(0)
            })
            .expect("limit");
        store.begin_batch().expect("begin");
        let mut refused = None;
        for i in 4..=2000 {
            if let Err(e) = store.record_axle(&axle(pass, i, 60.0)) {
                refused = Some(e);
                break;
            }
        }
        assert!(refused.expect("the database filled up").is_disk_full());
        store.rollback_batch();
        assert_eq!(count(&store), 3);
        // Space returns: the next batch is written whole, and a record
        // outside a batch is its own transaction again.
        let _: i64 = store
            .conn
            .query_row("PRAGMA max_page_count = 1000000", [], |r| r.get(0))
            .expect("limit");
        store.begin_batch().expect("begin");
        for i in 4..=6 {
            store.record_axle(&axle(pass, i, 60.0)).expect("axle");
        }
        store.commit_batch().expect("commit");
        store.record_axle(&axle(pass, 7, 60.0)).expect("alone");
        assert!(store.conn.is_autocommit());
        assert_eq!(count(&store), 7);
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn a_newer_database_is_refused_untouched() {
        let dir = tmp("new");
        let site = site_in(&dir);
        drop(Store::open(&site).expect("open"));
        let c = Connection::open(site.storage.database_path()).expect("raw");
        c.pragma_update(None, "user_version", 99).expect("bump");
        drop(c);
        let err = Store::open(&site).expect_err("refused");
        assert!(
            matches!(err, StorageError::TooNew { found: 99, .. }),
            "{err}"
        );
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn a_completed_pass_and_its_report_land_together_and_ack_removes_it() {
        let dir = tmp("pass");
        let site = site_in(&dir);
        let mut store = Store::open(&site).expect("open");
        let pass = [7u8; 16];
        store.record_axle(&axle(pass, 1, 60.0)).expect("axle 1");
        store.record_axle(&axle(pass, 2, 61.0)).expect("axle 2");
        let mut v = ResultMessage::new(ResultKind::Vehicle, pass);
        v.vehicle_index = 1;
        v.axle_index = 1;
        v.axle_count = 2;
        v.total_load_kn = 243.0;
        store.record_vehicle(&v).expect("vehicle");
        assert_eq!(store.outbox_len().expect("len"), 0);
        let mut p = ResultMessage::new(ResultKind::Pass, pass);
        p.axle_count = 2;
        p.direction = 1;
        p.train = TrainId {
            valid: 1,
            train_number: 42,
            suffix: b'K',
            ..TrainId::UNIDENTIFIED
        };
        let id = store.complete_pass(&p).expect("complete");
        assert_eq!(store.outbox_len().expect("len"), 1);

        let reader = Reader::open(store.path()).expect("reader");
        let rows = reader.passes().expect("passes");
        assert_eq!(rows.len(), 1);
        assert!(rows[0].uplink_pending);
        assert_eq!(rows[0].train_number.as_deref(), Some("42K"));
        let payload: String = store
            .conn
            .query_row(
                "SELECT payload FROM outbox WHERE message_id = ?1",
                [&id],
                |r| r.get(0),
            )
            .expect("payload");
        let report: wayside_messages::TrainReport = serde_json::from_str(&payload).expect("report");
        assert_eq!(report.message_id, id);
        assert_eq!(report.axles.len(), 2);
        assert_eq!(report.axles[0].vehicle, Some(1));
        assert_eq!(report.axles[0].wheels[0].side.as_deref(), Some("left"));
        assert_eq!(report.axles[0].wheels[1].rail, "B");

        assert!(store.ack(&id).expect("ack"));
        assert!(!store.ack(&id).expect("second ack is harmless"));
        assert_eq!(store.outbox_len().expect("len"), 0);
        assert!(!reader.passes().expect("passes")[0].uplink_pending);
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn loads_that_contradict_their_detection_are_not_valid_and_neither_is_the_report() {
        use wayside_types::payload::{result_flags, wheel_flags};
        let dir = tmp("implausible");
        let site = site_in(&dir);
        let mut store = Store::open(&site).expect("open");
        let pass = [9u8; 16];
        store.record_axle(&axle(pass, 1, 60.0)).expect("axle 1");
        let mut bad = axle(pass, 2, 0.1);
        bad.flags |= result_flags::IMPLAUSIBLE_LOADS;
        for w in &mut bad.wheels {
            w.flags |= wheel_flags::IMPLAUSIBLE;
        }
        store.record_axle(&bad).expect("axle 2");
        let mut p = ResultMessage::new(ResultKind::Pass, pass);
        p.axle_count = 2;
        p.direction = 1;
        p.flags = result_flags::IMPLAUSIBLE_LOADS;
        store.complete_pass(&p).expect("complete");
        let reader = Reader::open(store.path()).expect("reader");
        let report = reader.report(&site, &uuid_text(&pass)).expect("report");
        assert!(!report.validity.valid);
        assert!(
            report
                .validity
                .flags
                .contains(&"implausible_loads".to_string()),
            "{:?}",
            report.validity.flags
        );
        assert!(report.axles[0].valid && report.axles[0].wheels.iter().all(|w| w.valid));
        assert!(!report.axles[1].valid);
        for w in &report.axles[1].wheels {
            assert!(!w.valid);
            assert_eq!(w.flags, vec!["implausible".to_string()]);
        }
        let _ = std::fs::remove_dir_all(dir);
    }
}
