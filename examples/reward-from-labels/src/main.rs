//! Train a reward model from files, depending on `pref-model` alone: a dataset (`.npz` or
//! D4RL `.hdf5`) and a pbrl label file (`labels.json`; Preference Transformer and Uni-RLHF
//! pickles import into one with `datasets::import_pt_labels` / `import_unirlhf_labels`).
//!
//! `cargo run --release -p reward-from-labels [-- DATASET LABELS]`; the defaults are the
//! files the `walkthrough` example writes under `target/walkthrough/`.

use std::path::PathBuf;

use anyhow::Context;

// ANCHOR: all
use pref_model::datasets::{read_d4rl_hdf5, read_npz, PreferenceSet};
use pref_model::{
    pearson, relabel_rewards, MlpConfig, MlpRewardModel, NeuralConfig, PreferenceLearner,
    RelabelConfig, RelabelWindow, RewardAggregate, TrainConfig,
};

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let dataset_path: PathBuf = args
        .next()
        .unwrap_or_else(|| "target/walkthrough/dataset.npz".into())
        .into();
    let labels_path: PathBuf = args
        .next()
        .unwrap_or_else(|| "target/walkthrough/labels.json".into())
        .into();
    let hint = "pass DATASET LABELS, or run `cargo run --release -p walkthrough` first";
    let dataset = match dataset_path.extension().and_then(|e| e.to_str()) {
        Some("npz") => read_npz(&dataset_path),
        _ => read_d4rl_hdf5(&dataset_path),
    }
    .with_context(|| format!("reading the dataset ({hint})"))?;
    // Checks every label's segments against this dataset (hash, episode, bounds).
    let labels = PreferenceSet::load_for(&labels_path, &dataset)
        .with_context(|| format!("reading the labels ({hint})"))?;
    let Some(first) = labels.records().first() else {
        anyhow::bail!("{} holds no labels", labels_path.display());
    };
    let segment_length = first.segment_length;

    // An ensemble of three MLP rewards, trained on every label.
    let mut model = MlpRewardModel::new(
        NeuralConfig {
            net: MlpConfig {
                hidden: vec![64, 64],
                ..MlpConfig::default()
            },
            members: 3,
            seed: 0,
            aggregate: RewardAggregate::Mean,
            train: TrainConfig {
                steps: 500,
                ..TrainConfig::default()
            },
        },
        dataset.obs_dim(),
        dataset.act_dim(),
    )?;
    let report = model.fit(&dataset, &labels)?;
    println!(
        "{} labels: loss {:.3}, label accuracy {:.2} after {} steps",
        labels.len(),
        report.loss,
        report.accuracy,
        report.iterations
    );

    // Per-step rewards for every transition, e.g. to hand to an offline RL learner.
    let rewards = relabel_rewards(
        &model,
        &dataset,
        &RelabelConfig {
            window: RelabelWindow::Blocks {
                length: segment_length,
            },
            chunk: 256,
        },
    )?;
    if let Some(truth) = &dataset.columns().rewards {
        println!(
            "correlation of the learned and the file's per-step rewards: {:.3}",
            pearson(&rewards, truth)
        );
    }
    Ok(())
}
// ANCHOR_END: all
