//! The simulator rig: train passes over a configured site, written as the
//! frames the site's CAN buses would carry (a `candump -L` log, or live onto
//! SocketCAN interfaces), with the ground truth of every axle and wheel.
//!
//! The physics:
//! - [`track`]: the rail as a beam on discrete sleeper supports, giving the
//!   influence line of every bridge and of the rail accelerometer;
//! - [`contact`]: the wheel–rail contact of a flat wheel (unsprung mass on a
//!   Hertz spring over a P2-type track), giving impact forces;
//! - the generator adds the train (consists, speed profiles, curving), the
//!   instruments' imperfections and the CAN link's faults.
//!
//! Frames are encoded with acquisition's [`WireFormat`](wayside_acquisition::WireFormat),
//! so the simulator and the decoder share one definition of the wire; the
//! vehicle tag reader's frame ([`encode_tag_frame`]) is the exception until
//! that format describes it ([`TagWire`]).
//!
//! Vehicles may carry numbers, a leading end and tags (see `PHYSICS.md`):
//! the truth then names every wheel by its [`wayside_vehicle::WheelKey`]
//! and lists every tag read the site's reader sent.
//!
//! ```
//! use wayside_acquisition::LoadedSite;
//! use wayside_sim_rig::{Scenario, generate};
//! let site = LoadedSite::reference().unwrap();
//! let scenario = Scenario::from_toml_str(r#"
//!     purpose = "one wagon"
//!     speed_kmh = 60.0
//!     lead_in_s = 0.5
//!     lead_out_s = 0.5
//!     [[vehicle]]
//!     length_m = 14.0
//!     bogie_centres_m = 9.0
//!     wheelbase_m = 1.8
//!     wheel_load_kn = 50.0
//! "#, "doc").unwrap();
//! let mut log = Vec::new();
//! let truth = generate(&site.site, &site.wire, &scenario, "doc", &mut log).unwrap();
//! assert_eq!(truth.trains[0].axle_count, 4);
//! ```

pub mod contact;
pub mod fleet;
mod generate;
mod live;
mod motion;
pub mod ride;
mod scenario;
pub mod track;

pub use generate::{
    BOX_GATE_HALF_M, FrameSink, GenerateError, LATERAL_SENSITIVITY_UVV_PER_KN, LogSink, SiteModel,
    TAG_FROM_END_M, TAG_MOUNTING, TagFrameFields, TagWire, TagWireError, TrainTruth, Truth,
    TruthAxle, TruthContact, TruthFlat, TruthTagRead, TruthTrain, TruthVehicle, TruthWheel,
    WHEEL_SPOT_OFFSET_M, decode_tag_frame, encode_tag_frame, generate, generate_into,
    shear_sensitivity_uvv_per_kn,
};
pub use live::{LiveSink, open_live};
pub use motion::Motion;
pub use scenario::{
    Beacon, Burst, Curve, Day, DayPlan, DayTrain, Faults, FlatSpec, Fleet, HotSpot, Identity,
    LateralSpike, Leading, NamedType, Phase, ResolvedVehicle, Scenario, ScenarioError, Sensors,
    StuckChannel, TagReader, Unit, UnitVehicle, VehicleSpec, library,
};
