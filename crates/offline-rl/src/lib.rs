//! # offline-rl
//!
//! Offline RL for pbrl: the [`OfflineAlgorithm`] / [`Policy`] vocabulary and the one
//! training loop ([`train`]); IQL ([`Iql`]) with `K` agents on stacked weights and
//! checkpoints that resume bit-identically; relabelling a dataset with learned rewards and
//! the reward normalisation schemes ([`RewardNormalization`]); PEVI and pessimistic policy
//! evaluation for linear MDPs ([`pevi`]).
//!
//! ```
//! use offline_rl::{train, Iql, IqlConfig, IqlData, NoHooks, OfflineAlgorithm, RewardSource};
//! use offline_rl::{Policy, TrainLoopConfig};
//!
//! let dataset = datasets::testing::tiny();
//! let config = IqlConfig { hidden: vec![16, 16], batch_size: 4, steps: 20, ..IqlConfig::default() };
//! // The dataset's own rewards here; a learned reward is `RewardSource::Shared(&rewards)`.
//! let data = IqlData::new(&dataset, RewardSource::Dataset, &config)?;
//! let mut iql = Iql::new(config, data, 2)?; // two agents on stacked weights
//! train(&mut iql, &TrainLoopConfig { steps: 20, ..TrainLoopConfig::default() }, &mut NoHooks)?;
//! let action = iql.policy(1).act(&[0.0, 0.0])?;
//! assert_eq!(action.len(), 1);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![warn(missing_docs)]

pub mod algorithm;
pub mod checkpoint;
pub mod error;
pub mod iql;
pub mod pevi;
pub mod reward_normalization;

#[cfg(test)]
mod tests_iql;

pub use algorithm::{
    train, NoHooks, OfflineAlgorithm, Policy, TrainHooks, TrainLoopConfig, TrainSummary,
};
pub use error::{Error, Result};
pub use iql::{ActorSchedule, Iql, IqlConfig, IqlData, IqlLosses, IqlPolicy, RewardSource};
pub use pevi::{
    ChainFeatures, LinearFeatures, LinearTransition, PeviConfig, PeviData, PeviSolution, Truncation,
};
pub use reward_normalization::{relabel, ReturnRangeParams, RewardNormalization};
