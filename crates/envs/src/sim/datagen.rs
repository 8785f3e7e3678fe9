//! Meta-World datasets from the scripted expert under a recorded noise mixture.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::env::Env;
use crate::error::{Error, Result};

use super::*;

/// The recipe of a generated Meta-World dataset (stored in the file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MetaWorldDatagenConfig {
    /// The MT1 task, e.g. `push-v3`.
    pub task: String,
    /// Episodes (of the task's 500 steps).
    pub episodes: usize,
    /// Seed (episode `i` uses goal configuration `i mod 50` and its own noise stream).
    pub seed: u64,
    /// `(Gaussian action-noise std, ε of uniformly random actions)` levels; each episode
    /// draws one uniformly. The default mixes near-expert and poor behaviour (measured:
    /// noise 0.5 still succeeds ~92% of the time, noise ≈ 1 or ε ≥ 0.5 gives mixed quality).
    pub noise_levels: Vec<(f32, f64)>,
    /// Simulator processes (0: one per core).
    pub workers: usize,
}

impl Default for MetaWorldDatagenConfig {
    fn default() -> Self {
        Self {
            task: "push-v3".into(),
            episodes: 50,
            seed: 0,
            noise_levels: vec![(0.1, 0.0), (0.5, 0.1), (1.0, 0.3), (1.5, 0.5)],
            workers: 0,
        }
    }
}

/// A generated dataset, its per-episode success and noise level.
#[derive(Debug, Clone)]
pub struct GeneratedMetaWorld {
    /// The dataset (true rewards; timeouts at 500 steps).
    pub dataset: datasets::OfflineDataset,
    /// Success (at any step) of each episode.
    pub successes: Vec<bool>,
    /// Fraction of successful episodes.
    pub success_rate: f64,
}

pub(super) struct Episode {
    pub(super) obs: Vec<Vec<f32>>,
    pub(super) act: Vec<Vec<f32>>,
    pub(super) rew: Vec<f32>,
    pub(super) next: Vec<Vec<f32>>,
    pub(super) success: bool,
}

pub(super) fn episode_rng(seed: u64, i: usize) -> rand::rngs::StdRng {
    use rand::SeedableRng;
    rand::rngs::StdRng::seed_from_u64(datasets::seed::keyed(
        seed,
        i as u64 + 1,
        datasets::seed::GOLDEN_GAMMA,
    ))
}

pub(super) fn run_noisy_episode(
    env: &mut SimEnv,
    cfg: &MetaWorldDatagenConfig,
    i: usize,
) -> Result<Episode> {
    use rand::Rng;
    let mut rng = episode_rng(cfg.seed, i);
    let (std, eps) = cfg.noise_levels[rng.random_range(0..cfg.noise_levels.len())];
    let mut ep = Episode {
        obs: Vec::new(),
        act: Vec::new(),
        rew: Vec::new(),
        next: Vec::new(),
        success: false,
    };
    let mut obs = env.reset(cfg.seed.wrapping_add(i as u64))?;
    for _ in 0..env.max_episode_steps() {
        let mut a = if rng.random_bool(eps) {
            (0..env.spec.act_dim)
                .map(|_| rng.random_range(-1.0..1.0))
                .collect()
        } else {
            env.expert_action(&obs)?
        };
        for v in &mut a {
            let n: f32 = rng.sample(rand_distr::StandardNormal);
            *v = (*v + std * n).clamp(-1.0, 1.0);
        }
        let s = env.step(&a)?;
        ep.success |= s.success;
        ep.obs.push(obs);
        ep.act.push(a);
        ep.rew.push(s.reward);
        ep.next.push(s.observation.clone());
        obs = s.observation;
        if s.terminated || s.truncated {
            break;
        }
    }
    Ok(ep)
}

/// Generates a Meta-World dataset with the scripted expert, action noise and ε-random
/// actions, one simulator process per worker; the result depends only on the config.
/// `progress(done, total)` is called after each episode.
pub fn generate_metaworld_dataset(
    cfg: &MetaWorldDatagenConfig,
    python: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<GeneratedMetaWorld> {
    if cfg.episodes == 0 || cfg.noise_levels.is_empty() {
        return Err(Error::Config {
            config: "metaworld datagen",
            field: "episodes / noise_levels",
            problem: "need at least one episode and one noise level".into(),
        });
    }
    let workers = if cfg.workers == 0 {
        std::thread::available_parallelism().map_or(1, usize::from)
    } else {
        cfg.workers
    }
    .clamp(1, cfg.episodes);
    let next = std::sync::atomic::AtomicUsize::new(0);
    let done = std::sync::atomic::AtomicUsize::new(0);
    let slots: Vec<std::sync::Mutex<Option<Result<Episode>>>> = (0..cfg.episodes)
        .map(|_| std::sync::Mutex::new(None))
        .collect();
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| {
                let mut env = match crate::evaluate::retry_simulator("starting a simulator", || {
                    SimEnv::metaworld(&cfg.task, cfg.seed, python)
                }) {
                    Ok(e) => e,
                    Err(e) => {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                        if let Some(s) = slots.get(i) {
                            *s.lock().unwrap_or_else(|p| p.into_inner()) = Some(Err(e));
                        }
                        return;
                    }
                };
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                    if i >= cfg.episodes {
                        break;
                    }
                    let r = crate::evaluate::retry_simulator("an episode", || {
                        run_noisy_episode(&mut env, cfg, i)
                    });
                    *slots[i].lock().unwrap_or_else(|p| p.into_inner()) = Some(r);
                    let d = done.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1;
                    progress(d, cfg.episodes);
                }
            });
        }
    });
    let mut spec_dims = None;
    let mut b: Option<datasets::DatasetBuilder> = None;
    let mut successes = Vec::with_capacity(cfg.episodes);
    for (i, slot) in slots.into_iter().enumerate() {
        let ep = slot
            .into_inner()
            .unwrap_or_else(|p| p.into_inner())
            .unwrap_or_else(|| {
                Err(sim_err(
                    format!("episode {i} did not run (a simulator failed to start)"),
                    false,
                ))
            })?;
        let (od, ad) = *spec_dims.get_or_insert((ep.obs[0].len(), ep.act[0].len()));
        let builder = b.get_or_insert_with(|| datasets::DatasetBuilder::new(od, ad, true));
        let n = ep.obs.len();
        for t in 0..n {
            builder.push(datasets::Transition {
                observation: &ep.obs[t],
                action: &ep.act[t],
                next_observation: &ep.next[t],
                reward: Some(ep.rew[t]),
                terminal: false,
                timeout: t + 1 == n,
            })?;
        }
        builder.end_episode();
        successes.push(ep.success);
    }
    let success_rate = successes.iter().filter(|&&s| s).count() as f64 / successes.len() as f64;
    // The worker count does not change the data, so it is not part of the recipe.
    let recorded = MetaWorldDatagenConfig {
        workers: 0,
        ..cfg.clone()
    };
    let recipe = serde_json::json!({
        "generator": "metaworld-scripted",
        "config": recorded,
        "success_rate": success_rate,
        "successes": successes,
    });
    let dataset = b
        .ok_or_else(|| sim_err("no episodes".into(), false))?
        .finish(format!("metaworld-{}", cfg.task), recipe)?;
    Ok(GeneratedMetaWorld {
        dataset,
        successes,
        success_rate,
    })
}
