//! What the three ablation examples share: run OPRIDE and a variant with one module switched
//! off on the same data and seeds, and print how well each learned reward ranks held-out
//! segment pairs (and, with `--full`, the IQL score of the whole cell).
//!
//! The binaries `ablation-ob`, `ablation-vd` and `ablation-rw` each show one switch:
//! `cargo run --release -p ablations --bin ablation-ob [-- --seeds N --full --extra]`.
//! The default (one seed, the module on and off) takes under a minute on 2 cores; one seed
//! shows the mechanics, not a result: use `--seeds 5` for that.

use anyhow::Context;

use envs::MazeLayout;
use oprl_baselines::workers::parallel_map;
use oprl_baselines::{
    learn_reward, run_cell, CellSpec, MethodConfig, RewardDiagnostics, Scale, SettingsOverride,
    Task,
};

/// Command-line options every ablation example takes.
#[derive(Debug, Clone, Copy)]
pub struct Options {
    /// Seeds per variant.
    pub seeds: u64,
    /// Also train IQL and evaluate (the whole cell, about 30 s per seed and variant).
    pub full: bool,
    /// Also run the example's extra variant (the printed Eq. 13, Rademacher weights).
    pub extra: bool,
}

impl Options {
    /// Parses `--seeds N`, `--full` and `--extra`.
    pub fn from_args() -> anyhow::Result<Options> {
        let mut options = Options {
            seeds: 1,
            full: false,
            extra: false,
        };
        let mut args = std::env::args().skip(1);
        while let Some(a) = args.next() {
            match a.as_str() {
                "--full" => options.full = true,
                "--extra" => options.extra = true,
                "--seeds" => {
                    let n = args.next().context("--seeds needs a number")?;
                    options.seeds = n
                        .parse()
                        .with_context(|| format!("--seeds must be a number, got {n:?}"))?;
                }
                other => anyhow::bail!(
                    "unknown argument {other:?}; expected --seeds N, --full or --extra"
                ),
            }
        }
        Ok(options)
    }
}

/// Mean and sample standard deviation.
fn mean_std(values: &[f64]) -> (f64, f64) {
    let (mean, std, _) = oprl_baselines::stats::mean_std_se(values);
    (mean, std)
}

/// Runs every variant on the u-maze (CPU scale) for `options.seeds` seeds, both cores
/// busy, and prints one row per variant; `extra` joins them when `options.extra` is set.
pub fn compare(
    variants: &[MethodConfig],
    extra: Option<MethodConfig>,
    options: Options,
) -> anyhow::Result<()> {
    let mut variants = variants.to_vec();
    if options.extra {
        variants.extend(extra);
    }
    // One single-threaded learner per core beats two threads per learner on small models.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    let task = Task::Maze(MazeLayout::Umaze);
    let scale = Scale::Cpu;
    // The cpu scale with a lighter reward fit and IQL, so that the default run stays under a
    // minute (the mechanics, not a result; printed in the header).
    let overrides = SettingsOverride {
        steps_per_label: Some(10),
        max_pool: Some(300),
        iql_steps: Some(10_000),
        ..SettingsOverride::default()
    };
    let dataset = task.dataset(&scale.settings().with(&overrides)?)?.0;
    let specs: Vec<CellSpec> = variants
        .iter()
        .flat_map(|m| {
            let overrides = &overrides;
            (0..options.seeds).map(move |seed| CellSpec {
                method: m.clone(),
                task,
                seed,
                scale,
                overrides: overrides.clone(),
            })
        })
        .collect();
    let outcomes = parallel_map(specs.len(), 0, |i| {
        let spec = &specs[i];
        if options.full {
            let cell = run_cell(spec, None)?;
            let reward = cell.reward.clone().unwrap_or(RewardDiagnostics {
                labels: 0,
                label_accuracy: 0.0,
                reward_correlation: 0.0,
                pair_accuracy: 0.0,
                round_losses: Vec::new(),
                label_loss: None,
                recorded: None,
            });
            Ok((reward, Some(cell.score)))
        } else {
            Ok((learn_reward(spec, &dataset)?.diagnostics, None))
        }
    })?;
    println!(
        "u-maze, scale cpu with {}, {} seeds; held-out pair accuracy and reward correlation (mean ± std){}",
        overrides.describe(),
        options.seeds,
        if options.full { ", IQL score" } else { "" }
    );
    for (v, variant) in variants.iter().enumerate() {
        let rows = &outcomes[v * options.seeds as usize..(v + 1) * options.seeds as usize];
        let acc: Vec<f64> = rows.iter().map(|(d, _)| d.pair_accuracy).collect();
        let corr: Vec<f64> = rows.iter().map(|(d, _)| d.reward_correlation).collect();
        let (am, asd) = mean_std(&acc);
        let (cm, csd) = mean_std(&corr);
        print!(
            "{:<22} pair accuracy {am:.3} ± {asd:.3}   correlation {cm:.3} ± {csd:.3}",
            variant.name
        );
        let scores: Vec<f64> = rows.iter().filter_map(|(_, s)| *s).collect();
        if !scores.is_empty() {
            let (sm, ssd) = mean_std(&scores);
            print!("   score {sm:.1} ± {ssd:.1}");
        }
        println!();
    }
    Ok(())
}
