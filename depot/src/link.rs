//! The consumer's MQTT connection, in either protocol: 3.1.1 (the
//! embedded broker's, and the default) or 5, which the consumers of a
//! network need for shared subscriptions with sessions that outlive a
//! restart (a 3.1.1 persistent session has no expiry to set).

use std::borrow::Cow;
use std::time::Duration;

use rumqttc::v5::mqttbytes::v5::Packet as Packet5;
use rumqttc::{Event, Packet, QoS, SubscribeReasonCode, TlsConfiguration, Transport};
use wayside_messages::tls_client_config;

use crate::{DepotError, DepotOptions};

/// How long the broker keeps a version 5 consumer's session (and queues
/// its share of the messages) after it goes: a week, so that a member
/// that crashed and is restarted under its client ID, however late,
/// finds everything that was meant for it.
pub const SESSION_EXPIRY: Duration = Duration::from_secs(7 * 86_400);

/// The MQTT protocol of the consumer's connection.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MqttVersion {
    #[default]
    V311,
    V5,
}

/// Connection settings, made once and used for every connection. (One
/// per consumer: the variants' sizes do not matter.)
#[derive(Clone)]
#[allow(clippy::large_enum_variant)]
pub(crate) enum Options {
    V4(rumqttc::MqttOptions),
    V5(rumqttc::v5::MqttOptions),
}

/// One connection: its client and event loop.
#[allow(clippy::large_enum_variant)]
pub(crate) enum Link {
    V4(rumqttc::AsyncClient, rumqttc::EventLoop),
    V5(rumqttc::v5::AsyncClient, rumqttc::v5::EventLoop),
}

/// A message received, kept to be acknowledged.
pub(crate) enum Message {
    V4(rumqttc::Publish),
    V5(rumqttc::v5::mqttbytes::v5::Publish),
}

impl Message {
    pub(crate) fn topic(&self) -> Cow<'_, str> {
        match self {
            Message::V4(p) => Cow::Borrowed(p.topic.as_str()),
            Message::V5(p) => String::from_utf8_lossy(&p.topic),
        }
    }

    pub(crate) fn payload(&self) -> &[u8] {
        match self {
            Message::V4(p) => &p.payload,
            Message::V5(p) => &p.payload,
        }
    }
}

/// What the broker sent that the consumer acts on (one at a time).
#[allow(clippy::large_enum_variant)]
pub(crate) enum Incoming {
    Connected { session_present: bool },
    Subscribed { granted: bool },
    Message(Message),
    Other,
}

/// The connection failed; the consumer connects again.
#[derive(Debug, thiserror::Error)]
pub(crate) enum LinkError {
    #[error(transparent)]
    V4(#[from] rumqttc::ConnectionError),
    #[error(transparent)]
    V5(#[from] rumqttc::v5::ConnectionError),
}

/// A request the client could not queue (logged; the broker delivers
/// an unacknowledged message again).
#[derive(Debug, thiserror::Error)]
pub(crate) enum ClientError {
    #[error(transparent)]
    V4(Box<rumqttc::ClientError>),
    #[error(transparent)]
    V5(Box<rumqttc::v5::ClientError>),
}

impl From<rumqttc::ClientError> for ClientError {
    fn from(e: rumqttc::ClientError) -> ClientError {
        ClientError::V4(Box::new(e))
    }
}

impl From<rumqttc::v5::ClientError> for ClientError {
    fn from(e: rumqttc::v5::ClientError) -> ClientError {
        ClientError::V5(Box::new(e))
    }
}

impl Options {
    pub(crate) fn new(o: &DepotOptions) -> Result<Options, DepotError> {
        // Big enough to read (and reject) oversized messages rather than
        // drop the connection on them, which would make the broker
        // deliver them again and again.
        let limit = (o.max_message_bytes * 16).max(64 << 20);
        let transport = if o.broker.tls {
            let files = o.tls.as_ref().ok_or(DepotError::NoCa)?;
            Some(Transport::tls_with_config(TlsConfiguration::Rustls(
                tls_client_config(files)?,
            )))
        } else {
            None
        };
        let (host, port) = (o.broker.host.clone(), o.broker.port);
        Ok(match o.mqtt_version {
            MqttVersion::V311 => {
                let mut m = rumqttc::MqttOptions::new(o.client_id.clone(), host, port);
                m.set_keep_alive(Duration::from_secs(15))
                    .set_clean_session(false)
                    .set_manual_acks(true)
                    .set_max_packet_size(limit, limit);
                if let Some(c) = &o.credentials {
                    m.set_credentials(c.username.clone(), c.password.clone());
                }
                if let Some(t) = transport {
                    m.set_transport(t);
                }
                Options::V4(m)
            }
            MqttVersion::V5 => {
                let mut m = rumqttc::v5::MqttOptions::new(o.client_id.clone(), host, port);
                m.set_keep_alive(Duration::from_secs(15))
                    .set_clean_start(false)
                    .set_session_expiry_interval(Some(SESSION_EXPIRY.as_secs() as u32))
                    .set_manual_acks(true)
                    .set_max_packet_size(Some(u32::try_from(limit).unwrap_or(u32::MAX)));
                if let Some(c) = &o.credentials {
                    m.set_credentials(c.username.clone(), c.password.clone());
                }
                if let Some(t) = transport {
                    m.set_transport(t);
                }
                Options::V5(m)
            }
        })
    }
}

impl Link {
    /// A fresh event loop per connection: acknowledgements of a dropped
    /// connection must not go out on the next one.
    pub(crate) fn new(o: &Options) -> Link {
        match o {
            Options::V4(m) => {
                let (c, e) = rumqttc::AsyncClient::new(m.clone(), 4096);
                Link::V4(c, e)
            }
            Options::V5(m) => {
                let (c, e) = rumqttc::v5::AsyncClient::new(m.clone(), 4096);
                Link::V5(c, e)
            }
        }
    }

    pub(crate) async fn poll(&mut self) -> Result<Incoming, LinkError> {
        Ok(match self {
            Link::V4(_, e) => match e.poll().await? {
                Event::Incoming(Packet::ConnAck(a)) => Incoming::Connected {
                    session_present: a.session_present,
                },
                Event::Incoming(Packet::SubAck(a)) => Incoming::Subscribed {
                    // QoS 0 would be no redelivery of what a dying
                    // consumer had taken: not what was asked for.
                    granted: a
                        .return_codes
                        .iter()
                        .all(|c| matches!(c, SubscribeReasonCode::Success(QoS::AtLeastOnce))),
                },
                Event::Incoming(Packet::Publish(p)) => Incoming::Message(Message::V4(p)),
                _ => Incoming::Other,
            },
            Link::V5(_, e) => match e.poll().await? {
                rumqttc::v5::Event::Incoming(Packet5::ConnAck(a)) => Incoming::Connected {
                    session_present: a.session_present,
                },
                rumqttc::v5::Event::Incoming(Packet5::SubAck(a)) => Incoming::Subscribed {
                    granted: a.return_codes.iter().all(|c| {
                        matches!(
                            c,
                            rumqttc::v5::mqttbytes::v5::SubscribeReasonCode::Success(
                                rumqttc::v5::mqttbytes::QoS::AtLeastOnce
                            )
                        )
                    }),
                },
                rumqttc::v5::Event::Incoming(Packet5::Publish(p)) => {
                    Incoming::Message(Message::V5(p))
                }
                _ => Incoming::Other,
            },
        })
    }

    pub(crate) fn subscribe(&self, filter: &str) -> Result<(), ClientError> {
        match self {
            Link::V4(c, _) => c.try_subscribe(filter, QoS::AtLeastOnce)?,
            Link::V5(c, _) => {
                c.try_subscribe(filter, rumqttc::v5::mqttbytes::QoS::AtLeastOnce)?;
            }
        }
        Ok(())
    }

    pub(crate) fn ack(&self, m: &Message) -> Result<(), ClientError> {
        match (self, m) {
            (Link::V4(c, _), Message::V4(p)) => c.try_ack(p)?,
            (Link::V5(c, _), Message::V5(p)) => c.try_ack(p)?,
            // A message is acknowledged on the link it came from.
            _ => {}
        }
        Ok(())
    }
}
