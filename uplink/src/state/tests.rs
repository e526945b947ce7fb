//! The state machine's decisions, with a recording client and an outbox in
//! memory in place of the broker and the database.

use std::cell::{Cell, RefCell};
use std::path::Path;
use std::rc::Rc;

use rumqttc::{ConnAck, ConnectReturnCode, PubAck};
use wayside_messages::{HEALTH_SCHEMA, STATUS_SCHEMA};
use wayside_types::REFERENCE_SITE_TOML;
use wayside_types::payload::storage_state;

use super::*;

/// A publish the client was handed.
#[derive(Debug, Clone, PartialEq)]
struct Sent {
    topic: String,
    retain: bool,
    payload: String,
}

/// A connection's client that records what it is handed; `full` refuses
/// like a full request queue.
#[derive(Clone, Default)]
struct FakeClient {
    sent: Rc<RefCell<Vec<Sent>>>,
    full: Rc<Cell<bool>>,
}

impl FakeClient {
    fn sent(&self) -> Vec<Sent> {
        self.sent.borrow().clone()
    }

    fn topics(&self) -> Vec<String> {
        self.sent.borrow().iter().map(|s| s.topic.clone()).collect()
    }
}

impl Client for FakeClient {
    fn try_publish(&self, topic: &str, retain: bool, payload: Vec<u8>) -> bool {
        if self.full.get() {
            return false;
        }
        self.sent.borrow_mut().push(Sent {
            topic: topic.to_string(),
            retain,
            payload: String::from_utf8(payload).expect("text"),
        });
        true
    }
}

type Rows = Rc<RefCell<Vec<(String, OutboxMessage)>>>;

/// Storage with its outbox rows (in send order) in memory; records the
/// acknowledgements passed on to it.
#[derive(Clone, Default)]
struct FakeStorage {
    rows: Rows,
    acks: Rc<RefCell<Vec<String>>>,
}

impl FakeStorage {
    fn with_rows(ids: &[&str]) -> FakeStorage {
        let s = FakeStorage::default();
        for id in ids {
            s.add(id, format!("{{\"message_id\":\"{id}\"}}"));
        }
        s
    }

    fn add(&self, id: &str, payload: String) {
        self.rows.borrow_mut().push((
            id.to_string(),
            OutboxMessage {
                topic: format!("t/{id}"),
                payload: payload.into_bytes(),
                retain: false,
            },
        ));
    }

    /// What storage does once an acknowledgement reached it.
    fn remove(&self, id: &str) {
        self.rows.borrow_mut().retain(|(i, _)| i != id);
    }

    fn acks(&self) -> Vec<String> {
        self.acks.borrow().clone()
    }
}

struct FakeOutbox(Rows);

impl Outbox for FakeOutbox {
    fn pending_ids(&self, limit: usize) -> Result<Vec<String>, OutboxError> {
        Ok(self
            .0
            .borrow()
            .iter()
            .take(limit)
            .map(|r| r.0.clone())
            .collect())
    }

    fn message(&self, id: &str) -> Result<Option<OutboxMessage>, OutboxError> {
        Ok(self
            .0
            .borrow()
            .iter()
            .find(|r| r.0 == id)
            .map(|r| r.1.clone()))
    }

    fn is_pending(&self, id: &str) -> Result<bool, OutboxError> {
        Ok(self.0.borrow().iter().any(|r| r.0 == id))
    }

    fn pending(&self) -> Result<i64, OutboxError> {
        Ok(self.0.borrow().len() as i64)
    }
}

impl Storage for FakeStorage {
    type Outbox = FakeOutbox;

    fn open_outbox(&self) -> Option<FakeOutbox> {
        Some(FakeOutbox(self.rows.clone()))
    }

    fn ack(&self, message_id: &str) {
        self.acks.borrow_mut().push(message_id.to_string());
    }
}

type TestUplink<'a> = Uplink<'a, FakeStorage, FakeClient>;

fn site() -> SiteConfig {
    SiteConfig::from_toml_str(REFERENCE_SITE_TOML, Path::new(".")).expect("site")
}

fn health_topic(site: &SiteConfig) -> String {
    wayside_messages::topic(
        &site.uplink.topic_prefix,
        &site.site.id,
        wayside_messages::TopicKind::Health,
    )
}

fn uplink<'a>(
    site: &'a SiteConfig,
    stats: &'a UplinkStats,
    storage: &FakeStorage,
    window: usize,
) -> TestUplink<'a> {
    Uplink::new(site, stats, storage.clone(), health_topic(site), window)
}

fn event(up: &mut TestUplink<'_>, epoch: u64, event: Event) {
    up.on_link(Link::Event { epoch, event });
}

/// A new connection of `epoch` that the broker accepts.
fn connect(up: &mut TestUplink<'_>, epoch: u64) -> FakeClient {
    let client = FakeClient::default();
    up.on_link(Link::Up {
        epoch,
        client: client.clone(),
        opened_ns: 1_767_225_600_000_000_000 + epoch as i64 * 1_000_000_000,
    });
    event(up, epoch, conn_ack());
    client
}

fn conn_ack() -> Event {
    Event::Incoming(Packet::ConnAck(ConnAck {
        session_present: false,
        code: ConnectReturnCode::Success,
    }))
}

/// rumqttc sent the next publish under `pkid`.
fn out(up: &mut TestUplink<'_>, epoch: u64, pkid: u16) {
    event(up, epoch, Event::Outgoing(Outgoing::Publish(pkid)));
}

fn puback(up: &mut TestUplink<'_>, epoch: u64, pkid: u16) {
    event(
        up,
        epoch,
        Event::Incoming(Packet::PubAck(PubAck::new(pkid))),
    );
}

fn lose(up: &mut TestUplink<'_>, epoch: u64) {
    up.on_link(Link::Down {
        epoch,
        error: "connection reset".into(),
        was_connected: true,
    });
}

fn count(c: &std::sync::atomic::AtomicU64) -> u64 {
    c.load(Ordering::Relaxed)
}

#[test]
fn a_puback_for_an_outbox_message_reaches_storage_and_frees_room() {
    let (site, stats, storage) = (
        site(),
        UplinkStats::default(),
        FakeStorage::with_rows(&["a", "b"]),
    );
    let mut up = uplink(&site, &stats, &storage, 2);
    let client = connect(&mut up, 1);
    up.pump();
    // The `online` status first (no health snapshot yet), then the oldest row.
    assert_eq!(client.topics(), [health_topic(&site), "t/a".into()]);
    assert_eq!(up.in_flight(), 2);
    up.pump();
    assert_eq!(client.sent().len(), 2, "the window is full");
    out(&mut up, 1, 1);
    out(&mut up, 1, 2);
    puback(&mut up, 1, 2);
    assert_eq!(storage.acks(), ["a"]);
    assert_eq!(count(&stats.acknowledged), 1);
    assert_eq!(up.in_flight(), 1);
    up.pump();
    // "a" waits for storage to remove it; it is not sent again.
    assert_eq!(client.topics()[2..], ["t/b".to_string()]);
    assert_eq!(count(&stats.published), 2);
    assert_eq!(count(&stats.resent), 0);
}

#[test]
fn a_lost_connection_sends_what_was_in_flight_again_with_the_same_id() {
    let (site, stats, storage) = (
        site(),
        UplinkStats::default(),
        FakeStorage::with_rows(&["a"]),
    );
    let mut up = uplink(&site, &stats, &storage, 4);
    let first = connect(&mut up, 1);
    up.pump();
    out(&mut up, 1, 1);
    out(&mut up, 1, 2);
    lose(&mut up, 1);
    assert!(!up.connected());
    assert_eq!(up.in_flight(), 0);
    assert_eq!(count(&stats.connection_errors), 1);
    // A PUBACK of the old connection that arrives late matches nothing.
    puback(&mut up, 1, 2);
    assert!(storage.acks().is_empty());

    let second = connect(&mut up, 2);
    up.pump();
    // The site is announced online again, and "a" goes again as it was.
    assert_eq!(second.topics(), [health_topic(&site), "t/a".into()]);
    assert_eq!(second.sent()[1], first.sent()[1]);
    assert_eq!(count(&stats.published), 2);
    assert_eq!(count(&stats.resent), 1);
    out(&mut up, 2, 1);
    out(&mut up, 2, 2);
    puback(&mut up, 2, 2);
    assert_eq!(storage.acks(), ["a"]);
}

#[test]
fn an_oversized_outbox_message_is_counted_once_and_skipped() {
    let (site, stats) = (site(), UplinkStats::default());
    let storage = FakeStorage::default();
    storage.add("big", "x".repeat(MAX_MESSAGE_BYTES + 1));
    storage.add("small", "{}".into());
    let mut up = uplink(&site, &stats, &storage, 4);
    let client = connect(&mut up, 1);
    up.pump();
    up.pump();
    assert_eq!(client.topics(), [health_topic(&site), "t/small".into()]);
    assert_eq!(count(&stats.oversized), 1);
    assert_eq!(count(&stats.published), 1);
    // It stays in the outbox, and is not counted again on the next connection.
    lose(&mut up, 1);
    let again = connect(&mut up, 2);
    up.pump();
    assert!(!again.topics().contains(&"t/big".to_string()));
    assert_eq!(count(&stats.oversized), 1);
}

#[test]
fn the_health_message_waits_for_a_connection_and_goes_again_after_a_reconnect() {
    let (site, stats, storage) = (site(), UplinkStats::default(), FakeStorage::default());
    let mut up = uplink(&site, &stats, &storage, 4);
    up.refresh_health(Some(ChannelHealth::empty()), false);
    up.pump();
    // A connection the broker has not yet accepted does not take it either.
    let first = FakeClient::default();
    up.on_link(Link::Up {
        epoch: 1,
        client: first.clone(),
        opened_ns: 1_767_225_601_000_000_000,
    });
    up.pump();
    assert!(first.sent().is_empty());
    event(&mut up, 1, conn_ack());
    up.pump();
    // The snapshot replaces the `online` status.
    let sent = first.sent();
    assert_eq!(sent.len(), 1);
    assert_eq!(sent[0].topic, health_topic(&site));
    assert!(sent[0].retain);
    assert!(
        sent[0].payload.contains(HEALTH_SCHEMA),
        "{}",
        sent[0].payload
    );
    out(&mut up, 1, 1);
    puback(&mut up, 1, 1);
    assert_eq!(count(&stats.health_acknowledged), 1);
    up.pump();
    assert_eq!(first.sent().len(), 1, "acknowledged: not sent again");

    // The broker may have restarted without its retained state: the same
    // message goes again, stamped with the connection it goes out on.
    lose(&mut up, 1);
    let second = connect(&mut up, 2);
    up.pump();
    let again = second.sent();
    assert_eq!(again.len(), 1);
    let json = |p: &str| serde_json::from_str::<serde_json::Value>(p).expect("json");
    let (mut a, mut b) = (json(&sent[0].payload), json(&again[0].payload));
    assert_eq!(a["connection_opened"], "2026-01-01T00:00:01.000000Z");
    assert_eq!(b["connection_opened"], "2026-01-01T00:00:02.000000Z");
    a["connection_opened"] = serde_json::Value::Null;
    b["connection_opened"] = serde_json::Value::Null;
    assert_eq!(a, b, "the same message, under its message ID");
}

#[test]
fn storage_changing_its_state_makes_a_new_health_message() {
    let (site, stats, storage) = (site(), UplinkStats::default(), FakeStorage::default());
    let mut up = uplink(&site, &stats, &storage, 4);
    let report = |state| StorageHealth {
        t_ns: 1,
        state,
        _reserved: [0; 3],
        sqlite_code: 0,
        refused_since_ns: 0,
        queued_results: 0,
        queued_bytes: 0,
        outbox_len: 0,
        database_bytes: 0,
        write_errors: 0,
        disk_free_bytes: u64::MAX,
    };
    assert!(
        up.storage_health(report(storage_state::OK)),
        "the first report"
    );
    assert!(!up.storage_health(report(storage_state::OK)));
    let client = connect(&mut up, 1);
    up.refresh_health(None, false);
    up.pump();
    assert!(
        client.sent()[0].payload.contains(STATUS_SCHEMA),
        "nothing new: the status"
    );
    let changed = up.storage_health(report(storage_state::DISK_FULL));
    assert!(changed);
    up.refresh_health(None, changed);
    up.pump();
    let health = &client.sent()[1].payload;
    assert!(
        health.contains(HEALTH_SCHEMA) && health.contains("disk_full"),
        "{health}"
    );
}

#[test]
fn a_stage_reporting_for_the_first_time_makes_a_new_health_message() {
    // Regression: a short log ended acquisition after the detector's last
    // snapshot, and the retained health never named acquisition.
    let (site, stats, storage) = (site(), UplinkStats::default(), FakeStorage::default());
    let mut up = uplink(&site, &stats, &storage, 4);
    let client = connect(&mut up, 1);
    up.refresh_health(Some(ChannelHealth::empty()), false);
    up.pump();
    assert!(!client.sent()[0].payload.contains("\"acquisition\""));
    let figures = StageHealth {
        t_ns: 1,
        stage: wayside_types::liveness::Stage::Acquisition as u8,
        connected: 0,
        _reserved: [0; 2],
        pid: 7,
        received: 100,
        sent: 10,
        dropped: 0,
        backlog: 0,
        last_ack_ns: 0,
    };
    let first = up.stage_figures(figures);
    assert!(first, "the first figures");
    up.refresh_health(None, first);
    up.pump();
    let health = &client.sent()[1].payload;
    assert!(health.contains("\"acquisition\""), "{health}");
    // Its later figures wait for the next snapshot.
    assert!(!up.stage_figures(StageHealth {
        received: 200,
        ..figures
    }));
}

#[test]
fn no_puback_in_time_drops_the_connection() {
    let (site, stats, storage) = (
        site(),
        UplinkStats::default(),
        FakeStorage::with_rows(&["a"]),
    );
    let mut up = uplink(&site, &stats, &storage, 4);
    let (reconnect, mut epochs) = watch::channel(0u64);
    let timeout = Duration::from_secs(30);
    connect(&mut up, 1);
    up.pump();
    out(&mut up, 1, 1);
    out(&mut up, 1, 2);
    let t0 = Instant::now();
    up.housekeeping(t0 + Duration::from_secs(10), timeout, &reconnect);
    assert!(!epochs.has_changed().expect("open"));
    assert!(up.connected());
    up.housekeeping(t0 + Duration::from_secs(31), timeout, &reconnect);
    assert!(epochs.has_changed().expect("open"));
    assert_eq!(*epochs.borrow_and_update(), 1, "the connection to drop");
    assert_eq!(count(&stats.ack_timeouts), 1);
    assert!(!up.connected());
}

#[test]
fn an_acknowledgement_storage_missed_is_passed_on_again_until_the_row_is_gone() {
    let (site, stats, storage) = (
        site(),
        UplinkStats::default(),
        FakeStorage::with_rows(&["a"]),
    );
    let mut up = uplink(&site, &stats, &storage, 4);
    let (reconnect, _epochs) = watch::channel(0u64);
    let timeout = Duration::from_secs(30);
    connect(&mut up, 1);
    up.pump();
    out(&mut up, 1, 1);
    out(&mut up, 1, 2);
    puback(&mut up, 1, 2);
    let t0 = Instant::now();
    up.housekeeping(t0 + Duration::from_secs(1), timeout, &reconnect);
    assert_eq!(storage.acks(), ["a"]);
    up.housekeeping(t0 + Duration::from_secs(3), timeout, &reconnect);
    assert_eq!(storage.acks(), ["a", "a"], "still in the outbox");
    storage.remove("a");
    up.housekeeping(t0 + Duration::from_secs(6), timeout, &reconnect);
    up.housekeeping(t0 + Duration::from_secs(9), timeout, &reconnect);
    assert_eq!(storage.acks(), ["a", "a"], "removed: forgotten");
}

#[test]
fn a_full_request_queue_leaves_the_message_for_the_next_pump() {
    let (site, stats, storage) = (
        site(),
        UplinkStats::default(),
        FakeStorage::with_rows(&["a"]),
    );
    let mut up = uplink(&site, &stats, &storage, 4);
    let client = connect(&mut up, 1);
    client.full.set(true);
    up.pump();
    assert_eq!(up.in_flight(), 0);
    assert_eq!(count(&stats.published), 0);
    client.full.set(false);
    up.pump();
    assert_eq!(client.topics(), [health_topic(&site), "t/a".into()]);
    assert_eq!(count(&stats.published), 1);
}

#[test]
fn the_farewell_is_a_retained_offline_status_whose_puback_is_seen() {
    let (site, stats, storage) = (site(), UplinkStats::default(), FakeStorage::default());
    let mut up = uplink(&site, &stats, &storage, 4);
    let client = connect(&mut up, 1);
    up.pump();
    out(&mut up, 1, 1);
    assert!(up.say_farewell());
    let bye = client.sent().pop().expect("farewell");
    assert_eq!(bye.topic, health_topic(&site));
    assert!(bye.retain);
    assert!(
        bye.payload.contains("\"offline\"") && bye.payload.contains("\"shutdown\""),
        "{}",
        bye.payload
    );
    assert!(!up.farewell_acked());
    out(&mut up, 1, 2);
    puback(&mut up, 1, 1);
    assert!(!up.farewell_acked(), "the PUBACK of the `online` status");
    puback(&mut up, 1, 2);
    assert!(up.farewell_acked());
}
