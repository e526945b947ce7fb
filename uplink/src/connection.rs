//! The MQTT connection: rumqttc's options for the site, and the task that
//! owns each connection's event loop and reports what happens on it to the
//! stage as [`Link`]s. Reconnects back off exponentially with jitter.

use std::time::Duration;

use rumqttc::{
    AsyncClient, Event, LastWill, MqttOptions, Packet, QoS, TlsConfiguration, Transport,
};
use tokio::sync::{mpsc, watch};
use wayside_messages::StatusReason;
use wayside_types::config::SiteConfig;

use crate::error::UplinkError;
use crate::health::status_message;
use crate::options::MAX_MESSAGE_BYTES;
use crate::state::Client;
use wayside_messages::{Credentials, TlsFiles, tls_client_config};

/// What the connection task reports (`C`: the connection's client;
/// rumqttc's in the stage).
pub(crate) enum Link<C = AsyncClient> {
    /// A new connection attempt with its client.
    Up {
        epoch: u64,
        client: C,
        /// When the attempt began (wall clock): the connection's
        /// `connection_opened`, in its will and in all sent on it.
        opened_ns: i64,
    },
    Event {
        epoch: u64,
        event: Event,
    },
    /// The attempt or connection ended.
    Down {
        epoch: u64,
        error: String,
        was_connected: bool,
    },
}

/// Everything the connection task needs to make connections.
pub(crate) struct Connector {
    pub(crate) base: MqttOptions,
    pub(crate) site: SiteConfig,
    pub(crate) health_topic: String,
    pub(crate) request_capacity: usize,
    pub(crate) min_backoff: Duration,
    pub(crate) max_backoff: Duration,
}

impl Connector {
    fn options(&self, opened_ns: i64) -> MqttOptions {
        let mut opts = self.base.clone();
        // A fresh will (and so a fresh message ID) for every connection.
        let will = status_message(&self.site, false, StatusReason::ConnectionLost, opened_ns);
        let payload = serde_json::to_vec(&will).unwrap_or_default();
        opts.set_last_will(LastWill::new(
            self.health_topic.clone(),
            payload,
            QoS::AtLeastOnce,
            true,
        ));
        opts
    }
}

/// Owns the rumqttc event loop of each connection; polls it without ever
/// being cancelled mid-packet by the stage's other work.
pub(crate) async fn drive(
    conn: Connector,
    tx: mpsc::UnboundedSender<Link>,
    mut shutdown: watch::Receiver<bool>,
    mut reconnect: watch::Receiver<u64>,
) {
    let mut backoff = conn.min_backoff;
    let mut epoch = 0u64;
    while !*shutdown.borrow() {
        epoch += 1;
        let opened_ns = wayside_types::units::now_ns();
        let (client, mut eventloop) =
            AsyncClient::new(conn.options(opened_ns), conn.request_capacity);
        if tx
            .send(Link::Up {
                epoch,
                client,
                opened_ns,
            })
            .is_err()
        {
            return;
        }
        let mut was_connected = false;
        let error = loop {
            tokio::select! {
                ev = eventloop.poll() => match ev {
                    Ok(event) => {
                        if matches!(event, Event::Incoming(Packet::ConnAck(_))) {
                            was_connected = true;
                            backoff = conn.min_backoff;
                        }
                        if tx.send(Link::Event { epoch, event }).is_err() {
                            return;
                        }
                    }
                    Err(e) => break e.to_string(),
                },
                r = reconnect.changed() => {
                    if r.is_err() {
                        break "stopping".to_string();
                    }
                    if *reconnect.borrow_and_update() == epoch {
                        break "no acknowledgement in time".to_string();
                    }
                }
                _ = shutdown.changed() => break "stopping".to_string(),
            }
        };
        drop(eventloop);
        if tx
            .send(Link::Down {
                epoch,
                error,
                was_connected,
            })
            .is_err()
        {
            return;
        }
        // Stopping: the change that ended the connection has been seen, so
        // `changed()` below would not fire again and the back-off would be
        // slept out.
        if *shutdown.borrow() {
            return;
        }
        let wait = jittered(backoff);
        backoff = (backoff * 2).min(conn.max_backoff);
        tokio::select! {
            _ = tokio::time::sleep(wait) => {}
            _ = shutdown.changed() => return,
        }
    }
}

/// `base` ± 25 %.
fn jittered(base: Duration) -> Duration {
    base.mul_f64(0.75 + 0.5 * rand::random::<f64>())
}

/// The client's options for the site's broker: persistent session, the
/// in-flight window, TLS and credentials as configured.
pub(crate) fn mqtt_options(site: &SiteConfig) -> Result<MqttOptions, UplinkError> {
    let u = &site.uplink;
    let client_id = u
        .client_id
        .clone()
        .unwrap_or_else(|| format!("wayside-{}", site.site.id));
    let mut mqtt = MqttOptions::new(client_id, u.host.clone(), u.port);
    mqtt.set_keep_alive(Duration::from_secs(u.keep_alive_s))
        .set_clean_session(false)
        .set_inflight(u.max_inflight)
        .set_max_packet_size(MAX_MESSAGE_BYTES + 4096, MAX_MESSAGE_BYTES + 4096);
    if let Some(path) = &u.credentials_file {
        let c = Credentials::from_file(path)?;
        mqtt.set_credentials(c.username, c.password);
    }
    if u.tls {
        let files = TlsFiles {
            ca_file: u.ca_file.clone().unwrap_or_default(),
            client: u.client_cert_file.clone().zip(u.client_key_file.clone()),
        };
        let config = tls_client_config(&files)?;
        mqtt.set_transport(Transport::tls_with_config(TlsConfiguration::Rustls(config)));
    }
    Ok(mqtt)
}

impl Client for AsyncClient {
    fn try_publish(&self, topic: &str, retain: bool, payload: Vec<u8>) -> bool {
        match AsyncClient::try_publish(self, topic, QoS::AtLeastOnce, retain, payload) {
            Ok(()) => true,
            Err(e) => {
                tracing::debug!(error = %e, "the MQTT client's request queue is full");
                false
            }
        }
    }
}
