//! A site's status by event time: whatever order a site's status
//! messages and last will reach the depot (several consumers, a broker
//! that delivers a will late), the depot ends at the same status.

use serde_json::{Value, json};
use wayside_depot::testing::{PgServer, message_id, store_message};
use wayside_depot::{StoreUrl, report};

const A: &str = "2026-12-01T08:00:00Z";
const B: &str = "2026-12-01T09:00:00Z";

fn status(site: &str, n: u64, status: &str, reason: &str, time: &str, opened: &str) -> Value {
    json!({
        "schema": "wayside/status/v2", "message_id": message_id(7, n), "site_id": site,
        "status": status, "reason": reason, "time": time, "connection_opened": opened
    })
}

/// Connection A: online, then dropped (its will, dated by A's opening);
/// connection B: online.
fn day(site: &str, base: u64) -> Vec<Value> {
    vec![
        status(
            site,
            base + 1,
            "online",
            "connected",
            "2026-12-01T08:00:01Z",
            A,
        ),
        status(site, base + 2, "offline", "connection_lost", A, A),
        status(
            site,
            base + 3,
            "online",
            "connected",
            "2026-12-01T09:00:01Z",
            B,
        ),
    ]
}

fn permutations(n: usize) -> Vec<Vec<usize>> {
    if n == 1 {
        return vec![vec![0]];
    }
    let mut out = Vec::new();
    for p in permutations(n - 1) {
        for i in 0..n {
            let mut q = p.clone();
            q.insert(i, n - 1);
            out.push(q);
        }
    }
    out
}

/// Every order of the day's messages, each for a site of its own; then
/// the site's status.
fn statuses_in_every_order(
    store: &StoreUrl,
    prefix: &str,
    messages: fn(&str, u64) -> Vec<Value>,
) -> Vec<(String, Option<String>, Option<String>)> {
    let n = messages("X", 0).len();
    for (k, order) in permutations(n).iter().enumerate() {
        let site = format!("{prefix}{k:02}");
        let m = messages(&site, 10 * k as u64);
        for &i in order {
            assert!(store_message(
                store,
                &format!("wayside/{site}/health"),
                &m[i]
            ));
        }
    }
    report(store, 1)
        .expect("report")
        .sites
        .into_iter()
        .filter(|s| s.site_id.starts_with(prefix))
        .map(|s| (s.site_id, s.status, s.status_reason))
        .collect()
}

fn check(store: &StoreUrl) {
    let sites = statuses_in_every_order(store, "K", day);
    assert_eq!(sites.len(), 6, "every order of three messages");
    for (site, status, reason) in sites {
        assert_eq!(
            (status.as_deref(), reason.as_deref()),
            (Some("online"), Some("connected")),
            "site {site}: the later connection's status wins"
        );
    }
    // Without connection B: the will outranks what was sent on A, however
    // early it arrives.
    let dropped = |site: &str, base: u64| {
        let mut d = day(site, base + 500);
        d.pop();
        d
    };
    let sites = statuses_in_every_order(store, "L", dropped);
    assert_eq!(sites.len(), 2);
    for (site, status, reason) in sites {
        assert_eq!(
            (status.as_deref(), reason.as_deref()),
            (Some("offline"), Some("connection_lost")),
            "site {site}"
        );
    }
}

#[test]
fn a_sites_status_is_the_same_whatever_the_order_of_arrival_on_sqlite() {
    let dir = tempfile::tempdir().expect("tmp");
    check(&StoreUrl::from(dir.path().join("depot.db")));
}

#[test]
fn a_sites_status_is_the_same_whatever_the_order_of_arrival_on_postgres() {
    let pg = PgServer::start();
    check(&pg.store());
}

fn health(site: &str, n: u64, time: &str, opened: &str) -> Value {
    json!({
        "schema": "wayside/health/v2", "message_id": message_id(8, n), "site_id": site,
        "status": "online", "time": time, "outbox_pending": 0, "channels": [],
        "storage": null, "connection_opened": opened
    })
}

/// A site's health snapshot goes out again on its next connection under
/// the same message ID, stamped with that connection: the copy is a
/// duplicate, and still says the site is up again.
fn resent_snapshot(store: &StoreUrl) {
    let topic = "wayside/R01/health";
    let snapshot = "2026-12-01T08:30:00Z";
    assert!(store_message(store, topic, &health("R01", 1, snapshot, A)));
    assert!(store_message(
        store,
        topic,
        &status("R01", 2, "offline", "connection_lost", A, A)
    ));
    assert!(
        !store_message(store, topic, &health("R01", 1, snapshot, B)),
        "the same ID"
    );
    let r = report(store, 1).expect("report");
    let s = r
        .sites
        .iter()
        .find(|s| s.site_id == "R01")
        .expect("the site");
    assert_eq!(
        (s.status.as_deref(), s.status_reason.as_deref()),
        (Some("online"), None)
    );
}

#[test]
fn a_snapshot_sent_again_on_a_new_connection_brings_the_site_back_on_both_stores() {
    let dir = tempfile::tempdir().expect("tmp");
    resent_snapshot(&StoreUrl::from(dir.path().join("depot.db")));
    let pg = PgServer::start();
    resent_snapshot(&pg.store());
}
