//! Adam (Kingma & Ba 2015) on flat parameter vectors, with PyTorch's defaults and bias
//! correction; the moments are plain vectors so a checkpoint can store and restore them.

use serde::{Deserialize, Serialize};

/// Adam's hyper-parameters (the learning rate is passed per step so schedules stay outside).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdamConfig {
    /// First-moment decay.
    pub beta1: f32,
    /// Second-moment decay.
    pub beta2: f32,
    /// Denominator guard.
    pub eps: f32,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// The optimiser's state: step count and both moments.
#[derive(Debug, Clone, PartialEq)]
pub struct AdamState {
    /// Steps taken.
    pub t: u64,
    /// First moments, one per parameter.
    pub m: Vec<f32>,
    /// Second moments, one per parameter.
    pub v: Vec<f32>,
}

/// Adam over one flat parameter vector.
#[derive(Debug, Clone)]
pub struct Adam {
    config: AdamConfig,
    state: AdamState,
}

impl Adam {
    /// A fresh optimiser for `n` parameters.
    pub fn new(config: AdamConfig, n: usize) -> Self {
        Self {
            config,
            state: AdamState {
                t: 0,
                m: vec![0.0; n],
                v: vec![0.0; n],
            },
        }
    }

    /// An optimiser resumed from `state`.
    pub fn from_state(config: AdamConfig, state: AdamState) -> Self {
        Self { config, state }
    }

    /// The state (to checkpoint it).
    pub fn state(&self) -> &AdamState {
        &self.state
    }

    /// One update `p -= lr · m̂ / (√v̂ + ε)`.
    ///
    /// # Panics
    /// When the lengths of `params`, `grads` and the state differ (a programming error).
    pub fn step(&mut self, params: &mut [f32], grads: &[f32], lr: f32) {
        self.step_decayed(params, grads, lr, 0.0);
    }

    /// One AdamW update (Loshchilov & Hutter 2019, decoupled weight decay `λ`, as PyTorch's
    /// and candle's `AdamW`): `p ← p·(1 − lr·λ) − lr · m̂ / (√v̂ + ε)`; `λ = 0` is Adam.
    ///
    /// # Panics
    /// When the lengths of `params`, `grads` and the state differ (a programming error).
    pub fn step_decayed(&mut self, params: &mut [f32], grads: &[f32], lr: f32, decay: f32) {
        assert_eq!(
            params.len(),
            self.state.m.len(),
            "Adam: parameter count changed"
        );
        assert_eq!(
            grads.len(),
            params.len(),
            "Adam: one gradient per parameter"
        );
        self.state.t += 1;
        let AdamConfig { beta1, beta2, eps } = self.config;
        let t = self.state.t as i32;
        let c1 = 1.0 - beta1.powi(t);
        let c2 = 1.0 - beta2.powi(t);
        let step = lr / c1;
        let inv_c2 = 1.0 / c2;
        let keep = 1.0 - lr * decay;
        for (((p, &g), m), v) in params
            .iter_mut()
            .zip(grads)
            .zip(self.state.m.iter_mut())
            .zip(self.state.v.iter_mut())
        {
            *m = beta1 * *m + (1.0 - beta1) * g;
            *v = beta2 * *v + (1.0 - beta2) * g * g;
            *p = *p * keep - step * *m / ((*v * inv_c2).sqrt() + eps);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_step_moves_each_parameter_by_lr_against_its_gradient_sign() {
        let mut adam = Adam::new(AdamConfig::default(), 3);
        let mut p = vec![1.0, 1.0, 1.0];
        adam.step(&mut p, &[2.0, -0.5, 0.0], 0.1);
        assert!((p[0] - 0.9).abs() < 1e-6);
        assert!((p[1] - 1.1).abs() < 1e-6);
        assert_eq!(p[2], 1.0);
    }

    #[test]
    fn minimises_a_quadratic() {
        let mut adam = Adam::new(AdamConfig::default(), 2);
        let mut p = vec![3.0_f32, -2.0];
        for _ in 0..2000 {
            let g = vec![2.0 * (p[0] - 1.0), 2.0 * (p[1] + 0.5)];
            adam.step(&mut p, &g, 0.01);
        }
        assert!(
            (p[0] - 1.0).abs() < 1e-3 && (p[1] + 0.5).abs() < 1e-3,
            "{p:?}"
        );
    }
}
