//! The analysers: per-wheel vertical load, vehicle and train loads and mass.
//!
//! [`Analyzer`] is the I/O-free core (push sample blocks and detector events,
//! get [`ResultMessage`](wayside_types::ResultMessage)s); [`run`] binds it to
//! iceoryx2. Results are held back until the samples they need have arrived,
//! so their order (axles, vehicles, pass) is that of the detector's events.

mod accel;
mod analyzer;
mod stage;

pub use analyzer::{Analyzer, AnalyzerStats};
pub use stage::{AnalyzerStageError, StageOptions, run};
