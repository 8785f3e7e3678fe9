//! The stacked ReLU MLP as one candle op: `M` members forward and backward on
//! `nn_kernels::StackedMlp` (the kernels IQL trains on), workspaces recycled across steps.

use std::sync::{Arc, Mutex};

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Shape, Tensor};
use nn_kernels::{MlpShape, MlpWorkspace, Precision, StackedMlp};

use super::f32_slice;
use crate::error::Result;

/// Workspaces of one network shape, reused by successive calls (one per batch size seen
/// recently; a handful at most).
#[derive(Debug, Default)]
pub struct WorkspacePool {
    free: Mutex<Vec<MlpWorkspace>>,
}

impl WorkspacePool {
    const KEEP: usize = 4;

    fn take(&self, net: &StackedMlp, rows: usize) -> MlpWorkspace {
        let mut free = self.free.lock().unwrap_or_else(|e| e.into_inner());
        match free.iter().position(|w| w.batch() == rows) {
            Some(i) => free.swap_remove(i),
            None => MlpWorkspace::new(net, rows),
        }
    }

    fn give(&self, ws: MlpWorkspace) {
        let mut free = self.free.lock().unwrap_or_else(|e| e.into_inner());
        if free.len() >= Self::KEEP {
            free.remove(0);
        }
        free.push(ws);
    }
}

/// The stack an MLP op runs: its shape, member count and threads.
#[derive(Clone)]
pub(super) struct MlpStack {
    shape: MlpShape,
    precision: Precision,
    members: usize,
    threads: usize,
}

impl MlpStack {
    fn net(&self, params: &[f32], input_group: usize) -> candle_core::Result<StackedMlp> {
        StackedMlp::from_params(
            self.shape.clone(),
            self.members,
            input_group,
            params.to_vec(),
        )
        .map(|net| net.with_precision(self.precision))
        .map_err(|e| candle_core::Error::Msg(format!("stacked MLP: {e}")))
    }

    /// Members sharing one input block: all of them for `[1, N, in]`, one for `[M, N, in]`.
    fn input_group(&self, x: &Layout) -> candle_core::Result<usize> {
        match x.dims() {
            [1, _, i] if *i == self.shape.input => Ok(self.members),
            [g, _, i] if *g == self.members && *i == self.shape.input => Ok(1),
            d => candle_core::bail!(
                "stacked MLP: input must be [1 or {}, N, {}], found {d:?}",
                self.members,
                self.shape.input
            ),
        }
    }
}

/// One forward call, keeping its activations for the backward pass.
pub(super) struct MlpCall {
    stack: MlpStack,
    pool: Arc<WorkspacePool>,
    saved: Arc<Mutex<Option<MlpWorkspace>>>,
}

impl Drop for MlpCall {
    fn drop(&mut self) {
        let saved = self.saved.lock().unwrap_or_else(|e| e.into_inner()).take();
        if let Some(ws) = saved {
            self.pool.give(ws);
        }
    }
}

impl CustomOp2 for MlpCall {
    fn name(&self) -> &'static str {
        "pbrl-stacked-mlp"
    }

    fn cpu_fwd(
        &self,
        ps: &CpuStorage,
        pl: &Layout,
        xs: &CpuStorage,
        xl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let group = self.stack.input_group(xl)?;
        let net = self.stack.net(f32_slice(ps, pl, self.name())?, group)?;
        let rows = xl.dims()[1];
        let mut ws = self.pool.take(&net, rows);
        net.forward_threads(f32_slice(xs, xl, self.name())?, &mut ws, self.stack.threads);
        let out = ws.output(&net).to_vec();
        let previous = self
            .saved
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .replace(ws);
        if let Some(old) = previous {
            self.pool.give(old);
        }
        let shape = Shape::from((self.stack.members, rows, self.stack.shape.output));
        Ok((CpuStorage::F32(out), shape))
    }

    fn bwd(
        &self,
        params: &Tensor,
        x: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let op = MlpGrad {
            stack: self.stack.clone(),
            saved: self.saved.clone(),
        };
        let g = params.apply_op3_no_bwd(x, &grad.contiguous()?, &op)?;
        Ok((Some(g), None))
    }
}

/// The parameter gradient of an [`MlpCall`], from the activations it saved.
pub(super) struct MlpGrad {
    stack: MlpStack,
    saved: Arc<Mutex<Option<MlpWorkspace>>>,
}

impl CustomOp3 for MlpGrad {
    fn name(&self) -> &'static str {
        "pbrl-stacked-mlp-grad"
    }

    fn cpu_fwd(
        &self,
        ps: &CpuStorage,
        pl: &Layout,
        xs: &CpuStorage,
        xl: &Layout,
        gs: &CpuStorage,
        gl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let net = self
            .stack
            .net(f32_slice(ps, pl, self.name())?, self.stack.input_group(xl)?)?;
        let mut saved = self.saved.lock().unwrap_or_else(|e| e.into_inner());
        let Some(ws) = saved.as_mut() else {
            candle_core::bail!("stacked MLP: backward without a forward pass");
        };
        let mut grads = vec![0.0; net.params().len()];
        net.backward_threads(
            f32_slice(xs, xl, self.name())?,
            ws,
            f32_slice(gs, gl, self.name())?,
            &mut grads,
            self.stack.threads,
        );
        Ok((CpuStorage::F32(grads), pl.shape().clone()))
    }
}

/// `M` ReLU MLPs of `shape` (linear output) applied to `x: [1 or M, N, in]` (shared or
/// per-member inputs), parameters `params: [M, P]` in `StackedMlp`'s layout (per member, per
/// layer: weight `[in, out]` row-major, then bias). Returns `[M, N, out]`; the backward pass
/// gives the parameters' gradient (inputs get none: they are data). Buffers come from
/// `pool` and return to it when the graph is dropped. CPU, f32 tensors; the products at
/// `precision`.
pub fn stacked_mlp(
    params: &Tensor,
    x: &Tensor,
    (shape, precision): (&MlpShape, Precision),
    pool: &Arc<WorkspacePool>,
    threads: usize,
) -> Result<Tensor> {
    let members = params.dim(0)?;
    let call = MlpCall {
        stack: MlpStack {
            shape: shape.clone(),
            precision,
            members,
            threads: threads.max(1),
        },
        pool: pool.clone(),
        saved: Arc::default(),
    };
    Ok(params.contiguous()?.apply_op2(&x.contiguous()?, call)?)
}
