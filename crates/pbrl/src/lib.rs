//! # pbrl
//!
//! The runner's library half: command-line definitions, result files and plots. The binary
//! `pbrl` parses flags into validated configs and calls the component crates; no algorithm
//! lives here.
#![warn(missing_docs)]

pub mod bench;
pub mod cli;
pub mod plot;
pub mod report;
