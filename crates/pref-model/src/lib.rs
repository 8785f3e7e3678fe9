//! # pref-model
//!
//! Reward models learned from preferences. The [`RewardModel`] and [`PreferenceLearner`]
//! traits are what every query strategy and method talks to; [`bradley_terry`] holds the
//! single definition of the preference probability and the cross-entropy of Eq. 6;
//! [`LinearRewardModel`] is the linear Bradley–Terry model used on the chain MDP.
#![warn(missing_docs)]

pub mod bradley_terry;
pub mod error;
pub mod linear;
pub mod model;

pub use error::{Error, Result};
pub use linear::{LinearInputs, LinearRewardConfig, LinearRewardModel};
pub use model::{preference_probabilities, score_items, FitReport, PreferenceLearner, RewardModel};
