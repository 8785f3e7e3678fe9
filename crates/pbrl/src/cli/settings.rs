//! The settings flags shared by `pbrl run` and every sweep.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

/// Changes to a scale's settings, shared by `run` and the sweeps: a JSON file of
/// `SettingsOverride` fields, then the flags (which win). Every cell saves what it ran with.
#[derive(Debug, Clone, Default, Args)]
pub struct SettingsArgs {
    /// JSON file of settings overrides (`{"iql_steps": 50000, "segment_length": 100}`;
    /// unknown fields are rejected).
    #[arg(long = "settings", value_name = "FILE")]
    pub file: Option<PathBuf>,
    /// Query segment length in steps (Fig. 8/9: 100 and 200).
    #[arg(long)]
    pub segment_length: Option<usize>,
    /// Stride between candidate windows (default: half the segment length).
    #[arg(long)]
    pub window_stride: Option<usize>,
    /// Candidate segments subsampled from the dataset's windows (0: all of them).
    #[arg(long)]
    pub pool: Option<usize>,
    /// Reward-model training steps per label gathered.
    #[arg(long)]
    pub steps_per_label: Option<usize>,
    /// Preference pairs per reward-model minibatch.
    #[arg(long)]
    pub batch_pairs: Option<usize>,
    /// Relabelling window: `blocks` or `sliding` (the official PT's).
    #[arg(long, value_parser = parse_relabel)]
    pub relabel: Option<oprl_baselines::RelabelMode>,
    /// IQL gradient steps.
    #[arg(long)]
    pub iql_steps: Option<u64>,
    /// IQL hidden widths (comma-separated, e.g. 256,256).
    #[arg(long, value_delimiter = ',')]
    pub iql_hidden: Option<Vec<usize>>,
    /// IQL standardises observations (true / false).
    #[arg(long)]
    pub normalize_observations: Option<bool>,
    /// Evaluation episodes.
    #[arg(long)]
    pub eval_episodes: Option<usize>,
    /// End evaluation episodes at their first success (true / false), as Meta-World's own
    /// evaluation does: the same success rate for less simulation; the return is then the
    /// return up to the success.
    #[arg(long)]
    pub eval_until_success: Option<bool>,
    /// Episodes of generated data.
    #[arg(long)]
    pub dataset_episodes: Option<usize>,
    /// Arithmetic of IQL's and the reward model's products: `fp32` or `bf16` (AMX where
    /// the CPU has it; results record the kernel path).
    #[arg(long)]
    pub precision: Option<nn_kernels::Precision>,
    /// Where IQL and the reward models train: `cpu` (the fused kernels) or `cuda[:N]`
    /// (candle's ops on GPU N; a build with `--features cuda`).
    #[arg(long)]
    pub device: Option<nn_kernels::ComputeDevice>,
    /// Where the datasets you have are read from: for the AntMaze tasks (`pbrl table 2`),
    /// `antmaze-umaze-v2.hdf5` …, D4RL's download names (`Ant_maze_u-maze_…_sparse_fixed.hdf5`),
    /// or a Minari datasets root holding `D4RL/antmaze/umaze-v1` … (`~/.minari/datasets`).
    #[arg(long, value_name = "DIR")]
    pub data_dir: Option<PathBuf>,
    /// Answer the queries from recorded human labels instead of the scripted teacher:
    /// `pt:DIR` (the Preference Transformer's `human_label/`, one folder per dataset,
    /// 100-step segments) or `unirlhf:DIR` (Uni-RLHF's `<dataset>_human_labels/` folders,
    /// the segment length their file names state), or `pbrl:FILE` (a `labels.json` of
    /// `pbrl label serve` or a run). The strategies choose among the recorded pairs; PT's
    /// and Uni-RLHF's labels index the D4RL files.
    #[arg(long, value_name = "FORMAT:DIR", value_parser = parse_labels)]
    pub labels: Option<oprl_baselines::LabelSource>,
}

fn parse_labels(s: &str) -> Result<oprl_baselines::LabelSource, String> {
    oprl_baselines::LabelSource::parse(s).map_err(|e| e.to_string())
}

fn parse_relabel(s: &str) -> Result<oprl_baselines::RelabelMode, String> {
    serde_json::from_value(serde_json::Value::String(s.into()))
        .map_err(|_| format!("expected `blocks` or `sliding`, found `{s}`"))
}

impl SettingsArgs {
    /// The overrides: the file's, then the flags'.
    pub fn overrides(&self) -> anyhow::Result<oprl_baselines::SettingsOverride> {
        let mut o: oprl_baselines::SettingsOverride = match &self.file {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("reading settings {}", path.display()))?;
                datasets::json::from_str(&text)
                    .map_err(|e| anyhow::anyhow!("parsing settings {}: {e}", path.display()))?
            }
            None => Default::default(),
        };
        macro_rules! flag {
            ($($flag:ident => $field:ident),*) => {$(
                if let Some(v) = &self.$flag {
                    o.$field = Some(v.clone());
                }
            )*};
        }
        flag!(
            segment_length => segment_length,
            window_stride => window_stride,
            pool => max_pool,
            steps_per_label => steps_per_label,
            batch_pairs => batch_pairs,
            relabel => relabel,
            iql_steps => iql_steps,
            iql_hidden => iql_hidden,
            normalize_observations => iql_normalize_observations,
            eval_episodes => eval_episodes,
            eval_until_success => eval_until_success,
            dataset_episodes => dataset_episodes,
            precision => precision,
            device => device
        );
        if let Some(dir) = &self.data_dir {
            // Absolute, so that cells computed elsewhere (a cluster's array tasks) find it.
            let abs = std::fs::canonicalize(dir)
                .with_context(|| format!("--data-dir {}", dir.display()))?;
            anyhow::ensure!(
                abs.is_dir(),
                "--data-dir {}: not a directory",
                dir.display()
            );
            o.data_dir = Some(abs);
        }
        if let Some(source) = &self.labels {
            o.labels = Some(
                oprl_baselines::labels::absolute(source)
                    .with_context(|| format!("--labels {source}"))?,
            );
        }
        Ok(o)
    }
}
