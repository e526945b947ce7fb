//! From a scenario to frames and ground truth.
//!
//! Signals come from physical models:
//! - every bridge reads the wheels through its influence line, computed from
//!   the rail as a beam on discrete sleeper supports ([`crate::track`]);
//! - a wheel's vertical force is its static load (with curving load transfer)
//!   plus, for a flat wheel, the impact force of the wheel–rail contact model
//!   ([`crate::contact`]) as the bridge bandwidth passes it;
//! - lateral forces come from a quasi-static curving model plus spikes;
//! - the instruments add gauge-factor and gain errors, cross-talk, zero drift
//!   with temperature, mains pickup, noise, quantisation and saturation (the
//!   DBC's range), dead and stuck channels;
//! - the CAN link loses, delays, reorders and bursts frames.

use std::io::Write;

use wayside_acquisition::FrameRecord;
use wayside_types::units::{Rail, Side};

use crate::contact::ContactError;
use crate::scenario::ScenarioError;
use crate::track::{RailSection, TrackError};

mod emitter;
mod generation;
mod impact;
mod instruments;
mod ride_loads;
mod site_model;
mod tag_wire;
mod tags;
mod train;
mod train_truth;
mod truth;

pub use generation::{generate, generate_into};
pub use site_model::SiteModel;
pub use tag_wire::{TagFrameFields, TagWire, TagWireError, decode_tag_frame, encode_tag_frame};
pub use tags::{TAG_FROM_END_M, TAG_MOUNTING};
pub(crate) use train::Curving;
pub use truth::{
    TrainTruth, Truth, TruthAxle, TruthContact, TruthFlat, TruthTagRead, TruthTrain, TruthVehicle,
    TruthWheel,
};

/// Lateral bridge output per kN (rail-foot bridge, nominal).
pub const LATERAL_SENSITIVITY_UVV_PER_KN: f64 = 2.0;

/// Half-length of the zone around an IR scanner in which it sees an axlebox, m.
pub const BOX_GATE_HALF_M: f64 = 0.075;
/// Where the scanner's beam crosses the wheel web / brake disc, relative to
/// the axlebox zone (the classic false target, outside the box gate), m.
pub const WHEEL_SPOT_OFFSET_M: f64 = 0.35;

/// Bridge output per kN of shear difference for a rail profile, µV/V
/// (gauge factor 2, ±45° full bridge: GF/4 · γ, γ = V·Q/(I·t·G)).
pub fn shear_sensitivity_uvv_per_kn(profile: &str) -> f64 {
    let rail = RailSection::by_name(profile).unwrap_or_else(RailSection::uic60e1);
    crate::track::crib_bridge_uvv(1000.0, 0.0, &rail, 2.0)
}

/// Why a scenario could not be generated.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GenerateError {
    #[error("writing the output failed")]
    Io(#[from] std::io::Error),
    #[error(
        "the scenario needs {needed:.1} % of bus {bus}, more than its {limit:.1} % limit; the bus cannot carry it"
    )]
    BusOverload {
        bus: String,
        needed: f64,
        limit: f64,
    },
    /// The ride model refused a vehicle's side.
    #[error("the ride model cannot run vehicle {vehicle} on rail {rail}", rail = .rail.as_str())]
    Ride {
        vehicle: u32,
        rail: Rail,
        #[source]
        source: crate::ride::RideError,
    },
    /// The ride model refused the site's track.
    #[error("the ride model cannot reduce the site's track")]
    RideTrack(#[from] crate::ride::RideError),
    #[error("the site has no vertical-bridge stations")]
    NoStations,
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// The site's track (its rail profile, pads, ballast, sleepers) gives no
    /// model for the `plane` ("vertical" or "lateral") bending of the rail.
    #[error("the site's track gives no {plane} track model")]
    Track {
        plane: &'static str,
        #[source]
        source: TrackError,
    },
    /// The contact model refused a flat wheel's run.
    #[error(
        "the contact model cannot run the flat of vehicle {vehicle}, axle {axle}, {wheel} wheel",
        wheel = .side.as_str()
    )]
    Contact {
        vehicle: u32,
        axle: u32,
        side: Side,
        #[source]
        source: ContactError,
    },
    /// The contact model's history of a flat wheel holds less than one
    /// revolution (too few samples to take the impact pattern from).
    #[error(
        "the contact model's history of the flat of vehicle {vehicle}, axle {axle}, {wheel} wheel is shorter than a revolution",
        wheel = .side.as_str()
    )]
    ContactHistory { vehicle: u32, axle: u32, side: Side },
    #[error("channel {0:?} named by the scenario is not configured at the site")]
    UnknownChannel(String),
    #[error("the train never leaves the site within max_duration_s ({0} s)")]
    NeverLeaves(f64),
    /// The site's tag reader's message cannot be written.
    #[error("the site's tag reader")]
    TagWire(#[from] TagWireError),
}

/// Where generated frames go: a log, or live interfaces.
pub trait FrameSink {
    fn frame(&mut self, f: &FrameRecord, iface: &str) -> std::io::Result<()>;
    /// A line that is not a frame (only logs can carry it).
    fn garbage(&mut self, line: &str) -> std::io::Result<()>;
    fn flush(&mut self) -> std::io::Result<()>;
}

/// Writes `candump -L` lines.
#[derive(Debug)]
pub struct LogSink<W: Write> {
    pub out: W,
}

impl<W: Write> FrameSink for LogSink<W> {
    fn frame(&mut self, f: &FrameRecord, iface: &str) -> std::io::Result<()> {
        writeln!(self.out, "{}", f.to_candump_line(iface))
    }
    fn garbage(&mut self, line: &str) -> std::io::Result<()> {
        writeln!(self.out, "{line}")
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sensitivity_matches_domain_figure() {
        // 27.8 µV/V per 10 kN for 60E1 at gauge factor 2, within 5 %.
        let s = shear_sensitivity_uvv_per_kn("60E1") * 10.0;
        assert!((s - 27.8).abs() / 27.8 < 0.05, "{s}");
    }
}
