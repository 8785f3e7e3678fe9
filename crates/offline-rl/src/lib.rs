//! # offline-rl
//!
//! Offline RL for pbrl.
#![warn(missing_docs)]
