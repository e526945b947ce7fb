//! The database: checking, storing and deriving.

use super::*;
use crate::testing::train_report;
use crate::{report, report_text};
use rusqlite::{Connection, params};
use serde_json::Value;
use wayside_messages::Validator;

/// The SQLite file as a consumer opens it, for looking inside.
fn open_db(path: &Path, read_only: bool) -> Result<Connection, DepotError> {
    let mut c = open_sqlite(path, read_only)?;
    if !read_only {
        crate::sql::block_on(migrations::migrate(&mut c))
            .expect("a runtime")
            .map_err(|source| DepotError::Db {
                store: path.display().to_string(),
                source,
            })?;
    }
    Ok(c)
}

/// Stores through the store's own code on an open connection.
fn store(
    conn: &mut Connection,
    topic: &str,
    a: &Checked,
    text: &str,
) -> Result<Stored, StoreError> {
    let c = std::mem::replace(conn, Connection::open_in_memory().expect("memory"));
    let mut s = Store {
        url: StoreUrl::Sqlite("test.db".into()),
        db: Db::Lite(c),
        limits: Default::default(),
    };
    let r = crate::sql::block_on(s.store(topic, a, text)).expect("a runtime");
    if let Db::Lite(c) = s.db {
        *conn = c;
    }
    r
}

fn open_for_reading(db: &Path, version: i64) -> Result<Store, DepotError> {
    crate::sql::block_on(Store::open_for_reading(&db.into(), version)).expect("a runtime")
}

fn alarm(site: &str) -> Value {
    serde_json::json!({
        "schema": "wayside/alarm/v1",
        "message_id": "0190a000-0000-7000-8000-000000000001",
        "site_id": site,
        "pass_id": "0190a000-0000-7000-8000-0000000000ff",
        "time": "2026-01-01T00:00:01.5Z",
        "train": {"identified": true, "operator": 9, "train_number": "8103", "operation_number": 55},
        "kind": "wheel_flat", "level": 2, "level_name": "maintenance",
        "axle_index": 12, "vehicle_index": 4, "rail": "A", "side": "left",
        "value": 210.0, "limit": 180.0, "unit": "kN", "speed_kmh": 60.0
    })
}

#[test]
fn checks_reject_with_a_reason_and_accept_a_valid_alarm() {
    let schemas = Validator::new().expect("schemas");
    let ok = serde_json::to_vec(&alarm("K12")).expect("json");
    let a = schemas
        .check("wayside/K12/alarm", &ok, 1 << 20)
        .expect("valid");
    assert_eq!(a.kind, MessageKind::Alarm);
    let reason = |topic: &str, payload: &[u8], max: usize| {
        schemas
            .check(topic, payload, max)
            .expect_err("rejected")
            .reason
    };
    assert_eq!(reason("wayside/K12/alarm", &ok, 100), "oversized");
    assert_eq!(reason("wayside/K12/other", &ok, 1 << 20), "topic");
    assert_eq!(reason("wayside/K12", &ok, 1 << 20), "topic");
    assert_eq!(
        reason("wayside/K12/alarm", b"\xff\xfe{", 1 << 20),
        "not_json"
    );
    assert_eq!(reason("wayside/K12/pass", &ok, 1 << 20), "schema");
    assert_eq!(reason("wayside/K99/alarm", &ok, 1 << 20), "site_mismatch");
    let mut bad = alarm("K12");
    bad["level"] = serde_json::json!(7);
    let bad = serde_json::to_vec(&bad).expect("json");
    let r = schemas
        .check("wayside/K12/alarm", &bad, 1 << 20)
        .expect_err("invalid");
    assert_eq!(r.reason, "invalid");
    assert!(r.detail.contains("/level"), "{}", r.detail);
}

#[test]
fn reports_of_both_versions_are_accepted_and_each_checked_by_its_own_schema() {
    let schemas = Validator::new().expect("schemas");
    let check = |r: &Value| {
        schemas.check(
            "wayside/K12/pass",
            &serde_json::to_vec(r).expect("json"),
            1 << 20,
        )
    };
    for version in [1, 2] {
        let a = check(&train_report(version)).expect("valid");
        assert_eq!(a.kind, MessageKind::TrainReport);
    }
    // A version 1 report that calls itself version 2 lacks the names.
    let mut v1_as_v2 = train_report(1);
    v1_as_v2["schema"] = serde_json::json!("wayside/train-report/v2");
    let r = check(&v1_as_v2).expect_err("v2 requires the new fields");
    assert_eq!(r.reason, "invalid");
    // Version 1 does not know version 2's fields.
    let mut v2_as_v1 = train_report(2);
    v2_as_v1["schema"] = serde_json::json!("wayside/train-report/v1");
    assert_eq!(
        check(&v2_as_v1).expect_err("extra fields").reason,
        "invalid"
    );
    // A wheel key that is not one.
    let mut bad_key = train_report(2);
    bad_key["axles"][0]["wheels"][0]["key"] = serde_json::json!("218124712173:2");
    let r = check(&bad_key).expect_err("bad key");
    assert!(r.detail.contains("/axles/0/wheels/0/key"), "{}", r.detail);
    let mut unknown = train_report(2);
    unknown["schema"] = serde_json::json!("wayside/train-report/v3");
    assert_eq!(check(&unknown).expect_err("unknown").reason, "schema");
}

#[test]
fn a_message_is_stored_once_and_its_duplicate_counted() {
    let dir = tempfile::tempdir().expect("tmp");
    let db = dir.path().join("depot.db");
    let mut conn = open_db(&db, false).expect("open");
    let schemas = Validator::new().expect("schemas");
    let text = serde_json::to_string(&alarm("K12")).expect("json");
    let a = schemas
        .check("wayside/K12/alarm", text.as_bytes(), 1 << 20)
        .expect("valid");
    assert_eq!(
        store(&mut conn, "wayside/K12/alarm", &a, &text).expect("store"),
        Stored::New
    );
    assert_eq!(
        store(&mut conn, "wayside/K12/alarm", &a, &text).expect("store"),
        Stored::Duplicate
    );
    drop(conn);
    let r = report(&db, 5).expect("report");
    assert_eq!(r.sites.len(), 1);
    assert_eq!(r.sites[0].alarms, 1);
    assert_eq!(
        r.sites[0].alarms_by_level,
        vec![("maintenance".to_string(), 1)]
    );
    assert_eq!(r.duplicates, vec![("alarm".to_string(), 1)]);
    assert!(report_text(&r).contains("site K12: 0 passes, 1 alarms (1 maintenance)"));
}

fn stored(db: &Path, report: &Value) -> bool {
    crate::testing::store_message(db, "wayside/K12/pass", report)
}

fn count(db: &Path, sql: &str) -> i64 {
    let conn = open_db(db, true).expect("open");
    conn.query_row(sql, [], |r| r.get(0)).expect(sql)
}

fn strings(db: &Path, sql: &str) -> Vec<Option<String>> {
    let conn = open_db(db, true).expect("open");
    let mut st = conn.prepare(sql).expect(sql);
    st.query_map([], |r| r.get(0))
        .expect(sql)
        .collect::<Result<_, _>>()
        .expect(sql)
}

#[test]
fn a_v2_report_gives_one_reading_per_wheel_under_its_key() {
    let dir = tempfile::tempdir().expect("tmp");
    let db = dir.path().join("depot.db");
    assert!(stored(&db, &train_report(2)));
    assert_eq!(count(&db, "SELECT COUNT(*) FROM wheel_readings"), 4);
    assert_eq!(
        strings(
            &db,
            "SELECT wheel_key FROM wheel_readings ORDER BY axle_index, rail"
        ),
        [
            "218124712173:2:R",
            "218124712173:2:L",
            "218124712173:1:R",
            "218124712173:1:L"
        ]
        .map(|k| Some(k.to_string()))
    );
    assert_eq!(
        strings(
            &db,
            "SELECT wheel_key || ' ' || vehicle_number || ' ' || axle_in_vehicle || ' ' || side FROM wheels ORDER BY 1"
        ),
        [
            "218124712173:1:L 218124712173 1 L",
            "218124712173:1:R 218124712173 1 R",
            "218124712173:2:L 218124712173 2 L",
            "218124712173:2:R 218124712173 2 R"
        ]
        .map(|k| Some(k.to_string()))
    );
    let conn = open_db(&db, true).expect("open");
    let (number, class, first, last): (String, String, String, String) = conn
        .query_row(
            "SELECT number, class, first_seen, last_seen FROM vehicles",
            [],
            |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)),
        )
        .expect("the vehicle");
    assert_eq!((number.as_str(), class.as_str()), ("218124712173", "wagon"));
    assert_eq!(
        (first.as_str(), last.as_str()),
        ("2026-01-01T00:00:01.5Z", "2026-01-01T00:00:01.5Z")
    );
    let (position, orientation, source, load): (i64, String, String, f64) = conn
        .query_row(
            "SELECT position, orientation, identity_source, load_kn FROM vehicle_passes",
            [],
            |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)),
        )
        .expect("the vehicle's pass");
    assert_eq!(
        (position, orientation.as_str(), source.as_str(), load),
        (1, "b_leading", "tag", 260.0)
    );
    let (speed, peak, qp, valid): (f64, f64, f64, bool) = conn
        .query_row(
            "SELECT speed_kmh, peak_kn, qp, valid FROM wheel_readings WHERE wheel_key = '218124712173:1:L'",
            [],
            |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)),
        )
        .expect("a reading");
    assert_eq!((speed, peak, qp, valid), (80.0, 66.0, 0.05, true));
}

/// A v2 report of a vehicle no tag or booking named.
fn unnamed(mut r: Value) -> Value {
    let v = &mut r["vehicles"][0];
    v["number"] = Value::Null;
    v["class"] = Value::Null;
    v["orientation"] = Value::Null;
    v["identity_source"] = serde_json::json!("none");
    v["tag_reads"] = serde_json::json!(0);
    for a in r["axles"].as_array_mut().expect("axles") {
        a["axle_in_vehicle"] = Value::Null;
        for w in a["wheels"].as_array_mut().expect("wheels") {
            w["key"] = Value::Null;
        }
    }
    r
}

#[test]
fn unnamed_and_v1_vehicles_keep_their_readings_without_keys() {
    for (name, report) in [
        ("v2 unnamed", unnamed(train_report(2))),
        ("v1", train_report(1)),
    ] {
        let dir = tempfile::tempdir().expect("tmp");
        let db = dir.path().join("depot.db");
        assert!(stored(&db, &report), "{name}");
        assert_eq!(
            count(
                &db,
                "SELECT COUNT(*) FROM wheel_readings WHERE wheel_key IS NULL"
            ),
            4,
            "{name}"
        );
        assert_eq!(
            count(&db, "SELECT COUNT(*) FROM wheel_readings"),
            4,
            "{name}"
        );
        assert_eq!(count(&db, "SELECT COUNT(*) FROM wheels"), 0, "{name}");
        assert_eq!(count(&db, "SELECT COUNT(*) FROM vehicles"), 0, "{name}");
        assert_eq!(
            count(
                &db,
                "SELECT COUNT(*) FROM vehicle_passes WHERE vehicle_number IS NULL AND position = 1"
            ),
            1,
            "{name}"
        );
        assert_eq!(count(&db, "SELECT COUNT(*) FROM passes"), 1, "{name}");
    }
}

#[test]
fn a_report_stored_twice_gives_its_readings_once() {
    let dir = tempfile::tempdir().expect("tmp");
    let db = dir.path().join("depot.db");
    assert!(stored(&db, &train_report(2)));
    assert!(!stored(&db, &train_report(2)), "the second is a duplicate");
    assert_eq!(count(&db, "SELECT COUNT(*) FROM wheel_readings"), 4);
    assert_eq!(count(&db, "SELECT COUNT(*) FROM vehicle_passes"), 1);
    assert_eq!(
        count(
            &db,
            "SELECT value FROM counters WHERE name = 'duplicates.train_report'"
        ),
        1
    );
}

#[test]
fn a_vehicle_is_first_and_last_seen_by_event_time_whatever_the_arrival_order() {
    let dir = tempfile::tempdir().expect("tmp");
    let db = dir.path().join("depot.db");
    let at = |id: &str, t: &str| crate::testing::at_time(train_report(2), id, t, 100);
    // The newest pass arrives first, the oldest last.
    for (id, t) in [
        (
            "0190a000-0000-7000-8000-000000000013",
            "2026-03-01T08:00:00Z",
        ),
        (
            "0190a000-0000-7000-8000-000000000012",
            "2026-02-01T08:00:00Z",
        ),
        (
            "0190a000-0000-7000-8000-000000000011",
            "2026-01-01T08:00:00Z",
        ),
    ] {
        assert!(stored(&db, &at(id, t)));
    }
    assert_eq!(
        strings(&db, "SELECT first_seen || ' ' || last_seen FROM vehicles"),
        [Some(
            "2026-01-01T08:00:00.100Z 2026-03-01T08:00:00.100Z".to_string()
        )]
    );
    assert_eq!(count(&db, "SELECT COUNT(*) FROM wheel_readings"), 12);
}

#[test]
fn a_report_whose_keys_contradict_its_vehicles_is_refused_with_the_field() {
    let dir = tempfile::tempdir().expect("tmp");
    let db = dir.path().join("depot.db");
    let schemas = Validator::new().expect("schemas");
    let mut conn = open_db(&db, false).expect("open");
    let refused = |r: &Value, conn: &mut Connection| {
        let text = serde_json::to_string(r).expect("json");
        let a = schemas
            .check("wayside/K12/pass", text.as_bytes(), 1 << 20)
            .expect("the schema accepts it");
        match store(conn, "wayside/K12/pass", &a, &text) {
            Err(StoreError::Report(e)) => e.to_string(),
            other => panic!("stored: {other:?}"),
        }
    };
    let mut other_vehicle = train_report(2);
    other_vehicle["axles"][1]["wheels"][0]["key"] = serde_json::json!("948004230017:1:R");
    let e = refused(&other_vehicle, &mut conn);
    assert!(
        e.starts_with("/axles/1/wheels/0/key: key 948004230017:1:R names vehicle 948004230017"),
        "{e}"
    );
    let mut bad_check_digit = train_report(2);
    bad_check_digit["axles"][0]["wheels"][1]["key"] = serde_json::json!("218124712174:2:L");
    let e = refused(&bad_check_digit, &mut conn);
    assert!(
        e.contains("/axles/0/wheels/1/key") && e.contains("check digit"),
        "{e}"
    );
    let mut other_axle = train_report(2);
    other_axle["axles"][0]["axle_in_vehicle"] = serde_json::json!(1);
    let e = refused(&other_axle, &mut conn);
    assert!(e.contains("names axle 2"), "{e}");
    let mut bad_time = train_report(2);
    bad_time["axles"][1]["time"] = serde_json::json!("2026-02-30T00:00:00Z");
    assert!(refused(&bad_time, &mut conn).starts_with("/axles/1/time: "));
    drop(conn);
    assert_eq!(
        count(&db, "SELECT COUNT(*) FROM messages"),
        0,
        "nothing half-stored"
    );
}

/// A database as a depot before migration 3 left it: a v2 and a v1 report
/// (in `messages` and `passes`, no readings) and a waveform (undated).
fn version_2_database(db: &Path) -> Waveform {
    let mut conn = Connection::open(db).expect("open");
    super::migrations::migrate_to(&mut conn, 2).expect("migrations 1-2");
    let v1 = crate::testing::at_time(
        train_report(1),
        "0190a000-0000-7000-8000-000000000021",
        "2025-12-01T00:00:00Z",
        50,
    );
    for r in [train_report(2), v1] {
        conn.execute(
            "INSERT INTO messages (message_id, site_id, kind, topic, received_ns, payload)
             VALUES (?1, 'K12', 'train_report', 'wayside/K12/pass', 1, ?2)",
            params![r["message_id"].as_str(), r.to_string()],
        )
        .expect("message");
        conn.execute(
            "INSERT INTO passes (message_id, site_id, pass_id, received_ns, identified, axle_count,
                 vehicle_count, valid) VALUES (?1, 'K12', ?2, 1, 0, 2, 1, 1)",
            params![r["message_id"].as_str(), r["pass_id"].as_str()],
        )
        .expect("pass");
    }
    let w = crate::testing::waveform(1_767_225_601_000_000_000);
    conn.execute(
        "INSERT INTO waveforms (message_id, site_id, pass_id, received_ns, channels, bytes, payload)
         VALUES (?1, 'K12', ?2, 1, 1, 0, ?3)",
        params![w.message_id, w.pass_id, w.to_arrow_ipc().expect("arrow")],
    )
    .expect("waveform");
    w
}

#[test]
fn migration_3_derives_the_readings_of_the_reports_already_stored() {
    let dir = tempfile::tempdir().expect("tmp");
    let db = dir.path().join("depot.db");
    version_2_database(&db);
    drop(open_db(&db, false).expect("migrate"));
    assert_eq!(count(&db, "PRAGMA user_version"), 5);
    assert_eq!(count(&db, "SELECT COUNT(*) FROM wheel_readings"), 8);
    assert_eq!(
        count(&db, "SELECT COUNT(*) FROM waveform_ids"),
        1,
        "migration 4 files the waveform's ID"
    );
    assert_eq!(
        count(
            &db,
            "SELECT COUNT(*) FROM wheel_readings WHERE wheel_key IS NOT NULL"
        ),
        4
    );
    assert_eq!(count(&db, "SELECT COUNT(*) FROM vehicles"), 1);
    assert_eq!(count(&db, "SELECT COUNT(*) FROM wheels"), 4);
    assert_eq!(count(&db, "SELECT COUNT(*) FROM vehicle_passes"), 2);
    assert_eq!(
        count(&db, "SELECT pass_start_ns FROM waveforms"),
        1_767_225_601_000_000_000,
        "the waveform dated by its first sample"
    );
    // What arrives after the migration joins what was derived by it.
    let later = crate::testing::at_time(
        train_report(2),
        "0190a000-0000-7000-8000-000000000022",
        "2026-02-01T00:00:00Z",
        50,
    );
    assert!(stored(&db, &later));
    assert_eq!(
        count(
            &db,
            "SELECT COUNT(*) FROM wheel_readings WHERE wheel_key = '218124712173:1:L'"
        ),
        2
    );
    // Opening again migrates nothing twice.
    drop(open_db(&db, false).expect("reopen"));
    assert_eq!(count(&db, "SELECT COUNT(*) FROM wheel_readings"), 12);
}

#[test]
fn a_query_of_a_database_before_migration_3_says_how_to_upgrade_it() {
    let dir = tempfile::tempdir().expect("tmp");
    let db = dir.path().join("depot.db");
    version_2_database(&db);
    let e = open_for_reading(&db, 3).expect_err("too old");
    let text = e.to_string();
    assert!(
        text.contains("schema version 2") && text.contains("wayside-depot consume"),
        "{text}"
    );
    assert_eq!(
        count(&db, "PRAGMA user_version"),
        2,
        "a query does not migrate"
    );
}
