//! The `Env` vocabulary: what every environment — native or behind the simulator bridge —
//! offers to data generation and evaluation.

use serde::{Deserialize, Serialize};

use crate::error::Result;

/// A box space: `dim` values, each within `[low, high]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BoxSpace {
    /// Lower bounds.
    pub low: Vec<f32>,
    /// Upper bounds.
    pub high: Vec<f32>,
}

impl BoxSpace {
    /// `dim` values in `[low, high]`.
    pub fn uniform(dim: usize, low: f32, high: f32) -> Self {
        Self {
            low: vec![low; dim],
            high: vec![high; dim],
        }
    }

    /// Width.
    pub fn dim(&self) -> usize {
        self.low.len()
    }

    /// Clips `x` into the space, in place.
    pub fn clip(&self, x: &mut [f32]) {
        for ((v, lo), hi) in x.iter_mut().zip(&self.low).zip(&self.high) {
            *v = v.clamp(*lo, *hi);
        }
    }
}

/// What one step returns.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// The next observation.
    pub observation: Vec<f32>,
    /// The reward of the transition.
    pub reward: f32,
    /// The episode ended in a terminal state (no bootstrapping past it).
    pub terminated: bool,
    /// The episode was cut by the time limit (bootstrapping continues).
    pub truncated: bool,
    /// The task's success signal at this step.
    pub success: bool,
}

/// An episodic environment with continuous observations and actions.
pub trait Env {
    /// A short stable name, e.g. `maze-umaze`.
    fn name(&self) -> String;
    /// The observation space.
    fn observation_space(&self) -> BoxSpace;
    /// The action space.
    fn action_space(&self) -> BoxSpace;
    /// The time limit.
    fn max_episode_steps(&self) -> usize;
    /// Starts an episode; the same seed gives the same start.
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>>;
    /// Applies `action` (clipped into the action space).
    fn step(&mut self, action: &[f32]) -> Result<Step>;
}
