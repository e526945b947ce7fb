//! The `wayside` daemon and CLI: the stages wired together.
//!
//! The binary (`src/main.rs`) only parses the command line and calls into
//! this library; tests use the same functions. The daemon links no
//! simulator, no MQTT broker and no schema validator: those are the lab's
//! (`wayside-lab`) and the depot's (`wayside-depot`).

pub mod calibrate;
pub mod cores;
pub mod export;
pub mod pipeline;
pub mod plot;
pub mod service;
pub mod status;
pub mod summary;
