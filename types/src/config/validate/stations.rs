//! The measuring stations the vertical bridges make, and the approach axle
//! counters' places relative to them.

use super::Problems;
use crate::config::raw::RawDetection;
use crate::config::runtime::{Channel, ChannelKind, Station};
use crate::payload::MAX_STATIONS;

/// Groups the vertical bridges by position into stations, in increasing
/// position, and checks the axle counters against the outermost ones.
pub(super) fn validate_stations(
    channels: &[Channel],
    detection: &RawDetection,
    p: &mut Problems,
) -> Vec<Station> {
    let mut stations: Vec<Station> = Vec::new();
    for c in channels
        .iter()
        .filter(|c| c.kind == ChannelKind::VerticalBridge)
    {
        let Some(x) = c.position_m else { continue };
        match stations
            .iter_mut()
            .find(|s| (s.position_m - x).abs() < 0.05)
        {
            Some(s) => s.channels.push(c.index),
            None => stations.push(Station {
                position_m: x,
                channels: vec![c.index],
            }),
        }
    }
    stations.sort_by(|a, b| a.position_m.total_cmp(&b.position_m));
    if stations.len() < 2 {
        p.push(
            "channel",
            "at least two vertical_bridge stations (distinct position_m) are needed to measure speed",
        );
    }
    if stations.len() > MAX_STATIONS {
        p.push(
            "channel",
            format!(
                "{} vertical bridge stations, at most {MAX_STATIONS} are supported",
                stations.len(),
            ),
        );
    }
    if let (Some(lo), Some(hi)) = (stations.first(), stations.last()) {
        check_axle_counters(channels, lo, hi, detection.max_axle_gap_m, p);
    }
    stations
}

/// A train's end is known from an approach axle counter only if no axle of
/// the same train can be between it and the cribs when the last axle has
/// reached them.
fn check_axle_counters(
    channels: &[Channel],
    lo: &Station,
    hi: &Station,
    gap: f64,
    p: &mut Problems,
) {
    for c in channels
        .iter()
        .filter(|c| c.kind == ChannelKind::AxleCounter)
    {
        let Some(x) = c.position_m else { continue };
        let key = format!("channel[{}].position_m", c.index.as_usize());
        if x > lo.position_m && x < hi.position_m {
            p.push(
                key,
                format!(
                    "an axle counter at {x} m lies between the cribs ({} to {} m); it belongs outside the site",
                    lo.position_m, hi.position_m
                ),
            );
        } else {
            let distance = (x - lo.position_m).abs().min((x - hi.position_m).abs());
            if distance <= gap {
                p.push(
                    key,
                    format!(
                        "an axle counter {distance:.1} m from the nearest crib cannot tell a train's end: it must be farther than detection.max_axle_gap_m ({gap} m)"
                    ),
                );
            }
        }
    }
}
