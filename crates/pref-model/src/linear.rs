//! The linear Bradley–Terry reward model `r(s, a) = θᵀx(s, a)`, fitted by L2-regularised
//! logistic regression on weighted feature differences (Newton's method on nalgebra).
//!
//! For a labelled pair the model's margin is `θᵀ(Σ_h w¹_h x¹_h − Σ_h w²_h x²_h)`, so fitting
//! is logistic regression on those differences, minimising
//! `Σ_i CE(θᵀz_i, y_i) + (λ/2)‖θ‖²` (ties give `y = ½`).

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use datasets::{OfflineDataset, PreferenceSet, SegmentBatch, WeightedSegment};

use crate::bradley_terry::{cross_entropy, cross_entropy_grad, loss_and_accuracy, sigmoid};
use crate::error::{Error, Result};
use crate::model::{check_batch, FitReport, PreferenceLearner, RewardModel};

/// Which inputs the linear reward reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum LinearInputs {
    /// `x = s`: rewards on observations (state features), as in the chain MDP.
    #[default]
    Observation,
    /// `x = [s, a]`: rewards on observation–action pairs.
    ObservationAction,
}

/// Configuration of the linear model and its fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LinearRewardConfig {
    /// Which inputs form the features.
    pub inputs: LinearInputs,
    /// L2 regularisation λ (1.0, as scikit-learn's `LogisticRegression(C = 1)`).
    pub l2: f64,
    /// Newton iterations at most.
    pub max_iterations: usize,
    /// Stop when half the squared Newton decrement, `gᵀH⁻¹g / 2` (a bound on the remaining
    /// gap to the optimum of the objective), falls below this.
    pub tolerance: f64,
}

impl Default for LinearRewardConfig {
    fn default() -> Self {
        Self {
            inputs: LinearInputs::Observation,
            l2: 1.0,
            max_iterations: 100,
            tolerance: 1e-8,
        }
    }
}

impl LinearRewardConfig {
    /// Checks the ranges (λ > 0 keeps the Newton system positive definite).
    pub fn validate(&self) -> Result<()> {
        if !(self.l2 > 0.0 && self.l2.is_finite()) {
            return Err(Error::Config {
                config: "linear reward",
                field: "l2",
                problem: format!("must be a positive finite number, found {}", self.l2),
            });
        }
        if self.max_iterations == 0 {
            return Err(Error::Config {
                config: "linear reward",
                field: "max_iterations",
                problem: "must be at least 1, found 0".into(),
            });
        }
        Ok(())
    }
}

/// A linear reward model.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearRewardModel {
    config: LinearRewardConfig,
    obs_dim: usize,
    act_dim: usize,
    theta: DVector<f64>,
}

impl LinearRewardModel {
    /// A model with θ = 0 for inputs of the given widths.
    pub fn new(config: LinearRewardConfig, obs_dim: usize, act_dim: usize) -> Result<Self> {
        config.validate()?;
        let dim = match config.inputs {
            LinearInputs::Observation => obs_dim,
            LinearInputs::ObservationAction => obs_dim + act_dim,
        };
        Ok(Self {
            config,
            obs_dim,
            act_dim,
            theta: DVector::zeros(dim),
        })
    }

    /// The feature dimension `d`.
    pub fn dim(&self) -> usize {
        self.theta.len()
    }

    /// The parameter θ.
    pub fn theta(&self) -> &DVector<f64> {
        &self.theta
    }

    /// Replaces θ (length must be `dim()`).
    pub fn set_theta(&mut self, theta: DVector<f64>) -> Result<()> {
        if theta.len() != self.dim() {
            return Err(Error::Shape {
                what: "linear reward parameter",
                expected: format!("[{}]", self.dim()),
                found: format!("[{}]", theta.len()),
            });
        }
        self.theta = theta;
        Ok(())
    }

    /// The configuration.
    pub fn config(&self) -> &LinearRewardConfig {
        &self.config
    }

    fn step_features(&self, batch: &SegmentBatch, b: usize, h: usize) -> DVector<f64> {
        let obs = batch.observation(b, h).iter();
        match self.config.inputs {
            LinearInputs::Observation => {
                DVector::from_iterator(self.dim(), obs.map(|&v| f64::from(v)))
            }
            LinearInputs::ObservationAction => DVector::from_iterator(
                self.dim(),
                obs.chain(batch.action(b, h)).map(|&v| f64::from(v)),
            ),
        }
    }

    /// The reward `θᵀx_t` of every transition of `dataset`, in dataset order.
    pub fn transition_rewards(&self, dataset: &OfflineDataset) -> Result<Vec<f64>> {
        if dataset.obs_dim() != self.obs_dim || dataset.act_dim() != self.act_dim {
            return Err(Error::Shape {
                what: "dataset for linear rewards",
                expected: format!("obs_dim {}, act_dim {}", self.obs_dim, self.act_dim),
                found: format!(
                    "obs_dim {}, act_dim {}",
                    dataset.obs_dim(),
                    dataset.act_dim()
                ),
            });
        }
        let cols = dataset.columns();
        let (od, ad) = (self.obs_dim, self.act_dim);
        Ok((0..dataset.len())
            .map(|t| {
                let obs = cols.observations[t * od..(t + 1) * od].iter();
                let x: Box<dyn Iterator<Item = &f32>> = match self.config.inputs {
                    LinearInputs::Observation => Box::new(obs),
                    LinearInputs::ObservationAction => {
                        Box::new(obs.chain(&cols.actions[t * ad..(t + 1) * ad]))
                    }
                };
                x.zip(self.theta.iter())
                    .map(|(&v, w)| f64::from(v) * w)
                    .sum()
            })
            .collect())
    }

    /// Weighted feature sums `φ(w, τ) = Σ_h w_h x_h`, one column per item.
    pub fn trajectory_features(&self, batch: &SegmentBatch) -> Result<DMatrix<f64>> {
        check_batch(self, batch)?;
        let mut out = DMatrix::zeros(self.dim(), batch.batch);
        for b in 0..batch.batch {
            let mut col = DVector::zeros(self.dim());
            for h in 0..batch.steps {
                let w = f64::from(batch.weights[b * batch.steps + h]);
                if w != 0.0 {
                    col.axpy(w, &self.step_features(batch, b, h), 1.0);
                }
            }
            out.set_column(b, &col);
        }
        Ok(out)
    }

    /// Feature differences `z_i = φ(first_i) − φ(second_i)` (columns) and targets `y_i`.
    pub fn label_differences(
        &self,
        dataset: &OfflineDataset,
        labels: &PreferenceSet,
    ) -> Result<(DMatrix<f64>, Vec<f64>)> {
        let items: Vec<WeightedSegment> = labels
            .records()
            .iter()
            .flat_map(|r| [r.first.clone(), r.second.clone()])
            .collect();
        let batch = SegmentBatch::gather(dataset, &items)?;
        let feats = self.trajectory_features(&batch)?;
        let n = labels.len();
        let mut z = DMatrix::zeros(self.dim(), n);
        for i in 0..n {
            z.set_column(i, &(feats.column(2 * i) - feats.column(2 * i + 1)));
        }
        Ok((
            z,
            labels.records().iter().map(|r| r.label.target()).collect(),
        ))
    }

    fn objective(&self, z: &DMatrix<f64>, y: &[f64], theta: &DVector<f64>) -> f64 {
        let margins = z.tr_mul(theta);
        let ce: f64 = margins
            .iter()
            .zip(y)
            .map(|(&m, &t)| cross_entropy(m, t))
            .sum();
        ce + 0.5 * self.config.l2 * theta.norm_squared()
    }

    /// Newton's method with backtracking on the regularised logistic loss.
    fn newton(&mut self, z: &DMatrix<f64>, y: &[f64]) -> Result<(usize, bool)> {
        let d = self.dim();
        let lambda = self.config.l2;
        let mut theta = self.theta.clone();
        let mut f = self.objective(z, y, &theta);
        for it in 0..self.config.max_iterations {
            let margins = z.tr_mul(&theta);
            let g_resid: DVector<f64> = DVector::from_iterator(
                y.len(),
                margins
                    .iter()
                    .zip(y)
                    .map(|(&m, &t)| cross_entropy_grad(m, t)),
            );
            let grad = z * &g_resid + lambda * &theta;
            let curv: Vec<f64> = margins
                .iter()
                .map(|&m| sigmoid(m) * (1.0 - sigmoid(m)))
                .collect();
            let mut zs = z.clone();
            for (i, mut col) in zs.column_iter_mut().enumerate() {
                col *= curv[i];
            }
            let hess = &zs * z.transpose() + DMatrix::identity(d, d) * lambda;
            let step = hess
                .cholesky()
                .ok_or_else(|| Error::Training {
                    model: "linear reward",
                    problem: "Newton system is not positive definite (non-finite features?)".into(),
                })?
                .solve(&grad);
            // Newton decrement λ²/2 = gᵀH⁻¹g/2 bounds the remaining suboptimality.
            if 0.5 * grad.dot(&step) < self.config.tolerance {
                self.theta = theta;
                return Ok((it, true));
            }
            let mut t = 1.0;
            loop {
                let cand = &theta - t * &step;
                let fc = self.objective(z, y, &cand);
                if fc <= f - 1e-4 * t * grad.dot(&step) || t < 1e-10 {
                    theta = cand;
                    f = fc;
                    break;
                }
                t *= 0.5;
            }
        }
        self.theta = theta;
        Ok((self.config.max_iterations, false))
    }
}

/// The confidence set `C_k(δ) = {θ : ‖θ − θ̂_k‖_{Σ_k} ≤ β_k(δ)}` of Eq. 7 around the
/// projected MLE.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfidenceSet {
    /// The centre θ̂_k (projected MLE, Eq. 17).
    pub center: DVector<f64>,
    /// `Σ_k = λI + Σ_i z_i z_iᵀ` over the labels' feature differences.
    pub sigma: DMatrix<f64>,
    /// The radius β_k(δ) of Lemma 7.
    pub beta: f64,
}

impl ConfidenceSet {
    /// `‖θ − θ̂‖_Σ`.
    pub fn distance(&self, theta: &DVector<f64>) -> f64 {
        let d = theta - &self.center;
        (d.dot(&(&self.sigma * &d))).max(0.0).sqrt()
    }

    /// Whether θ lies in the set.
    pub fn contains(&self, theta: &DVector<f64>) -> bool {
        self.distance(theta) <= self.beta * (1.0 + 1e-9)
    }

    /// The point of the boundary in direction `u` (any non-zero vector):
    /// `θ̂ + β L⁻ᵀ u/‖u‖` with `Σ = LLᵀ`, so that `‖θ − θ̂‖_Σ = β`.
    pub fn boundary_point(&self, u: &DVector<f64>) -> Result<DVector<f64>> {
        let chol = self
            .sigma
            .clone()
            .cholesky()
            .ok_or_else(|| Error::Training {
                model: "linear reward",
                problem: "Σ_k is not positive definite".into(),
            })?;
        let unit = u / u.norm().max(f64::MIN_POSITIVE);
        let x = chol
            .l()
            .transpose()
            .solve_upper_triangular(&unit)
            .ok_or_else(|| Error::Training {
                model: "linear reward",
                problem: "singular Cholesky factor of Σ_k".into(),
            })?;
        Ok(&self.center + self.beta * x)
    }
}

/// `β_k(δ) = √λ + √(log(1/δ) + 2d·log(1 + k/(λd)))` (Lemma 7, from Faury et al. 2020) for
/// `k` labels in dimension `d`.
pub fn confidence_radius(k: usize, d: usize, lambda: f64, delta: f64) -> f64 {
    let d = d.max(1) as f64;
    lambda.sqrt() + ((1.0 / delta).ln() + 2.0 * d * (1.0 + k as f64 / (lambda * d)).ln()).sqrt()
}

impl LinearRewardModel {
    /// `Σ_k = λI + Σ_i z_i z_iᵀ` over the labels' feature differences (λ = the model's `l2`).
    pub fn design_matrix(&self, z: &DMatrix<f64>) -> DMatrix<f64> {
        let d = self.dim();
        z * z.transpose() + DMatrix::identity(d, d) * self.config.l2
    }

    /// `g_k(θ) = Σ_i σ(θᵀz_i) z_i + λθ` (Appendix A.1).
    pub fn g(&self, z: &DMatrix<f64>, theta: &DVector<f64>) -> DVector<f64> {
        let s = DVector::from_iterator(z.ncols(), z.tr_mul(theta).iter().map(|&m| sigmoid(m)));
        z * s + self.config.l2 * theta
    }

    /// The projected MLE of Eq. 17: the regularised MLE (Eq. 16, what [`PreferenceLearner::fit`]
    /// computes) when its norm is at most `bound` = W, else
    /// `argmin_{‖θ‖ ≤ W} ‖g_k(θ) − g_k(θ̂_MLE)‖_{Σ_k⁻¹}` by projected gradient descent.
    /// Leaves the model's θ at the MLE.
    pub fn projected_mle(
        &mut self,
        dataset: &OfflineDataset,
        labels: &PreferenceSet,
        bound: f64,
    ) -> Result<DVector<f64>> {
        if !(bound > 0.0 && bound.is_finite()) {
            return Err(Error::Config {
                config: "projected MLE",
                field: "bound",
                problem: format!("W must be positive and finite, found {bound}"),
            });
        }
        self.fit(dataset, labels)?;
        let mle = self.theta.clone();
        if mle.norm() <= bound {
            return Ok(mle);
        }
        let (z, _) = self.label_differences(dataset, labels)?;
        let sigma_inv = self
            .design_matrix(&z)
            .try_inverse()
            .ok_or_else(|| Error::Training {
                model: "linear reward",
                problem: "Σ_k is singular".into(),
            })?;
        let target = self.g(&z, &mle);
        let objective = |t: &DVector<f64>| {
            let r = self.g(&z, t) - &target;
            r.dot(&(&sigma_inv * &r))
        };
        let project = |t: DVector<f64>| {
            let n = t.norm();
            if n > bound {
                t * (bound / n)
            } else {
                t
            }
        };
        let mut theta = project(mle.clone());
        let mut f = objective(&theta);
        let mut step = 1.0;
        for _ in 0..2000 {
            // ∇ = 2 J_gᵀ Σ⁻¹ (g(θ) − g*), J_g = Σ_i σ'(θᵀz_i) z_i z_iᵀ + λI.
            let margins = z.tr_mul(&theta);
            let mut zs = z.clone();
            for (i, mut col) in zs.column_iter_mut().enumerate() {
                let s = sigmoid(margins[i]);
                col *= s * (1.0 - s);
            }
            let jac =
                &zs * z.transpose() + DMatrix::identity(self.dim(), self.dim()) * self.config.l2;
            let grad = 2.0 * jac.transpose() * (&sigma_inv * (self.g(&z, &theta) - &target));
            let mut improved = false;
            while step > 1e-14 {
                let cand = project(&theta - step * &grad);
                let fc = objective(&cand);
                if fc < f {
                    let moved = (&cand - &theta).norm();
                    theta = cand;
                    f = fc;
                    step *= 2.0;
                    improved = moved > 1e-12 * (1.0 + theta.norm());
                    break;
                }
                step *= 0.5;
            }
            if !improved {
                break;
            }
        }
        Ok(theta)
    }

    /// The confidence set of Eq. 7 after fitting to `labels`: centre the projected MLE with
    /// bound W, `Σ_k` over the labels, radius β_k(δ) with `k` = the number of labels.
    pub fn confidence_set(
        &mut self,
        dataset: &OfflineDataset,
        labels: &PreferenceSet,
        bound: f64,
        delta: f64,
    ) -> Result<ConfidenceSet> {
        if !(delta > 0.0 && delta < 1.0) {
            return Err(Error::Config {
                config: "confidence set",
                field: "delta",
                problem: format!("must be in (0, 1), found {delta}"),
            });
        }
        let center = self.projected_mle(dataset, labels, bound)?;
        let (z, _) = self.label_differences(dataset, labels)?;
        Ok(ConfidenceSet {
            center,
            sigma: self.design_matrix(&z),
            beta: confidence_radius(labels.len(), self.dim(), self.config.l2, delta),
        })
    }
}

impl RewardModel for LinearRewardModel {
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    fn act_dim(&self) -> usize {
        self.act_dim
    }

    fn step_rewards(&self, batch: &SegmentBatch) -> Result<Vec<f32>> {
        check_batch(self, batch)?;
        let mut out = vec![0.0; batch.batch * batch.steps];
        for b in 0..batch.batch {
            for h in 0..batch.steps {
                let i = b * batch.steps + h;
                if batch.mask[i] != 0.0 {
                    out[i] = self.step_features(batch, b, h).dot(&self.theta) as f32;
                }
            }
        }
        Ok(out)
    }

    fn segment_scores(&self, batch: &SegmentBatch) -> Result<Vec<f64>> {
        // Exact in f64: θᵀ(Σ_h w_h x_h).
        let feats = self.trajectory_features(batch)?;
        Ok(feats.tr_mul(&self.theta).iter().copied().collect())
    }
}

impl PreferenceLearner for LinearRewardModel {
    fn fit(&mut self, dataset: &OfflineDataset, labels: &PreferenceSet) -> Result<FitReport> {
        let (z, y) = self.label_differences(dataset, labels)?;
        let (iterations, converged) = if labels.is_empty() {
            self.theta.fill(0.0);
            (0, true)
        } else {
            self.newton(&z, &y)?
        };
        let margins = z.tr_mul(&self.theta);
        let (loss, accuracy) = loss_and_accuracy(margins.iter().copied(), &y);
        tracing::debug!(
            labels = labels.len(),
            loss,
            accuracy,
            iterations,
            "linear reward fit"
        );
        Ok(FitReport {
            loss,
            accuracy,
            iterations,
            converged,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use datasets::{LabelRecord, PreferenceLabel, Segment};

    use crate::test_support::{labels, planted};

    #[test]
    fn logistic_regression_recovers_a_planted_theta() {
        let theta = [0.8, -0.5, 0.3, 0.0, -0.2];
        let ds = planted(&theta, 30, 8, 1);
        let set = labels(&ds, 2000, 8, 2);
        let cfg = LinearRewardConfig {
            l2: 1e-3,
            ..LinearRewardConfig::default()
        };
        let mut model = LinearRewardModel::new(cfg, 5, 1).unwrap();
        let report = model.fit(&ds, &set).unwrap();
        assert!(report.converged, "{report:?}");
        let truth = DVector::from_column_slice(&theta);
        let err = (model.theta() - &truth).norm() / truth.norm();
        assert!(err < 0.15, "relative error {err}, θ̂ = {}", model.theta());
        // The per-step rewards are θ̂ᵀs.
        let batch =
            SegmentBatch::gather(&ds, &[WeightedSegment::from(Segment::new(0, 0, 2))]).unwrap();
        let r = model.step_rewards(&batch).unwrap();
        let s0: f64 = batch
            .observation(0, 0)
            .iter()
            .zip(model.theta().iter())
            .map(|(&x, w)| f64::from(x) * w)
            .sum();
        assert!((f64::from(r[0]) - s0).abs() < 1e-4);
    }

    #[test]
    fn fit_scores_and_probabilities_agree_with_labels() {
        let theta = [1.0, 2.0, -1.0];
        let ds = planted(&theta, 20, 6, 3);
        let set = labels(&ds, 300, 6, 4);
        let mut model = LinearRewardModel::new(LinearRewardConfig::default(), 3, 1).unwrap();
        let report = model.fit(&ds, &set).unwrap();
        assert!(report.accuracy > 0.8 && report.loss < 0.5, "{report:?}");
        let pairs: Vec<_> = set.records().iter().map(LabelRecord::pair).collect();
        let p = crate::preference_probabilities(&model, &ds, &pairs).unwrap();
        let agree = p
            .iter()
            .zip(set.records())
            .filter(|(p, r)| (**p > 0.5) == (r.label == PreferenceLabel::First))
            .count() as f64
            / p.len() as f64;
        assert!((agree - report.accuracy).abs() < 1e-9);
    }

    #[test]
    fn wrong_widths_and_bad_configs_are_reported() {
        let model = LinearRewardModel::new(LinearRewardConfig::default(), 3, 1).unwrap();
        let ds = planted(&[1.0, 1.0], 2, 3, 0);
        let batch =
            SegmentBatch::gather(&ds, &[WeightedSegment::from(Segment::new(0, 0, 3))]).unwrap();
        let e = model.step_rewards(&batch).unwrap_err().to_string();
        assert!(e.contains("obs_dim 3") && e.contains("obs_dim 2"), "{e}");
        let cfg = LinearRewardConfig {
            l2: 0.0,
            ..LinearRewardConfig::default()
        };
        let e = LinearRewardModel::new(cfg, 3, 1).unwrap_err().to_string();
        assert!(e.contains("`l2`"), "{e}");
    }
}

#[cfg(test)]
mod confidence_tests {
    use super::*;
    use crate::test_support::{labels, planted};

    #[test]
    fn beta_design_matrix_and_projection_follow_the_paper() {
        // β_k(δ) for λ = 1, d = 2, k = 10, δ = 0.1: 1 + √(ln 10 + 4 ln 6).
        let b = confidence_radius(10, 2, 1.0, 0.1);
        assert!((b - (1.0 + (10f64.ln() + 4.0 * 6f64.ln()).sqrt())).abs() < 1e-12);
        let theta = [1.5, -1.0, 0.5];
        let ds = planted(&theta, 20, 6, 50);
        let set = labels(&ds, 300, 6, 51);
        let mut model = LinearRewardModel::new(LinearRewardConfig::default(), 3, 1).unwrap();
        let (z, _) = model.label_differences(&ds, &set).unwrap();
        let sigma = model.design_matrix(&z);
        let mut manual = DMatrix::identity(3, 3);
        for c in z.column_iter() {
            manual += c * c.transpose();
        }
        assert!((sigma - manual).amax() < 1e-9);
        // A generous bound leaves the MLE unchanged.
        let cs = model.confidence_set(&ds, &set, 100.0, 0.05).unwrap();
        assert!((&cs.center - model.theta()).amax() < 1e-12);
        // The planted θ* lies in the set; a far point does not; boundary points are on it.
        let truth = DVector::from_column_slice(&theta);
        assert!(
            cs.contains(&truth),
            "distance {} > β {}",
            cs.distance(&truth),
            cs.beta
        );
        assert!(!cs.contains(&(&truth * 5.0)));
        let p = cs
            .boundary_point(&DVector::from_column_slice(&[0.3, -1.0, 2.0]))
            .unwrap();
        assert!((cs.distance(&p) - cs.beta).abs() < 1e-6);
        // A tight bound projects into the ball and beats plain rescaling on Eq. 17's objective.
        let w = 0.5 * model.theta().norm();
        let proj = model.projected_mle(&ds, &set, w).unwrap();
        assert!(proj.norm() <= w * (1.0 + 1e-9));
        let sigma_inv = model.design_matrix(&z).try_inverse().unwrap();
        let target = model.g(&z, model.theta());
        let obj = |t: &DVector<f64>| {
            let r = model.g(&z, t) - &target;
            r.dot(&(&sigma_inv * &r))
        };
        let scaled = model.theta() * (w / model.theta().norm());
        assert!(obj(&proj) <= obj(&scaled) + 1e-12);
        assert!(model.projected_mle(&ds, &set, 0.0).is_err());
    }
}
