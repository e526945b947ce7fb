//! The depot: where every site's messages arrive and are kept.
//!
//! The consumer ([`run`]) subscribes to every site (`wayside/+/#`) with a
//! persistent session and QoS 1, checks every message against the JSON
//! Schema of its kind (`wayside-messages`), de-duplicates by message ID and
//! stores what it accepts in its store: a SQLite file (the embedded
//! default) or a PostgreSQL database, where any number of consumers may
//! share the load through an MQTT 5 shared subscription ([`StoreUrl`],
//! [`DepotOptions::share_group`]). A message is
//! acknowledged (PUBACK, sent by hand) only once it is committed, so a depot
//! that dies loses nothing: the broker delivers it again. A malformed,
//! oversized or unexpected message is counted, logged and recorded in the
//! `rejects` table — and acknowledged, so that the broker does not deliver
//! it forever; it never stops the consumer.
//!
//! [`report`] summarises the database per site: passes, alarms, status and
//! the latest trains (`wayside-depot report`).
//!
//! Each train report is also filed under the names it gives (issue #23):
//! its vehicles by number and its wheels by wheel key (vehicle number, axle
//! from the A end, side), with one wheel reading per wheel, in the
//! report's own transaction. Unnamed vehicles keep their readings without
//! a key. [`wheel_history`] and [`vehicle_history`] give a wheel's readings
//! and a vehicle's passes across sites in event-time order
//! (`wayside-depot wheel`, `vehicle`); [`recompute_peaks`] finds each
//! wheel's peak again in the pass's stored waveform (`wayside-depot
//! peaks`); [`prune_waveforms`] and [`DepotOptions::waveform_retention`]
//! delete waveform files by the age of their pass, keeping the reports
//! and readings.
//!
//! ```no_run
//! # fn main() -> Result<(), wayside_depot::HistoryError> {
//! let h = wayside_depot::wheel_history(std::path::Path::new("depot.db"), "21 81 2471 217-3:1:L")?;
//! for r in &h.readings {
//!     println!("{} {} {:?} kN", r.time, r.site_id, r.peak_kn);
//! }
//! # Ok(())
//! # }
//! ```

pub mod cases;
mod consumer;
mod db;
mod format;
mod history;
mod link;
mod peaks;
mod report;
mod retention;
mod sql;
#[doc(hidden)]
pub mod testing;
mod time;

pub use consumer::{
    DEFAULT_MAX_MESSAGE_BYTES, DepotError, DepotOptions, DepotStats, MAX_WAVEFORM_BYTES,
    PRUNE_INTERVAL, run,
};
pub use db::{StoreUrl, StoreUrlError, waveform_of_pass};
pub use format::{
    case_text, cases_csv, cases_text, peaks_csv, peaks_text, qp_days_csv, qp_days_text,
    site_health_csv, site_health_text, subtract_csv, subtract_text, vehicle_history_csv,
    vehicle_history_text, wheel_history_csv, wheel_history_text,
};
pub use history::{
    HistoryError, VehicleHistory, VehiclePass, WheelHistory, WheelReading, parse_vehicle_number,
    parse_wheel_key, vehicle_history, wheel_history,
};
pub use link::{MqttVersion, SESSION_EXPIRY};
pub use peaks::{PeakCheck, PeakError, WheelPeak, recompute_peaks};
pub use report::{DepotReport, SiteSummary, TrainRow, report, report_text};
pub use retention::{Pruned, WaveformRetention, prune_waveforms};
pub use sql::{PgConfigError, SqlError};
