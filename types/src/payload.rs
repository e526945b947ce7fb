//! Everything that crosses iceoryx2: plain, fixed-layout, versioned data.
//!
//! A type's name on the bus (`#[type_name]`) carries its version; change the
//! layout and the version goes up, so that a stage built from older code cannot
//! open the service and misread the bytes.
//!
//! Times are `i64` nanoseconds since the UNIX epoch *in the source's clock*: the
//! kernel's receive timestamp for a live bus, the recorded timestamp for a log.
//! All detection and analysis uses that clock, so a replay gives the same
//! results as the live run it was recorded from.

// The ZeroCopySend derive emits `unsafe impl ZeroCopySend`; that is its contract
// (the type is self-contained and position independent), which the `repr(C)`
// plain-data types below honour.
#![allow(unsafe_code)]

use iceoryx2::prelude::ZeroCopySend;

/// Samples per channel in one [`SampleBlock`].
pub const BLOCK_CAPACITY: usize = 128;
/// Channels in one [`SampleBlock`] (one DBC message's signals).
pub const MAX_BLOCK_CHANNELS: usize = 8;
/// Vertical-bridge stations one axle event can describe.
pub const MAX_STATIONS: usize = 16;

/// Per-channel status bits of a [`SampleBlock`].
pub mod status {
    /// Some samples of the block are missing (lost frames); they are NaN.
    pub const MISSING: u8 = 1 << 0;
    /// Some raw values sat at the end of the signal's range.
    pub const SATURATED: u8 = 1 << 1;
    /// The value has not changed for longer than a live sensor can hold still.
    pub const STALE: u8 = 1 << 2;
}

/// Block-level flags.
pub mod block_flags {
    /// The source has ended (end of a log); no more blocks follow.
    pub const END_OF_STREAM: u16 = 1 << 0;
    /// With [`END_OF_STREAM`]: the source was stopped (the daemon's stop),
    /// not read to its end; a train still on the site is cut short.
    pub const STOPPED: u16 = 1 << 1;
}

/// A run of calibrated samples of the channels carried by one DBC message.
///
/// Samples are uniformly spaced by `period_ns`; frames lost on the bus leave
/// NaN samples (and [`status::MISSING`]) so that time stays uniform.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("wayside::SampleBlock.v1")]
#[repr(C)]
pub struct SampleBlock {
    /// Sequence number of this block from its publisher, gapless.
    pub seq: u64,
    /// Time of the first sample, ns since the UNIX epoch (source clock).
    pub t0_ns: i64,
    /// Host monotonic clock (ns) when the block was closed.
    pub mono_ns: u64,
    /// Sample spacing, ns.
    pub period_ns: u64,
    /// Frame group (DBC message) index in acquisition's decoder table.
    pub group: u16,
    pub n_channels: u16,
    pub n_samples: u16,
    pub flags: u16,
    /// Site channel index of each column.
    pub channels: [u16; MAX_BLOCK_CHANNELS],
    /// [`status`] bits of each column.
    pub status: [u8; MAX_BLOCK_CHANNELS],
    pub samples: [[f32; BLOCK_CAPACITY]; MAX_BLOCK_CHANNELS],
}

impl SampleBlock {
    pub const fn empty() -> Self {
        SampleBlock {
            seq: 0,
            t0_ns: 0,
            mono_ns: 0,
            period_ns: 0,
            group: 0,
            n_channels: 0,
            n_samples: 0,
            flags: 0,
            channels: [0; MAX_BLOCK_CHANNELS],
            status: [0; MAX_BLOCK_CHANNELS],
            samples: [[f32::NAN; BLOCK_CAPACITY]; MAX_BLOCK_CHANNELS],
        }
    }

    pub fn is_end_of_stream(&self) -> bool {
        self.flags & block_flags::END_OF_STREAM != 0
    }

    /// The samples of column `col`.
    pub fn column(&self, col: usize) -> &[f32] {
        &self.samples[col][..self.n_samples as usize]
    }

    /// Time of sample `i`.
    pub fn time_of(&self, i: usize) -> i64 {
        self.t0_ns + (i as i64) * self.period_ns as i64
    }
}

/// Train identification read from the beacon.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("wayside::TrainId.v2")]
#[repr(C)]
pub struct TrainId {
    /// 1 when the fields below were read from a beacon, 0 for an unidentified train.
    pub valid: u8,
    /// Operating company code.
    pub operator: u8,
    /// ASCII suffix letter of the train number, 0 if none.
    pub suffix: u8,
    /// Vehicles in the consist the beacon announced (0: not announced).
    pub vehicle_count: u8,
    pub train_number: u32,
    pub operation_number: u16,
    /// Axles in the consist the beacon announced (0: not announced).
    pub axle_count: u16,
}

impl TrainId {
    pub const UNIDENTIFIED: TrainId = TrainId {
        valid: 0,
        operator: 0,
        suffix: 0,
        vehicle_count: 0,
        train_number: 0,
        operation_number: 0,
        axle_count: 0,
    };

    /// Whether the beacon announced the consist.
    pub fn has_consist(&self) -> bool {
        self.axle_count > 0
    }

    /// The same train (the consist fields aside).
    pub fn same_train(&self, other: &TrainId) -> bool {
        self.valid == other.valid
            && self.operator == other.operator
            && self.suffix == other.suffix
            && self.train_number == other.train_number
            && self.operation_number == other.operation_number
    }

    pub fn is_identified(&self) -> bool {
        self.valid != 0
    }

    /// The train number as written in timetables, e.g. `1234M`.
    pub fn train_number_text(&self) -> Option<String> {
        if !self.is_identified() {
            return None;
        }
        let mut s = self.train_number.to_string();
        if self.suffix.is_ascii_alphanumeric() {
            s.push(self.suffix as char);
        }
        Some(s)
    }
}

/// One reading of the train beacon.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("wayside::BeaconEvent.v2")]
#[repr(C)]
pub struct BeaconEvent {
    pub t_ns: i64,
    /// An identification telegram, or (with `consist_only`) a consist telegram
    /// whose counts belong to the identification sent with it.
    pub train: TrainId,
    pub consist_only: u8,
    pub _reserved: [u8; 7],
}

/// What a [`DetectorEvent`] announces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum DetectorEventKind {
    /// The first wheel of a train entered the site.
    PassStart = 1,
    /// An axle has passed every station.
    Axle = 2,
    /// A vehicle whose two bogies are complete: sent after its last axle,
    /// once the next vehicle's first axle has crossed or the train has run on
    /// past it (the last at the latest before PassEnd). A vehicle formed
    /// otherwise at the pass end is sent again under the same index.
    Vehicle = 3,
    /// The train has left (or the stream ended).
    PassEnd = 4,
    /// The sample stream ended (end of a replayed log); nothing follows.
    EndOfStream = 5,
    /// A beacon telegram that no train followed within the window (its
    /// `train` and `t_ns` say which and when).
    OrphanBeacon = 6,
}

impl DetectorEventKind {
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            1 => Self::PassStart,
            2 => Self::Axle,
            3 => Self::Vehicle,
            4 => Self::PassEnd,
            5 => Self::EndOfStream,
            6 => Self::OrphanBeacon,
            _ => return None,
        })
    }
}

/// Validity and provenance flags carried by detector events and results.
pub mod result_flags {
    /// Below the configured minimum speed: outside the accuracy class.
    pub const LOW_SPEED: u32 = 1 << 0;
    /// No beacon was associated with the pass.
    pub const UNIDENTIFIED: u32 = 1 << 1;
    /// The stream ended before the train had left.
    pub const TRUNCATED: u32 = 1 << 2;
    /// Some stations did not see this axle (dead channel or lost frames).
    pub const INCOMPLETE_STATIONS: u32 = 1 << 3;
    /// Direction of travel could not be determined.
    pub const DIRECTION_UNKNOWN: u32 = 1 << 4;
    /// The beacon announced a consist the axles and vehicles contradict
    /// (a wrong or wrongly mounted tag, or a wrong consist).
    pub const CONSIST_MISMATCH: u32 = 1 << 5;
    /// Some wheels of the pass have no measurement (a bus went down or fell
    /// silent while the train passed): the train's totals are incomplete.
    pub const DATA_GAP: u32 = 1 << 6;
    /// Some axles' wheels read together less than the detector needs to see
    /// one wheel, on the bridges that detected them: their windows missed
    /// the wheels (the samples' timing or the wiring has gone wrong). Their
    /// loads are not measurements.
    pub const IMPLAUSIBLE_LOADS: u32 = 1 << 7;
}

/// Pass boundaries, axles and vehicles, from the pass detector.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("wayside::DetectorEvent.v3")]
#[repr(C)]
pub struct DetectorEvent {
    /// A [`DetectorEventKind`] value.
    pub kind: u32,
    /// [`result_flags`] bits.
    pub flags: u32,
    /// UUID (v7) of the pass, as bytes.
    pub pass_id: [u8; 16],
    /// Event time: pass start, axle time at the first station, or pass end.
    pub t_ns: i64,
    /// Axle: 1-based from the front of the train. Vehicle: first axle. Pass end: 0.
    pub axle_index: u32,
    /// Pass end: number of axles. Vehicle: axles in the vehicle.
    pub axle_count: u32,
    /// Vehicle: 1-based index from the front. Otherwise 0.
    pub vehicle_index: u32,
    /// +1 towards increasing position, −1 towards decreasing, 0 unknown.
    pub direction: i8,
    pub _reserved: [u8; 3],
    /// Axle: speed over the site, m/s. Pass end: mean speed.
    pub speed_mps: f32,
    /// Axle: distance to the previous axle (0 for the first), m.
    pub spacing_m: f32,
    /// Axle: change of speed since an axle at least 1 s earlier, m/s²
    /// (NaN when there is none yet).
    pub acceleration_mps2: f32,
    pub n_stations: u32,
    /// Axle: time the axle was over the centre of each station (ordered by
    /// position); `i64::MIN` where a station did not see it.
    pub station_t_ns: [i64; MAX_STATIONS],
    /// Pass start/end: the train's beacon identification.
    pub train: TrainId,
    /// Pass end: time of the first and the last axle at the first station.
    pub first_axle_t_ns: i64,
    pub last_axle_t_ns: i64,
}

impl DetectorEvent {
    pub const NO_TIME: i64 = i64::MIN;

    pub fn new(kind: DetectorEventKind, pass_id: [u8; 16], t_ns: i64) -> Self {
        DetectorEvent {
            kind: kind as u32,
            flags: 0,
            pass_id,
            t_ns,
            axle_index: 0,
            axle_count: 0,
            vehicle_index: 0,
            direction: 0,
            _reserved: [0; 3],
            speed_mps: 0.0,
            spacing_m: 0.0,
            acceleration_mps2: 0.0,
            n_stations: 0,
            station_t_ns: [Self::NO_TIME; MAX_STATIONS],
            train: TrainId::UNIDENTIFIED,
            first_axle_t_ns: 0,
            last_axle_t_ns: 0,
        }
    }

    pub fn event_kind(&self) -> Option<DetectorEventKind> {
        DetectorEventKind::from_u32(self.kind)
    }
}

/// Wheel result bits.
pub mod wheel_flags {
    /// No crib on this rail gave a usable window.
    pub const NO_DATA: u16 = 1 << 0;
    /// Fewer cribs than configured contributed.
    pub const PARTIAL: u16 = 1 << 1;
    /// The vertical load is below the minimum for a derailment coefficient.
    pub const LIGHT_WHEEL: u16 = 1 << 2;
    /// The derailment coefficient exceeded the base limit in an event whose
    /// end lay beyond the instrumented zone: its duration is unknown and the
    /// short-event allowance was not applied.
    pub const QP_EVENT_UNBOUNDED: u16 = 1 << 3;
    /// The rail accelerometer saw an impact above the evidence level while
    /// this wheel was the one nearest to it.
    pub const ACCEL_IMPACT: u16 = 1 << 4;
    /// This wheel's axle read, both wheels together, less than the
    /// detector's threshold for one wheel ([`super::result_flags::IMPLAUSIBLE_LOADS`]).
    pub const IMPLAUSIBLE: u16 = 1 << 5;
}

/// The results of one wheel.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("wayside::WheelResult.v3")]
#[repr(C)]
pub struct WheelResult {
    /// Quasi-static vertical wheel force, kN (median of crib flat tops, fused).
    pub vertical_kn: f32,
    /// Highest vertical force seen in any crib window, kN.
    pub peak_kn: f32,
    /// Impact increment peak − quasi-static, kN, and the dynamic ratio
    /// peak / quasi-static (NaN below the flat-detection speed).
    pub impact_kn: f32,
    pub dynamic_ratio: f32,
    /// Quasi-static lateral force, kN, positive towards the rail's field side
    /// (NaN when no lateral bridge saw the wheel).
    pub lateral_kn: f32,
    /// lateral / vertical (NaN below the minimum vertical load or without data).
    pub derailment_coefficient: f32,
    /// Axlebox temperature above ambient read in the box gate, K (NaN if none).
    pub box_above_ambient_k: f32,
    /// Highest instantaneous lateral/vertical ratio over the lateral bridges'
    /// flat tops (NaN where no derailment coefficient is formed).
    pub qp_peak: f32,
    /// How long the ratio stayed above the base limit, ms: 0 when it never
    /// did; an upper bound from the nearest samples below the limit on either
    /// side; infinite when the event reached the end of the instrumented zone.
    pub qp_event_ms: f32,
    /// The limit that applies to `qp_peak` under the Japanese short-event rule:
    /// the base limit, or coefficient / duration for events shorter than the
    /// rule's maximum duration.
    pub qp_limit: f32,
    /// EN 14363-style evaluation: the highest mean of the ratio over a
    /// sliding track window (default 2 m at 0.5 m steps) of the measured
    /// positions.
    pub qp_sliding_mean: f32,
    /// Fraction of the wheel's circumference (nominal diameter) that rolled
    /// over a crib window, where an impact would have been seen.
    pub coverage: f32,
    /// Rail accelerometer: highest envelope of the band-passed acceleration
    /// while this wheel was the one nearest to the accelerometer, m/s² (NaN
    /// without an accelerometer or below the flat-detection speed).
    pub accel_peak_mps2: f32,
    /// Cribs that contributed.
    pub n_cribs: u16,
    /// [`wheel_flags`] bits.
    pub flags: u16,
}

impl WheelResult {
    /// A wheel with nothing measured yet (NaN where a value is absent).
    pub const EMPTY: WheelResult = WheelResult {
        vertical_kn: 0.0,
        peak_kn: 0.0,
        impact_kn: f32::NAN,
        dynamic_ratio: f32::NAN,
        lateral_kn: f32::NAN,
        derailment_coefficient: f32::NAN,
        box_above_ambient_k: f32::NAN,
        qp_peak: f32::NAN,
        qp_event_ms: f32::NAN,
        qp_limit: f32::NAN,
        qp_sliding_mean: f32::NAN,
        coverage: f32::NAN,
        accel_peak_mps2: f32::NAN,
        n_cribs: 0,
        flags: 0,
    };
}

/// What a [`ResultMessage`] carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ResultKind {
    Axle = 1,
    Vehicle = 2,
    Pass = 3,
    EndOfStream = 4,
    /// An alarm, sent as soon as the axle (or vehicle) that raised it is known.
    Alarm = 5,
}

impl ResultKind {
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            1 => Self::Axle,
            2 => Self::Vehicle,
            3 => Self::Pass,
            4 => Self::EndOfStream,
            5 => Self::Alarm,
            _ => return None,
        })
    }
}

/// Analyser output: one axle, one vehicle or one pass summary. They travel on
/// one service so that their order (a vehicle after its axles, corrected
/// axles and vehicles, then the summary) holds.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("wayside::ResultMessage.v5")]
#[repr(C)]
pub struct ResultMessage {
    /// A [`ResultKind`] value.
    pub kind: u32,
    /// [`result_flags`] bits.
    pub flags: u32,
    pub pass_id: [u8; 16],
    /// Axle: time at the first station. Vehicle: its first axle's time. Pass: end time.
    pub t_ns: i64,
    /// Axle index (1-based), or a vehicle's first axle.
    pub axle_index: u32,
    /// Vehicle index (1-based) for vehicles, and the axle's vehicle (0 = not yet known).
    pub vehicle_index: u32,
    /// Vehicle or pass: number of axles.
    pub axle_count: u32,
    pub direction: i8,
    pub _reserved: [u8; 3],
    pub speed_mps: f32,
    pub spacing_m: f32,
    /// Axle: acceleration along the direction of travel, m/s².
    pub acceleration_mps2: f32,
    /// Axle: wheel on rail A (index 0) and rail B (index 1).
    pub wheels: [WheelResult; 2],
    /// Axle, vehicle or pass: left/right wheel-load imbalance
    /// |ΣA − ΣB| / (ΣA + ΣB), percent (rails; the sides follow from the
    /// direction). Vehicle: also the worst bogie's diagonal imbalance.
    pub imbalance_percent: f32,
    pub diagonal_imbalance_percent: f32,
    /// Axle: unloading ratio ΔP/P = (P_max − P_min)/(P_max + P_min) of its two
    /// wheels (dynamic, as they ran over the site). Vehicle: the worst bogie.
    pub unloading_ratio: f32,
    /// Rail (0 A, 1 B) of the unloaded (lighter) wheel or bogie side, 255 if none.
    pub unloaded_rail: u8,
    pub _reserved3: [u8; 3],
    /// Vehicle: per bogie (leading, trailing in the direction of travel)
    /// left/right imbalance |ΣA − ΣB| / ΣP and diagonal imbalance
    /// |(P1A + P2B) − (P1B + P2A)| / ΣP, percent, and unloading ratio.
    pub bogie_imbalance_percent: [f32; 2],
    pub bogie_diagonal_percent: [f32; 2],
    pub bogie_unloading_ratio: [f32; 2],
    /// Vehicle or pass: summed quasi-static wheel loads, kN, and their mass, t.
    pub total_load_kn: f32,
    pub mass_t: f32,
    /// Vehicle or pass: summed loads on rail A and rail B, kN.
    pub rail_load_kn: [f32; 2],
    /// Pass: start and end time.
    pub start_t_ns: i64,
    pub end_t_ns: i64,
    /// Pass: beacon identification.
    pub train: TrainId,
    /// Pass: number of vehicles.
    pub vehicle_count: u32,
    pub _reserved2: u32,
    /// Alarm: what, how bad, on which wheel.
    pub alarm: AlarmInfo,
}

/// Alarm kinds ([`AlarmInfo::code`]).
pub mod alarm_codes {
    pub const WHEEL_LOAD: u16 = 1;
    pub const AXLE_IMBALANCE: u16 = 2;
    pub const VEHICLE_IMBALANCE: u16 = 3;
    pub const DERAILMENT_COEFFICIENT: u16 = 4;
    pub const FLANGE_CLIMB: u16 = 5;
    pub const HOT_BOX: u16 = 6;
    pub const HOT_BOX_DIFFERENTIAL: u16 = 7;
    pub const HOT_BOX_OUTLIER: u16 = 8;
    pub const WHEEL_FLAT: u16 = 9;
    pub const UNLOADING: u16 = 10;

    /// The name used in messages and the database.
    pub fn name(code: u16) -> &'static str {
        match code {
            WHEEL_LOAD => "wheel_load",
            AXLE_IMBALANCE => "axle_imbalance",
            VEHICLE_IMBALANCE => "vehicle_imbalance",
            DERAILMENT_COEFFICIENT => "derailment_coefficient",
            FLANGE_CLIMB => "flange_climb",
            HOT_BOX => "hot_box",
            HOT_BOX_DIFFERENTIAL => "hot_box_differential",
            HOT_BOX_OUTLIER => "hot_box_outlier",
            WHEEL_FLAT => "wheel_flat",
            UNLOADING => "unloading",
            _ => "unknown",
        }
    }
}

/// The alarm a [`ResultMessage`] of kind `Alarm` raises.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("wayside::AlarmInfo.v1")]
#[repr(C)]
pub struct AlarmInfo {
    /// An [`alarm_codes`] value (0: not an alarm).
    pub code: u16,
    /// 1 advisory, 2 maintenance, 3 stop/critical.
    pub level: u8,
    /// Rail index (0 A, 1 B), or 255 for the axle or vehicle as a whole.
    pub rail: u8,
    /// The measured value and the limit it crossed, in the kind's unit.
    pub value: f32,
    pub limit: f32,
}

impl AlarmInfo {
    pub const NONE: AlarmInfo = AlarmInfo {
        code: 0,
        level: 0,
        rail: 255,
        value: 0.0,
        limit: 0.0,
    };
}

impl ResultMessage {
    pub fn new(kind: ResultKind, pass_id: [u8; 16]) -> Self {
        ResultMessage {
            kind: kind as u32,
            flags: 0,
            pass_id,
            t_ns: 0,
            axle_index: 0,
            vehicle_index: 0,
            axle_count: 0,
            direction: 0,
            _reserved: [0; 3],
            speed_mps: 0.0,
            spacing_m: 0.0,
            acceleration_mps2: 0.0,
            wheels: [WheelResult::EMPTY; 2],
            imbalance_percent: f32::NAN,
            diagonal_imbalance_percent: f32::NAN,
            unloading_ratio: f32::NAN,
            unloaded_rail: 255,
            _reserved3: [0; 3],
            bogie_imbalance_percent: [f32::NAN; 2],
            bogie_diagonal_percent: [f32::NAN; 2],
            bogie_unloading_ratio: [f32::NAN; 2],
            total_load_kn: 0.0,
            mass_t: 0.0,
            rail_load_kn: [0.0; 2],
            start_t_ns: 0,
            end_t_ns: 0,
            train: TrainId::UNIDENTIFIED,
            vehicle_count: 0,
            _reserved2: 0,
            alarm: AlarmInfo::NONE,
        }
    }

    pub fn result_kind(&self) -> Option<ResultKind> {
        ResultKind::from_u32(self.kind)
    }
}

/// The uplink's word that the broker acknowledged an outbox message.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("wayside::OutboxAck.v1")]
#[repr(C)]
pub struct OutboxAck {
    /// Message ID (UUID bytes) the broker acknowledged.
    pub message_id: [u8; 16],
    /// Host monotonic time of the PUBACK, ns.
    pub acked_mono_ns: u64,
}

/// Channels one [`ChannelHealth`] snapshot describes.
pub const MAX_HEALTH_CHANNELS: usize = 64;

/// The state of the site's channels as the pass detector tracks them (the
/// bridges' zero, drift and noise; every sampled channel's newest sample;
/// the approach counters' sections): published periodically and at every
/// pass end.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("wayside::ChannelHealth.v2")]
#[repr(C)]
pub struct ChannelHealth {
    /// Source time of the snapshot.
    pub t_ns: i64,
    pub n_channels: u32,
    pub _reserved: u32,
    /// Site channel index of each entry.
    pub channel: [u16; MAX_HEALTH_CHANNELS],
    /// Current zero (offset) of the calibrated signal, kN.
    pub zero_kn: [f32; MAX_HEALTH_CHANNELS],
    /// Change of the zero since the detector started, kN.
    pub drift_kn: [f32; MAX_HEALTH_CHANNELS],
    /// RMS of the zero-corrected signal while the site is quiet, kN.
    pub noise_kn: [f32; MAX_HEALTH_CHANNELS],
    /// Time of the channel's newest sample (`i64::MIN`: never).
    pub latest_t_ns: [i64; MAX_HEALTH_CHANNELS],
    /// Approach axle counters: how far the detector trusts the section's
    /// count ([`counter_trust`]); [`counter_trust::NONE`] for other channels.
    pub counter_trust: [u8; MAX_HEALTH_CHANNELS],
    /// Approach axle counters: the axles the detector counts between the
    /// counter and the site (meaningful while counting or trusted).
    pub section_axles: [i32; MAX_HEALTH_CHANNELS],
}

/// [`ChannelHealth::counter_trust`] values.
pub mod counter_trust {
    /// Not an axle counter.
    pub const NONE: u8 = 0;
    /// What is in the section is not known: its count is not used.
    pub const UNKNOWN: u8 = 1;
    /// Taken as empty after it was still long enough, and counted since;
    /// no train has shown the count right yet.
    pub const COUNTING: u8 = 2;
    /// A train from its side showed the count right: it ends passes.
    pub const TRUSTED: u8 = 3;

    pub fn name(v: u8) -> &'static str {
        match v {
            UNKNOWN => "unknown",
            COUNTING => "counting",
            TRUSTED => "trusted",
            _ => "-",
        }
    }

    /// The value [`name`] names (as the database keeps it); an unknown
    /// name reads as [`UNKNOWN`].
    pub fn from_name(s: &str) -> u8 {
        match s {
            "counting" => COUNTING,
            "trusted" => TRUSTED,
            _ => UNKNOWN,
        }
    }
}

impl ChannelHealth {
    pub const fn empty() -> Self {
        ChannelHealth {
            t_ns: 0,
            n_channels: 0,
            _reserved: 0,
            channel: [0; MAX_HEALTH_CHANNELS],
            zero_kn: [f32::NAN; MAX_HEALTH_CHANNELS],
            drift_kn: [f32::NAN; MAX_HEALTH_CHANNELS],
            noise_kn: [f32::NAN; MAX_HEALTH_CHANNELS],
            latest_t_ns: [i64::MIN; MAX_HEALTH_CHANNELS],
            counter_trust: [counter_trust::NONE; MAX_HEALTH_CHANNELS],
            section_axles: [0; MAX_HEALTH_CHANNELS],
        }
    }
}

/// [`StorageHealth::state`] values.
pub mod storage_state {
    /// The database takes writes.
    pub const OK: u8 = 0;
    /// The disk (or the database's size limit) is full: results are held in
    /// memory and written when space returns.
    pub const DISK_FULL: u8 = 1;
    /// Writes fail for another reason (I/O error, read-only file system).
    pub const WRITE_ERROR: u8 = 2;
}

/// Storage's own health: whether the database takes writes, and how much is
/// waiting. Published on every change and periodically, so that uplink can
/// raise a health alarm that does not depend on the (possibly full) database.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("wayside::StorageHealth.v1")]
#[repr(C)]
pub struct StorageHealth {
    /// Wall-clock time of the report, ns since the UNIX epoch.
    pub t_ns: i64,
    /// A [`storage_state`] value.
    pub state: u8,
    pub _reserved: [u8; 3],
    /// SQLite's extended result code of the last failed write (0: none).
    pub sqlite_code: i32,
    /// Since when writes are refused (0: they are not).
    pub refused_since_ns: i64,
    /// Results received and not yet written.
    pub queued_results: u64,
    /// Bytes those results (and their raw windows) hold in memory.
    pub queued_bytes: u64,
    /// Messages in the outbox, as last counted.
    pub outbox_len: u64,
    /// Bytes of the database's live pages.
    pub database_bytes: u64,
    /// Failed write attempts since the stage started.
    pub write_errors: u64,
    /// Bytes free on the data directory's file system (`u64::MAX`: unknown).
    pub disk_free_bytes: u64,
}

/// One stage's own figures, published by each stage every second: what it
/// took in and sent on, what its publishers had to drop, and the work it
/// holds. `wayside status` and the metrics endpoint show them per stage.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("wayside::StageHealth.v1")]
#[repr(C)]
pub struct StageHealth {
    /// Wall-clock time of the report, ns since the UNIX epoch.
    pub t_ns: i64,
    /// The stage ([`crate::liveness::Stage`] as a number).
    pub stage: u8,
    /// Uplink: 1 while connected to the broker. Other stages: 0.
    pub connected: u8,
    pub _reserved: [u8; 2],
    pub pid: u32,
    /// Inputs taken since start: frames (acquisition), sample blocks
    /// (pass detector, analysers), results (storage), messages published
    /// (uplink).
    pub received: u64,
    /// Outputs sent since start: sample blocks, detector events, results,
    /// outbox rows written, acknowledgements.
    pub sent: u64,
    /// Outputs its publishers dropped (a lossless edge gave up, or a
    /// loss-tolerant one was full).
    pub dropped: u64,
    /// Work held now: detector events waiting for samples (analysers),
    /// results not yet written (storage), messages in flight (uplink).
    pub backlog: u64,
    /// Uplink: when the broker last acknowledged a message (0: never).
    pub last_ack_ns: i64,
}

impl StageHealth {
    pub fn new(stage: crate::liveness::Stage) -> StageHealth {
        StageHealth {
            t_ns: 0,
            stage: stage as u8,
            connected: 0,
            _reserved: [0; 2],
            pid: std::process::id(),
            received: 0,
            sent: 0,
            dropped: 0,
            backlog: 0,
            last_ack_ns: 0,
        }
    }
}

/// Buses one [`BusHealth`] snapshot describes.
pub const MAX_HEALTH_BUSES: usize = 8;

/// A bus controller's error state ([`BusHealth::state`]), as its error
/// frames report it.
pub mod bus_state {
    /// Error active: the normal state.
    pub const ACTIVE: u8 = 0;
    /// An error counter has passed the warning level (96).
    pub const WARNING: u8 = 1;
    /// An error counter has passed 127: the controller may no longer
    /// signal errors actively.
    pub const PASSIVE: u8 = 2;
    /// The transmit error counter passed 255: the controller is off the bus.
    pub const BUS_OFF: u8 = 3;

    pub fn name(state: u8) -> &'static str {
        match state {
            ACTIVE => "active",
            WARNING => "warning",
            PASSIVE => "passive",
            BUS_OFF => "bus_off",
            _ => "unknown",
        }
    }
}

/// Faults of a bus ([`BusHealth::faults`]); each is a health alarm while set.
pub mod bus_faults {
    /// The interface is down or gone (reads fail; acquisition reopens it
    /// with back-off).
    pub const DOWN: u16 = 1 << 0;
    /// A bus that carries sampled messages has been silent longer than its
    /// `silence_fault_ms`.
    pub const SILENT: u16 = 1 << 1;
    /// The controller is bus-off.
    pub const BUS_OFF: u16 = 1 << 2;
    /// The controller is error-passive.
    pub const ERROR_PASSIVE: u16 = 1 << 3;
    /// Frames were lost since the previous snapshot: the kernel's receive
    /// queue overflowed, or the controller reported an overflow.
    pub const OVERFLOW: u16 = 1 << 4;

    pub const ALL: [(u16, &str); 5] = [
        (DOWN, "down"),
        (SILENT, "silent"),
        (BUS_OFF, "bus_off"),
        (ERROR_PASSIVE, "error_passive"),
        (OVERFLOW, "overflow"),
    ];

    /// The names of the set bits, comma-separated.
    pub fn names(bits: u16) -> String {
        let v: Vec<&str> = ALL
            .iter()
            .filter(|(b, _)| bits & b != 0)
            .map(|(_, n)| *n)
            .collect();
        if v.is_empty() {
            "none".into()
        } else {
            v.join(",")
        }
    }
}

/// The state of the site's CAN buses as acquisition reads them: published
/// when a fault is raised or cleared, and every second.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("wayside::BusHealth.v1")]
#[repr(C)]
pub struct BusHealth {
    /// Wall-clock time of the snapshot, ns since the UNIX epoch.
    pub t_ns: i64,
    pub n_buses: u32,
    pub _reserved: u32,
    /// [`bus_state`] of each bus (site bus order).
    pub state: [u8; MAX_HEALTH_BUSES],
    /// [`bus_faults`] bits set now.
    pub faults: [u16; MAX_HEALTH_BUSES],
    /// Frames received (data frames, classic and FD).
    pub frames: [u64; MAX_HEALTH_BUSES],
    /// CAN FD frames among them.
    pub fd_frames: [u64; MAX_HEALTH_BUSES],
    /// Error frames received, and by cause.
    pub error_frames: [u64; MAX_HEALTH_BUSES],
    pub bus_off: [u32; MAX_HEALTH_BUSES],
    pub error_passive: [u32; MAX_HEALTH_BUSES],
    pub error_warning: [u32; MAX_HEALTH_BUSES],
    /// Controller problems other than the error states (RX/TX overflow).
    pub controller_overflows: [u32; MAX_HEALTH_BUSES],
    /// Protocol violations, lost arbitration, missing ACKs, TX timeouts,
    /// transceiver faults and bus errors.
    pub protocol_errors: [u32; MAX_HEALTH_BUSES],
    pub restarts: [u32; MAX_HEALTH_BUSES],
    /// Frames the kernel dropped because the socket's queue was full
    /// (`SO_RXQ_OVFL`).
    pub kernel_drops: [u64; MAX_HEALTH_BUSES],
    /// Failed reads or opens, and times the socket was opened again.
    pub read_errors: [u32; MAX_HEALTH_BUSES],
    pub reopens: [u32; MAX_HEALTH_BUSES],
    /// Times the bus fell silent.
    pub silences: [u32; MAX_HEALTH_BUSES],
    /// Receive time of the newest frame (`i64::MIN`: none yet).
    pub last_frame_t_ns: [i64; MAX_HEALTH_BUSES],
}

impl BusHealth {
    pub const fn empty() -> Self {
        BusHealth {
            t_ns: 0,
            n_buses: 0,
            _reserved: 0,
            state: [0; MAX_HEALTH_BUSES],
            faults: [0; MAX_HEALTH_BUSES],
            frames: [0; MAX_HEALTH_BUSES],
            fd_frames: [0; MAX_HEALTH_BUSES],
            error_frames: [0; MAX_HEALTH_BUSES],
            bus_off: [0; MAX_HEALTH_BUSES],
            error_passive: [0; MAX_HEALTH_BUSES],
            error_warning: [0; MAX_HEALTH_BUSES],
            controller_overflows: [0; MAX_HEALTH_BUSES],
            protocol_errors: [0; MAX_HEALTH_BUSES],
            restarts: [0; MAX_HEALTH_BUSES],
            kernel_drops: [0; MAX_HEALTH_BUSES],
            read_errors: [0; MAX_HEALTH_BUSES],
            reopens: [0; MAX_HEALTH_BUSES],
            silences: [0; MAX_HEALTH_BUSES],
            last_frame_t_ns: [i64::MIN; MAX_HEALTH_BUSES],
        }
    }
}
