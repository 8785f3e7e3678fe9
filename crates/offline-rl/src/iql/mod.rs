//! Implicit Q-Learning (Kostrikov, Nair & Levine 2021; the paper's Eq. 14–15 and Table 4),
//! with `K` independent agents trained in one process on stacked weights.
//!
//! One step of each agent, on its own minibatch of `batch_size` transitions:
//! - value: `L_V = E[L₂^τ(min(Q̄₁, Q̄₂)(s, a) − V(s))]`, `L₂^τ(u) = |τ − 1(u < 0)|·u²`;
//! - actor (AWR): `L_π = −E[min(exp(α·(Q̄(s, a) − V(s))), w_max) · log π(a | s)]`, with
//!   `π(· | s) = N(tanh(μ(s)), exp(log σ))` and a state-independent, clamped `log σ`;
//! - critic: `L_Q = E[Σᵢ (Qᵢ(s, a) − r − γ·(1 − d)·V(s′))²]`;
//! - Polyak update of the target critics with rate `target_update`.
//!
//! All three losses are computed from the networks as they were at the start of the step
//! (as CORL's PyTorch IQL does), so each step is one simultaneous gradient step.
//! Timeouts are not terminals: only `terminals` zero the bootstrap.
//!
//! The step runs on this crate's fused CPU kernels, or — with `config.device` a GPU, or
//! [`Iql::use_candle_device`] — on candle's own ops, composed, on that device (`device.rs`):
//! the same losses on the same minibatches, differing only by rounding (bounds in the tests).

mod agent;
mod checkpoint;
mod config;
mod data;
mod device;
mod policy;

pub use agent::{advantage_weight, agent_seed, expectile_loss, IqlLosses};
pub use config::{ActorSchedule, IqlConfig};
pub use data::{IqlData, ObsNorm, RewardSource};
pub use policy::IqlPolicy;

use std::path::{Path, PathBuf};

use crate::algorithm::OfflineAlgorithm;
use crate::checkpoint::{commit_latest, read_latest, save_tensors, write_atomic};
use crate::error::{Error, Result};

use agent::*;
use checkpoint::*;

/// `K` independent IQL agents trained together.
///
/// Each agent owns its networks, optimiser state, minibatch stream and buffers, so a run of
/// `K` agents equals `K` separate runs with the same seeds. On the CPU the agents step one
/// after another on one thread (measured here: interleaving the members of a stacked batch
/// layer by layer was 13% *slower*, as each agent's activations fall out of L2 before its
/// backward pass), or spread over a pool of threads with [`Iql::set_threads`], which is
/// where a batched run beats `K` sequential runs.
#[derive(Debug)]
pub struct Iql {
    config: IqlConfig,
    data: IqlData,
    agent_seeds: Vec<u64>,
    agents: Vec<Agent>,
    step: u64,
    threads: usize,
    /// The candle path (`config.device` not the CPU, or [`Iql::use_candle_device`]).
    device: Option<device::DeviceRun>,
}

impl Iql {
    /// `agents` agents with seeds derived from `config.seed`.
    pub fn new(config: IqlConfig, data: IqlData, agents: usize) -> Result<Self> {
        let seeds = (0..agents).map(|k| agent_seed(config.seed, k)).collect();
        Self::with_seeds(config, data, seeds)
    }

    /// One agent per seed in `agent_seeds`: agent `a`'s initial weights and minibatch
    /// stream depend on its seed alone, so a batched run equals separate runs with the
    /// same seeds. With per-agent rewards, agent `a` trains on column `a`.
    pub fn with_seeds(config: IqlConfig, data: IqlData, agent_seeds: Vec<u64>) -> Result<Self> {
        config.validate()?;
        let agents = agent_seeds.len();
        if agents == 0 {
            return Err(Error::Config {
                config: "iql",
                field: "agents",
                problem: "at least one agent is needed, found 0".into(),
            });
        }
        if data.rewards.len() != 1 && data.rewards.len() != agents {
            return Err(Error::Training(format!(
                "{} reward columns for {agents} agents: give one shared column or one per agent",
                data.rewards.len()
            )));
        }
        let agents = agent_seeds
            .iter()
            .map(|&s| Agent::new(&config, data.obs_dim, data.act_dim, s))
            .collect();
        let device = match config.device {
            nn_kernels::ComputeDevice::Cpu => None,
            d => Some(d.candle().map_err(|problem| Error::Config {
                config: "iql",
                field: "device",
                problem,
            })?),
        };
        let mut iql = Self {
            config,
            data,
            agent_seeds,
            agents,
            step: 0,
            threads: 1,
            device: None,
        };
        if let Some(d) = device {
            iql.use_candle_device(d)?;
        }
        Ok(iql)
    }

    /// Trains on candle's own ops, composed, on `device` from here on: the path a CUDA GPU
    /// runs (`config.device`), here on any candle device (on the CPU it checks that path
    /// against the fused kernels). The same losses on the same minibatches; the numbers
    /// differ from the fused path's only by rounding.
    pub fn use_candle_device(&mut self, device: candle_core::Device) -> Result<()> {
        if !self.config.precision.is_fp32() {
            return Err(Error::Config {
                config: "iql",
                field: "precision",
                problem: "bf16 is a CPU kernel path; candle's composed path runs fp32".into(),
            });
        }
        self.device = Some(device::DeviceRun {
            device,
            uploaded: None,
        });
        Ok(())
    }

    /// Steps the agents on `threads` threads (1, the default: on the calling thread).
    /// Results are identical for any thread count.
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = threads.max(1);
    }

    #[cfg(test)]
    pub(crate) fn data_for_tests(&self) -> IqlData {
        self.data.clone()
    }

    /// Every trained parameter of agent `agent` by network (the target critics excluded:
    /// they follow by Polyak averaging, not by gradient).
    #[cfg(test)]
    pub(crate) fn trained_parameters_for_tests(
        &self,
        agent: usize,
    ) -> Vec<(&'static str, Vec<f32>)> {
        let a = &self.agents[agent];
        vec![
            ("twin critics", a.q.params().to_vec()),
            ("value", a.v.params().to_vec()),
            ("actor", a.actor.params().to_vec()),
            ("log_std", a.log_std.clone()),
        ]
    }

    /// The configuration.
    pub fn config(&self) -> &IqlConfig {
        &self.config
    }

    /// The agents' seeds.
    pub fn agent_seeds(&self) -> &[u64] {
        &self.agent_seeds
    }

    /// Value estimates `V(s)` of agent `agent` on raw observations (`rows × obs_dim`).
    pub fn values(&self, agent: usize, observations: &[f32], rows: usize) -> Vec<f32> {
        let mut x = observations.to_vec();
        if let Some(n) = &self.data.obs_norm {
            n.apply(&mut x);
        }
        self.agents[agent].v.forward_member(0, &x, rows)
    }

    /// `n` steps of every agent, with agents spread over the threads and no
    /// synchronisation between steps: a thread takes any agent that is free, runs a chunk
    /// of its steps and moves on, so `K` agents keep both cores busy even when `K` is odd.
    fn run_steps(&mut self, n: u64) -> Result<Vec<AgentLosses>> {
        if self.device.is_some() {
            return self.run_steps_on_device(n);
        }
        const CHUNK: u64 = 16;
        let (data, cfg, step0) = (&self.data, &self.config, self.step);
        let shared = data.rewards.len() == 1;
        let run = |index: usize, agent: &mut Agent, from: u64, to: u64| {
            let rewards = &data.rewards[if shared { 0 } else { index }];
            let mut last = AgentLosses::default();
            for t in from..to {
                last = agent.step(data, rewards, cfg, actor_lr(cfg, step0 + t));
            }
            last
        };
        let threads = self.threads.min(self.agents.len());
        let per_agent: Vec<AgentLosses> = if threads <= 1 {
            self.agents
                .iter_mut()
                .enumerate()
                .map(|(k, a)| run(k, a, 0, n))
                .collect()
        } else {
            let slots: Vec<std::sync::Mutex<(&mut Agent, u64, AgentLosses)>> = self
                .agents
                .iter_mut()
                .map(|a| std::sync::Mutex::new((a, 0, AgentLosses::default())))
                .collect();
            let remaining = std::sync::atomic::AtomicUsize::new(slots.len());
            std::thread::scope(|scope| {
                for _ in 0..threads {
                    scope.spawn(|| {
                        while remaining.load(std::sync::atomic::Ordering::Acquire) > 0 {
                            let mut worked = false;
                            for (k, slot) in slots.iter().enumerate() {
                                let Ok(mut guard) = slot.try_lock() else {
                                    continue;
                                };
                                let (agent, done, last) = &mut *guard;
                                if *done >= n {
                                    continue;
                                }
                                let to = (*done + CHUNK).min(n);
                                *last = run(k, agent, *done, to);
                                *done = to;
                                worked = true;
                                if to == n {
                                    remaining.fetch_sub(1, std::sync::atomic::Ordering::AcqRel);
                                }
                            }
                            if !worked {
                                std::thread::yield_now();
                            }
                        }
                    });
                }
            });
            slots
                .into_iter()
                .map(|m| m.into_inner().map_or_else(|p| p.into_inner().2, |g| g.2))
                .collect()
        };
        self.step += n;
        Ok(per_agent)
    }
}

/// Learning rate of the actor at step `step`.
fn actor_lr(cfg: &IqlConfig, step: u64) -> f32 {
    match cfg.actor_schedule {
        ActorSchedule::Constant => cfg.actor_lr,
        ActorSchedule::Cosine => {
            let t = (step as f64 / cfg.steps as f64).min(1.0);
            (f64::from(cfg.actor_lr) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())) as f32
        }
    }
}

impl OfflineAlgorithm for Iql {
    type Policy = IqlPolicy;
    type Metrics = IqlLosses;

    fn step(&mut self) -> Result<IqlLosses> {
        self.steps(1)
    }

    fn steps(&mut self, n: u64) -> Result<IqlLosses> {
        if n == 0 {
            return Err(Error::Training("IQL: asked for 0 steps".into()));
        }
        let per_agent = self.run_steps(n)?;
        let losses = IqlLosses {
            value: per_agent.iter().map(|l| l.value).collect(),
            critic: per_agent.iter().map(|l| l.critic).collect(),
            actor: per_agent.iter().map(|l| l.actor).collect(),
            mean_weight: per_agent.iter().map(|l| l.mean_weight).collect(),
        };
        if losses.critic.iter().any(|l| !l.is_finite()) {
            return Err(Error::Training(format!(
                "IQL diverged by step {}: critic loss {:?} (check the reward scale)",
                self.step, losses.critic
            )));
        }
        Ok(losses)
    }

    fn steps_done(&self) -> u64 {
        self.step
    }

    fn agents(&self) -> usize {
        self.agents.len()
    }

    fn policy(&self, agent: usize) -> IqlPolicy {
        let a = &self.agents[agent];
        IqlPolicy {
            actor: a.actor.clone(),
            log_std: a
                .log_std
                .iter()
                .map(|l| l.clamp(self.config.log_std_min, self.config.log_std_max))
                .collect(),
            obs_norm: self.data.obs_norm.clone(),
            obs_dim: self.data.obs_dim,
        }
    }

    fn save_checkpoint(&self, dir: &Path) -> Result<PathBuf> {
        std::fs::create_dir_all(dir).map_err(|source| Error::Io {
            path: dir.to_path_buf(),
            source,
        })?;
        let previous = read_latest(dir)?;
        let name = format!("ckpt-{:010}", self.step);
        let mut tensors: Vec<(String, &[f32])> = Vec::new();
        for (k, a) in self.agents.iter().enumerate() {
            for (n, t) in [
                ("q", a.q.params()),
                ("q_target", a.q_target.params()),
                ("v", a.v.params()),
                ("actor", a.actor.params()),
                ("log_std", a.log_std.as_slice()),
            ] {
                tensors.push((format!("agent{k}.{n}"), t));
            }
            for (n, o) in [
                ("q", &a.opt_q),
                ("v", &a.opt_v),
                ("actor", &a.opt_actor),
                ("log_std", &a.opt_log_std),
            ] {
                tensors.push((format!("agent{k}.adam.{n}.m"), &o.state().m));
                tensors.push((format!("agent{k}.adam.{n}.v"), &o.state().v));
            }
        }
        let named: Vec<(&str, &[f32])> = tensors.iter().map(|(n, t)| (n.as_str(), *t)).collect();
        save_tensors(&dir.join(format!("{name}.safetensors")), &named)?;
        let meta = CheckpointMeta {
            format: CHECKPOINT_FORMAT.into(),
            version: 1,
            step: self.step,
            config: self.config.clone(),
            agent_seeds: self.agent_seeds.clone(),
            rng_states: self.agents.iter().map(|a| a.rng.state()).collect(),
            adam_steps: self.agents.iter().map(|a| a.opt_q.state().t).collect(),
            data_fingerprint: self.data.fingerprint.clone(),
            obs_dim: self.data.obs_dim,
            act_dim: self.data.act_dim,
        };
        let json = serde_json::to_vec_pretty(&meta).map_err(|e| Error::Checkpoint {
            path: dir.to_path_buf(),
            problem: e.to_string(),
        })?;
        write_atomic(&dir.join(format!("{name}.json")), &json)?;
        commit_latest(dir, &name, previous.as_deref())?;
        Ok(dir.join(name))
    }
}
