//! Site configuration: the raw TOML shape and the validated runtime types.
//!
//! Loading is two steps. [`RawSiteConfig`] mirrors the file (`deny_unknown_fields`
//! everywhere, so a misspelt key is an error, not a silently ignored option).
//! [`SiteConfig::from_toml_str`] parses and then validates into runtime types;
//! every problem found is reported with the dotted key that caused it. The DBC
//! cross-checks (does the message exist, does the bus carry the load) live in the
//! acquisition crate, which owns the wire format.
//!
//! This module does no I/O: callers read the file and pass its text and its
//! directory (for relative paths) in.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::units::{ChannelIndex, Rail};

/// The configuration format version this build understands.
pub const CONFIG_VERSION: u32 = 1;

/// Most channels one site may configure (they are indexed by `u16` on the wire,
/// but the payloads carry fixed-size tables).
pub const MAX_SITE_CHANNELS: usize = 64;

// ---------------------------------------------------------------------------
// Raw file shape
// ---------------------------------------------------------------------------

/// The site configuration file as written.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawSiteConfig {
    pub config_version: u32,
    pub site: RawSite,
    pub track: RawTrack,
    pub can: RawCan,
    #[serde(rename = "bus", default)]
    pub buses: Vec<RawBus>,
    /// Where the Linux IIO devices are found (defaults: the kernel's paths).
    #[serde(default)]
    pub iio: RawIio,
    #[serde(rename = "iio_device", default)]
    pub iio_devices: Vec<RawIioDevice>,
    #[serde(rename = "channel", default)]
    pub channels: Vec<RawChannel>,
    pub detection: RawDetection,
    #[serde(default)]
    pub thresholds: RawThresholds,
    pub storage: RawStorage,
    pub uplink: RawUplink,
    #[serde(default)]
    pub crosstalk: RawCrosstalk,
    /// The operator's roster: formations of the trains booked over the site.
    #[serde(rename = "formation", default)]
    pub formations: Vec<RawFormation>,
}

/// A booked formation (`[[formation]]`): the trains the beacon names with
/// these numbers run with this many vehicles and axles. For sites whose
/// beacon sends no consist telegram, it says when such a train has passed.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawFormation {
    /// Operating company code, as the beacon sends it.
    pub operator: u8,
    pub train_numbers: Vec<u32>,
    /// Only trains with this suffix letter (any suffix when absent).
    #[serde(default)]
    pub suffix: Option<String>,
    pub vehicles: u8,
    pub axles: u16,
}

/// Vertical/lateral cross-talk of the bridge pairs, from calibration:
/// `[s_V, s_L] = [[1, a], [b, 1]] · [P, Q]` with a = `vertical_from_lateral`
/// and b = `lateral_from_vertical`; the analysers invert it.
/// Rail-specific values (written by `wayside calibrate`) override the
/// site-wide ones.
#[derive(Debug, Clone, Copy, Default, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RawCrosstalk {
    #[serde(default)]
    pub vertical_from_lateral: f64,
    #[serde(default)]
    pub lateral_from_vertical: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rail_a: Option<CrosstalkPair>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rail_b: Option<CrosstalkPair>,
}

/// One rail's cross-talk fractions.
#[derive(Debug, Clone, Copy, Default, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CrosstalkPair {
    pub vertical_from_lateral: f64,
    pub lateral_from_vertical: f64,
}

impl RawCrosstalk {
    /// `(vertical_from_lateral, lateral_from_vertical)` for a rail.
    pub fn for_rail(&self, rail: Rail) -> (f64, f64) {
        let own = match rail {
            Rail::A => self.rail_a,
            Rail::B => self.rail_b,
        };
        own.map(|p| (p.vertical_from_lateral, p.lateral_from_vertical))
            .unwrap_or((self.vertical_from_lateral, self.lateral_from_vertical))
    }
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawSite {
    pub id: String,
    #[serde(default)]
    pub name: String,
    #[serde(default)]
    pub line: String,
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    #[serde(default)]
    pub chainage_km: Option<f64>,
    /// Survey description of rail A (for example "north rail").
    pub rail_a: String,
    /// Survey description of rail B.
    pub rail_b: String,
    /// Direction of travel (`"increasing"` or `"decreasing"` track position) in
    /// which rail A is on the vehicle's left.
    pub rail_a_left_when: String,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawTrack {
    pub rail_profile: String,
    pub sleeper_spacing_m: f64,
    pub gauge_m: f64,
    /// Track position of one sleeper's centre (the others follow at the spacing).
    #[serde(default)]
    pub sleeper_origin_m: f64,
    /// Rail pad vertical stiffness per rail seat.
    #[serde(default = "default_pad")]
    pub pad_stiffness_mn_m: f64,
    /// Ballast/sleeper support stiffness per rail seat.
    #[serde(default = "default_ballast")]
    pub ballast_stiffness_mn_m: f64,
    /// Lateral stiffness of a fastening per rail seat.
    #[serde(default = "default_lateral_fastening")]
    pub lateral_fastening_stiffness_mn_m: f64,
}

fn default_pad() -> f64 {
    150.0
}
fn default_ballast() -> f64 {
    80.0
}
fn default_lateral_fastening() -> f64 {
    40.0
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawCan {
    /// DBC file, relative to the configuration file's directory.
    pub dbc_file: String,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawBus {
    pub name: String,
    /// SocketCAN interface name (`can0`, `vcan0`).
    pub interface: String,
    pub bitrate_bps: u32,
    #[serde(default)]
    pub fd: bool,
    #[serde(default)]
    pub data_bitrate_bps: Option<u32>,
    /// Highest worst-case bus load accepted by `config check`, 0–1.
    #[serde(default = "default_max_load")]
    pub max_load_fraction: f64,
    /// A bus that should talk and is silent this long is a health fault.
    #[serde(default = "default_silence_ms")]
    pub silence_fault_ms: u64,
}

fn default_max_load() -> f64 {
    0.8
}
fn default_silence_ms() -> u64 {
    500
}

/// Paths of the Linux IIO subsystem (tests point them at recorded trees).
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawIio {
    /// Directory holding the `iio:deviceN` sysfs directories.
    #[serde(default = "default_iio_sysfs")]
    pub sysfs_root: String,
    /// Directory holding the `iio:deviceN` character devices.
    #[serde(default = "default_iio_dev")]
    pub dev_root: String,
}

impl Default for RawIio {
    fn default() -> Self {
        RawIio {
            sysfs_root: default_iio_sysfs(),
            dev_root: default_iio_dev(),
        }
    }
}

fn default_iio_sysfs() -> String {
    "/sys/bus/iio/devices".into()
}
fn default_iio_dev() -> String {
    "/dev".into()
}

/// An IIO ADC read through its buffered-capture interface: all its
/// channels are sampled together, one scan per sample instant.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawIioDevice {
    /// Name used by channels (`iio = { device = NAME, ... }`).
    pub name: String,
    /// The kernel's device: its `name` attribute (`ads8688`) or its
    /// directory (`iio:device0`).
    pub device: String,
    /// Scans per second (written to the device's `sampling_frequency`).
    pub sample_rate_hz: f64,
    /// Kernel buffer length in scans (default: half a second).
    #[serde(default)]
    pub buffer_scans: Option<u32>,
    /// Enable the scan elements and the buffer at start (false: the device
    /// is set up by someone else and only read).
    #[serde(default = "default_true")]
    pub configure: bool,
    /// A device that delivers nothing this long is a health fault.
    #[serde(default = "default_silence_ms")]
    pub silence_fault_ms: u64,
}

fn default_true() -> bool {
    true
}

/// A channel read from an IIO device instead of a CAN message.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawIioChannel {
    /// An `[[iio_device]]` name.
    pub device: String,
    /// The scan element, as in sysfs without `in_` (`voltage0`,
    /// `voltage0-voltage1`, `temp`).
    pub channel: String,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawChannel {
    pub id: String,
    pub kind: String,
    /// CAN channels: the bus and DBC message (left out for an IIO channel).
    #[serde(default)]
    pub bus: String,
    #[serde(default)]
    pub message: String,
    /// IIO channels: the device and scan element (instead of bus/message/signal).
    #[serde(default)]
    pub iio: Option<RawIioChannel>,
    #[serde(default)]
    pub signal: Option<String>,
    #[serde(default)]
    pub rail: Option<String>,
    #[serde(default)]
    pub position_m: Option<f64>,
    /// Frames of this channel's message per second (one sample per frame).
    #[serde(default)]
    pub sample_rate_hz: Option<f64>,
    /// Distance between the two gauge stations of a crib bridge.
    #[serde(default)]
    pub crib_length_m: Option<f64>,
    #[serde(default)]
    pub calibration: Option<RawCalibration>,
    /// Beacon only: a second DBC message carrying the consist (axle and
    /// vehicle counts), sent with the identification telegram.
    #[serde(default)]
    pub consist_message: Option<String>,
}

#[derive(Debug, Clone, Copy, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawCalibration {
    /// Output units per DBC signal unit (kN per µV/V for bridges).
    pub gain: f64,
    /// Zero offset in DBC signal units, subtracted before the gain.
    #[serde(default)]
    pub zero: f64,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawDetection {
    /// A crib bridge reading above this (after zeroing) means a wheel is in the crib.
    pub wheel_on_kn: f64,
    /// ... and below this again means it has left (hysteresis).
    pub wheel_off_kn: f64,
    /// No wheel on any crib for this long ends a pass.
    pub pass_end_quiet_ms: u64,
    /// A beacon this long before the first axle (or during the pass) belongs to it.
    pub beacon_window_s: f64,
    /// Results below this speed are flagged as outside the accuracy class.
    #[serde(default = "default_min_valid_speed")]
    pub min_valid_speed_kmh: f64,
    /// Time constant of the quiet-time zero tracker.
    #[serde(default = "default_zero_tau")]
    pub zero_tracking_tau_s: f64,
    /// Consecutive axles at most this far apart form a bogie.
    #[serde(default = "default_bogie_spacing")]
    pub bogie_max_axle_spacing_m: f64,
    /// Longest distance between consecutive axles of one train (vehicle
    /// overhangs and bogie centres); at low speed the pass waits this long
    /// (in time at the last speed) before it ends.
    #[serde(default = "default_max_axle_gap")]
    pub max_axle_gap_m: f64,
    /// A braking train that stops on the site may stand this long before the
    /// pass is closed without it.
    #[serde(default = "default_standstill")]
    pub standstill_timeout_s: f64,
    /// Nominal wheel diameter of the fleet, m: the circumference coverage and
    /// the revolution frequency v/(πD) of flat impacts are computed from it.
    #[serde(default = "default_wheel_diameter")]
    pub nominal_wheel_diameter_m: f64,
    /// End the pass as soon as the axles the beacon's consist telegram
    /// announced, or the roster (`[[formation]]`) booked for the train it
    /// named, have crossed every crib (both the axle and the vehicle counts
    /// must agree), instead of waiting `pass_end_quiet_ms`. A site whose
    /// tags may under-announce a train, or whose roster may be wrong, sets
    /// this false.
    #[serde(default = "default_true")]
    pub close_on_consist: bool,
    /// A train closed on its booked formation (`[[formation]]`, no consist
    /// telegram) is closed only once it has run this far past its last
    /// axle: a vehicle coupled on that was not booked shows its first axle
    /// before that (the overhangs of two coupled vehicles, 4–5 m for
    /// commuter stock).
    #[serde(default = "default_formation_close_gap")]
    pub formation_close_gap_m: f64,
}

fn default_formation_close_gap() -> f64 {
    6.0
}

fn default_wheel_diameter() -> f64 {
    0.92
}

fn default_standstill() -> f64 {
    120.0
}

fn default_bogie_spacing() -> f64 {
    3.0
}
fn default_max_axle_gap() -> f64 {
    30.0
}

fn default_min_valid_speed() -> f64 {
    5.0
}
fn default_zero_tau() -> f64 {
    2.0
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawThresholds {
    /// Left/right wheel-load imbalance alarm, |L−R|/(L+R), percent.
    #[serde(default = "default_imbalance")]
    pub imbalance_percent: f64,
    /// Wheel-load alarm levels (advisory, maintenance, stop).
    #[serde(default = "default_wheel_load_levels")]
    pub wheel_load_kn: [f64; 3],
    /// Below this vertical load no derailment coefficient is formed.
    #[serde(default = "default_min_qp")]
    pub min_vertical_for_qp_kn: f64,
    /// Derailment coefficient levels (advisory, limit).
    #[serde(default = "default_qp_levels")]
    pub derailment_coefficient: [f64; 2],
    /// Wheel flange angle and friction for the Nadal limit.
    #[serde(default = "default_flange_angle")]
    pub flange_angle_deg: f64,
    #[serde(default = "default_friction")]
    pub flange_friction: f64,
    /// Axlebox temperature above ambient: warm (stop and inspect), critical.
    #[serde(default = "default_hot_box")]
    pub hot_box_above_ambient_k: [f64; 2],
    /// Same-axle left/right difference.
    #[serde(default = "default_hot_box_diff")]
    pub hot_box_differential_k: f64,
    /// A box this far above the median of its side of the train.
    #[serde(default = "default_hot_box_outlier")]
    pub hot_box_outlier_k: f64,
    /// Wheel impact peak load levels (advisory, maintenance, stop), kN.
    #[serde(default = "default_impact_levels")]
    pub impact_peak_kn: [f64; 3],
    /// A wheel flat is reported (advisory) from this dynamic ratio and impact increment.
    #[serde(default = "default_flat_ratio")]
    pub flat_dynamic_ratio: f64,
    #[serde(default = "default_flat_increment")]
    pub flat_impact_increment_kn: f64,
    /// Impact measures are not valid below this speed.
    #[serde(default = "default_flat_speed")]
    pub flat_min_speed_kmh: f64,
    /// Rail-accelerometer evidence of an impact: envelope of the band-passed
    /// acceleration, m/s², from which the wheel is flagged `accel_impact`
    /// (evidence beside the load channels' impact measures; no alarm by itself).
    #[serde(default = "default_flat_accel")]
    pub flat_rail_acceleration_mps2: f64,
    /// Which rule the derailment-coefficient limit alarm uses.
    #[serde(default)]
    pub qp_rule: QpRule,
    /// Japanese short-event rule: for events shorter than `qp_short_event_max_s`
    /// the limit is `qp_short_event_coefficient_s / duration`.
    #[serde(default = "default_qp_short_coefficient")]
    pub qp_short_event_coefficient_s: f64,
    #[serde(default = "default_qp_short_max")]
    pub qp_short_event_max_s: f64,
    /// EN 14363-style sliding mean: window length and step along the track.
    #[serde(default = "default_qp_window")]
    pub qp_sliding_window_m: f64,
    #[serde(default = "default_qp_step")]
    pub qp_sliding_step_m: f64,
    /// Unloading ratio levels (advisory, limit); 1.0 is wheel lift.
    #[serde(default = "default_unloading")]
    pub unloading_ratio: [f64; 2],
}

/// The rule the derailment-coefficient limit is judged by (the value each
/// rule produces is reported either way).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum QpRule {
    /// The quasi-static (flat-top) ratio against the base limit.
    QuasiStatic,
    /// The peak ratio against the Japanese limit: base, or 0.04 / t for
    /// events shorter than 0.05 s.
    #[default]
    JapanShortEvent,
    /// The highest sliding mean (EN 14363: 2 m at 0.5 m steps) against the base limit.
    En14363SlidingMean,
}

impl QpRule {
    pub fn name(self) -> &'static str {
        match self {
            QpRule::QuasiStatic => "quasi_static",
            QpRule::JapanShortEvent => "japan_short_event",
            QpRule::En14363SlidingMean => "en14363_sliding_mean",
        }
    }
}

fn default_flat_accel() -> f64 {
    40.0
}
fn default_qp_short_coefficient() -> f64 {
    0.04
}
fn default_qp_short_max() -> f64 {
    0.05
}
fn default_qp_window() -> f64 {
    2.0
}
fn default_qp_step() -> f64 {
    0.5
}
fn default_unloading() -> [f64; 2] {
    [0.6, 0.8]
}

fn default_qp_levels() -> [f64; 2] {
    [0.6, 0.8]
}
fn default_flange_angle() -> f64 {
    70.0
}
fn default_friction() -> f64 {
    0.3
}
fn default_hot_box() -> [f64; 2] {
    [94.4, 111.0]
}
fn default_hot_box_diff() -> f64 {
    52.8
}
fn default_hot_box_outlier() -> f64 {
    40.0
}
fn default_impact_levels() -> [f64; 3] {
    [200.0, 356.0, 400.0]
}
fn default_flat_ratio() -> f64 {
    1.4
}
fn default_flat_increment() -> f64 {
    25.0
}
fn default_flat_speed() -> f64 {
    10.0
}

fn default_min_qp() -> f64 {
    15.0
}

impl Default for RawThresholds {
    fn default() -> Self {
        RawThresholds {
            imbalance_percent: default_imbalance(),
            wheel_load_kn: default_wheel_load_levels(),
            min_vertical_for_qp_kn: default_min_qp(),
            derailment_coefficient: default_qp_levels(),
            flange_angle_deg: default_flange_angle(),
            flange_friction: default_friction(),
            hot_box_above_ambient_k: default_hot_box(),
            hot_box_differential_k: default_hot_box_diff(),
            hot_box_outlier_k: default_hot_box_outlier(),
            impact_peak_kn: default_impact_levels(),
            flat_dynamic_ratio: default_flat_ratio(),
            flat_impact_increment_kn: default_flat_increment(),
            flat_min_speed_kmh: default_flat_speed(),
            flat_rail_acceleration_mps2: default_flat_accel(),
            qp_rule: QpRule::default(),
            qp_short_event_coefficient_s: default_qp_short_coefficient(),
            qp_short_event_max_s: default_qp_short_max(),
            qp_sliding_window_m: default_qp_window(),
            qp_sliding_step_m: default_qp_step(),
            unloading_ratio: default_unloading(),
        }
    }
}

fn default_imbalance() -> f64 {
    10.0
}
fn default_wheel_load_levels() -> [f64; 3] {
    [150.0, 200.0, 350.0]
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawStorage {
    /// Directory holding the SQLite database (relative paths are relative to the
    /// configuration file's directory).
    pub data_dir: String,
    #[serde(default = "default_db_name")]
    pub database_file: String,
    /// Passes older than this are deleted (never one still waiting for uplink).
    #[serde(default = "default_retention")]
    pub retention_days: u32,
    /// Size limit of the database's live pages; above it the oldest pass
    /// traces, then the oldest passes, are deleted (never one still waiting
    /// for uplink).
    #[serde(default = "default_max_database_mb")]
    pub max_database_mb: u64,
    /// How often retention runs.
    #[serde(default = "default_retention_interval_s")]
    pub retention_interval_s: u64,
    /// Seconds of samples storage keeps in memory for raw windows and pass traces.
    #[serde(default = "default_sample_ring_s")]
    pub sample_ring_s: f64,
    /// Longest raw window kept for one alarmed wheel (a slow train's wheel
    /// takes long to cross the site).
    #[serde(default = "default_raw_window_max_s")]
    pub raw_window_max_s: f64,
    /// Points (min/max bins) per channel of the decimated bridge trace stored
    /// with every pass for plots; 0 stores none.
    #[serde(default = "default_pass_trace_points")]
    pub pass_trace_points: u32,
    /// Results (and their raw windows) storage holds in memory while the
    /// database refuses writes (disk full); beyond it storage stops taking
    /// results and the lossless edges push back.
    #[serde(default = "default_max_queued_mb")]
    pub max_queued_mb: u64,
}

fn default_db_name() -> String {
    "wayside.db".into()
}
fn default_retention() -> u32 {
    365
}
fn default_max_database_mb() -> u64 {
    4096
}
fn default_retention_interval_s() -> u64 {
    600
}
fn default_sample_ring_s() -> f64 {
    120.0
}
fn default_raw_window_max_s() -> f64 {
    10.0
}
fn default_pass_trace_points() -> u32 {
    1500
}
fn default_max_queued_mb() -> u64 {
    256
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawUplink {
    /// `mqtt://HOST:PORT`, or `mqtts://HOST:PORT` for TLS (needs `ca_file`).
    pub broker: String,
    #[serde(default = "default_topic_prefix")]
    pub topic_prefix: String,
    #[serde(default)]
    pub client_id: Option<String>,
    #[serde(default = "default_keep_alive")]
    pub keep_alive_s: u64,
    #[serde(default = "default_inflight")]
    pub max_inflight: u16,
    /// File with `username = ...` and `password = ...`, outside the site config.
    #[serde(default)]
    pub credentials_file: Option<String>,
    /// PEM file of the certificate authorities that sign the broker's
    /// certificate; required for an `mqtts://` broker.
    #[serde(default)]
    pub ca_file: Option<String>,
    /// PEM client certificate (chain) for brokers that authenticate clients
    /// by certificate; needs `client_key_file`.
    #[serde(default)]
    pub client_cert_file: Option<String>,
    /// PEM private key (PKCS#8, PKCS#1 or SEC1) of `client_cert_file`.
    #[serde(default)]
    pub client_key_file: Option<String>,
    /// First wait before reconnecting to an unreachable broker; doubled on
    /// every failure (with random jitter of ±25 %) up to `reconnect_max_ms`.
    #[serde(default = "default_reconnect_min")]
    pub reconnect_min_ms: u64,
    #[serde(default = "default_reconnect_max")]
    pub reconnect_max_ms: u64,
    /// A connection whose oldest unacknowledged message has waited this long
    /// is dropped and made again (everything unacknowledged is sent again).
    #[serde(default = "default_ack_timeout")]
    pub ack_timeout_s: u64,
}

fn default_topic_prefix() -> String {
    "wayside".into()
}
fn default_keep_alive() -> u64 {
    30
}
fn default_inflight() -> u16 {
    32
}
fn default_reconnect_min() -> u64 {
    500
}
fn default_reconnect_max() -> u64 {
    60_000
}
fn default_ack_timeout() -> u64 {
    30
}

// ---------------------------------------------------------------------------
// Validated runtime types
// ---------------------------------------------------------------------------

/// What a channel measures. Its calibrated output unit follows from the kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ChannelKind {
    /// Rail-web shear bridge wired across one sleeper crib (kN).
    VerticalBridge,
    /// Rail-foot lateral bridge (kN).
    LateralBridge,
    /// Rail accelerometer (m/s²).
    RailAccelerometer,
    /// Axlebox infrared scanner (°C).
    AxleboxScanner,
    /// Ambient air temperature (°C).
    AmbientTemperature,
    /// Direction-sensing wheel sensor and its evaluator, outside the site:
    /// the net count of axles that have crossed it towards increasing
    /// position (a wrapping 16-bit count). Placed farther from the cribs
    /// than the longest axle gap in a train, it tells the detector when a
    /// train's last axle has reached the site.
    AxleCounter,
    /// Train beacon reader (events, not samples).
    Beacon,
}

impl ChannelKind {
    /// An instrument whose samples show the wheels on the site (what an
    /// alarm's raw window keeps, and what the site's extent is made of):
    /// not the beacon reader, the air temperature, or the approach axle
    /// counters out on the approaches.
    pub fn on_site(self) -> bool {
        !matches!(
            self,
            ChannelKind::Beacon | ChannelKind::AmbientTemperature | ChannelKind::AxleCounter
        )
    }

    pub const ALL: [ChannelKind; 7] = [
        ChannelKind::VerticalBridge,
        ChannelKind::LateralBridge,
        ChannelKind::RailAccelerometer,
        ChannelKind::AxleboxScanner,
        ChannelKind::AmbientTemperature,
        ChannelKind::AxleCounter,
        ChannelKind::Beacon,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            ChannelKind::VerticalBridge => "vertical_bridge",
            ChannelKind::LateralBridge => "lateral_bridge",
            ChannelKind::RailAccelerometer => "rail_accelerometer",
            ChannelKind::AxleboxScanner => "axlebox_scanner",
            ChannelKind::AmbientTemperature => "ambient_temperature",
            ChannelKind::AxleCounter => "axle_counter",
            ChannelKind::Beacon => "beacon",
        }
    }

    fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.as_str() == s)
    }

    /// Unit of the calibrated value.
    pub fn unit(self) -> &'static str {
        match self {
            ChannelKind::VerticalBridge | ChannelKind::LateralBridge => "kN",
            ChannelKind::RailAccelerometer => "m/s^2",
            ChannelKind::AxleboxScanner | ChannelKind::AmbientTemperature => "degC",
            ChannelKind::AxleCounter => "axles",
            ChannelKind::Beacon => "",
        }
    }

    fn needs_rail(self) -> bool {
        matches!(
            self,
            ChannelKind::VerticalBridge
                | ChannelKind::LateralBridge
                | ChannelKind::RailAccelerometer
                | ChannelKind::AxleboxScanner
                | ChannelKind::AxleCounter
        )
    }
}

impl fmt::Display for ChannelKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Direction of travel relative to the track's position axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TravelDirection {
    Increasing,
    Decreasing,
}

impl TravelDirection {
    pub fn as_str(self) -> &'static str {
        match self {
            TravelDirection::Increasing => "increasing",
            TravelDirection::Decreasing => "decreasing",
        }
    }
    pub fn sign(self) -> f64 {
        match self {
            TravelDirection::Increasing => 1.0,
            TravelDirection::Decreasing => -1.0,
        }
    }
}

/// Linear calibration: `value = gain × (signal − zero)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    pub gain: f64,
    pub zero: f64,
}

impl Calibration {
    pub const IDENTITY: Calibration = Calibration {
        gain: 1.0,
        zero: 0.0,
    };
    pub fn apply(&self, signal: f64) -> f64 {
        self.gain * (signal - self.zero)
    }
    /// The signal that calibrates to `value` (used by the simulator).
    pub fn invert(&self, value: f64) -> f64 {
        value / self.gain + self.zero
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Site {
    pub id: String,
    pub name: String,
    pub line: String,
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    pub chainage_km: Option<f64>,
    pub rail_a: String,
    pub rail_b: String,
    pub rail_a_left_when: TravelDirection,
}

impl Site {
    /// The rail under the vehicle's left wheels for a direction of travel.
    pub fn left_rail(&self, direction: TravelDirection) -> Rail {
        if direction == self.rail_a_left_when {
            Rail::A
        } else {
            Rail::B
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Track {
    pub rail_profile: String,
    pub sleeper_spacing_m: f64,
    pub gauge_m: f64,
    pub sleeper_origin_m: f64,
    pub pad_stiffness_mn_m: f64,
    pub ballast_stiffness_mn_m: f64,
    pub lateral_fastening_stiffness_mn_m: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Bus {
    pub name: String,
    pub interface: String,
    pub bitrate_bps: u32,
    pub fd: bool,
    pub data_bitrate_bps: Option<u32>,
    pub max_load_fraction: f64,
    pub silence_fault_ms: u64,
}

/// Paths of the IIO subsystem.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IioPaths {
    pub sysfs_root: PathBuf,
    pub dev_root: PathBuf,
}

/// A configured IIO ADC.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IioDevice {
    pub name: String,
    /// The kernel's `name` attribute or `iio:deviceN` directory.
    pub device: String,
    pub sample_rate_hz: f64,
    pub buffer_scans: u32,
    pub configure: bool,
    pub silence_fault_ms: u64,
}

/// Where an IIO channel's samples come from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct IioInput {
    /// Index into [`SiteConfig::iio_devices`].
    pub device: usize,
    /// Scan element name (`voltage0`).
    pub channel: String,
}

/// One configured measuring channel.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Channel {
    pub index: ChannelIndex,
    pub id: String,
    pub kind: ChannelKind,
    /// Index into [`SiteConfig::buses`] (meaningless for an IIO channel).
    pub bus: usize,
    pub message: String,
    pub signal: Option<String>,
    pub rail: Option<Rail>,
    pub position_m: Option<f64>,
    pub sample_rate_hz: f64,
    pub crib_length_m: Option<f64>,
    pub calibration: Calibration,
    /// Beacon only: the consist telegram's DBC message.
    pub consist_message: Option<String>,
    /// Read from an IIO device (then `bus` and `message` mean nothing).
    pub iio: Option<IioInput>,
}

/// A measuring station: all vertical crib bridges at one track position.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Station {
    pub position_m: f64,
    pub channels: Vec<ChannelIndex>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Detection {
    pub standstill_timeout_s: f64,
    pub nominal_wheel_diameter_m: f64,
    pub bogie_max_axle_spacing_m: f64,
    pub max_axle_gap_m: f64,
    pub wheel_on_kn: f64,
    pub wheel_off_kn: f64,
    pub pass_end_quiet_ms: u64,
    pub beacon_window_s: f64,
    pub min_valid_speed_kmh: f64,
    pub zero_tracking_tau_s: f64,
    pub close_on_consist: bool,
    pub formation_close_gap_m: f64,
}

/// A booked formation: the trains of `operator` with these numbers (and
/// suffix letter, 0 for any) run with `vehicles` vehicles and `axles` axles.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Formation {
    pub operator: u8,
    pub train_numbers: Vec<u32>,
    pub suffix: u8,
    pub vehicles: u8,
    pub axles: u16,
}

/// The booking of a train the beacon named (`suffix` 0 when it sent none):
/// the one for its own suffix letter, else one for any suffix.
pub fn booking(
    formations: &[Formation],
    operator: u8,
    train_number: u32,
    suffix: u8,
) -> Option<&Formation> {
    let books = |f: &&Formation, s: u8| {
        f.operator == operator && f.suffix == s && f.train_numbers.contains(&train_number)
    };
    let own = formations.iter().find(|f| suffix != 0 && books(f, suffix));
    own.or_else(|| formations.iter().find(|f| books(f, 0)))
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Thresholds {
    pub imbalance_percent: f64,
    pub wheel_load_kn: [f64; 3],
    pub min_vertical_for_qp_kn: f64,
    pub derailment_coefficient: [f64; 2],
    pub flange_angle_deg: f64,
    pub flange_friction: f64,
    pub hot_box_above_ambient_k: [f64; 2],
    pub hot_box_differential_k: f64,
    pub hot_box_outlier_k: f64,
    pub impact_peak_kn: [f64; 3],
    pub flat_dynamic_ratio: f64,
    pub flat_impact_increment_kn: f64,
    pub flat_min_speed_kmh: f64,
    pub flat_rail_acceleration_mps2: f64,
    pub qp_rule: QpRule,
    pub qp_short_event_coefficient_s: f64,
    pub qp_short_event_max_s: f64,
    pub qp_sliding_window_m: f64,
    pub qp_sliding_step_m: f64,
    pub unloading_ratio: [f64; 2],
}

impl Thresholds {
    /// Nadal's limit for flange climbing: (tan α − μ) / (1 + μ tan α).
    pub fn nadal_limit(&self) -> f64 {
        let t = self.flange_angle_deg.to_radians().tan();
        (t - self.flange_friction) / (1.0 + self.flange_friction * t)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Storage {
    pub data_dir: PathBuf,
    pub database_file: String,
    pub retention_days: u32,
    pub max_database_bytes: u64,
    pub retention_interval_s: u64,
    pub sample_ring_s: f64,
    pub raw_window_max_s: f64,
    pub pass_trace_points: u32,
    pub max_queued_bytes: u64,
}

impl Storage {
    pub fn database_path(&self) -> PathBuf {
        self.data_dir.join(&self.database_file)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Uplink {
    pub host: String,
    pub port: u16,
    /// The broker is `mqtts://` (TLS with `ca_file`).
    pub tls: bool,
    pub topic_prefix: String,
    pub client_id: Option<String>,
    pub keep_alive_s: u64,
    pub max_inflight: u16,
    pub credentials_file: Option<PathBuf>,
    pub ca_file: Option<PathBuf>,
    pub client_cert_file: Option<PathBuf>,
    pub client_key_file: Option<PathBuf>,
    pub reconnect_min_ms: u64,
    pub reconnect_max_ms: u64,
    pub ack_timeout_s: u64,
}

impl Uplink {
    /// `wayside/<site>/<kind>` with the configured prefix.
    pub fn topic(&self, site_id: &str, kind: &str) -> String {
        format!("{}/{site_id}/{kind}", self.topic_prefix)
    }
}

/// The validated site configuration every stage runs from.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SiteConfig {
    pub site: Site,
    pub track: Track,
    pub dbc_file: PathBuf,
    pub buses: Vec<Bus>,
    pub iio: IioPaths,
    pub iio_devices: Vec<IioDevice>,
    pub channels: Vec<Channel>,
    /// Vertical-bridge stations ordered by increasing position.
    pub stations: Vec<Station>,
    pub detection: Detection,
    pub thresholds: Thresholds,
    pub storage: Storage,
    pub uplink: Uplink,
    pub crosstalk: RawCrosstalk,
    /// The booked formations, in the order written.
    pub formations: Vec<Formation>,
}

/// One problem found in a configuration: the dotted key and what is wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigProblem {
    pub key: String,
    pub problem: String,
}

impl fmt::Display for ConfigProblem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "key `{}`: {}", self.key, self.problem)
    }
}

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// The text is not valid TOML or does not have the expected shape
    /// (the message names the key and line).
    #[error("{0}")]
    Parse(#[from] toml::de::Error),
    /// The file parsed but its values are inconsistent.
    #[error("{}", format_problems(.0))]
    Invalid(Vec<ConfigProblem>),
}

impl ConfigError {
    /// The individual problems (one for a parse error, whose key is in the text).
    pub fn problems(&self) -> Vec<ConfigProblem> {
        match self {
            ConfigError::Parse(e) => vec![ConfigProblem {
                key: String::new(),
                problem: e.to_string(),
            }],
            ConfigError::Invalid(p) => p.clone(),
        }
    }
}

fn format_problems(problems: &[ConfigProblem]) -> String {
    let lines: Vec<String> = problems.iter().map(|p| p.to_string()).collect();
    format!(
        "{} problem(s) in the configuration:\n  {}",
        problems.len(),
        lines.join("\n  ")
    )
}

struct Problems(Vec<ConfigProblem>);

impl Problems {
    fn push(&mut self, key: impl Into<String>, problem: impl Into<String>) {
        self.0.push(ConfigProblem {
            key: key.into(),
            problem: problem.into(),
        });
    }
    fn positive(&mut self, key: &str, v: f64) {
        if !(v.is_finite() && v > 0.0) {
            self.push(key, format!("must be a positive number, got {v}"));
        }
    }
    fn finite(&mut self, key: &str, v: f64) {
        if !v.is_finite() {
            self.push(key, format!("must be a finite number, got {v}"));
        }
    }
}

fn valid_identifier(s: &str) -> bool {
    !s.is_empty()
        && s.len() <= 64
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

fn parse_direction(s: &str) -> Option<TravelDirection> {
    match s {
        "increasing" => Some(TravelDirection::Increasing),
        "decreasing" => Some(TravelDirection::Decreasing),
        _ => None,
    }
}

impl RawSiteConfig {
    /// The `[[formation]]` tables; a train number may be booked once (per
    /// operator and suffix).
    fn validate_formations(&self, p: &mut Problems) -> Vec<Formation> {
        let mut out: Vec<Formation> = Vec::new();
        let mut seen: std::collections::HashMap<(u8, u32, u8), usize> =
            std::collections::HashMap::new();
        for (i, f) in self.formations.iter().enumerate() {
            let key = |k: &str| format!("formation[{i}].{k}");
            let suffix = match f.suffix.as_deref() {
                None => 0,
                Some(s) if s.len() == 1 && s.as_bytes()[0].is_ascii_uppercase() => s.as_bytes()[0],
                Some(s) => {
                    p.push(key("suffix"), format!("must be one letter A-Z, got {s:?}"));
                    0
                }
            };
            if f.train_numbers.is_empty() {
                p.push(key("train_numbers"), "must name at least one train number");
            }
            if f.vehicles == 0 {
                p.push(key("vehicles"), "must be at least 1");
            }
            if f.axles < 2 * u16::from(f.vehicles) {
                p.push(
                    key("axles"),
                    format!(
                        "{} axles for {} vehicles: a vehicle has at least two",
                        f.axles, f.vehicles
                    ),
                );
            }
            for &n in &f.train_numbers {
                match seen.insert((f.operator, n, suffix), i) {
                    Some(j) if j == i => {
                        p.push(key("train_numbers"), format!("lists train {n} twice"))
                    }
                    Some(j) => p.push(
                        key("train_numbers"),
                        format!(
                            "train {n} of operator {} is already booked in formation[{j}]",
                            f.operator
                        ),
                    ),
                    None => {}
                }
            }
            out.push(Formation {
                operator: f.operator,
                train_numbers: f.train_numbers.clone(),
                suffix,
                vehicles: f.vehicles,
                axles: f.axles,
            });
        }
        out
    }
}

/// Splits `mqtt://host:port` into host and port.
pub fn parse_broker_url(url: &str) -> Result<(String, u16), String> {
    parse_broker(url).map(|b| (b.host, b.port))
}

/// A broker address: `mqtt://HOST[:PORT]` (default 1883) or
/// `mqtts://HOST[:PORT]` (TLS, default 8883).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BrokerAddress {
    pub host: String,
    pub port: u16,
    pub tls: bool,
}

/// Parses a broker URL (`mqtt://`, `tcp://`, `mqtts://` or `ssl://`).
pub fn parse_broker(url: &str) -> Result<BrokerAddress, String> {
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
        return Err(format!(
            "expected mqtt://HOST:PORT or mqtts://HOST:PORT, got {url:?}"
        ));
    };
    let (host, port) = match rest.rsplit_once(':') {
        Some((h, p)) if !h.ends_with(':') => (
            h,
            p.parse::<u16>()
                .map_err(|_| format!("bad port {p:?} in {url:?}"))?,
        ),
        _ => (rest, if tls { 8883 } else { 1883 }),
    };
    if host.is_empty() {
        return Err(format!("no host in {url:?}"));
    }
    Ok(BrokerAddress {
        host: host.trim_matches(['[', ']']).to_string(),
        port,
        tls,
    })
}

impl SiteConfig {
    /// Parses and validates a configuration. `base_dir` resolves relative paths
    /// (normally the configuration file's directory).
    pub fn from_toml_str(text: &str, base_dir: &Path) -> Result<SiteConfig, ConfigError> {
        let raw: RawSiteConfig = toml::from_str(text)?;
        raw.validate(base_dir)
    }

    /// The channel with a given index.
    pub fn channel(&self, index: ChannelIndex) -> Option<&Channel> {
        self.channels.get(index.get() as usize)
    }

    /// Channels of one kind.
    pub fn channels_of(&self, kind: ChannelKind) -> impl Iterator<Item = &Channel> {
        self.channels.iter().filter(move |c| c.kind == kind)
    }

    /// Where the instruments on the site are ([`ChannelKind::on_site`]), m.
    pub fn instrument_positions(&self) -> impl Iterator<Item = f64> + '_ {
        self.channels
            .iter()
            .filter(|c| c.kind.on_site())
            .filter_map(|c| c.position_m)
    }

    /// The extent of the instrumented track (first and last instrument on
    /// the site), m.
    pub fn instrument_extent_m(&self) -> Option<(f64, f64)> {
        self.instrument_positions().fold(None, |acc, x| match acc {
            None => Some((x, x)),
            Some((a, b)) => Some((a.min(x), b.max(x))),
        })
    }

    /// How far an approach axle counter at `position_m` stands from the
    /// nearest end station of the site, m.
    pub fn counter_distance_m(&self, position_m: f64) -> f64 {
        match (self.stations.first(), self.stations.last()) {
            (Some(lo), Some(hi)) => (lo.position_m - position_m).max(position_m - hi.position_m),
            _ => 0.0,
        }
    }

    /// How long an approach axle counter's section must be still before
    /// the detector counts it (taken as empty; it is trusted once a train
    /// has shown the count right): the time a train at the lowest valid
    /// speed takes from the counter to the site, plus the quiet time.
    pub fn counter_trust_s(&self, position_m: f64) -> f64 {
        let d = &self.detection;
        self.counter_distance_m(position_m)
            / crate::units::kmh_to_mps(d.min_valid_speed_kmh).max(0.1)
            + d.pass_end_quiet_ms as f64 * 1e-3
    }

    /// The beacon channel, if the site has a beacon reader.
    pub fn beacon(&self) -> Option<&Channel> {
        self.channels_of(ChannelKind::Beacon).next()
    }

    /// Rewrites the storage directory (CLI `--data-dir`).
    pub fn override_data_dir(&mut self, dir: PathBuf) {
        self.storage.data_dir = dir;
    }

    /// Rewrites the broker (CLI `--broker`).
    pub fn override_broker(&mut self, url: &str) -> Result<(), String> {
        let b = parse_broker(url)?;
        if b.tls && self.uplink.ca_file.is_none() {
            return Err(format!(
                "{url}: an mqtts:// broker needs uplink.ca_file in the site configuration"
            ));
        }
        self.uplink.host = b.host;
        self.uplink.port = b.port;
        self.uplink.tls = b.tls;
        Ok(())
    }
}

impl RawSiteConfig {
    /// Checks every value and builds the runtime configuration.
    pub fn validate(&self, base_dir: &Path) -> Result<SiteConfig, ConfigError> {
        let mut p = Problems(Vec::new());

        if self.config_version != CONFIG_VERSION {
            p.push(
                "config_version",
                format!(
                    "this build reads version {CONFIG_VERSION}, the file says {}",
                    self.config_version
                ),
            );
        }

        // site
        let s = &self.site;
        if !valid_identifier(&s.id) {
            p.push(
                "site.id",
                format!(
                    "must be 1–64 characters of A–Z, a–z, 0–9, '-' or '_' (it is used in MQTT topics), got {:?}",
                    s.id
                ),
            );
        }
        if !(-90.0..=90.0).contains(&s.latitude_deg) {
            p.push("site.latitude_deg", "must be within -90..90");
        }
        if !(-180.0..=180.0).contains(&s.longitude_deg) {
            p.push("site.longitude_deg", "must be within -180..180");
        }
        let rail_a_left_when = parse_direction(&s.rail_a_left_when).unwrap_or_else(|| {
            p.push(
                "site.rail_a_left_when",
                format!(
                    "expected \"increasing\" or \"decreasing\", got {:?}",
                    s.rail_a_left_when
                ),
            );
            TravelDirection::Increasing
        });

        // track
        p.positive("track.sleeper_spacing_m", self.track.sleeper_spacing_m);
        p.positive("track.gauge_m", self.track.gauge_m);
        p.finite("track.sleeper_origin_m", self.track.sleeper_origin_m);
        p.positive("track.pad_stiffness_mn_m", self.track.pad_stiffness_mn_m);
        p.positive(
            "track.ballast_stiffness_mn_m",
            self.track.ballast_stiffness_mn_m,
        );
        p.positive(
            "track.lateral_fastening_stiffness_mn_m",
            self.track.lateral_fastening_stiffness_mn_m,
        );
        if !["60E1", "50N", "JIS50N"].contains(&self.track.rail_profile.as_str()) {
            p.push(
                "track.rail_profile",
                format!(
                    "unknown rail profile {:?}; known: 60E1, 50N",
                    self.track.rail_profile
                ),
            );
        }

        // buses
        let mut bus_index = BTreeMap::new();
        let mut buses = Vec::new();
        for (i, b) in self.buses.iter().enumerate() {
            let key = |f: &str| format!("bus[{i}].{f}");
            if !valid_identifier(&b.name) {
                p.push(key("name"), format!("invalid bus name {:?}", b.name));
            }
            if bus_index.insert(b.name.clone(), i).is_some() {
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
        // IIO devices
        let mut iio_index = BTreeMap::new();
        let mut iio_devices = Vec::new();
        for (i, d) in self.iio_devices.iter().enumerate() {
            let key = |f: &str| format!("iio_device[{i}].{f}");
            if !valid_identifier(&d.name) {
                p.push(key("name"), format!("invalid device name {:?}", d.name));
            }
            if iio_index.insert(d.name.clone(), i).is_some() {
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
            if !(d.sample_rate_hz.is_finite() && d.sample_rate_hz > 0.0 && d.sample_rate_hz <= 1e6)
            {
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
            iio_devices.push(IioDevice {
                name: d.name.clone(),
                device: d.device.clone(),
                sample_rate_hz: d.sample_rate_hz,
                buffer_scans,
                configure: d.configure,
                silence_fault_ms: d.silence_fault_ms,
            });
        }
        if self.buses.is_empty() && self.iio_devices.is_empty() {
            p.push(
                "bus",
                "at least one [[bus]] (or [[iio_device]]) is required",
            );
        }
        let mut iio_channels: BTreeMap<(usize, String), usize> = BTreeMap::new();
        let mut iio_columns: BTreeMap<usize, usize> = BTreeMap::new();

        // channels
        if self.channels.len() > MAX_SITE_CHANNELS {
            p.push(
                "channel",
                format!(
                    "{} channels configured, at most {MAX_SITE_CHANNELS} are supported",
                    self.channels.len()
                ),
            );
        }
        let mut ids = BTreeSet::new();
        let mut channels = Vec::new();
        let mut message_rates: BTreeMap<(usize, String), (f64, usize)> = BTreeMap::new();
        for (i, c) in self.channels.iter().enumerate() {
            let key = |f: &str| format!("channel[{i}].{f}");
            if !valid_identifier(&c.id) {
                p.push(key("id"), format!("invalid channel id {:?}", c.id));
            }
            if !ids.insert(c.id.clone()) {
                p.push(key("id"), format!("channel id {:?} is used twice", c.id));
            }
            let kind = ChannelKind::parse(&c.kind).unwrap_or_else(|| {
                let all: Vec<&str> = ChannelKind::ALL.iter().map(|k| k.as_str()).collect();
                p.push(
                    key("kind"),
                    format!(
                        "unknown kind {:?}; expected one of {}",
                        c.kind,
                        all.join(", ")
                    ),
                );
                ChannelKind::AmbientTemperature
            });
            let iio = match &c.iio {
                Some(io) => {
                    if !c.bus.is_empty() || !c.message.is_empty() || c.signal.is_some() {
                        p.push(
                            key("iio"),
                            "an IIO channel has no bus, message or signal; give either `iio` or `bus`/`message`/`signal`",
                        );
                    }
                    if kind == ChannelKind::Beacon {
                        p.push(
                            key("iio"),
                            "a beacon reader is a CAN device, not an IIO channel",
                        );
                    }
                    if io.channel.is_empty()
                        || io.channel.len() > 64
                        || !io
                            .channel
                            .chars()
                            .all(|ch| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_')
                    {
                        p.push(
                            key("iio.channel"),
                            format!(
                                "must be a scan element name such as \"voltage0\", got {:?}",
                                io.channel
                            ),
                        );
                    }
                    match iio_index.get(&io.device) {
                        Some(&d) => {
                            if let Some(first) = iio_channels.insert((d, io.channel.clone()), i) {
                                p.push(
                                    key("iio.channel"),
                                    format!(
                                        "{}/{} is already read by channel[{first}]",
                                        io.device, io.channel
                                    ),
                                );
                            }
                            let n = iio_columns.entry(d).or_insert(0);
                            *n += 1;
                            if *n == crate::payload::MAX_BLOCK_CHANNELS + 1 {
                                p.push(
                                    key("iio.device"),
                                    format!(
                                        "IIO device {:?} has more than {} channels",
                                        io.device,
                                        crate::payload::MAX_BLOCK_CHANNELS
                                    ),
                                );
                            }
                            Some(IioInput {
                                device: d,
                                channel: io.channel.clone(),
                            })
                        }
                        None => {
                            p.push(
                                key("iio.device"),
                                format!("no [[iio_device]] named {:?}", io.device),
                            );
                            None
                        }
                    }
                }
                None => None,
            };
            let bus = if c.iio.is_some() {
                0
            } else {
                match bus_index.get(&c.bus) {
                    Some(&b) => b,
                    None => {
                        p.push(key("bus"), format!("no [[bus]] named {:?}", c.bus));
                        0
                    }
                }
            };
            if c.iio.is_none() && c.message.is_empty() {
                p.push(key("message"), "must name a DBC message");
            }
            let signal = match (&c.signal, kind) {
                (Some(_), ChannelKind::Beacon) => {
                    p.push(
                        key("signal"),
                        "a beacon uses the fixed signals of its message; leave `signal` out",
                    );
                    None
                }
                (None, ChannelKind::Beacon) => None,
                (None, _) if c.iio.is_some() => None,
                (None, _) => {
                    p.push(key("signal"), "required for this kind of channel");
                    None
                }
                (Some(s), _) => Some(s.clone()),
            };
            let rail = match (&c.rail, kind.needs_rail()) {
                (Some(r), true) => Some(match r.as_str() {
                    "A" => Rail::A,
                    "B" => Rail::B,
                    other => {
                        p.push(
                            key("rail"),
                            format!("expected \"A\" or \"B\", got {other:?}"),
                        );
                        Rail::A
                    }
                }),
                (None, true) => {
                    p.push(key("rail"), format!("required for a {kind} channel"));
                    None
                }
                (Some(_), false) => {
                    p.push(key("rail"), format!("a {kind} channel has no rail"));
                    None
                }
                (None, false) => None,
            };
            let position_m = match (c.position_m, kind.needs_rail()) {
                (Some(x), true) => {
                    p.finite(&key("position_m"), x);
                    Some(x)
                }
                (None, true) => {
                    p.push(key("position_m"), format!("required for a {kind} channel"));
                    None
                }
                (x, false) => x,
            };
            let device_rate = iio.as_ref().map(|io| iio_devices[io.device].sample_rate_hz);
            let sample_rate_hz = match (c.sample_rate_hz, kind) {
                (Some(r), _) if device_rate.is_some_and(|d| d != r) => {
                    p.push(
                        key("sample_rate_hz"),
                        format!(
                            "an IIO channel samples at its device's rate ({} Hz), got {r}",
                            device_rate.unwrap_or_default()
                        ),
                    );
                    r
                }
                (None, _) if device_rate.is_some() => device_rate.unwrap_or_default(),
                (None, ChannelKind::Beacon) => 0.0,
                (Some(_), ChannelKind::Beacon) => {
                    p.push(key("sample_rate_hz"), "a beacon sends events, not samples");
                    0.0
                }
                (Some(r), _) => {
                    if !(r.is_finite() && r > 0.0 && r <= 20_000.0) {
                        p.push(
                            key("sample_rate_hz"),
                            format!("must be within (0, 20000], got {r}"),
                        );
                    }
                    r
                }
                (None, _) => {
                    p.push(key("sample_rate_hz"), "required for a sampled channel");
                    1.0
                }
            };
            if kind != ChannelKind::Beacon && c.iio.is_none() {
                match message_rates.get(&(bus, c.message.clone())) {
                    Some(&(rate, first)) if rate != sample_rate_hz => p.push(
                        key("sample_rate_hz"),
                        format!(
                            "message {:?} is also used by channel[{first}] at {rate} Hz; one message has one rate",
                            c.message
                        ),
                    ),
                    Some(_) => {}
                    None => {
                        message_rates.insert((bus, c.message.clone()), (sample_rate_hz, i));
                    }
                }
            }
            let crib_length_m = match (c.crib_length_m, kind) {
                (Some(l), ChannelKind::VerticalBridge | ChannelKind::LateralBridge) => {
                    let spacing = self.track.sleeper_spacing_m;
                    if !(l > 0.05 && l < spacing) {
                        p.push(
                            key("crib_length_m"),
                            format!(
                                "must be between 0.05 m and the sleeper spacing ({spacing} m), got {l}"
                            ),
                        );
                    } else if let Some(x) = position_m {
                        // Both gauge stations must lie in one crib: no sleeper between them.
                        let o = self.track.sleeper_origin_m;
                        let first = ((x - l / 2.0 - o) / spacing).floor();
                        let last = ((x + l / 2.0 - o) / spacing).floor();
                        if first != last {
                            p.push(
                                key("position_m"),
                                format!(
                                    "the crib {:.3}–{:.3} m straddles a sleeper (sleepers every {spacing} m from {o} m)",
                                    x - l / 2.0,
                                    x + l / 2.0
                                ),
                            );
                        }
                    }
                    Some(l)
                }
                (None, ChannelKind::VerticalBridge | ChannelKind::LateralBridge) => {
                    p.push(
                        key("crib_length_m"),
                        format!("required for a {kind} channel"),
                    );
                    None
                }
                (Some(_), _) => {
                    p.push(key("crib_length_m"), "only bridge channels have a crib");
                    None
                }
                (None, _) => None,
            };
            let calibration = match (c.calibration, kind) {
                (_, ChannelKind::Beacon) => Calibration::IDENTITY,
                (Some(cal), _) => {
                    if !(cal.gain.is_finite() && cal.gain != 0.0) {
                        p.push(key("calibration.gain"), "must be finite and non-zero");
                    }
                    p.finite(&key("calibration.zero"), cal.zero);
                    Calibration {
                        gain: cal.gain,
                        zero: cal.zero,
                    }
                }
                (None, _) => {
                    p.push(
                        key("calibration"),
                        "required: [channel.calibration] gain = ..., zero = ...",
                    );
                    Calibration::IDENTITY
                }
            };
            if c.consist_message.is_some() && kind != ChannelKind::Beacon {
                p.push(
                    key("consist_message"),
                    "only a beacon channel has a consist telegram",
                );
            }
            channels.push(Channel {
                consist_message: c
                    .consist_message
                    .clone()
                    .filter(|_| kind == ChannelKind::Beacon),
                index: ChannelIndex::new(i as u16),
                id: c.id.clone(),
                kind,
                bus,
                message: c.message.clone(),
                signal,
                rail,
                position_m,
                sample_rate_hz,
                crib_length_m,
                calibration,
                iio,
            });
        }
        for (i, d) in self.iio_devices.iter().enumerate() {
            if !iio_columns.contains_key(&i) {
                p.push(
                    format!("iio_device[{i}]"),
                    format!("no channel reads IIO device {:?}", d.name),
                );
            }
        }
        if channels
            .iter()
            .filter(|c| c.kind == ChannelKind::Beacon)
            .count()
            > 1
        {
            p.push("channel", "at most one beacon channel is supported");
        }

        // stations: vertical bridges grouped by position
        let mut stations: Vec<Station> = Vec::new();
        for c in channels
            .iter()
            .filter(|c| c.kind == ChannelKind::VerticalBridge)
        {
            let Some(x) = c.position_m else { continue };
            match stations
                .iter_mut()
                .find(|s| (s.position_m - x).abs() < 0.05)
            {
                Some(s) => s.channels.push(c.index),
                None => stations.push(Station {
                    position_m: x,
                    channels: vec![c.index],
                }),
            }
        }
        stations.sort_by(|a, b| a.position_m.total_cmp(&b.position_m));
        if stations.len() < 2 {
            p.push(
                "channel",
                "at least two vertical_bridge stations (distinct position_m) are needed to measure speed",
            );
        }
        if stations.len() > crate::payload::MAX_STATIONS {
            p.push(
                "channel",
                format!(
                    "{} vertical bridge stations, at most {} are supported",
                    stations.len(),
                    crate::payload::MAX_STATIONS
                ),
            );
        }

        // Approach axle counters: a train's end is known from one only if no
        // axle of the same train can be between it and the cribs when the
        // last axle has reached them.
        if let (Some(lo), Some(hi)) = (stations.first(), stations.last()) {
            let gap = self.detection.max_axle_gap_m;
            for c in channels
                .iter()
                .filter(|c| c.kind == ChannelKind::AxleCounter)
            {
                let Some(x) = c.position_m else { continue };
                let key = format!("channel[{}].position_m", c.index.as_usize());
                if x > lo.position_m && x < hi.position_m {
                    p.push(
                        key,
                        format!(
                            "an axle counter at {x} m lies between the cribs ({} to {} m); it belongs outside the site",
                            lo.position_m, hi.position_m
                        ),
                    );
                } else {
                    let distance = (x - lo.position_m).abs().min((x - hi.position_m).abs());
                    if distance <= gap {
                        p.push(
                            key,
                            format!(
                                "an axle counter {distance:.1} m from the nearest crib cannot tell a train's end: it must be farther than detection.max_axle_gap_m ({gap} m)"
                            ),
                        );
                    }
                }
            }
        }

        // detection
        let d = &self.detection;
        p.positive("detection.wheel_on_kn", d.wheel_on_kn);
        p.positive("detection.wheel_off_kn", d.wheel_off_kn);
        if d.wheel_off_kn >= d.wheel_on_kn {
            p.push(
                "detection.wheel_off_kn",
                "must be below detection.wheel_on_kn (hysteresis)",
            );
        }
        if d.pass_end_quiet_ms < 100 {
            p.push("detection.pass_end_quiet_ms", "must be at least 100 ms");
        }
        p.positive("detection.beacon_window_s", d.beacon_window_s);
        p.positive("detection.zero_tracking_tau_s", d.zero_tracking_tau_s);
        p.positive(
            "detection.bogie_max_axle_spacing_m",
            d.bogie_max_axle_spacing_m,
        );
        if d.max_axle_gap_m <= d.bogie_max_axle_spacing_m {
            p.push(
                "detection.max_axle_gap_m",
                "must be longer than detection.bogie_max_axle_spacing_m",
            );
        }
        if !(0.3..=1.5).contains(&d.nominal_wheel_diameter_m) {
            p.push(
                "detection.nominal_wheel_diameter_m",
                "must be within [0.3, 1.5] m",
            );
        }
        if d.min_valid_speed_kmh.is_nan() || d.min_valid_speed_kmh < 0.0 {
            p.push("detection.min_valid_speed_kmh", "must be zero or positive");
        }
        if !(d.formation_close_gap_m > 0.0 && d.formation_close_gap_m < d.max_axle_gap_m) {
            p.push(
                "detection.formation_close_gap_m",
                "must be positive and shorter than detection.max_axle_gap_m",
            );
        }
        let formations = self.validate_formations(&mut p);

        // thresholds
        let t = &self.thresholds;
        if !(t.imbalance_percent > 0.0 && t.imbalance_percent < 100.0) {
            p.push("thresholds.imbalance_percent", "must be within (0, 100)");
        }
        if !(t.flange_angle_deg > 45.0 && t.flange_angle_deg < 85.0) {
            p.push(
                "thresholds.flange_angle_deg",
                "must be within (45, 85) degrees",
            );
        }
        if !(0.0..1.0).contains(&t.flange_friction) {
            p.push("thresholds.flange_friction", "must be within [0, 1)");
        }
        if t.hot_box_above_ambient_k[0].partial_cmp(&t.hot_box_above_ambient_k[1])
            != Some(std::cmp::Ordering::Less)
        {
            p.push(
                "thresholds.hot_box_above_ambient_k",
                "levels [warm, critical] must increase",
            );
        }
        if !(t.impact_peak_kn[0] < t.impact_peak_kn[1] && t.impact_peak_kn[1] < t.impact_peak_kn[2])
        {
            p.push(
                "thresholds.impact_peak_kn",
                "levels [advisory, maintenance, stop] must increase",
            );
        }
        if t.derailment_coefficient[0].partial_cmp(&t.derailment_coefficient[1])
            != Some(std::cmp::Ordering::Less)
        {
            p.push(
                "thresholds.derailment_coefficient",
                "levels [advisory, limit] must increase",
            );
        }
        p.positive(
            "thresholds.flat_rail_acceleration_mps2",
            t.flat_rail_acceleration_mps2,
        );
        p.positive(
            "thresholds.qp_short_event_coefficient_s",
            t.qp_short_event_coefficient_s,
        );
        p.positive("thresholds.qp_short_event_max_s", t.qp_short_event_max_s);
        p.positive("thresholds.qp_sliding_window_m", t.qp_sliding_window_m);
        if !(t.qp_sliding_step_m > 0.0 && t.qp_sliding_step_m <= t.qp_sliding_window_m) {
            p.push(
                "thresholds.qp_sliding_step_m",
                "must be positive and at most thresholds.qp_sliding_window_m",
            );
        }
        if !(0.0 < t.unloading_ratio[0]
            && t.unloading_ratio[0] < t.unloading_ratio[1]
            && t.unloading_ratio[1] <= 1.0)
        {
            p.push(
                "thresholds.unloading_ratio",
                "levels [advisory, limit] must increase within (0, 1]",
            );
        }
        if !(t.wheel_load_kn[0] < t.wheel_load_kn[1] && t.wheel_load_kn[1] < t.wheel_load_kn[2]) {
            p.push(
                "thresholds.wheel_load_kn",
                "levels [advisory, maintenance, stop] must increase",
            );
        }

        // storage
        if self.storage.data_dir.is_empty() {
            p.push("storage.data_dir", "must not be empty");
        }
        if self.storage.database_file.is_empty() || self.storage.database_file.contains('/') {
            p.push("storage.database_file", "must be a plain file name");
        }
        let st = &self.storage;
        if st.retention_days == 0 {
            p.push("storage.retention_days", "must be at least 1");
        }
        if st.max_database_mb < 8 {
            p.push("storage.max_database_mb", "must be at least 8");
        }
        if st.retention_interval_s == 0 {
            p.push("storage.retention_interval_s", "must be at least 1");
        }
        if !(st.sample_ring_s.is_finite() && (5.0..=3600.0).contains(&st.sample_ring_s)) {
            p.push("storage.sample_ring_s", "must be within 5..=3600 s");
        }
        if !(st.raw_window_max_s.is_finite()
            && st.raw_window_max_s > 0.0
            && st.raw_window_max_s <= st.sample_ring_s)
        {
            p.push(
                "storage.raw_window_max_s",
                "must be positive and no longer than sample_ring_s",
            );
        }
        if st.pass_trace_points > 100_000 {
            p.push("storage.pass_trace_points", "must be at most 100000");
        }
        if st.max_queued_mb == 0 {
            p.push("storage.max_queued_mb", "must be at least 1");
        }

        let x = &self.crosstalk;
        for (key, (a, b)) in [
            (
                "crosstalk",
                (x.vertical_from_lateral, x.lateral_from_vertical),
            ),
            ("crosstalk.rail_a", x.for_rail(Rail::A)),
            ("crosstalk.rail_b", x.for_rail(Rail::B)),
        ] {
            if !(a.abs() < 0.5 && b.abs() < 0.5) {
                p.push(key, "cross-talk fractions must be within ±0.5");
            }
        }

        // uplink
        let u = &self.uplink;
        let broker = match parse_broker(&u.broker) {
            Ok(b) => b,
            Err(e) => {
                p.push("uplink.broker", e);
                BrokerAddress {
                    host: String::new(),
                    port: 0,
                    tls: false,
                }
            }
        };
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
        if self.uplink.topic_prefix.is_empty() || self.uplink.topic_prefix.contains(['+', '#']) {
            p.push(
                "uplink.topic_prefix",
                "must be non-empty and contain no MQTT wildcards",
            );
        }
        if self.uplink.max_inflight == 0 {
            p.push("uplink.max_inflight", "must be at least 1");
        }
        if self.uplink.keep_alive_s < 5 {
            p.push("uplink.keep_alive_s", "must be at least 5 s");
        }

        if !p.0.is_empty() {
            return Err(ConfigError::Invalid(p.0));
        }
        let resolve = |s: &str| {
            let path = PathBuf::from(s);
            if path.is_absolute() {
                path
            } else {
                base_dir.join(path)
            }
        };
        Ok(SiteConfig {
            site: Site {
                id: s.id.clone(),
                name: s.name.clone(),
                line: s.line.clone(),
                latitude_deg: s.latitude_deg,
                longitude_deg: s.longitude_deg,
                chainage_km: s.chainage_km,
                rail_a: s.rail_a.clone(),
                rail_b: s.rail_b.clone(),
                rail_a_left_when,
            },
            track: Track {
                rail_profile: self.track.rail_profile.clone(),
                sleeper_spacing_m: self.track.sleeper_spacing_m,
                gauge_m: self.track.gauge_m,
                sleeper_origin_m: self.track.sleeper_origin_m,
                pad_stiffness_mn_m: self.track.pad_stiffness_mn_m,
                ballast_stiffness_mn_m: self.track.ballast_stiffness_mn_m,
                lateral_fastening_stiffness_mn_m: self.track.lateral_fastening_stiffness_mn_m,
            },
            dbc_file: resolve(&self.can.dbc_file),
            buses,
            iio: IioPaths {
                sysfs_root: resolve(&self.iio.sysfs_root),
                dev_root: resolve(&self.iio.dev_root),
            },
            iio_devices,
            channels,
            stations,
            detection: Detection {
                standstill_timeout_s: d.standstill_timeout_s,
                nominal_wheel_diameter_m: d.nominal_wheel_diameter_m,
                bogie_max_axle_spacing_m: d.bogie_max_axle_spacing_m,
                max_axle_gap_m: d.max_axle_gap_m,
                wheel_on_kn: d.wheel_on_kn,
                wheel_off_kn: d.wheel_off_kn,
                pass_end_quiet_ms: d.pass_end_quiet_ms,
                beacon_window_s: d.beacon_window_s,
                min_valid_speed_kmh: d.min_valid_speed_kmh,
                zero_tracking_tau_s: d.zero_tracking_tau_s,
                close_on_consist: d.close_on_consist,
                formation_close_gap_m: d.formation_close_gap_m,
            },
            thresholds: Thresholds {
                imbalance_percent: t.imbalance_percent,
                wheel_load_kn: t.wheel_load_kn,
                min_vertical_for_qp_kn: t.min_vertical_for_qp_kn,
                derailment_coefficient: t.derailment_coefficient,
                flange_angle_deg: t.flange_angle_deg,
                flange_friction: t.flange_friction,
                hot_box_above_ambient_k: t.hot_box_above_ambient_k,
                hot_box_differential_k: t.hot_box_differential_k,
                hot_box_outlier_k: t.hot_box_outlier_k,
                impact_peak_kn: t.impact_peak_kn,
                flat_dynamic_ratio: t.flat_dynamic_ratio,
                flat_impact_increment_kn: t.flat_impact_increment_kn,
                flat_min_speed_kmh: t.flat_min_speed_kmh,
                flat_rail_acceleration_mps2: t.flat_rail_acceleration_mps2,
                qp_rule: t.qp_rule,
                qp_short_event_coefficient_s: t.qp_short_event_coefficient_s,
                qp_short_event_max_s: t.qp_short_event_max_s,
                qp_sliding_window_m: t.qp_sliding_window_m,
                qp_sliding_step_m: t.qp_sliding_step_m,
                unloading_ratio: t.unloading_ratio,
            },
            storage: Storage {
                data_dir: resolve(&self.storage.data_dir),
                database_file: self.storage.database_file.clone(),
                retention_days: self.storage.retention_days,
                max_database_bytes: self.storage.max_database_mb.saturating_mul(1 << 20),
                retention_interval_s: self.storage.retention_interval_s,
                sample_ring_s: self.storage.sample_ring_s,
                raw_window_max_s: self.storage.raw_window_max_s,
                pass_trace_points: self.storage.pass_trace_points,
                max_queued_bytes: self.storage.max_queued_mb.saturating_mul(1 << 20),
            },
            crosstalk: self.crosstalk,
            formations,
            uplink: Uplink {
                host: broker.host,
                port: broker.port,
                tls: broker.tls,
                topic_prefix: self.uplink.topic_prefix.clone(),
                client_id: self.uplink.client_id.clone(),
                keep_alive_s: self.uplink.keep_alive_s,
                max_inflight: self.uplink.max_inflight,
                credentials_file: self.uplink.credentials_file.as_deref().map(resolve),
                ca_file: self.uplink.ca_file.as_deref().map(resolve),
                client_cert_file: self.uplink.client_cert_file.as_deref().map(resolve),
                client_key_file: self.uplink.client_key_file.as_deref().map(resolve),
                reconnect_min_ms: self.uplink.reconnect_min_ms,
                reconnect_max_ms: self.uplink.reconnect_max_ms,
                ack_timeout_s: self.uplink.ack_timeout_s,
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::REFERENCE_SITE_TOML;

    fn parse(text: &str) -> Result<SiteConfig, ConfigError> {
        SiteConfig::from_toml_str(text, Path::new("/etc/wayside"))
    }

    fn problems(text: &str) -> Vec<ConfigProblem> {
        match parse(text) {
            Ok(_) => panic!("expected the configuration to be refused"),
            Err(e) => e.problems(),
        }
    }

    #[test]
    fn reference_site_is_valid_and_complete() {
        let s = parse(REFERENCE_SITE_TOML).expect("valid");
        assert_eq!(s.stations.len(), 4);
        assert!(
            s.stations.iter().all(|st| st.channels.len() == 2),
            "both rails at every station"
        );
        for rail in [Rail::A, Rail::B] {
            let of = |k| s.channels_of(k).filter(|c| c.rail == Some(rail)).count();
            assert!(of(ChannelKind::VerticalBridge) >= 4);
            assert_eq!(of(ChannelKind::LateralBridge), 2);
            assert_eq!(of(ChannelKind::RailAccelerometer), 1);
            assert_eq!(of(ChannelKind::AxleboxScanner), 1);
        }
        assert!(s.beacon().is_some());
        assert_eq!(s.dbc_file, Path::new("/etc/wayside/wayside.dbc"));
        assert_eq!(s.uplink.port, 1883);
        assert_eq!(s.site.left_rail(TravelDirection::Increasing), Rail::A);
        assert_eq!(s.site.left_rail(TravelDirection::Decreasing), Rail::B);
    }

    #[test]
    fn unknown_key_is_named() {
        let text = REFERENCE_SITE_TOML.replace("gauge_m = 1.435", "gauge_mm = 1435");
        let err = parse(&text).expect_err("refused").to_string();
        assert!(err.contains("gauge_mm"), "{err}");
    }

    #[test]
    fn every_problem_is_reported_with_its_key() {
        let text = REFERENCE_SITE_TOML
            .replace("id = \"REF-K12\"", "id = \"REF K12/\"")
            .replace("wheel_off_kn = 6.0", "wheel_off_kn = 20.0")
            .replace(
                "broker = \"mqtt://127.0.0.1:1883\"",
                "broker = \"http://x\"",
            )
            .replacen("rail = \"A\"", "rail = \"left\"", 1);
        let keys: Vec<String> = problems(&text).into_iter().map(|p| p.key).collect();
        for k in [
            "site.id",
            "detection.wheel_off_kn",
            "uplink.broker",
            "channel[0].rail",
        ] {
            assert!(keys.iter().any(|x| x == k), "{k} missing from {keys:?}");
        }
    }

    #[test]
    fn booked_formations_are_read_and_checked() {
        let table = |body: &str| format!("{REFERENCE_SITE_TOML}\n{body}");
        let s = parse(&table(
            "[[formation]]\noperator = 3\ntrain_numbers = [1234, 1236]\nsuffix = \"M\"\nvehicles = 4\naxles = 16\n\n\
             [[formation]]\noperator = 9\ntrain_numbers = [8103]\nvehicles = 6\naxles = 26\n",
        ))
        .expect("valid");
        assert_eq!(
            s.formations,
            vec![
                Formation {
                    operator: 3,
                    train_numbers: vec![1234, 1236],
                    suffix: b'M',
                    vehicles: 4,
                    axles: 16
                },
                Formation {
                    operator: 9,
                    train_numbers: vec![8103],
                    suffix: 0,
                    vehicles: 6,
                    axles: 26
                },
            ]
        );
        assert!(
            parse(REFERENCE_SITE_TOML)
                .expect("valid")
                .formations
                .is_empty()
        );
        // A train's own suffix first, else a booking for any suffix.
        let both = parse(&table(
            "[[formation]]\noperator = 3\ntrain_numbers = [1234]\nvehicles = 3\naxles = 12\n\n\
             [[formation]]\noperator = 3\ntrain_numbers = [1234]\nsuffix = \"M\"\nvehicles = 4\naxles = 16\n",
        ))
        .expect("valid");
        let axles = |suffix| booking(&both.formations, 3, 1234, suffix).map(|f| f.axles);
        assert_eq!(axles(b'M'), Some(16));
        assert_eq!(axles(b'K'), Some(12));
        assert_eq!(axles(0), Some(12));
        assert_eq!(booking(&both.formations, 9, 1234, 0), None);
        assert_eq!(booking(&both.formations, 3, 1235, b'M'), None);

        let bad = problems(&table(
            "[[formation]]\noperator = 3\ntrain_numbers = [1234]\nsuffix = \"mx\"\nvehicles = 4\naxles = 7\n\n\
             [[formation]]\noperator = 3\ntrain_numbers = []\nvehicles = 0\naxles = 4\n\n\
             [[formation]]\noperator = 9\ntrain_numbers = [8103, 8103]\nvehicles = 2\naxles = 8\n",
        ));
        let has =
            |key: &str, text: &str| bad.iter().any(|p| p.key == key && p.problem.contains(text));
        assert!(has("formation[0].suffix", "one letter"), "{bad:?}");
        assert!(has("formation[0].axles", "at least two"), "{bad:?}");
        assert!(has("formation[1].train_numbers", "at least one"), "{bad:?}");
        assert!(has("formation[1].vehicles", "at least 1"), "{bad:?}");
        assert!(
            has("formation[2].train_numbers", "lists train 8103 twice"),
            "{bad:?}"
        );
        assert_eq!(bad.len(), 5, "{bad:?}");

        // The same train booked twice over two tables.
        let twice = problems(&table(
            "[[formation]]\noperator = 3\ntrain_numbers = [1234]\nvehicles = 4\naxles = 16\n\n\
             [[formation]]\noperator = 3\ntrain_numbers = [1234]\nvehicles = 3\naxles = 12\n",
        ));
        assert_eq!(twice.len(), 1, "{twice:?}");
        assert_eq!(twice[0].key, "formation[1].train_numbers");
        assert!(twice[0].problem.contains("formation[0]"), "{twice:?}");

        let gap = problems(&REFERENCE_SITE_TOML.replace(
            "formation_close_gap_m = 6.0",
            "formation_close_gap_m = 40.0",
        ));
        assert_eq!(gap[0].key, "detection.formation_close_gap_m");
    }

    #[test]
    fn axle_counters_must_stand_farther_out_than_the_longest_axle_gap() {
        let s = parse(REFERENCE_SITE_TOML).expect("valid");
        let counters: Vec<_> = s.channels_of(ChannelKind::AxleCounter).collect();
        assert_eq!(counters.len(), 2);
        assert_eq!(counters[0].position_m, Some(-40.0));
        assert_eq!(counters[0].kind.unit(), "axles");
        // 29.8 m from the first crib (0.3 m): within the 30 m gap is refused.
        let near =
            problems(&REFERENCE_SITE_TOML.replace("position_m = -40.0", "position_m = -29.5"));
        assert_eq!(near.len(), 1, "{near:?}");
        assert!(near[0].key.ends_with("].position_m"), "{near:?}");
        assert!(
            near[0].problem.contains("29.8 m from the nearest crib")
                && near[0].problem.contains("detection.max_axle_gap_m (30 m)"),
            "{near:?}"
        );
        let between =
            problems(&REFERENCE_SITE_TOML.replace("position_m = 42.4", "position_m = 1.2"));
        assert_eq!(between.len(), 1, "{between:?}");
        assert!(
            between[0].problem.contains("between the cribs"),
            "{between:?}"
        );
        // A longer gap moves the limit out.
        let longer = problems(
            &REFERENCE_SITE_TOML.replace("max_axle_gap_m = 30.0", "max_axle_gap_m = 41.0"),
        );
        assert_eq!(longer.len(), 2, "{longer:?}");
    }

    #[test]
    fn a_message_has_one_rate() {
        let text =
            REFERENCE_SITE_TOML.replacen("sample_rate_hz = 2000", "sample_rate_hz = 1000", 1);
        let p = problems(&text);
        assert!(
            p.iter()
                .any(|p| p.key == "channel[1].sample_rate_hz"
                    || p.key == "channel[0].sample_rate_hz"),
            "{p:?}"
        );
    }

    /// The reference site with rail A's vertical bridges moved to an IIO ADC.
    fn iio_site(extra_channel: &str) -> String {
        let mut text = REFERENCE_SITE_TOML.to_string();
        for v in 1..=4 {
            let can = format!("bus = \"can0\"\nmessage = \"RAIL_A_VERT\"\nsignal = \"V{v}\"\n");
            let iio = format!(
                "iio = {{ device = \"adc-a\", channel = \"voltage{}\" }}\n",
                v - 1
            );
            assert!(text.contains(&can), "{can}");
            text = text.replacen(&can, &iio, 1);
        }
        text.replacen(
            "[[channel]]",
            &format!(
                "[[iio_device]]\nname = \"adc-a\"\ndevice = \"ads8688\"\nsample_rate_hz = 2000\n\n{extra_channel}[[channel]]"
            ),
            1,
        )
    }

    #[test]
    fn iio_channels_take_their_device_and_rate() {
        let s = parse(&iio_site("")).expect("valid");
        assert_eq!(s.iio_devices.len(), 1);
        assert_eq!(s.iio_devices[0].buffer_scans, 1000);
        assert_eq!(s.iio.sysfs_root, Path::new("/sys/bus/iio/devices"));
        let v1 = &s.channels[0];
        assert_eq!(
            v1.iio,
            Some(IioInput {
                device: 0,
                channel: "voltage0".into()
            })
        );
        assert_eq!(v1.sample_rate_hz, 2000.0);
        assert_eq!(s.stations.len(), 4);
    }

    #[test]
    fn iio_mistakes_are_named() {
        let text = iio_site("")
            .replacen("channel = \"voltage1\"", "channel = \"voltage0\"", 1)
            .replacen(
                "device = \"adc-a\", channel = \"voltage2\"",
                "device = \"adc-z\", channel = \"voltage2\"",
                1,
            )
            .replacen(
                "iio = { device = \"adc-a\", channel = \"voltage3\" }",
                "iio = { device = \"adc-a\", channel = \"voltage3\" }\nbus = \"can0\"",
                1,
            );
        let keys: Vec<String> = problems(&text).into_iter().map(|p| p.key).collect();
        for k in [
            "channel[1].iio.channel",
            "channel[2].iio.device",
            "channel[3].iio",
        ] {
            assert!(keys.iter().any(|x| x == k), "{k} missing from {keys:?}");
        }
        let unused = iio_site(
            "[[iio_device]]\nname = \"adc-b\"\ndevice = \"iio:device1\"\nsample_rate_hz = 2000\n\n",
        );
        let keys: Vec<String> = problems(&unused).into_iter().map(|p| p.key).collect();
        assert_eq!(keys, vec!["iio_device[1]".to_string()]);
    }

    #[test]
    fn broker_urls() {
        assert_eq!(
            parse_broker_url("mqtt://depot:8883"),
            Ok(("depot".into(), 8883))
        );
        assert_eq!(
            parse_broker_url("mqtt://10.0.0.1"),
            Ok(("10.0.0.1".into(), 1883))
        );
        assert!(parse_broker_url("depot:1883").is_err());
        assert!(parse_broker_url("mqtt://:1883").is_err());
        assert!(parse_broker_url("mqtt://h:99999").is_err());
        assert_eq!(
            parse_broker("mqtts://depot.example"),
            Ok(BrokerAddress {
                host: "depot.example".into(),
                port: 8883,
                tls: true
            })
        );
        assert_eq!(
            parse_broker("mqtt://[::1]:1884"),
            Ok(BrokerAddress {
                host: "::1".into(),
                port: 1884,
                tls: false
            })
        );
    }

    #[test]
    fn tls_settings_are_checked() {
        let tls = REFERENCE_SITE_TOML
            .replace(
                "broker = \"mqtt://127.0.0.1:1883\"",
                "broker = \"mqtts://depot:8883\"\nclient_key_file = \"site.key\"",
            )
            .replace("reconnect_min_ms = 500", "reconnect_min_ms = 1");
        let keys: Vec<String> = problems(&tls).into_iter().map(|p| p.key).collect();
        for k in [
            "uplink.ca_file",
            "uplink.client_cert_file",
            "uplink.reconnect_min_ms",
        ] {
            assert!(keys.iter().any(|x| x == k), "{k} missing from {keys:?}");
        }
        let ok = REFERENCE_SITE_TOML.replace(
            "broker = \"mqtt://127.0.0.1:1883\"",
            "broker = \"mqtts://depot\"\nca_file = \"ca.pem\"",
        );
        let s = parse(&ok).expect("valid");
        assert!(s.uplink.tls);
        assert_eq!(s.uplink.port, 8883);
        assert_eq!(
            s.uplink.ca_file.as_deref(),
            Some(Path::new("/etc/wayside/ca.pem"))
        );
    }
}
