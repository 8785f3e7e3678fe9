//! # envs
//!
//! Environments for pbrl: the [`Env`] and [`Policy`] vocabulary; native environments in
//! pure Rust — the didactic chain MDP of the paper's Appendix E ([`chain`]) with exact
//! planning ([`tabular`]), and a continuous point-mass maze on the D4RL layouts ([`maze`])
//! with its scripted waypoint controller and dataset generator; and the evaluation harness
//! ([`mod@evaluate`]) that runs seeded episodes of a policy over the cores.
//!
//! ```
//! use envs::{evaluate, Env, EvalConfig, MazeConfig, MazeDatagenConfig, Policy, PointMaze};
//!
//! // A seeded, mixed-quality dataset from the scripted controller ...
//! let data = envs::generate_maze_dataset(&MazeDatagenConfig {
//!     episodes: 4,
//!     ..MazeDatagenConfig::default()
//! })?;
//! assert_eq!(data.dataset.num_episodes(), 4);
//!
//! // ... and a policy of your own evaluated on the same maze.
//! struct StandStill;
//! impl Policy for StandStill {
//!     fn obs_dim(&self) -> usize { 4 }
//!     fn act_dim(&self) -> usize { 2 }
//!     fn act(&self, _: &[f32]) -> envs::Result<Vec<f32>> { Ok(vec![0.0, 0.0]) }
//!     fn sample(&self, o: &[f32], _: &mut dyn rand::RngCore) -> envs::Result<Vec<f32>> {
//!         self.act(o)
//!     }
//! }
//! let env = || PointMaze::new(MazeConfig::default());
//! assert_eq!(env()?.observation_space().dim(), 4);
//! let report = evaluate(env, &StandStill, &EvalConfig { episodes: 3, ..EvalConfig::default() })?;
//! assert_eq!(report.episodes.len(), 3);
//! # Ok::<(), envs::Error>(())
//! ```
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
