//! Benchmark tasks and the two declared scales of every protocol.

use serde::{Deserialize, Serialize};

use envs::{MazeConfig, MazeDatagenConfig, MazeLayout, MazeStart, PointMaze};
use offline_rl::IqlConfig;
use pref_model::TransformerConfig;
use query_strategy::RetrainSchedule;

use crate::error::{Error, Result};

/// A task a method runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", content = "layout")]
pub enum Task {
    /// The native point maze (pure Rust, no simulator).
    Maze(MazeLayout),
}

impl Task {
    /// Every task available on this build.
    pub fn all() -> Vec<Task> {
        MazeLayout::ALL.iter().map(|&l| Task::Maze(l)).collect()
    }

    /// Stable name, e.g. `maze-umaze`.
    pub fn name(self) -> String {
        match self {
            Task::Maze(l) => format!("maze-{}", l.name()),
        }
    }

    /// The task named `name`; unknown names list the valid ones.
    pub fn parse(name: &str) -> Result<Task> {
        Task::all()
            .into_iter()
            .find(|t| t.name() == name)
            .ok_or_else(|| Error::Config {
                config: "task",
                field: "name",
                problem: format!(
                    "unknown task `{name}`; expected one of {} (Meta-World tasks need the simulator bridge, not built yet)",
                    Task::all().iter().map(|t| t.name()).collect::<Vec<_>>().join(", ")
                ),
            })
    }

    /// The evaluation environment. Episodes start in a seeded random floor cell, so the
    /// success rate grades a policy over the whole maze (from one fixed start, as maze2d
    /// evaluates, a deterministic policy scores only 0 or 100).
    pub fn env(self) -> envs::Result<PointMaze> {
        match self {
            Task::Maze(layout) => PointMaze::new(MazeConfig {
                layout,
                start: MazeStart::Random,
                ..MazeConfig::default()
            }),
        }
    }

    /// The dataset recipe (seed 0: every method and seed of a sweep shares the data).
    pub fn datagen(self, scale: Scale) -> MazeDatagenConfig {
        match self {
            Task::Maze(layout) => MazeDatagenConfig {
                maze: MazeConfig {
                    layout,
                    start: MazeStart::Random,
                    ..MazeConfig::default()
                },
                episodes: scale.settings().dataset_episodes,
                ..MazeDatagenConfig::default()
            },
        }
    }

    /// The time limit.
    pub fn horizon(self) -> usize {
        match self {
            Task::Maze(l) => l.episode_steps(),
        }
    }

    /// Query segment length.
    pub fn segment_length(self) -> usize {
        25
    }

    /// The IQL preset.
    pub fn iql(self) -> IqlConfig {
        match self {
            Task::Maze(_) => IqlConfig::maze(),
        }
    }
}

/// A protocol's scale: the paper's, or one that fits a 2-core CPU (always printed with it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Scale {
    /// Reduced steps, networks and seeds.
    #[default]
    Cpu,
    /// The paper's settings (1M IQL steps, PT 256-d, 5 seeds).
    Paper,
    /// A smoke-test scale that runs a cell in about a second (tests, quick checks); its
    /// scores mean nothing.
    Tiny,
}

/// What a scale sets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScaleSettings {
    /// Episodes of generated data.
    pub dataset_episodes: usize,
    /// IQL gradient steps.
    pub iql_steps: u64,
    /// IQL hidden widths.
    pub iql_hidden: Vec<usize>,
    /// Evaluation episodes (final and along the curve).
    pub eval_episodes: usize,
    /// IQL steps between curve evaluations.
    pub eval_every: u64,
    /// Seeds per cell of a table.
    pub seeds: usize,
    /// The Preference Transformer's size.
    pub reward_net: TransformerConfig,
    /// Reward-model training per label.
    pub retrain: RetrainSchedule,
    /// Steps of each OPRL member fit.
    pub oprl_fit_steps: usize,
    /// Candidate segments the queries choose from (a seeded uniform subsample of the
    /// dataset's windows; None: all of them). Bounds the cost of VD's reward inference.
    pub max_pool: Option<usize>,
}

impl Scale {
    /// Name for report headers.
    pub fn name(self) -> &'static str {
        match self {
            Scale::Cpu => "cpu",
            Scale::Paper => "paper",
            Scale::Tiny => "tiny",
        }
    }

    /// The settings.
    pub fn settings(self) -> ScaleSettings {
        match self {
            Scale::Cpu => ScaleSettings {
                dataset_episodes: 150,
                iql_steps: 10_000,
                iql_hidden: vec![64, 64],
                eval_episodes: 20,
                eval_every: 2500,
                seeds: 3,
                reward_net: TransformerConfig {
                    embed_dim: 32,
                    heads: 1,
                    ff_dim: 64,
                    pref_attn_dim: 32,
                    ..TransformerConfig::cpu()
                },
                retrain: RetrainSchedule::PerLabel {
                    steps_per_label: 10,
                },
                oprl_fit_steps: 50,
                max_pool: Some(300),
            },
            Scale::Tiny => ScaleSettings {
                dataset_episodes: 30,
                iql_steps: 300,
                iql_hidden: vec![16, 16],
                eval_episodes: 4,
                eval_every: 100,
                seeds: 2,
                reward_net: TransformerConfig {
                    embed_dim: 8,
                    heads: 1,
                    ff_dim: 16,
                    pref_attn_dim: 8,
                    ..TransformerConfig::cpu()
                },
                retrain: RetrainSchedule::PerLabel { steps_per_label: 2 },
                oprl_fit_steps: 3,
                max_pool: Some(40),
            },
            Scale::Paper => ScaleSettings {
                dataset_episodes: 1000,
                iql_steps: 1_000_000,
                iql_hidden: vec![256, 256],
                eval_episodes: 100,
                eval_every: 50_000,
                seeds: 5,
                reward_net: TransformerConfig::paper(),
                retrain: RetrainSchedule::PAPER,
                oprl_fit_steps: 10_000,
                max_pool: None,
            },
        }
    }
}

impl std::str::FromStr for Scale {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "cpu" => Ok(Scale::Cpu),
            "paper" => Ok(Scale::Paper),
            "tiny" => Ok(Scale::Tiny),
            _ => Err(Error::Config {
                config: "scale",
                field: "name",
                problem: format!("unknown scale `{s}`; expected cpu, paper or tiny"),
            }),
        }
    }
}
