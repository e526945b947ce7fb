//! Three depot consumers sharing one MQTT 5 subscription, storing into one
//! PostgreSQL server: real `wayside-depot` processes, a real mosquitto and
//! a real server, each killed or restarted mid-stream.

use std::io::BufRead as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use wayside_depot::testing::{PgServer, site_train};

/// mosquitto, as scripts/install-test-services.sh installs it.
fn mosquitto_bin() -> PathBuf {
    let bin = std::env::var_os("WAYSIDE_TEST_MOSQUITTO")
        .filter(|v| !v.is_empty())
        .map_or_else(|| PathBuf::from("/usr/sbin/mosquitto"), PathBuf::from);
    assert!(
        bin.exists(),
        "{} not found: install mosquitto (scripts/install-test-services.sh does)",
        bin.display()
    );
    bin
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port()
}

/// A mosquitto of the test's own, persistent (its sessions and queues
/// survive a clean restart, as a broker in service is set up).
struct Broker {
    port: u16,
    dir: PathBuf,
    child: Option<Child>,
}

impl Broker {
    fn start(dir: &Path) -> Broker {
        use std::os::unix::fs::PermissionsExt as _;
        // Started as root, mosquitto runs as its own user: its store must
        // be writable by it.
        let dir = dir.join("broker");
        std::fs::create_dir(&dir).expect("the broker's directory");
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o777)).expect("chmod");
        let mut b = Broker {
            port: free_port(),
            dir,
            child: None,
        };
        b.resume();
        b
    }

    fn resume(&mut self) {
        let conf = self.dir.join("mosquitto.conf");
        std::fs::write(
            &conf,
            format!(
                "listener {} 127.0.0.1\nallow_anonymous true\npersistence true\n\
                 persistence_location {}/\nmax_queued_messages 100000\n\
                 log_dest stderr\nlog_type error\n",
                self.port,
                self.dir.display()
            ),
        )
        .expect("mosquitto.conf");
        let child = Command::new(mosquitto_bin())
            .arg("-c")
            .arg(&conf)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start mosquitto");
        self.child = Some(child);
        let deadline = Instant::now() + Duration::from_secs(10);
        while std::net::TcpStream::connect(("127.0.0.1", self.port)).is_err() {
            assert!(Instant::now() < deadline, "mosquitto did not listen");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// A clean stop: mosquitto writes its sessions and queues to disk.
    fn stop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = Command::new("kill")
                .args(["-TERM", &c.id().to_string()])
                .status();
            let _ = c.wait();
        }
    }

    fn url(&self) -> String {
        format!("mqtt://127.0.0.1:{}", self.port)
    }
}

impl Drop for Broker {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// One `wayside-depot consume` process of the shared group, its log
/// collected line by line.
struct Consumer {
    child: Child,
    log: Arc<Mutex<Vec<String>>>,
}

impl Consumer {
    fn start(broker: &Broker, store: &str, member: usize) -> Consumer {
        let mut child = Command::new(env!("CARGO_BIN_EXE_wayside-depot"))
            .args(["consume", "--broker", &broker.url(), "--store", store])
            .args([
                "--share",
                "depot",
                "--client-id",
                &format!("depot-{member}"),
            ])
            .env("RUST_LOG", "info")
            .env("WAYSIDE_LOG_FORMAT", "json")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start wayside-depot consume");
        let log = Arc::new(Mutex::new(Vec::new()));
        let stderr = child.stderr.take().expect("stderr");
        let lines = log.clone();
        std::thread::spawn(move || {
            for l in std::io::BufReader::new(stderr)
                .lines()
                .map_while(Result::ok)
            {
                lines.lock().expect("log").push(l);
            }
        });
        Consumer { child, log }
    }

    fn logged(&self, what: &str) -> usize {
        self.log
            .lock()
            .expect("log")
            .iter()
            .filter(|l| l.contains(what))
            .count()
    }

    fn wait_logged(&self, what: &str, n: usize) {
        let deadline = Instant::now() + Duration::from_secs(60);
        while self.logged(what) < n {
            assert!(
                Instant::now() < deadline,
                "the consumer did not log {what:?}: {:?}",
                self.log.lock().expect("log")
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// SIGTERM, and the number it says it stored.
    fn stop(mut self) -> u64 {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        let status = self.child.wait().expect("wait");
        assert!(status.success(), "the consumer failed: {status}");
        std::thread::sleep(Duration::from_millis(100));
        let log = self.log.lock().expect("log");
        let last = log
            .iter()
            .rfind(|l| l.contains("depot consumer stopped"))
            .unwrap_or_else(|| panic!("no last line: {log:?}"));
        let line: serde_json::Value = serde_json::from_str(last).expect("a JSON log line");
        line["stored"]
            .as_u64()
            .unwrap_or_else(|| panic!("no count in {last:?}"))
    }

    fn kill(mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `n` reports from `sites` sites in turn, each a train of `vehicles`
/// wagons, with the topic each goes to.
fn reports(n: usize, sites: usize, vehicles: usize) -> Vec<(String, Vec<u8>)> {
    (0..n)
        .map(|i| {
            let s = i % sites;
            let site = format!("S{s:03}");
            let r = site_train(&site, s as u64, (i / sites) as u64, vehicles);
            (
                format!("wayside/{site}/pass"),
                serde_json::to_vec(&r).expect("json"),
            )
        })
        .collect()
}

/// Publishes every message at QoS 1 and returns once the broker has
/// acknowledged each.
fn publish(broker: &Broker, messages: &[(String, Vec<u8>)]) {
    let mut o =
        rumqttc::MqttOptions::new(format!("site-{}", free_port()), "127.0.0.1", broker.port);
    o.set_max_packet_size(16 << 20, 16 << 20);
    let (client, mut connection) = rumqttc::Client::new(o, 64);
    let messages = messages.to_vec();
    let n = messages.len();
    let publisher = std::thread::spawn(move || {
        for (topic, payload) in messages {
            client
                .publish(topic, rumqttc::QoS::AtLeastOnce, false, payload)
                .expect("publish");
        }
        client
    });
    let mut acked = 0;
    let deadline = Instant::now() + Duration::from_secs(120);
    while acked < n {
        assert!(Instant::now() < deadline, "{acked} of {n} acknowledged");
        match connection.recv_timeout(Duration::from_secs(5)) {
            Ok(Ok(rumqttc::Event::Incoming(rumqttc::Packet::PubAck(_)))) => acked += 1,
            Ok(Ok(_)) | Err(_) => {}
            Ok(Err(e)) => panic!("publisher: {e}"),
        }
    }
    let client = publisher.join().expect("publisher");
    let _ = client.disconnect();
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

fn start_group(broker: &Broker, store: &str) -> Vec<Consumer> {
    let group: Vec<Consumer> = (1..=3).map(|m| Consumer::start(broker, store, m)).collect();
    for c in &group {
        c.wait_logged("depot subscribed", 1);
    }
    group
}

#[test]
fn a_consumer_killed_mid_stream_loses_nothing_and_stores_nothing_twice() {
    let dir = tempfile::tempdir().expect("tmp");
    let pg = PgServer::start();
    let broker = Broker::start(dir.path());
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
    let back = Consumer::start(&broker, &pg.url(), 2);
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
        .map(Consumer::stop)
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
    let broker = Broker::start(dir.path());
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
    let total: u64 = group.into_iter().map(Consumer::stop).sum();
    assert_eq!(total, 300, "each report stored by one consumer once");
}

#[test]
fn a_broker_restart_mid_stream_loses_nothing() {
    let dir = tempfile::tempdir().expect("tmp");
    let pg = PgServer::start();
    let mut broker = Broker::start(dir.path());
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
    let broker = Broker::start(dir.path());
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
