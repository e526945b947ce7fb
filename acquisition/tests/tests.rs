//! Integration tests of the acquisition crate.

/// Every source delivers the same sample blocks for the same signals; IIO
/// layouts, captures and bad input against recorded device trees.
mod conformance;
/// The SocketCAN source where there is no CAN (this kernel): faults, not a
/// crash. Its real behaviour is tested in the vcan VM (scripts/vcan-rig.sh).
mod socketcan;
