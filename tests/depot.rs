//! The depot consumer: hostile messages from the broker, a depot that was
//! away, and `wayside-depot report`.

use std::process::Command;
use std::time::Duration;

use crate::common::mqtt::{BrokerProcess, Depot, output_within, site_config, wait_until};
use crate::common::{simulate, unique_namespace};
use rumqttc::{AsyncClient, Event, MqttOptions, Packet, QoS};

/// Publishes raw payloads (QoS 1, each acknowledged) from a client of its own.
fn publish_raw(port: u16, messages: Vec<(String, Vec<u8>)>) {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    rt.block_on(async move {
        let mut opts = MqttOptions::new(
            format!("evil-{}", uuid::Uuid::new_v4().simple()),
            "127.0.0.1",
            port,
        );
        opts.set_max_packet_size(8 << 20, 8 << 20);
        let (client, mut ev) = AsyncClient::new(opts, 64);
        let n = messages.len();
        for (topic, payload) in messages {
            client
                .publish(topic, QoS::AtLeastOnce, false, payload)
                .await
                .expect("queue publish");
        }
        let mut acked = 0;
        while acked < n {
            match tokio::time::timeout(Duration::from_secs(10), ev.poll()).await {
                Ok(Ok(Event::Incoming(Packet::PubAck(_)))) => acked += 1,
                Ok(Ok(_)) => {}
                Ok(Err(e)) => panic!("publisher connection: {e}"),
                Err(_) => panic!("no PUBACK for {} of {n} publishes", n - acked),
            }
        }
    });
}

fn valid_alarm(site: &str, id: &str) -> Vec<u8> {
    serde_json::to_vec(&serde_json::json!({
        "schema": "wayside/alarm/v1",
        "message_id": id,
        "site_id": site,
        "pass_id": "01a26d00-0000-7000-8000-0000000000ff",
        "time": "2026-01-01T00:00:01.5Z",
        "train": {"identified": false, "operator": null, "train_number": null, "operation_number": null},
        "kind": "hot_box", "level": 3, "level_name": "stop",
        "axle_index": 7, "vehicle_index": 2, "rail": "B", "side": "right",
        "value": 95.0, "limit": 80.0, "unit": "K", "speed_kmh": 90.0
    }))
    .expect("json")
}

#[test]
fn malformed_and_oversized_messages_are_counted_and_never_stop_the_depot() {
    let dir = tempfile::tempdir().expect("tmp");
    let broker = BrokerProcess::start(dir.path());
    let depot = Depot::start(broker.port, &dir.path().join("depot.db"));
    let mut wrong_level: serde_json::Value =
        serde_json::from_slice(&valid_alarm("K1", "01a26d00-0000-7000-8000-000000000002"))
            .expect("json");
    wrong_level["level"] = serde_json::json!("high");
    let mut huge = valid_alarm("K1", "01a26d00-0000-7000-8000-000000000003");
    huge.splice(
        1..1,
        format!("\"padding\": \"{}\", ", "x".repeat(2 << 20)).into_bytes(),
    );
    let hostile: Vec<(&str, Vec<u8>)> = vec![
        ("wayside/K1/pass", vec![0xff, 0xfe, 0x00, 0x80]),
        ("wayside/K1/pass", Vec::new()),
        (
            "wayside/K1/alarm",
            b"{\"schema\": \"wayside/alarm/v1\", ".to_vec(),
        ),
        ("wayside/K1/alarm", "[".repeat(100_000).into_bytes()),
        (
            "wayside/K1/alarm",
            serde_json::to_vec(&wrong_level).expect("json"),
        ),
        (
            "wayside/K1/pass",
            valid_alarm("K1", "01a26d00-0000-7000-8000-000000000004"),
        ),
        (
            "wayside/K2/alarm",
            valid_alarm("K1", "01a26d00-0000-7000-8000-000000000005"),
        ),
        (
            "wayside/K1/commands",
            valid_alarm("K1", "01a26d00-0000-7000-8000-000000000006"),
        ),
        ("wayside/K1/alarm", huge),
    ];
    let n_hostile = hostile.len() as u64;
    let mut all: Vec<(String, Vec<u8>)> = hostile
        .into_iter()
        .map(|(t, p)| (t.to_string(), p))
        .collect();
    // A good message after all of them, and its duplicate.
    let good = valid_alarm("K1", "01a26d00-0000-7000-8000-000000000001");
    all.push(("wayside/K1/alarm".into(), good.clone()));
    all.push(("wayside/K1/alarm".into(), good));
    publish_raw(broker.port, all);

    wait_until("every message handled", Duration::from_secs(20), || {
        let s = &depot.stats;
        let done: u64 = [&s.rejected, &s.stored, &s.duplicates]
            .iter()
            .map(|c| c.load(std::sync::atomic::Ordering::SeqCst))
            .sum();
        done >= n_hostile + 2
    });
    assert!(depot.is_running(), "the depot consumer survived");
    let s = &depot.stats;
    use std::sync::atomic::Ordering::SeqCst;
    assert_eq!(s.received.load(SeqCst), n_hostile + 2);
    assert_eq!(s.rejected.load(SeqCst), n_hostile);
    assert_eq!(s.stored.load(SeqCst), 1);
    assert_eq!(s.duplicates.load(SeqCst), 1);
    let r = depot.report();
    let reasons: Vec<(&str, i64)> = r.rejected.iter().map(|(k, n)| (k.as_str(), *n)).collect();
    assert_eq!(
        reasons,
        vec![
            ("invalid", 1),
            ("not_json", 4),
            ("oversized", 1),
            ("schema", 1),
            ("site_mismatch", 1),
            ("topic", 1)
        ]
    );
    assert_eq!(r.sites.len(), 1);
    assert_eq!(r.sites[0].alarms_by_level, vec![("stop".to_string(), 1)]);

    // The report on the command line.
    let out = Command::new(crate::common::workspace_bin("wayside-depot"))
        .args(["report", "--db"])
        .arg(&depot.db)
        .output()
        .expect("run");
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("site K1: 0 passes, 1 alarms (1 stop)"),
        "{text}"
    );
    assert!(text.contains("rejected: 9 ("), "{text}");
    assert!(
        text.contains("duplicates received and ignored: 1"),
        "{text}"
    );
}

#[test]
fn a_depot_that_was_away_gets_what_the_broker_kept_for_its_session() {
    let dir = tempfile::tempdir().expect("tmp");
    let (log, truth) = simulate("flat-50mm-60kmh.toml", dir.path());
    let broker = BrokerProcess::start(dir.path());
    let db = dir.path().join("depot.db");
    let mut depot = Depot::start(broker.port, &db);
    let client_id = depot.client_id.clone();
    depot.stop();

    // The site uplinks a train (and its alarm) while the depot is away.
    let config = site_config(dir.path(), &[]);
    let mut replay = Command::new(env!("CARGO_BIN_EXE_wayside"));
    replay
        .args(["replay", "--config"])
        .arg(&config)
        .arg(&log)
        .args([
            "--broker",
            &broker.url(),
            "--namespace",
            &unique_namespace("away"),
        ])
        .arg("--data-dir")
        .arg(dir.path().join("data"));
    let out = output_within(&mut replay, Duration::from_secs(120));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let depot = Depot::restart(broker.port, &db, &client_id);
    let r = depot.wait_for(1, 1, Duration::from_secs(20));
    assert_eq!(r.sites.len(), 1, "{r:?}");
    let s = &r.sites[0];
    assert_eq!(s.passes, 1);
    assert!(s.alarms >= 1);
    assert_eq!(s.latest_trains[0].train_number.as_deref(), Some("8103"));
    assert_eq!(
        s.latest_trains[0].axle_count as u32,
        truth.trains[0].axle_count
    );
    assert_eq!(s.latest_trains[0].alarms, s.alarms);
}
