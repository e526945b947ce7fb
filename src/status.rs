//! `wayside status`: the appliance's health, live from the stages' iceoryx2
//! health services (falling back on the database when the stages are not
//! running), printed as a table or served as Prometheus text.

use std::fmt::Write as _;
use std::time::{Duration, Instant};

use iceoryx2::node::NodeView as _;
use iceoryx2::prelude::*;
use rusqlite::{Connection, OpenFlags, OptionalExtension as _};
use wayside_acquisition::LoadedSite;
use wayside_types::ChannelKind;
use wayside_types::payload::{
    BusHealth, ChannelHealth, StageHealth, StorageHealth, bus_faults, bus_state, counter_trust,
    storage_state,
};
use wayside_types::services::{self, BUS_HEALTH, HEALTH, STAGE_HEALTH, STORAGE_HEALTH, Svc};

/// A bridge whose noise is below this is not measuring (kN).
const FLAT_NOISE_KN: f64 = 1e-3;

/// What one channel is doing (stuck and dead are told for the vertical
/// bridges, whose noise the detector tracks).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChannelState {
    Ok,
    /// No sample for longer than its bus's silence limit (or never).
    Silent,
    /// Reads a constant value at the end of the converter's range
    /// (an open bridge, a broken cable): saturated.
    Dead,
    /// Reads a constant value inside its range.
    Stuck,
}

impl ChannelState {
    pub fn as_str(self) -> &'static str {
        match self {
            ChannelState::Ok => "ok",
            ChannelState::Silent => "SILENT",
            ChannelState::Dead => "DEAD (saturated)",
            ChannelState::Stuck => "STUCK",
        }
    }
}

#[derive(Debug, Clone)]
pub struct ChannelStatus {
    pub id: String,
    pub bus: String,
    pub state: ChannelState,
    pub zero_kn: Option<f64>,
    pub drift_kn: Option<f64>,
    pub noise_kn: Option<f64>,
    /// Seconds since the channel's newest sample, at the snapshot's time.
    pub silent_s: Option<f64>,
    /// An approach axle counter: how far its count is trusted
    /// ([`counter_trust`]) and the axles in its section.
    pub counter: Option<(u8, i32)>,
}

#[derive(Debug, Clone)]
pub struct BusStatus {
    pub name: String,
    pub interface: String,
    pub channels: usize,
    pub talking: usize,
}

impl BusStatus {
    pub fn silent(&self) -> bool {
        self.channels > 0 && self.talking == 0
    }
}

/// Everything `wayside status` shows.
#[derive(Debug, Clone, Default)]
pub struct Status {
    /// "live" (iceoryx2) or "database".
    pub source: &'static str,
    pub stages: Vec<(String, bool)>,
    pub channels: Vec<ChannelStatus>,
    pub buses: Vec<BusStatus>,
    pub storage: Option<StorageHealth>,
    /// Each running stage's own report (the newest per stage and process).
    pub stage_health: Vec<StageHealth>,
    /// The CAN buses' state and counters (SocketCAN sources only).
    pub bus_health: Option<BusHealth>,
    pub outbox_len: Option<i64>,
    pub oldest_pending_s: Option<f64>,
    pub passes: Option<i64>,
}

impl Status {
    /// The approach axle counters, with their trust and section axles.
    pub fn counters(&self) -> impl Iterator<Item = (&ChannelStatus, (u8, i32))> {
        self.channels
            .iter()
            .filter_map(|c| c.counter.map(|k| (c, k)))
    }
}

fn full_scale(site: &LoadedSite, channel: usize) -> Option<(f64, f64)> {
    let ch = site.site.channels.get(channel)?;
    let (group, col) = site.wire.column_of(ch.index)?;
    let sig = &group.columns.get(col)?.signal;
    let bits = sig.size.min(63);
    let (lo, hi) = if sig.signed {
        (
            -(1i64 << (bits - 1)) as f64,
            ((1i64 << (bits - 1)) - 1) as f64,
        )
    } else {
        (0.0, ((1i64 << bits) - 1) as f64)
    };
    let a = ch.calibration.apply(lo * sig.factor + sig.offset);
    let b = ch.calibration.apply(hi * sig.factor + sig.offset);
    Some((a.min(b), a.max(b)))
}

fn classify(site: &LoadedSite, h: &ChannelHealth) -> Vec<ChannelStatus> {
    let mut out = Vec::new();
    for i in 0..(h.n_channels as usize).min(h.channel.len()) {
        let idx = h.channel[i] as usize;
        let Some(ch) = site.site.channels.get(idx) else {
            continue;
        };
        let bus = site.site.buses.get(ch.bus);
        // A slow channel's samples come in blocks of up to a quarter of a
        // second (and four periods): it is not silent sooner than that.
        let bus_s = bus.map_or(1.0, |b| b.silence_fault_ms as f64 / 1e3);
        let limit_s = if ch.kind == ChannelKind::VerticalBridge {
            bus_s
        } else {
            bus_s.max(
                4.0 / ch.sample_rate_hz.max(1e-3)
                    + wayside_acquisition::MAX_BLOCK_SPAN_NS as f64 * 1e-9,
            )
        };
        let f = |x: f32| x.is_finite().then_some(x as f64);
        let (zero, drift, noise) = (f(h.zero_kn[i]), f(h.drift_kn[i]), f(h.noise_kn[i]));
        let silent_s =
            (h.latest_t_ns[i] != i64::MIN).then(|| (h.t_ns - h.latest_t_ns[i]).max(0) as f64 / 1e9);
        let state = if silent_s.is_none_or(|s| s > limit_s) {
            ChannelState::Silent
        } else if noise.is_some_and(|n| n < FLAT_NOISE_KN) {
            let railed = match (zero, full_scale(site, idx)) {
                (Some(z), Some((lo, hi))) => {
                    let margin = (hi - lo) * 0.01;
                    z <= lo + margin || z >= hi - margin
                }
                _ => false,
            };
            if railed {
                ChannelState::Dead
            } else {
                ChannelState::Stuck
            }
        } else {
            ChannelState::Ok
        };
        out.push(ChannelStatus {
            id: ch.id.clone(),
            bus: bus.map_or_else(|| "?".into(), |b| b.name.clone()),
            state,
            zero_kn: zero,
            drift_kn: drift,
            noise_kn: noise,
            silent_s,
            counter: (h.counter_trust[i] != counter_trust::NONE)
                .then(|| (h.counter_trust[i], h.section_axles[i])),
        });
    }
    out
}

fn buses(site: &LoadedSite, channels: &[ChannelStatus]) -> Vec<BusStatus> {
    site.site
        .buses
        .iter()
        .map(|b| {
            let on: Vec<_> = channels.iter().filter(|c| c.bus == b.name).collect();
            BusStatus {
                name: b.name.clone(),
                interface: b.interface.clone(),
                channels: on.len(),
                talking: on
                    .iter()
                    .filter(|c| c.state != ChannelState::Silent)
                    .count(),
            }
        })
        .collect()
}

/// The newest bridge-health snapshot stored in the database.
fn health_from_db(conn: &Connection, site: &LoadedSite) -> rusqlite::Result<Option<ChannelHealth>> {
    let t: Option<i64> = conn
        .query_row("SELECT MAX(t_ns) FROM channel_health", [], |r| r.get(0))
        .optional()?
        .flatten();
    let Some(t) = t else { return Ok(None) };
    let mut st = conn.prepare(
        "SELECT channel_id, zero_kn, drift_kn, noise_kn, latest_sample_ns, counter_trust, section_axles
         FROM channel_health WHERE t_ns = ?1",
    )?;
    let mut h = ChannelHealth::empty();
    h.t_ns = t;
    let rows = st.query_map([t], |r| {
        Ok((
            r.get::<_, String>(0)?,
            r.get::<_, Option<f64>>(1)?,
            r.get::<_, Option<f64>>(2)?,
            r.get::<_, Option<f64>>(3)?,
            r.get::<_, Option<i64>>(4)?,
            r.get::<_, Option<String>>(5)?,
            r.get::<_, Option<i32>>(6)?,
        ))
    })?;
    let mut n = 0;
    for row in rows {
        let (id, zero, drift, noise, latest, trust, section) = row?;
        let Some(idx) = site.site.channels.iter().position(|c| c.id == id) else {
            continue;
        };
        if n >= h.channel.len() {
            break;
        }
        h.channel[n] = idx as u16;
        h.zero_kn[n] = zero.map_or(f32::NAN, |x| x as f32);
        h.drift_kn[n] = drift.map_or(f32::NAN, |x| x as f32);
        h.noise_kn[n] = noise.map_or(f32::NAN, |x| x as f32);
        h.latest_t_ns[n] = latest.unwrap_or(i64::MIN);
        if let Some(trust) = trust {
            h.counter_trust[n] = counter_trust::from_name(&trust);
            h.section_axles[n] = section.unwrap_or(0);
        }
        n += 1;
    }
    // Bridges the detector tracks but never heard from are not in the
    // table's rows with a sample time; list them as silent.
    for (idx, c) in site.site.channels.iter().enumerate() {
        if c.kind == ChannelKind::VerticalBridge
            && !h.channel[..n].contains(&(idx as u16))
            && n < h.channel.len()
        {
            h.channel[n] = idx as u16;
            n += 1;
        }
    }
    h.n_channels = n as u32;
    Ok(Some(h))
}

/// Reads the latest sample of a history-1 service, waiting up to `wait`.
fn latest<T: std::fmt::Debug + Copy + ZeroCopySend + 'static>(
    node: &Node<Svc>,
    edge: &services::Edge,
    wait: Duration,
) -> Option<T> {
    let svc = services::open_edge::<T>(node, edge).ok()?;
    let sub = services::subscriber(&svc, edge).ok()?;
    use iceoryx2::port::update_connections::UpdateConnections as _;
    let deadline = Instant::now() + wait;
    let mut last = None;
    loop {
        let _ = sub.update_connections();
        while let Ok(Some(s)) = sub.receive() {
            last = Some(*s.payload());
        }
        if last.is_some() || Instant::now() >= deadline {
            return last;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Every publisher's last report on `edge`: each keeps its own history.
fn all_latest<T: std::fmt::Debug + Copy + ZeroCopySend + 'static>(
    node: &Node<Svc>,
    edge: &services::Edge,
    wait: Duration,
    publishers: usize,
) -> Vec<T> {
    let Ok(svc) = services::open_edge::<T>(node, edge) else {
        return Vec::new();
    };
    let Ok(sub) = services::subscriber(&svc, edge) else {
        return Vec::new();
    };
    use iceoryx2::port::update_connections::UpdateConnections as _;
    let deadline = Instant::now() + wait;
    let mut got = Vec::new();
    loop {
        let _ = sub.update_connections();
        while let Ok(Some(s)) = sub.receive() {
            got.push(*s.payload());
        }
        if got.len() >= publishers || Instant::now() >= deadline {
            return got;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Collects the status of the appliance of `namespace`.
pub fn collect(site: &LoadedSite, namespace: &str, wait: Duration) -> Status {
    let mut st = Status {
        source: "database",
        ..Status::default()
    };
    // Stages: the live nodes of the namespace.
    let mut alive = Vec::new();
    if let Ok(cfg) = services::iceoryx_config(namespace) {
        let _ = Node::<Svc>::list(&cfg, |state| {
            if let NodeState::Alive(view) = state
                && let Some(d) = view.details()
            {
                alive.push(d.name().to_string());
            }
            CallbackProgression::Continue
        });
    }
    st.stages = crate::pipeline::Stage::START_ORDER
        .iter()
        .map(|s| (s.to_string(), alive.iter().any(|a| a == s.name())))
        .collect();

    let mut health = None;
    if st.stages.iter().any(|(_, a)| *a)
        && let Ok(node) =
            services::create_node(namespace, &format!("status-{}", std::process::id()))
    {
        health = latest::<ChannelHealth>(&node, &HEALTH, wait);
        st.storage = latest::<StorageHealth>(&node, &STORAGE_HEALTH, wait);
        let running = st.stages.iter().filter(|(_, a)| *a).count();
        let mut stages = all_latest::<StageHealth>(&node, &STAGE_HEALTH, wait, running);
        // The newest report of each stage process.
        stages.sort_by_key(|h| (h.stage, h.pid, std::cmp::Reverse(h.t_ns)));
        stages.dedup_by_key(|h| (h.stage, h.pid));
        st.stage_health = stages;
        st.bus_health = latest::<BusHealth>(&node, &BUS_HEALTH, Duration::ZERO);
        if health.is_some() {
            st.source = "live";
        }
    }
    let db = site.site.storage.database_path();
    if let Ok(conn) = Connection::open_with_flags(&db, OpenFlags::SQLITE_OPEN_READ_ONLY) {
        let _ = conn.busy_timeout(Duration::from_secs(2));
        if health.is_none() {
            health = health_from_db(&conn, site).ok().flatten();
        }
        st.outbox_len = conn
            .query_row("SELECT COUNT(*) FROM outbox", [], |r| r.get(0))
            .ok();
        let oldest: Option<i64> = conn
            .query_row("SELECT MIN(created_ns) FROM outbox", [], |r| r.get(0))
            .ok()
            .flatten();
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as i64);
        st.oldest_pending_s = oldest.map(|t| (now - t).max(0) as f64 / 1e9);
        st.passes = conn
            .query_row("SELECT COUNT(*) FROM passes", [], |r| r.get(0))
            .ok();
    }
    if let Some(h) = &health {
        st.channels = classify(site, h);
    }
    st.buses = buses(site, &st.channels);
    st
}

fn unix_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64)
}

fn opt(x: Option<f64>, prec: usize) -> String {
    x.map_or_else(|| "-".into(), |v| format!("{v:.prec$}"))
}

/// The table `wayside status` prints.
pub fn render(st: &Status) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "health source: {}", st.source);
    let _ = writeln!(
        s,
        "stages: {}",
        st.stages
            .iter()
            .map(|(n, a)| format!("{n} {}", if *a { "up" } else { "DOWN" }))
            .collect::<Vec<_>>()
            .join(", ")
    );
    if !st.stage_health.is_empty() {
        let _ = writeln!(
            s,
            "stage figures:\n  {:<14} {:>7} {:>12} {:>12} {:>8} {:>8}  uplink",
            "stage", "pid", "in", "out", "dropped", "backlog"
        );
        let now = unix_ns();
        for h in &st.stage_health {
            let uplink = if h.stage == wayside_types::liveness::Stage::Uplink as u8 {
                format!(
                    "{}, last ack {}",
                    if h.connected != 0 {
                        "connected"
                    } else {
                        "NOT CONNECTED"
                    },
                    if h.last_ack_ns == 0 {
                        "never".to_string()
                    } else {
                        format!("{:.1} s ago", (now - h.last_ack_ns).max(0) as f64 / 1e9)
                    }
                )
            } else {
                String::new()
            };
            let _ = writeln!(
                s,
                "  {:<14} {:>7} {:>12} {:>12} {:>8} {:>8}  {uplink}",
                wayside_types::liveness::Stage::name_of(h.stage),
                h.pid,
                h.received,
                h.sent,
                h.dropped,
                h.backlog
            );
        }
    }
    let _ = writeln!(s, "buses:");
    for b in &st.buses {
        let _ = writeln!(
            s,
            "  {:<6} {:<6} {:<8} {} of {} channels reporting",
            b.name,
            b.interface,
            if b.silent() { "SILENT" } else { "talking" },
            b.talking,
            b.channels
        );
    }
    if let Some(h) = &st.bus_health {
        for i in 0..(h.n_buses as usize).min(h.frames.len()) {
            let _ = writeln!(
                s,
                "  bus {i}: {}, faults [{}], {} frames, {} error frames, {} kernel drops, {} reopens",
                bus_state::name(h.state[i]),
                bus_faults::names(h.faults[i]),
                h.frames[i],
                h.error_frames[i],
                h.kernel_drops[i],
                h.reopens[i]
            );
        }
    }
    let _ = writeln!(
        s,
        "channels:\n  {:<8} {:<5} {:<17} {:>8} {:>8} {:>8} {:>9}",
        "id", "bus", "state", "zero kN", "drift kN", "noise kN", "silent s"
    );
    for c in &st.channels {
        let _ = writeln!(
            s,
            "  {:<8} {:<5} {:<17} {:>8} {:>8} {:>8} {:>9}",
            c.id,
            c.bus,
            c.state.as_str(),
            opt(c.zero_kn, 2),
            opt(c.drift_kn, 2),
            opt(c.noise_kn, 3),
            opt(c.silent_s, 1)
        );
    }
    let counters: Vec<_> = st.counters().collect();
    if !counters.is_empty() {
        let _ = writeln!(
            s,
            "approach axle counters:\n  {:<8} {:<17} {:<9} {:>13}",
            "id", "state", "trust", "section axles"
        );
        for (c, (trust, section)) in counters {
            let _ = writeln!(
                s,
                "  {:<8} {:<17} {:<9} {:>13}",
                c.id,
                c.state.as_str(),
                counter_trust::name(trust),
                if trust == counter_trust::UNKNOWN {
                    "-".to_string()
                } else {
                    section.to_string()
                }
            );
        }
    }
    match &st.storage {
        Some(h) => {
            let _ = writeln!(
                s,
                "storage: {}, {} results queued, outbox {} messages, database {:.1} MB, disk free {}",
                match h.state {
                    storage_state::OK => "ok",
                    storage_state::DISK_FULL => "DISK FULL",
                    _ => "WRITE ERROR",
                },
                h.queued_results,
                h.outbox_len,
                h.database_bytes as f64 / 1e6,
                if h.disk_free_bytes == u64::MAX {
                    "unknown".to_string()
                } else {
                    format!("{:.1} GB", h.disk_free_bytes as f64 / 1e9)
                }
            );
        }
        None => {
            let _ = writeln!(s, "storage: no live report");
        }
    }
    let _ = writeln!(
        s,
        "uplink: outbox {} pending{}; {} passes stored",
        st.outbox_len.map_or_else(|| "?".into(), |n| n.to_string()),
        st.oldest_pending_s
            .map_or_else(String::new, |a| format!(", oldest {a:.0} s old")),
        st.passes.map_or_else(|| "?".into(), |n| n.to_string())
    );
    s
}

/// The same figures in the Prometheus text exposition format.
pub fn prometheus(st: &Status) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# TYPE wayside_stage_up gauge");
    for (n, a) in &st.stages {
        let _ = writeln!(s, "wayside_stage_up{{stage=\"{n}\"}} {}", u8::from(*a));
    }
    let _ = writeln!(s, "# TYPE wayside_bus_silent gauge");
    for b in &st.buses {
        let _ = writeln!(
            s,
            "wayside_bus_silent{{bus=\"{}\"}} {}",
            b.name,
            u8::from(b.silent())
        );
    }
    let _ = writeln!(s, "# TYPE wayside_channel_ok gauge");
    for c in &st.channels {
        let _ = writeln!(
            s,
            "wayside_channel_ok{{channel=\"{}\",state=\"{}\"}} {}",
            c.id,
            c.state
                .as_str()
                .split(' ')
                .next()
                .unwrap_or("?")
                .to_lowercase(),
            u8::from(c.state == ChannelState::Ok)
        );
        for (name, v) in [
            ("zero_kn", c.zero_kn),
            ("drift_kn", c.drift_kn),
            ("noise_kn", c.noise_kn),
        ] {
            if let Some(v) = v {
                let _ = writeln!(s, "wayside_channel_{name}{{channel=\"{}\"}} {v}", c.id);
            }
        }
    }
    let counters: Vec<_> = st.counters().collect();
    if !counters.is_empty() {
        let _ = writeln!(s, "# TYPE wayside_counter_trusted gauge");
        let _ = writeln!(s, "# TYPE wayside_counter_section_axles gauge");
        for (c, (trust, section)) in counters {
            let _ = writeln!(
                s,
                "wayside_counter_trusted{{channel=\"{}\",state=\"{}\"}} {}",
                c.id,
                counter_trust::name(trust),
                u8::from(trust == counter_trust::TRUSTED)
            );
            if trust != counter_trust::UNKNOWN {
                let _ = writeln!(
                    s,
                    "wayside_counter_section_axles{{channel=\"{}\"}} {section}",
                    c.id
                );
            }
        }
    }
    if let Some(h) = &st.storage {
        let _ = writeln!(s, "# TYPE wayside_storage_state gauge");
        let _ = writeln!(s, "wayside_storage_state {}", h.state);
        let _ = writeln!(s, "wayside_storage_queued_results {}", h.queued_results);
        let _ = writeln!(s, "wayside_storage_database_bytes {}", h.database_bytes);
        if h.disk_free_bytes != u64::MAX {
            let _ = writeln!(s, "wayside_storage_disk_free_bytes {}", h.disk_free_bytes);
        }
    }
    if !st.stage_health.is_empty() {
        let _ = writeln!(s, "# TYPE wayside_stage_received_total counter");
        let _ = writeln!(s, "# TYPE wayside_stage_sent_total counter");
        let _ = writeln!(s, "# TYPE wayside_stage_dropped_total counter");
        let _ = writeln!(s, "# TYPE wayside_stage_backlog gauge");
        for h in &st.stage_health {
            let l = format!(
                "stage=\"{}\",pid=\"{}\"",
                wayside_types::liveness::Stage::name_of(h.stage),
                h.pid
            );
            let _ = writeln!(s, "wayside_stage_received_total{{{l}}} {}", h.received);
            let _ = writeln!(s, "wayside_stage_sent_total{{{l}}} {}", h.sent);
            let _ = writeln!(s, "wayside_stage_dropped_total{{{l}}} {}", h.dropped);
            let _ = writeln!(s, "wayside_stage_backlog{{{l}}} {}", h.backlog);
            if h.stage == wayside_types::liveness::Stage::Uplink as u8 {
                let _ = writeln!(s, "wayside_uplink_connected {}", h.connected);
                if h.last_ack_ns != 0 {
                    let _ = writeln!(
                        s,
                        "wayside_uplink_last_ack_seconds {}",
                        (unix_ns() - h.last_ack_ns).max(0) as f64 / 1e9
                    );
                }
            }
        }
    }
    if let Some(h) = &st.bus_health {
        let _ = writeln!(s, "# TYPE wayside_bus_frames_total counter");
        let _ = writeln!(s, "# TYPE wayside_bus_error_frames_total counter");
        let _ = writeln!(s, "# TYPE wayside_bus_kernel_drops_total counter");
        let _ = writeln!(s, "# TYPE wayside_bus_faults gauge");
        for i in 0..(h.n_buses as usize).min(h.frames.len()) {
            let _ = writeln!(s, "wayside_bus_frames_total{{bus=\"{i}\"}} {}", h.frames[i]);
            let _ = writeln!(
                s,
                "wayside_bus_error_frames_total{{bus=\"{i}\"}} {}",
                h.error_frames[i]
            );
            let _ = writeln!(
                s,
                "wayside_bus_kernel_drops_total{{bus=\"{i}\"}} {}",
                h.kernel_drops[i]
            );
            let _ = writeln!(s, "wayside_bus_faults{{bus=\"{i}\"}} {}", h.faults[i]);
        }
    }
    if let Some(n) = st.outbox_len {
        let _ = writeln!(s, "# TYPE wayside_outbox_messages gauge");
        let _ = writeln!(s, "wayside_outbox_messages {n}");
    }
    if let Some(a) = st.oldest_pending_s {
        let _ = writeln!(s, "wayside_outbox_oldest_seconds {a}");
    }
    s
}

/// Serves [`prometheus`] on `addr` (localhost) until the process ends.
pub fn serve_metrics(
    addr: &str,
    site: &LoadedSite,
    namespace: &str,
) -> std::io::Result<std::net::SocketAddr> {
    use std::io::{Read as _, Write as _};
    let listener = std::net::TcpListener::bind(addr)?;
    let local = listener.local_addr()?;
    let (site, ns) = (site.clone(), namespace.to_string());
    std::thread::Builder::new()
        .name("metrics".into())
        .spawn(move || {
            for conn in listener.incoming() {
                let Ok(mut c) = conn else { continue };
                let _ = c.set_read_timeout(Some(Duration::from_secs(2)));
                let mut buf = [0u8; 1024];
                let _ = c.read(&mut buf);
                let body = prometheus(&collect(&site, &ns, Duration::from_millis(200)));
                let _ = write!(
                    c,
                    "HTTP/1.1 200 OK\r\nContent-Type: text/plain; version=0.0.4\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
                    body.len()
                );
            }
        })?;
    Ok(local)
}
