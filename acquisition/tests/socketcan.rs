//! The SocketCAN source on a machine whose buses cannot be opened (the
//! build machines' kernel has no CAN at all): every bus is reported down
//! and retried with back-off; nothing panics and the stage would keep
//! running. The live behaviour (down/up, error frames, drops) is checked in
//! the vcan VM by `scripts/vcan-rig.sh`.

use std::time::{Duration, Instant};

use wayside_acquisition::{FrameSource, LoadedSite, SocketCanSource, SourceEvent};
use wayside_types::payload::bus_faults;

#[test]
fn buses_that_cannot_be_opened_are_reported_down_and_retried() {
    let mut site = LoadedSite::reference().expect("site");
    // Names no machine has, so that the test means the same everywhere.
    site.site.buses[0].interface = "wsnone0".into();
    site.site.buses[1].interface = "wsnone1".into();
    let mut src = SocketCanSource::open(&site.site, &site.wire).expect("source");
    let start = Instant::now();
    let mut health = None;
    while start.elapsed() < Duration::from_millis(900) {
        match src.next_event(Duration::from_millis(50)).expect("no error") {
            SourceEvent::Idle => {}
            other => panic!("nothing can arrive, got {other:?}"),
        }
        if let Some(h) = src.bus_health() {
            health = Some(h);
        }
    }
    let h = health.expect("a snapshot");
    assert_eq!(h.n_buses, 2);
    for i in 0..2 {
        assert_ne!(
            h.faults[i] & bus_faults::DOWN,
            0,
            "bus {i}: {}",
            bus_faults::names(h.faults[i])
        );
        assert_ne!(
            h.faults[i] & bus_faults::SILENT,
            0,
            "a talking bus quiet for 500 ms"
        );
        // 100 ms, 200 ms, 400 ms: three to four attempts in 0.9 s.
        assert!(
            (2..=5).contains(&h.read_errors[i]),
            "{} attempts",
            h.read_errors[i]
        );
        assert_eq!(h.frames[i], 0);
    }
    // The source's own count has everything up to now; the snapshot lags.
    assert!(src.stats().read_errors >= u64::from(h.read_errors[0] + h.read_errors[1]));
}
