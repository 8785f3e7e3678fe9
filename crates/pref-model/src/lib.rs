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
pub mod linear_ensemble;
pub mod mlp;
pub mod model;
pub mod neural;
pub mod nn;
pub mod relabel;
pub mod transformer;

pub use error::{Error, Result};
pub use linear::{
    confidence_radius, ConfidenceSet, LinearInputs, LinearRewardConfig, LinearRewardModel,
};
pub use linear_ensemble::{LinearEnsemble, LinearEnsembleConfig};
pub use mlp::{Activation, MlpConfig, MlpNet, MlpRewardModel};
pub use model::{
    member_preference_probabilities, preference_probabilities, score_items, EnsembleLearner,
    EnsembleRewardModel, FitReport, PreferenceLearner, RewardAggregate, RewardModel, RewardStats,
};
pub use neural::{LrSchedule, MemberNet, NeuralConfig, NeuralRewardModel, TrainConfig};
pub use relabel::{relabel_rewards, RelabelConfig, RelabelWindow};
pub use transformer::{TokenOrder, TransformerConfig, TransformerNet, TransformerRewardModel};

#[cfg(test)]
mod test_support;
#[cfg(test)]
mod tests_neural;
