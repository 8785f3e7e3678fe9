//! An ensemble of linear rewards drawn from the confidence set of Eq. 7: the centre (the
//! projected MLE) and points on the ellipsoid's boundary in random directions. It is the
//! linear-MDP stand-in for OPRIDE's reward ensemble: the members disagree exactly where the
//! labels leave θ uncertain, so value-difference selection probes those directions.

use nalgebra::DVector;
use rand::rngs::StdRng;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use datasets::{OfflineDataset, PreferenceSet, SegmentBatch};

use crate::error::{Error, Result};
use crate::linear::{ConfidenceSet, LinearRewardConfig, LinearRewardModel};
use crate::model::{EnsembleRewardModel, FitReport, PreferenceLearner, RewardModel};

/// Configuration of a [`LinearEnsemble`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LinearEnsembleConfig {
    /// The linear model and its fit.
    pub linear: LinearRewardConfig,
    /// Members `M`: the centre and `M − 1` boundary points.
    pub members: usize,
    /// Norm bound W of the projected MLE.
    pub bound: f64,
    /// Confidence level δ of the set.
    pub delta: f64,
    /// Seed of the boundary directions (fit `c` draws from `seed + c`).
    pub seed: u64,
}

impl Default for LinearEnsembleConfig {
    fn default() -> Self {
        Self {
            linear: LinearRewardConfig::default(),
            members: 5,
            bound: 100.0,
            delta: 0.1,
            seed: 0,
        }
    }
}

/// Linear rewards sampled from the confidence set; the centre is the model's reward.
#[derive(Debug, Clone)]
pub struct LinearEnsemble {
    config: LinearEnsembleConfig,
    centre: LinearRewardModel,
    members: Vec<LinearRewardModel>,
    set: Option<ConfidenceSet>,
    fits: u64,
}

impl LinearEnsemble {
    /// An ensemble over `obs_dim`/`act_dim` inputs; before the first fit every member is θ = 0.
    pub fn new(config: LinearEnsembleConfig, obs_dim: usize, act_dim: usize) -> Result<Self> {
        config.linear.validate()?;
        if config.members == 0 {
            return Err(Error::Config {
                config: "linear ensemble",
                field: "members",
                problem: "must be at least 1, found 0".into(),
            });
        }
        let centre = LinearRewardModel::new(config.linear.clone(), obs_dim, act_dim)?;
        Ok(Self {
            members: vec![centre.clone(); config.members],
            centre,
            set: None,
            fits: 0,
            config,
        })
    }

    /// The members' parameters (the centre first).
    pub fn thetas(&self) -> Vec<DVector<f64>> {
        self.members.iter().map(|m| m.theta().clone()).collect()
    }

    /// The confidence set of the last fit.
    pub fn confidence_set(&self) -> Option<&ConfidenceSet> {
        self.set.as_ref()
    }

    /// The centre model.
    pub fn centre(&self) -> &LinearRewardModel {
        &self.centre
    }
}

impl RewardModel for LinearEnsemble {
    fn obs_dim(&self) -> usize {
        self.centre.obs_dim()
    }

    fn act_dim(&self) -> usize {
        self.centre.act_dim()
    }

    fn step_rewards(&self, batch: &SegmentBatch) -> Result<Vec<f32>> {
        self.centre.step_rewards(batch)
    }

    fn segment_scores(&self, batch: &SegmentBatch) -> Result<Vec<f64>> {
        self.centre.segment_scores(batch)
    }

    fn as_ensemble(&self) -> Option<&dyn EnsembleRewardModel> {
        Some(self)
    }
}

impl EnsembleRewardModel for LinearEnsemble {
    fn members(&self) -> usize {
        self.members.len()
    }

    fn member_step_rewards(&self, batch: &SegmentBatch) -> Result<Vec<Vec<f32>>> {
        self.members.iter().map(|m| m.step_rewards(batch)).collect()
    }

    fn member_segment_scores(&self, batch: &SegmentBatch) -> Result<Vec<Vec<f64>>> {
        self.members
            .iter()
            .map(|m| m.segment_scores(batch))
            .collect()
    }
}

impl PreferenceLearner for LinearEnsemble {
    fn fit(&mut self, dataset: &OfflineDataset, labels: &PreferenceSet) -> Result<FitReport> {
        let set =
            self.centre
                .confidence_set(dataset, labels, self.config.bound, self.config.delta)?;
        // `confidence_set` leaves the model at the plain MLE; its report is the fit's.
        let report = self.centre.fit(dataset, labels)?;
        self.centre.set_theta(set.center.clone())?;
        let mut rng = StdRng::seed_from_u64(self.config.seed.wrapping_add(self.fits));
        self.fits += 1;
        let d = self.centre.dim();
        let mut members = vec![self.centre.clone()];
        for _ in 1..self.config.members {
            let u = DVector::from_iterator(d, (0..d).map(|_| StandardNormal.sample(&mut rng)));
            let mut m = self.centre.clone();
            m.set_theta(set.boundary_point(&u)?)?;
            members.push(m);
        }
        self.members = members;
        self.set = Some(set);
        Ok(report)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::{labels, planted};

    #[test]
    fn members_lie_on_the_confidence_boundary_and_shrink_with_labels() {
        let theta = [0.8, -0.5, 0.3];
        let ds = planted(&theta, 30, 8, 1);
        let mut spread = Vec::new();
        for n in [5, 200] {
            let set = labels(&ds, n, 8, 2);
            let mut ens = LinearEnsemble::new(LinearEnsembleConfig::default(), 3, 1).unwrap();
            ens.fit(&ds, &set).unwrap();
            let cs = ens.confidence_set().unwrap().clone();
            let thetas = ens.thetas();
            assert_eq!(thetas.len(), 5);
            assert_eq!(thetas[0], cs.center);
            for t in &thetas[1..] {
                assert!((cs.distance(t) - cs.beta).abs() < 1e-6 * cs.beta.max(1.0));
            }
            let mean_gap: f64 = thetas[1..]
                .iter()
                .map(|t| (t - &cs.center).norm())
                .sum::<f64>()
                / 4.0;
            spread.push(mean_gap);
            assert!(ens.as_ensemble().is_some());
        }
        assert!(
            spread[1] < spread[0],
            "more labels, tighter members: {spread:?}"
        );
    }

    #[test]
    fn zero_members_is_a_config_error() {
        let cfg = LinearEnsembleConfig {
            members: 0,
            ..Default::default()
        };
        let err = LinearEnsemble::new(cfg, 3, 1).unwrap_err();
        assert!(err.to_string().contains("members"), "{err}");
    }
}
