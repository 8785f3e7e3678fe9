//! # oprl-baselines
//!
//! The methods and experiments of pbrl as compositions of the component crates; no new
//! math lives here: the methods as data ([`MethodConfig`], shipped as JSON files), the
//! tasks and the declared scales ([`Task`], [`Scale`]), one cell of a comparison
//! ([`run_cell`]: dataset → queries → reward → relabelling → IQL → evaluation, and its reward
//! half [`learn_reward`]), resumable sweeps over both cores ([`run_sweep`]) and the didactic
//! chain-MDP experiments ([`chain`], Fig. 2d, 7, 10 of the paper).
//!
//! ```
//! use oprl_baselines::{run_cell, CellSpec, MethodConfig, Scale, Task};
//!
//! let spec = CellSpec {
//!     method: MethodConfig::resolve("opride")?,
//!     task: Task::parse("maze-umaze")?,
//!     seed: 0,
//!     scale: Scale::Tiny, // a smoke test: about a second, scores mean nothing
//!     overrides: Default::default(), // every knob as the scale sets it
//! };
//! let result = run_cell(&spec, None)?;
//! assert_eq!(result.reward.map(|r| r.labels), Some(10));
//! # Ok::<(), oprl_baselines::Error>(())
//! ```
#![warn(missing_docs)]

pub mod antmaze;
pub mod cell;
pub mod cells;
pub mod chain;
pub mod error;
pub mod labels;
pub mod method;
pub mod provenance;
pub mod scale;
pub mod seeds {
    //! Seed derivation (its home is [`datasets::seed`], the lowest crate).
    pub use datasets::seed::{derive, keyed, mix};
}
pub mod stats;
pub mod sweep;
pub mod task;
pub mod workers;

pub use antmaze::{AntMazeDataset, AntMazeFile, AntMazeLayout, ANTMAZE_DATASETS};
pub use cell::{
    learn_reward, learn_reward_with, run_cell, CellResult, CellSpec, CurvePoint, LabelSession,
    LearnedReward, RewardDiagnostics, Timings,
};
pub use chain::{
    run_chain_experiment, run_chain_figure, ArmResult, ChainExperimentConfig, ChainFigure,
    ChainResults, ChainStrategy, Comparison, FigureResults, Panel,
};
pub use error::{Error, Result};
pub use labels::{LabelFormat, LabelSource, RecordedLabels, PT_SEGMENT_LENGTH};
pub use method::{MethodConfig, QuerySpec, RewardSpec};
pub use provenance::Provenance;
pub use scale::{RelabelMode, Scale, ScaleSettings, SettingsOverride};
pub use stats::{iqm, iqm_with_ci, paper_score, paper_source, spearman, stratified_bootstrap};
pub use sweep::{cell_dir, load_cell, run_sweep, summarize, Progress, ScoreSummary, SweepSpec};
pub use task::{Task, TaskEnv, METAWORLD_TASKS, TABLE_1_TASKS, TABLE_3_TASKS};
