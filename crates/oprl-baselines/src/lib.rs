//! # oprl-baselines
//!
//! The methods and experiments of pbrl as compositions of the component crates; no new
//! math lives here. So far: the didactic chain-MDP experiment ([`chain`]) that compares
//! random weighted with random unweighted queries (Fig. 2d, 7, 10 of the paper).
#![warn(missing_docs)]

pub mod cell;
pub mod chain;
pub mod error;
pub mod method;
pub mod seeds;
pub mod sweep;
pub mod task;

pub use cell::{run_cell, CellResult, CellSpec, CurvePoint, RewardDiagnostics, Timings};
pub use chain::{
    run_chain_experiment, run_chain_figure, ArmResult, ChainExperimentConfig, ChainFigure,
    ChainResults, ChainStrategy, Comparison, FigureResults, Panel,
};
pub use error::{Error, Result};
pub use method::{MethodConfig, QuerySpec, RewardSpec};
pub use sweep::{cell_dir, load_cell, run_sweep, summarize, Progress, ScoreSummary, SweepSpec};
pub use task::{Scale, ScaleSettings, Task};
