//! A mosquitto broker, `wayside-depot consume` processes and a site's
//! publisher, for the depot's scale-out tests and ingest benchmark.

use std::io::BufRead as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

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
#[derive(Debug)]
pub struct Mosquitto {
    pub port: u16,
    dir: PathBuf,
    child: Option<Child>,
}

impl Mosquitto {
    /// Starts a broker that keeps its state in `dir`.
    pub fn start(dir: &Path) -> Mosquitto {
        use std::os::unix::fs::PermissionsExt as _;
        // Started as root, mosquitto runs as its own user: its store must
        // be writable by it.
        let dir = dir.join("broker");
        std::fs::create_dir(&dir).expect("the broker's directory");
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o777)).expect("chmod");
        let mut b = Mosquitto {
            port: free_port(),
            dir,
            child: None,
        };
        b.resume();
        b
    }

    /// Starts it (again) on its port and state.
    pub fn resume(&mut self) {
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
    pub fn stop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = Command::new("kill")
                .args(["-TERM", &c.id().to_string()])
                .status();
            let _ = c.wait();
        }
    }

    pub fn url(&self) -> String {
        format!("mqtt://127.0.0.1:{}", self.port)
    }
}

impl Drop for Mosquitto {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// One `wayside-depot consume` process of the shared group, its log
/// collected line by line.
#[derive(Debug)]
pub struct ConsumerProcess {
    child: Child,
    log: Arc<Mutex<Vec<String>>>,
}

impl ConsumerProcess {
    /// Starts `bin` (`wayside-depot`) as member `member` of the shared
    /// group `depot`.
    pub fn start(bin: &Path, broker: &Mosquitto, store: &str, member: usize) -> ConsumerProcess {
        let mut child = Command::new(bin)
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
        ConsumerProcess { child, log }
    }

    /// Log lines that contain `what`.
    pub fn logged(&self, what: &str) -> usize {
        self.log
            .lock()
            .expect("log")
            .iter()
            .filter(|l| l.contains(what))
            .count()
    }

    /// Waits until `n` log lines contain `what`.
    pub fn wait_logged(&self, what: &str, n: usize) {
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
    pub fn stop(mut self) -> u64 {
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

    /// SIGKILL.
    pub fn kill(mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Publishes every message at QoS 1 and returns once the broker has
/// acknowledged each.
pub fn publish(broker: &Mosquitto, messages: &[(String, Vec<u8>)]) {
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

impl ConsumerProcess {
    /// The process's peak resident memory (VmHWM), in KiB.
    pub fn peak_rss_kib(&self) -> Option<u64> {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.child.id())).ok()?;
        status
            .lines()
            .find_map(|l| l.strip_prefix("VmHWM:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
    }
}
