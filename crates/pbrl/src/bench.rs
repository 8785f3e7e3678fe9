//! `pbrl bench`: speed figures measured in one invocation, each against its baseline.

use std::fmt::Write;
use std::time::Instant;

use datasets::{
    DatasetBuilder, LabelRecord, OfflineDataset, PreferenceLabel, PreferenceSet, Segment,
    Transition, WeightedSegment,
};
use pref_model::{
    relabel_rewards, MemberNet, MlpConfig, MlpNet, NeuralConfig, NeuralRewardModel,
    PreferenceLearner, RelabelConfig, RelabelWindow, TrainConfig, TransformerConfig,
    TransformerNet,
};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;

/// Meta-World observation and action widths and episode length.
const OBS: usize = 39;
const ACT: usize = 4;
const EPISODE: usize = 500;

/// A random dataset of `episodes` Meta-World-sized episodes.
pub fn synthetic_dataset(episodes: usize, seed: u64) -> anyhow::Result<OfflineDataset> {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut b = DatasetBuilder::new(OBS, ACT, true);
    for _ in 0..episodes {
        for t in 0..EPISODE {
            let o: Vec<f32> = (0..OBS).map(|_| rng.sample(StandardNormal)).collect();
            let a: Vec<f32> = (0..ACT).map(|_| rng.sample(StandardNormal)).collect();
            b.push(Transition {
                observation: &o,
                action: &a,
                next_observation: &o,
                reward: Some(o[0]),
                terminal: false,
                timeout: t + 1 == EPISODE,
            })?;
        }
        b.end_episode();
    }
    Ok(b.finish(
        "synthetic-bench",
        serde_json::json!({ "episodes": episodes, "seed": seed }),
    )?)
}

/// `pairs` random labelled pairs of segments of `length` steps.
pub fn synthetic_labels(
    ds: &OfflineDataset,
    pairs: usize,
    length: usize,
    seed: u64,
) -> anyhow::Result<PreferenceSet> {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut set = PreferenceSet::new();
    for round in 0..pairs {
        let mut item = || {
            let e = rng.random_range(0..ds.num_episodes());
            let s = rng.random_range(0..=EPISODE - length);
            WeightedSegment::unweighted(Segment::new(e, s, length))
        };
        let (first, second) = (item(), item());
        set.push(LabelRecord {
            first,
            second,
            label: if round % 2 == 0 {
                PreferenceLabel::First
            } else {
                PreferenceLabel::Second
            },
            dataset_hash: ds.hash().into(),
            segment_length: length,
            teacher: "synthetic".into(),
            strategy: "bench".into(),
            round,
            seed,
        })?;
    }
    Ok(set)
}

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
) -> anyhow::Result<f64> {
    let mut model = bench_model::<N>(net.clone(), members, train(1, labels.len()))?;
    model.fit(ds, labels)?;
    let t = Instant::now();
    model.fit(ds, labels)?;
    let one = t.elapsed().as_secs_f64();
    *model.train_config_mut() = train(1 + steps, labels.len());
    let t = Instant::now();
    model.fit(ds, labels)?;
    Ok((t.elapsed().as_secs_f64() - one).max(0.0) / steps as f64)
}

/// One model family measured by the reward-model bench.
struct Family {
    name: &'static str,
    /// The model's name in `benches/reference/reward_step.py`.
    torch: &'static str,
    run: fn(usize, &OfflineDataset, &PreferenceSet, usize) -> anyhow::Result<f64>,
    relabel: fn(&OfflineDataset) -> anyhow::Result<f64>,
}

fn mlp_step(m: usize, ds: &OfflineDataset, l: &PreferenceSet, s: usize) -> anyhow::Result<f64> {
    seconds_per_step::<MlpNet>(&MlpConfig::default(), m, ds, l, s)
}

fn pt_step(m: usize, ds: &OfflineDataset, l: &PreferenceSet, s: usize) -> anyhow::Result<f64> {
    let c = TransformerConfig {
        max_episode_steps: EPISODE,
        ..TransformerConfig::paper()
    };
    seconds_per_step::<TransformerNet>(&c, m, ds, l, s)
}

fn pt_cpu_step(m: usize, ds: &OfflineDataset, l: &PreferenceSet, s: usize) -> anyhow::Result<f64> {
    let c = TransformerConfig {
        max_episode_steps: EPISODE,
        ..TransformerConfig::cpu()
    };
    seconds_per_step::<TransformerNet>(&c, m, ds, l, s)
}

/// A Meta-World-sized model of `members` members, seed 0.
fn bench_model<N: MemberNet>(
    net: N::Config,
    members: usize,
    train: TrainConfig,
) -> anyhow::Result<NeuralRewardModel<N>> {
    let config = NeuralConfig {
        net,
        members,
        seed: 0,
        aggregate: Default::default(),
        train,
    };
    Ok(NeuralRewardModel::<N>::new(config, OBS, ACT)?)
}

/// Transitions relabelled per second (blocks of 100 steps).
fn relabel_speed<N: MemberNet>(net: N::Config, ds: &OfflineDataset) -> anyhow::Result<f64> {
    let model = bench_model::<N>(net, 1, TrainConfig::default())?;
    let cfg = RelabelConfig {
        window: RelabelWindow::Blocks { length: 100 },
        chunk: 64,
    };
    let t = Instant::now();
    let r = relabel_rewards(&model, ds, &cfg)?;
    Ok(r.len() as f64 / t.elapsed().as_secs_f64())
}

fn mlp_relabel(ds: &OfflineDataset) -> anyhow::Result<f64> {
    relabel_speed::<MlpNet>(MlpConfig::default(), ds)
}

fn pt_relabel(ds: &OfflineDataset) -> anyhow::Result<f64> {
    relabel_speed::<TransformerNet>(
        TransformerConfig {
            max_episode_steps: EPISODE,
            ..TransformerConfig::paper()
        },
        ds,
    )
}

fn pt_cpu_relabel(ds: &OfflineDataset) -> anyhow::Result<f64> {
    relabel_speed::<TransformerNet>(
        TransformerConfig {
            max_episode_steps: EPISODE,
            ..TransformerConfig::cpu()
        },
        ds,
    )
}

const FAMILIES: [Family; 3] = [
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
        name: "PT cpu preset (64, 1 layer, 2 heads)",
        torch: "pt-cpu",
        run: pt_cpu_step,
        relabel: pt_cpu_relabel,
    },
];

/// The median of `v` (the upper one for an even count); `v` is sorted in place.
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Sizes candle's own worker pool to one thread, unless `CANDLE_NUM_THREADS` says otherwise,
/// and returns the threads it has. candle runs elementwise kernels of 64K elements or more
/// on that pool, which it sizes once per process (from `CANDLE_NUM_THREADS`, else
/// `RAYON_NUM_THREADS`, else the cores), whatever rayon pool the caller runs in: left at its
/// default, a "1 thread" step would borrow the second core for them, against a PyTorch
/// reference held to one thread. Has an effect only before candle's first such kernel.
fn candle_elementwise_threads() -> usize {
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
    candle_core::utils::barrier_pool().n_workers() + 1
}

/// Runs `f` on a rayon pool of `threads` threads (candle's kernels and ours take their
/// parallelism from the pool they run in), each flushing denormals as training does on its
/// own thread.
fn on_threads<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> anyhow::Result<T> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .start_handler(|_| nn_kernels::flush_denormals())
        .build()?;
    Ok(pool.install(f))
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

/// The PyTorch reference's eager seconds per step (and compiled, when asked and it works).
fn pytorch_reward_reference(
    model: &str,
    pairs: usize,
    length: usize,
    steps: usize,
    compile: bool,
) -> Option<(f64, Option<f64>)> {
    let mut args: Vec<String> = [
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
    let v = pytorch_reference("reward_step.py", &args)?;
    Some((
        v["eager_s_per_step"].as_f64()?,
        v["compiled_s_per_step"].as_f64(),
    ))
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
) -> anyhow::Result<String> {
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
    let _ = writeln!(
        out,
        "| model | pairs × length | ours, 1 thread (s/step) | ours, {threads} threads | PyTorch eager, 1 thread | PyTorch compiled, 1 thread | PyTorch eager / ours, 1 thread (range over rounds) |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|");
    let families: Vec<&Family> = FAMILIES
        .iter()
        .filter(|f| only.is_none_or(|o| f.name.to_lowercase().contains(&o.to_lowercase())))
        .collect();
    let mut torch_missing = false;
    for f in &families {
        for (pairs, length) in [(10, 50), (64, 50), (10, 100), (64, 100)] {
            let labels = synthetic_labels(&ds, pairs, length, 2)?;
            // Interleaved rounds, medians: this VM's speed drifts by ±20% over minutes, so
            // each round times ours and PyTorch's back to back.
            let (mut ones, mut alls, mut eagers, mut compileds, mut ratios) =
                (vec![], vec![], vec![], vec![], vec![]);
            for _ in 0..rounds {
                let one = on_threads(1, || (f.run)(1, &ds, &labels, steps))??;
                ones.push(one);
                alls.push((f.run)(1, &ds, &labels, steps)?);
                if let Some((e, c)) =
                    pytorch_reward_reference(f.torch, pairs, length, steps, compile)
                {
                    eagers.push(e);
                    ratios.push(e / one);
                    compileds.extend(c);
                }
            }
            torch_missing |= eagers.is_empty();
            let (one, all) = (median(&mut ones), median(&mut alls));
            let cell = |v: &mut Vec<f64>| {
                if v.is_empty() {
                    "not run".to_string()
                } else {
                    format!("{:.4}", median(v))
                }
            };
            let (eager, compiled) = (cell(&mut eagers), cell(&mut compileds));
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
            let _ = writeln!(
                out,
                "| {} | {pairs} × {length} | {one:.4} | {all:.4} | {eager} | {compiled} | {ratio} |",
                f.name,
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
    let _ = writeln!(
        out,
        "\n## {members} batched members against {members} sequential members (10 pairs × 50)\n"
    );
    let _ = writeln!(
        out,
        "| model | batched s / step | sequential s / step | speed-up |"
    );
    let _ = writeln!(out, "|---|---|---|---|");
    let labels = synthetic_labels(&ds, 10, 50, 3)?;
    for f in &families {
        let batched = (f.run)(members, &ds, &labels, steps)?;
        let single = (f.run)(1, &ds, &labels, steps)?;
        let sequential = single * members as f64;
        let _ = writeln!(
            out,
            "| {} | {batched:.4} | {sequential:.4} | {:.2}× |",
            f.name,
            sequential / batched
        );
        eprintln!(
            "{} ensemble: batched {batched:.4}, sequential {sequential:.4}",
            f.name
        );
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
        ..TransformerConfig::cpu()
    };
    let model = bench_model::<TransformerNet>(net, members, TrainConfig::default())?;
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
        "# OPRIDE selection round\n\n|D_aug| = {} ({} base segments of 50 steps × 10 weightings), M = {members} PT members (cpu preset), OB k = 0.1, VD Eq. 9.\n",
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

fn iql_agents(agents: usize, ds: &OfflineDataset, seed: u64) -> anyhow::Result<offline_rl::Iql> {
    let config = offline_rl::IqlConfig {
        seed,
        ..offline_rl::IqlConfig::metaworld()
    };
    let data = offline_rl::IqlData::new(ds, offline_rl::RewardSource::Dataset, &config)?;
    Ok(offline_rl::Iql::new(config, data, agents)?)
}

/// Seconds per step of `agents` batched IQL agents, after `warmup` steps.
fn iql_seconds_per_step(
    agents: usize,
    threads: usize,
    ds: &OfflineDataset,
    steps: usize,
) -> anyhow::Result<f64> {
    use offline_rl::OfflineAlgorithm;
    let mut iql = iql_agents(agents, ds, 1)?;
    iql.set_threads(threads);
    for _ in 0..steps.div_ceil(10).max(3) {
        iql.step()?;
    }
    let t = Instant::now();
    iql.steps(steps as u64)?;
    Ok(t.elapsed().as_secs_f64() / steps as f64)
}

/// The PyTorch reference's updates/s (eager, compiled) when `torch` is importable.
fn pytorch_iql_reference(steps: usize) -> Option<(f64, Option<f64>)> {
    let args = [
        "--steps".to_string(),
        steps.to_string(),
        "--threads".into(),
        "1".into(),
    ];
    let v = pytorch_reference("iql_step.py", &args)?;
    Some((
        v["eager_updates_per_s"].as_f64()?,
        v["compiled_updates_per_s"].as_f64(),
    ))
}

/// `pbrl bench iql`: updates/s at the Meta-World sizes for K = 1 and K batched agents, the
/// same K run sequentially, two single-threaded agents on two cores, the FLOP rate against
/// the machine's sgemm rate, and the PyTorch reference when `torch` is importable.
pub fn iql(steps: usize, agents: usize) -> anyhow::Result<String> {
    let ds = synthetic_dataset(20, 7)?;
    let gflops = nn_kernels::measure_sgemm_gflops(1024, 1.0);
    let flops = iql_step_flops(OBS, ACT, &[256, 256], 256);
    // Three interleaved rounds, medians: this VM's speed drifts by ±20% over a minute.
    let kn = steps.div_ceil(agents).max(20);
    let (mut t1s, mut tks, mut tk2s, mut twos) = (vec![], vec![], vec![], vec![]);
    for _ in 0..3 {
        t1s.push(iql_seconds_per_step(1, 1, &ds, steps)?);
        tks.push(iql_seconds_per_step(agents, 1, &ds, kn)?);
        tk2s.push(iql_seconds_per_step(agents, 2, &ds, kn)?);
        let per_thread = std::thread::scope(|s| -> anyhow::Result<Vec<f64>> {
            let handles: Vec<_> = (0..2)
                .map(|_| s.spawn(|| iql_seconds_per_step(1, 1, &ds, steps)))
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
    let mut r = String::new();
    writeln!(r, "IQL update at Meta-World sizes: obs {OBS}, act {ACT}, batch 256, 2x256 ReLU, twin Q + V + actor")?;
    writeln!(
        r,
        "machine sgemm (1024^2, 1 thread): {gflops:.1} GFLOP/s; one IQL step = {:.0} MFLOP",
        flops / 1e6
    )?;
    writeln!(
        r,
        "medians of 3 interleaved rounds; {steps} timed updates per K = 1 run, {kn} per agent for K = {agents}"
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
    row(&mut r, "2 x (K = 1), one agent per core", two_core)?;
    writeln!(r)?;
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
    match pytorch_iql_reference(steps) {
        Some((eager, compiled)) => {
            writeln!(r, "PyTorch reference (same invocation, 1 thread): eager {eager:.1} updates/s -> ours {:.2}x", 1.0 / t1 / eager)?;
            if let Some(c) = compiled {
                writeln!(r, "PyTorch torch.compile: {c:.1} updates/s -> ours {:.2}x", 1.0 / t1 / c)?;
            }
        }
        None => writeln!(
            r,
            "PyTorch reference: not run (`torch` not importable by `python3`; see benches/reference/README.md)"
        )?,
    }
    Ok(r)
}

/// The bridge benchmark's deterministic action of copy `k` at step `t` (the Python
/// reference uses the same pattern).
fn sim_action(t: usize, k: usize, dim: usize) -> Vec<f32> {
    (0..dim)
        .map(|j| ((t * 7 + k * 3 + j) % 11) as f32 / 5.0 - 1.0)
        .collect()
}

/// Environment steps per second through the bridge with `copies` environments per server,
/// `steps` steps in all (episodes reset as they end).
fn bridge_steps_per_s(
    task: &envs::sim::SimTask,
    copies: usize,
    steps: usize,
    python: &std::path::Path,
) -> anyhow::Result<f64> {
    let mut env = envs::sim::SimEnv::new(task.clone(), copies, python)?;
    let ad = env.spec().act_dim;
    let seeds: Vec<u64> = (0..copies as u64).collect();
    env.reset_all(&seeds)?;
    let rounds = steps.div_ceil(copies);
    let start = Instant::now();
    for t in 0..rounds {
        let actions: Vec<f32> = (0..copies).flat_map(|k| sim_action(t, k, ad)).collect();
        let out = env.step_all(&actions)?;
        if out.iter().any(|s| s.terminated || s.truncated) {
            env.reset_all(&seeds)?;
        }
    }
    Ok((rounds * copies) as f64 / start.elapsed().as_secs_f64())
}

/// Steps per second of the same loop in Python, in process (`benches/reference/sim_step.py`).
fn raw_python_steps_per_s(task: &str, steps: usize, python: &std::path::Path) -> Option<f64> {
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../benches/reference/sim_step.py");
    let out = std::process::Command::new(python)
        .arg(&script)
        .args(["--task", task, "--steps", &steps.to_string()])
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).ok()?;
    v["steps_per_s"].as_f64()
}

/// A policy that always returns the same action (evaluation timing: the simulator's cost).
struct ConstantPolicy {
    obs_dim: usize,
    action: Vec<f32>,
}

impl envs::Policy for ConstantPolicy {
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    fn act_dim(&self) -> usize {
        self.action.len()
    }
    fn act(&self, _: &[f32]) -> envs::Result<Vec<f32>> {
        Ok(self.action.clone())
    }
    fn sample(&self, o: &[f32], _: &mut dyn rand::RngCore) -> envs::Result<Vec<f32>> {
        self.act(o)
    }
}

/// `pbrl bench sim`: steps/s of the simulator bridge with one environment per call and with
/// `batch` environments per call, against raw Python stepping of the same environment in
/// the same invocation; and the wall time of an `eval_episodes`-episode evaluation on every
/// core (one server per worker).
pub fn sim(task: &str, steps: usize, batch: usize, eval_episodes: usize) -> anyhow::Result<String> {
    let python = envs::sim::python(&|m| eprintln!("pbrl: {m}"))?;
    let sim_task = envs::sim::SimTask::parse(task);
    // Warm-up: the first server start imports the simulator (seconds).
    bridge_steps_per_s(&sim_task, 1, 10, &python)?;
    let single = bridge_steps_per_s(&sim_task, 1, steps, &python)?;
    let batched = bridge_steps_per_s(&sim_task, batch, steps, &python)?;
    let raw = raw_python_steps_per_s(task, steps, &python);
    let mut out = String::new();
    let _ = writeln!(
        out,
        "Simulator bridge, `{task}`, {steps} steps, one process (steps/s, higher is better)\n"
    );
    let _ = writeln!(out, "| stepping | steps/s | vs raw Python |");
    let _ = writeln!(out, "|---|---|---|");
    let ratio = |x: f64| raw.map_or("–".to_string(), |r| format!("{:.2}×", x / r));
    if let Some(r) = raw {
        let _ = writeln!(out, "| raw Python, in process | {r:.0} | 1.00× |");
    }
    let _ = writeln!(
        out,
        "| bridge, 1 env per call | {single:.0} | {} |",
        ratio(single)
    );
    let _ = writeln!(
        out,
        "| bridge, {batch} envs per call | {batched:.0} | {} |",
        ratio(batched)
    );
    if raw.is_none() {
        let _ = writeln!(
            out,
            "\n(raw Python reference unavailable: {} could not run benches/reference/sim_step.py)",
            python.display()
        );
    }
    if eval_episodes > 0 {
        let probe = envs::sim::SimEnv::new(sim_task.clone(), 1, &python)?;
        let policy = ConstantPolicy {
            obs_dim: probe.spec().obs_dim,
            action: vec![0.0; probe.spec().act_dim],
        };
        let horizon = envs::Env::max_episode_steps(&probe);
        drop(probe);
        let t = Instant::now();
        let report = envs::evaluate(
            || envs::sim::SimEnv::new(sim_task.clone(), 1, &python),
            &policy,
            &envs::EvalConfig {
                episodes: eval_episodes,
                ..envs::EvalConfig::default()
            },
        )?;
        let _ = writeln!(
            out,
            "\nEvaluation: {eval_episodes} episodes of up to {horizon} steps on {} workers in {:.1} s ({:.0} steps/s; server start-up included)",
            std::thread::available_parallelism().map_or(1, usize::from),
            t.elapsed().as_secs_f64(),
            report.mean_length * eval_episodes as f64 / t.elapsed().as_secs_f64()
        );
    }
    Ok(out)
}
