//! Brokers, links, the depot consumer and the daemon as the delivery tests
//! use them: each a real process or a real socket that a test can kill, cut
//! and restart.
//!
//! The broker is the embedded rumqttd run as a process of its own
//! (`wayside-lab broker`), or mosquitto when `WAYSIDE_TEST_MOSQUITTO` names its
//! binary (scripts/test.sh runs the delivery tests both ways).

use std::io::{BufWriter, Read as _, Write as _};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use wayside_acquisition::LoadedSite;
use wayside_depot::{DepotOptions, DepotReport, DepotStats};
use wayside_sim_rig::{Scenario, Truth, generate};
use wayside_types::REFERENCE_SITE_TOML;
use wayside_types::config::parse_broker;

use super::repo;

/// A free loopback port (bound, then released).
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("free port")
        .port()
}

fn wait_listening(port: u16, timeout: Duration) -> bool {
    let addr = SocketAddr::from(([127, 0, 0, 1], port));
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if TcpStream::connect_timeout(&addr, Duration::from_millis(100)).is_ok() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    false
}

/// Which broker the delivery tests run against.
pub fn mosquitto() -> Option<PathBuf> {
    std::env::var_os("WAYSIDE_TEST_MOSQUITTO")
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
}

/// A broker in a process of its own, without persistence: killing it loses
/// everything it held, as a restart without state does.
pub struct BrokerProcess {
    pub port: u16,
    dir: PathBuf,
    child: Option<Child>,
    pub name: &'static str,
}

impl BrokerProcess {
    pub fn start(dir: &Path) -> BrokerProcess {
        let mut b = BrokerProcess {
            port: free_port(),
            dir: dir.to_path_buf(),
            child: None,
            name: if mosquitto().is_some() {
                "mosquitto"
            } else {
                "rumqttd"
            },
        };
        b.spawn();
        b
    }

    fn spawn(&mut self) {
        let child = match mosquitto() {
            Some(bin) => {
                let conf = self.dir.join("mosquitto.conf");
                std::fs::write(
                    &conf,
                    format!(
                        "listener {} 127.0.0.1\nallow_anonymous true\npersistence false\n\
                         max_queued_messages 100000\nlog_dest stderr\nlog_type error\nlog_type warning\n",
                        self.port
                    ),
                )
                .expect("mosquitto.conf");
                Command::new(bin)
                    .arg("-c")
                    .arg(&conf)
                    .stdin(Stdio::null())
                    .stdout(Stdio::null())
                    .stderr(Stdio::inherit())
                    .spawn()
                    .expect("start mosquitto")
            }
            None => Command::new(super::workspace_bin("wayside-lab"))
                .args(["broker", "--port", &self.port.to_string()])
                .env("RUST_LOG", "error")
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::inherit())
                .spawn()
                .expect("start wayside-lab broker"),
        };
        self.child = Some(child);
        assert!(
            wait_listening(self.port, Duration::from_secs(10)),
            "{} did not listen on {}",
            self.name,
            self.port
        );
    }

    pub fn url(&self) -> String {
        format!("mqtt://127.0.0.1:{}", self.port)
    }

    /// SIGKILL: the broker and all it held are gone.
    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    /// A fresh broker, empty, on the same port.
    pub fn restart(&mut self) {
        self.kill();
        self.spawn();
    }
}

impl Drop for BrokerProcess {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Counts MQTT control packets of one type in a byte stream (fixed header:
/// type in the high nibble, then the remaining length as a varint).
struct PacketCounter {
    kind: u8,
    count: Arc<AtomicU64>,
    header: Option<u8>,
    len: usize,
    shift: u32,
    body: usize,
}

impl PacketCounter {
    fn new(kind: u8, count: Arc<AtomicU64>) -> PacketCounter {
        PacketCounter {
            kind,
            count,
            header: None,
            len: 0,
            shift: 0,
            body: 0,
        }
    }

    fn feed(&mut self, mut bytes: &[u8]) {
        while !bytes.is_empty() {
            if self.body > 0 {
                let n = self.body.min(bytes.len());
                self.body -= n;
                bytes = &bytes[n..];
                continue;
            }
            let b = bytes[0];
            bytes = &bytes[1..];
            match self.header {
                None => {
                    self.header = Some(b >> 4);
                    self.len = 0;
                    self.shift = 0;
                }
                Some(kind) => {
                    self.len |= ((b & 0x7f) as usize) << self.shift;
                    self.shift += 7;
                    if b & 0x80 == 0 {
                        if kind == self.kind {
                            self.count.fetch_add(1, Ordering::SeqCst);
                        }
                        self.body = self.len;
                        self.header = None;
                    }
                }
            }
        }
    }
}

/// The site's link to the broker: a TCP relay the test can cut (every
/// connection dropped, new ones refused), stall (the site's bytes held back,
/// the connection kept) and restore. It counts the PUBLISH packets it
/// passed to the broker and the PUBACKs it passed back.
pub struct Link {
    pub port: u16,
    open: Arc<AtomicBool>,
    stalled: Arc<AtomicBool>,
    /// PUBLISH packets passed from the site to the broker.
    pub publishes: Arc<AtomicU64>,
    /// PUBACK packets passed from the broker to the site.
    pub pubacks: Arc<AtomicU64>,
    conns: Arc<Mutex<Vec<TcpStream>>>,
    stop: Arc<AtomicBool>,
    accept: Option<JoinHandle<()>>,
}

fn relay(
    mut from: TcpStream,
    mut to: TcpStream,
    stalled: Option<Arc<AtomicBool>>,
    mut counter: PacketCounter,
) {
    let mut buf = [0u8; 16 * 1024];
    'outer: loop {
        let n = match from.read(&mut buf) {
            Ok(0) | Err(_) => break,
            Ok(n) => n,
        };
        // Bytes read while stalled are held until the stall ends.
        while stalled.as_ref().is_some_and(|s| s.load(Ordering::SeqCst)) {
            if from.peer_addr().is_err() || to.peer_addr().is_err() {
                break 'outer;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        counter.feed(&buf[..n]);
        if to.write_all(&buf[..n]).is_err() {
            break;
        }
    }
    let _ = to.shutdown(Shutdown::Both);
    let _ = from.shutdown(Shutdown::Both);
}

impl Link {
    pub fn start(upstream: u16) -> Link {
        let listener = TcpListener::bind("127.0.0.1:0").expect("bind link");
        let port = listener.local_addr().expect("addr").port();
        let open = Arc::new(AtomicBool::new(true));
        let stalled = Arc::new(AtomicBool::new(false));
        let publishes = Arc::new(AtomicU64::new(0));
        let pubacks = Arc::new(AtomicU64::new(0));
        let conns = Arc::new(Mutex::new(Vec::<TcpStream>::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let (o, st, c, s) = (open.clone(), stalled.clone(), conns.clone(), stop.clone());
        let (np, na) = (publishes.clone(), pubacks.clone());
        let accept = std::thread::spawn(move || {
            for client in listener.incoming() {
                if s.load(Ordering::SeqCst) {
                    break;
                }
                let Ok(client) = client else { continue };
                if !o.load(Ordering::SeqCst) {
                    drop(client);
                    continue;
                }
                let Ok(server) = TcpStream::connect(("127.0.0.1", upstream)) else {
                    continue;
                };
                let (Ok(c2), Ok(s2)) = (client.try_clone(), server.try_clone()) else {
                    continue;
                };
                {
                    let mut all = c.lock().expect("lock");
                    all.retain(|x| x.peer_addr().is_ok());
                    if let (Ok(a), Ok(b)) = (client.try_clone(), server.try_clone()) {
                        all.push(a);
                        all.push(b);
                    }
                }
                let (st, np, na) = (st.clone(), np.clone(), na.clone());
                std::thread::spawn(move || relay(client, s2, Some(st), PacketCounter::new(3, np)));
                std::thread::spawn(move || relay(server, c2, None, PacketCounter::new(4, na)));
            }
        });
        Link {
            port,
            open,
            stalled,
            publishes,
            pubacks,
            conns,
            stop,
            accept: Some(accept),
        }
    }

    pub fn url(&self) -> String {
        format!("mqtt://127.0.0.1:{}", self.port)
    }

    /// Drops every connection and refuses new ones.
    pub fn cut(&self) {
        self.open.store(false, Ordering::SeqCst);
        for s in self.conns.lock().expect("lock").drain(..) {
            let _ = s.shutdown(Shutdown::Both);
        }
    }

    /// Holds back whatever the site sends, keeping the connection.
    pub fn stall(&self) {
        self.stalled.store(true, Ordering::SeqCst);
    }

    pub fn restore(&self) {
        self.stalled.store(false, Ordering::SeqCst);
        self.open.store(true, Ordering::SeqCst);
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        self.cut();
        self.stalled.store(false, Ordering::SeqCst);
        let _ = TcpStream::connect(("127.0.0.1", self.port));
        if let Some(h) = self.accept.take() {
            let _ = h.join();
        }
    }
}

/// The depot consumer running in this process, on its own database.
pub struct Depot {
    pub stats: Arc<DepotStats>,
    /// The SQLite file, for the tests that look inside it.
    pub db: PathBuf,
    pub store: wayside_depot::StoreUrl,
    pub client_id: String,
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
}

impl Depot {
    /// Starts the consumer and waits for its subscription.
    pub fn start(broker_port: u16, db: &Path) -> Depot {
        Depot::restart(
            broker_port,
            db,
            &format!("depot-{}", uuid::Uuid::new_v4().simple()),
        )
    }

    /// Starts the consumer under a given session (client ID).
    pub fn restart(broker_port: u16, db: &Path, client_id: &str) -> Depot {
        let url = format!("mqtt://127.0.0.1:{broker_port}");
        let mut o = DepotOptions::new(parse_broker(&url).expect("url"), db.to_path_buf());
        o.client_id = client_id.to_string();
        o.reconnect_min = Duration::from_millis(50);
        o.reconnect_max = Duration::from_millis(200);
        Depot::start_with(o)
    }

    pub fn start_with(o: DepotOptions) -> Depot {
        let stats = Arc::new(DepotStats::default());
        let stop = Arc::new(AtomicBool::new(false));
        let (s, st) = (stats.clone(), stop.clone());
        let store = o.store.clone();
        let db = match &store {
            wayside_depot::StoreUrl::Sqlite(p) => p.clone(),
            _ => PathBuf::new(),
        };
        let client_id = o.client_id.clone();
        let handle = std::thread::spawn(move || {
            wayside_depot::run(&o, s, st).expect("the depot consumer failed");
        });
        let d = Depot {
            stats,
            db,
            store,
            client_id,
            stop,
            handle: Some(handle),
        };
        d.wait_subscribed(1, Duration::from_secs(10));
        d
    }

    /// Waits until the broker has granted `n` subscriptions in all.
    pub fn wait_subscribed(&self, n: u64, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        while self.stats.subscribed.load(Ordering::SeqCst) < n {
            assert!(
                Instant::now() < deadline,
                "the depot did not subscribe (subscription {n})"
            );
            assert!(self.is_running(), "the depot consumer stopped");
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    pub fn is_running(&self) -> bool {
        self.handle.as_ref().is_some_and(|h| !h.is_finished())
    }

    pub fn report(&self) -> DepotReport {
        wayside_depot::report(&self.store, 1000).expect("depot report")
    }

    /// Waits until the depot holds `passes` train reports and `alarms` alarms.
    pub fn wait_for(&self, passes: i64, alarms: i64, timeout: Duration) -> DepotReport {
        let deadline = Instant::now() + timeout;
        loop {
            let r = self.report();
            let (p, a) = r
                .sites
                .iter()
                .fold((0, 0), |(p, a), s| (p + s.passes, a + s.alarms));
            if (p >= passes && a >= alarms) || Instant::now() > deadline {
                return r;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Stops the consumer (as a SIGTERM would) and waits for it.
    pub fn stop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(h) = self.handle.take() {
            h.join().expect("the depot consumer panicked");
        }
    }
}

impl Drop for Depot {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// A site configuration for the tests: the reference site with the DBC
/// beside it and a quick reconnect, plus any `key = value` replacements.
pub fn site_config(dir: &Path, replace: &[(&str, &str)]) -> PathBuf {
    let mut text = REFERENCE_SITE_TOML.replace(
        "dbc_file = \"wayside.dbc\"",
        &format!(
            "dbc_file = \"{}\"",
            repo().join("config/wayside.dbc").display()
        ),
    );
    text = text
        .replace("reconnect_min_ms = 500", "reconnect_min_ms = 100")
        .replace("reconnect_max_ms = 60000", "reconnect_max_ms = 1000");
    for (from, to) in replace {
        assert!(text.contains(from), "the reference site has no {from:?}");
        text = text.replace(from, to);
    }
    let path = dir.join("site.toml");
    std::fs::write(&path, text).expect("site.toml");
    path
}

/// `runs` trains one after the other: the 4-car EMU of
/// `two-trains-quick-succession`, its first car 15 % heavier on one side
/// (every run raises axle and vehicle imbalance alarms).
pub fn busy_stream(dir: &Path, runs: u32) -> (PathBuf, Truth) {
    let site = LoadedSite::reference().expect("reference site");
    let mut sc = Scenario::from_file(&repo().join("scenarios/two-trains-quick-succession.toml"))
        .expect("scenario");
    sc.runs = runs;
    sc.run_gap_s = 1.0;
    sc.vehicles[0].imbalance_percent = Some(15.0);
    let log = dir.join(format!("stream-{runs}.log"));
    let mut w = BufWriter::new(std::fs::File::create(&log).expect("create log"));
    let truth = generate(&site.site, &site.wire, &sc, "busy-stream", &mut w).expect("generate");
    w.flush().expect("flush");
    (log, truth)
}

/// The whole daemon (`wayside run`, every stage in one process) on a log.
pub struct Daemon {
    child: Option<Child>,
}

impl Daemon {
    pub fn start(config: &Path, log: &Path, data: &Path, broker_url: &str, ns: &str) -> Daemon {
        let child = Command::new(env!("CARGO_BIN_EXE_wayside"))
            .args(["run", "--config"])
            .arg(config)
            .arg("--log")
            .arg(log)
            .args(["--pace", "fast", "--broker", broker_url, "--namespace", ns])
            .arg("--data-dir")
            .arg(data)
            .env("RUST_LOG", "error,wayside_uplink=info")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start the daemon");
        Daemon { child: Some(child) }
    }

    /// SIGKILL, as a power cut or the OOM killer would.
    pub fn kill9(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    /// SIGTERM (the stages drain and exit), SIGKILL if that takes too long.
    pub fn stop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = Command::new("kill")
                .args(["-TERM", &c.id().to_string()])
                .status();
            // A clean stop drains every stage in turn; on a loaded machine
            // that can take a while (a SIGKILL here would turn the test's
            // clean shutdown into a lost connection).
            let deadline = Instant::now() + Duration::from_secs(40);
            while Instant::now() < deadline {
                if let Ok(Some(_)) = c.try_wait() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    pub fn is_running(&mut self) -> bool {
        self.child
            .as_mut()
            .is_some_and(|c| matches!(c.try_wait(), Ok(None)))
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Polls until `cond` holds, or panics with `what` after `timeout`.
pub fn wait_until(what: &str, timeout: Duration, mut cond: impl FnMut() -> bool) {
    let deadline = Instant::now() + timeout;
    while !cond() {
        assert!(Instant::now() < deadline, "timed out waiting: {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Runs a command to its end like `Command::output`, but kills it (and
/// fails the test with its output) if it takes longer than `timeout`.
pub fn output_within(cmd: &mut Command, timeout: Duration) -> std::process::Output {
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    let mut out = child.stdout.take().expect("stdout");
    let mut err = child.stderr.take().expect("stderr");
    let t_out = std::thread::spawn(move || {
        let mut v = Vec::new();
        let _ = out.read_to_end(&mut v);
        v
    });
    let t_err = std::thread::spawn(move || {
        let mut v = Vec::new();
        let _ = err.read_to_end(&mut v);
        v
    });
    let status = super::exit_within(&mut child, timeout);
    let stdout = t_out.join().unwrap_or_default();
    let stderr = t_err.join().unwrap_or_default();
    match status {
        Some(status) => std::process::Output {
            status,
            stdout,
            stderr,
        },
        None => panic!(
            "{cmd:?} did not finish within {timeout:?}; its log:\n{}",
            String::from_utf8_lossy(&stderr)
        ),
    }
}
