//! `pbrl bench sim`: simulator-bridge steps/s against raw Python stepping, and the wall
//! time of an evaluation.

use std::fmt::Write;
use std::time::Instant;

/// The bridge benchmark's deterministic action of copy `k` at step `t` (the Python
/// reference uses the same pattern).
pub(super) fn sim_action(t: usize, k: usize, dim: usize) -> Vec<f32> {
    (0..dim)
        .map(|j| ((t * 7 + k * 3 + j) % 11) as f32 / 5.0 - 1.0)
        .collect()
}

/// Environment steps per second through the bridge with `copies` environments per server,
/// `steps` steps in all (episodes reset as they end).
pub(super) fn bridge_steps_per_s(
    task: &envs::sim::SimTask,
    copies: usize,
    steps: usize,
    python: &std::path::Path,
) -> anyhow::Result<f64> {
    let mut env = envs::sim::SimEnv::new(task.clone(), copies, python)?;
    let ad = env.spec().act_dim;
    let seeds: Vec<u64> = (0..copies as u64).collect();
    env.reset_all(&seeds)?;
    let rounds = steps.div_ceil(copies);
    let start = Instant::now();
    for t in 0..rounds {
        let actions: Vec<f32> = (0..copies).flat_map(|k| sim_action(t, k, ad)).collect();
        let out = env.step_all(&actions)?;
        if out.iter().any(|s| s.terminated || s.truncated) {
            env.reset_all(&seeds)?;
        }
    }
    Ok((rounds * copies) as f64 / start.elapsed().as_secs_f64())
}

/// Steps per second of the same loop in Python, in process (`benches/reference/sim_step.py`).
pub(super) fn raw_python_steps_per_s(
    task: &str,
    steps: usize,
    python: &std::path::Path,
) -> Option<f64> {
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../benches/reference/sim_step.py");
    let out = std::process::Command::new(python)
        .arg(&script)
        .args(["--task", task, "--steps", &steps.to_string()])
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).ok()?;
    v["steps_per_s"].as_f64()
}

/// A policy that always returns the same action (evaluation timing: the simulator's cost).
pub(super) struct ConstantPolicy {
    obs_dim: usize,
    action: Vec<f32>,
}

impl envs::Policy for ConstantPolicy {
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    fn act_dim(&self) -> usize {
        self.action.len()
    }
    fn act(&self, _: &[f32]) -> envs::Result<Vec<f32>> {
        Ok(self.action.clone())
    }
    fn sample(&self, o: &[f32], _: &mut dyn rand::RngCore) -> envs::Result<Vec<f32>> {
        self.act(o)
    }
}

/// `pbrl bench sim`: steps/s of the simulator bridge with one environment per call and with
/// `batch` environments per call, against raw Python stepping of the same environment in
/// the same invocation; and the wall time of an `eval_episodes`-episode evaluation on every
/// core (one server per worker).
pub fn sim(task: &str, steps: usize, batch: usize, eval_episodes: usize) -> anyhow::Result<String> {
    let python = envs::sim::python(&|m| eprintln!("pbrl: {m}"))?;
    let sim_task = envs::sim::SimTask::parse(task);
    // Warm-up: the first server start imports the simulator (seconds).
    bridge_steps_per_s(&sim_task, 1, 10, &python)?;
    let single = bridge_steps_per_s(&sim_task, 1, steps, &python)?;
    let batched = bridge_steps_per_s(&sim_task, batch, steps, &python)?;
    let raw = raw_python_steps_per_s(task, steps, &python);
    let mut out = String::new();
    let _ = writeln!(
        out,
        "Simulator bridge, `{task}`, {steps} steps, one process (steps/s, higher is better)\n"
    );
    let _ = writeln!(out, "| stepping | steps/s | vs raw Python |");
    let _ = writeln!(out, "|---|---|---|");
    let ratio = |x: f64| raw.map_or("–".to_string(), |r| format!("{:.2}×", x / r));
    if let Some(r) = raw {
        let _ = writeln!(out, "| raw Python, in process | {r:.0} | 1.00× |");
    }
    let _ = writeln!(
        out,
        "| bridge, 1 env per call | {single:.0} | {} |",
        ratio(single)
    );
    let _ = writeln!(
        out,
        "| bridge, {batch} envs per call | {batched:.0} | {} |",
        ratio(batched)
    );
    if raw.is_none() {
        let _ = writeln!(
            out,
            "\n(raw Python reference unavailable: {} could not run benches/reference/sim_step.py)",
            python.display()
        );
    }
    if eval_episodes > 0 {
        let probe = envs::sim::SimEnv::new(sim_task.clone(), 1, &python)?;
        let policy = ConstantPolicy {
            obs_dim: probe.spec().obs_dim,
            action: vec![0.0; probe.spec().act_dim],
        };
        let horizon = envs::Env::max_episode_steps(&probe);
        drop(probe);
        let t = Instant::now();
        let report = envs::evaluate(
            || envs::sim::SimEnv::new(sim_task.clone(), 1, &python),
            &policy,
            &envs::EvalConfig {
                episodes: eval_episodes,
                ..envs::EvalConfig::default()
            },
        )?;
        let _ = writeln!(
            out,
            "\nEvaluation: {eval_episodes} episodes of up to {horizon} steps on {} workers in {:.1} s ({:.0} steps/s; server start-up included)",
            std::thread::available_parallelism().map_or(1, usize::from),
            t.elapsed().as_secs_f64(),
            report.mean_length * eval_episodes as f64 / t.elapsed().as_secs_f64()
        );
    }
    Ok(out)
}
