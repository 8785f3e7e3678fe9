//! One affine layer `y = x·W + b` on row-major slices and its two gradients, on the checked
//! gemm wrapper: the products every fused linear op and the transformer block run. Each
//! takes the [`Precision`] of its product: fp32 runs multi-threaded when large
//! ([`gemm_threads`]), bf16 on the calling thread's bf16 kernel.

use crate::bf16::{matmul_precision, Precision};
use crate::linalg::{matmul_threads, Transpose};

/// One product of a layer at `precision` (fp32: threaded by size).
#[allow(clippy::too_many_arguments)]
fn product(
    precision: Precision,
    c: &mut [f32],
    a: &[f32],
    ta: Transpose,
    b: &[f32],
    tb: Transpose,
    (m, k, n): (usize, usize, usize),
    accumulate: bool,
) {
    match precision {
        Precision::Fp32 => matmul_threads(
            c,
            a,
            ta,
            b,
            tb,
            m,
            k,
            n,
            accumulate,
            gemm_threads(m * k * n),
        ),
        Precision::Bf16 => matmul_precision(precision, c, a, ta, b, tb, m, k, n, accumulate),
    }
}

/// Threads for one product of `flops` multiply-adds: both of rayon's when the product is
/// large enough to amortise the split, else one.
pub fn gemm_threads(flops: usize) -> usize {
    if flops >= 1 << 22 {
        rayon::current_num_threads().max(1)
    } else {
        1
    }
}

/// `y = x·W + b` for one layer: `x: [N, in]`, `W: [in, out]`, `b: [out]`, `y: [N, out]`
/// overwritten (the bias folded into the product).
pub fn affine(precision: Precision, x: &[f32], w: &[f32], b: &[f32], y: &mut [f32]) {
    let o = b.len();
    let (i, n) = (w.len() / o, y.len() / o);
    for row in y.chunks_exact_mut(o) {
        row.copy_from_slice(b);
    }
    product(
        precision,
        y,
        x,
        Transpose::No,
        w,
        Transpose::No,
        (n, i, o),
        true,
    );
}

/// `∂x = ∂y·Wᵀ` of [`affine`] with `out` outputs, into `dx: [N, in]` (overwritten).
pub fn affine_grad_input(precision: Precision, dy: &[f32], w: &[f32], out: usize, dx: &mut [f32]) {
    let (i, n) = (w.len() / out, dy.len() / out);
    product(
        precision,
        dx,
        dy,
        Transpose::No,
        w,
        Transpose::Yes,
        (n, out, i),
        false,
    );
}

/// `∂W = xᵀ·∂y` (overwritten) and `∂b = Σ_rows ∂y` (added) of [`affine`].
pub fn affine_grad_params(
    precision: Precision,
    x: &[f32],
    dy: &[f32],
    dw: &mut [f32],
    db: &mut [f32],
) {
    let o = db.len();
    let (i, n) = (dw.len() / o, dy.len() / o);
    product(
        precision,
        dw,
        x,
        Transpose::Yes,
        dy,
        Transpose::No,
        (i, n, o),
        false,
    );
    for row in dy.chunks_exact(o) {
        for (s, &v) in db.iter_mut().zip(row) {
            *s += v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_affine_layer_and_its_gradients_match_loops() {
        let (n, i, o) = (3, 4, 2);
        let x: Vec<f32> = (0..n * i).map(|k| k as f32 * 0.1).collect();
        let w: Vec<f32> = (0..i * o).map(|k| 1.0 - k as f32 * 0.2).collect();
        let b = vec![0.5f32, -0.5];
        let mut y = vec![0.0f32; n * o];
        affine(Precision::Fp32, &x, &w, &b, &mut y);
        for r in 0..n {
            for c in 0..o {
                let want: f32 = b[c] + (0..i).map(|k| x[r * i + k] * w[k * o + c]).sum::<f32>();
                assert!((y[r * o + c] - want).abs() < 1e-5);
            }
        }
        let dy: Vec<f32> = (0..n * o).map(|k| (k as f32).sin()).collect();
        let mut dx = vec![0.0f32; n * i];
        affine_grad_input(Precision::Fp32, &dy, &w, o, &mut dx);
        let (mut dw, mut db) = (vec![0.0f32; i * o], vec![0.0f32; o]);
        affine_grad_params(Precision::Fp32, &x, &dy, &mut dw, &mut db);
        for r in 0..n {
            for k in 0..i {
                let want: f32 = (0..o).map(|c| dy[r * o + c] * w[k * o + c]).sum();
                assert!((dx[r * i + k] - want).abs() < 1e-5);
            }
        }
        for k in 0..i {
            for c in 0..o {
                let want: f32 = (0..n).map(|r| x[r * i + k] * dy[r * o + c]).sum();
                assert!((dw[k * o + c] - want).abs() < 1e-5);
            }
        }
        for c in 0..o {
            let want: f32 = (0..n).map(|r| dy[r * o + c]).sum();
            assert!((db[c] - want).abs() < 1e-6);
        }
    }
}
