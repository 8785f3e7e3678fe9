//! # offline-rl
//!
//! Offline RL for pbrl: the [`OfflineAlgorithm`] / [`Policy`] vocabulary and the one
//! training loop ([`train`]); IQL ([`Iql`]) with `K` agents on stacked weights and
//! checkpoints that resume bit-identically; relabelling a dataset with learned rewards and
//! the reward normalisation schemes ([`RewardNormalization`]); PEVI and pessimistic policy
//! evaluation for linear MDPs ([`pevi`]).
#![warn(missing_docs)]

pub mod algorithm;
pub mod checkpoint;
pub mod error;
pub mod iql;
pub mod pevi;
pub mod relabel;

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
pub use relabel::{relabel, ReturnRangeParams, RewardNormalization};
