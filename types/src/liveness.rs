//! Heartbeats of the stages' main loops.
//!
//! Each stage calls [`beat`] once per turn of its main loop; the daemon's
//! watchdog (systemd `WATCHDOG=1`) is only fed while the stage's count keeps
//! moving, so a stage stuck inside its loop is restarted by systemd even
//! though its process is still alive. Process-wide counters, no I/O.

use std::sync::atomic::{AtomicU64, Ordering};

/// The five stages, the one definition of their names (`--stage`, the
/// systemd units, health reports).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Stage {
    Acquisition = 0,
    PassDetector = 1,
    Analyzers = 2,
    Storage = 3,
    Uplink = 4,
}

impl Stage {
    /// Every stage, in the order they are started: consumers first, so that
    /// nothing a producer sends finds no one listening.
    pub const START_ORDER: [Stage; 5] = [
        Stage::Storage,
        Stage::Uplink,
        Stage::Analyzers,
        Stage::PassDetector,
        Stage::Acquisition,
    ];

    /// Every stage by its number (as in [`crate::payload::StageHealth`]).
    const BY_NUMBER: [Stage; 5] = [
        Stage::Acquisition,
        Stage::PassDetector,
        Stage::Analyzers,
        Stage::Storage,
        Stage::Uplink,
    ];

    /// The stage's name (`pass-detector`, …), as `--stage` takes it.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Acquisition => "acquisition",
            Stage::PassDetector => "pass-detector",
            Stage::Analyzers => "analyzers",
            Stage::Storage => "storage",
            Stage::Uplink => "uplink",
        }
    }

    /// The stage of a name.
    pub fn from_name(name: &str) -> Option<Stage> {
        Stage::BY_NUMBER.into_iter().find(|s| s.name() == name)
    }

    /// The name of a stage's number (as in [`crate::payload::StageHealth`]).
    pub fn name_of(n: u8) -> &'static str {
        Stage::BY_NUMBER.get(n as usize).map_or("?", |s| s.name())
    }
}

impl std::fmt::Display for Stage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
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
        for (n, s) in Stage::BY_NUMBER.into_iter().enumerate() {
            assert_eq!(s as usize, n);
            assert_eq!(Stage::name_of(n as u8), s.name());
        }
        assert_eq!(Stage::name_of(9), "?");
    }
}
