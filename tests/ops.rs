//! Running as a service: systemd notifications, `wayside install`.

use std::os::unix::net::UnixDatagram;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::common::{repo, unique_namespace};

/// Reads datagrams from a bound socket until `until` says stop or time runs out.
fn collect(
    sock: &UnixDatagram,
    timeout: Duration,
    mut until: impl FnMut(&[String]) -> bool,
) -> Vec<String> {
    sock.set_read_timeout(Some(Duration::from_millis(100)))
        .expect("timeout");
    let mut got = Vec::new();
    let deadline = Instant::now() + timeout;
    let mut buf = [0u8; 4096];
    while Instant::now() < deadline && !until(&got) {
        if let Ok(n) = sock.recv(&mut buf) {
            got.push(String::from_utf8_lossy(&buf[..n]).into_owned());
        }
    }
    got
}

#[test]
fn a_stage_under_systemd_reports_ready_feeds_the_watchdog_and_says_stopping() {
    let dir = tempfile::tempdir().expect("tmp");
    let path = dir.path().join("notify.sock");
    // The test is the service manager: a real datagram socket.
    let sock = UnixDatagram::bind(&path).expect("bind NOTIFY_SOCKET");
    let ns = unique_namespace("notify");
    let mut child = Command::new(env!("CARGO_BIN_EXE_wayside"))
        .args(["run", "--config"])
        .arg(repo().join("config/site.toml"))
        .args(["--stage", "storage", "--namespace", &ns, "--data-dir"])
        .arg(dir.path().join("data"))
        .env("NOTIFY_SOCKET", &path)
        .env("WATCHDOG_USEC", "400000")
        .env_remove("WATCHDOG_PID")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .spawn()
        .expect("start storage");
    let msgs = collect(&sock, Duration::from_secs(30), |m| {
        m.iter().filter(|s| s.as_str() == "WATCHDOG=1").count() >= 3
    });
    let _ = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let after = collect(&sock, Duration::from_secs(15), |m| {
        m.iter().any(|s| s.starts_with("STOPPING=1"))
    });
    let status = child.wait().expect("storage exits");
    assert!(status.success(), "storage exit: {status}");

    let ready = msgs.iter().position(|m| m.starts_with("READY=1"));
    let first_dog = msgs.iter().position(|m| m == "WATCHDOG=1");
    assert!(ready.is_some(), "no READY=1 in {msgs:?}");
    assert!(
        first_dog.is_some_and(|w| w > ready.unwrap_or(usize::MAX)),
        "{msgs:?}"
    );
    assert!(
        msgs.iter().filter(|m| m.as_str() == "WATCHDOG=1").count() >= 3,
        "{msgs:?}"
    );
    assert!(after.iter().any(|m| m == "STOPPING=1"), "{after:?}");
}

#[test]
fn install_writes_a_unit_per_stage_a_target_config_and_user() {
    let root = tempfile::tempdir().expect("tmp");
    let out = Command::new(env!("CARGO_BIN_EXE_wayside"))
        .args(["install", "--config"])
        .arg(repo().join("config/site.toml"))
        .arg("--root")
        .arg(root.path())
        .args(["--dry-run"])
        .output()
        .expect("run");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        text.lines()
            .filter(|l| l.starts_with("would write"))
            .count(),
        9,
        "{text}"
    );
    assert!(
        std::fs::read_dir(root.path())
            .expect("root")
            .next()
            .is_none(),
        "--dry-run wrote files"
    );

    let out = Command::new(env!("CARGO_BIN_EXE_wayside"))
        .args(["install", "--config"])
        .arg(repo().join("config/site.toml"))
        .arg("--root")
        .arg(root.path())
        .args(["--user", "wayside-test", "--watchdog-s", "7"])
        .output()
        .expect("run");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let units = root.path().join("etc/systemd/system");
    for stage in [
        "acquisition",
        "pass-detector",
        "analyzers",
        "storage",
        "uplink",
    ] {
        let unit =
            std::fs::read_to_string(units.join(format!("wayside-{stage}.service"))).expect("unit");
        for line in [
            "Type=notify",
            "WatchdogSec=7s",
            "Restart=on-failure",
            "RemoveIPC=no",
            "User=wayside-test",
            "PartOf=wayside.target",
            "WantedBy=wayside.target",
        ] {
            assert!(
                unit.lines().any(|l| l == line),
                "{stage}: no {line}:\n{unit}"
            );
        }
        assert!(
            unit.contains(&format!("--stage {stage}")),
            "{stage}: {unit}"
        );
    }
    let acq = std::fs::read_to_string(units.join("wayside-acquisition.service")).expect("unit");
    assert!(acq.contains("After=wayside-pass-detector.service"), "{acq}");
    let target = std::fs::read_to_string(units.join("wayside.target")).expect("target");
    assert!(target.contains("Wants=wayside-storage.service"), "{target}");
    // The installed configuration is valid where it now lives (DBC beside it).
    let check = Command::new(env!("CARGO_BIN_EXE_wayside"))
        .args(["config", "check"])
        .arg(root.path().join("etc/wayside/site.toml"))
        .output()
        .expect("check");
    assert!(
        check.status.success(),
        "{}",
        String::from_utf8_lossy(&check.stderr)
    );
    let users = std::fs::read_to_string(root.path().join("usr/lib/sysusers.d/wayside.conf"))
        .expect("sysusers");
    assert!(users.contains("u wayside-test "), "{users}");

    // A second install keeps the operator's configuration.
    std::fs::write(root.path().join("etc/wayside/site.toml"), "# edited\n").expect("edit");
    let out = Command::new(env!("CARGO_BIN_EXE_wayside"))
        .args(["install", "--config"])
        .arg(repo().join("config/site.toml"))
        .arg("--root")
        .arg(root.path())
        .output()
        .expect("run");
    assert!(out.status.success());
    assert_eq!(
        std::fs::read_to_string(root.path().join("etc/wayside/site.toml")).expect("cfg"),
        "# edited\n"
    );
}

/// Replays a fault scenario into `data` and returns `wayside status` on it.
fn status_after(scenario: &str, dir: &std::path::Path) -> String {
    let (log, _) = crate::common::simulate(scenario, dir);
    let broker = wayside::broker::EmbeddedBroker::start().expect("broker");
    let data = dir.join("data");
    let ns = unique_namespace("status");
    let replay = Command::new(env!("CARGO_BIN_EXE_wayside"))
        .args([
            "replay",
            "--broker",
            &broker.url(),
            "--namespace",
            &ns,
            "--data-dir",
        ])
        .arg(&data)
        .arg(&log)
        .output()
        .expect("replay");
    assert!(
        replay.status.success(),
        "{}",
        String::from_utf8_lossy(&replay.stderr)
    );
    let out = Command::new(env!("CARGO_BIN_EXE_wayside"))
        .args(["status", "--namespace", &ns, "--data-dir"])
        .arg(&data)
        .output()
        .expect("status");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn row<'a>(text: &'a str, first: &str) -> &'a str {
    text.lines()
        .find(|l| l.split_whitespace().next() == Some(first))
        .unwrap_or_else(|| panic!("no {first} row in:\n{text}"))
}

#[test]
fn status_shows_the_dead_and_the_stuck_bridge_of_a_broken_gauge() {
    let dir = tempfile::tempdir().expect("tmp");
    let text = status_after("broken-gauge.toml", dir.path());
    assert!(row(&text, "A-V2").contains("DEAD"), "{text}");
    assert!(row(&text, "B-V3").contains("STUCK"), "{text}");
    for ok in ["A-V1", "A-V3", "B-V1", "B-V4"] {
        assert!(row(&text, ok).contains(" ok "), "{ok}: {text}");
    }
    assert!(row(&text, "can0").contains("talking"), "{text}");
    assert!(row(&text, "can1").contains("talking"), "{text}");
}

#[test]
fn status_shows_a_silent_bus() {
    let dir = tempfile::tempdir().expect("tmp");
    let text = status_after("silent-bus.toml", dir.path());
    assert!(row(&text, "can1").contains("SILENT"), "{text}");
    assert!(row(&text, "can0").contains("talking"), "{text}");
    for id in ["B-V1", "B-V2", "B-V3", "B-V4"] {
        assert!(row(&text, id).contains("SILENT"), "{id}: {text}");
    }
    assert!(row(&text, "A-V1").contains(" ok "), "{text}");
}

#[test]
fn status_reads_live_health_and_serves_it_as_prometheus_text() {
    use std::io::{BufRead as _, Read as _, Write as _};
    let dir = tempfile::tempdir().expect("tmp");
    let (log, _) = crate::common::simulate("silent-bus.toml", dir.path());
    let broker = wayside::broker::EmbeddedBroker::start().expect("broker");
    let data = dir.path().join("data");
    let ns = unique_namespace("live");
    let mut run = Command::new(env!("CARGO_BIN_EXE_wayside"))
        .args(["run", "--config"])
        .arg(repo().join("config/site.toml"))
        .args(["--broker", &broker.url(), "--namespace", &ns, "--data-dir"])
        .arg(&data)
        .arg("--log")
        .arg(&log)
        .args(["--pace", "realtime"])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("run");
    let status = || {
        let out = Command::new(env!("CARGO_BIN_EXE_wayside"))
            .args(["status", "--namespace", &ns, "--data-dir"])
            .arg(&data)
            .output()
            .expect("status");
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut text = status();
    while !text.contains("health source: live") && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(300));
        text = status();
    }
    assert!(text.contains("health source: live"), "{text}");
    assert!(text.contains("stages: storage up"), "{text}");
    assert!(row(&text, "can1").contains("SILENT"), "{text}");
    assert!(row(&text, "can0").contains("talking"), "{text}");
    assert!(text.contains("storage: ok"), "{text}");

    // The same figures over HTTP on localhost.
    let mut srv = Command::new(env!("CARGO_BIN_EXE_wayside"))
        .args([
            "status",
            "--namespace",
            &ns,
            "--metrics",
            "127.0.0.1:0",
            "--watch-s",
            "60",
            "--data-dir",
        ])
        .arg(&data)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("status --metrics");
    let mut line = String::new();
    std::io::BufReader::new(srv.stderr.take().expect("stderr"))
        .read_line(&mut line)
        .expect("address line");
    let addr = line
        .trim()
        .strip_prefix("metrics on http://")
        .and_then(|a| a.strip_suffix("/metrics"))
        .unwrap_or_else(|| panic!("{line}"))
        .to_string();
    let mut c = std::net::TcpStream::connect(&addr).expect("connect");
    c.write_all(b"GET /metrics HTTP/1.1\r\nHost: localhost\r\n\r\n")
        .expect("request");
    let mut body = String::new();
    c.read_to_string(&mut body).expect("response");
    let _ = srv.kill();
    let _ = srv.wait();
    let _ = Command::new("kill")
        .args(["-TERM", &run.id().to_string()])
        .status();
    let _ = run.wait();
    assert!(body.starts_with("HTTP/1.1 200 OK"), "{body}");
    assert!(
        body.contains("wayside_bus_silent{bus=\"can1\"} 1"),
        "{body}"
    );
    assert!(
        body.contains("wayside_bus_silent{bus=\"can0\"} 0"),
        "{body}"
    );
    assert!(
        body.contains("wayside_stage_up{stage=\"analyzers\"} 1"),
        "{body}"
    );
}
