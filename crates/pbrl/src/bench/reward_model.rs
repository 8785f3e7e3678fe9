//! `pbrl bench reward-model`: reward-model training steps/s and relabelling throughput,
//! ours against the PyTorch reference in interleaved rounds.

use std::fmt::Write;
use std::time::Instant;

use datasets::{OfflineDataset, PreferenceSet};
use nn_kernels::Precision;
use pref_model::{
    relabel_rewards, MemberNet, MlpConfig, MlpNet, NeuralConfig, NeuralRewardModel, TransformerNet,
};

use super::*;

/// One model family measured by the reward-model bench.
pub(super) struct Family {
    name: &'static str,
    /// The model's name in `benches/reference/reward_step.py`.
    torch: &'static str,
    run: fn(
        usize,
        &OfflineDataset,
        &PreferenceSet,
        usize,
        Precision,
        &candle_core::Device,
    ) -> anyhow::Result<f64>,
    relabel: fn(&OfflineDataset) -> anyhow::Result<f64>,
}

pub(super) fn mlp_step(
    m: usize,
    ds: &OfflineDataset,
    l: &PreferenceSet,
    s: usize,
    precision: Precision,
    device: &candle_core::Device,
) -> anyhow::Result<f64> {
    let c = MlpConfig {
        precision,
        ..MlpConfig::default()
    };
    seconds_per_step::<MlpNet>(&c, m, ds, l, s, device)
}

pub(super) fn pt_step(
    m: usize,
    ds: &OfflineDataset,
    l: &PreferenceSet,
    s: usize,
    precision: Precision,
    device: &candle_core::Device,
) -> anyhow::Result<f64> {
    let c = TransformerConfig {
        max_episode_steps: EPISODE,
        precision,
        ..TransformerConfig::paper()
    };
    seconds_per_step::<TransformerNet>(&c, m, ds, l, s, device)
}

pub(super) fn pt_cpu_step(
    m: usize,
    ds: &OfflineDataset,
    l: &PreferenceSet,
    s: usize,
    precision: Precision,
    device: &candle_core::Device,
) -> anyhow::Result<f64> {
    let c = TransformerConfig {
        max_episode_steps: EPISODE,
        precision,
        ..TransformerConfig::small()
    };
    seconds_per_step::<TransformerNet>(&c, m, ds, l, s, device)
}

/// A Meta-World-sized model of `members` members, seed 0, on `device`.
pub(super) fn bench_model<N: MemberNet>(
    net: N::Config,
    members: usize,
    train: TrainConfig,
    device: &candle_core::Device,
) -> anyhow::Result<NeuralRewardModel<N>> {
    let config = NeuralConfig {
        net,
        members,
        seed: 0,
        aggregate: Default::default(),
        train,
    };
    Ok(NeuralRewardModel::<N>::on_device(
        config,
        OBS,
        ACT,
        device.clone(),
    )?)
}

/// Transitions relabelled per second (blocks of 100 steps).
pub(super) fn relabel_speed<N: MemberNet>(
    net: N::Config,
    ds: &OfflineDataset,
) -> anyhow::Result<f64> {
    let model = bench_model::<N>(net, 1, TrainConfig::default(), &candle_core::Device::Cpu)?;
    let cfg = RelabelConfig {
        window: RelabelWindow::Blocks { length: 100 },
        chunk: 64,
    };
    let t = Instant::now();
    let r = relabel_rewards(&model, ds, &cfg)?;
    Ok(r.len() as f64 / t.elapsed().as_secs_f64())
}

pub(super) fn mlp_relabel(ds: &OfflineDataset) -> anyhow::Result<f64> {
    relabel_speed::<MlpNet>(MlpConfig::default(), ds)
}

pub(super) fn pt_relabel(ds: &OfflineDataset) -> anyhow::Result<f64> {
    relabel_speed::<TransformerNet>(
        TransformerConfig {
            max_episode_steps: EPISODE,
            ..TransformerConfig::paper()
        },
        ds,
    )
}

pub(super) fn pt_cpu_relabel(ds: &OfflineDataset) -> anyhow::Result<f64> {
    relabel_speed::<TransformerNet>(
        TransformerConfig {
            max_episode_steps: EPISODE,
            ..TransformerConfig::small()
        },
        ds,
    )
}

pub(super) const FAMILIES: [Family; 3] = [
    Family {
        name: "MLP 3×256",
        torch: "mlp",
        run: mlp_step,
        relabel: mlp_relabel,
    },
    Family {
        name: "PT paper (256, 1 layer, 4 heads)",
        torch: "pt",
        run: pt_step,
        relabel: pt_relabel,
    },
    Family {
        name: "PT small preset (64, 1 layer, 2 heads)",
        torch: "pt-cpu",
        run: pt_cpu_step,
        relabel: pt_cpu_relabel,
    },
];

/// The PyTorch reference's seconds per step: eager, compiled (when asked and it works),
/// and both again under bf16 autocast.
pub(super) struct TorchStep {
    eager: f64,
    compiled: Option<f64>,
    bf16_eager: Option<f64>,
    bf16_compiled: Option<f64>,
}

pub(super) fn pytorch_reward_reference(
    model: &str,
    pairs: usize,
    length: usize,
    steps: usize,
    compile: bool,
    device: &str,
) -> Option<TorchStep> {
    let mut args: Vec<String> = [
        "--device",
        device,
        "--model",
        model,
        "--pairs",
        &pairs.to_string(),
        "--length",
        &length.to_string(),
        "--steps",
        &steps.to_string(),
        "--threads",
        "1",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    if compile {
        args.push("--compile".into());
    }
    args.push("--bf16".into());
    let v = pytorch_reference("reward_step.py", &args)?;
    Some(TorchStep {
        eager: v["eager_s_per_step"].as_f64()?,
        compiled: v["compiled_s_per_step"].as_f64(),
        bf16_eager: v["bf16_eager_s_per_step"].as_f64(),
        bf16_compiled: v["bf16_compiled_s_per_step"].as_f64(),
    })
}

/// Runs the reward-model bench and returns its Markdown report: for every model and size,
/// our step on one thread and on all threads, and the PyTorch reference (one thread, eager
/// and with `compile` torch.compile) measured in the same invocation.
pub fn reward_model(
    steps: usize,
    rounds: usize,
    members: usize,
    only: Option<&str>,
    compile: bool,
    device: Option<nn_kernels::ComputeDevice>,
) -> anyhow::Result<String> {
    let other = other_device(device)?;
    let cpu = candle_core::Device::Cpu;
    let elementwise = candle_elementwise_threads();
    let ds = synthetic_dataset(40, 1)?;
    let threads = std::thread::available_parallelism().map_or(1, usize::from);
    let mut out = String::new();
    let _ = writeln!(
        out,
        "# Reward-model speed\n\nobs 39, act 4 (Meta-World), AdamW; {steps} timed steps after one warm-up \
         (a fit's fixed cost, scoring its labels once, taken out by differencing two fits); \
         medians of {rounds} interleaved rounds (ours, then PyTorch, in each); \
         {threads} CPU threads available; candle CPU backend with pbrl's fused ops; candle's \
         own pool for large elementwise kernels: {elementwise} thread(s) in every column. \
         PyTorch: benches/reference/reward_step.py, one thread, same invocation.\n"
    );
    let path = nn_kernels::kernel_path();
    let _ = writeln!(
        out,
        "bf16 columns: products in bf16 with fp32 accumulation on the `{path}` kernel path \
         (PBRL_KERNELS caps it); PyTorch bf16: `torch.autocast(\"cpu\", bfloat16)`.\n"
    );
    let _ = writeln!(
        out,
        "| model | pairs × length | ours, 1 thread (s/step) | ours bf16, 1 thread | bf16 / fp32 speed-up | ours, {threads} threads | PyTorch eager, 1 thread | PyTorch compiled | PyTorch bf16 | PyTorch bf16 + compile | PyTorch eager / ours, 1 thread (range over rounds) | best PyTorch / ours bf16 |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|---|---|---|---|");
    let families: Vec<&Family> = FAMILIES
        .iter()
        .filter(|f| only.is_none_or(|o| f.name.to_lowercase().contains(&o.to_lowercase())))
        .collect();
    let mut torch_missing = false;
    let mut gpu_rows = Vec::new();
    for f in &families {
        for (pairs, length) in [(10, 50), (64, 50), (10, 100), (64, 100)] {
            let labels = synthetic_labels(&ds, pairs, length, 2)?;
            // Interleaved rounds, medians: this VM's speed drifts by ±20% over minutes, so
            // each round times ours and PyTorch's back to back.
            let (mut ones, mut alls, mut eagers, mut compileds, mut ratios) =
                (vec![], vec![], vec![], vec![], vec![]);
            let (mut bf16s, mut t_bf16s, mut t_bf16cs) = (vec![], vec![], vec![]);
            let (mut gpus, mut t_gpus, mut t_gpu_bf16s) = (vec![], vec![], vec![]);
            let fp32 = Precision::Fp32;
            for _ in 0..rounds {
                let one = on_threads(1, || (f.run)(1, &ds, &labels, steps, fp32, &cpu))??;
                ones.push(one);
                bf16s.push(on_threads(1, || {
                    (f.run)(1, &ds, &labels, steps, Precision::Bf16, &cpu)
                })??);
                alls.push((f.run)(1, &ds, &labels, steps, fp32, &cpu)?);
                if let Some((name, d)) = &other {
                    gpus.push((f.run)(1, &ds, &labels, steps, fp32, d)?);
                    let device = name.to_string();
                    if let Some(t) =
                        pytorch_reward_reference(f.torch, pairs, length, steps, false, &device)
                    {
                        t_gpus.push(t.eager);
                        t_gpu_bf16s.extend(t.bf16_eager);
                    }
                }
                if let Some(t) =
                    pytorch_reward_reference(f.torch, pairs, length, steps, compile, "cpu")
                {
                    eagers.push(t.eager);
                    ratios.push(t.eager / one);
                    compileds.extend(t.compiled);
                    t_bf16s.extend(t.bf16_eager);
                    t_bf16cs.extend(t.bf16_compiled);
                }
            }
            torch_missing |= eagers.is_empty();
            let (one, all, bf16) = (median(&mut ones), median(&mut alls), median(&mut bf16s));
            // The fastest PyTorch configuration measured, against ours in bf16.
            let best_torch = [&eagers, &compileds, &t_bf16s, &t_bf16cs]
                .iter()
                .filter(|v| !v.is_empty())
                .map(|v| median(&mut (*v).clone()))
                .fold(f64::INFINITY, f64::min);
            let cell = |v: &mut Vec<f64>| {
                if v.is_empty() {
                    "not run".to_string()
                } else {
                    format!("{:.4}", median(v))
                }
            };
            let (eager, compiled) = (cell(&mut eagers), cell(&mut compileds));
            let (t_bf16, t_bf16c) = (cell(&mut t_bf16s), cell(&mut t_bf16cs));
            let vs_best = if best_torch.is_finite() {
                format!("{:.2}×", best_torch / bf16)
            } else {
                "—".to_string()
            };
            let ratio = if ratios.is_empty() {
                "—".to_string()
            } else {
                ratios.sort_by(f64::total_cmp);
                format!(
                    "{:.2}× ({:.2}–{:.2})",
                    median(&mut ratios),
                    ratios[0],
                    ratios[ratios.len() - 1]
                )
            };
            if other.is_some() {
                let g = median(&mut gpus);
                let t = |v: &mut Vec<f64>| {
                    if v.is_empty() {
                        ("not run".to_string(), "—".to_string())
                    } else {
                        let m = median(v);
                        (format!("{m:.4}"), format!("{:.2}×", m / g))
                    }
                };
                let ((te, re), (tb, rb)) = (t(&mut t_gpus), t(&mut t_gpu_bf16s));
                gpu_rows.push(format!(
                    "| {} | {pairs} × {length} | {g:.4} | {:.2}× | {te} | {re} | {tb} | {rb} |",
                    f.name,
                    one / g
                ));
            }
            let _ = writeln!(
                out,
                "| {} | {pairs} × {length} | {one:.4} | {bf16:.4} | {:.2}× | {all:.4} | {eager} | {compiled} | {t_bf16} | {t_bf16c} | {ratio} | {vs_best} |",
                f.name,
                one / bf16,
            );
            eprintln!(
                "{} {pairs}×{length}: ours {one:.4} s/step (1 thread), {all:.4} ({threads}); PyTorch eager {eager}; ratio {ratio}",
                f.name,
            );
        }
    }
    if torch_missing {
        let _ = writeln!(
            out,
            "\nPyTorch reference: not run (`torch` not importable by `python3` or PBRL_PYTHON; see benches/reference/README.md)"
        );
    }
    if let Some((d, _)) = &other {
        let _ = writeln!(
            out,
            "\n## On {d}\n\nours: candle's composed ops on {d}, fp32; PyTorch: the same script on \
             {d} (eager, and eager under bf16 autocast), in the same rounds.\n\n\
             | model | pairs × length | ours on {d} (s/step) | ours CPU 1 thread / {d} | \
             PyTorch eager on {d} | PyTorch / ours | PyTorch bf16 on {d} | PyTorch bf16 / ours |\n\
             |---|---|---|---|---|---|---|---|"
        );
        for row in &gpu_rows {
            let _ = writeln!(out, "{row}");
        }
    }
    let _ = writeln!(
        out,
        "\n## {members} batched members against {members} sequential members (one thread)\n\n\
         As the sweeps run them: one learner per core. Each round times the {members}-member \
         ensemble's step and a one-member step back to back (sequential = {members} × the \
         latter); medians of {rounds} rounds, the per-round ratios' range in brackets.\n"
    );
    let _ = writeln!(
        out,
        "| model | pairs × length | batched s / step | sequential s / step | speed-up (range) |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|");
    for f in &families {
        for (pairs, length) in [(10, 25), (10, 50), (10, 100)] {
            let labels = synthetic_labels(&ds, pairs, length, 3)?;
            let fp32 = Precision::Fp32;
            let (mut batched, mut sequential, mut ratios) = (vec![], vec![], vec![]);
            for _ in 0..rounds {
                let b = on_threads(1, || (f.run)(members, &ds, &labels, steps, fp32, &cpu))??;
                let one = on_threads(1, || (f.run)(1, &ds, &labels, steps, fp32, &cpu))??;
                let seq = one * members as f64;
                batched.push(b);
                sequential.push(seq);
                ratios.push(seq / b);
            }
            ratios.sort_by(f64::total_cmp);
            let (lo, hi) = (ratios[0], ratios[ratios.len() - 1]);
            let (b, q, r) = (
                median(&mut batched),
                median(&mut sequential),
                median(&mut ratios),
            );
            let _ = writeln!(
                out,
                "| {} | {pairs} × {length} | {b:.4} | {q:.4} | {r:.2}× ({lo:.2}–{hi:.2}) |",
                f.name,
            );
            eprintln!(
                "{} ensemble {pairs}×{length}: batched {b:.4}, sequential {q:.4} ({r:.2}x)",
                f.name
            );
        }
    }
    let _ = writeln!(
        out,
        "\n## Relabelling throughput (windows of 100 steps, {} transitions)\n",
        ds.len()
    );
    let _ = writeln!(out, "| model | transitions / s | segments of 100 / s |");
    let _ = writeln!(out, "|---|---|---|");
    for f in &families {
        let tps = (f.relabel)(&ds)?;
        let _ = writeln!(out, "| {} | {tps:.0} | {:.1} |", f.name, tps / 100.0);
    }
    Ok(out)
}
