//! The schema's versions (`PRAGMA user_version`): each migration runs once,
//! in its own transaction with what it derives from the data already there.
//!
//! Migrations are never edited once released; a change is a new one.
//! PostgreSQL starts at version 4 from one script with the same tables
//! ([`super::pg_schema`]); later versions are written for both.

use wayside_messages::Waveform;

use super::readings::{derive, insert};
use crate::sql::{SqlError, Tx, args};

/// What a migration fills in from the rows already there, after its SQL.
#[derive(Debug, Clone, Copy)]
enum Then {
    Nothing,
    Backfill3,
}

/// One schema version: its SQL, then what it fills in from existing rows.
pub(super) struct Migration {
    sql: &'static str,
    then: Then,
}

impl Migration {
    const fn sql(sql: &'static str) -> Migration {
        Migration {
            sql,
            then: Then::Nothing,
        }
    }
}

const MIGRATIONS: &[Migration] = &[
    // 1: every accepted message, the passes and alarms in columns, the
    // sites' status, rejects and counters.
    Migration::sql(
        "CREATE TABLE messages (
        message_id TEXT PRIMARY KEY,
        site_id TEXT NOT NULL,
        kind TEXT NOT NULL CHECK (kind IN ('train_report', 'alarm', 'health', 'status')),
        topic TEXT NOT NULL,
        received_ns INTEGER NOT NULL,
        payload TEXT NOT NULL
    );
    CREATE TABLE passes (
        message_id TEXT PRIMARY KEY REFERENCES messages(message_id),
        site_id TEXT NOT NULL,
        pass_id TEXT NOT NULL,
        received_ns INTEGER NOT NULL,
        identified INTEGER NOT NULL,
        train_number TEXT,
        start_time TEXT,
        end_time TEXT,
        direction TEXT,
        speed_kmh REAL,
        axle_count INTEGER NOT NULL,
        vehicle_count INTEGER NOT NULL,
        mass_t REAL,
        valid INTEGER NOT NULL
    );
    CREATE INDEX passes_by_site ON passes(site_id, start_time);
    CREATE TABLE alarms (
        message_id TEXT PRIMARY KEY REFERENCES messages(message_id),
        site_id TEXT NOT NULL,
        pass_id TEXT NOT NULL,
        received_ns INTEGER NOT NULL,
        time TEXT NOT NULL,
        kind TEXT NOT NULL,
        level INTEGER NOT NULL,
        level_name TEXT NOT NULL,
        axle_index INTEGER,
        vehicle_index INTEGER,
        rail TEXT,
        side TEXT,
        value REAL,
        limit_value REAL,
        unit TEXT,
        train_number TEXT
    );
    CREATE INDEX alarms_by_pass ON alarms(pass_id);
    CREATE TABLE site_status (
        site_id TEXT PRIMARY KEY,
        status TEXT NOT NULL,
        reason TEXT,
        time TEXT NOT NULL,
        outbox_pending INTEGER,
        message_id TEXT NOT NULL,
        received_ns INTEGER NOT NULL
    );
    CREATE TABLE rejects (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        received_ns INTEGER NOT NULL,
        topic TEXT NOT NULL,
        reason TEXT NOT NULL,
        detail TEXT NOT NULL,
        bytes INTEGER NOT NULL
    );
    CREATE TABLE counters (
        name TEXT PRIMARY KEY,
        value INTEGER NOT NULL
    );",
    ),
    // 2: each pass's waveform file (Arrow IPC, `wayside/waveform/v1`), kept
    // as received, beside the pass's report.
    Migration::sql(
        "CREATE TABLE waveforms (
        message_id TEXT PRIMARY KEY,
        site_id TEXT NOT NULL,
        pass_id TEXT NOT NULL,
        received_ns INTEGER NOT NULL,
        channels INTEGER NOT NULL,
        bytes INTEGER NOT NULL,
        payload BLOB NOT NULL
    );
    CREATE INDEX waveforms_by_pass ON waveforms(site_id, pass_id);",
    ),
    // 3: vehicle identity (issue #23): the vehicles and wheels by their
    // names, each pass's vehicles and every wheel reading, derived from
    // the train reports already stored; each waveform's event time.
    Migration {
        sql: MIGRATION_3,
        then: Then::Backfill3,
    },
    // 4: the network depot (issue #25): a ledger of waveform message IDs
    // (PostgreSQL partitions waveforms by time, and a partitioned table
    // cannot be unique on the ID alone), the event-time order of a site's
    // status, and time indexes for retention.
    Migration::sql(MIGRATION_4),
    // 5: alarm cases (issue #26), derived from the readings and people's
    // actions; the same on PostgreSQL.
    Migration::sql(MIGRATION_5),
];

/// Schema 5, for both stores.
pub(super) const MIGRATION_5: &str = "CREATE TABLE cases (
        case_id TEXT PRIMARY KEY,
        kind TEXT NOT NULL CHECK (kind IN ('wheel_impact', 'hot_bearing', 'high_qp', 'overload', 'imbalance')),
        subject TEXT NOT NULL,
        vehicle_number TEXT NOT NULL,
        state TEXT NOT NULL CHECK (state IN ('open', 'closed')),
        level BIGINT NOT NULL,
        level_name TEXT NOT NULL,
        acknowledged_level BIGINT,
        opened_ns BIGINT NOT NULL,
        first_exceedance_ns BIGINT NOT NULL,
        last_exceedance_ns BIGINT NOT NULL,
        closed_ns BIGINT,
        close_reason TEXT CHECK (close_reason IN ('repair', 'clean_passes', 'manual')),
        count_l1 BIGINT NOT NULL,
        count_l2 BIGINT NOT NULL,
        count_l3 BIGINT NOT NULL,
        clean_run BIGINT NOT NULL,
        readings BIGINT NOT NULL,
        max_value DOUBLE PRECISION,
        last_value DOUBLE PRECISION,
        unit TEXT NOT NULL,
        predicted_level BIGINT,
        predicted_ns BIGINT,
        prediction_basis TEXT
    );
    CREATE INDEX cases_by_subject ON cases(kind, subject, opened_ns);
    CREATE INDEX cases_by_vehicle ON cases(vehicle_number, opened_ns);
    CREATE INDEX cases_by_state ON cases(state, level, last_exceedance_ns);
    CREATE INDEX cases_open_by_subject ON cases(subject, state);
    CREATE TABLE case_events (
        case_id TEXT NOT NULL,
        seq BIGINT NOT NULL,
        time_ns BIGINT NOT NULL,
        what TEXT NOT NULL,
        level BIGINT NOT NULL,
        who TEXT NOT NULL,
        comment TEXT,
        PRIMARY KEY (case_id, seq)
    );
    CREATE TABLE case_actions (
        action_id TEXT PRIMARY KEY,
        kind TEXT NOT NULL,
        subject TEXT NOT NULL,
        time_ns BIGINT NOT NULL,
        recorded_ns BIGINT NOT NULL,
        who TEXT NOT NULL,
        action TEXT NOT NULL CHECK (action IN ('acknowledge', 'close', 'repair')),
        repair TEXT,
        comment TEXT
    );
    CREATE INDEX case_actions_by_subject ON case_actions(kind, subject, time_ns);
    CREATE TABLE vehicle_imbalance (
        message_id TEXT NOT NULL,
        position BIGINT NOT NULL,
        vehicle_number TEXT NOT NULL,
        site_id TEXT NOT NULL,
        time_ns BIGINT NOT NULL,
        imbalance_percent DOUBLE PRECISION NOT NULL,
        PRIMARY KEY (message_id, position)
    );
    CREATE INDEX vehicle_imbalance_by_number ON vehicle_imbalance(vehicle_number, time_ns);
    CREATE TABLE limits (
        id BIGINT PRIMARY KEY CHECK (id = 1),
        body TEXT NOT NULL,
        loaded_ns BIGINT NOT NULL
    );";

const MIGRATION_4: &str = "CREATE TABLE waveform_ids (message_id TEXT PRIMARY KEY);
    INSERT INTO waveform_ids (message_id) SELECT message_id FROM waveforms;
    ALTER TABLE site_status ADD COLUMN time_ns BIGINT;
    ALTER TABLE site_status ADD COLUMN connection_opened_ns BIGINT;
    ALTER TABLE site_status ADD COLUMN last_of_connection INTEGER;
    CREATE INDEX wheel_readings_by_time ON wheel_readings(time_ns);
    CREATE INDEX vehicle_passes_by_time ON vehicle_passes(time_ns);";

const MIGRATION_3: &str = "CREATE TABLE vehicles (
        number TEXT PRIMARY KEY,
        class TEXT,
        owner TEXT,
        first_seen TEXT NOT NULL,
        first_seen_ns BIGINT NOT NULL,
        last_seen TEXT NOT NULL,
        last_seen_ns BIGINT NOT NULL
    );
    CREATE TABLE wheels (
        wheel_key TEXT PRIMARY KEY,
        vehicle_number TEXT NOT NULL,
        axle_in_vehicle INTEGER NOT NULL,
        side TEXT NOT NULL CHECK (side IN ('L', 'R'))
    );
    CREATE INDEX wheels_by_vehicle ON wheels(vehicle_number);
    CREATE TABLE vehicle_passes (
        message_id TEXT NOT NULL REFERENCES messages(message_id),
        position INTEGER NOT NULL,
        site_id TEXT NOT NULL,
        pass_id TEXT NOT NULL,
        time TEXT,
        time_ns BIGINT,
        train_number TEXT,
        direction TEXT,
        vehicle_number TEXT,
        orientation TEXT,
        identity_source TEXT,
        tag_reads INTEGER,
        axle_count INTEGER NOT NULL,
        load_kn DOUBLE PRECISION,
        mass_t DOUBLE PRECISION,
        PRIMARY KEY (message_id, position)
    );
    CREATE INDEX vehicle_passes_by_number ON vehicle_passes(vehicle_number, time_ns);
    CREATE TABLE wheel_readings (
        message_id TEXT NOT NULL REFERENCES messages(message_id),
        axle_index INTEGER NOT NULL,
        rail TEXT NOT NULL CHECK (rail IN ('A', 'B')),
        site_id TEXT NOT NULL,
        pass_id TEXT NOT NULL,
        time TEXT NOT NULL,
        time_ns BIGINT NOT NULL,
        train_number TEXT,
        direction TEXT,
        speed_kmh DOUBLE PRECISION,
        vehicle_number TEXT,
        vehicle_position INTEGER,
        orientation TEXT,
        identity_source TEXT,
        axle_in_vehicle INTEGER,
        side TEXT,
        wheel_key TEXT,
        vertical_kn DOUBLE PRECISION,
        peak_kn DOUBLE PRECISION,
        lateral_kn DOUBLE PRECISION,
        qp DOUBLE PRECISION,
        impact_kn DOUBLE PRECISION,
        box_above_ambient_k DOUBLE PRECISION,
        accel_peak_mps2 DOUBLE PRECISION,
        valid BOOLEAN NOT NULL,
        flags TEXT NOT NULL,
        PRIMARY KEY (message_id, axle_index, rail)
    );
    CREATE INDEX wheel_readings_by_key ON wheel_readings(wheel_key, time_ns);
    CREATE INDEX wheel_readings_by_site ON wheel_readings(site_id, time_ns);
    ALTER TABLE waveforms ADD COLUMN pass_start_ns BIGINT;
    CREATE INDEX waveforms_by_start ON waveforms(pass_start_ns);";

/// Derives migration 3's tables from every train report already stored,
/// as if each had arrived after it (order does not matter: everything is
/// by event time), and dates each stored waveform by its first sample.
///
/// A stored report the derivation refuses (its identity contradicts
/// itself) keeps its message and pass and gets no readings: it was
/// accepted once and must not stop the depot from starting.
async fn backfill_3(tx: &mut Tx<'_>) -> Result<(), SqlError> {
    let mut skipped = 0u64;
    let reports = tx
        .query(
            "SELECT message_id, payload FROM messages WHERE kind = 'train_report' ORDER BY message_id",
            &[],
        )
        .await?;
    for row in reports {
        let (id, payload): (String, String) = (row.get(0)?, row.get(1)?);
        let derived = serde_json::from_str(&payload)
            .map_err(super::readings::ReportError::from)
            .and_then(|m| derive(&m));
        match derived {
            Ok(d) => insert(tx, &d).await?,
            Err(e) => {
                skipped += 1;
                tracing::warn!(message_id = %id, error = %e, "a stored train report gives no wheel readings");
            }
        }
    }
    let files = tx
        .query("SELECT message_id, payload FROM waveforms", &[])
        .await?;
    for row in files {
        let (id, payload): (String, Vec<u8>) = (row.get(0)?, row.get(1)?);
        // Stored waveforms were checked on arrival; one that no longer
        // decodes stays undated and is never pruned.
        if let Some(ns) = Waveform::from_arrow_ipc(&payload)
            .ok()
            .and_then(|w| super::first_sample_ns(&w))
        {
            tx.exec(
                "UPDATE waveforms SET pass_start_ns = ?1 WHERE message_id = ?2",
                args![ns, id],
            )
            .await?;
        }
    }
    if skipped > 0 {
        tracing::warn!(
            skipped,
            "train reports without wheel readings after migration 3"
        );
    }
    Ok(())
}

/// Brings a SQLite database to this build's version. Each step reads the
/// version inside its own write transaction, so two consumers starting
/// together on one file run each migration once.
pub(super) async fn migrate(conn: &mut rusqlite::Connection) -> Result<(), SqlError> {
    loop {
        let mut tx = crate::sql::Tx::Lite(
            conn.transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)?,
        );
        let version: i64 = tx.scalar("PRAGMA user_version", &[]).await?;
        let Some(m) = MIGRATIONS.get(version.max(0) as usize) else {
            return Ok(());
        };
        tx.batch(m.sql).await?;
        if let Then::Backfill3 = m.then {
            backfill_3(&mut tx).await?;
        }
        tx.batch(&format!("PRAGMA user_version = {}", version + 1))
            .await?;
        tx.commit().await?;
    }
}

/// The schema version this build writes.
pub(super) const VERSION: i64 = MIGRATIONS.len() as i64;

/// Opens the database at an older schema version, for the migration
/// tests: the migrations up to `version` only.
#[cfg(test)]
pub(super) fn migrate_to(conn: &mut rusqlite::Connection, version: usize) -> rusqlite::Result<()> {
    for (i, m) in MIGRATIONS.iter().enumerate().take(version) {
        let tx = conn.transaction()?;
        tx.execute_batch(m.sql)?;
        tx.pragma_update(None, "user_version", (i + 1) as i64)?;
        tx.commit()?;
    }
    Ok(())
}
