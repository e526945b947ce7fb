//! Broker URLs: `uplink.broker` and the CLI's `--broker` (the address
//! itself is `wayside-messages`', shared with the depot).

pub use wayside_messages::{BrokerAddress, BrokerUrlError, parse_broker, parse_broker_url};

/// Why [`SiteConfig::override_broker`](super::SiteConfig::override_broker)
/// refused a broker.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum BrokerOverrideError {
    #[error(transparent)]
    Url(#[from] BrokerUrlError),
    /// A TLS broker without the certificate authorities to check it by.
    #[error("{url}: an mqtts:// broker needs uplink.ca_file in the site configuration")]
    NeedsCaFile { url: String },
}
