//! Helpers shared by the end-to-end tests.

use std::collections::HashMap;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

use rumqttc::{AsyncClient, Event, MqttOptions, Packet, QoS};
use wayside_acquisition::LoadedSite;
use wayside_sim_rig::{Scenario, Truth, generate};

pub mod mqtt;

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A binary of another package of the workspace (`wayside-lab`,
/// `wayside-depot`), built beside `wayside` by `cargo test --workspace`.
pub fn workspace_bin(name: &str) -> PathBuf {
    let path = Path::new(env!("CARGO_BIN_EXE_wayside")).with_file_name(name);
    assert!(
        path.exists(),
        "{} is missing: build the workspace's binaries (cargo test --workspace, or cargo build --workspace --bins with the same profile)",
        path.display()
    );
    path
}

/// A namespace no other test (or daemon) uses.
pub fn unique_namespace(tag: &str) -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    format!(
        "t{}-{}-{tag}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// Generates a library scenario into `dir`, returning the log and its truth.
pub fn simulate(scenario: &str, dir: &Path) -> (PathBuf, Truth) {
    let site = LoadedSite::reference().expect("reference site");
    let sc = Scenario::from_file(&repo().join("scenarios").join(scenario)).expect("scenario");
    let log = dir.join(scenario.replace(".toml", ".log"));
    let mut w = BufWriter::new(std::fs::File::create(&log).expect("create log"));
    let truth = generate(&site.site, &site.wire, &sc, scenario, &mut w).expect("generate");
    drop(w);
    (log, truth)
}

/// An MQTT client of its own (not the uplink's code) that records what the
/// broker delivers on a topic filter.
/// Topic and payload of each received message.
type Inbox = Arc<Mutex<Vec<(String, Vec<u8>)>>>;

pub struct Subscriber {
    pub messages: Inbox,
    _thread: std::thread::JoinHandle<()>,
}

impl Subscriber {
    pub fn start(port: u16, filter: &str) -> Subscriber {
        let messages = Arc::new(Mutex::new(Vec::new()));
        let subscribed = Arc::new(Mutex::new(false));
        let (m, s) = (messages.clone(), subscribed.clone());
        let filter = filter.to_string();
        let thread = std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .expect("runtime");
            rt.block_on(async move {
                let mut opts = MqttOptions::new(
                    format!("test-sub-{}", std::process::id()),
                    "127.0.0.1",
                    port,
                );
                opts.set_keep_alive(Duration::from_secs(5));
                opts.set_max_packet_size(4 << 20, 4 << 20);
                let (client, mut ev) = AsyncClient::new(opts, 10);
                client
                    .subscribe(&filter, QoS::AtLeastOnce)
                    .await
                    .expect("subscribe");
                loop {
                    match ev.poll().await {
                        Ok(Event::Incoming(Packet::SubAck(_))) => *s.lock().expect("lock") = true,
                        Ok(Event::Incoming(Packet::Publish(p))) => m
                            .lock()
                            .expect("lock")
                            .push((p.topic.clone(), p.payload.to_vec())),
                        Ok(_) => {}
                        Err(_) => tokio::time::sleep(Duration::from_millis(100)).await,
                    }
                }
            });
        });
        let deadline = Instant::now() + Duration::from_secs(10);
        while !*subscribed.lock().expect("lock") {
            assert!(
                Instant::now() < deadline,
                "the test subscriber got no SUBACK"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        Subscriber {
            messages,
            _thread: thread,
        }
    }

    /// Waits until `n` messages have arrived (or the timeout passes).
    /// The JSON messages received (waveform files, which are binary, left
    /// out: [`Subscriber::waveforms`]) once there are `n`, or at `timeout`.
    pub fn wait_for(&self, n: usize, timeout: Duration) -> Vec<(String, serde_json::Value)> {
        let deadline = Instant::now() + timeout;
        let json = |(t, _): &&(String, Vec<u8>)| !t.ends_with("/waveform");
        loop {
            let got = self
                .messages
                .lock()
                .expect("lock")
                .iter()
                .filter(json)
                .count();
            if got >= n || Instant::now() > deadline {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.messages
            .lock()
            .expect("lock")
            .iter()
            .filter(json)
            .map(|(t, p)| {
                (
                    t.clone(),
                    serde_json::from_slice(p).expect("message is JSON"),
                )
            })
            .collect()
    }
}

impl Subscriber {
    /// The waveform files received so far, with their topics.
    pub fn waveforms(&self) -> Vec<(String, Vec<u8>)> {
        self.messages
            .lock()
            .expect("lock")
            .iter()
            .filter(|(t, _)| t.ends_with("/waveform"))
            .cloned()
            .collect()
    }
}

/// Asserts that a message validates against its JSON Schema in `schemas/`.
pub fn assert_matches_schema(schema_file: &str, message: &serde_json::Value) {
    static VALIDATORS: OnceLock<Mutex<HashMap<String, Arc<jsonschema::Validator>>>> =
        OnceLock::new();
    let validator = {
        let mut cache = VALIDATORS
            .get_or_init(Default::default)
            .lock()
            .expect("lock");
        cache
            .entry(schema_file.to_string())
            .or_insert_with(|| {
                let text = std::fs::read_to_string(repo().join("schemas").join(schema_file))
                    .expect("schema file");
                let schema: serde_json::Value =
                    serde_json::from_str(&text).expect("schema is JSON");
                Arc::new(jsonschema::validator_for(&schema).expect("schema compiles"))
            })
            .clone()
    };
    let errors: Vec<String> = validator
        .iter_errors(message)
        .map(|e| format!("{} at {}", e, e.instance_path()))
        .collect();
    assert!(
        errors.is_empty(),
        "{schema_file}: {errors:#?}\nmessage: {message:#}"
    );
}

/// The schema file of an uplinked message, from its topic (and, on the
/// health topic, its `schema` field).
pub fn schema_file(topic: &str, message: &serde_json::Value) -> &'static str {
    match (topic.rsplit('/').next(), message["schema"].as_str()) {
        (Some("pass"), _) => "train-report.v2.schema.json",
        (Some("alarm"), _) => "alarm.v1.schema.json",
        (Some("health"), Some("wayside/status/v2")) => "status.v2.schema.json",
        (Some("health"), Some("wayside/status/v1")) => "status.v1.schema.json",
        (Some("health"), Some("wayside/health/v1")) => "health.v1.schema.json",
        (Some("health"), _) => "health.v2.schema.json",
        _ => panic!("a message on an unexpected topic {topic}: {message}"),
    }
}

/// Asserts that an uplinked message validates against the schema of its kind.
pub fn assert_valid_message(topic: &str, message: &serde_json::Value) {
    assert_matches_schema(schema_file(topic, message), message);
}

/// Longest a `wayside replay` of a test may take before it is killed and
/// the test fails with its log: a hung replay must not hang the suite.
pub const REPLAY_LIMIT: Duration = Duration::from_secs(300);

/// Runs a `wayside replay` command within [`REPLAY_LIMIT`].
pub fn replay_within(cmd: &mut std::process::Command) -> std::process::Output {
    mqtt::output_within(cmd, REPLAY_LIMIT)
}

/// Waits for `child` to exit, at most `limit`; None if it did not (killed).
pub fn exit_within(
    child: &mut std::process::Child,
    limit: Duration,
) -> Option<std::process::ExitStatus> {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(s) = child.try_wait().expect("wait") {
            return Some(s);
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            return None;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}
