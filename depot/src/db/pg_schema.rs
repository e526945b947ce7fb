//! The depot's tables on PostgreSQL: the same tables and columns as on
//! SQLite at schema version 4, in PostgreSQL's types, with the two tables
//! that grow by the year partitioned by month of event time.
//!
//! `wheel_readings` (one row per wheel per pass: about 1.6 million a day
//! for 100 sites) is partitioned by `time_ns`, `waveforms` (the largest
//! by bytes) by `pass_start_ns`. Waveform retention drops a whole month
//! at once and deletes rows only in the month it cuts through; readings
//! are kept (a month of them can be dropped by hand, as a table). A month's
//! partition is made just before its first row ([`ensure_month`]);
//! undated waveforms go to a default partition of their own.

use std::collections::HashSet;
use std::sync::Mutex;

use crate::sql::{SqlError, Tx};
use crate::time::{days_from_civil, month_of};

/// The version the baseline script makes, the SQLite schema's equal.
pub(super) const BASELINE: i64 = 4;

const BASELINE_SQL: &str = "CREATE TABLE schema_version (version BIGINT NOT NULL);
    CREATE TABLE messages (
        message_id TEXT PRIMARY KEY,
        site_id TEXT NOT NULL,
        kind TEXT NOT NULL CHECK (kind IN ('train_report', 'alarm', 'health', 'status')),
        topic TEXT NOT NULL,
        received_ns BIGINT NOT NULL,
        payload TEXT NOT NULL
    );
    CREATE INDEX messages_by_site ON messages(site_id, received_ns);
    CREATE TABLE passes (
        message_id TEXT PRIMARY KEY REFERENCES messages(message_id),
        site_id TEXT NOT NULL,
        pass_id TEXT NOT NULL,
        received_ns BIGINT NOT NULL,
        identified BOOLEAN NOT NULL,
        train_number TEXT,
        start_time TEXT,
        end_time TEXT,
        direction TEXT,
        speed_kmh DOUBLE PRECISION,
        axle_count BIGINT NOT NULL,
        vehicle_count BIGINT NOT NULL,
        mass_t DOUBLE PRECISION,
        valid BOOLEAN NOT NULL
    );
    CREATE INDEX passes_by_site ON passes(site_id, start_time);
    CREATE TABLE alarms (
        message_id TEXT PRIMARY KEY REFERENCES messages(message_id),
        site_id TEXT NOT NULL,
        pass_id TEXT NOT NULL,
        received_ns BIGINT NOT NULL,
        time TEXT NOT NULL,
        kind TEXT NOT NULL,
        level BIGINT NOT NULL,
        level_name TEXT NOT NULL,
        axle_index BIGINT,
        vehicle_index BIGINT,
        rail TEXT,
        side TEXT,
        value DOUBLE PRECISION,
        limit_value DOUBLE PRECISION,
        unit TEXT,
        train_number TEXT
    );
    CREATE INDEX alarms_by_pass ON alarms(pass_id);
    CREATE INDEX alarms_by_site ON alarms(site_id, time);
    CREATE TABLE site_status (
        site_id TEXT PRIMARY KEY,
        status TEXT NOT NULL,
        reason TEXT,
        time TEXT NOT NULL,
        outbox_pending BIGINT,
        message_id TEXT NOT NULL,
        received_ns BIGINT NOT NULL,
        time_ns BIGINT,
        connection_opened_ns BIGINT,
        last_of_connection BIGINT
    );
    CREATE TABLE rejects (
        id BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
        received_ns BIGINT NOT NULL,
        topic TEXT NOT NULL,
        reason TEXT NOT NULL,
        detail TEXT NOT NULL,
        bytes BIGINT NOT NULL
    );
    CREATE TABLE counters (
        name TEXT PRIMARY KEY,
        value BIGINT NOT NULL
    );
    CREATE TABLE waveform_ids (message_id TEXT PRIMARY KEY);
    CREATE TABLE waveforms (
        message_id TEXT NOT NULL,
        site_id TEXT NOT NULL,
        pass_id TEXT NOT NULL,
        received_ns BIGINT NOT NULL,
        channels BIGINT NOT NULL,
        bytes BIGINT NOT NULL,
        payload BYTEA NOT NULL,
        pass_start_ns BIGINT
    ) PARTITION BY RANGE (pass_start_ns);
    CREATE TABLE waveforms_undated PARTITION OF waveforms DEFAULT;
    CREATE INDEX waveforms_by_pass ON waveforms(site_id, pass_id);
    CREATE INDEX waveforms_by_start ON waveforms(pass_start_ns);
    CREATE TABLE vehicles (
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
        axle_in_vehicle BIGINT NOT NULL,
        side TEXT NOT NULL CHECK (side IN ('L', 'R'))
    );
    CREATE INDEX wheels_by_vehicle ON wheels(vehicle_number);
    CREATE TABLE vehicle_passes (
        message_id TEXT NOT NULL REFERENCES messages(message_id),
        position BIGINT NOT NULL,
        site_id TEXT NOT NULL,
        pass_id TEXT NOT NULL,
        time TEXT,
        time_ns BIGINT,
        train_number TEXT,
        direction TEXT,
        vehicle_number TEXT,
        orientation TEXT,
        identity_source TEXT,
        tag_reads BIGINT,
        axle_count BIGINT NOT NULL,
        load_kn DOUBLE PRECISION,
        mass_t DOUBLE PRECISION,
        PRIMARY KEY (message_id, position)
    );
    CREATE INDEX vehicle_passes_by_number ON vehicle_passes(vehicle_number, time_ns);
    CREATE INDEX vehicle_passes_by_time ON vehicle_passes(time_ns);
    CREATE TABLE wheel_readings (
        message_id TEXT NOT NULL REFERENCES messages(message_id),
        axle_index BIGINT NOT NULL,
        rail TEXT NOT NULL CHECK (rail IN ('A', 'B')),
        site_id TEXT NOT NULL,
        pass_id TEXT NOT NULL,
        time TEXT NOT NULL,
        time_ns BIGINT NOT NULL,
        train_number TEXT,
        direction TEXT,
        speed_kmh DOUBLE PRECISION,
        vehicle_number TEXT,
        vehicle_position BIGINT,
        orientation TEXT,
        identity_source TEXT,
        axle_in_vehicle BIGINT,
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
        PRIMARY KEY (message_id, axle_index, rail, time_ns)
    ) PARTITION BY RANGE (time_ns);
    CREATE INDEX wheel_readings_by_key ON wheel_readings(wheel_key, time_ns);
    CREATE INDEX wheel_readings_by_site ON wheel_readings(site_id, time_ns);
    INSERT INTO schema_version (version) VALUES (4);
    -- A report's JSON compresses with LZ4 at a fraction of pglz's cost,
    -- where the server has it; a waveform file is LZ4 inside already.
    DO $$ BEGIN
        ALTER TABLE messages ALTER COLUMN payload SET COMPRESSION lz4;
    EXCEPTION WHEN OTHERS THEN NULL;
    END $$;
    ALTER TABLE waveforms ALTER COLUMN payload SET STORAGE EXTERNAL;";

/// Migrations after the baseline, shared with SQLite from version 5 on.
const LATER: &[&str] = &[super::migrations::MIGRATION_5];

/// The schema version this build writes on PostgreSQL.
pub(super) const VERSION: i64 = BASELINE + LATER.len() as i64;

/// Any number to serialise the depot's migrations on one server: every
/// consumer starting at once waits for the first to finish.
const MIGRATION_LOCK: i64 = 0x7761_7973_6964_6531;

/// Creates or upgrades the schema; returns the version found first.
pub(super) async fn migrate(tx: &mut Tx<'_>) -> Result<i64, SqlError> {
    tx.batch(&format!("SELECT pg_advisory_xact_lock({MIGRATION_LOCK})"))
        .await?;
    let found = version(tx).await?;
    if found == 0 {
        tx.batch(BASELINE_SQL).await?;
    }
    for (i, sql) in LATER.iter().enumerate() {
        let v = BASELINE + 1 + i as i64;
        if v > found.max(BASELINE) {
            tx.batch(sql).await?;
            tx.exec(
                "UPDATE schema_version SET version = ?1",
                crate::sql::args![v],
            )
            .await?;
        }
    }
    Ok(found)
}

/// The schema version of a server's depot database (0: none yet).
pub(super) async fn version(tx: &mut Tx<'_>) -> Result<i64, SqlError> {
    let exists: bool = tx
        .scalar(
            "SELECT EXISTS (SELECT 1 FROM pg_tables WHERE schemaname = current_schema()
                 AND tablename = 'schema_version')",
            &[],
        )
        .await?;
    if !exists {
        return Ok(0);
    }
    tx.scalar("SELECT MAX(version) FROM schema_version", &[])
        .await
}

/// The UTC month holding `ns`: its first day's start and the next's, in
/// ns, and its name (`y2026m12`).
pub(crate) fn month_bounds(ns: i64) -> (i64, i64, String) {
    let (y, m) = month_of(ns);
    let (ny, nm) = if m == 12 { (y + 1, 1) } else { (y, m + 1) };
    let day_ns = 86_400_000_000_000i64;
    // Saturating: the last month that nanoseconds reach (April 2262)
    // ends past them.
    (
        days_from_civil(y, m, 1).saturating_mul(day_ns),
        days_from_civil(ny, nm, 1).saturating_mul(day_ns),
        format!("y{y:04}m{m:02}"),
    )
}

/// The months this process has made or found, by server and table, so
/// that each is made once.
static MADE: Mutex<Option<HashSet<String>>> = Mutex::new(None);

/// Makes the month partition of `table` for `ns` on the server `server`
/// if it does not exist, in its own transaction before the rows' (DDL
/// takes a lock on the whole table that the rows' transaction should not
/// hold).
pub(crate) async fn ensure_month(
    session: &mut crate::sql::Session<'_>,
    server: &str,
    table: &str,
    ns: i64,
) -> Result<(), SqlError> {
    let (from, to, name) = month_bounds(ns);
    let part = format!("{table}_{name}");
    let key = format!("{server} {part}");
    // Waveforms are looked up every time (one per pass): their default
    // partition would take a row of a month dropped behind this process's
    // back, silently, where readings fail and are retried.
    if table != "waveforms"
        && MADE
            .lock()
            .map(|m| m.as_ref().is_some_and(|s| s.contains(&key)))
            .unwrap_or(false)
    {
        return Ok(());
    }
    let mut tx = session.begin().await?;
    // Two consumers making the same month at once: the second waits for
    // the first's lock, then finds it there.
    tx.batch(&format!(
        "SELECT pg_advisory_xact_lock({MIGRATION_LOCK});
         CREATE TABLE IF NOT EXISTS {part} PARTITION OF {table} FOR VALUES FROM ({from}) TO ({to})"
    ))
    .await?;
    tx.commit().await?;
    if let Ok(mut m) = MADE.lock() {
        m.get_or_insert_with(HashSet::new).insert(key);
    }
    Ok(())
}

/// Forgets the months made, after an insert found its month missing
/// (dropped by hand or by retention): the next attempt makes it again.
pub(crate) fn forget_months() {
    if let Ok(mut m) = MADE.lock() {
        *m = None;
    }
}
