//! The depot as its users run it.

/// Alarm cases from stored readings, on both stores.
mod cases;
/// `wayside-depot` on the command line.
mod cli;
/// A month of a fleet over a network, against the simulator's truth.
mod fleet;
/// Wheel and vehicle histories across passes and sites.
mod history;
/// The PostgreSQL store against a private server.
mod pg;
/// Waveform files deleted by the event time of their pass.
mod retention;
/// Three consumers on one shared subscription, killed and restarted.
mod scale;
/// A site's status by event time, in every order of arrival.
mod status;
