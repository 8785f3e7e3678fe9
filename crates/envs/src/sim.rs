//! The simulator bridge: a Python server (shipped in this crate, `python/pbrl_sim_server.py`)
//! hosts Gymnasium environments — Meta-World MT1 tasks — and speaks a compact binary protocol
//! over its stdin/stdout. The project manages the Python side: [`setup`] creates a venv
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

/// A Meta-World MT1 task behind the bridge (one environment per server process).
pub struct MetaWorldEnv {
    task: String,
    seed: u64,
    python: PathBuf,
    script: PathBuf,
    process: Option<Process>,
    spec: SimSpec,
    /// Times the server was restarted after a failure.
    pub restarts: usize,
    /// Per-step timeout.
    pub step_timeout: Duration,
}

impl MetaWorldEnv {
    /// Starts a server for `task` (e.g. `push-v3`) with MT1's task seed `seed`, using
    /// `python` (see [`python`]).
    pub fn new(task: &str, seed: u64, python: &Path) -> Result<Self> {
        let dir = cache_dir();
        std::fs::create_dir_all(&dir)
            .map_err(|e| sim_err(format!("creating {}: {e}", dir.display()), false))?;
        let script = dir.join("pbrl_sim_server.py");
        if std::fs::read_to_string(&script).ok().as_deref() != Some(SERVER) {
            let tmp = dir.join(format!("pbrl_sim_server.{}.tmp", std::process::id()));
            std::fs::write(&tmp, SERVER)
                .and_then(|_| std::fs::rename(&tmp, &script))
                .map_err(|e| sim_err(format!("writing {}: {e}", script.display()), false))?;
        }
        let (process, spec) = Self::start(task, seed, python, &script)?;
        Ok(Self {
            task: task.to_string(),
            seed,
            python: python.to_path_buf(),
            script,
            process: Some(process),
            spec,
            restarts: 0,
            step_timeout: Duration::from_secs(20),
        })
    }

    fn start(task: &str, seed: u64, python: &Path, script: &Path) -> Result<(Process, SimSpec)> {
        let mut p = Process::spawn(python, script)?;
        let req =
            serde_json::json!({ "kind": "metaworld", "task": task, "seed": seed, "num_envs": 1 });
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

    fn call(&mut self, op: u8, payload: &[u8]) -> Result<Vec<u8>> {
        if self.process.is_none() {
            let (p, _) = Self::start(&self.task, self.seed, &self.python, &self.script)?;
            self.process = Some(p);
            self.restarts += 1;
            tracing::warn!(task = %self.task, restarts = self.restarts, "simulator restarted");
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

    /// The scripted expert's action (`metaworld.policies`) for `obs`.
    pub fn expert_action(&mut self, obs: &[f32]) -> Result<Vec<f32>> {
        let bytes: Vec<u8> = obs.iter().flat_map(|x| x.to_le_bytes()).collect();
        Ok(f32s(&self.call(4, &bytes)?))
    }
}

impl Env for MetaWorldEnv {
    fn name(&self) -> String {
        self.task.clone()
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
        Ok(f32s(&self.call(2, &seed.to_le_bytes())?))
    }

    fn step(&mut self, action: &[f32]) -> Result<Step> {
        if action.len() != self.spec.act_dim {
            return Err(Error::Shape {
                what: "simulator action",
                expected: self.spec.act_dim,
                shape: format!("[{}]", self.spec.act_dim),
                found: action.len(),
            });
        }
        let mut a = action.to_vec();
        self.action_space().clip(&mut a);
        let bytes: Vec<u8> = a.iter().flat_map(|x| x.to_le_bytes()).collect();
        let resp = self.call(3, &bytes)?;
        let od = self.spec.obs_dim;
        if resp.len() != 4 * od + 4 + 3 {
            return Err(sim_err(
                format!("bad STEP reply of {} bytes", resp.len()),
                true,
            ));
        }
        Ok(Step {
            observation: f32s(&resp[..4 * od]),
            reward: f32s(&resp[4 * od..4 * od + 4])[0],
            terminated: resp[4 * od + 4] != 0,
            truncated: resp[4 * od + 5] != 0,
            success: resp[4 * od + 6] != 0,
        })
    }
}
