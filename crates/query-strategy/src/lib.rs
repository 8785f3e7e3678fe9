//! # query-strategy
//!
//! Which pair of segments to ask about, who answers, and the loop that ties them to a
//! reward model:
//!
//! - [`QueryStrategy`] with [`UniformStrategy`] (random unweighted queries, and random
//!   weighted queries under any [`WeightScheme`]);
//! - [`Teacher`] with the [`ScriptedTeacher`] that compares weighted true returns;
//! - [`run_query_loop`]: select → ask → record → retrain, with budget accounting.
#![warn(missing_docs)]

pub mod disagreement;
pub mod error;
pub mod exploration;
pub mod human;
pub mod opride;
pub mod oprl;
pub mod query_loop;
pub mod simulated;
pub mod strategy;
pub mod teacher;
pub mod weights;

pub use disagreement::{Disagreement, DisagreementStrategy};
pub use error::{Error, Result};
pub use exploration::{ExplorationChoice, ExplorationConfig, PairwiseExploration};
pub use human::HumanTeacher;
pub use opride::{
    selection_values, value_difference_select, OprideConfig, OprideStrategy, RandomWeights,
    VdChoice, VdForm,
};
pub use oprl::{run_oprl, OprlSchedule};
pub use query_loop::{
    run_query_loop, run_query_loop_journaled, QueryLoopConfig, QueryLoopSummary, QueryRound,
    RetrainSchedule,
};
pub use simulated::SimulatedTeacher;
pub use strategy::{already_asked, QueryContext, QueryStrategy, UniformStrategy};
pub use teacher::{Answer, ScriptedTeacher, Teacher};
pub use weights::WeightScheme;

#[cfg(test)]
mod tests;
#[cfg(test)]
mod tests_journal;
#[cfg(test)]
mod tests_opride;
