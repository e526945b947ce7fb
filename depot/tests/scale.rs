//! Three depot consumers sharing one MQTT 5 subscription, storing into one
//! PostgreSQL server: real `wayside-depot` processes, a real mosquitto and
//! a real server, each killed or restarted mid-stream.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use wayside_depot::testing::{ConsumerProcess, Mosquitto, PgServer, publish, site_train};

fn consumer(broker: &Mosquitto, store: &str, member: usize) -> ConsumerProcess {
    ConsumerProcess::start(
        Path::new(env!("CARGO_BIN_EXE_wayside-depot")),
        broker,
        store,
        member,
    )
}

/// `n` reports from `sites` sites in turn, each a train of `vehicles`
/// wagons, with the topic each goes to.
fn reports(n: usize, sites: usize, vehicles: usize) -> Vec<(String, Vec<u8>)> {
    (0..n)
        .map(|i| {
            let s = i % sites;
            let site = format!("S{s:03}");
            let r = site_train(&site, s as u64, (i / sites) as u64, vehicles, 654_000);
            (
                format!("wayside/{site}/pass"),
                serde_json::to_vec(&r).expect("json"),
            )
        })
        .collect()
}

fn psql(pg: &PgServer, sql: &str) -> i64 {
    let out = Command::new("psql")
        .args(["-X", "-A", "-t", "-q", "-d", &pg.url(), "-c", sql])
        .output()
        .expect("run psql");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .trim()
        .parse()
        .unwrap_or(-1)
}

/// Waits until `messages` holds `n` rows; the time it took.
fn wait_stored(pg: &PgServer, n: i64, limit: Duration) -> Duration {
    let t0 = Instant::now();
    loop {
        let got = psql(pg, "SELECT COUNT(*) FROM messages");
        if got >= n {
            return t0.elapsed();
        }
        assert!(t0.elapsed() < limit, "{got} of {n} messages stored");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Every report once, each with its 4 wheels per axle pair: exactly the
/// rows the stream holds, however many deliveries there were.
fn assert_exactly_once(pg: &PgServer, reports: i64, vehicles: i64) {
    assert_eq!(psql(pg, "SELECT COUNT(*) FROM messages"), reports);
    assert_eq!(
        psql(pg, "SELECT COUNT(DISTINCT message_id) FROM passes"),
        reports
    );
    assert_eq!(psql(pg, "SELECT COUNT(*) FROM passes"), reports);
    assert_eq!(
        psql(pg, "SELECT COUNT(*) FROM wheel_readings"),
        reports * vehicles * 8
    );
    assert_eq!(
        psql(pg, "SELECT COUNT(*) FROM vehicle_passes"),
        reports * vehicles
    );
    assert_eq!(psql(pg, "SELECT COUNT(*) FROM rejects"), 0);
}

fn start_group(broker: &Mosquitto, store: &str) -> Vec<ConsumerProcess> {
    let group: Vec<ConsumerProcess> = (1..=3).map(|m| consumer(broker, store, m)).collect();
    for c in &group {
        c.wait_logged("depot subscribed", 1);
    }
    group
}

#[test]
fn a_consumer_killed_mid_stream_loses_nothing_and_stores_nothing_twice() {
    let dir = tempfile::tempdir().expect("tmp");
    let pg = PgServer::start();
    let broker = Mosquitto::start(dir.path());
    let mut group = start_group(&broker, &pg.url());
    let stream = reports(600, 30, 4);
    publish(&broker, &stream[..200]);
    // SIGKILL: whatever it had in flight stays unacknowledged in its
    // session, and its share of what follows queues there.
    let killed_at = Instant::now();
    group.remove(1).kill();
    publish(&broker, &stream[200..400]);
    // The supervisor (systemd's Restart=) brings it back under its ID.
    std::thread::sleep(Duration::from_secs(1));
    let back = consumer(&broker, &pg.url(), 2);
    publish(&broker, &stream[400..]);
    let after_last = wait_stored(&pg, 600, Duration::from_secs(120));
    let recovered = killed_at.elapsed();
    eprintln!(
        "600 reports: all stored {:.2} s after the last publish, {:.2} s after the kill",
        after_last.as_secs_f64(),
        recovered.as_secs_f64()
    );
    assert_exactly_once(&pg, 600, 4);
    let stored: Vec<u64> = std::iter::once(back)
        .chain(group)
        .map(ConsumerProcess::stop)
        .collect();
    assert!(
        stored.iter().all(|&n| n > 0),
        "every member took a share: {stored:?}"
    );
}

#[test]
fn a_postgres_restart_mid_stream_loses_nothing() {
    let dir = tempfile::tempdir().expect("tmp");
    let mut pg = PgServer::start();
    let broker = Mosquitto::start(dir.path());
    let group = start_group(&broker, &pg.url());
    let stream = reports(300, 10, 4);
    publish(&broker, &stream[..100]);
    wait_stored(&pg, 100, Duration::from_secs(60));
    // An immediate shutdown: connections cut mid-transaction, the next
    // start recovers from the log.
    pg.stop(true);
    publish(&broker, &stream[100..200]);
    std::thread::sleep(Duration::from_secs(2));
    pg.resume();
    publish(&broker, &stream[200..]);
    let t = wait_stored(&pg, 300, Duration::from_secs(120));
    eprintln!(
        "300 reports stored {:.2} s after the server came back",
        t.as_secs_f64()
    );
    assert_exactly_once(&pg, 300, 4);
    let retries: usize = group
        .iter()
        .map(|c| c.logged("cannot store a message; trying again"))
        .sum();
    assert!(retries > 0, "the consumers met the server down");
    let total: u64 = group.into_iter().map(ConsumerProcess::stop).sum();
    assert_eq!(total, 300, "each report stored by one consumer once");
}

#[test]
fn a_broker_restart_mid_stream_loses_nothing() {
    let dir = tempfile::tempdir().expect("tmp");
    let pg = PgServer::start();
    let mut broker = Mosquitto::start(dir.path());
    let group = start_group(&broker, &pg.url());
    let stream = reports(300, 10, 4);
    publish(&broker, &stream[..150]);
    // Restarted with the consumers' queues still full: persistence keeps
    // their sessions and what was queued in them.
    broker.stop();
    std::thread::sleep(Duration::from_millis(500));
    broker.resume();
    for c in &group {
        c.wait_logged("depot subscribed", 2);
    }
    publish(&broker, &stream[150..]);
    wait_stored(&pg, 300, Duration::from_secs(120));
    assert_exactly_once(&pg, 300, 4);
    for c in group {
        c.stop();
    }
}

#[test]
fn duplicate_reordered_and_malformed_deliveries_store_each_report_once() {
    let dir = tempfile::tempdir().expect("tmp");
    let pg = PgServer::start();
    let broker = Mosquitto::start(dir.path());
    let group = start_group(&broker, &pg.url());
    let mut stream = reports(120, 6, 2);
    // Every report twice (as a site re-sends after a lost PUBACK), the
    // whole stream newest first, and one message no schema accepts.
    let again = stream.clone();
    stream.extend(again);
    stream.reverse();
    stream.insert(
        50,
        (
            "wayside/S001/pass".into(),
            b"{\"schema\": \"nonsense\"}".to_vec(),
        ),
    );
    publish(&broker, &stream);
    wait_stored(&pg, 120, Duration::from_secs(60));
    let deadline = Instant::now() + Duration::from_secs(30);
    while psql(&pg, "SELECT COUNT(*) FROM rejects") < 1
        || psql(
            &pg,
            "SELECT COALESCE(SUM(value), 0) FROM counters WHERE name = 'duplicates.train_report'",
        ) < 120
    {
        assert!(
            Instant::now() < deadline,
            "duplicates or the reject not counted"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(psql(&pg, "SELECT COUNT(*) FROM messages"), 120);
    assert_eq!(
        psql(&pg, "SELECT COUNT(*) FROM wheel_readings"),
        120 * 2 * 8
    );
    assert_eq!(
        psql(&pg, "SELECT COUNT(*) FROM rejects"),
        1,
        "the bad one kept once"
    );
    // A vehicle's first and last sighting come from event time, not from
    // the (reversed) order of arrival.
    let first = psql(
        &pg,
        "SELECT first_seen_ns FROM vehicles ORDER BY number LIMIT 1",
    );
    let last = psql(
        &pg,
        "SELECT last_seen_ns FROM vehicles ORDER BY number LIMIT 1",
    );
    let range = psql(
        &pg,
        "SELECT MIN(time_ns) FROM vehicle_passes WHERE position = 1",
    );
    assert_eq!(first, range);
    assert_eq!(
        last,
        psql(
            &pg,
            "SELECT MAX(time_ns) FROM vehicle_passes WHERE position = 1"
        )
    );
    for c in group {
        c.stop();
    }
}
