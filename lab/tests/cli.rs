//! `wayside-lab` as a user runs it.

use std::io::{BufRead as _, BufReader};
use std::process::{Command, Stdio};

use crate::repo;

#[test]
fn the_broker_prints_where_it_listens_and_takes_connections() {
    let mut child = Command::new(env!("CARGO_BIN_EXE_wayside-lab"))
        .args(["broker", "--port", "0"])
        .env("RUST_LOG", "error")
        .stdout(Stdio::piped())
        .spawn()
        .expect("start wayside-lab broker");
    let mut line = String::new();
    BufReader::new(child.stdout.take().expect("stdout"))
        .read_line(&mut line)
        .expect("read");
    let addr = line
        .trim()
        .strip_prefix("MQTT broker listening on mqtt://")
        .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
        .to_string();
    let connected = std::net::TcpStream::connect(&addr);
    let _ = child.kill();
    let _ = child.wait();
    connected.unwrap_or_else(|e| panic!("cannot connect to {addr}: {e}"));
}

#[test]
fn accuracy_scores_a_library_as_json() {
    let dir = tempfile::tempdir().expect("tmp");
    std::fs::copy(
        repo().join("scenarios/commuter-4car-80kmh.toml"),
        dir.path().join("commuter.toml"),
    )
    .expect("copy scenario");
    let out = Command::new(env!("CARGO_BIN_EXE_wayside-lab"))
        .args(["accuracy", "--json", "--scenarios"])
        .arg(dir.path())
        .output()
        .expect("run wayside-lab accuracy");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let scores: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let scores = scores.as_array().expect("an array of train scores");
    assert_eq!(scores.len(), 1, "one train in the library");
    assert_eq!(scores[0]["axles_true"], 16);
    assert_eq!(scores[0]["axles_found"], scores[0]["axles_true"]);
}
