//! Why the uplink stage stopped.

use wayside_types::services::PortError;

use wayside_messages::SecurityError;

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum UplinkError {
    #[error(transparent)]
    Port(#[from] PortError),
    #[error("cannot start the uplink runtime")]
    Runtime(#[source] std::io::Error),
    #[error("cannot start the uplink's outbox-bell thread")]
    Thread(#[source] std::io::Error),
    #[error(transparent)]
    Security(#[from] SecurityError),
}
