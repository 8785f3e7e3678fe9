//! The reward models on a CUDA GPU (built only with the `cuda` feature; each test says so
//! and returns when the machine has no GPU): candle's composed ops there against the fused
//! CPU kernels, from the same initial weights.
//!
//! Tolerances: both paths compute in fp32 and differ in the order of their sums (cuBLAS
//! and candle's CUDA reductions against gemm and the fused row kernels), about 1e-6
//! relative per op. On the CPU the composed path stays within 4e-7 of the fused one after
//! 60 IQL steps (`offline-rl`'s tests); a few hundred Adam steps on a reward model can
//! compound that where gradients are at the rounding level, so a fit is compared by what
//! it produced — its held-out loss and accuracy — at 1e-2, and the untrained forward pass
//! entry by entry at 1e-4.

use candle_core::Device;
use datasets::{OfflineDataset, WeightedSegment};

use crate::mlp::MlpConfig;
use crate::model::{EnsembleRewardModel, PreferenceLearner};
use crate::neural::{MemberNet, NeuralConfig, NeuralRewardModel};
use crate::test_support::{labels_with, planted_with};
use crate::tests_neural::{self, assert_every_parameter_gets_a_gradient, split};

fn gpu() -> Option<Device> {
    match Device::new_cuda(0) {
        Ok(d) => Some(d),
        Err(e) => {
            eprintln!("no CUDA device ({e}): skipped");
            None
        }
    }
}

fn reward(s: &[f32]) -> f64 {
    f64::from(s[0].sin() + 0.5 * s[1] * s[1] - s[2])
}

/// The test suite's MLP and PT configurations, two members each, PT without dropout: the two
/// paths draw their dropout masks from different generators.
fn configs(
    steps: usize,
) -> (
    NeuralConfig<MlpConfig>,
    NeuralConfig<crate::TransformerConfig>,
) {
    let mut pt = tests_neural::pt(2, steps, 4);
    pt.net.dropout = 0.0;
    (tests_neural::mlp(2, steps, 3), pt)
}

fn check<N: MemberNet>(cfg: NeuralConfig<N::Config>, ds: &OfflineDataset, device: &Device)
where
    N::Config: Clone,
{
    let all = labels_with(ds, 300, 10, 32, false, false);
    let (train, test) = split(&all, 240);
    let cpu = NeuralRewardModel::<N>::new(cfg.clone(), 4, 1).unwrap();
    let mut gpu = NeuralRewardModel::<N>::on_device(cfg, 4, 1, device.clone()).unwrap();

    // Same initial weights, same forward pass; every parameter gets a gradient on the GPU.
    let items: Vec<WeightedSegment> = train
        .records()
        .iter()
        .take(8)
        .flat_map(|r| [r.first.clone(), r.second.clone()])
        .collect();
    let batch = datasets::SegmentBatch::gather(ds, &items).unwrap();
    let (a, b) = (
        cpu.member_step_rewards(&batch).unwrap(),
        gpu.member_step_rewards(&batch).unwrap(),
    );
    for (x, y) in a.iter().flatten().zip(b.iter().flatten()) {
        assert!((x - y).abs() <= 1e-4 * x.abs().max(1.0), "{x} vs {y}");
    }
    assert_every_parameter_gets_a_gradient(&mut gpu, &batch, "on the GPU");

    // The same fit on both: the same held-out loss and accuracy within the tolerance.
    let mut cpu = NeuralRewardModel::<N>::new(cpu.config().clone(), 4, 1).unwrap();
    let mut gpu =
        NeuralRewardModel::<N>::on_device(gpu.config().clone(), 4, 1, device.clone()).unwrap();
    cpu.fit(ds, &train).unwrap();
    gpu.fit(ds, &train).unwrap();
    let (c, g) = (
        cpu.evaluate(ds, &test).unwrap(),
        gpu.evaluate(ds, &test).unwrap(),
    );
    eprintln!("{}: cpu (loss, acc) {c:?}, gpu {g:?}", N::KIND);
    assert!(
        (c.0 - g.0).abs() <= 1e-2 * c.0.abs().max(0.1),
        "{c:?} vs {g:?}"
    );
    assert!((c.1 - g.1).abs() <= 0.02, "{c:?} vs {g:?}");
}

#[test]
fn reward_models_on_cuda_match_the_fused_cpu_kernels() {
    let Some(device) = gpu() else { return };
    let ds = planted_with(4, 60, 10, 31, reward);
    let (mlp, pt) = configs(200);
    check::<crate::mlp::MlpNet>(mlp, &ds, &device);
    check::<crate::transformer::TransformerNet>(pt, &ds, &device);
}
