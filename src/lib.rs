//! The `wayside` daemon and CLI: the stages wired together.
//!
//! The binary (`src/main.rs`) only parses the command line and calls into
//! this library; tests use the same functions.

pub mod accuracy;
pub mod broker;
pub mod calibrate;
pub mod depot;
pub mod export;
pub mod pipeline;
pub mod plot;
pub mod service;
pub mod status;
pub mod summary;
