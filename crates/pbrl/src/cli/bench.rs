//! `pbrl bench`: the speed figures, each against its baseline in the same run.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Subcommand};

/// What `pbrl bench` measures.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Reward-model training steps/s (MLP, PT paper, PT small preset), batched vs sequential
    /// ensemble members, relabelling throughput.
    RewardModel(RewardModelBenchArgs),
    /// One OPRIDE selection round (|D_aug| ≈ 10 000, M PT members at the CPU preset), reward
    /// inference and selection timed apart.
    OprideSelection {
        /// Ensemble members.
        #[arg(long, default_value_t = 5)]
        members: usize,
    },
    /// Simulator bridge steps/s, one and several environments per call, against raw Python
    /// stepping of the same environment; evaluation wall time.
    Sim {
        /// A Meta-World task (`push-v3`) or a Gymnasium id (`AntMaze_UMaze-v4`).
        #[arg(long, default_value = "push-v3")]
        task: String,
        /// Environment steps per measurement.
        #[arg(long, default_value_t = 2000)]
        steps: usize,
        /// Environments per call in the batched measurement.
        #[arg(long, default_value_t = 8)]
        batch: usize,
        /// Episodes of the timed evaluation (0: skip it).
        #[arg(long, default_value_t = 50)]
        eval_episodes: usize,
    },
    /// IQL updates/s at the Meta-World sizes: K = 1, K batched agents vs K sequential runs,
    /// one agent per core, FLOP rate vs the machine's sgemm, and the PyTorch reference.
    Iql {
        /// Timed updates of the K = 1 run.
        #[arg(long, default_value_t = 300)]
        steps: usize,
        /// Agents of the batched run.
        #[arg(long, default_value_t = 5)]
        agents: usize,
        /// Also time the composed candle path on this device (`cuda[:N]`; the path on
        /// candle's CPU device is always timed beside the fused kernels).
        #[arg(long)]
        device: Option<nn_kernels::ComputeDevice>,
    },
}

/// Flags of `pbrl bench reward-model`.
#[derive(Debug, Args)]
pub struct RewardModelBenchArgs {
    /// Timed training steps per measurement (after one warm-up step).
    #[arg(long, default_value_t = 3)]
    pub steps: usize,
    /// Interleaved rounds of ours and PyTorch's per size (medians are reported).
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// Ensemble members for the batched-vs-sequential comparison.
    #[arg(long, default_value_t = 5)]
    pub members: usize,
    /// Only the models whose name contains this (e.g. `mlp`, `pt cpu`).
    #[arg(long)]
    pub only: Option<String>,
    /// Also time the PyTorch reference under torch.compile (slow to compile).
    #[arg(long)]
    pub torch_compile: bool,
    /// Also write the Markdown report here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also time each model's step on this device (`cuda[:N]`: candle's composed ops there),
    /// a column beside the CPU's.
    #[arg(long)]
    pub device: Option<nn_kernels::ComputeDevice>,
}

/// Runs one benchmark and prints its report.
pub(super) fn run(cmd: &BenchCommand) -> anyhow::Result<()> {
    match cmd {
        BenchCommand::OprideSelection { members } => {
            anyhow::ensure!(*members >= 1, "--members must be at least 1");
            say!("{}", crate::bench::opride_selection(*members)?);
            Ok(())
        }
        BenchCommand::Sim {
            task,
            steps,
            batch,
            eval_episodes,
        } => {
            anyhow::ensure!(
                *steps >= 1 && *batch >= 1,
                "--steps and --batch must be at least 1"
            );
            say!(
                "{}",
                crate::bench::sim(task, *steps, *batch, *eval_episodes)?
            );
            Ok(())
        }
        BenchCommand::Iql {
            steps,
            agents,
            device,
        } => {
            anyhow::ensure!(
                *steps >= 1 && *agents >= 1,
                "--steps and --agents must be at least 1"
            );
            say!("{}", crate::bench::iql(*steps, *agents, *device)?);
            Ok(())
        }
        BenchCommand::RewardModel(a) => {
            anyhow::ensure!(
                a.steps >= 1 && a.members >= 1 && a.rounds >= 1,
                "--steps, --rounds and --members must be at least 1"
            );
            let report = crate::bench::reward_model(
                a.steps,
                a.rounds,
                a.members,
                a.only.as_deref(),
                a.torch_compile,
                a.device,
            )?;
            say!("{report}");
            if let Some(path) = &a.out {
                std::fs::write(path, &report)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            Ok(())
        }
    }
}
