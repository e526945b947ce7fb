//! The PostgreSQL store against a real server of the test's own: the same
//! answers as SQLite for the same messages, migrations, month partitions
//! and exactly-once storage under concurrent writers.

use std::path::Path;
use std::sync::Arc;

use serde_json::Value;
use wayside_depot::testing::{
    PgServer, at_time, store_message, store_waveform_file, train_report, waveform,
};
use wayside_depot::{StoreUrl, report, vehicle_history, wheel_history};

const KEY: &str = "218124712173:1:L";
const NUMBER: &str = "218124712173";

/// A month of one site's reports of one wagon, two of them in the next
/// month, one duplicated, with alarms and status messages.
fn messages() -> Vec<(String, Value)> {
    let mut out = Vec::new();
    for (i, day) in [
        "2026-11-03",
        "2026-11-17",
        "2026-11-30",
        "2026-12-01",
        "2026-12-09",
    ]
    .iter()
    .enumerate()
    {
        let id = format!("0190a000-0000-7000-8000-0000000001{i:02}");
        let mut r = at_time(train_report(2), &id, &format!("{day}T08:00:00Z"), 40);
        r["pass_id"] = Value::from(format!("0190a000-0000-7000-8000-0000000002{i:02}"));
        out.push(("wayside/K12/pass".to_string(), r));
    }
    out.push(out[1].clone());
    out
}

fn fill(store: &StoreUrl) -> (usize, usize) {
    let mut new = 0;
    let mut dup = 0;
    for (topic, m) in messages() {
        if store_message(store, &topic, &m) {
            new += 1;
        } else {
            dup += 1;
        }
    }
    (new, dup)
}

#[test]
fn postgres_gives_the_same_answers_as_sqlite_for_the_same_messages() {
    let pg = PgServer::start();
    let dir = tempfile::tempdir().expect("tmp");
    let lite = StoreUrl::from(dir.path().join("depot.db"));
    assert_eq!(fill(&lite), (5, 1));
    assert_eq!(fill(&pg.store()), (5, 1));
    let (a, b) = (
        report(&lite, 10).expect("sqlite"),
        report(pg.store(), 10).expect("pg"),
    );
    assert_eq!(a.sites.len(), 1);
    assert_eq!(a.sites[0].passes, 5);
    assert_eq!(a, b);
    let (a, b) = (
        wheel_history(&lite, KEY).expect("sqlite"),
        wheel_history(pg.store(), KEY).expect("pg"),
    );
    assert_eq!(a.readings.len(), 5);
    assert_eq!(a, b);
    let (a, b) = (
        vehicle_history(&lite, NUMBER).expect("sqlite"),
        vehicle_history(pg.store(), NUMBER).expect("pg"),
    );
    assert_eq!(a.passes.len(), 5);
    assert_eq!(a, b);
}

fn psql(pg: &PgServer, sql: &str) -> String {
    let out = std::process::Command::new("psql")
        .args(["-X", "-A", "-t", "-q", "-d", &pg.url(), "-c", sql])
        .output()
        .expect("run psql");
    assert!(
        out.status.success(),
        "psql {sql}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

#[test]
fn wheel_readings_and_waveforms_go_to_partitions_by_month_of_event_time() {
    let pg = PgServer::start();
    fill(&pg.store());
    // November 2026 and December 2026, by the readings' own times.
    assert_eq!(
        psql(&pg, "SELECT string_agg(c.relname || ':' || (SELECT COUNT(*) FROM wheel_readings w WHERE w.tableoid = c.oid), ',' ORDER BY c.relname)
                   FROM pg_inherits i JOIN pg_class c ON c.oid = i.inhrelid
                   JOIN pg_class p ON p.oid = i.inhparent WHERE p.relname = 'wheel_readings'"),
        "wheel_readings_y2026m11:12,wheel_readings_y2026m12:8"
    );
    assert!(store_waveform_file(
        pg.store(),
        &waveform(1_764_576_000_000_000_000)
    ));
    assert!(
        !store_waveform_file(pg.store(), &waveform(1_764_576_000_000_000_000)),
        "a duplicate"
    );
    assert_eq!(
        psql(&pg, "SELECT tableoid::regclass FROM waveforms"),
        "waveforms_y2025m12"
    );
}

#[test]
fn consumers_starting_together_make_the_schema_once() {
    let pg = Arc::new(PgServer::start());
    let threads: Vec<_> = (0..4)
        .map(|_| {
            let pg = pg.clone();
            std::thread::spawn(move || {
                store_message(pg.store(), "wayside/K12/pass", &train_report(2))
            })
        })
        .collect();
    let new: usize = threads
        .into_iter()
        .map(|t| usize::from(t.join().expect("join")))
        .sum();
    assert_eq!(new, 1, "one of four stores of one message is new");
    assert_eq!(psql(&pg, "SELECT version FROM schema_version"), "5");
    assert_eq!(psql(&pg, "SELECT COUNT(*) FROM messages"), "1");
    assert_eq!(
        psql(
            &pg,
            "SELECT value FROM counters WHERE name = 'duplicates.train_report'"
        ),
        "3"
    );
}

#[test]
fn writers_racing_on_the_same_messages_store_each_once() {
    let pg = Arc::new(PgServer::start());
    store_message(pg.store(), "wayside/K12/pass", &train_report(1));
    let threads: Vec<_> = (0..3)
        .map(|_| {
            let pg = pg.clone();
            std::thread::spawn(move || fill(&pg.store()))
        })
        .collect();
    let mut new = 0;
    let mut dup = 0;
    for t in threads {
        let (n, d) = t.join().expect("join");
        new += n;
        dup += d;
    }
    assert_eq!((new, dup), (5, 13));
    assert_eq!(psql(&pg, "SELECT COUNT(*) FROM messages"), "6");
    assert_eq!(
        psql(
            &pg,
            "SELECT COUNT(*) FROM wheel_readings WHERE wheel_key IS NOT NULL"
        ),
        "20"
    );
    assert_eq!(
        psql(
            &pg,
            "SELECT value FROM counters WHERE name = 'duplicates.train_report'"
        ),
        "13"
    );
}

#[test]
fn a_store_url_names_its_engine_and_hides_its_password() {
    let u: StoreUrl = "postgres://depot:secret@db.example:5432/wayside"
        .parse()
        .expect("url");
    assert_eq!(u.to_string(), "postgres://depot@db.example:5432/wayside");
    assert_eq!(
        "sqlite:/var/lib/depot.db"
            .parse::<StoreUrl>()
            .expect("sqlite"),
        StoreUrl::from(Path::new("/var/lib/depot.db"))
    );
    assert_eq!(
        "depot.db".parse::<StoreUrl>().expect("path"),
        StoreUrl::from(Path::new("depot.db"))
    );
    let e = "mysql://x".parse::<StoreUrl>().expect_err("no such store");
    assert!(e.to_string().contains("postgres://"), "{e}");
}

/// A train longer than one statement's arguments (160 wheels, two
/// statements of readings): every wheel on both stores.
#[test]
fn a_long_train_of_named_wagons_is_stored_with_every_wheel_on_both_stores() {
    let pg = PgServer::start();
    let dir = tempfile::tempdir().expect("tmp");
    let lite = StoreUrl::from(dir.path().join("depot.db"));
    let r = wayside_depot::testing::site_train("S07", 7, 3, 20, 654_000);
    for store in [lite, pg.store()] {
        assert!(store_message(&store, "wayside/S07/pass", &r));
        let h = vehicle_history(&store, "318066540002").expect("history");
        assert_eq!(h.passes.len(), 1);
        assert_eq!(h.wheel_keys.len(), 8);
        let last = wheel_history(&store, "318066540184:4:R").expect("the last wagon");
        assert_eq!(last.readings.len(), 1, "{store}");
    }
    assert_eq!(psql(&pg, "SELECT COUNT(*) FROM wheel_readings"), "160");
}

#[test]
fn retention_drops_months_wholly_past_it_and_deletes_rows_in_the_month_it_cuts() {
    use std::time::{Duration, UNIX_EPOCH};
    let pg = PgServer::start();
    let day = 86_400_000_000_000i64;
    // 2026-12-24T00:00:00Z, and the retention of 30 days cuts 2026-11-24.
    let now_ns = 1_798_070_400_000_000_000i64;
    let now = UNIX_EPOCH + Duration::from_nanos(now_ns as u64);
    for t in [
        now_ns - 400 * day,
        now_ns - 34 * day,
        now_ns - 26 * day,
        now_ns - day,
    ] {
        assert!(store_waveform_file(pg.store(), &waveform(t)));
    }
    let parts = "SELECT string_agg(c.relname, ',' ORDER BY c.relname) FROM pg_inherits i
                 JOIN pg_class c ON c.oid = i.inhrelid JOIN pg_class p ON p.oid = i.inhparent
                 WHERE p.relname = 'waveforms'";
    assert_eq!(
        psql(&pg, parts),
        "waveforms_undated,waveforms_y2025m11,waveforms_y2026m11,waveforms_y2026m12"
    );
    let keep = wayside_depot::WaveformRetention::days(30).expect("30 days");
    let p = wayside_depot::prune_waveforms(pg.store(), keep, now).expect("prune");
    assert_eq!(p.waveforms, 2);
    assert_eq!(p.before, "2026-11-24T00:00:00.000Z");
    assert_eq!(
        psql(&pg, parts),
        "waveforms_undated,waveforms_y2026m11,waveforms_y2026m12",
        "November 2025 dropped whole"
    );
    assert_eq!(psql(&pg, "SELECT COUNT(*) FROM waveforms"), "2");
    assert_eq!(
        psql(&pg, "SELECT COUNT(*) FROM waveform_ids"),
        "4",
        "a pruned file's ID still makes a late copy a duplicate"
    );
    assert!(!store_waveform_file(
        pg.store(),
        &waveform(now_ns - 400 * day)
    ));
}
