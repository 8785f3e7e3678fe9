//! The offline-algorithm vocabulary and the one training loop every algorithm runs in:
//! progress through `tracing`, periodic evaluation hooks and checkpoints.

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

pub use envs::Policy;

use crate::error::Result;

/// An offline RL algorithm: something that takes gradient steps on a fixed dataset and
/// yields policies (one per agent when it trains several at once).
pub trait OfflineAlgorithm {
    /// The policy it learns.
    type Policy: Policy;
    /// What one step reports (losses).
    type Metrics: fmt::Display + Clone;

    /// One gradient step of every agent.
    fn step(&mut self) -> Result<Self::Metrics>;

    /// `n ≥ 1` steps of every agent, returning the last step's metrics. Algorithms whose
    /// agents are independent override it to run them without synchronising every step.
    fn steps(&mut self, n: u64) -> Result<Self::Metrics> {
        let mut last = self.step()?;
        for _ in 1..n {
            last = self.step()?;
        }
        Ok(last)
    }

    /// Steps taken so far (restored by a resumed checkpoint).
    fn steps_done(&self) -> u64;

    /// Number of agents trained together.
    fn agents(&self) -> usize;

    /// The current policy of `agent`.
    fn policy(&self, agent: usize) -> Self::Policy;

    /// Writes a checkpoint into `dir` from which training resumes exactly; returns its path.
    fn save_checkpoint(&self, dir: &Path) -> Result<PathBuf>;
}

/// When the loop logs, evaluates and checkpoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainLoopConfig {
    /// Train until this many steps are done in total (a resumed run continues to it).
    pub steps: u64,
    /// Steps between progress events (0: never).
    pub log_every: u64,
    /// Steps between evaluation hooks (0: never).
    pub eval_every: u64,
    /// Steps between checkpoints (0: only at the end, when a directory is set).
    pub checkpoint_every: u64,
    /// Where checkpoints go (none: no checkpoints).
    pub checkpoint_dir: Option<PathBuf>,
}

impl Default for TrainLoopConfig {
    fn default() -> Self {
        Self {
            steps: 1_000_000,
            log_every: 5_000,
            eval_every: 0,
            checkpoint_every: 0,
            checkpoint_dir: None,
        }
    }
}

/// Callbacks of the training loop; both default to doing nothing.
pub trait TrainHooks<A: OfflineAlgorithm> {
    /// After a logged step.
    fn on_log(&mut self, _step: u64, _metrics: &A::Metrics, _steps_per_sec: f64) {}

    /// At each evaluation point (e.g. roll out `alg.policy(k)` in an environment).
    fn on_eval(&mut self, _step: u64, _alg: &A) -> Result<()> {
        Ok(())
    }
}

/// Hooks that do nothing.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoHooks;

impl<A: OfflineAlgorithm> TrainHooks<A> for NoHooks {}

/// What a call of [`train`] did.
#[derive(Debug, Clone)]
pub struct TrainSummary<M> {
    /// Steps run by this call.
    pub steps_run: u64,
    /// Wall time of this call.
    pub seconds: f64,
    /// Steps per second over this call.
    pub steps_per_sec: f64,
    /// Metrics of the last step.
    pub last: Option<M>,
    /// The last checkpoint written.
    pub checkpoint: Option<PathBuf>,
}

/// Runs `alg` until `config.steps` steps are done: the one training loop of the crate.
pub fn train<A: OfflineAlgorithm>(
    alg: &mut A,
    config: &TrainLoopConfig,
    hooks: &mut dyn TrainHooks<A>,
) -> Result<TrainSummary<A::Metrics>> {
    let start = Instant::now();
    let first = alg.steps_done();
    let mut window = (Instant::now(), first);
    let mut last = None;
    let mut checkpoint = None;
    // Run in chunks up to the next log, evaluation or checkpoint point.
    let checkpoint_every = if config.checkpoint_dir.is_some() {
        config.checkpoint_every
    } else {
        0
    };
    let every = [config.log_every, config.eval_every, checkpoint_every];
    while alg.steps_done() < config.steps {
        let now = alg.steps_done();
        let next = every
            .iter()
            .filter(|&&e| e > 0)
            .map(|&e| (now / e + 1) * e)
            .chain(std::iter::once(config.steps))
            .min()
            .unwrap_or(config.steps);
        let metrics = alg.steps(next - now)?;
        let step = alg.steps_done();
        if config.log_every > 0 && step.is_multiple_of(config.log_every) {
            let rate = (step - window.1) as f64 / window.0.elapsed().as_secs_f64().max(1e-9);
            window = (Instant::now(), step);
            tracing::info!(step, steps_per_sec = rate, "{metrics}");
            hooks.on_log(step, &metrics, rate);
        }
        if config.eval_every > 0 && step.is_multiple_of(config.eval_every) {
            hooks.on_eval(step, alg)?;
        }
        if let Some(dir) = &config.checkpoint_dir {
            if config.checkpoint_every > 0 && step.is_multiple_of(config.checkpoint_every) {
                checkpoint = Some(alg.save_checkpoint(dir)?);
            }
        }
        last = Some(metrics);
    }
    // A final checkpoint unless the last step already wrote one.
    if let Some(dir) = &config.checkpoint_dir {
        let written_at_end = config.checkpoint_every > 0
            && alg.steps_done() > first
            && alg.steps_done().is_multiple_of(config.checkpoint_every);
        if !written_at_end {
            checkpoint = Some(alg.save_checkpoint(dir)?);
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    let steps_run = alg.steps_done() - first;
    Ok(TrainSummary {
        steps_run,
        seconds,
        steps_per_sec: steps_run as f64 / seconds.max(1e-9),
        last,
        checkpoint,
    })
}
