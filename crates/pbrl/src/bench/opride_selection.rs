//! `pbrl bench opride-selection`: one OPRIDE selection round, reward inference and VD
//! timed apart.

use std::fmt::Write;
use std::time::Instant;

use datasets::WeightedSegment;
use pref_model::TransformerNet;
use rand::rngs::StdRng;
use rand::SeedableRng;

use super::*;

/// One OPRIDE selection round over `D_aug` (RW with 10 weightings per base segment, OB, VD)
/// with `members` PT members at the CPU preset: reward inference and selection timed apart.
pub fn opride_selection(members: usize) -> anyhow::Result<String> {
    use query_strategy::{
        selection_values, value_difference_select, OprideConfig, OprideStrategy, VdForm,
    };
    let ds = synthetic_dataset(40, 1)?;
    let pool = ds.windows(50, 20);
    let strategy = OprideStrategy::new(OprideConfig::default())?;
    let aug = strategy.augmented_pool(&pool, &mut StdRng::seed_from_u64(3));
    let net = TransformerConfig {
        max_episode_steps: EPISODE,
        ..TransformerConfig::small()
    };
    let model = bench_model::<TransformerNet>(
        net,
        members,
        TrainConfig::default(),
        &candle_core::Device::Cpu,
    )?;
    let mut bases: Vec<usize> = aug.iter().map(|x| x.0).collect();
    bases.sort_unstable();
    bases.dedup();
    let t = Instant::now();
    let items: Vec<WeightedSegment> = bases.iter().map(|&b| pool[b].into()).collect();
    let batch = datasets::SegmentBatch::gather(&ds, &items)?;
    let rewards = pref_model::EnsembleRewardModel::member_step_rewards(&model, &batch)?;
    let inference = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let rows: Vec<usize> = aug
        .iter()
        .map(|(b, _)| bases.binary_search(b).unwrap_or(0))
        .collect();
    let values = selection_values(rewards, batch.steps, &rows, &aug, &pool, Some(0.1), false);
    let choice = value_difference_select(&values, VdForm::Eq9, |a, b| a == b);
    let selection = t.elapsed().as_secs_f64();
    anyhow::ensure!(choice.is_some(), "VD found no pair");
    let mut out = String::new();
    let _ = writeln!(
        out,
        "# OPRIDE selection round\n\n|D_aug| = {} ({} base segments of 50 steps × 10 weightings), M = {members} PT members (small preset), OB k = 0.1, VD Eq. 9.\n",
        aug.len(),
        bases.len()
    );
    let _ = writeln!(out, "| part | seconds |\n|---|---|");
    let _ = writeln!(
        out,
        "| reward inference (once per base segment) | {inference:.3} |"
    );
    let _ = writeln!(out, "| values + VD selection (O(M²·n)) | {selection:.4} |");
    let _ = writeln!(out, "| total | {:.3} |", inference + selection);
    Ok(out)
}
