//! End-to-end tests of the wayside appliance.

mod common;

/// Alarms over the scenario library against the ground truth.
mod alarms;
/// The analysers' accuracy over the scenario library.
mod analysis;

/// `wayside calibrate` on the simulator's calibration run.
mod calibration;
/// The `wayside` command line: config check, replay, passes.
mod cli;
/// The stage cores chained without iceoryx2, checked against simulator truth.
mod core_pipeline;
/// Pass detection over the scenario library against the ground truth.
mod detection;
/// Random consists, speeds, noise and reversals through the detector.
mod detection_properties;
/// The stages as separate processes over iceoryx2, to SQLite and a broker.
mod end_to_end;
/// Running as a service: systemd notifications and `wayside install`.
mod ops;
/// `wayside passes` filters and wheel export, and `wayside plot`.
mod query_plot;
/// The database on a file system that fills up, and space returning.
mod storage_full;
