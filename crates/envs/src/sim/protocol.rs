//! The bridge's wire protocol: the task and spec a server is started with, rendered
//! frames, and the server process (framed binary messages over stdin/stdout, with timeouts).

use std::io::{BufReader, Read, Write};
use std::path::Path;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::error::Result;

use super::*;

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

    pub(super) fn create_request(
        &self,
        num_envs: usize,
        render: Option<(u32, u32)>,
    ) -> serde_json::Value {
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

pub(super) struct Process {
    pub(super) child: Child,
    pub(super) stdin: ChildStdin,
    pub(super) frames: Receiver<std::io::Result<Vec<u8>>>,
}

impl Process {
    pub(super) fn spawn(python: &Path, script: &Path) -> Result<Self> {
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

    pub(super) fn call(&mut self, op: u8, payload: &[u8], timeout: Duration) -> Result<Vec<u8>> {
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

pub(super) fn f32s(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}
