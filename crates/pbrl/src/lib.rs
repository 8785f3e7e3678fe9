//! # pbrl
//!
//! The runner's library half: command-line definitions, result files and plots. The binary
//! `pbrl` parses flags into validated configs and calls the component crates; no algorithm
//! lives here.
//!
//! ```
//! use clap::Parser;
//! use pbrl::cli::{run, Cli};
//!
//! // What `pbrl methods` does, called from Rust.
//! let cli = Cli::try_parse_from(["pbrl", "methods"])?;
//! run(&cli)?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![warn(missing_docs)]

pub mod bench;
pub mod cli;
pub mod pages;
pub mod plot;
pub mod report;
