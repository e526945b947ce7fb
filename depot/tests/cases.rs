//! Alarm cases from stored readings, on both stores: a flat that grows,
//! is turned away by clean passes and comes back.

use serde_json::Value;
use wayside_depot::cases::{CaseRow, Limits, list_cases, rebuild_cases};
use wayside_depot::testing::{PgServer, at_time, message_id, store_message, train_report};
use wayside_depot::{StoreUrl, cases_csv, cases_text};

const WHEEL: &str = "218124712173:1:L";

/// One pass a day of the same wagon; its wheel 1:L's peak each day.
fn passes() -> Vec<Value> {
    let peaks = [
        66.0, 220.0, 370.0, 66.0, 67.0, 65.0, 66.0, 64.0, 66.0, 410.0,
    ];
    peaks
        .iter()
        .enumerate()
        .map(|(d, peak)| {
            let start = format!("2026-11-{:02}T08:00:00Z", d + 1);
            let mut r = at_time(train_report(2), &message_id(0x0c, d as u64), &start, 40);
            r["pass_id"] = Value::from(message_id(0x0d, d as u64));
            // axles[1] is axle 1 of the wagon (B end leading), wheels[1]
            // its left wheel.
            r["axles"][1]["wheels"][1]["peak_kn"] = Value::from(*peak);
            r
        })
        .collect()
}

fn cases_of(store: &StoreUrl, reverse: bool) -> Vec<CaseRow> {
    let mut p = passes();
    if reverse {
        p.reverse();
    }
    for r in &p {
        assert!(store_message(store, "wayside/K12/pass", r));
    }
    let r = rebuild_cases(store, &Limits::default()).expect("rebuild");
    assert_eq!((r.subjects, r.cases, r.open), (1, 2, 1));
    list_cases(store, false, None, None).expect("list")
}

#[test]
fn a_growing_flat_opens_escalates_closes_and_returns_alike_on_both_stores() {
    let dir = tempfile::tempdir().expect("tmp");
    let lite = cases_of(&StoreUrl::from(dir.path().join("depot.db")), false);
    assert_eq!(lite.len(), 2);
    let (back, first) = (&lite[0], &lite[1]);
    assert_eq!(first.subject, WHEEL);
    assert_eq!(first.kind, "wheel_impact");
    assert_eq!((first.level, first.level_name.as_str()), (2, "maintenance"));
    assert_eq!(first.counts, [2, 1, 0]);
    assert_eq!(first.close_reason.as_deref(), Some("clean_passes"));
    assert_eq!(first.max_value, Some(370.0));
    assert_eq!((back.state.as_str(), back.level), ("open", 3));
    assert_eq!(back.vehicle_number, "218124712173");
    // Arrived newest first on PostgreSQL: the same cases.
    let pg = PgServer::start();
    assert_eq!(cases_of(&pg.store(), true), lite);
    let open = list_cases(pg.store(), true, None, Some("218124712173")).expect("open ones");
    assert_eq!(open.len(), 1);
    let text = cases_text(&lite);
    assert!(
        text.contains("clean passes") && text.contains("maintenance"),
        "{text}"
    );
    let csv = cases_csv(&lite);
    assert_eq!(csv.lines().count(), 3);
    assert!(
        csv.lines()
            .nth(2)
            .is_some_and(|l| l.contains(",clean_passes,2,1,0,")),
        "{csv}"
    );
}
