//! # pref-model
//!
//! Reward models learned from preferences. The [`RewardModel`] and [`PreferenceLearner`]
//! traits are what every query strategy and method talks to; [`bradley_terry`] holds the
//! single definition of the preference probability and the cross-entropy of Eq. 6;
//! [`LinearRewardModel`] is the linear Bradley–Terry model used on the chain MDP.
//! The neural models ([`MlpRewardModel`], [`TransformerRewardModel`]) stack `M` ensemble
//! members in one set of tensors and share one training loop ([`NeuralRewardModel`]).
//!
//! ```
//! use pref_model::datasets::{
//!     DatasetBuilder, LabelRecord, PreferenceLabel, PreferenceSet, Segment, Transition,
//!     WeightedSegment,
//! };
//! use pref_model::{LinearRewardConfig, LinearRewardModel, PreferenceLearner};
//!
//! // Two 3-step episodes, one at s = +1 and one at s = −1; a teacher preferred the first.
//! let mut b = DatasetBuilder::new(1, 1, false);
//! for s in [1.0f32, -1.0] {
//!     for _ in 0..3 {
//!         b.push(Transition {
//!             observation: &[s],
//!             action: &[0.0],
//!             next_observation: &[s],
//!             reward: None,
//!             terminal: false,
//!             timeout: false,
//!         })?;
//!     }
//!     b.end_episode();
//! }
//! let dataset = b.finish("doc", serde_json::Value::Null)?;
//! let mut labels = PreferenceSet::new();
//! labels.push(LabelRecord {
//!     first: WeightedSegment::unweighted(Segment::new(0, 0, 3)),
//!     second: WeightedSegment::unweighted(Segment::new(1, 0, 3)),
//!     label: PreferenceLabel::First,
//!     dataset_hash: dataset.hash().to_string(),
//!     segment_length: 3,
//!     teacher: "doc".into(),
//!     strategy: "by-hand".into(),
//!     round: 0,
//!     seed: 0,
//! })?;
//! let mut model = LinearRewardModel::new(LinearRewardConfig::default(), 1, 1)?;
//! let fit = model.fit(&dataset, &labels)?;
//! assert_eq!(fit.accuracy, 1.0);
//! assert!(model.theta()[0] > 0.0); // a higher s is rewarded
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![warn(missing_docs)]

pub mod bradley_terry;
pub mod diagnostics;
pub mod error;
pub mod fused;
pub mod linear;
pub mod linear_ensemble;
pub mod mlp;
pub mod model;
pub mod neural;
pub mod nn;
pub mod optim;
pub mod relabel;
pub mod transformer;

/// The data vocabulary (datasets, segments, label sets, file formats), re-exported so that a
/// program can depend on this crate alone.
pub use datasets;
pub use diagnostics::{model_pair_accuracy, pair_accuracy, pearson};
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
#[cfg(all(test, feature = "cuda"))]
mod tests_cuda;
#[cfg(test)]
mod tests_neural;
