//! Storage: the appliance's SQLite database (WAL, verified at open; one
//! writer) with passes, vehicles, axles, wheels and the uplink outbox.
//!
//! A pass's completion and its train report's outbox row are written in one
//! transaction; the row is removed only when uplink reports the broker's
//! acknowledgement. [`Reader`] gives read-only access for queries.

mod db;
mod outbox;
mod query;
mod report;
mod retention;
mod samples;
mod stage;

pub use db::{
    HealthEvent, HealthRow, PassRow, Reader, StorageError, Store, schema_version, uuid_text,
};
pub use outbox::{OutboxError, OutboxMessage, OutboxReader};
pub use query::{
    AlarmRow, AxleRow, PassFilter, PassPlotData, StoredTrace, StoredWindow, WheelExportRow,
};
pub use report::{alarm_message, flag_names, train_report};
pub use retention::RetentionOutcome;
pub use samples::{
    ChannelTrace, NO_SAMPLE, RawWindow, SampleRing, WindowSpec, alarm_window, cut_windows,
    decimate, pass_trace, trace_channels,
};
pub use stage::{StageOptions, StorageStageError, StorageStats, run};
