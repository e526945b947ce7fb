//! The I/O-free part of reading a live CAN bus: raw SocketCAN frames
//! decoded (data, CAN FD and error frames), and the state of each bus
//! tracked from what its socket delivers.
//!
//! Error frames follow `linux/can/error.h`: the class bits are in the CAN
//! ID (bus-off, controller problem, protocol violation, …), the details in
//! the data bytes (`data[1]`: controller status such as error-passive;
//! `data[2..4]`: protocol error type and location; `data[6..8]`: the error
//! counters).

use std::time::{Duration, Instant};

use nix::libc;
use wayside_types::payload::{BusHealth, MAX_HEALTH_BUSES, bus_faults, bus_state};

use crate::codec::CanId;

/// Size of a classic `struct can_frame` and of a `struct canfd_frame`.
pub const CAN_MTU: usize = 16;
pub const CANFD_MTU: usize = 72;

/// A decoded error frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ErrorFrame {
    /// The class bits (`CAN_ERR_*` of the CAN ID).
    pub class: u32,
    /// Controller status (`CAN_ERR_CRTL_*`), when the class says so.
    pub controller: u8,
    /// Protocol error type and location (`CAN_ERR_PROT_*`).
    pub protocol: u8,
    pub location: u8,
    /// Transceiver status.
    pub transceiver: u8,
    /// TX and RX error counters (`CAN_ERR_CNT`).
    pub counters: Option<(u8, u8)>,
}

impl ErrorFrame {
    pub fn from_parts(can_id: u32, data: &[u8]) -> ErrorFrame {
        let class = can_id & libc::CAN_ERR_MASK;
        let byte = |i: usize| data.get(i).copied().unwrap_or(0);
        ErrorFrame {
            class,
            controller: if class & libc::CAN_ERR_CRTL != 0 {
                byte(1)
            } else {
                0
            },
            protocol: if class & libc::CAN_ERR_PROT != 0 {
                byte(2)
            } else {
                0
            },
            location: if class & libc::CAN_ERR_PROT != 0 {
                byte(3)
            } else {
                0
            },
            transceiver: if class & libc::CAN_ERR_TRX != 0 {
                byte(4)
            } else {
                0
            },
            counters: (class & libc::CAN_ERR_CNT != 0).then(|| (byte(6), byte(7))),
        }
    }

    fn has(&self, class: u32) -> bool {
        self.class & class != 0
    }

    fn ctrl(&self, bits: i32) -> bool {
        self.has(libc::CAN_ERR_CRTL) && self.controller & bits as u8 != 0
    }

    pub fn bus_off(&self) -> bool {
        self.has(libc::CAN_ERR_BUSOFF)
    }

    pub fn restarted(&self) -> bool {
        self.has(libc::CAN_ERR_RESTARTED)
    }

    pub fn error_passive(&self) -> bool {
        self.ctrl(libc::CAN_ERR_CRTL_RX_PASSIVE | libc::CAN_ERR_CRTL_TX_PASSIVE)
    }

    pub fn error_warning(&self) -> bool {
        self.ctrl(libc::CAN_ERR_CRTL_RX_WARNING | libc::CAN_ERR_CRTL_TX_WARNING)
    }

    /// Back to error active.
    pub fn active(&self) -> bool {
        self.ctrl(libc::CAN_ERR_CRTL_ACTIVE)
    }

    /// The controller's own receive or transmit buffer overflowed.
    pub fn overflow(&self) -> bool {
        self.ctrl(libc::CAN_ERR_CRTL_RX_OVERFLOW | libc::CAN_ERR_CRTL_TX_OVERFLOW)
    }

    /// Errors of the wire or the protocol (not state changes).
    pub fn protocol_error(&self) -> bool {
        self.has(
            libc::CAN_ERR_PROT
                | libc::CAN_ERR_LOSTARB
                | libc::CAN_ERR_ACK
                | libc::CAN_ERR_TX_TIMEOUT
                | libc::CAN_ERR_TRX
                | libc::CAN_ERR_BUSERROR,
        )
    }

    /// What the frame says, for the log.
    pub fn describe(&self) -> String {
        let mut v = Vec::new();
        let names = [
            (libc::CAN_ERR_TX_TIMEOUT, "tx-timeout"),
            (libc::CAN_ERR_LOSTARB, "lost-arbitration"),
            (libc::CAN_ERR_PROT, "protocol-violation"),
            (libc::CAN_ERR_TRX, "transceiver"),
            (libc::CAN_ERR_ACK, "no-ack"),
            (libc::CAN_ERR_BUSOFF, "bus-off"),
            (libc::CAN_ERR_BUSERROR, "bus-error"),
            (libc::CAN_ERR_RESTARTED, "restarted"),
        ];
        for (bit, name) in names {
            if self.has(bit) {
                v.push(name.to_string());
            }
        }
        if self.has(libc::CAN_ERR_CRTL) {
            let ctrl = [
                (libc::CAN_ERR_CRTL_RX_OVERFLOW, "rx-overflow"),
                (libc::CAN_ERR_CRTL_TX_OVERFLOW, "tx-overflow"),
                (libc::CAN_ERR_CRTL_RX_WARNING, "rx-warning"),
                (libc::CAN_ERR_CRTL_TX_WARNING, "tx-warning"),
                (libc::CAN_ERR_CRTL_RX_PASSIVE, "rx-passive"),
                (libc::CAN_ERR_CRTL_TX_PASSIVE, "tx-passive"),
                (libc::CAN_ERR_CRTL_ACTIVE, "active"),
            ];
            let named: Vec<&str> = ctrl
                .iter()
                .filter(|(b, _)| self.controller & *b as u8 != 0)
                .map(|(_, n)| *n)
                .collect();
            v.push(if named.is_empty() {
                "controller-problem".to_string()
            } else {
                format!("controller({})", named.join(","))
            });
        }
        if let Some((tx, rx)) = self.counters {
            v.push(format!("tec={tx},rec={rx}"));
        }
        if v.is_empty() {
            "unspecified".into()
        } else {
            v.join(" ")
        }
    }
}

/// A frame as the socket delivered it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RawFrame<'a> {
    Data {
        id: CanId,
        fd: bool,
        brs: bool,
        data: &'a [u8],
    },
    Remote,
    Error(ErrorFrame),
}

/// Why a buffer is not a frame.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RawFrameError {
    #[error("{0} bytes is neither a classic ({CAN_MTU}) nor a CAN FD ({CANFD_MTU}) frame")]
    Size(usize),
    #[error("length {len} exceeds the frame's {max} bytes")]
    Length { len: usize, max: usize },
}

/// Decodes a `struct can_frame` or `struct canfd_frame` (the kernel's
/// native byte order).
pub fn parse_raw_frame(buf: &[u8]) -> Result<RawFrame<'_>, RawFrameError> {
    let (fd, max) = match buf.len() {
        CAN_MTU => (false, 8),
        CANFD_MTU => (true, 64),
        n => return Err(RawFrameError::Size(n)),
    };
    let can_id = u32::from_ne_bytes([buf[0], buf[1], buf[2], buf[3]]);
    let len = usize::from(buf[4]);
    if len > max {
        return Err(RawFrameError::Length { len, max });
    }
    let data = &buf[8..8 + len];
    if can_id & libc::CAN_ERR_FLAG != 0 {
        return Ok(RawFrame::Error(ErrorFrame::from_parts(can_id, data)));
    }
    if can_id & libc::CAN_RTR_FLAG != 0 {
        return Ok(RawFrame::Remote);
    }
    let id = if can_id & libc::CAN_EFF_FLAG != 0 {
        CanId::extended(can_id & libc::CAN_EFF_MASK)
    } else {
        CanId::standard((can_id & libc::CAN_SFF_MASK) as u16)
    };
    let Some(id) = id else {
        return Err(RawFrameError::Size(buf.len()));
    };
    Ok(RawFrame::Data {
        id,
        fd,
        brs: fd && buf[5] & libc::CANFD_BRS as u8 != 0,
        data,
    })
}

/// The counters of one bus.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BusCounters {
    pub frames: u64,
    pub fd_frames: u64,
    pub error_frames: u64,
    pub bus_off: u32,
    pub error_passive: u32,
    pub error_warning: u32,
    pub controller_overflows: u32,
    pub protocol_errors: u32,
    pub restarts: u32,
    pub kernel_drops: u64,
    pub read_errors: u32,
    pub reopens: u32,
    pub silences: u32,
}

/// What the reader of a bus tells its monitor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusEvent {
    /// A data frame; with the socket's cumulative drop count (SO_RXQ_OVFL).
    Frame {
        fd: bool,
        drops: Option<u32>,
    },
    Error(ErrorFrame),
    /// A read or open failed (interface down or gone).
    ReadError,
    /// The socket was opened (again).
    Opened,
}

/// A fault raised or cleared.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FaultChange {
    pub raised: u16,
    pub cleared: u16,
}

/// The state of one bus, from its socket's events and the passing of time.
#[derive(Debug, Clone)]
pub struct BusMonitor {
    /// The bus carries sampled messages, so it should never be quiet.
    should_talk: bool,
    silence: Duration,
    state: u8,
    down: bool,
    silent: bool,
    /// Overflow seen since the last snapshot.
    overflowed: bool,
    /// Since when the bus has been expected to talk (start, last frame,
    /// reopening).
    quiet_since: Instant,
    last_frame_t_ns: i64,
    /// The current socket's cumulative drop count.
    socket_drops: u32,
    opened_once: bool,
    pub counters: BusCounters,
    faults: u16,
}

impl BusMonitor {
    pub fn new(should_talk: bool, silence: Duration, now: Instant) -> BusMonitor {
        BusMonitor {
            should_talk,
            silence,
            state: bus_state::ACTIVE,
            down: false,
            silent: false,
            overflowed: false,
            quiet_since: now,
            last_frame_t_ns: i64::MIN,
            socket_drops: 0,
            opened_once: false,
            counters: BusCounters::default(),
            faults: 0,
        }
    }

    pub fn state(&self) -> u8 {
        self.state
    }

    /// The [`bus_faults`] set now.
    pub fn faults(&self) -> u16 {
        self.faults
    }

    /// Takes one event at `now` (frame receive time `t_ns`); returns the
    /// faults it raised or cleared.
    pub fn on_event(&mut self, ev: BusEvent, now: Instant, t_ns: i64) -> Option<FaultChange> {
        match ev {
            BusEvent::Frame { fd, drops } => {
                self.counters.frames += 1;
                if fd {
                    self.counters.fd_frames += 1;
                }
                self.quiet_since = now;
                self.last_frame_t_ns = t_ns;
                self.down = false;
                self.silent = false;
                // A controller that delivers frames again has recovered.
                if self.state == bus_state::BUS_OFF {
                    self.state = bus_state::ACTIVE;
                }
                if let Some(d) = drops {
                    let new = d.wrapping_sub(self.socket_drops);
                    if new > 0 && new < u32::MAX / 2 {
                        self.counters.kernel_drops += u64::from(new);
                        self.overflowed = true;
                    }
                    self.socket_drops = d;
                }
            }
            BusEvent::Error(e) => {
                self.counters.error_frames += 1;
                if e.bus_off() {
                    self.counters.bus_off += 1;
                    self.state = bus_state::BUS_OFF;
                } else if e.restarted() || e.active() {
                    if e.restarted() {
                        self.counters.restarts += 1;
                    }
                    self.state = bus_state::ACTIVE;
                } else if e.error_passive() {
                    self.counters.error_passive += 1;
                    self.state = bus_state::PASSIVE;
                } else if e.error_warning() {
                    self.counters.error_warning += 1;
                    // The kernel reports each change of state, downwards too
                    // (passive → warning); only a restart leaves bus-off.
                    if self.state != bus_state::BUS_OFF {
                        self.state = bus_state::WARNING;
                    }
                }
                if e.overflow() {
                    self.counters.controller_overflows += 1;
                    self.overflowed = true;
                }
                if e.protocol_error() {
                    self.counters.protocol_errors += 1;
                }
            }
            BusEvent::ReadError => {
                self.counters.read_errors += 1;
                self.down = true;
            }
            BusEvent::Opened => {
                if self.opened_once {
                    self.counters.reopens += 1;
                }
                self.opened_once = true;
                // A new socket counts its drops from zero.
                self.socket_drops = 0;
                // Give the bus its silence time from the reopening.
                self.quiet_since = self.quiet_since.max(now);
            }
        }
        self.update(now)
    }

    /// The passing of time (silence); returns the faults raised or cleared.
    pub fn tick(&mut self, now: Instant) -> Option<FaultChange> {
        self.update(now)
    }

    /// A snapshot has been published: the overflow fault covers the next
    /// interval only.
    pub fn snapshot_taken(&mut self, now: Instant) -> Option<FaultChange> {
        self.overflowed = false;
        self.update(now)
    }

    fn update(&mut self, now: Instant) -> Option<FaultChange> {
        let quiet = now.saturating_duration_since(self.quiet_since);
        if self.should_talk && !self.silent && quiet > self.silence {
            self.silent = true;
            self.counters.silences += 1;
        }
        let mut f = 0;
        if self.down {
            f |= bus_faults::DOWN;
        }
        if self.silent {
            f |= bus_faults::SILENT;
        }
        match self.state {
            bus_state::BUS_OFF => f |= bus_faults::BUS_OFF,
            bus_state::PASSIVE => f |= bus_faults::ERROR_PASSIVE,
            _ => {}
        }
        if self.overflowed {
            f |= bus_faults::OVERFLOW;
        }
        let old = self.faults;
        self.faults = f;
        (old != f).then_some(FaultChange {
            raised: f & !old,
            cleared: old & !f,
        })
    }

    /// Writes this bus into slot `i` of a snapshot.
    pub fn fill(&self, h: &mut BusHealth, i: usize) {
        if i >= MAX_HEALTH_BUSES {
            return;
        }
        let c = &self.counters;
        h.n_buses = h.n_buses.max(i as u32 + 1);
        h.state[i] = self.state;
        h.faults[i] = self.faults;
        h.frames[i] = c.frames;
        h.fd_frames[i] = c.fd_frames;
        h.error_frames[i] = c.error_frames;
        h.bus_off[i] = c.bus_off;
        h.error_passive[i] = c.error_passive;
        h.error_warning[i] = c.error_warning;
        h.controller_overflows[i] = c.controller_overflows;
        h.protocol_errors[i] = c.protocol_errors;
        h.restarts[i] = c.restarts;
        h.kernel_drops[i] = c.kernel_drops;
        h.read_errors[i] = c.read_errors;
        h.reopens[i] = c.reopens;
        h.silences[i] = c.silences;
        h.last_frame_t_ns[i] = self.last_frame_t_ns;
    }
}

/// Waits between attempts to reopen a bus: doubling from `first` up to
/// `max`, back to `first` once the bus has delivered again.
#[derive(Debug, Clone, Copy)]
pub struct Backoff {
    first: Duration,
    max: Duration,
    next: Duration,
}

impl Backoff {
    pub fn new(first: Duration, max: Duration) -> Backoff {
        Backoff {
            first,
            max,
            next: first,
        }
    }

    /// The wait before the next attempt.
    pub fn next_wait(&mut self) -> Duration {
        let w = self.next;
        self.next = (self.next * 2).min(self.max);
        w
    }

    pub fn reset(&mut self) {
        self.next = self.first;
    }
}

#[cfg(test)]
mod tests;
