//! `pbrl bench iql`: IQL updates/s, batched against sequential agents, FLOP rate against the
//! machine's sgemm, and the PyTorch reference.

use std::fmt::Write;
use std::time::Instant;

use datasets::OfflineDataset;
use nn_kernels::Precision;

use super::*;

/// Analytic multiply–add FLOPs of one IQL step of one agent (forward passes of the target
/// critics and both value passes, forward and backward of critics, value and actor;
/// backward = weight gradients everywhere plus input gradients of all but the first layer).
pub fn iql_step_flops(obs: usize, act: usize, hidden: &[usize], batch: usize) -> f64 {
    use nn_kernels::MlpShape;
    let bwd = |s: &MlpShape| {
        let w = s.widths();
        let dw: f64 = w
            .windows(2)
            .map(|p| 2.0 * (p[0] * p[1] * batch) as f64)
            .sum();
        let dx: f64 = w
            .windows(2)
            .skip(1)
            .map(|p| 2.0 * (p[0] * p[1] * batch) as f64)
            .sum();
        dw + dx
    };
    let q = MlpShape::new(obs + act, hidden, 1);
    let v = MlpShape::new(obs, hidden, 1);
    let a = MlpShape::new(obs, hidden, act);
    let fwd = |s: &MlpShape| s.forward_flops(batch);
    2.0 * fwd(&q) + 2.0 * fwd(&v) + 2.0 * (fwd(&q) + bwd(&q)) + bwd(&v) + fwd(&a) + bwd(&a)
}

pub(super) fn iql_agents(
    agents: usize,
    ds: &OfflineDataset,
    seed: u64,
    precision: Precision,
) -> anyhow::Result<offline_rl::Iql> {
    let config = offline_rl::IqlConfig {
        seed,
        precision,
        ..offline_rl::IqlConfig::metaworld()
    };
    let data = offline_rl::IqlData::new(ds, offline_rl::RewardSource::Dataset, &config)?;
    Ok(offline_rl::Iql::new(config, data, agents)?)
}

/// Where a timed IQL run steps: the fused kernels, or candle's composed ops on a device.
#[derive(Debug, Clone)]
pub(super) enum IqlPath {
    /// The fused kernels at a precision.
    Fused(Precision),
    /// candle's ops, composed, on this device (fp32).
    Composed(candle_core::Device),
}

/// Seconds per step of `agents` batched IQL agents on `path`, after a warm-up.
pub(super) fn iql_seconds_per_step(
    agents: usize,
    threads: usize,
    ds: &OfflineDataset,
    steps: usize,
    path: IqlPath,
) -> anyhow::Result<f64> {
    use offline_rl::OfflineAlgorithm;
    let mut iql = match path {
        IqlPath::Fused(precision) => iql_agents(agents, ds, 1, precision)?,
        IqlPath::Composed(device) => {
            let mut iql = iql_agents(agents, ds, 1, Precision::Fp32)?;
            iql.use_candle_device(device)?;
            iql
        }
    };
    iql.set_threads(threads);
    for _ in 0..steps.div_ceil(10).max(3) {
        iql.step()?;
    }
    let t = Instant::now();
    iql.steps(steps as u64)?;
    Ok(t.elapsed().as_secs_f64() / steps as f64)
}

/// The PyTorch reference's updates/s when `torch` is importable: eager and torch.compile,
/// each in fp32 and under bf16 autocast (`None` where a configuration failed, e.g.
/// torch.compile without a C++ compiler).
pub(super) struct TorchIql {
    eager: f64,
    compiled: Option<f64>,
    bf16_eager: Option<f64>,
    bf16_compiled: Option<f64>,
}

impl TorchIql {
    /// One line per PyTorch configuration: its updates/s and each of `ours` (name,
    /// updates/s) as a multiple of it.
    fn write_against(&self, r: &mut String, ours: &[(&str, f64)]) -> std::fmt::Result {
        for (name, ups) in [
            ("eager", Some(self.eager)),
            ("torch.compile", self.compiled),
            ("bf16 autocast", self.bf16_eager),
            ("bf16 autocast + torch.compile", self.bf16_compiled),
        ] {
            match ups {
                Some(u) => {
                    let ratios: Vec<String> = ours
                        .iter()
                        .map(|(n, o)| format!("{n} {:.2}x", o / u))
                        .collect();
                    writeln!(
                        r,
                        "- {name}: {u:.1} updates/s -> ours {}",
                        ratios.join(", ")
                    )?;
                }
                None => writeln!(r, "- {name}: not run (see the script's error field)")?,
            }
        }
        Ok(())
    }
}

/// The reference on `device` (`cpu`, one thread, or a GPU such as `cuda:0`).
pub(super) fn pytorch_iql_reference(steps: usize, device: &str) -> Option<TorchIql> {
    let args = [
        "--steps".to_string(),
        steps.to_string(),
        "--threads".into(),
        "1".into(),
        "--device".into(),
        device.into(),
    ];
    let v = pytorch_reference("iql_step.py", &args)?;
    Some(TorchIql {
        eager: v["eager_updates_per_s"].as_f64()?,
        compiled: v["compiled_updates_per_s"].as_f64(),
        bf16_eager: v["bf16_eager_updates_per_s"].as_f64(),
        bf16_compiled: v["bf16_compiled_updates_per_s"].as_f64(),
    })
}

/// `pbrl bench iql`: updates/s at the Meta-World sizes for K = 1 and K batched agents, the
/// same K run sequentially, two single-threaded agents on two cores, the FLOP rate against
/// the machine's sgemm rate, and the PyTorch reference when `torch` is importable.
///
/// candle's composed path (the one a GPU runs) is timed at K = 1 on candle's CPU device,
/// and on `device` when one is named.
pub fn iql(
    steps: usize,
    agents: usize,
    device: Option<nn_kernels::ComputeDevice>,
) -> anyhow::Result<String> {
    let other = other_device(device)?;
    // The composed row is "one thread" as the others: candle's elementwise pool too.
    let elementwise = candle_elementwise_threads();
    let ds = synthetic_dataset(20, 7)?;
    let gflops = nn_kernels::measure_sgemm_gflops(1024, 1.0);
    let flops = iql_step_flops(OBS, ACT, &[256, 256], 256);
    // Three interleaved rounds, medians: this VM's speed drifts by ±20% over a minute.
    let kn = steps.div_ceil(agents).max(20);
    let fp32 = IqlPath::Fused(Precision::Fp32);
    let bf16 = IqlPath::Fused(Precision::Bf16);
    let path = nn_kernels::kernel_path();
    let (mut t1s, mut tks, mut tk2s, mut twos) = (vec![], vec![], vec![], vec![]);
    let (mut b1s, mut bks, mut c1s, mut d1s) = (vec![], vec![], vec![], vec![]);
    for _ in 0..3 {
        t1s.push(iql_seconds_per_step(1, 1, &ds, steps, fp32.clone())?);
        b1s.push(iql_seconds_per_step(1, 1, &ds, steps, bf16.clone())?);
        // On one thread as the fused rows: candle's CPU ops would otherwise spread over
        // every core (its rayon pool), which on a busy machine costs more than it gains.
        let composed = IqlPath::Composed(candle_core::Device::Cpu);
        c1s.push(on_threads(1, || {
            iql_seconds_per_step(1, 1, &ds, steps, composed)
        })??);
        if let Some((_, d)) = &other {
            let on_device = IqlPath::Composed(d.clone());
            d1s.push(iql_seconds_per_step(1, 1, &ds, steps, on_device)?);
        }
        tks.push(iql_seconds_per_step(agents, 1, &ds, kn, fp32.clone())?);
        bks.push(iql_seconds_per_step(agents, 1, &ds, kn, bf16.clone())?);
        tk2s.push(iql_seconds_per_step(agents, 2, &ds, kn, fp32.clone())?);
        let per_thread = std::thread::scope(|s| -> anyhow::Result<Vec<f64>> {
            let handles: Vec<_> = (0..2)
                .map(|_| s.spawn(|| iql_seconds_per_step(1, 1, &ds, steps, fp32.clone())))
                .collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join()
                        .map_err(|_| anyhow::anyhow!("bench thread panicked"))?
                })
                .collect()
        })?;
        twos.push(per_thread.iter().map(|t| 1.0 / t).sum::<f64>());
    }
    let (t1, tk, tk2, two_core) = (
        median(&mut t1s),
        median(&mut tks),
        median(&mut tk2s),
        median(&mut twos),
    );
    let (b1, bk, c1) = (median(&mut b1s), median(&mut bks), median(&mut c1s));
    let mut r = String::new();
    writeln!(r, "IQL update at Meta-World sizes: obs {OBS}, act {ACT}, batch 256, 2x256 ReLU, twin Q + V + actor")?;
    writeln!(
        r,
        "machine sgemm (1024^2, 1 thread): {gflops:.1} GFLOP/s; one IQL step = {:.0} MFLOP",
        flops / 1e6
    )?;
    writeln!(
        r,
        "medians of 3 interleaved rounds; {steps} timed updates per K = 1 run, {kn} per agent for K = {agents}; candle's elementwise pool: {elementwise} thread(s)"
    )?;
    writeln!(r)?;
    writeln!(
        r,
        "| configuration | updates/s (agent-steps) | GFLOP/s | % of sgemm |"
    )?;
    writeln!(r, "|---|---|---|---|")?;
    let row = |r: &mut String, name: &str, ups: f64| -> std::fmt::Result {
        writeln!(
            r,
            "| {name} | {ups:.1} | {:.1} | {:.0}% |",
            ups * flops / 1e9,
            100.0 * ups * flops / 1e9 / gflops
        )
    };
    row(&mut r, "K = 1, one thread", 1.0 / t1)?;
    row(
        &mut r,
        &format!("K = 1, one thread, bf16 ({path})"),
        1.0 / b1,
    )?;
    row(
        &mut r,
        &format!("K = {agents} batched, one thread"),
        agents as f64 / tk,
    )?;
    row(
        &mut r,
        &format!("K = {agents} batched, two threads"),
        agents as f64 / tk2,
    )?;
    row(
        &mut r,
        &format!("K = {agents} as {agents} sequential K = 1 runs"),
        1.0 / t1,
    )?;
    row(
        &mut r,
        &format!("K = {agents} batched, one thread, bf16 ({path})"),
        agents as f64 / bk,
    )?;
    row(&mut r, "2 x (K = 1), one agent per core", two_core)?;
    row(
        &mut r,
        "K = 1, one thread, candle's composed ops (the GPU path, on the CPU)",
        1.0 / c1,
    )?;
    if let Some((d, _)) = &other {
        // The CPU's sgemm is no yardstick for a GPU: its FLOP rate only.
        let ups = 1.0 / median(&mut d1s);
        writeln!(
            r,
            "| K = 1, candle's composed ops on {d} | {ups:.1} | {:.1} | – |",
            ups * flops / 1e9
        )?;
    }
    writeln!(r)?;
    writeln!(
        r,
        "fused kernels vs candle's composed ops, both on the CPU, K = 1: {:.2}x",
        c1 / t1
    )?;
    if let Some((d, _)) = &other {
        writeln!(
            r,
            "{d} (composed) vs the fused CPU kernels, K = 1: {:.2}x",
            t1 / median(&mut d1s)
        )?;
    }
    writeln!(
        r,
        "bf16 kernel path: {path} (PBRL_KERNELS caps it; fp32 means bf16 requests run in fp32); bf16 vs fp32, K = 1: {:.2}x, K = {agents} batched: {:.2}x",
        t1 / b1,
        tk / bk
    )?;
    writeln!(
        r,
        "K = {agents} batched vs {agents} sequential K = 1 runs: {:.2}x on one thread, {:.2}x on two",
        agents as f64 * t1 / tk,
        agents as f64 * t1 / tk2
    )?;
    writeln!(
        r,
        "two cores (one agent each) vs one: {:.2}x",
        two_core * t1
    )?;
    match pytorch_iql_reference(steps, "cpu") {
        Some(torch) => {
            writeln!(r, "PyTorch reference (same invocation, 1 thread), ours fp32 / ours bf16 against each:")?;
            torch.write_against(&mut r, &[("fp32", 1.0 / t1), ("bf16", 1.0 / b1)])?;
        }
        None => writeln!(
            r,
            "PyTorch reference: not run (`torch` not importable by `python3`; see benches/reference/README.md)"
        )?,
    }
    if let Some((d, _)) = &other {
        let ours = 1.0 / median(&mut d1s);
        match pytorch_iql_reference(steps, &d.to_string()) {
            Some(torch) => {
                writeln!(r, "PyTorch on {d} (same invocation), ours composed on {d} against each:")?;
                torch.write_against(&mut r, &[("composed", ours)])?;
            }
            None => writeln!(
                r,
                "PyTorch on {d}: not run (`torch` with CUDA not importable by `python3` or PBRL_PYTHON)"
            )?,
        }
    }
    Ok(r)
}
