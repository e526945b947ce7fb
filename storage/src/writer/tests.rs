use wayside_types::payload::{ResultKind, ResultMessage, TrainId};

use super::*;
use crate::Reader;
use crate::error::Chain;
use crate::test_support::{axle, site_in, tmp};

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
    // The top-level text names the database; the cause ("database or disk
    // is full") is in the chain below it.
    assert!(err.to_string().contains("wayside.db"), "{err}");
    let text = Chain(&err).to_string();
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
