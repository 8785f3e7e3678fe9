//! The simulator bridge: a Python server (shipped in this crate, `python/pbrl_sim_server.py`)
//! hosts Gymnasium environments — Meta-World MT1 tasks and any registered Gymnasium or
//! gymnasium-robotics environment (AntMaze, PointMaze) — and speaks a compact binary protocol
//! over its stdin/stdout. One server process holds `num_envs` environments and steps them all
//! per call ([`SimEnv::step_all`]), which amortises the round trip. The project manages the Python side: [`setup`] creates a venv
//! under the cache directory with the pinned requirements (run by `pbrl sim setup`, and
//! automatically the first time a simulator is needed). A simulator that dies or hangs is
//! reported, restarted, and the episode can be retried ([`Error::Simulator`] is `retryable`).

use std::io::{BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::env::{BoxSpace, Env, Step};
use crate::error::{Error, Result};

/// The server script, embedded so the binary works from anywhere.
pub const SERVER: &str = include_str!("../python/pbrl_sim_server.py");
/// The pinned simulator requirements.
pub const REQUIREMENTS: &str = include_str!("../python/requirements.txt");

/// The cache directory: `$PBRL_CACHE`, else `$XDG_CACHE_HOME/pbrl`, else `~/.cache/pbrl`.
pub fn cache_dir() -> PathBuf {
    if let Some(p) = std::env::var_os("PBRL_CACHE") {
        return PathBuf::from(p);
    }
    if let Some(p) = std::env::var_os("XDG_CACHE_HOME") {
        return PathBuf::from(p).join("pbrl");
    }
    std::env::var_os("HOME")
        .map(|h| PathBuf::from(h).join(".cache/pbrl"))
        .unwrap_or_else(|| PathBuf::from(".pbrl-cache"))
}

/// The venv's interpreter under `cache`.
pub fn venv_python(cache: &Path) -> PathBuf {
    cache.join("sim-venv/bin/python")
}

fn sim_err(message: String, retryable: bool) -> Error {
    Error::Simulator { message, retryable }
}

/// Creates (or completes) the simulator venv under `cache` with the pinned requirements,
/// reporting progress through `progress`; returns its interpreter. A venv whose
/// requirements file matches is reused.
pub fn setup(cache: &Path, base_python: &str, progress: &dyn Fn(&str)) -> Result<PathBuf> {
    let venv = cache.join("sim-venv");
    let marker = venv.join("pbrl-requirements.txt");
    let python = venv_python(cache);
    if python.exists() && std::fs::read_to_string(&marker).ok().as_deref() == Some(REQUIREMENTS) {
        return Ok(python);
    }
    std::fs::create_dir_all(cache)
        .map_err(|e| sim_err(format!("creating {}: {e}", cache.display()), false))?;
    let run = |cmd: &mut Command, what: &str| -> Result<()> {
        progress(what);
        let out = cmd.output().map_err(|e| {
            sim_err(
                format!("{what}: cannot run {:?}: {e}", cmd.get_program()),
                false,
            )
        })?;
        if !out.status.success() {
            let tail: String = String::from_utf8_lossy(&out.stderr)
                .lines()
                .rev()
                .take(8)
                .collect::<Vec<_>>()
                .into_iter()
                .rev()
                .collect::<Vec<_>>()
                .join("\n");
            return Err(sim_err(
                format!("{what} failed ({}):\n{tail}", out.status),
                false,
            ));
        }
        Ok(())
    };
    if !python.exists() {
        run(
            Command::new(base_python).arg("-m").arg("venv").arg(&venv),
            &format!("creating the simulator venv at {}", venv.display()),
        )?;
    }
    let req = venv.join("requirements.txt");
    std::fs::write(&req, REQUIREMENTS)
        .map_err(|e| sim_err(format!("writing {}: {e}", req.display()), false))?;
    run(
        Command::new(&python)
            .args([
                "-m",
                "pip",
                "install",
                "--disable-pip-version-check",
                "-q",
                "-r",
            ])
            .arg(&req),
        "installing the pinned simulator packages (metaworld, mujoco, gymnasium; about a minute)",
    )?;
    std::fs::write(&marker, REQUIREMENTS)
        .map_err(|e| sim_err(format!("writing {}: {e}", marker.display()), false))?;
    Ok(python)
}

/// The interpreter to use: `PBRL_SIM_PYTHON` if set, else the managed venv (set up on first
/// use, with progress messages).
pub fn python(progress: &dyn Fn(&str)) -> Result<PathBuf> {
    if let Some(p) = std::env::var_os("PBRL_SIM_PYTHON") {
        return Ok(PathBuf::from(p));
    }
    setup(&cache_dir(), "python3", progress)
}

/// What the server reports about an environment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimSpec {
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// Time limit.
    pub max_episode_steps: usize,
    /// Action bounds.
    pub act_low: Vec<f32>,
    /// Action bounds.
    pub act_high: Vec<f32>,
    /// Observation bounds (±1e6 where unbounded).
    pub obs_low: Vec<f32>,
    /// Observation bounds.
    pub obs_high: Vec<f32>,
    /// Seeded goal configurations of the task.
    pub tasks: usize,
    /// For dictionary observations (goal-conditioned mazes), the keys in the order they are
    /// concatenated (`achieved_goal`, `observation`, `desired_goal`).
    #[serde(default)]
    pub obs_keys: Vec<String>,
}

/// What a simulator server hosts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum SimTask {
    /// A Meta-World MT1 task (e.g. `push-v3`) with MT1's task seed; scripted expert available.
    MetaWorld {
        /// The task name.
        task: String,
        /// MT1's seed of the goal configurations.
        seed: u64,
    },
    /// A Gymnasium environment id, gymnasium-robotics' included (e.g. `AntMaze_UMaze-v4`,
    /// `PointMaze_Medium-v3`), with keyword arguments for `gymnasium.make`.
    Gymnasium {
        /// The environment id.
        id: String,
        /// `gymnasium.make` keyword arguments (a JSON object; `null` for none).
        #[serde(default)]
        kwargs: serde_json::Value,
    },
}

impl SimTask {
    /// The Meta-World task `task` with MT1 seed `seed`.
    pub fn metaworld(task: &str, seed: u64) -> Self {
        SimTask::MetaWorld {
            task: task.to_string(),
            seed,
        }
    }

    /// The Gymnasium environment `id` with default arguments.
    pub fn gymnasium(id: &str) -> Self {
        SimTask::Gymnasium {
            id: id.to_string(),
            kwargs: serde_json::Value::Null,
        }
    }

    /// A task by name: Meta-World names are lowercase (`push-v3`, MT1 seed 0); anything with
    /// an uppercase letter is a Gymnasium id (`AntMaze_UMaze-v4`, `PointMaze_Medium-v3`).
    pub fn parse(name: &str) -> Self {
        if name.chars().any(|c| c.is_ascii_uppercase()) {
            Self::gymnasium(name)
        } else {
            Self::metaworld(name, 0)
        }
    }

    /// The name environments report.
    pub fn name(&self) -> &str {
        match self {
            SimTask::MetaWorld { task, .. } => task,
            SimTask::Gymnasium { id, .. } => id,
        }
    }

    fn create_request(&self, num_envs: usize, render: Option<(u32, u32)>) -> serde_json::Value {
        let render = render.map(|(w, h)| [w, h]);
        match self {
            SimTask::MetaWorld { task, seed } => serde_json::json!({
                "kind": "metaworld", "task": task, "seed": seed, "num_envs": num_envs,
                "render": render
            }),
            SimTask::Gymnasium { id, kwargs } => serde_json::json!({
                "kind": "gymnasium", "task": id, "kwargs": kwargs, "num_envs": num_envs,
                "render": render
            }),
        }
    }
}

/// An RGB frame from [`SimEnv::render`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Row-major RGB bytes, `height × width × 3`.
    pub rgb: Vec<u8>,
}

impl Frame {
    /// The frame as a binary PPM image (viewable everywhere, convertible to PNG).
    pub fn to_ppm(&self) -> Vec<u8> {
        let mut out = format!("P6\n{} {}\n255\n", self.width, self.height).into_bytes();
        out.extend_from_slice(&self.rgb);
        out
    }
}

struct Process {
    child: Child,
    stdin: ChildStdin,
    frames: Receiver<std::io::Result<Vec<u8>>>,
}

impl Process {
    fn spawn(python: &Path, script: &Path) -> Result<Self> {
        let mut child = Command::new(python)
            .arg(script)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| {
                sim_err(
                    format!(
                        "cannot start {} {}: {e}",
                        python.display(),
                        script.display()
                    ),
                    false,
                )
            })?;
        let stdin = child
            .stdin
            .take()
            .ok_or_else(|| sim_err("no stdin pipe".into(), true))?;
        let stdout = child
            .stdout
            .take()
            .ok_or_else(|| sim_err("no stdout pipe".into(), true))?;
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let mut r = BufReader::new(stdout);
            loop {
                let mut len = [0u8; 4];
                if let Err(e) = r.read_exact(&mut len) {
                    let _ = tx.send(Err(e));
                    return;
                }
                let mut frame = vec![0u8; u32::from_le_bytes(len) as usize];
                let res = r.read_exact(&mut frame).map(|_| frame);
                let failed = res.is_err();
                if tx.send(res).is_err() || failed {
                    return;
                }
            }
        });
        Ok(Self {
            child,
            stdin,
            frames: rx,
        })
    }

    fn call(&mut self, op: u8, payload: &[u8], timeout: Duration) -> Result<Vec<u8>> {
        let mut frame = Vec::with_capacity(5 + payload.len());
        frame.extend_from_slice(&(payload.len() as u32 + 1).to_le_bytes());
        frame.push(op);
        frame.extend_from_slice(payload);
        self.stdin
            .write_all(&frame)
            .and_then(|_| self.stdin.flush())
            .map_err(|e| {
                sim_err(
                    format!("the simulator process is gone (writing op {op}: {e})"),
                    true,
                )
            })?;
        match self.frames.recv_timeout(timeout) {
            Ok(Ok(resp)) if resp.first() == Some(&0) => Ok(resp[1..].to_vec()),
            Ok(Ok(resp)) => Err(sim_err(
                format!(
                    "op {op}: {}",
                    String::from_utf8_lossy(&resp[1.min(resp.len())..])
                ),
                false,
            )),
            Ok(Err(e)) => Err(sim_err(
                format!("the simulator process died (op {op}: {e})"),
                true,
            )),
            Err(RecvTimeoutError::Timeout) => {
                let _ = self.child.kill();
                Err(sim_err(
                    format!("the simulator did not answer op {op} within {timeout:?}; killed it"),
                    true,
                ))
            }
            Err(RecvTimeoutError::Disconnected) => Err(sim_err(
                format!("the simulator process died (op {op})"),
                true,
            )),
        }
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        let _ = self.call(5, &[], Duration::from_millis(200));
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn f32s(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

/// Environments behind the bridge: one server process hosting `num_envs` copies of a
/// [`SimTask`]. As an [`Env`] (one copy) it steps one environment per call; [`reset_all`] and
/// [`step_all`] step every copy in one round trip.
///
/// [`reset_all`]: SimEnv::reset_all
/// [`step_all`]: SimEnv::step_all
pub struct SimEnv {
    task: SimTask,
    num_envs: usize,
    render: Option<(u32, u32)>,
    python: PathBuf,
    script: PathBuf,
    process: Option<Process>,
    spec: SimSpec,
    /// Times the server was restarted after a failure.
    pub restarts: usize,
    /// Per-call timeout.
    pub step_timeout: Duration,
}

/// A Meta-World task behind the bridge (the bridge's first use; [`SimEnv::metaworld`]).
pub type MetaWorldEnv = SimEnv;

impl SimEnv {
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

    fn start_server(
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

    fn start(
        task: &SimTask,
        num_envs: usize,
        render: Option<(u32, u32)>,
        python: &Path,
        script: &Path,
    ) -> Result<(Process, SimSpec)> {
        let mut p = Process::spawn(python, script)?;
        let req = task.create_request(num_envs, render);
        let resp = p.call(1, req.to_string().as_bytes(), Duration::from_secs(120))?;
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

    fn call(&mut self, op: u8, payload: &[u8]) -> Result<Vec<u8>> {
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

    fn single(&self) -> Result<()> {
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

struct Episode {
    obs: Vec<Vec<f32>>,
    act: Vec<Vec<f32>>,
    rew: Vec<f32>,
    next: Vec<Vec<f32>>,
    success: bool,
}

fn episode_rng(seed: u64, i: usize) -> rand::rngs::StdRng {
    use rand::SeedableRng;
    rand::rngs::StdRng::seed_from_u64(seed ^ (i as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15))
}

fn run_noisy_episode(env: &mut SimEnv, cfg: &MetaWorldDatagenConfig, i: usize) -> Result<Episode> {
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
                let mut env = match SimEnv::metaworld(&cfg.task, cfg.seed, python) {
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
                    let mut r = run_noisy_episode(&mut env, cfg, i);
                    let mut tries = 1;
                    while tries < crate::evaluate::MAX_TRIES
                        && matches!(
                            r,
                            Err(Error::Simulator {
                                retryable: true,
                                ..
                            })
                        )
                    {
                        r = run_noisy_episode(&mut env, cfg, i);
                        tries += 1;
                    }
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
