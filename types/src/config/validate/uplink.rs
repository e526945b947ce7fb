//! `[uplink]`: the MQTT broker, its TLS files and the connection's timing.

use std::path::Path;

use super::{Problems, resolve};
use crate::config::broker::{BrokerAddress, parse_broker};
use crate::config::raw::RawUplink;
use crate::config::runtime::Uplink;

pub(super) fn validate_uplink(u: &RawUplink, base_dir: &Path, p: &mut Problems) -> Uplink {
    let broker = parse_broker(&u.broker).unwrap_or_else(|e| {
        p.push("uplink.broker", e.to_string());
        BrokerAddress {
            host: String::new(),
            port: 0,
            tls: false,
        }
    });
    if broker.tls && u.ca_file.is_none() {
        p.push("uplink.ca_file", "required for an mqtts:// broker");
    }
    if u.client_cert_file.is_some() != u.client_key_file.is_some() {
        p.push(
            "uplink.client_cert_file",
            "client_cert_file and client_key_file go together",
        );
    }
    if u.reconnect_min_ms < 10 {
        p.push("uplink.reconnect_min_ms", "must be at least 10 ms");
    }
    if u.reconnect_max_ms < u.reconnect_min_ms {
        p.push(
            "uplink.reconnect_max_ms",
            "must not be less than reconnect_min_ms",
        );
    }
    if u.ack_timeout_s == 0 {
        p.push("uplink.ack_timeout_s", "must be at least 1 s");
    }
    if u.topic_prefix.is_empty() || u.topic_prefix.contains(['+', '#']) {
        p.push(
            "uplink.topic_prefix",
            "must be non-empty and contain no MQTT wildcards",
        );
    }
    if u.max_inflight == 0 {
        p.push("uplink.max_inflight", "must be at least 1");
    }
    if u.keep_alive_s < 5 {
        p.push("uplink.keep_alive_s", "must be at least 5 s");
    }
    let path = |f: &Option<String>| f.as_deref().map(|s| resolve(base_dir, s));
    Uplink {
        host: broker.host,
        port: broker.port,
        tls: broker.tls,
        topic_prefix: u.topic_prefix.clone(),
        client_id: u.client_id.clone(),
        keep_alive_s: u.keep_alive_s,
        max_inflight: u.max_inflight,
        credentials_file: path(&u.credentials_file),
        ca_file: path(&u.ca_file),
        client_cert_file: path(&u.client_cert_file),
        client_key_file: path(&u.client_key_file),
        reconnect_min_ms: u.reconnect_min_ms,
        reconnect_max_ms: u.reconnect_max_ms,
        ack_timeout_s: u.ack_timeout_s,
    }
}
