//! The trained actor as a `Policy` (deterministic `tanh(μ(s))`).

use rand::RngCore;
use rand_distr::{Distribution, StandardNormal};

use nn_kernels::StackedMlp;

use crate::algorithm::Policy;
use crate::error::Result;

use super::*;

/// A learned IQL policy: `N(tanh(μ(s)), σ)`; the deterministic action is `tanh(μ(s))`.
#[derive(Debug, Clone)]
pub struct IqlPolicy {
    pub(super) actor: StackedMlp,
    pub(super) log_std: Vec<f32>,
    pub(super) obs_norm: Option<ObsNorm>,
    pub(super) obs_dim: usize,
}

impl IqlPolicy {
    /// Deterministic actions for `rows` observations at once (`rows × obs_dim`).
    pub fn act_batch(&self, observations: &[f32], rows: usize) -> Result<Vec<f32>> {
        if observations.len() != rows * self.obs_dim {
            return Err(envs::Error::Shape {
                what: "policy observations",
                expected: rows * self.obs_dim,
                shape: format!("[{rows}, {}]", self.obs_dim),
                found: observations.len(),
            }
            .into());
        }
        let mut x = observations.to_vec();
        if let Some(n) = &self.obs_norm {
            n.apply(&mut x);
        }
        let mut out = self.actor.forward_member(0, &x, rows);
        out.iter_mut().for_each(|a| *a = a.tanh());
        Ok(out)
    }
}

impl Policy for IqlPolicy {
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    fn act_dim(&self) -> usize {
        self.log_std.len()
    }

    fn act(&self, observation: &[f32]) -> envs::Result<Vec<f32>> {
        envs::policy::check_observation(self, observation)?;
        let mut x = observation.to_vec();
        if let Some(n) = &self.obs_norm {
            n.apply(&mut x);
        }
        let mut out = self.actor.forward_member(0, &x, 1);
        out.iter_mut().for_each(|a| *a = a.tanh());
        Ok(out)
    }

    fn sample(&self, observation: &[f32], rng: &mut dyn RngCore) -> envs::Result<Vec<f32>> {
        let mut a = self.act(observation)?;
        for (x, l) in a.iter_mut().zip(&self.log_std) {
            let eps: f32 = StandardNormal.sample(rng);
            *x = (*x + l.exp() * eps).clamp(-1.0, 1.0);
        }
        Ok(a)
    }
}
