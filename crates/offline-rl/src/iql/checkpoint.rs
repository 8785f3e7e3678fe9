//! Exact-resume checkpoints of a whole IQL run.

use std::path::Path;

use serde::{Deserialize, Serialize};

use nn_kernels::{Adam, AdamConfig, AdamState, SplitMix64, StackedMlp};

use crate::checkpoint::{read_latest, TensorFile};
use crate::error::{Error, Result};

use super::*;

pub(super) const CHECKPOINT_FORMAT: &str = "pbrl-iql-checkpoint";

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct CheckpointMeta {
    pub(super) format: String,
    pub(super) version: u32,
    pub(super) step: u64,
    pub(super) config: IqlConfig,
    pub(super) agent_seeds: Vec<u64>,
    pub(super) rng_states: Vec<u64>,
    /// Optimiser step count of each agent (its four optimisers step together).
    pub(super) adam_steps: Vec<u64>,
    pub(super) data_fingerprint: String,
    pub(super) obs_dim: usize,
    pub(super) act_dim: usize,
}

impl Iql {
    /// Resumes the latest checkpoint in `dir` on `data` (which must be the data it was
    /// trained on: the dataset and normalised rewards are checked by fingerprint). The
    /// resumed run continues bit-identically.
    pub fn resume(dir: &Path, data: IqlData) -> Result<Self> {
        let name = read_latest(dir)?.ok_or_else(|| Error::Checkpoint {
            path: dir.to_path_buf(),
            problem: "no `latest` file: not a checkpoint directory".into(),
        })?;
        let json_path = dir.join(format!("{name}.json"));
        let text = std::fs::read_to_string(&json_path).map_err(|source| Error::Io {
            path: json_path.clone(),
            source,
        })?;
        let fail = |problem: String| Error::Checkpoint {
            path: json_path.clone(),
            problem,
        };
        let meta: CheckpointMeta =
            serde_json::from_str(&text).map_err(|e| fail(format!("not an IQL checkpoint: {e}")))?;
        if meta.format != CHECKPOINT_FORMAT || meta.version != 1 {
            return Err(fail(format!(
                "expected format `{CHECKPOINT_FORMAT}` version 1, found `{}` version {}",
                meta.format, meta.version
            )));
        }
        if meta.data_fingerprint != data.fingerprint {
            return Err(fail(format!(
                "trained on data {} but resumed on {}: same dataset and rewards are needed",
                meta.data_fingerprint, data.fingerprint
            )));
        }
        let agents = meta.agent_seeds.len();
        if meta.rng_states.len() != agents || meta.adam_steps.len() != agents {
            return Err(fail(format!(
                "{} RNG states and {} optimiser step counts for {agents} agents",
                meta.rng_states.len(),
                meta.adam_steps.len()
            )));
        }
        let mut iql = Self::with_seeds(meta.config, data, meta.agent_seeds)?;
        let file = TensorFile::load(&dir.join(format!("{name}.safetensors")))?;
        let adam = AdamConfig::default();
        for (k, a) in iql.agents.iter_mut().enumerate() {
            let net = |net: &StackedMlp, n: &str| -> Result<StackedMlp> {
                let p = file.get(&format!("agent{k}.{n}"), net.params().len())?;
                StackedMlp::from_params(net.shape().clone(), net.members(), net.input_group(), p)
                    .map(|loaded| loaded.with_precision(net.precision()))
                    .map_err(|e| fail(e.to_string()))
            };
            a.q = net(&a.q, "q")?;
            a.q_target = net(&a.q_target, "q_target")?;
            a.v = net(&a.v, "v")?;
            a.actor = net(&a.actor, "actor")?;
            a.log_std = file.get(&format!("agent{k}.log_std"), a.log_std.len())?;
            let t = meta.adam_steps[k];
            let opt = |n: &str, len: usize| -> Result<Adam> {
                Ok(Adam::from_state(
                    adam,
                    AdamState {
                        t,
                        m: file.get(&format!("agent{k}.adam.{n}.m"), len)?,
                        v: file.get(&format!("agent{k}.adam.{n}.v"), len)?,
                    },
                ))
            };
            a.opt_q = opt("q", a.q.params().len())?;
            a.opt_v = opt("v", a.v.params().len())?;
            a.opt_actor = opt("actor", a.actor.params().len())?;
            a.opt_log_std = opt("log_std", a.log_std.len())?;
            a.rng = SplitMix64::new(meta.rng_states[k]);
        }
        iql.step = meta.step;
        Ok(iql)
    }
}
