//! # query-strategy
//!
//! Which pair of segments to ask about, who answers, and the loop that ties them to a
//! reward model:
//!
//! - [`QueryStrategy`] with [`UniformStrategy`] (random unweighted queries, and random
//!   weighted queries under any [`WeightScheme`]);
//! - [`Teacher`] with the [`ScriptedTeacher`] that compares weighted true returns;
//! - [`DisagreementStrategy`] and [`run_oprl`] (OPRL), [`OprideStrategy`] (OPRIDE's RW, OB
//!   and VD modules, each switchable) and [`PairwiseExploration`] (Algorithm 2 on linear
//!   MDPs);
//! - [`Teacher`] implementations beyond the script: the B-Pref [`SimulatedTeacher`]s and the
//!   [`HumanTeacher`] in the terminal, and the [`RecordedTeacher`] replaying human labels
//!   recorded before the run (strategies then choose among its pairs: [`choose`]);
//! - [`run_query_loop`]: select → ask → record → retrain, with budget accounting, and
//!   [`run_query_loop_journaled`], which puts every answer on disk as it is given.
//!
//! ```
//! use datasets::PreferenceSet;
//! use pref_model::{LinearRewardConfig, LinearRewardModel};
//! use query_strategy::{run_query_loop, QueryLoopConfig, ScriptedTeacher, UniformStrategy};
//!
//! let dataset = datasets::testing::tiny(); // 2 episodes, reward = 10·episode + step
//! let pool = dataset.windows(2, 1);
//! let mut model = LinearRewardModel::new(LinearRewardConfig::default(), 2, 1)?;
//! let mut labels = PreferenceSet::new();
//! let summary = run_query_loop(
//!     &dataset,
//!     &pool,
//!     &mut UniformStrategy::unweighted(),
//!     &mut ScriptedTeacher::default(),
//!     &mut model,
//!     &mut labels,
//!     &QueryLoopConfig { budget: 3, ..QueryLoopConfig::default() },
//!     |_, _| Ok(()),
//! )?;
//! assert_eq!((summary.asked, labels.len()), (3, 3));
//! assert!(labels.records().iter().all(|r| r.teacher == "scripted"));
//! # Ok::<(), query_strategy::Error>(())
//! ```
#![warn(missing_docs)]

pub mod diagnostics;
pub mod disagreement;
pub mod error;
pub mod exploration;
pub mod human;
pub mod opride;
pub mod oprl;
pub mod query_loop;
pub mod recorded;
pub mod simulated;
pub mod strategy;
pub mod teacher;
pub mod weights;

pub use diagnostics::{selection_diagnostics, SelectionDiagnostics};
pub use disagreement::{Disagreement, DisagreementStrategy};
pub use error::{Error, Result};
pub use exploration::{ExplorationChoice, ExplorationConfig, PairwiseExploration};
pub use human::HumanTeacher;
pub use opride::{
    pair_value_difference, selection_values, value_difference_select, OprideConfig, OprideStrategy,
    RandomWeights, VdChoice, VdForm,
};
pub use oprl::{run_oprl, OprlSchedule};
pub use query_loop::{
    run_query_loop, run_query_loop_journaled, QueryLoopConfig, QueryLoopSummary, QueryRound,
    RetrainSchedule,
};
pub use recorded::{RecordedSummary, RecordedTeacher};
pub use simulated::SimulatedTeacher;
pub use strategy::{already_asked, choose, QueryContext, QueryStrategy, UniformStrategy};
pub use teacher::{Answer, ScriptedTeacher, Teacher};
pub use weights::WeightScheme;

#[cfg(test)]
mod tests;
#[cfg(test)]
mod tests_journal;
#[cfg(test)]
mod tests_opride;
#[cfg(test)]
mod tests_recorded;
