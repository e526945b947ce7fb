//! The lab: tools that run the trackside daemon against the simulator, for
//! development, demonstrations and the tests — never on a trackside PC.
//!
//! - [`accuracy`]: the scenario library through the stage cores, every
//!   result scored against the simulator's ground truth;
//! - [`broker`]: an embedded MQTT broker (rumqttd), so that a fresh machine
//!   runs the whole chain with nothing installed.
//!
//! The `wayside-lab` binary adds `demo` (simulated trains through the whole
//! pipeline into SQLite and the broker, with a summary). The lab stands on
//! the daemon's library and the simulator; neither of them depends on it.

pub mod accuracy;
pub mod broker;
#[doc(hidden)]
pub mod testing;

pub use broker::{BrokerError, EmbeddedBroker};
