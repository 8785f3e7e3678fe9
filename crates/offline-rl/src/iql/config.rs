//! IQL's settings: the paper's defaults, the presets per benchmark, validation.

use nn_kernels::{ComputeDevice, Precision};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::reward_normalization::{ReturnRangeParams, RewardNormalization};

/// How the actor's learning rate evolves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ActorSchedule {
    /// Cosine decay from `actor_lr` to 0 over `steps` (the IQL paper's choice).
    #[default]
    Cosine,
    /// Constant `actor_lr`.
    Constant,
}

/// IQL's hyper-parameters; `Default` is the paper's Meta-World setting (Table 4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IqlConfig {
    /// Expectile τ of the value loss.
    pub expectile: f32,
    /// Inverse temperature α of the advantage weights.
    pub temperature: f32,
    /// Discount γ.
    pub discount: f32,
    /// Polyak rate of the target critics.
    pub target_update: f32,
    /// Critic learning rate.
    pub critic_lr: f32,
    /// Value learning rate.
    pub value_lr: f32,
    /// Actor learning rate (start of the schedule).
    pub actor_lr: f32,
    /// Actor learning-rate schedule.
    pub actor_schedule: ActorSchedule,
    /// Transitions per minibatch, per agent.
    pub batch_size: usize,
    /// Hidden widths of every network (ReLU).
    pub hidden: Vec<usize>,
    /// Clip of the advantage weights exp(α·A).
    pub max_weight: f32,
    /// Lower clamp of the policy's log standard deviation.
    pub log_std_min: f32,
    /// Upper clamp of the policy's log standard deviation.
    pub log_std_max: f32,
    /// Length of the run the schedule is defined over.
    pub steps: u64,
    /// Reward normalisation applied to every reward column before training.
    pub reward_normalization: RewardNormalization,
    /// Parameters of [`RewardNormalization::ReturnRange`].
    pub return_range: ReturnRangeParams,
    /// Standardise observations with the dataset's mean and standard deviation.
    pub normalize_observations: bool,
    /// Seed from which every agent's seed is derived (unless given explicitly).
    pub seed: u64,
    /// Arithmetic of every network's matrix products (fp32 master weights either way);
    /// omitted from saved configs when fp32, so configs written before it read the same.
    #[serde(skip_serializing_if = "Precision::is_fp32")]
    pub precision: Precision,
    /// Where the agents train: `cpu` (the fused kernels) or `cuda:N` (candle's ops composed,
    /// the same losses and minibatches); omitted from saved configs when `cpu`.
    #[serde(skip_serializing_if = "ComputeDevice::is_cpu")]
    pub device: ComputeDevice,
}

impl Default for IqlConfig {
    fn default() -> Self {
        Self {
            expectile: 0.7,
            temperature: 3.0,
            discount: 0.99,
            target_update: 5e-3,
            critic_lr: 3e-4,
            value_lr: 3e-4,
            actor_lr: 3e-4,
            actor_schedule: ActorSchedule::Cosine,
            batch_size: 256,
            hidden: vec![256, 256],
            max_weight: 100.0,
            log_std_min: -10.0,
            log_std_max: 2.0,
            steps: 1_000_000,
            reward_normalization: RewardNormalization::ReturnRange,
            return_range: ReturnRangeParams::default(),
            normalize_observations: false,
            seed: 0,
            precision: Precision::Fp32,
            device: ComputeDevice::Cpu,
        }
    }
}

impl IqlConfig {
    /// The paper's Meta-World setting (τ 0.7, α 3, rewards scaled to a 500-step range).
    pub fn metaworld() -> Self {
        Self::default()
    }

    /// The PT code's AntMaze setting for learned rewards: τ 0.9, α 10, rewards less each
    /// episode's share of the lowest return, scaled to a 1000-step return range, shifted by
    /// −1 (for the dataset's own reward the PT code only shifts: [`RewardNormalization::Shift`]).
    pub fn antmaze() -> Self {
        Self {
            expectile: 0.9,
            temperature: 10.0,
            return_range: ReturnRangeParams {
                scale: 1000.0,
                shift: -1.0,
                subtract_min_return: true,
            },
            ..Self::default()
        }
    }

    /// The native point maze: the AntMaze setting (τ 0.9, α 10) with rewards min–max
    /// scaled to `[0, 1]` (the true sparse reward is already 0/1; learned rewards are
    /// brought to the same range). Measured on the u-maze and medium maze without goal
    /// termination: 100 with the 0/1 reward, 0 with it shifted to `r − 1`, 0 for behaviour
    /// cloning of the same data.
    pub fn maze() -> Self {
        Self {
            reward_normalization: RewardNormalization::MinMax,
            ..Self::antmaze()
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        let fail = |field: &'static str, problem: String| {
            Err(Error::Config {
                config: "iql",
                field,
                problem,
            })
        };
        if !(self.expectile > 0.0 && self.expectile < 1.0) {
            return fail(
                "expectile",
                format!("must lie in (0, 1), found {}", self.expectile),
            );
        }
        if !(self.discount >= 0.0 && self.discount <= 1.0) {
            return fail(
                "discount",
                format!("must lie in [0, 1], found {}", self.discount),
            );
        }
        if !(self.target_update > 0.0 && self.target_update <= 1.0) {
            return fail(
                "target_update",
                format!("must lie in (0, 1], found {}", self.target_update),
            );
        }
        for (field, v) in [
            ("temperature", self.temperature),
            ("critic_lr", self.critic_lr),
            ("value_lr", self.value_lr),
            ("actor_lr", self.actor_lr),
            ("max_weight", self.max_weight),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return fail(field, format!("must be positive and finite, found {v}"));
            }
        }
        if self.batch_size == 0 {
            return fail("batch_size", "must be at least 1, found 0".into());
        }
        if self.hidden.contains(&0) {
            return fail(
                "hidden",
                format!("widths must be positive, found {:?}", self.hidden),
            );
        }
        if self.log_std_min >= self.log_std_max {
            return fail(
                "log_std_min",
                format!(
                    "must be below log_std_max ({} >= {})",
                    self.log_std_min, self.log_std_max
                ),
            );
        }
        if self.steps == 0 {
            return fail("steps", "must be at least 1, found 0".into());
        }
        if let Some(problem) = self.device.precision_problem(self.precision) {
            return fail("precision", problem);
        }
        Ok(())
    }
}
