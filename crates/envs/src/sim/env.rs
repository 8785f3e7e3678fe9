//! `SimEnv`: `num_envs` simulator environments behind one server, stepped together, as
//! an [`Env`](crate::Env).

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::env::{BoxSpace, Env, Step};
use crate::error::{Error, Result};

use super::*;

/// Environments behind the bridge: one server process hosting `num_envs` copies of a
/// [`SimTask`]. As an [`Env`] (one copy) it steps one environment per call; [`reset_all`] and
/// [`step_all`] step every copy in one round trip.
///
/// [`reset_all`]: SimEnv::reset_all
/// [`step_all`]: SimEnv::step_all
pub struct SimEnv {
    pub(super) task: SimTask,
    pub(super) num_envs: usize,
    pub(super) render: Option<(u32, u32)>,
    pub(super) python: PathBuf,
    pub(super) script: PathBuf,
    pub(super) process: Option<Process>,
    pub(super) spec: SimSpec,
    /// Times the server was restarted after a failure.
    pub restarts: usize,
    /// Per-call timeout.
    pub step_timeout: Duration,
}

impl SimEnv {
    /// How long a new server may take to import the simulator and create its environments
    /// (seconds on an idle machine; minutes on a starved core, e.g. a low-priority sweep beside
    /// a build). A start that takes longer is killed and fails in a retryable way: evaluation
    /// and data generation try again.
    pub const START_TIMEOUT: Duration = Duration::from_secs(300);

    /// Starts a server hosting `num_envs` copies of `task`, using `python` (see [`python`]).
    pub fn new(task: SimTask, num_envs: usize, python: &Path) -> Result<Self> {
        Self::start_server(task, num_envs, None, python)
    }

    /// [`SimEnv::new`] with offscreen rendering at `width × height` pixels (software OpenGL:
    /// the system's OSMesa library, Debian's `libosmesa6`), for [`SimEnv::render`].
    pub fn new_rendering(
        task: SimTask,
        num_envs: usize,
        (width, height): (u32, u32),
        python: &Path,
    ) -> Result<Self> {
        Self::start_server(task, num_envs, Some((width, height)), python)
    }

    pub(super) fn start_server(
        task: SimTask,
        num_envs: usize,
        render: Option<(u32, u32)>,
        python: &Path,
    ) -> Result<Self> {
        if num_envs == 0 {
            return Err(Error::Config {
                config: "simulator",
                field: "num_envs",
                problem: "must be at least 1".into(),
            });
        }
        let dir = cache_dir();
        std::fs::create_dir_all(&dir)
            .map_err(|e| sim_err(format!("creating {}: {e}", dir.display()), false))?;
        let script = dir.join("pbrl_sim_server.py");
        if std::fs::read_to_string(&script).ok().as_deref() != Some(SERVER) {
            // Threads and processes may race to install it: each writes a temporary of its own.
            datasets::write_atomic(&script, SERVER.as_bytes())
                .map_err(|e| sim_err(format!("writing {}: {e}", script.display()), false))?;
        }
        let (process, spec) = Self::start(&task, num_envs, render, python, &script)?;
        Ok(Self {
            task,
            num_envs,
            render,
            python: python.to_path_buf(),
            script,
            process: Some(process),
            spec,
            restarts: 0,
            step_timeout: Duration::from_secs(20),
        })
    }

    /// One Meta-World MT1 task (e.g. `push-v3`) with MT1's task seed `seed`.
    pub fn metaworld(task: &str, seed: u64, python: &Path) -> Result<Self> {
        Self::new(SimTask::metaworld(task, seed), 1, python)
    }

    pub(super) fn start(
        task: &SimTask,
        num_envs: usize,
        render: Option<(u32, u32)>,
        python: &Path,
        script: &Path,
    ) -> Result<(Process, SimSpec)> {
        let mut p = Process::spawn(python, script)?;
        let req = task.create_request(num_envs, render);
        let resp = p.call(1, req.to_string().as_bytes(), Self::START_TIMEOUT)?;
        let spec: SimSpec = serde_json::from_slice(&resp)
            .map_err(|e| sim_err(format!("bad CREATE reply: {e}"), false))?;
        Ok((p, spec))
    }

    /// The server's process id (tests kill it to check recovery).
    pub fn pid(&self) -> Option<u32> {
        self.process.as_ref().map(|p| p.child.id())
    }

    /// The environment's spec.
    pub fn spec(&self) -> &SimSpec {
        &self.spec
    }

    /// Copies hosted by the server.
    pub fn num_envs(&self) -> usize {
        self.num_envs
    }

    pub(super) fn call(&mut self, op: u8, payload: &[u8]) -> Result<Vec<u8>> {
        if self.process.is_none() {
            let (p, _) = Self::start(
                &self.task,
                self.num_envs,
                self.render,
                &self.python,
                &self.script,
            )?;
            self.process = Some(p);
            self.restarts += 1;
            tracing::warn!(task = %self.task.name(), restarts = self.restarts, "simulator restarted");
        }
        let timeout = self.step_timeout;
        let result = self.process.as_mut().map(|p| p.call(op, payload, timeout));
        match result {
            Some(Ok(r)) => Ok(r),
            Some(Err(e)) => {
                if matches!(
                    e,
                    Error::Simulator {
                        retryable: true,
                        ..
                    }
                ) {
                    // Drop the broken process; the next call starts a fresh one.
                    self.process = None;
                }
                Err(e)
            }
            None => Err(sim_err("no simulator process".into(), true)),
        }
    }

    /// The scripted expert's action (`metaworld.policies`) for `obs`, one row per copy.
    pub fn expert_action(&mut self, obs: &[f32]) -> Result<Vec<f32>> {
        let bytes: Vec<u8> = obs.iter().flat_map(|x| x.to_le_bytes()).collect();
        Ok(f32s(&self.call(4, &bytes)?))
    }

    /// The current RGB frame of copy `copy` (the server must be started with
    /// [`SimEnv::new_rendering`]).
    pub fn render(&mut self, copy: usize) -> Result<Frame> {
        if copy >= self.num_envs {
            return Err(Error::Config {
                config: "simulator",
                field: "render copy",
                problem: format!("copy {copy} of a server hosting {}", self.num_envs),
            });
        }
        let resp = self.call(6, &(copy as u32).to_le_bytes())?;
        let dim = |i: usize| -> Option<usize> {
            Some(u32::from_le_bytes(resp.get(i..i + 4)?.try_into().ok()?) as usize)
        };
        match (dim(0), dim(4)) {
            (Some(height), Some(width)) if resp.len() == 8 + height * width * 3 => Ok(Frame {
                width,
                height,
                rgb: resp[8..].to_vec(),
            }),
            _ => Err(sim_err(
                format!("bad RENDER reply of {} bytes", resp.len()),
                false,
            )),
        }
    }

    /// Resets every copy (copy `i` with `seeds[i]`); the observations, `[num_envs, obs_dim]`.
    pub fn reset_all(&mut self, seeds: &[u64]) -> Result<Vec<f32>> {
        if seeds.len() != self.num_envs {
            return Err(Error::Shape {
                what: "simulator reset seeds",
                expected: self.num_envs,
                shape: format!("[{}]", self.num_envs),
                found: seeds.len(),
            });
        }
        let bytes: Vec<u8> = seeds.iter().flat_map(|s| s.to_le_bytes()).collect();
        let obs = f32s(&self.call(2, &bytes)?);
        if obs.len() != self.num_envs * self.spec.obs_dim {
            return Err(sim_err(
                format!("bad RESET reply of {} values", obs.len()),
                true,
            ));
        }
        Ok(obs)
    }

    /// Steps every copy with its row of `actions` (`[num_envs, act_dim]`, clipped to the
    /// action space) in one round trip.
    pub fn step_all(&mut self, actions: &[f32]) -> Result<Vec<Step>> {
        let (n, ad, od) = (self.num_envs, self.spec.act_dim, self.spec.obs_dim);
        if actions.len() != n * ad {
            return Err(Error::Shape {
                what: "simulator actions",
                expected: n * ad,
                shape: format!("[{n}, {ad}]"),
                found: actions.len(),
            });
        }
        let space = self.action_space();
        let mut bytes = Vec::with_capacity(4 * actions.len());
        for row in actions.chunks_exact(ad) {
            let mut a = row.to_vec();
            space.clip(&mut a);
            bytes.extend(a.iter().flat_map(|x| x.to_le_bytes()));
        }
        let resp = self.call(3, &bytes)?;
        if resp.len() != n * (4 * od + 4 + 3) {
            return Err(sim_err(
                format!("bad STEP reply of {} bytes", resp.len()),
                true,
            ));
        }
        let obs = f32s(&resp[..4 * n * od]);
        let rewards = f32s(&resp[4 * n * od..4 * n * (od + 1)]);
        let flags = &resp[4 * n * (od + 1)..];
        Ok((0..n)
            .map(|i| Step {
                observation: obs[i * od..(i + 1) * od].to_vec(),
                reward: rewards[i],
                terminated: flags[i] != 0,
                truncated: flags[n + i] != 0,
                success: flags[2 * n + i] != 0,
            })
            .collect())
    }

    pub(super) fn single(&self) -> Result<()> {
        if self.num_envs != 1 {
            return Err(Error::Config {
                config: "simulator",
                field: "num_envs",
                problem: format!(
                    "the Env interface steps one environment; this server hosts {} (use reset_all / step_all)",
                    self.num_envs
                ),
            });
        }
        Ok(())
    }
}

impl Env for SimEnv {
    fn name(&self) -> String {
        self.task.name().to_string()
    }

    fn observation_space(&self) -> BoxSpace {
        BoxSpace {
            low: self.spec.obs_low.clone(),
            high: self.spec.obs_high.clone(),
        }
    }

    fn action_space(&self) -> BoxSpace {
        BoxSpace {
            low: self.spec.act_low.clone(),
            high: self.spec.act_high.clone(),
        }
    }

    fn max_episode_steps(&self) -> usize {
        self.spec.max_episode_steps
    }

    fn reset(&mut self, seed: u64) -> Result<Vec<f32>> {
        self.single()?;
        self.reset_all(&[seed])
    }

    fn step(&mut self, action: &[f32]) -> Result<Step> {
        self.single()?;
        let mut steps = self.step_all(action)?;
        steps
            .pop()
            .ok_or_else(|| sim_err("empty STEP reply".into(), true))
    }
}
