//! `pbrl bench`: speed figures measured in one invocation, each against its baseline.
//! One module per benchmark; the helpers they share (timing, threads, the PyTorch
//! references' runner) here.

mod iql;
mod opride_selection;
mod reward_model;
mod sim;

pub use iql::{iql, iql_step_flops};
pub use opride_selection::opride_selection;
pub use reward_model::reward_model;
pub use sim::sim;

use reward_model::bench_model;

use std::time::Instant;

use datasets::{OfflineDataset, PreferenceSet};
use pref_model::{
    MemberNet, PreferenceLearner, RelabelConfig, RelabelWindow, TrainConfig, TransformerConfig,
};

/// Meta-World observation and action widths and episode length.
const OBS: usize = datasets::testing::METAWORLD_SHAPE.0;
const ACT: usize = datasets::testing::METAWORLD_SHAPE.1;
const EPISODE: usize = datasets::testing::METAWORLD_SHAPE.2;

pub use datasets::testing::{synthetic_dataset, synthetic_labels};

fn train(steps: usize, pairs: usize) -> TrainConfig {
    TrainConfig {
        steps,
        batch_pairs: pairs,
        eval_every: usize::MAX,
        ..TrainConfig::default()
    }
}

/// Seconds per training step of `members` batched members, measured over `steps` steps after
/// one warm-up step. A fit also scores its labels once after training (its report); that
/// fixed cost is taken out by timing a fit of one step and one of `1 + steps` and dividing
/// the difference, so the figure is the step alone, as the PyTorch reference times it.
fn seconds_per_step<N: MemberNet>(
    net: &N::Config,
    members: usize,
    ds: &OfflineDataset,
    labels: &PreferenceSet,
    steps: usize,
    device: &candle_core::Device,
) -> anyhow::Result<f64> {
    let mut model = bench_model::<N>(net.clone(), members, train(1, labels.len()), device)?;
    model.fit(ds, labels)?;
    let t = Instant::now();
    model.fit(ds, labels)?;
    let one = t.elapsed().as_secs_f64();
    *model.train_config_mut() = train(1 + steps, labels.len());
    let t = Instant::now();
    model.fit(ds, labels)?;
    Ok((t.elapsed().as_secs_f64() - one).max(0.0) / steps as f64)
}

/// The GPU a bench also times, when `device` names one: its name and candle device.
fn other_device(
    device: Option<nn_kernels::ComputeDevice>,
) -> anyhow::Result<Option<(nn_kernels::ComputeDevice, candle_core::Device)>> {
    match device {
        Some(d) if !d.is_cpu() => Ok(Some((d, d.candle().map_err(anyhow::Error::msg)?))),
        _ => Ok(None),
    }
}

/// The median of `v` (the upper one for an even count); `v` is sorted in place.
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Sizes candle's elementwise pool to one thread (unless the user sized it) and returns the
/// threads it has: a "1 thread" step must not borrow the second core for candle's kernels of
/// 64K elements or more, against a PyTorch reference held to one thread.
fn candle_elementwise_threads() -> usize {
    oprl_baselines::workers::limit_candle_pool(1);
    candle_core::utils::barrier_pool().n_workers() + 1
}

fn on_threads<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> anyhow::Result<T> {
    Ok(oprl_baselines::workers::on_threads(threads, f)?)
}

/// Runs a PyTorch reference script under `benches/reference/` with `PBRL_PYTHON` (default
/// `python3`); its JSON line, or `None` when torch is missing or the script fails.
fn pytorch_reference(script: &str, args: &[String]) -> Option<serde_json::Value> {
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../benches/reference")
        .join(script);
    let out = std::process::Command::new(
        std::env::var("PBRL_PYTHON").unwrap_or_else(|_| "python3".into()),
    )
    .arg(&script)
    .args(args)
    .output()
    .ok()?;
    if !out.status.success() {
        return None;
    }
    serde_json::from_slice(&out.stdout).ok()
}
