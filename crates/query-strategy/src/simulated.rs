//! The B-Pref family of simulated teachers (Lee et al. 2021): stochastic, myopic, mistake,
//! skip and equal, as one configurable teacher whose special cases are named constructors.

use rand::rngs::StdRng;
use rand::Rng;
use serde::{Deserialize, Serialize};

use datasets::{OfflineDataset, PreferenceLabel, PreferencePair, WeightedSegment};
use pref_model::bradley_terry::sigmoid;

use crate::error::{Error, Result};
use crate::teacher::{Answer, Teacher};

/// A simulated teacher's irrationalities. `Default` is the perfectly rational oracle.
///
/// The answer is produced as B-Pref does it: (1) **skip** when both (undiscounted, weighted)
/// returns are below `skip_threshold`; (2) **equal**: a tie when they differ by at most
/// `equal_threshold`; (3) **myopic** returns `Σ_h γ^{L−1−h} w_h r_h` weigh late steps more;
/// (4) **stochastic**: the first item wins with probability `σ(β (R¹ − R²))` (`β = ∞`: the
/// larger return wins); (5) **mistake**: the label is flipped with probability `ε`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimulatedTeacher {
    /// Rationality β of the Bradley–Terry choice (`inf`: deterministic).
    pub beta: f64,
    /// Myopic discount γ ∈ (0, 1] (1: not myopic).
    pub gamma: f64,
    /// Probability ε of flipping the label.
    pub mistake: f64,
    /// Skip when both returns are below this (`-inf`: never skip).
    pub skip_threshold: f64,
    /// Tie when the returns differ by at most this (0: ties only on equality).
    pub equal_threshold: f64,
}

impl Default for SimulatedTeacher {
    fn default() -> Self {
        Self {
            beta: f64::INFINITY,
            gamma: 1.0,
            mistake: 0.0,
            skip_threshold: f64::NEG_INFINITY,
            equal_threshold: 0.0,
        }
    }
}

impl SimulatedTeacher {
    /// The rational oracle.
    pub fn oracle() -> Self {
        Self::default()
    }
    /// Bradley–Terry choices with rationality β.
    pub fn stochastic(beta: f64) -> Self {
        Self {
            beta,
            ..Self::default()
        }
    }
    /// Discounted (myopic) returns.
    pub fn myopic(gamma: f64) -> Self {
        Self {
            gamma,
            ..Self::default()
        }
    }
    /// Flips labels with probability ε.
    pub fn mistake(epsilon: f64) -> Self {
        Self {
            mistake: epsilon,
            ..Self::default()
        }
    }
    /// Skips pairs whose returns are both below the threshold.
    pub fn skip(threshold: f64) -> Self {
        Self {
            skip_threshold: threshold,
            ..Self::default()
        }
    }
    /// Ties pairs whose returns are within the threshold.
    pub fn equal(threshold: f64) -> Self {
        Self {
            equal_threshold: threshold,
            ..Self::default()
        }
    }

    /// Checks the ranges.
    pub fn validate(&self) -> Result<()> {
        let fail = |field: &'static str, problem: String| Error::Config {
            config: "simulated teacher",
            field,
            problem,
        };
        if self.beta.is_nan() || self.beta <= 0.0 {
            return Err(fail(
                "beta",
                format!("must be > 0 (inf for deterministic), found {}", self.beta),
            ));
        }
        if !(self.gamma > 0.0 && self.gamma <= 1.0) {
            return Err(fail(
                "gamma",
                format!("must be in (0, 1], found {}", self.gamma),
            ));
        }
        if !(0.0..=1.0).contains(&self.mistake) {
            return Err(fail(
                "mistake",
                format!("must be in [0, 1], found {}", self.mistake),
            ));
        }
        if self.equal_threshold.is_nan() || self.equal_threshold < 0.0 {
            return Err(fail(
                "equal_threshold",
                format!("must be >= 0, found {}", self.equal_threshold),
            ));
        }
        if self.skip_threshold.is_nan() {
            return Err(fail(
                "skip_threshold",
                "must be a number (-inf: never skip)".into(),
            ));
        }
        Ok(())
    }

    fn discounted(&self, dataset: &OfflineDataset, item: &WeightedSegment) -> Result<f64> {
        let view = dataset.segment(&item.segment)?;
        let rewards = view
            .rewards()
            .ok_or_else(|| datasets::Error::MissingRewards {
                source_name: dataset.metadata().source.clone(),
                needed_by: "the simulated teacher".into(),
            })?;
        let l = rewards.len();
        Ok(rewards
            .iter()
            .enumerate()
            .map(|(h, &r)| {
                self.gamma.powi((l - 1 - h) as i32) * f64::from(item.weight(h)) * f64::from(r)
            })
            .sum())
    }
}

impl Teacher for SimulatedTeacher {
    fn name(&self) -> String {
        let d = Self::default();
        let mut parts = Vec::new();
        if self.beta != d.beta {
            parts.push(format!("beta={}", self.beta));
        }
        if self.gamma != d.gamma {
            parts.push(format!("gamma={}", self.gamma));
        }
        if self.mistake != d.mistake {
            parts.push(format!("mistake={}", self.mistake));
        }
        if self.skip_threshold != d.skip_threshold {
            parts.push(format!("skip={}", self.skip_threshold));
        }
        if self.equal_threshold != d.equal_threshold {
            parts.push(format!("equal={}", self.equal_threshold));
        }
        if parts.is_empty() {
            "simulated:oracle".into()
        } else {
            format!("simulated:{}", parts.join(","))
        }
    }

    fn answer(
        &mut self,
        dataset: &OfflineDataset,
        pair: &PreferencePair,
        rng: &mut StdRng,
    ) -> Result<Answer> {
        self.validate()?;
        let r1 = dataset.true_return(&pair.first, "the simulated teacher")?;
        let r2 = dataset.true_return(&pair.second, "the simulated teacher")?;
        if r1 < self.skip_threshold && r2 < self.skip_threshold {
            return Ok(Answer::Skip);
        }
        if (r1 - r2).abs() <= self.equal_threshold {
            return Ok(Answer::Label(PreferenceLabel::Tie));
        }
        let (m1, m2) = if self.gamma < 1.0 {
            (
                self.discounted(dataset, &pair.first)?,
                self.discounted(dataset, &pair.second)?,
            )
        } else {
            (r1, r2)
        };
        let first_wins = if self.beta.is_infinite() {
            if m1 == m2 {
                return Ok(Answer::Label(PreferenceLabel::Tie));
            }
            m1 > m2
        } else {
            rng.random_bool(sigmoid(self.beta * (m1 - m2)))
        };
        let first_wins = if self.mistake > 0.0 && rng.random_bool(self.mistake) {
            !first_wins
        } else {
            first_wins
        };
        Ok(Answer::Label(if first_wins {
            PreferenceLabel::First
        } else {
            PreferenceLabel::Second
        }))
    }
}
