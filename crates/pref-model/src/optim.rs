//! AdamW for the neural reward models.
//!
//! candle's `AdamW` updates a parameter tensor with a dozen tensor ops, each a fresh
//! allocation and a pass over memory; for the paper-size PT (1.06 M parameters) that was a
//! tenth of a training step at 10 pairs. On the CPU this one updates each tensor in place in
//! one pass with `nn_kernels::Adam` (the update IQL uses); elsewhere it is candle's.

use std::sync::Mutex;

use candle_core::{CpuStorage, DType, InplaceOp2, Layout, Tensor, Var};
use candle_nn::Optimizer;
use nn_kernels::{Adam, AdamConfig};

use crate::error::Result;

/// AdamW (PyTorch's defaults: β = (0.9, 0.999), ε = 1e-8) with decoupled weight decay.
pub struct AdamW {
    lr: f64,
    inner: Inner,
}

enum Inner {
    /// One optimiser state per parameter tensor, updated in place.
    Cpu {
        vars: Vec<(Var, Mutex<Adam>)>,
        decay: f32,
    },
    Candle(candle_nn::AdamW),
}

impl std::fmt::Debug for AdamW {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AdamW")
            .field("lr", &self.lr)
            .finish_non_exhaustive()
    }
}

impl AdamW {
    /// An optimiser over `vars` with learning rate `lr` and weight decay `weight_decay`.
    pub fn new(vars: Vec<Var>, lr: f64, weight_decay: f64) -> Result<Self> {
        let cpu = vars
            .iter()
            .all(|v| v.device().is_cpu() && v.dtype() == DType::F32);
        let inner = if cpu {
            Inner::Cpu {
                vars: vars
                    .into_iter()
                    .map(|v| {
                        let n = v.elem_count();
                        (v, Mutex::new(Adam::new(AdamConfig::default(), n)))
                    })
                    .collect(),
                decay: weight_decay as f32,
            }
        } else {
            Inner::Candle(candle_nn::AdamW::new(
                vars,
                candle_nn::ParamsAdamW {
                    lr,
                    weight_decay,
                    ..Default::default()
                },
            )?)
        };
        Ok(Self { lr, inner })
    }

    /// Sets the learning rate of the next steps.
    pub fn set_learning_rate(&mut self, lr: f64) {
        self.lr = lr;
        if let Inner::Candle(opt) = &mut self.inner {
            opt.set_learning_rate(lr);
        }
    }

    /// Backpropagates `loss` and takes one step (parameters without a gradient stay).
    pub fn backward_step(&mut self, loss: &Tensor) -> Result<()> {
        match &mut self.inner {
            Inner::Candle(opt) => opt.backward_step(loss)?,
            Inner::Cpu { vars, decay } => {
                let grads = loss.backward()?;
                for (var, adam) in vars.iter() {
                    if let Some(g) = grads.get(var.as_tensor()) {
                        let update = Update {
                            adam,
                            lr: self.lr as f32,
                            decay: *decay,
                        };
                        var.as_tensor().inplace_op2(&g.contiguous()?, &update)?;
                    }
                }
            }
        }
        Ok(())
    }
}

/// One AdamW update of a parameter tensor in place, given its gradient.
struct Update<'a> {
    adam: &'a Mutex<Adam>,
    lr: f32,
    decay: f32,
}

impl InplaceOp2 for Update<'_> {
    fn name(&self) -> &'static str {
        "pbrl-adamw"
    }

    fn cpu_fwd(
        &self,
        ps: &mut CpuStorage,
        pl: &Layout,
        gs: &CpuStorage,
        gl: &Layout,
    ) -> candle_core::Result<()> {
        let (CpuStorage::F32(p), Some((a, b))) = (ps, pl.contiguous_offsets()) else {
            candle_core::bail!("AdamW: parameters must be contiguous f32");
        };
        let (CpuStorage::F32(g), Some((ga, gb))) = (gs, gl.contiguous_offsets()) else {
            candle_core::bail!("AdamW: gradients must be contiguous f32");
        };
        if b - a != gb - ga {
            candle_core::bail!("AdamW: {} parameters, {} gradients", b - a, gb - ga);
        }
        let mut adam = self.adam.lock().unwrap_or_else(|e| e.into_inner());
        adam.step_decayed(&mut p[a..b], &g[ga..gb], self.lr, self.decay);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Tensor, Var};

    use super::*;

    /// The same steps as candle's `AdamW` (same defaults, weight decay on), schedule included.
    #[test]
    fn steps_match_candles_adamw() {
        let start = Tensor::new(&[[1.5f32, -2.0, 0.3], [0.0, 4.0, -0.7]], &Device::Cpu).unwrap();
        let target = Tensor::new(&[[0.5f32, 1.0, -1.0], [2.0, -3.0, 0.1]], &Device::Cpu).unwrap();
        let loss = |v: &Var| {
            (v.as_tensor() - &target)
                .unwrap()
                .sqr()
                .unwrap()
                .sum_all()
                .unwrap()
        };
        let (ours, theirs) = (
            Var::from_tensor(&start).unwrap(),
            Var::from_tensor(&start).unwrap(),
        );
        let mut a = AdamW::new(vec![ours.clone()], 0.05, 0.1).unwrap();
        let mut b = candle_nn::AdamW::new(
            vec![theirs.clone()],
            candle_nn::ParamsAdamW {
                lr: 0.05,
                weight_decay: 0.1,
                ..Default::default()
            },
        )
        .unwrap();
        for step in 0..50 {
            let lr = 0.05 / (1.0 + step as f64);
            a.set_learning_rate(lr);
            b.set_learning_rate(lr);
            a.backward_step(&loss(&ours)).unwrap();
            b.backward_step(&loss(&theirs)).unwrap();
        }
        let d = (ours.as_tensor() - theirs.as_tensor())
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(d < 1e-5, "differs from candle's AdamW by {d}");
        let moved = (ours.as_tensor() - &start)
            .unwrap()
            .abs()
            .unwrap()
            .min_all()
            .unwrap();
        assert!(
            moved.to_scalar::<f32>().unwrap() > 1e-2,
            "a parameter did not move"
        );
    }
}
