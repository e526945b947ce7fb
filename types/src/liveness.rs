//! Heartbeats of the stages' main loops.
//!
//! Each stage calls [`beat`] once per turn of its main loop; the daemon's
//! watchdog (systemd `WATCHDOG=1`) is only fed while the stage's count keeps
//! moving, so a stage stuck inside its loop is restarted by systemd even
//! though its process is still alive. Process-wide counters, no I/O.

use std::sync::atomic::{AtomicU64, Ordering};

/// The stages whose loops beat.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    Acquisition = 0,
    PassDetector = 1,
    Analyzers = 2,
    Storage = 3,
    Uplink = 4,
}

impl Stage {
    /// The stage of a `--stage` name.
    pub fn from_name(name: &str) -> Option<Stage> {
        Some(match name {
            "acquisition" => Stage::Acquisition,
            "pass-detector" => Stage::PassDetector,
            "analyzers" => Stage::Analyzers,
            "storage" => Stage::Storage,
            "uplink" => Stage::Uplink,
            _ => return None,
        })
    }

    /// The `--stage` name of a stage's number (as in [`crate::payload::StageHealth`]).
    pub fn name_of(n: u8) -> &'static str {
        [
            "acquisition",
            "pass-detector",
            "analyzers",
            "storage",
            "uplink",
        ]
        .get(n as usize)
        .copied()
        .unwrap_or("?")
    }
}

static BEATS: [AtomicU64; 5] = [const { AtomicU64::new(0) }; 5];

/// One turn of `stage`'s main loop.
pub fn beat(stage: Stage) {
    BEATS[stage as usize].fetch_add(1, Ordering::Relaxed);
}

/// The turns `stage`'s main loop has made in this process.
pub fn beats(stage: Stage) -> u64 {
    BEATS[stage as usize].load(Ordering::Relaxed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn beats_count_per_stage() {
        let before = (beats(Stage::Uplink), beats(Stage::Storage));
        beat(Stage::Uplink);
        beat(Stage::Uplink);
        assert_eq!(beats(Stage::Uplink), before.0 + 2);
        assert_eq!(beats(Stage::Storage), before.1);
        assert_eq!(Stage::from_name("pass-detector"), Some(Stage::PassDetector));
        assert_eq!(Stage::from_name("x"), None);
    }
}
