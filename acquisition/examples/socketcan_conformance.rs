//! The acquisition conformance check for the SocketCAN source, run inside
//! the vcan VM: while `sim-rig live --log LOG` sends a log onto the site's
//! interfaces, the live source's blocks must be the candump source's blocks
//! of the same log.
//!
//! ```text
//! socketcan_conformance SITE LOG [IDLE_S]
//! ```
//!
//! Reads the site's buses from the first frame until they have been quiet
//! for IDLE_S seconds (default 2), then compares. Exit 0 and the figures on
//! success, 1 and the first difference otherwise.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use wayside_acquisition::testing::{Tolerance, check_conformance};
use wayside_acquisition::{
    CandumpSource, Driver, FrameSource, LoadedSite, Output, Pace, SocketCanSource, SourceError,
    SourceEvent, SourceStats,
};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (Some(site), Some(log)) = (args.first(), args.get(1)) else {
        return Err("usage: socketcan_conformance SITE LOG [IDLE_S]".into());
    };
    let idle = Duration::from_secs_f64(args.get(2).map_or(Ok(2.0), |s| s.parse())?);
    let site = LoadedSite::from_file(&PathBuf::from(site))?;
    let mut live = SocketCanSource::open(&site.site, &site.wire)?;
    eprintln!("socketcan conformance: listening on {}", live.describe());
    let mut driver = Driver::new(site.wire.clone());
    let mut out = Vec::new();
    let mut last_frame: Option<Instant> = None;
    let mut frames = 0u64;
    loop {
        let ev = live.next_event(Duration::from_millis(50))?;
        let is_frame = matches!(ev, SourceEvent::Frame(_));
        // Feed the event through the same driver the stage uses.
        let mut once = OneEvent(Some(ev));
        driver.step(&mut once, Duration::ZERO, &mut out)?;
        if is_frame {
            frames += 1;
            last_frame = Some(Instant::now());
        } else if last_frame.is_some_and(|t| t.elapsed() > idle) {
            break;
        }
    }
    driver.stop(&mut out);
    let health = live.bus_health();
    let mut log_src = CandumpSource::open(&PathBuf::from(log), &site.site, Pace::AsFastAsPossible)?;
    let (mut reference, _) = Driver::collect(site.wire.clone(), &mut log_src)?;
    // The log ends; a live bus does not.
    reference.retain(|o| !matches!(o, Output::Block(b) if b.is_end_of_stream()));
    let tol = Tolerance {
        value: 0.0,
        // Receive times in an emulated guest are late by milliseconds of
        // scheduling; each bus's sample clock starts from its first frame.
        time_ns: 20_000_000,
        absolute_time: false,
        // Each bus is read through its own socket: how the two buses'
        // blocks interleave depends on which is read first, by as much as
        // the guest's scheduling delays (hundreds of ms). Within a group
        // the order must hold, and the numbering must be gapless.
        seq_displacement: u64::MAX,
        ended: false,
        // The sender stalls now and then in an emulated guest; the live
        // source then sees a quiet bus and closes its blocks early.
        same_blocks: false,
    };
    let lost = health.map_or(0, |h| h.kernel_drops.iter().sum::<u64>());
    match check_conformance(&reference, &out, tol) {
        Ok(r) => {
            println!(
                "socketcan conformance: passed: {frames} frames, {} samples ({} missing) of {} reference blocks, {} beacons; max time difference {:.3} ms; kernel drops {lost}",
                r.samples,
                r.missing_samples,
                r.blocks,
                r.beacons,
                r.max_time_diff_ns as f64 / 1e6
            );
            Ok(())
        }
        Err(e) => {
            println!(
                "socketcan conformance: FAILED after {frames} frames (kernel drops {lost}): {e}"
            );
            std::process::exit(1);
        }
    }
}

/// A source that yields one event it was given (to drive [`Driver`] with
/// events read here).
struct OneEvent(Option<SourceEvent>);

impl FrameSource for OneEvent {
    fn next_event(&mut self, _: Duration) -> Result<SourceEvent, SourceError> {
        Ok(self.0.take().unwrap_or(SourceEvent::Idle))
    }
    fn stats(&self) -> SourceStats {
        Default::default()
    }
    fn describe(&self) -> String {
        "one event".into()
    }
}
