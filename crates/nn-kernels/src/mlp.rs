//! Stacked ReLU MLPs: `M` independent networks of one shape in one flat parameter vector,
//! with a hand-written backward pass and buffers reused across steps.
//!
//! Layout: member `m`'s parameters are the contiguous block `params[m·P..(m+1)·P]`; inside
//! it, layer `l` stores its weight `[in_l, out_l]` (row-major, `y = x·W + b`) followed by
//! its bias `[out_l]`. Hidden layers use ReLU, the output layer is linear. Inputs are
//! `[groups, batch, input]` where consecutive `input_group` members share one input block
//! (twin critics of one agent read the same minibatch).

use std::fmt;

use crate::bf16::{matmul_precision, Precision};
use crate::linalg::Transpose;
use crate::rng::SplitMix64;

/// The widths of an MLP.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MlpShape {
    /// Input width.
    pub input: usize,
    /// Hidden widths (ReLU after each).
    pub hidden: Vec<usize>,
    /// Output width (linear).
    pub output: usize,
}

impl MlpShape {
    /// A shape `input → hidden… → output`.
    pub fn new(input: usize, hidden: &[usize], output: usize) -> Self {
        Self {
            input,
            hidden: hidden.to_vec(),
            output,
        }
    }

    /// All widths, input first.
    pub fn widths(&self) -> Vec<usize> {
        let mut w = Vec::with_capacity(self.hidden.len() + 2);
        w.push(self.input);
        w.extend_from_slice(&self.hidden);
        w.push(self.output);
        w
    }

    /// Parameters of one network.
    pub fn num_params(&self) -> usize {
        self.widths().windows(2).map(|p| p[0] * p[1] + p[1]).sum()
    }

    /// Multiply–add FLOPs of one forward pass over `batch` rows (2·Σ in·out·batch).
    pub fn forward_flops(&self, batch: usize) -> f64 {
        self.widths()
            .windows(2)
            .map(|p| 2.0 * (p[0] * p[1] * batch) as f64)
            .sum()
    }
}

/// A parameter vector whose length does not fit the shape.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParamCountError {
    /// Parameters the shape and member count need.
    pub expected: usize,
    /// Parameters supplied.
    pub found: usize,
}

impl fmt::Display for ParamCountError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "expected {} parameters for this MLP stack, found {}",
            self.expected, self.found
        )
    }
}

impl std::error::Error for ParamCountError {}

/// `members` MLPs of one shape, trained together.
#[derive(Debug, Clone, PartialEq)]
pub struct StackedMlp {
    shape: MlpShape,
    widths: Vec<usize>,
    members: usize,
    input_group: usize,
    per_member: usize,
    /// `(weight offset, bias offset)` of each layer inside a member's block.
    offsets: Vec<(usize, usize)>,
    params: Vec<f32>,
    /// Arithmetic of the three products of every layer (forward, ∂x, ∂W).
    precision: Precision,
}

/// Activation and gradient buffers for one batch size, reused across steps.
#[derive(Debug, Clone)]
pub struct MlpWorkspace {
    batch: usize,
    /// Post-activation outputs of every layer, `[members, batch, width]` each.
    acts: Vec<Vec<f32>>,
    /// Gradients w.r.t. the pre-activations of the hidden layers.
    grads: Vec<Vec<f32>>,
}

impl MlpWorkspace {
    /// Buffers for `net` at `batch` rows per member.
    pub fn new(net: &StackedMlp, batch: usize) -> Self {
        let layers = &net.widths[1..];
        Self {
            batch,
            acts: layers
                .iter()
                .map(|&w| vec![0.0; net.members * batch * w])
                .collect(),
            grads: layers[..layers.len() - 1]
                .iter()
                .map(|&w| vec![0.0; net.members * batch * w])
                .collect(),
        }
    }

    /// Rows per member.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// The last forward pass's outputs, `[members, batch, output]`.
    pub fn output(&self, _net: &StackedMlp) -> &[f32] {
        self.acts.last().map_or(&[], |v| v.as_slice())
    }
}

/// Contiguous member ranges, one per thread (at most `members` of them).
fn member_ranges(members: usize, threads: usize) -> Vec<(usize, usize)> {
    let t = threads.clamp(1, members.max(1));
    (0..t)
        .map(|i| (i * members / t, (i + 1) * members / t))
        .collect()
}

/// Splits per-layer buffers `[members, batch, width]` into per-range chunks:
/// `result[range][layer]`.
fn split_layers<'a>(
    buffers: &'a mut [Vec<f32>],
    widths: &[usize],
    b: usize,
    ranges: &[(usize, usize)],
) -> Vec<Vec<&'a mut [f32]>> {
    let mut out: Vec<Vec<&'a mut [f32]>> = ranges.iter().map(|_| Vec::new()).collect();
    for (buf, &w) in buffers.iter_mut().zip(widths) {
        let mut rest: &'a mut [f32] = buf.as_mut_slice();
        for (slot, &(lo, hi)) in out.iter_mut().zip(ranges) {
            let (head, tail) = rest.split_at_mut((hi - lo) * b * w);
            slot.push(head);
            rest = tail;
        }
    }
    out
}

fn layer_offsets(widths: &[usize]) -> (Vec<(usize, usize)>, usize) {
    let mut offsets = Vec::with_capacity(widths.len() - 1);
    let mut at = 0;
    for p in widths.windows(2) {
        offsets.push((at, at + p[0] * p[1]));
        at += p[0] * p[1] + p[1];
    }
    (offsets, at)
}

impl StackedMlp {
    /// `members` freshly initialised networks (PyTorch's `nn.Linear` default: weights and
    /// biases uniform in ±1/√fan_in), consecutive groups of `input_group` members sharing
    /// an input block.
    ///
    /// # Panics
    /// When `members` is not a positive multiple of `input_group`.
    pub fn new(shape: MlpShape, members: usize, input_group: usize, rng: &mut SplitMix64) -> Self {
        let widths = shape.widths();
        let (offsets, per_member) = layer_offsets(&widths);
        let mut params = vec![0.0; members * per_member];
        for member in 0..members {
            let block = &mut params[member * per_member..(member + 1) * per_member];
            for (l, p) in widths.windows(2).enumerate() {
                let bound = 1.0 / (p[0] as f32).sqrt();
                let (w, b) = offsets[l];
                for x in &mut block[w..b + p[1]] {
                    *x = (2.0 * rng.uniform() - 1.0) * bound;
                }
            }
        }
        Self::assemble(shape, members, input_group, params).unwrap_or_else(|e| panic!("{e}"))
    }

    /// Networks with the given parameters (e.g. loaded from a checkpoint).
    pub fn from_params(
        shape: MlpShape,
        members: usize,
        input_group: usize,
        params: Vec<f32>,
    ) -> Result<Self, ParamCountError> {
        Self::assemble(shape, members, input_group, params)
    }

    fn assemble(
        shape: MlpShape,
        members: usize,
        input_group: usize,
        params: Vec<f32>,
    ) -> Result<Self, ParamCountError> {
        assert!(
            input_group > 0 && members > 0 && members.is_multiple_of(input_group),
            "StackedMlp: {members} members must be a positive multiple of the input group {input_group}"
        );
        let widths = shape.widths();
        let (offsets, per_member) = layer_offsets(&widths);
        if params.len() != members * per_member {
            return Err(ParamCountError {
                expected: members * per_member,
                found: params.len(),
            });
        }
        Ok(Self {
            shape,
            widths,
            members,
            input_group,
            per_member,
            offsets,
            params,
            precision: Precision::Fp32,
        })
    }

    /// The same networks with their products at `precision` (parameters, gradients and
    /// everything outside the products stay fp32).
    pub fn with_precision(mut self, precision: Precision) -> Self {
        self.precision = precision;
        self
    }

    /// Arithmetic of the networks' products.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// The shape of every member.
    pub fn shape(&self) -> &MlpShape {
        &self.shape
    }

    /// Number of members.
    pub fn members(&self) -> usize {
        self.members
    }

    /// Members sharing one input block.
    pub fn input_group(&self) -> usize {
        self.input_group
    }

    /// Parameters per member.
    pub fn params_per_member(&self) -> usize {
        self.per_member
    }

    /// All parameters.
    pub fn params(&self) -> &[f32] {
        &self.params
    }

    /// All parameters, mutably (for the optimiser).
    pub fn params_mut(&mut self) -> &mut [f32] {
        &mut self.params
    }

    /// The parameter block of member `member`.
    pub fn member_params(&self, member: usize) -> &[f32] {
        &self.params[member * self.per_member..(member + 1) * self.per_member]
    }

    /// A single-member network holding a copy of member `member`.
    pub fn extract_member(&self, member: usize) -> StackedMlp {
        Self {
            params: self.member_params(member).to_vec(),
            members: 1,
            input_group: 1,
            ..self.clone_shape()
        }
    }

    fn clone_shape(&self) -> StackedMlp {
        Self {
            shape: self.shape.clone(),
            widths: self.widths.clone(),
            members: self.members,
            input_group: self.input_group,
            per_member: self.per_member,
            offsets: self.offsets.clone(),
            params: Vec::new(),
            precision: self.precision,
        }
    }

    /// Length of the input slice at `batch` rows: `[members / input_group, batch, input]`.
    pub fn input_len(&self, batch: usize) -> usize {
        self.members / self.input_group * batch * self.shape.input
    }

    /// Forward pass of every member; outputs land in `ws` (see [`MlpWorkspace::output`]).
    /// With `threads > 1` the members are split across that many scoped threads; each
    /// member's arithmetic is the same either way, so results do not depend on it.
    ///
    /// # Panics
    /// When `x` does not hold [`StackedMlp::input_len`] values or `ws` was made for another
    /// network.
    pub fn forward(&self, x: &[f32], ws: &mut MlpWorkspace) {
        self.forward_threads(x, ws, 1);
    }

    /// [`StackedMlp::forward`] on up to `threads` threads.
    pub fn forward_threads(&self, x: &[f32], ws: &mut MlpWorkspace, threads: usize) {
        let b = ws.batch;
        assert_eq!(
            x.len(),
            self.input_len(b),
            "StackedMlp::forward: input length"
        );
        assert_eq!(
            ws.acts.len(),
            self.widths.len() - 1,
            "workspace of another network"
        );
        let ranges = member_ranges(self.members, threads);
        let mut acts = split_layers(&mut ws.acts, &self.widths[1..], b, &ranges);
        if ranges.len() == 1 {
            self.forward_range(x, b, ranges[0].0, &mut acts[0]);
            return;
        }
        // rayon's pool threads persist, so gemm's per-thread packing buffers are reused
        // (fresh threads per call spent more on page faults than they saved).
        rayon::scope(|scope| {
            for (range, chunk) in ranges.iter().zip(acts.iter_mut()) {
                scope.spawn(move |_| self.forward_range(x, b, range.0, chunk));
            }
        });
    }

    /// Forward of the members whose buffers are `acts` (one slice per layer), starting at
    /// member `first`.
    fn forward_range(&self, x: &[f32], b: usize, first: usize, acts: &mut [&mut [f32]]) {
        let layers = self.widths.len() - 1;
        let in_block = b * self.shape.input;
        let count = acts[0].len() / (b * self.widths[1]);
        for local in 0..count {
            let member = first + local;
            let input = &x[(member / self.input_group) * in_block..][..in_block];
            let p = self.member_params(member);
            for l in 0..layers {
                let (w_in, w_out) = (self.widths[l], self.widths[l + 1]);
                let (before, after) = acts.split_at_mut(l);
                let z = &mut after[0][local * b * w_out..(local + 1) * b * w_out];
                let prev: &[f32] = if l == 0 {
                    input
                } else {
                    &before[l - 1][local * b * w_in..(local + 1) * b * w_in]
                };
                let (wo, bo) = self.offsets[l];
                let bias = &p[bo..bo + w_out];
                // Element-wise, not `copy_from_slice`: for a scalar output layer that would
                // be one `memcpy` call per row (7% of a bf16 IQL step).
                for row in z.chunks_exact_mut(w_out) {
                    for (d, &v) in row.iter_mut().zip(bias) {
                        *d = v;
                    }
                }
                matmul_precision(
                    self.precision,
                    z,
                    prev,
                    Transpose::No,
                    &p[wo..bo],
                    Transpose::No,
                    b,
                    w_in,
                    w_out,
                    true,
                );
                if l + 1 < layers {
                    for v in z.iter_mut() {
                        *v = v.max(0.0);
                    }
                }
            }
        }
    }

    /// Backward pass after [`StackedMlp::forward`] on the same `x`: given the loss gradient
    /// w.r.t. the outputs (`[members, batch, output]`), writes every parameter's gradient
    /// into `grads` (overwriting it). Input gradients are not computed.
    ///
    /// # Panics
    /// On slice lengths that do not match the network and workspace.
    pub fn backward(&self, x: &[f32], ws: &mut MlpWorkspace, d_out: &[f32], grads: &mut [f32]) {
        self.backward_threads(x, ws, d_out, grads, 1);
    }

    /// [`StackedMlp::backward`] on up to `threads` threads.
    pub fn backward_threads(
        &self,
        x: &[f32],
        ws: &mut MlpWorkspace,
        d_out: &[f32],
        grads: &mut [f32],
        threads: usize,
    ) {
        let b = ws.batch;
        assert_eq!(
            x.len(),
            self.input_len(b),
            "StackedMlp::backward: input length"
        );
        assert_eq!(
            d_out.len(),
            self.members * b * self.shape.output,
            "output gradient length"
        );
        assert_eq!(grads.len(), self.params.len(), "one gradient per parameter");
        let ranges = member_ranges(self.members, threads);
        let layers = self.widths.len() - 1;
        let mut dzs = split_layers(&mut ws.grads, &self.widths[1..layers], b, &ranges);
        let acts = &ws.acts;
        let mut grad_chunks: Vec<&mut [f32]> = Vec::with_capacity(ranges.len());
        let mut rest = grads;
        for &(lo, hi) in &ranges {
            let (head, tail) = rest.split_at_mut((hi - lo) * self.per_member);
            grad_chunks.push(head);
            rest = tail;
        }
        if ranges.len() == 1 {
            self.backward_range(
                x,
                b,
                ranges[0],
                acts,
                &mut dzs[0],
                d_out,
                grad_chunks.pop().unwrap_or_default(),
            );
            return;
        }
        rayon::scope(|scope| {
            for ((range, dz), g) in ranges.iter().zip(dzs.iter_mut()).zip(grad_chunks) {
                scope.spawn(move |_| self.backward_range(x, b, *range, acts, dz, d_out, g));
            }
        });
    }

    #[allow(clippy::too_many_arguments)]
    fn backward_range(
        &self,
        x: &[f32],
        b: usize,
        (first, end): (usize, usize),
        acts: &[Vec<f32>],
        dzs: &mut [&mut [f32]],
        d_out: &[f32],
        grads: &mut [f32],
    ) {
        let layers = self.widths.len() - 1;
        let in_block = b * self.shape.input;
        for member in first..end {
            let local = member - first;
            let input = &x[(member / self.input_group) * in_block..][..in_block];
            let p = self.member_params(member);
            let g = &mut grads[local * self.per_member..(local + 1) * self.per_member];
            for l in (0..layers).rev() {
                let (w_in, w_out) = (self.widths[l], self.widths[l + 1]);
                let (wo, bo) = self.offsets[l];
                let (lower, upper) = dzs.split_at_mut(l);
                let dz: &[f32] = if l + 1 == layers {
                    &d_out[member * b * w_out..(member + 1) * b * w_out]
                } else {
                    &upper[0][local * b * w_out..(local + 1) * b * w_out]
                };
                let prev: &[f32] = if l == 0 {
                    input
                } else {
                    &acts[l - 1][member * b * w_in..(member + 1) * b * w_in]
                };
                let (gw, gb) = g[wo..bo + w_out].split_at_mut(bo - wo);
                matmul_precision(
                    self.precision,
                    gw,
                    prev,
                    Transpose::Yes,
                    dz,
                    Transpose::No,
                    w_in,
                    b,
                    w_out,
                    false,
                );
                gb.fill(0.0);
                for row in dz.chunks_exact(w_out) {
                    for (s, &v) in gb.iter_mut().zip(row) {
                        *s += v;
                    }
                }
                if l > 0 {
                    let da = &mut lower[l - 1][local * b * w_in..(local + 1) * b * w_in];
                    matmul_precision(
                        self.precision,
                        da,
                        dz,
                        Transpose::No,
                        &p[wo..bo],
                        Transpose::Yes,
                        b,
                        w_out,
                        w_in,
                        false,
                    );
                    // Branch-free ReLU mask (vectorises).
                    for (d, &a) in da.iter_mut().zip(prev) {
                        *d = if a > 0.0 { *d } else { 0.0 };
                    }
                }
            }
        }
    }

    /// Forward pass of member `member` alone on `rows` inputs, allocating its own buffers
    /// (for policy inference outside the training loop).
    pub fn forward_member(&self, member: usize, x: &[f32], rows: usize) -> Vec<f32> {
        let single = self.extract_member(member);
        let mut ws = MlpWorkspace::new(&single, rows);
        single.forward(x, &mut ws);
        ws.acts.pop().unwrap_or_default()
    }

    /// Polyak averaging towards `source`: `θ ← (1 − τ)·θ + τ·θ_source`.
    ///
    /// # Panics
    /// When the two stacks differ in size.
    pub fn polyak_from(&mut self, source: &StackedMlp, tau: f32) {
        assert_eq!(
            self.params.len(),
            source.params.len(),
            "polyak: stacks differ"
        );
        for (t, &s) in self.params.iter_mut().zip(&source.params) {
            *t += tau * (s - *t);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn loss(net: &StackedMlp, x: &[f32], batch: usize, target: &[f32]) -> f64 {
        let mut ws = MlpWorkspace::new(net, batch);
        net.forward(x, &mut ws);
        ws.output(net)
            .iter()
            .zip(target)
            .map(|(&y, &t)| 0.5 * ((y - t) as f64).powi(2))
            .sum()
    }

    #[test]
    fn backward_matches_finite_differences_for_every_parameter() {
        let shape = MlpShape::new(3, &[5, 4], 2);
        let mut rng = SplitMix64::new(3);
        // 4 members, pairs sharing an input block.
        let net = StackedMlp::new(shape, 4, 2, &mut rng);
        let batch = 6;
        let x: Vec<f32> = (0..net.input_len(batch)).map(|_| rng.normal()).collect();
        let target: Vec<f32> = (0..4 * batch * 2).map(|_| rng.normal()).collect();
        let mut ws = MlpWorkspace::new(&net, batch);
        net.forward(&x, &mut ws);
        let d_out: Vec<f32> = ws
            .output(&net)
            .iter()
            .zip(&target)
            .map(|(y, t)| y - t)
            .collect();
        let mut grads = vec![0.0; net.params().len()];
        net.backward(&x, &mut ws, &d_out, &mut grads);
        let h = 1e-3;
        let mut worst: f64 = 0.0;
        for i in 0..net.params().len() {
            let mut plus = net.clone();
            plus.params_mut()[i] += h;
            let mut minus = net.clone();
            minus.params_mut()[i] -= h;
            let fd = (loss(&plus, &x, batch, &target) - loss(&minus, &x, batch, &target))
                / (2.0 * h as f64);
            let err = (fd - grads[i] as f64).abs() / (1.0 + fd.abs());
            worst = worst.max(err);
        }
        assert!(worst < 2e-3, "worst relative gradient error {worst}");
        assert!(grads.iter().all(|g| g.is_finite()));
    }

    /// Gradients of a 3-member 24 → 32 → 32 → 2 stack at `precision`.
    fn gradients_at(precision: Precision) -> Vec<f32> {
        let shape = MlpShape::new(24, &[32, 32], 2);
        let mut rng = SplitMix64::new(21);
        let net = StackedMlp::new(shape, 3, 1, &mut rng).with_precision(precision);
        let batch = 48;
        let x: Vec<f32> = (0..net.input_len(batch)).map(|_| rng.normal()).collect();
        let d_out: Vec<f32> = (0..3 * batch * 2).map(|_| rng.normal()).collect();
        let mut ws = MlpWorkspace::new(&net, batch);
        net.forward(&x, &mut ws);
        let mut g = vec![0.0; net.params().len()];
        net.backward(&x, &mut ws, &d_out, &mut g);
        g
    }

    #[test]
    fn bf16_gradients_follow_the_fp32_gradients() {
        // The fp32 gradients are checked against finite differences above; in bf16 each of
        // the chain's products (forward, ∂x, ∂W of 3 layers) is off by at most ε(k) relative
        // to |A|·|B| (bf16::bf16_error_bound), so to first order the gradient is off by at
        // most 9·ε(48) ≈ 0.07 of the |A|·|B|-weighted scale; cancellation makes the measured
        // norm-wise error far smaller, and 0.07 is the bound held here.
        let exact = gradients_at(Precision::Fp32);
        let bf16 = gradients_at(Precision::Bf16);
        let norm = |v: &[f32]| v.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
        let diff: Vec<f32> = exact.iter().zip(&bf16).map(|(a, b)| a - b).collect();
        let rel = norm(&diff) / norm(&exact);
        let bound = 9.0 * crate::bf16::bf16_error_bound(48);
        assert!(rel <= bound, "relative gradient error {rel} > {bound}");
        if crate::bf16::kernel_path() != crate::bf16::KernelPath::Fp32 {
            assert!(rel > 0.0, "a bf16 path must round");
        }
    }

    #[test]
    fn bf16_training_reaches_the_fp32_loss_within_the_seed_spread() {
        // Fit a fixed random 32 → 64 → 1 teacher with a 32 → 64 → 64 → 1 student, Adam.
        let fit = |precision: Precision, seed: u64| -> f64 {
            let mut rng = SplitMix64::new(1000 + seed);
            let teacher =
                StackedMlp::new(MlpShape::new(32, &[64], 1), 1, 1, &mut SplitMix64::new(7));
            let mut net = StackedMlp::new(MlpShape::new(32, &[64, 64], 1), 1, 1, &mut rng)
                .with_precision(precision);
            let batch = 64;
            let mut adam =
                crate::adam::Adam::new(crate::adam::AdamConfig::default(), net.params().len());
            let mut ws = MlpWorkspace::new(&net, batch);
            let mut grads = vec![0.0; net.params().len()];
            let mut last = 0.0;
            for step in 0..400 {
                let x: Vec<f32> = (0..batch * 32).map(|_| rng.normal()).collect();
                let t = teacher.forward_member(0, &x, batch);
                net.forward(&x, &mut ws);
                let d: Vec<f32> = ws
                    .output(&net)
                    .iter()
                    .zip(&t)
                    .map(|(y, t)| (y - t) / batch as f32)
                    .collect();
                if step >= 350 {
                    last += ws
                        .output(&net)
                        .iter()
                        .zip(&t)
                        .map(|(y, t)| ((y - t) as f64).powi(2))
                        .sum::<f64>()
                        / batch as f64
                        / 50.0;
                }
                net.backward(&x, &mut ws, &d, &mut grads);
                adam.step(net.params_mut(), &grads, 3e-3);
            }
            last
        };
        let fp32: Vec<f64> = (0..4).map(|s| fit(Precision::Fp32, s)).collect();
        let bf16: Vec<f64> = (0..4).map(|s| fit(Precision::Bf16, s)).collect();
        let (lo, hi) = fp32
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        let spread = hi - lo;
        let mean = bf16.iter().sum::<f64>() / bf16.len() as f64;
        assert!(
            mean >= lo - spread && mean <= hi + spread,
            "bf16 final loss {mean:.4} ({bf16:?}) outside fp32 {fp32:?} ± its spread"
        );
    }

    #[test]
    fn stacked_members_equal_separate_networks() {
        let shape = MlpShape::new(4, &[8], 3);
        let mut rng = SplitMix64::new(9);
        let net = StackedMlp::new(shape, 3, 1, &mut rng);
        let batch = 5;
        let x: Vec<f32> = (0..net.input_len(batch)).map(|_| rng.normal()).collect();
        let mut ws = MlpWorkspace::new(&net, batch);
        net.forward(&x, &mut ws);
        for k in 0..3 {
            let alone = net.forward_member(k, &x[k * batch * 4..(k + 1) * batch * 4], batch);
            assert_eq!(
                &ws.output(&net)[k * batch * 3..(k + 1) * batch * 3],
                alone.as_slice()
            );
        }
    }

    #[test]
    fn threads_do_not_change_results() {
        let shape = MlpShape::new(4, &[8, 8], 2);
        let mut rng = SplitMix64::new(5);
        let net = StackedMlp::new(shape, 6, 2, &mut rng);
        let batch = 7;
        let x: Vec<f32> = (0..net.input_len(batch)).map(|_| rng.normal()).collect();
        let d_out: Vec<f32> = (0..6 * batch * 2).map(|_| rng.normal()).collect();
        let run = |threads: usize| {
            let mut ws = MlpWorkspace::new(&net, batch);
            net.forward_threads(&x, &mut ws, threads);
            let out = ws.output(&net).to_vec();
            let mut g = vec![0.0; net.params().len()];
            net.backward_threads(&x, &mut ws, &d_out, &mut g, threads);
            (out, g)
        };
        let one = run(1);
        for t in [2, 3, 4, 16] {
            assert_eq!(run(t), one, "{t} threads");
        }
    }

    #[test]
    fn wrong_parameter_count_is_an_error() {
        let shape = MlpShape::new(2, &[3], 1);
        let err = StackedMlp::from_params(shape.clone(), 2, 1, vec![0.0; 5]).unwrap_err();
        assert_eq!(err.expected, 2 * shape.num_params());
        assert!(err.to_string().contains("found 5"));
    }

    #[test]
    fn polyak_moves_a_fraction_tau() {
        let shape = MlpShape::new(1, &[], 1);
        let mut a = StackedMlp::from_params(shape.clone(), 1, 1, vec![0.0, 0.0]).unwrap();
        let b = StackedMlp::from_params(shape, 1, 1, vec![1.0, 2.0]).unwrap();
        a.polyak_from(&b, 0.25);
        assert_eq!(a.params(), &[0.25, 0.5]);
    }
}
