//! Broker URLs: a site's `uplink.broker`, the CLIs' `--broker`.

/// A broker address: `mqtt://HOST[:PORT]` (default 1883) or
/// `mqtts://HOST[:PORT]` (TLS, default 8883).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BrokerAddress {
    pub host: String,
    pub port: u16,
    pub tls: bool,
}

/// Why a broker URL was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum BrokerUrlError {
    /// The scheme is none of `mqtt://`, `tcp://`, `mqtts://` or `ssl://`.
    #[error("expected mqtt://HOST:PORT or mqtts://HOST:PORT, got {url:?}")]
    Scheme { url: String },
    /// The port is not a number within 0–65535.
    #[error("bad port {port:?} in {url:?}")]
    Port { url: String, port: String },
    #[error("no host in {url:?}")]
    NoHost { url: String },
}

/// Splits `mqtt://host:port` into host and port.
pub fn parse_broker_url(url: &str) -> Result<(String, u16), BrokerUrlError> {
    parse_broker(url).map(|b| (b.host, b.port))
}

/// Parses a broker URL (`mqtt://`, `tcp://`, `mqtts://` or `ssl://`).
pub fn parse_broker(url: &str) -> Result<BrokerAddress, BrokerUrlError> {
    let (rest, tls) = if let Some(r) = url
        .strip_prefix("mqtt://")
        .or_else(|| url.strip_prefix("tcp://"))
    {
        (r, false)
    } else if let Some(r) = url
        .strip_prefix("mqtts://")
        .or_else(|| url.strip_prefix("ssl://"))
    {
        (r, true)
    } else {
        return Err(BrokerUrlError::Scheme { url: url.into() });
    };
    let (host, port) = match rest.rsplit_once(':') {
        Some((h, p)) if !h.ends_with(':') => (
            h,
            p.parse::<u16>().map_err(|_| BrokerUrlError::Port {
                url: url.into(),
                port: p.into(),
            })?,
        ),
        _ => (rest, if tls { 8883 } else { 1883 }),
    };
    if host.is_empty() {
        return Err(BrokerUrlError::NoHost { url: url.into() });
    }
    Ok(BrokerAddress {
        host: host.trim_matches(['[', ']']).to_string(),
        port,
        tls,
    })
}
