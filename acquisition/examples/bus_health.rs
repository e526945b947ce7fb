//! Prints the CAN bus health snapshots acquisition publishes (one JSON
//! object per line), as a monitoring client would read them.
//!
//! ```text
//! bus_health NAMESPACE [SECONDS]
//! ```
//!
//! Subscribes to `wayside/bus-health/v1` in the given iceoryx2 namespace
//! and prints every snapshot until SECONDS have passed (default: until
//! interrupted).

use std::time::{Duration, Instant};

use wayside_types::payload::{BusHealth, bus_faults, bus_state};
use wayside_types::services::{self, BUS_HEALTH};

fn json(h: &BusHealth) -> String {
    let mut buses = Vec::new();
    for i in 0..h.n_buses as usize {
        buses.push(format!(
            concat!(
                "{{\"bus\":{},\"state\":\"{}\",\"faults\":\"{}\",\"frames\":{},\"fd_frames\":{},",
                "\"error_frames\":{},\"bus_off\":{},\"error_passive\":{},\"error_warning\":{},",
                "\"controller_overflows\":{},\"protocol_errors\":{},\"restarts\":{},",
                "\"kernel_drops\":{},\"read_errors\":{},\"reopens\":{},\"silences\":{}}}"
            ),
            i,
            bus_state::name(h.state[i]),
            bus_faults::names(h.faults[i]),
            h.frames[i],
            h.fd_frames[i],
            h.error_frames[i],
            h.bus_off[i],
            h.error_passive[i],
            h.error_warning[i],
            h.controller_overflows[i],
            h.protocol_errors[i],
            h.restarts[i],
            h.kernel_drops[i],
            h.read_errors[i],
            h.reopens[i],
            h.silences[i],
        ));
    }
    format!("{{\"t_ns\":{},\"buses\":[{}]}}", h.t_ns, buses.join(","))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(ns) = args.first() else {
        return Err("usage: bus_health NAMESPACE [SECONDS]".into());
    };
    let until = args
        .get(1)
        .map(|s| s.parse::<f64>())
        .transpose()?
        .map(|s| Instant::now() + Duration::from_secs_f64(s));
    services::quiet_iceoryx_logs();
    let node = services::create_node(ns, "bus-health-monitor")?;
    let service = services::open_edge::<BusHealth>(&node, &BUS_HEALTH)?;
    let sub = services::subscriber(&service, &BUS_HEALTH)?;
    use std::io::Write as _;
    let mut out = std::io::stdout().lock();
    while until.is_none_or(|t| Instant::now() < t) {
        if !services::wait(&node, Duration::from_millis(100)) {
            break;
        }
        while let Some(s) = sub.receive()? {
            writeln!(out, "{}", json(&s))?;
            out.flush()?;
        }
    }
    Ok(())
}
