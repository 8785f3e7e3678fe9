//! The `Policy` vocabulary: what an evaluation harness or a data generator needs from a
//! controller. It lives here, in the lowest crate that uses it (the evaluation of
//! environments); `offline-rl` re-exports it for the policies it learns.

use rand::RngCore;

use crate::error::{Error, Result};

/// A controller mapping an observation to an action.
pub trait Policy {
    /// Observation width.
    fn obs_dim(&self) -> usize;

    /// Action width.
    fn act_dim(&self) -> usize;

    /// The deterministic action (the mode; what evaluation uses).
    fn act(&self, observation: &[f32]) -> Result<Vec<f32>>;

    /// A sampled action, drawing noise from `rng` so that rollouts are reproducible.
    fn sample(&self, observation: &[f32], rng: &mut dyn RngCore) -> Result<Vec<f32>>;
}

/// Checks that `observation` has the width `policy` expects.
pub fn check_observation(policy: &dyn Policy, observation: &[f32]) -> Result<()> {
    if observation.len() != policy.obs_dim() {
        return Err(Error::Shape {
            what: "policy observation",
            expected: policy.obs_dim(),
            shape: format!("[{}]", policy.obs_dim()),
            found: observation.len(),
        });
    }
    Ok(())
}
