//! Integration tests of the acquisition crate.

/// Every source delivers the same sample blocks for the same signals; IIO
/// layouts, captures and bad input against recorded device trees.
mod conformance;
