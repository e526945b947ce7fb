//! Types shared by the wayside stages.
//!
//! This crate is the contract between the stages and nothing more: the
//! fixed-layout payloads that travel over iceoryx2 ([`payload`]), the services
//! they travel on with their QoS ([`services`]), identifier and unit newtypes
//! ([`units`]) and the site configuration every stage is started with
//! ([`config`]), and the doorbells the stages wake each other with
//! ([`bell`]). It performs no file or network I/O beyond the shared memory
//! of its ports and bells; stage crates depend on it and never on one
//! another.
//!
//! ```
//! use wayside_types::config::SiteConfig;
//! let text = wayside_types::REFERENCE_SITE_TOML;
//! let site = SiteConfig::from_toml_str(text, std::path::Path::new("config")).unwrap();
//! assert_eq!(site.stations.len(), 4);
//! ```

pub mod bell;
pub mod config;
pub mod liveness;
pub mod methods;
pub mod payload;
pub mod services;
pub mod units;

pub use config::{ChannelKind, ConfigError, SiteConfig, TravelDirection};
pub use payload::{
    BeaconEvent, BusHealth, DetectorEvent, DetectorEventKind, OutboxAck, ResultKind, ResultMessage,
    SampleBlock, TrainId, WheelResult,
};
pub use units::{ChannelIndex, Rail, Side};

/// The reference site configuration shipped with the project (the embedded
/// default of `wayside-lab demo` and `wayside config default`).
pub const REFERENCE_SITE_TOML: &str = include_str!("../../config/site.toml");

/// The DBC file describing the reference site's CAN wire format.
pub const REFERENCE_DBC: &str = include_str!("../../config/wayside.dbc");
