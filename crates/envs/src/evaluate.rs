//! The evaluation harness: `N` seeded episodes of a [`Policy`] in an [`Env`], spread over
//! the cores, with the benchmark's score (success rate × 100 for Meta-World and the mazes,
//! D4RL-normalised returns where reference scores exist).

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use rand::rngs::StdRng;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::env::Env;
use crate::error::{Error, Result};
use crate::policy::Policy;

/// The salt of an episode's action-noise stream (its reset uses the seed itself).
const ACTION_NOISE_SALT: u64 = 0x243f_6a88_85a3_08d3;

/// How a policy is evaluated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalConfig {
    /// Episodes (50 for Meta-World, 100 for AntMaze in the paper's protocol).
    pub episodes: usize,
    /// Episode `i` resets with seed `seed + i`.
    pub seed: u64,
    /// Worker threads (0: one per core). Results do not depend on it.
    pub threads: usize,
    /// Deterministic actions (the policy's mode) instead of sampled ones.
    pub deterministic: bool,
    /// End an episode at its first success, as Meta-World's own evaluation does
    /// (`metaworld.evaluation`): the success rate is the same as that of whole episodes, the
    /// return and length are those up to the success. Off: every episode runs to its end.
    pub until_success: bool,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            episodes: 50,
            seed: 1_000_000,
            threads: 0,
            deterministic: true,
            until_success: false,
        }
    }
}

/// One evaluation episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    /// Undiscounted return.
    pub episode_return: f64,
    /// Steps taken.
    pub length: usize,
    /// Success at any step (the official Meta-World measure).
    pub success: bool,
}

/// The outcome of an evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Every episode, in seed order.
    pub episodes: Vec<EpisodeResult>,
    /// Mean return.
    pub mean_return: f64,
    /// Standard deviation of the return.
    pub std_return: f64,
    /// Fraction of successful episodes.
    pub success_rate: f64,
    /// Success rate × 100 (the Meta-World and AntMaze score).
    pub score: f64,
    /// Mean episode length.
    pub mean_length: f64,
    /// Wall time.
    pub seconds: f64,
}

/// Attempts per episode, and per environment start, when the simulator fails in a retryable
/// way.
pub const MAX_TRIES: usize = 3;

/// Runs `f` up to [`MAX_TRIES`] times while it fails in a retryable way ([`Error::Simulator`]
/// with `retryable`: a server that died, hung or was too slow to start; the next call starts a
/// fresh one), logging each retry; `what` names the work in the log.
pub(crate) fn retry_simulator<T>(what: &str, mut f: impl FnMut() -> Result<T>) -> Result<T> {
    let mut tries = 1;
    loop {
        match f() {
            Err(Error::Simulator {
                retryable: true,
                message,
            }) if tries < MAX_TRIES => {
                tracing::warn!(tries, %message, "retrying {what} after a simulator failure");
                tries += 1;
            }
            r => return r,
        }
    }
}

/// Runs one episode (to its end, or with `until_success` to its first success).
pub fn run_episode(
    env: &mut dyn Env,
    policy: &dyn Policy,
    seed: u64,
    deterministic: bool,
    until_success: bool,
) -> Result<EpisodeResult> {
    let mut obs = env.reset(seed)?;
    let mut rng = StdRng::seed_from_u64(datasets::seed::keyed(seed, 1, ACTION_NOISE_SALT));
    let mut out = EpisodeResult {
        episode_return: 0.0,
        length: 0,
        success: false,
    };
    for _ in 0..env.max_episode_steps() {
        let action = if deterministic {
            policy.act(&obs)?
        } else {
            policy.sample(&obs, &mut rng)?
        };
        let step = env.step(&action)?;
        out.episode_return += f64::from(step.reward);
        out.length += 1;
        out.success |= step.success;
        obs = step.observation;
        if step.terminated || step.truncated || (until_success && out.success) {
            break;
        }
    }
    Ok(out)
}

/// Evaluates `policy` on environments made by `make_env` (one per worker thread).
pub fn evaluate<E, F>(
    make_env: F,
    policy: &(dyn Policy + Sync),
    config: &EvalConfig,
) -> Result<EvalReport>
where
    E: Env,
    F: Fn() -> Result<E> + Sync,
{
    if config.episodes == 0 {
        return Err(Error::Config {
            config: "evaluation",
            field: "episodes",
            problem: "must be at least 1, found 0".into(),
        });
    }
    let start = Instant::now();
    let threads = if config.threads == 0 {
        std::thread::available_parallelism().map_or(1, usize::from)
    } else {
        config.threads
    }
    .clamp(1, config.episodes);
    let next = AtomicUsize::new(0);
    let slots: Vec<Mutex<Option<Result<EpisodeResult>>>> =
        (0..config.episodes).map(|_| Mutex::new(None)).collect();
    std::thread::scope(|scope| {
        for _ in 0..threads {
            scope.spawn(|| {
                // A simulator slow to start on a loaded machine times out and is retried.
                let mut env = match retry_simulator("starting an environment", &make_env) {
                    Ok(e) => e,
                    Err(e) => {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if let Some(slot) = slots.get(i) {
                            *slot.lock().unwrap_or_else(|p| p.into_inner()) = Some(Err(e));
                        }
                        return;
                    }
                };
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= config.episodes {
                        break;
                    }
                    let seed = config.seed + i as u64;
                    // A simulator that died or hung was restarted: retry the episode whole.
                    let r = retry_simulator("an episode", || {
                        run_episode(
                            &mut env,
                            policy,
                            seed,
                            config.deterministic,
                            config.until_success,
                        )
                    });
                    *slots[i].lock().unwrap_or_else(|p| p.into_inner()) = Some(r);
                }
            });
        }
    });
    let episodes = slots
        .into_iter()
        .enumerate()
        .map(|(i, s)| {
            s.into_inner()
                .unwrap_or_else(|p| p.into_inner())
                .unwrap_or_else(|| {
                    Err(Error::Config {
                        config: "evaluation",
                        field: "episodes",
                        problem: format!(
                            "episode {i} did not run (an environment failed to start)"
                        ),
                    })
                })
        })
        .collect::<Result<Vec<_>>>()?;
    let n = episodes.len() as f64;
    let mean_return = episodes.iter().map(|e| e.episode_return).sum::<f64>() / n;
    let var = episodes
        .iter()
        .map(|e| (e.episode_return - mean_return).powi(2))
        .sum::<f64>()
        / n;
    let success_rate = episodes.iter().filter(|e| e.success).count() as f64 / n;
    Ok(EvalReport {
        mean_length: episodes.iter().map(|e| e.length as f64).sum::<f64>() / n,
        episodes,
        mean_return,
        std_return: var.sqrt(),
        success_rate,
        score: 100.0 * success_rate,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// D4RL's reference returns `(random, expert)` for its normalised score, by dataset name.
pub fn d4rl_reference(name: &str) -> Option<(f64, f64)> {
    Some(match name {
        "maze2d-umaze-v1" => (23.85, 161.86),
        "maze2d-medium-v1" => (13.13, 277.39),
        "maze2d-large-v1" => (6.7, 273.99),
        n if n.starts_with("antmaze-") => (0.0, 1.0),
        _ => return None,
    })
}

/// `100 · (return − random) / (expert − random)` for a D4RL dataset name.
pub fn d4rl_normalized_score(name: &str, episode_return: f64) -> Option<f64> {
    d4rl_reference(name).map(|(lo, hi)| 100.0 * (episode_return - lo) / (hi - lo))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::maze::{MazeConfig, PointMaze, WaypointController};

    #[test]
    fn the_expert_scores_100_and_results_do_not_depend_on_threads() {
        let make = || PointMaze::new(MazeConfig::default());
        let expert = WaypointController::to_goal(make().unwrap().map().clone());
        let cfg = EvalConfig {
            episodes: 12,
            threads: 1,
            ..EvalConfig::default()
        };
        let one = evaluate(make, &expert, &cfg).unwrap();
        assert_eq!(one.score, 100.0);
        // maze2d style: the episode runs on at the goal, collecting reward 1 per step.
        assert_eq!(one.mean_length, 100.0);
        assert!(one.mean_return > 60.0, "{}", one.mean_return);
        let two = evaluate(
            make,
            &expert,
            &EvalConfig {
                threads: 2,
                ..cfg.clone()
            },
        )
        .unwrap();
        assert_eq!(one.episodes, two.episodes);
        let err = evaluate(make, &expert, &EvalConfig { episodes: 0, ..cfg }).unwrap_err();
        assert!(err.to_string().contains("episodes"));
    }

    /// Fails with a retryable simulator error at step 3 of its first episode.
    struct Flaky {
        inner: PointMaze,
        steps: usize,
        failed: bool,
    }

    impl Env for Flaky {
        fn name(&self) -> String {
            "flaky".into()
        }
        fn observation_space(&self) -> crate::BoxSpace {
            self.inner.observation_space()
        }
        fn action_space(&self) -> crate::BoxSpace {
            self.inner.action_space()
        }
        fn max_episode_steps(&self) -> usize {
            self.inner.max_episode_steps()
        }
        fn reset(&mut self, seed: u64) -> Result<Vec<f32>> {
            self.steps = 0;
            self.inner.reset(seed)
        }
        fn step(&mut self, action: &[f32]) -> Result<crate::Step> {
            self.steps += 1;
            if self.steps == 3 && !self.failed {
                self.failed = true;
                return Err(Error::Simulator {
                    message: "killed".into(),
                    retryable: true,
                });
            }
            self.inner.step(action)
        }
    }

    #[test]
    fn an_episode_hit_by_a_simulator_failure_is_retried_whole() {
        let make_ok = || PointMaze::new(MazeConfig::default());
        let expert = WaypointController::to_goal(make_ok().unwrap().map().clone());
        let cfg = EvalConfig {
            episodes: 3,
            threads: 1,
            ..EvalConfig::default()
        };
        let clean = evaluate(make_ok, &expert, &cfg).unwrap();
        let make = || {
            Ok(Flaky {
                inner: PointMaze::new(MazeConfig::default())?,
                steps: 0,
                failed: false,
            })
        };
        let retried = evaluate(make, &expert, &cfg).unwrap();
        assert_eq!(retried.episodes, clean.episodes);
    }

    #[test]
    fn an_environment_slow_to_start_is_started_again_and_a_broken_one_is_not() {
        let make_ok = || PointMaze::new(MazeConfig::default());
        let expert = WaypointController::to_goal(make_ok().unwrap().map().clone());
        let cfg = EvalConfig {
            episodes: 2,
            threads: 1,
            ..EvalConfig::default()
        };
        let clean = evaluate(make_ok, &expert, &cfg).unwrap();
        // Times out twice (as a server starved of CPU does), then starts.
        let starts = AtomicUsize::new(0);
        let slow = || {
            if starts.fetch_add(1, Ordering::SeqCst) < MAX_TRIES - 1 {
                return Err(Error::Simulator {
                    message: "the simulator did not answer op 1 within 300s; killed it".into(),
                    retryable: true,
                });
            }
            make_ok()
        };
        let started = evaluate(slow, &expert, &cfg).unwrap();
        assert_eq!(started.episodes, clean.episodes);
        assert_eq!(starts.load(Ordering::SeqCst), MAX_TRIES);
        // Evaluates with environments that never start, each attempt failing with `message`:
        // the error and how many starts were attempted.
        let never_starting = |message: &str, retryable: bool| {
            let tries = AtomicUsize::new(0);
            let err = evaluate(
                || -> Result<PointMaze> {
                    tries.fetch_add(1, Ordering::SeqCst);
                    Err(Error::Simulator {
                        message: message.into(),
                        retryable,
                    })
                },
                &expert,
                &cfg,
            )
            .unwrap_err();
            (err, tries.into_inner())
        };
        // One that never starts fails after MAX_TRIES with the simulator's own message.
        let (err, tries) = never_starting("hung at start", true);
        assert!(err.to_string().contains("hung at start"), "{err}");
        assert_eq!(tries, MAX_TRIES);
        // A failure that is not retryable (a bad task name) is not tried again.
        let (err, tries) = never_starting("op 1: unknown task", false);
        assert!(err.to_string().contains("unknown task"), "{err}");
        assert_eq!(tries, 1);
    }

    #[test]
    fn episodes_end_at_their_first_success_when_asked_with_the_same_success_rate() {
        // Random starts: the expert reaches the goal at different steps, and the maze runs
        // on at the goal (maze2d style) unless told to stop there.
        let make = || {
            PointMaze::new(MazeConfig {
                start: crate::maze::MazeStart::Random,
                ..MazeConfig::default()
            })
        };
        let expert = WaypointController::to_goal(make().unwrap().map().clone());
        let whole = EvalConfig {
            episodes: 8,
            threads: 1,
            ..EvalConfig::default()
        };
        let full = evaluate(make, &expert, &whole).unwrap();
        let until = EvalConfig {
            until_success: true,
            ..whole
        };
        let short = evaluate(make, &expert, &until).unwrap();
        assert_eq!(short.success_rate, full.success_rate);
        assert!(short.success_rate > 0.0);
        assert!(short.mean_length < full.mean_length);
        for (s, f) in short.episodes.iter().zip(&full.episodes) {
            assert_eq!(s.success, f.success);
            if f.success {
                assert!(s.length <= f.length, "{s:?} vs {f:?}");
                assert!(s.episode_return <= f.episode_return);
            } else {
                assert_eq!(s, f);
            }
        }
    }

    #[test]
    fn d4rl_scores_normalise_by_the_reference_returns() {
        assert_eq!(d4rl_normalized_score("antmaze-umaze-v2", 1.0), Some(100.0));
        let s = d4rl_normalized_score("maze2d-umaze-v1", 161.86).unwrap();
        assert!((s - 100.0).abs() < 1e-9);
        assert_eq!(d4rl_normalized_score("unknown", 1.0), None);
    }
}
