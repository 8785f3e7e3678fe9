//! # offline-rl
//!
//! Offline RL for pbrl. So far: relabelling an [`datasets::OfflineDataset`] with learned
//! rewards and the reward-normalisation schemes applied before policy learning
//! ([`RewardNormalization`]); IQL and PEVI build on them.
#![warn(missing_docs)]

pub mod error;
pub mod relabel;

pub use error::{Error, Result};
pub use relabel::{relabel, ReturnRangeParams, RewardNormalization};
