//! # oprl-baselines
//!
//! The methods and experiments of pbrl as compositions of the component crates; no new
//! math lives here. So far: the didactic chain-MDP experiment ([`chain`]) that compares
//! random weighted with random unweighted queries (Fig. 2d, 7, 10 of the paper).
#![warn(missing_docs)]

pub mod chain;
pub mod error;
pub mod seeds;

pub use chain::{
    run_chain_experiment, run_chain_figure, ArmResult, ChainExperimentConfig, ChainFigure,
    ChainResults, ChainStrategy, Comparison, FigureResults, Panel,
};
pub use error::{Error, Result};
