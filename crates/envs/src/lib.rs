//! # envs
//!
//! Environments for pbrl: the [`Env`] and [`Policy`] vocabulary; native environments in
//! pure Rust — the didactic chain MDP of the paper's Appendix E ([`chain`]) with exact
//! planning ([`tabular`]), and a continuous point-mass maze on the D4RL layouts ([`maze`])
//! with its scripted waypoint controller and dataset generator; and the evaluation harness
//! ([`mod@evaluate`]) that runs seeded episodes of a policy over the cores.
#![warn(missing_docs)]

pub mod chain;
pub mod env;
pub mod error;
pub mod evaluate;
pub mod maze;
pub mod policy;
pub mod sim;
pub mod tabular;

pub use chain::{ChainConfig, ChainMdp};
pub use env::{BoxSpace, Env, Step};
pub use error::{Error, Result};
pub use evaluate::{evaluate, run_episode, EpisodeResult, EvalConfig, EvalReport};
pub use maze::{
    generate_maze_dataset, MazeConfig, MazeDatagenConfig, MazeLayout, MazeStart, PointMaze,
    WaypointController,
};
pub use policy::Policy;
