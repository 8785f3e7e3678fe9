//! One cell of a comparison: dataset → queries → reward model → relabelling → IQL →
//! evaluation, with its diagnostics, learning curve and wall-time breakdown. Nothing here
//! is new math: every step is a library call.

use std::path::Path;
use std::time::Instant;

use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use datasets::{LabelJournal, OfflineDataset, PreferenceLabel, PreferenceSet};
use envs::{evaluate, EvalConfig};
use offline_rl::{
    train, Iql, IqlConfig, IqlData, OfflineAlgorithm, RewardSource, TrainHooks, TrainLoopConfig,
};
use pref_model::{
    pair_accuracy, pearson, relabel_rewards, NeuralConfig, PreferenceLearner, RelabelConfig,
    RelabelWindow, TrainConfig, TransformerRewardModel,
};
use query_strategy::{
    run_oprl, run_query_loop_journaled, selection_diagnostics, DisagreementStrategy,
    OprideStrategy, OprlSchedule, QueryLoopConfig, QueryStrategy, RecordedTeacher, ScriptedTeacher,
    SelectionDiagnostics, Teacher, UniformStrategy,
};

use crate::antmaze::AntMazeLayout;
use crate::error::{Error, Result};
use crate::method::{MethodConfig, QuerySpec, RewardSpec};
use crate::provenance::Provenance;
use crate::scale::{RelabelMode, Scale, ScaleSettings, SettingsOverride};
use crate::seeds::derive;
use crate::task::Task;

/// What to run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CellSpec {
    /// The method.
    pub method: MethodConfig,
    /// The task.
    pub task: Task,
    /// The seed (queries, reward model, IQL; the dataset is shared by all seeds).
    pub seed: u64,
    /// The scale.
    pub scale: Scale,
    /// Changes to the scale's settings (absent: none).
    #[serde(default, skip_serializing_if = "SettingsOverride::is_empty")]
    pub overrides: SettingsOverride,
}

impl CellSpec {
    /// The settings the cell runs with: its scale's, with its overrides, checked.
    /// Recorded labels set the segment length unless the overrides name one (PT's 100
    /// steps, or the length a Uni-RLHF file name states; see [`crate::labels`]).
    pub fn settings(&self) -> Result<ScaleSettings> {
        let mut settings = self.scale.settings().with(&self.overrides)?;
        if let (Some(source), None) = (&settings.labels, self.overrides.segment_length) {
            // A label folder missing here (a report read elsewhere) keeps the scale's
            // length; the import then names the folder.
            if let Ok(n) = source.segment_length(&self.task.name(), None) {
                settings.segment_length = n;
                settings.validate()?;
            }
        }
        Ok(settings)
    }

    /// A file-name-safe id, `<method>__<task>__s<seed>`.
    pub fn id(&self) -> String {
        format!(
            "{}__{}__s{}",
            self.method.label(),
            self.task.name(),
            self.seed
        )
    }
}

/// How well the learned reward matches what it should.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RewardDiagnostics {
    /// Labels gathered.
    pub labels: usize,
    /// Fraction of labels the final model agrees with.
    pub label_accuracy: f64,
    /// Pearson correlation of the relabelled and the true per-step rewards on the dataset.
    pub reward_correlation: f64,
    /// Held-out ranking accuracy: over up to 1000 seeded random pairs of candidate segments
    /// whose true returns differ, the fraction the relabelled reward orders like the true
    /// one. Unlike `label_accuracy` it is not measured on the training labels. NaN in results
    /// of versions that did not measure it (reports show "–").
    #[serde(default = "not_recorded")]
    pub pair_accuracy: f64,
    /// The Bradley–Terry loss on the labels after each round's refit (query-loop methods;
    /// OPRL's schedule reports only the final fit): whether training has stopped lowering
    /// it is read here.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub round_losses: Vec<f64>,
    /// The final model's loss on all labels (absent in results of earlier versions).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label_loss: Option<f64>,
    /// The recorded labels the queries were answered from (absent with the scripted
    /// teacher).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recorded: Option<RecordedDiagnostics>,
}

/// What a cell made of its recorded labels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordedDiagnostics {
    /// The folder read.
    pub dir: std::path::PathBuf,
    /// Queries in the files.
    pub queries: usize,
    /// Of them, imported (the rest cross an episode end in the flat order).
    pub imported: usize,
    /// Distinct pairs the strategies chose among.
    pub pairs: usize,
    /// Pairs recorded twice with different answers (answered as ties).
    pub conflicting: usize,
    /// Of the imported labels with a strict preference, the fraction the dataset's own
    /// reward orders the same way (ties of the reward not counted; `None` when none
    /// counts): how far the labellers' judgement is from the reward the score measures.
    pub reward_agreement: Option<f64>,
}

fn not_recorded() -> f64 {
    f64::NAN
}

/// A reward learned from queries: what [`learn_reward`] returns.
#[derive(Debug, Clone)]
pub struct LearnedReward {
    /// The relabelled per-step rewards of the dataset (the method's aggregate).
    pub rewards: Vec<f32>,
    /// How well they match the truth.
    pub diagnostics: RewardDiagnostics,
    /// What the queries were.
    pub selection: SelectionDiagnostics,
    /// The labels gathered.
    pub labels: PreferenceSet,
    /// Seconds spent relabelling (the rest of the call is queries and training).
    pub relabel_seconds: f64,
}

/// One point of the learning curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// IQL steps done.
    pub step: u64,
    /// Score then.
    pub score: f64,
}

/// Where the time went (seconds).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Timings {
    /// Dataset generation.
    pub datagen: f64,
    /// Queries, including the reward-model training between them.
    pub queries: f64,
    /// Relabelling the dataset with the learned reward.
    pub relabel: f64,
    /// IQL training (curve evaluations excluded).
    pub iql: f64,
    /// Evaluation (curve and final).
    pub evaluation: f64,
    /// All of it.
    pub total: f64,
}

/// The outcome of a cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellResult {
    /// What ran.
    pub spec: CellSpec,
    /// Final score (success rate × 100).
    pub score: f64,
    /// Final mean return.
    pub mean_return: f64,
    /// Success rate of the generated dataset's episodes.
    pub data_success_rate: f64,
    /// Reward diagnostics (learned rewards only).
    pub reward: Option<RewardDiagnostics>,
    /// Selection diagnostics (learned rewards only; absent in results of earlier versions).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub selection: Option<SelectionDiagnostics>,
    /// Score along IQL training.
    pub curve: Vec<CurvePoint>,
    /// Wall-time breakdown.
    pub timings: Timings,
    /// Every setting the cell ran with (absent in results of earlier versions).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub settings: Option<ScaleSettings>,
    /// The bf16 kernel path the products ran on (`amx`, `avx512-bf16`, `fp32`), recorded
    /// when the settings ask for bf16: same settings, seed and kernel path give the same
    /// numbers.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kernels: Option<nn_kernels::KernelPath>,
    /// The code and CPU that computed the cell (absent in results of earlier versions).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub provenance: Option<Provenance>,
}

impl CellResult {
    /// A result read from its JSON text. Results written before the `cpu` scale was
    /// calibrated say `cpu` and carry no settings; they are read as [`Scale::CpuV1`], the
    /// definition they ran at, so that nothing labels or resumes them as the current `cpu`.
    pub fn from_json(text: &str) -> serde_json::Result<CellResult> {
        let mut r: CellResult = serde_json::from_str(text)?;
        if r.settings.is_none() && r.spec.scale == Scale::Cpu {
            r.spec.scale = Scale::CpuV1;
        }
        Ok(r)
    }
}

struct CurveHook<'a> {
    task: Task,
    settings: &'a ScaleSettings,
    eval: &'a EvalConfig,
    points: Vec<CurvePoint>,
    /// The latest evaluation and the step it ran at: the final one when the curve reaches
    /// the last step (the policy and the episodes' seeds are the same, so evaluating again
    /// would repeat it exactly).
    latest: Option<(u64, envs::EvalReport)>,
    seconds: f64,
}

impl TrainHooks<Iql> for CurveHook<'_> {
    fn on_eval(&mut self, step: u64, alg: &Iql) -> offline_rl::Result<()> {
        let t = Instant::now();
        let policy = alg.policy(0);
        let r = evaluate(|| self.task.env(self.settings), &policy, self.eval)?;
        self.points.push(CurvePoint {
            step,
            score: r.score,
        });
        self.latest = Some((step, r));
        self.seconds += t.elapsed().as_secs_f64();
        Ok(())
    }
}

/// Learns the reward of `spec.method` on `dataset` (the task's data) from queries: the
/// candidate pool, the reward ensemble, the query strategy and the scripted teacher the
/// method names, then relabelling and diagnostics. This is the reward half of
/// [`run_cell`], callable alone (the ablation examples compare rewards this way).
pub fn learn_reward(spec: &CellSpec, dataset: &OfflineDataset) -> Result<LearnedReward> {
    learn_reward_with(spec, dataset, None)
}

/// A teacher of the caller's (a person, through a web page or the terminal) answering a
/// cell's queries, every answer journalled; `labels` are those the journal already held
/// (a resumed session asks only the rest of the budget).
pub struct LabelSession<'a> {
    /// Who answers.
    pub teacher: &'a mut dyn Teacher,
    /// Where every answer is synced before the model refits.
    pub journal: &'a mut LabelJournal,
    /// The answers given before (from [`LabelJournal::open`]).
    pub labels: PreferenceSet,
}

/// [`learn_reward`] with the queries answered by `session`'s teacher instead of the scripted
/// one (or the settings' recorded labels). The query-loop methods only: OPRL's schedule
/// trains members on labels of their own and cannot resume from a journal.
pub fn learn_reward_with(
    spec: &CellSpec,
    dataset: &OfflineDataset,
    session: Option<LabelSession<'_>>,
) -> Result<LearnedReward> {
    let RewardSpec::Learned {
        members,
        queries,
        relabel,
        budget,
    } = spec.method.reward
    else {
        return Err(Error::Config {
            config: "method",
            field: "reward",
            problem: "learn_reward needs a learned reward".into(),
        });
    };
    let settings = spec.settings()?;
    let task = spec.task;
    let seg = settings.segment_length;
    let recorded = match &settings.labels {
        None => None,
        Some(source) => {
            if let Some(file) = task.antmaze_file(&settings)? {
                if let AntMazeLayout::Minari { dir } = &file.layout {
                    return Err(Error::Config {
                        config: "labels",
                        field: "dir",
                        problem: format!(
                            "{}: recorded PT / Uni-RLHF labels index the D4RL file of {}; this \
                             is a Minari dataset, whose episodes were collected anew, so the \
                             labels' indices do not apply (point --data-dir at the D4RL files)",
                            dir.display(),
                            task.name()
                        ),
                    });
                }
            }
            Some(source.import(&task.name(), dataset, Some(seg))?)
        }
    };
    let mut pool = dataset.windows(seg, settings.stride());
    if let Some(max) = settings.max_pool {
        if pool.len() > max {
            let mut rng = rand::rngs::StdRng::seed_from_u64(derive(spec.seed, 4));
            let mut keep = rand::seq::index::sample(&mut rng, pool.len(), max).into_vec();
            keep.sort_unstable();
            pool = keep.into_iter().map(|i| pool[i]).collect();
        }
    }
    let mut net = settings.reward_net.clone();
    net.max_episode_steps = task.horizon();
    net.precision = settings.precision;
    let device = settings.candle_device()?;
    let mut model = TransformerRewardModel::on_device(
        NeuralConfig {
            net,
            members,
            seed: derive(spec.seed, 1),
            aggregate: relabel,
            train: TrainConfig {
                steps: settings.retrain.steps(1).unwrap_or(100),
                batch_pairs: settings.batch_pairs,
                ..TrainConfig::default()
            },
        },
        dataset.obs_dim(),
        dataset.act_dim(),
        device,
    )?;
    if session.is_some() && (recorded.is_some() || matches!(queries, QuerySpec::Oprl { .. })) {
        return Err(Error::Config {
            config: "labels",
            field: "teacher",
            problem: format!(
                "{} cannot be labelled in a session: {}",
                spec.method.name,
                if recorded.is_some() {
                    "the settings already answer from recorded labels"
                } else {
                    "OPRL's schedule trains members on labels of their own and cannot resume \
                     from a journal; choose a query-loop method (pt, pt-ob-vd, opride, …)"
                }
            ),
        });
    }
    let (mut owned, recorded): (Box<dyn Teacher>, Option<RecordedDiagnostics>) = match recorded {
        None => (Box::new(ScriptedTeacher::default()), None),
        Some(r) => {
            let t = RecordedTeacher::new(&r.labels)?;
            let summary = t.summary();
            let diagnostics = RecordedDiagnostics {
                dir: r.dir,
                queries: r.report.queries,
                imported: r.report.imported,
                pairs: summary.pairs,
                conflicting: summary.conflicting,
                reward_agreement: reward_agreement(dataset, &r.labels)?,
            };
            tracing::info!(
                task = %task.name(),
                queries = diagnostics.queries,
                imported = diagnostics.imported,
                pairs = diagnostics.pairs,
                reward_agreement = diagnostics.reward_agreement,
                "recorded labels"
            );
            (Box::new(t), Some(diagnostics))
        }
    };
    let (teacher, mut journal, mut labels): (&mut dyn Teacher, _, _) = match session {
        Some(s) => (s.teacher, Some(s.journal), s.labels),
        None => (owned.as_mut(), None, PreferenceSet::new()),
    };
    let loop_config = QueryLoopConfig {
        budget,
        seed: derive(spec.seed, 2),
        retrain: settings.retrain,
        warm_start: true,
    };
    let mut round_losses = Vec::new();
    let mut run_loop = |strategy: &mut dyn QueryStrategy,
                        teacher: &mut dyn Teacher,
                        model: &mut TransformerRewardModel,
                        labels: &mut PreferenceSet|
     -> Result<()> {
        run_query_loop_journaled(
            dataset,
            &pool,
            strategy,
            teacher,
            model,
            labels,
            journal.as_deref_mut(),
            &loop_config,
            |round, _| {
                round_losses.extend(round.fit.as_ref().map(|f| f.loss));
                Ok(())
            },
        )?;
        Ok(())
    };
    // The weight sums of the items the strategy chose from (D_aug for OPRIDE, else the
    // unweighted candidates), for the selection diagnostics.
    let mut pool_weight_sums: Vec<f64> = pool.iter().map(|s| s.length as f64).collect();
    match queries {
        QuerySpec::Uniform => run_loop(
            &mut UniformStrategy::unweighted(),
            &mut *teacher,
            &mut model,
            &mut labels,
        )?,
        QuerySpec::Opride(c) => {
            let mut strategy = OprideStrategy::new(c)?;
            run_loop(&mut strategy, &mut *teacher, &mut model, &mut labels)?;
            if let Some(sums) = strategy.augmented_weight_sums(&pool) {
                pool_weight_sums = sums;
            }
        }
        QuerySpec::Oprl { disagreement } => {
            model.set_training_steps(settings.oprl_fit_steps);
            let schedule = OprlSchedule {
                initial_per_member: 1,
                active_rounds: budget - members,
                per_round: 1,
                disagreement: DisagreementStrategy {
                    measure: disagreement,
                    ..DisagreementStrategy::default()
                },
                seed: derive(spec.seed, 2),
            };
            run_oprl(dataset, &pool, &mut model, teacher, &mut labels, &schedule)?;
        }
    }
    let (label_loss, label_accuracy) = model.evaluate(dataset, &labels)?;
    let t = Instant::now();
    let rewards = relabel_rewards(
        &model,
        dataset,
        &RelabelConfig {
            window: match settings.relabel {
                RelabelMode::Blocks => RelabelWindow::Blocks { length: seg },
                RelabelMode::Sliding => RelabelWindow::Sliding { length: seg },
            },
            chunk: 256,
        },
    )?;
    let relabel_seconds = t.elapsed().as_secs_f64();
    let truth = dataset.columns().rewards.clone().unwrap_or_default();
    let pair_accuracy = if truth.len() == rewards.len() {
        pair_accuracy(dataset, &pool, &rewards, &truth, derive(spec.seed, 5))?
    } else {
        0.0
    };
    let diagnostics = RewardDiagnostics {
        labels: labels.len(),
        label_accuracy,
        reward_correlation: pearson(&rewards, &truth),
        pair_accuracy,
        round_losses,
        label_loss: Some(label_loss),
        recorded,
    };
    let selection = selection_diagnostics(&labels, pool.len(), &pool_weight_sums);
    Ok(LearnedReward {
        rewards,
        diagnostics,
        selection,
        labels,
        relabel_seconds,
    })
}

/// Of `labels` with a strict preference, the fraction whose order the dataset's reward
/// shares (pairs the reward ties left out); `None` when none counts or there is no reward.
fn reward_agreement(dataset: &OfflineDataset, labels: &PreferenceSet) -> Result<Option<f64>> {
    if dataset.columns().rewards.is_none() {
        return Ok(None);
    }
    let (mut agree, mut counted) = (0usize, 0usize);
    for r in labels.records() {
        let truth = ScriptedTeacher::default().label_for(
            dataset.true_return(&r.first, "the reward agreement")?,
            dataset.true_return(&r.second, "the reward agreement")?,
        );
        if r.label == PreferenceLabel::Tie || truth == PreferenceLabel::Tie {
            continue;
        }
        counted += 1;
        agree += usize::from(truth == r.label);
    }
    Ok((counted > 0).then(|| agree as f64 / counted as f64))
}

fn write_json(path: &Path, value: &impl Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value).map_err(|e| Error::Config {
        config: "run",
        field: "json",
        problem: e.to_string(),
    })? + "\n";
    datasets::write_atomic(path, text.as_bytes()).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Refuses a directory that already holds another cell's `config.json` (another method,
/// task, seed, scale or overrides): running there would mix its files with this cell's and
/// overwrite its labels.
fn refuse_other_cell(dir: &Path, spec: &CellSpec) -> Result<()> {
    let path = dir.join("config.json");
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(source) => return Err(Error::Io { path, source }),
    };
    let problem = match serde_json::from_str::<CellSpec>(&text) {
        Ok(other) if &other == spec => return Ok(()),
        Ok(other) => format!(
            "{} holds another cell ({} on {}, seed {}, scale {}{}); its files are kept: \
             use another directory or remove it",
            path.display(),
            other.method.name,
            other.task.name(),
            other.seed,
            other.scale.name(),
            if other.overrides.is_empty() {
                String::new()
            } else {
                format!(" with {}", other.overrides.describe())
            }
        ),
        Err(e) => format!(
            "{} is not a cell configuration ({e}); its files are kept: use another directory \
             or remove it",
            path.display()
        ),
    };
    Err(Error::Config {
        config: "cell",
        field: "directory",
        problem,
    })
}

/// Runs one cell; with `dir`, writes `config.json`, `labels.json` (learned rewards) and,
/// last and atomically, `result.json` into it.
pub fn run_cell(spec: &CellSpec, dir: Option<&Path>) -> Result<CellResult> {
    spec.method.validate()?;
    let start = Instant::now();
    let settings = spec.settings()?;
    settings.candle_device()?;
    if let Some(d) = dir {
        std::fs::create_dir_all(d).map_err(|source| Error::Io {
            path: d.to_path_buf(),
            source,
        })?;
        refuse_other_cell(d, spec)?;
        write_json(&d.join("config.json"), spec)?;
    }
    let mut timings = Timings::default();
    let t = Instant::now();
    let (dataset, data_success_rate) = spec.task.dataset(&settings)?;
    timings.datagen = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let learned = match spec.method.reward {
        RewardSpec::TrueReward => None,
        RewardSpec::Learned { .. } => Some(learn_reward(spec, &dataset)?),
    };
    timings.relabel = learned.as_ref().map_or(0.0, |l| l.relabel_seconds);
    timings.queries = t.elapsed().as_secs_f64() - timings.relabel;
    if let (Some(d), Some(l)) = (dir, &learned) {
        l.labels.save(d.join("labels.json"))?;
    }

    let iql_config = IqlConfig {
        hidden: settings.iql_hidden.clone(),
        steps: settings.iql_steps,
        seed: derive(spec.seed, 3),
        normalize_observations: settings.iql_normalize_observations,
        precision: settings.precision,
        device: settings.device,
        ..spec.task.iql(learned.is_none())
    };
    let source = match &learned {
        Some(l) => RewardSource::Shared(&l.rewards),
        None => RewardSource::Dataset,
    };
    let data = IqlData::new(&dataset, source, &iql_config)?;
    let mut iql = Iql::new(iql_config, data, 1)?;
    let eval = EvalConfig {
        episodes: settings.eval_episodes,
        until_success: settings.eval_until_success,
        threads: 1,
        ..EvalConfig::default()
    };
    let mut hook = CurveHook {
        task: spec.task,
        settings: &settings,
        eval: &eval,
        points: Vec::new(),
        latest: None,
        seconds: 0.0,
    };
    let t = Instant::now();
    train(
        &mut iql,
        &TrainLoopConfig {
            steps: settings.iql_steps,
            log_every: settings.eval_every,
            eval_every: settings.eval_every,
            ..TrainLoopConfig::default()
        },
        &mut hook,
    )?;
    timings.iql = t.elapsed().as_secs_f64() - hook.seconds;
    let t = Instant::now();
    let report = match hook.latest.take() {
        Some((step, report)) if step == iql.steps_done() => report,
        _ => evaluate(|| spec.task.env(&settings), &iql.policy(0), &eval)?,
    };
    timings.evaluation = hook.seconds + t.elapsed().as_secs_f64();
    timings.total = start.elapsed().as_secs_f64();
    let result = CellResult {
        spec: spec.clone(),
        score: report.score,
        mean_return: report.mean_return,
        data_success_rate,
        selection: learned.as_ref().map(|l| l.selection.clone()),
        reward: learned.map(|l| l.diagnostics),
        curve: hook.points,
        timings,
        kernels: (settings.precision != nn_kernels::Precision::Fp32).then(nn_kernels::kernel_path),
        settings: Some(settings.clone()),
        provenance: Some(Provenance::current()),
    };
    if let Some(d) = dir {
        write_json(&d.join("result.json"), &result)?;
    }
    tracing::info!(cell = %spec.id(), score = result.score, seconds = timings.total, "cell done");
    Ok(result)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell_with(overrides: SettingsOverride) -> CellResult {
        let spec = CellSpec {
            method: MethodConfig::resolve("true-reward").expect("built in"),
            task: Task::parse("maze-umaze").expect("a task"),
            seed: 0,
            scale: Scale::Tiny,
            overrides,
        };
        run_cell(&spec, None).expect("a tiny cell")
    }

    fn cell(eval_every: u64) -> CellResult {
        cell_with(SettingsOverride {
            eval_every: Some(eval_every),
            ..SettingsOverride::default()
        })
    }

    #[test]
    fn evaluating_until_success_keeps_the_score_and_is_recorded() {
        let whole = cell_with(SettingsOverride::default());
        let until = cell_with(SettingsOverride {
            eval_until_success: Some(true),
            ..SettingsOverride::default()
        });
        assert!(whole.score > 0.0, "successes to compare: {}", whole.score);
        assert_eq!(until.score, whole.score);
        assert_eq!(
            until.curve.iter().map(|p| p.score).collect::<Vec<_>>(),
            whole.curve.iter().map(|p| p.score).collect::<Vec<_>>()
        );
        let saved = serde_json::to_value(&until).unwrap();
        assert_eq!(saved["settings"]["eval_until_success"], true);
        // Off (every scale's default), the field is left out: older files read the same.
        let saved = serde_json::to_value(&whole).unwrap();
        assert!(saved["settings"].get("eval_until_success").is_none());
    }

    #[test]
    fn the_final_evaluation_is_the_curves_last_point_when_it_falls_on_the_last_step() {
        // Tiny: 300 IQL steps. Evaluated along the way at 100, 200, 300: the last point is
        // the final evaluation, not run again.
        let along = cell(100);
        let steps: Vec<u64> = along.curve.iter().map(|p| p.step).collect();
        assert_eq!(steps, [100, 200, 300]);
        assert_eq!(along.score, along.curve[2].score);
        assert!(
            along.mean_return != 0.0,
            "a return to compare: {}",
            along.mean_return
        );
        // Evaluated at 200 only: the final evaluation at 300 runs on its own, and gives what
        // the reused one gave (training does not depend on when it is evaluated).
        let apart = cell(200);
        assert_eq!(apart.curve.len(), 1);
        assert_eq!(
            (apart.score, apart.mean_return),
            (along.score, along.mean_return)
        );
    }
}
