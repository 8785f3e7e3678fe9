//! The book's tutorial walkthrough as one program, step by step through the component
//! crates: make a dataset, pick a query strategy, label with a simulated teacher (or by
//! hand), train a reward model, relabel, run IQL, evaluate.
//!
//! `cargo run --release -p walkthrough [-- --out DIR] [-- --by-hand]`. It writes
//! `DIR/dataset.npz` and `DIR/labels.json` (default `DIR` = `target/walkthrough`), which the
//! `reward-from-labels` example reads.

use std::path::PathBuf;

use anyhow::Context;

fn main() -> anyhow::Result<()> {
    let mut out = PathBuf::from("target/walkthrough");
    let mut by_hand = false;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--by-hand" => by_hand = true,
            "--out" => out = args.next().context("--out needs a directory")?.into(),
            other => anyhow::bail!("unknown argument {other:?}; expected --out DIR or --by-hand"),
        }
    }
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;

    // ANCHOR: dataset
    use envs::{generate_maze_dataset, MazeConfig, MazeDatagenConfig, MazeLayout, MazeStart};

    // A mixed-quality u-maze dataset from the scripted waypoint controller: half the
    // episodes drive to the goal, half to random cells, with action noise and ε-random
    // actions. The reward column is kept for the simulated teacher and for diagnostics;
    // nothing below trains on it.
    let maze = MazeConfig {
        layout: MazeLayout::Umaze,
        start: MazeStart::Random,
        ..MazeConfig::default()
    };
    let generated = generate_maze_dataset(&MazeDatagenConfig {
        maze: maze.clone(),
        episodes: 150,
        seed: 0,
        ..MazeDatagenConfig::default()
    })?;
    let dataset = generated.dataset;
    println!(
        "dataset: {} steps in {} episodes, {:.0}% of them reach the goal",
        dataset.len(),
        dataset.num_episodes(),
        100.0 * generated.success_rate
    );
    datasets::write_npz(&dataset, out.join("dataset.npz"), true)?;
    // ANCHOR_END: dataset

    // ANCHOR: pool
    // The candidates: windows of 25 steps every 12 steps, subsampled to 300 so that the
    // ensemble's inference over the randomly weighted pool stays cheap on a CPU.
    let all = dataset.windows(25, 12);
    let stride = (all.len() / 300).max(1);
    let pool: Vec<datasets::Segment> = all.into_iter().step_by(stride).take(300).collect();
    // ANCHOR_END: pool

    // ANCHOR: strategy
    use query_strategy::{OprideConfig, OprideStrategy};

    // OPRIDE with all three modules at the paper's settings: random clipped-Gaussian weights
    // (RW), the optimistic bonus k = 0.1 (OB) and Eq. 9 value-difference selection (VD).
    let mut strategy = OprideStrategy::new(OprideConfig::default())?;
    // ANCHOR_END: strategy

    // ANCHOR: model
    use pref_model::TransformerRewardModel;
    use pref_model::{NeuralConfig, RewardAggregate, TrainConfig, TransformerConfig};

    // Five Preference Transformer members at a CPU size, combined as μ + 0.1σ for IQL.
    let mut model = TransformerRewardModel::new(
        NeuralConfig {
            net: TransformerConfig {
                embed_dim: 32,
                heads: 1,
                ff_dim: 64,
                pref_attn_dim: 32,
                max_episode_steps: maze.layout.episode_steps(),
                ..TransformerConfig::small()
            },
            members: 5,
            seed: 1,
            aggregate: RewardAggregate::Optimistic { k: 0.1 },
            train: TrainConfig {
                batch_pairs: 16,
                ..TrainConfig::default()
            },
        },
        dataset.obs_dim(),
        dataset.act_dim(),
    )?;
    // ANCHOR_END: model

    // ANCHOR: label
    use datasets::{LabelJournal, PreferenceSet};
    use query_strategy::{
        run_query_loop_journaled, HumanTeacher, QueryLoopConfig, RetrainSchedule, ScriptedTeacher,
        Teacher,
    };

    // Ten queries; 10 × c training steps before the c-th refit. Every answer is appended to
    // the journal (and synced) the moment it is given, so an interrupted labelling session
    // resumes where it stopped and no label is ever lost.
    let config = QueryLoopConfig {
        budget: 10,
        seed: 2,
        retrain: RetrainSchedule::PerLabel {
            steps_per_label: 10,
        },
        warm_start: true,
    };
    let (mut journal, mut labels): (LabelJournal, PreferenceSet) =
        LabelJournal::open(out.join("labels.journal"), &dataset)?;
    let stdin = std::io::stdin();
    let mut teacher: Box<dyn Teacher> = if by_hand {
        Box::new(HumanTeacher::new("you", stdin.lock(), std::io::stdout()))
    } else {
        Box::new(ScriptedTeacher::default())
    };
    let summary = run_query_loop_journaled(
        &dataset,
        &pool,
        &mut strategy,
        teacher.as_mut(),
        &mut model,
        &mut labels,
        Some(&mut journal),
        &config,
        |_, _| Ok(()),
    )?;
    labels.save(out.join("labels.json"))?;
    let (_, accuracy) = model.evaluate(&dataset, &labels)?;
    println!(
        "labels: {} asked, {} answered; the ensemble agrees with {:.0}% of them",
        summary.asked,
        summary.labelled,
        100.0 * accuracy
    );
    // ANCHOR_END: label

    // ANCHOR: relabel
    use pref_model::{relabel_rewards, RelabelConfig, RelabelWindow};

    // Per-step rewards μ + 0.1σ for every transition, read out in 25-step blocks like the
    // segments the model was trained on.
    let rewards = relabel_rewards(
        &model,
        &dataset,
        &RelabelConfig {
            window: RelabelWindow::Blocks { length: 25 },
            chunk: 256,
        },
    )?;
    // ANCHOR_END: relabel

    // ANCHOR: iql
    use offline_rl::TrainLoopConfig;
    use offline_rl::{train, Iql, IqlConfig, IqlData, NoHooks, OfflineAlgorithm, RewardSource};

    let iql_config = IqlConfig {
        hidden: vec![64, 64],
        steps: 10_000,
        seed: 3,
        ..IqlConfig::maze()
    };
    let data = IqlData::new(&dataset, RewardSource::Shared(&rewards), &iql_config)?;
    let mut iql = Iql::new(iql_config.clone(), data, 1)?;
    train(
        &mut iql,
        &TrainLoopConfig {
            steps: iql_config.steps,
            log_every: 2_500,
            ..TrainLoopConfig::default()
        },
        &mut NoHooks,
    )?;
    // ANCHOR_END: iql

    // ANCHOR: evaluate
    use envs::{evaluate, EvalConfig, PointMaze};

    let policy = iql.policy(0);
    let report = evaluate(
        || PointMaze::new(maze.clone()),
        &policy,
        &EvalConfig {
            episodes: 20,
            ..EvalConfig::default()
        },
    )?;
    println!(
        "IQL on the learned reward: success {:.0}% over {} episodes (mean return {:.1})",
        report.score,
        report.episodes.len(),
        report.mean_return
    );
    // ANCHOR_END: evaluate
    Ok(())
}
