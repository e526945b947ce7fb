//! The database on a file system that fills up: a small tmpfs this test
//! mounts (it runs as root, as CI does), the whole pipeline over iceoryx2
//! and a real broker.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use wayside::pipeline::{self, Counters, Input, PipelineConfig, Stage};
use wayside_acquisition::{LoadedSite, Pace};
use wayside_lab::EmbeddedBroker;
use wayside_storage::Reader;
use wayside_types::payload::{StorageHealth, storage_state};
use wayside_types::services::{self, STORAGE_HEALTH};

use crate::common::{Subscriber, assert_matches_schema, simulate, unique_namespace};

/// A tmpfs mounted for the test, unmounted when dropped.
struct Tmpfs {
    dir: PathBuf,
}

impl Tmpfs {
    fn mount(dir: &Path, size: &str) -> Tmpfs {
        std::fs::create_dir_all(dir).expect("mount point");
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir)
            .output()
            .expect("run mount");
        assert!(
            out.status.success(),
            "this test needs to mount a tmpfs (run it as root, as CI does): mount said {}",
            String::from_utf8_lossy(&out.stderr).trim()
        );
        Tmpfs {
            dir: dir.to_path_buf(),
        }
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        // Lazy: a stage still holding a file must not keep the mount.
        let _ = Command::new("umount").arg("-l").arg(&self.dir).status();
    }
}

/// Fills a file system with one file until it refuses; returns the file.
fn fill(dir: &Path) -> PathBuf {
    use std::io::Write as _;
    let path = dir.join("filler");
    let mut f = std::fs::File::create(&path).expect("filler");
    let chunk = vec![0xa5u8; 4096];
    loop {
        match f.write(&chunk) {
            Ok(0) => break,
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::StorageFull => break,
            Err(e) => panic!("filling {}: {e}", path.display()),
        }
    }
    let _ = f.sync_all();
    path
}

fn wait_until(what: &str, timeout: Duration, mut cond: impl FnMut() -> bool) {
    let deadline = Instant::now() + timeout;
    while !cond() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn a_full_disk_holds_results_raises_a_health_alarm_and_resumes_into_the_outbox_when_space_returns()
{
    let tmp = tempfile::tempdir().expect("tmp");
    let (log, truth) = simulate("flat-50mm-60kmh.toml", tmp.path());
    let mnt = Tmpfs::mount(&tmp.path().join("data"), "4m");
    let broker = EmbeddedBroker::start().expect("broker");
    let sub = Subscriber::start(broker.port, "wayside/#");
    let ns = unique_namespace("full");

    let mut site = LoadedSite::reference().expect("site");
    site.site.override_data_dir(mnt.dir.clone());
    site.site
        .override_broker(&broker.url())
        .expect("broker url");
    let cfg = PipelineConfig {
        site,
        namespace: ns.clone(),
        input: Input::Log {
            path: log.clone(),
            pace: Pace::AsFastAsPossible,
        },
        exit_on_end_of_stream: true,
    };
    let counters = Counters::default();
    let tail_stop = Arc::new(AtomicBool::new(false));
    let storage =
        pipeline::spawn_stage(Stage::Storage, &cfg, &counters, tail_stop.clone()).expect("storage");
    let uplink =
        pipeline::spawn_stage(Stage::Uplink, &cfg, &counters, tail_stop.clone()).expect("uplink");

    // The test's own subscriber on storage's health reports.
    let node = services::create_node(&ns, "test-health").expect("node");
    let svc = services::open_edge::<StorageHealth>(&node, &STORAGE_HEALTH).expect("service");
    let health = services::subscriber(&svc, &STORAGE_HEALTH).expect("subscriber");
    let mut reports: Vec<StorageHealth> = Vec::new();
    let poll = |reports: &mut Vec<StorageHealth>| {
        while let Ok(Some(h)) = health.receive() {
            reports.push(*h.payload());
        }
    };
    wait_until(
        "storage's first health report",
        Duration::from_secs(20),
        || {
            poll(&mut reports);
            !reports.is_empty()
        },
    );
    assert_eq!(reports[0].state, storage_state::OK);

    // Fold the WAL into the database so that the next writes need new
    // blocks, then fill the file system.
    let db = mnt.dir.join("wayside.db");
    {
        let c = rusqlite::Connection::open(&db).expect("checkpoint connection");
        let _ = c.query_row("PRAGMA wal_checkpoint(TRUNCATE)", [], |_| Ok(()));
    }
    let filler = fill(&mnt.dir);

    // A train with a flat wheel passes while the disk is full.
    let stop = Arc::new(AtomicBool::new(false));
    let analyzers =
        pipeline::spawn_stage(Stage::Analyzers, &cfg, &counters, stop.clone()).expect("analyzers");
    let detector = pipeline::spawn_stage(Stage::PassDetector, &cfg, &counters, stop.clone())
        .expect("detector");
    let acquisition = pipeline::spawn_stage(Stage::Acquisition, &cfg, &counters, stop.clone())
        .expect("acquisition");
    // Acquisition, detection and analysis run to the end of the log.
    let acq = acquisition
        .join()
        .expect("acquisition did not panic")
        .expect("acquisition ran")
        .expect("acquisition stats");
    assert!(acq.frames > 100_000 && acq.lost_frames == 0, "{acq:?}");
    detector.join().expect("no panic").expect("detector ran");
    analyzers.join().expect("no panic").expect("analyzers ran");

    // Storage said the disk is full, holds every result, and wrote none.
    wait_until("a disk-full health report", Duration::from_secs(20), || {
        poll(&mut reports);
        reports.iter().any(|h| h.state == storage_state::DISK_FULL)
    });
    let full = *reports
        .iter()
        .find(|h| h.state == storage_state::DISK_FULL)
        .expect("disk full");
    assert_eq!(full.sqlite_code & 0xff, rusqlite::ffi::SQLITE_FULL);
    assert!(full.refused_since_ns > 0);
    let st = &counters.storage;
    assert!(st.disk_full.load(Ordering::Relaxed));
    wait_until("every result held", Duration::from_secs(20), || {
        // 26 axles, their vehicles, alarms, the pass and the end marker.
        st.queued.load(Ordering::Relaxed) as u32 > truth.trains[0].axle_count
    });
    assert_eq!(st.passes.load(Ordering::Relaxed), 0);
    assert!(!counters.drained.load(Ordering::SeqCst));
    assert!(!storage.is_finished(), "storage gave up");
    // Nothing was stored, so no report or alarm went up; the health alarm
    // did, on the retained health topic, straight from storage's report.
    let health_alarm = wait_for_health(&sub, "disk_full");
    assert!(health_alarm["storage"]["refused_since"].is_string());
    assert!(health_alarm["storage"]["sqlite_code"].is_i64());
    let delivered_while_full: Vec<String> = sub
        .messages
        .lock()
        .expect("lock")
        .iter()
        .map(|(t, _)| t.clone())
        .filter(|t| !t.ends_with("/health"))
        .collect();
    assert!(
        delivered_while_full.is_empty(),
        "nothing was stored, so nothing uplinked: {delivered_while_full:?}"
    );

    // Space returns: storage writes what it held, in order, and uplink
    // delivers the outbox.
    std::fs::remove_file(&filler).expect("free space");
    wait_until("storage to drain", Duration::from_secs(30), || {
        counters.drained.load(Ordering::SeqCst)
    });
    let reader = Reader::open(&db).expect("reader");
    wait_until("the outbox to empty", Duration::from_secs(30), || {
        reader.outbox_len().expect("outbox") == 0
    });
    let msgs = sub.wait_for(3, Duration::from_secs(10));
    let reports_up: Vec<_> = msgs.iter().filter(|(t, _)| t.ends_with("/pass")).collect();
    let alarms_up: Vec<_> = msgs.iter().filter(|(t, _)| t.ends_with("/alarm")).collect();
    assert_eq!(reports_up.len(), 1, "one train report");
    assert!(
        alarms_up.iter().any(|(_, m)| m["kind"] == "wheel_flat"),
        "{alarms_up:?}"
    );
    assert_matches_schema("train-report.v2.schema.json", &reports_up[0].1);
    for (_, a) in &alarms_up {
        assert_matches_schema("alarm.v1.schema.json", a);
    }
    assert_eq!(reports_up[0].1["axle_count"], truth.trains[0].axle_count);

    // The database holds the pass, its alarm's raw windows, and the event.
    let passes = reader.passes().expect("passes");
    assert_eq!(passes.len(), 1);
    assert_eq!(passes[0].status, "complete");
    assert_eq!(
        passes[0].axle_count,
        Some(truth.trains[0].axle_count as i64)
    );
    assert!(!passes[0].uplink_pending);
    let windows = reader.raw_windows(&passes[0].pass_id).expect("windows");
    assert!(!windows.is_empty(), "raw windows of the flat wheel");
    let events = reader.health_events(10).expect("events");
    let ev = events
        .iter()
        .find(|e| e.kind == "disk_full")
        .expect("a disk_full event");
    assert_eq!(ev.level, "alarm");
    assert!(ev.end_ns.is_some_and(|end| end > ev.t_ns), "{ev:?}");
    assert!(
        ev.detail.contains("wayside.db") && ev.detail.contains("full"),
        "{}",
        ev.detail
    );
    wait_until(
        "an OK health report after the refusal",
        Duration::from_secs(10),
        || {
            poll(&mut reports);
            reports
                .last()
                .is_some_and(|h| h.state == storage_state::OK && h.queued_results == 0)
        },
    );

    wait_for_health(&sub, "ok");

    tail_stop.store(true, Ordering::SeqCst);
    storage.join().expect("no panic").expect("storage ran");
    uplink.join().expect("no panic").expect("uplink ran");
    drop(reader);
}

#[test]
fn storage_started_on_a_full_disk_opens_the_database_when_space_returns() {
    use wayside_types::payload::{ResultKind, ResultMessage};
    use wayside_types::services::{DropCounter, RESULTS};

    let tmp = tempfile::tempdir().expect("tmp");
    let mnt = Tmpfs::mount(&tmp.path().join("data"), "2m");
    let ns = unique_namespace("fullstart");
    let mut site = LoadedSite::reference().expect("site");
    site.site.override_data_dir(mnt.dir.clone());
    // The database exists (an earlier run); then the disk fills up.
    drop(wayside_storage::Store::open(&site.site).expect("create"));
    let filler = fill(&mnt.dir);

    let cfg = PipelineConfig {
        site,
        namespace: ns.clone(),
        input: Input::Live,
        exit_on_end_of_stream: true,
    };
    let counters = Counters::default();
    let stop = Arc::new(AtomicBool::new(false));
    let storage =
        pipeline::spawn_stage(Stage::Storage, &cfg, &counters, stop.clone()).expect("storage");

    let node = services::create_node(&ns, "test-analyzers").expect("node");
    let health_svc = services::open_edge::<StorageHealth>(&node, &STORAGE_HEALTH).expect("service");
    let health = services::subscriber(&health_svc, &STORAGE_HEALTH).expect("subscriber");
    let mut last = None;
    wait_until(
        "a disk-full report at start",
        Duration::from_secs(20),
        || {
            while let Ok(Some(h)) = health.receive() {
                last = Some(*h.payload());
            }
            last.is_some_and(|h| h.state == storage_state::DISK_FULL)
        },
    );
    assert!(
        !storage.is_finished(),
        "storage must wait for space, not exit"
    );

    // The analysers' results keep coming; storage holds them.
    let svc = services::open_edge::<ResultMessage>(&node, &RESULTS).expect("results");
    let publisher = services::publisher(
        &svc,
        &RESULTS,
        stop.clone(),
        Arc::new(DropCounter::default()),
    )
    .expect("publisher");
    let flag = AtomicBool::new(false);
    assert_eq!(
        services::wait_for_subscribers(&node, &svc, 1, Duration::from_secs(10), &flag),
        1
    );
    let pass = [0x42u8; 16];
    let mut results = Vec::new();
    for i in 1..=2 {
        let mut r = ResultMessage::new(ResultKind::Axle, pass);
        r.axle_index = i;
        r.t_ns = 1_000_000_000 * i as i64;
        r.direction = 1;
        r.speed_mps = 20.0;
        r.wheels[0].vertical_kn = 60.0;
        r.wheels[1].vertical_kn = 61.0;
        results.push(r);
    }
    let mut p = ResultMessage::new(ResultKind::Pass, pass);
    p.axle_count = 2;
    p.direction = 1;
    p.start_t_ns = 1_000_000_000;
    p.end_t_ns = 4_000_000_000;
    p.t_ns = p.end_t_ns;
    results.push(p);
    results.push(ResultMessage::new(ResultKind::EndOfStream, [0; 16]));
    for r in results {
        let s = publisher.loan_uninit().expect("loan");
        s.write_payload(r).send().expect("send");
    }
    wait_until("the results held", Duration::from_secs(10), || {
        counters.storage.queued.load(Ordering::Relaxed) == 4
    });
    assert_eq!(counters.storage.passes.load(Ordering::Relaxed), 0);

    std::fs::remove_file(&filler).expect("free space");
    wait_until("storage to drain", Duration::from_secs(30), || {
        counters.drained.load(Ordering::SeqCst)
    });
    let reader = Reader::open(&mnt.dir.join("wayside.db")).expect("reader");
    let passes = reader.passes().expect("passes");
    assert_eq!(passes.len(), 1);
    assert_eq!(passes[0].status, "complete");
    assert!(passes[0].uplink_pending, "its report waits in the outbox");
    assert_eq!(reader.outbox_len().expect("outbox"), 1);
    assert!(
        reader
            .health_events(5)
            .expect("events")
            .iter()
            .any(|e| e.kind == "disk_full" && e.end_ns.is_some())
    );
    stop.store(true, Ordering::SeqCst);
    storage.join().expect("no panic").expect("storage ran");
}

/// Waits for a health message whose storage state is `state`, checks it
/// against its schema and returns it.
fn wait_for_health(sub: &Subscriber, state: &str) -> serde_json::Value {
    let deadline = std::time::Instant::now() + Duration::from_secs(20);
    loop {
        let found = sub
            .messages
            .lock()
            .expect("lock")
            .iter()
            .filter(|(t, _)| t.ends_with("/health"))
            .filter_map(|(_, m)| serde_json::from_slice::<serde_json::Value>(m).ok())
            .find(|m| m["storage"]["state"] == state);
        if let Some(m) = found {
            assert_matches_schema("health.v2.schema.json", &m);
            return m;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "no health message with storage state {state}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}
