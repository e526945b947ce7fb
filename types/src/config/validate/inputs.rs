//! `[[bus]]` and `[[iio_device]]`: what the channels are read from.

use std::collections::BTreeMap;

use super::{Problems, valid_identifier};
use crate::config::raw::{RawBus, RawIioDevice};
use crate::config::runtime::{Bus, IioDevice};

/// The validated buses and IIO devices, with their indices by name for the
/// channels that name them.
pub(super) struct Inputs {
    pub(super) buses: Vec<Bus>,
    pub(super) bus_index: BTreeMap<String, usize>,
    pub(super) iio_devices: Vec<IioDevice>,
    pub(super) iio_index: BTreeMap<String, usize>,
}

pub(super) fn validate_inputs(
    buses: &[RawBus],
    iio_devices: &[RawIioDevice],
    p: &mut Problems,
) -> Inputs {
    let (buses_out, bus_index) = validate_buses(buses, p);
    let (iio_out, iio_index) = validate_iio_devices(iio_devices, p);
    if buses.is_empty() && iio_devices.is_empty() {
        p.push(
            "bus",
            "at least one [[bus]] (or [[iio_device]]) is required",
        );
    }
    Inputs {
        buses: buses_out,
        bus_index,
        iio_devices: iio_out,
        iio_index,
    }
}

fn validate_buses(raw: &[RawBus], p: &mut Problems) -> (Vec<Bus>, BTreeMap<String, usize>) {
    let mut index = BTreeMap::new();
    let mut buses = Vec::new();
    for (i, b) in raw.iter().enumerate() {
        let key = |f: &str| format!("bus[{i}].{f}");
        if !valid_identifier(&b.name) {
            p.push(key("name"), format!("invalid bus name {:?}", b.name));
        }
        if index.insert(b.name.clone(), i).is_some() {
            p.push(key("name"), format!("bus {:?} is defined twice", b.name));
        }
        if b.interface.is_empty() || b.interface.len() > 15 {
            p.push(
                key("interface"),
                "must be a network interface name of 1–15 characters",
            );
        }
        if !(10_000..=1_000_000).contains(&b.bitrate_bps) {
            p.push(
                key("bitrate_bps"),
                format!(
                    "classic CAN arbitration rates are 10 kbit/s–1 Mbit/s, got {}",
                    b.bitrate_bps
                ),
            );
        }
        match (b.fd, b.data_bitrate_bps) {
            (true, None) => p.push(key("data_bitrate_bps"), "required when fd = true"),
            (false, Some(_)) => p.push(key("data_bitrate_bps"), "only valid with fd = true"),
            (true, Some(r)) if !(b.bitrate_bps..=8_000_000).contains(&r) => p.push(
                key("data_bitrate_bps"),
                "must be between the arbitration rate and 8 Mbit/s",
            ),
            _ => {}
        }
        if !(b.max_load_fraction > 0.0 && b.max_load_fraction <= 1.0) {
            p.push(key("max_load_fraction"), "must be within (0, 1]");
        }
        buses.push(Bus {
            name: b.name.clone(),
            interface: b.interface.clone(),
            bitrate_bps: b.bitrate_bps,
            fd: b.fd,
            data_bitrate_bps: b.data_bitrate_bps,
            max_load_fraction: b.max_load_fraction,
            silence_fault_ms: b.silence_fault_ms,
        });
    }
    (buses, index)
}

fn validate_iio_devices(
    raw: &[RawIioDevice],
    p: &mut Problems,
) -> (Vec<IioDevice>, BTreeMap<String, usize>) {
    let mut index = BTreeMap::new();
    let mut devices = Vec::new();
    for (i, d) in raw.iter().enumerate() {
        let key = |f: &str| format!("iio_device[{i}].{f}");
        if !valid_identifier(&d.name) {
            p.push(key("name"), format!("invalid device name {:?}", d.name));
        }
        if index.insert(d.name.clone(), i).is_some() {
            p.push(
                key("name"),
                format!("IIO device {:?} is defined twice", d.name),
            );
        }
        if d.device.is_empty() || d.device.contains('/') || d.device.len() > 64 {
            p.push(
                key("device"),
                "must be the device's `name` attribute or its `iio:deviceN` directory",
            );
        }
        if !(d.sample_rate_hz.is_finite() && d.sample_rate_hz > 0.0 && d.sample_rate_hz <= 1e6) {
            p.push(
                key("sample_rate_hz"),
                format!("must be within (0, 1000000], got {}", d.sample_rate_hz),
            );
        }
        let buffer_scans = d
            .buffer_scans
            .unwrap_or_else(|| ((d.sample_rate_hz / 2.0).ceil() as u32).max(64));
        if buffer_scans < 2 {
            p.push(key("buffer_scans"), "must be at least 2");
        }
        devices.push(IioDevice {
            name: d.name.clone(),
            device: d.device.clone(),
            sample_rate_hz: d.sample_rate_hz,
            buffer_scans,
            configure: d.configure,
            silence_fault_ms: d.silence_fault_ms,
        });
    }
    (devices, index)
}
