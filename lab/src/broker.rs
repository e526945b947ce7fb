//! An embedded MQTT broker (rumqttd) on loopback, for `wayside-lab demo` and the
//! tests: a real broker speaking real MQTT, in-process, so that a fresh
//! machine needs nothing installed.

use std::collections::HashMap;
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::time::{Duration, Instant};

use rumqttd::{Broker, Config, ConnectionSettings, RouterConfig, ServerSettings};

/// A running embedded broker. rumqttd has no shutdown call; the broker lives
/// until the process ends.
#[derive(Debug, Clone, Copy)]
pub struct EmbeddedBroker {
    pub port: u16,
}

/// Why the broker could not start.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BrokerError {
    #[error("cannot find a free loopback port")]
    Port(#[source] std::io::Error),
    #[error("the embedded broker did not start listening on 127.0.0.1:{0}")]
    NotListening(u16),
    #[error("cannot start the broker thread")]
    Thread(#[source] std::io::Error),
}

impl EmbeddedBroker {
    /// Starts a broker on a free loopback port and waits until it listens.
    pub fn start() -> Result<EmbeddedBroker, BrokerError> {
        let port = TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .map_err(BrokerError::Port)?
            .port();
        EmbeddedBroker::start_on(port)
    }

    /// Starts a broker on a given loopback port.
    pub fn start_on(port: u16) -> Result<EmbeddedBroker, BrokerError> {
        EmbeddedBroker::start_with(port, None)
    }

    /// Starts a broker on a free loopback port that admits only these
    /// (username, password) logins.
    pub fn start_with_logins(logins: &[(&str, &str)]) -> Result<EmbeddedBroker, BrokerError> {
        let port = TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .map_err(BrokerError::Port)?
            .port();
        let auth = logins
            .iter()
            .map(|(u, p)| (u.to_string(), p.to_string()))
            .collect();
        EmbeddedBroker::start_with(port, Some(auth))
    }

    fn start_with(
        port: u16,
        auth: Option<HashMap<String, String>>,
    ) -> Result<EmbeddedBroker, BrokerError> {
        let listen = SocketAddr::from(([127, 0, 0, 1], port));
        let server = ServerSettings {
            name: "v4".into(),
            listen,
            tls: None,
            next_connection_delay_ms: 1,
            connections: ConnectionSettings {
                connection_timeout_ms: 60_000,
                max_payload_size: 4 << 20,
                max_inflight_count: 256,
                auth,
                external_auth: None,
                dynamic_filters: true,
            },
        };
        let mut v4 = HashMap::new();
        v4.insert("v4".to_string(), server);
        let config = Config {
            id: 0,
            router: RouterConfig {
                max_connections: 256,
                max_outgoing_packet_count: 512,
                max_segment_size: 64 << 20,
                max_segment_count: 16,
                custom_segment: None,
                initialized_filters: None,
                shared_subscriptions_strategy: Default::default(),
            },
            v4: Some(v4),
            ..Default::default()
        };
        std::thread::Builder::new()
            .name("mqtt-broker".into())
            .spawn(move || {
                let mut broker = Broker::new(config);
                if let Err(e) = broker.start() {
                    tracing::error!(error = %e, "embedded broker stopped");
                }
            })
            .map_err(BrokerError::Thread)?;
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            if TcpStream::connect_timeout(&listen, Duration::from_millis(200)).is_ok() {
                return Ok(EmbeddedBroker { port });
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        Err(BrokerError::NotListening(port))
    }

    pub fn url(&self) -> String {
        format!("mqtt://127.0.0.1:{}", self.port)
    }
}
