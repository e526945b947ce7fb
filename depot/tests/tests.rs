//! The depot as its users run it.

/// `wayside-depot` on the command line.
mod cli;
