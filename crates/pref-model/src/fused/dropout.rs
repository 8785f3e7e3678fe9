//! Inverted dropout with a hashed mask (`nn_kernels::DropoutMask`, regenerated in the
//! backward pass, never stored) as candle ops: dropout alone and the residual `x + dropout(y)`.

use candle_core::{CpuStorage, CustomOp2, Layout, Shape, Tensor};
use nn_kernels::DropoutMask;

use super::f32_slice;
use crate::error::Result;

/// `x + dropout(y)` as one op: the residual connection of a transformer block.
pub(super) struct ResidualDropout(Dropout);

impl CustomOp2 for ResidualDropout {
    fn name(&self) -> &'static str {
        "pbrl-residual-dropout"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ys: &CpuStorage,
        yl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        if xl.dims() != yl.dims() {
            candle_core::bail!("residual: {:?} and {:?} differ", xl.dims(), yl.dims());
        }
        let x = f32_slice(xs, xl, self.name())?;
        let y = f32_slice(ys, yl, self.name())?;
        let out: Vec<f32> = x
            .iter()
            .zip(y)
            .enumerate()
            .map(|(i, (&a, &b))| a + b * self.0.factor(i))
            .collect();
        Ok((CpuStorage::F32(out), xl.shape().clone()))
    }

    fn bwd(
        &self,
        _x: &Tensor,
        _y: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let same = Dropout::new_like(&self.0);
        Ok((
            Some(grad.clone()),
            Some(grad.contiguous()?.apply_op1_no_bwd(&same)?),
        ))
    }
}

/// `x + dropout(y)` with probability `p` and the mask of [`dropout`] for `seed`, as one op
/// (CPU, f32).
pub fn residual_dropout(x: &Tensor, y: &Tensor, p: f32, seed: u64) -> Result<Tensor> {
    Ok(x.contiguous()?
        .apply_op2(&y.contiguous()?, ResidualDropout(Dropout::new(p, seed)))?)
}

/// The hashed dropout mask of one call (`nn_kernels::DropoutMask`) as the ops carry it.
pub(super) struct Dropout(DropoutMask);

impl Dropout {
    pub(super) fn new_like(other: &Dropout) -> Self {
        Self(other.0)
    }

    pub(super) fn new(p: f32, seed: u64) -> Self {
        Self(DropoutMask::new(p, seed))
    }
}

impl std::ops::Deref for Dropout {
    type Target = DropoutMask;
    fn deref(&self) -> &DropoutMask {
        &self.0
    }
}

impl candle_core::CustomOp1 for Dropout {
    fn name(&self) -> &'static str {
        "pbrl-dropout"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = f32_slice(s, l, self.name())?;
        Ok((CpuStorage::F32(self.apply(x)), l.shape().clone()))
    }

    fn bwd(
        &self,
        _x: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        Ok(Some(
            grad.contiguous()?
                .apply_op1_no_bwd(&Dropout::new_like(self))?,
        ))
    }
}

/// Inverted dropout with probability `p` (`0 < p < 1`) and a mask determined by `seed`
/// (CPU, f32): one pass forward, one pass backward, no mask tensor.
pub fn dropout(x: &Tensor, p: f32, seed: u64) -> Result<Tensor> {
    Ok(x.contiguous()?.apply_op1(Dropout::new(p, seed))?)
}
