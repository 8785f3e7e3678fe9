//! Row kernels over contiguous rows: layer normalisation forward and backward, softmax.

use crate::lanes::{fast_exp, lane_dot, lane_max, lane_sum};

/// Row statistics `(mean, 1/σ)` of `row`.
#[inline]
pub fn row_stats(row: &[f32], eps: f32) -> (f32, f32) {
    let d = row.len() as f32;
    let mean = lane_sum(row) / d;
    let mut acc = [0.0f32; 8];
    let mut chunks = row.chunks_exact(8);
    for c in &mut chunks {
        for (a, &v) in acc.iter_mut().zip(c) {
            *a += (v - mean) * (v - mean);
        }
    }
    let tail: f32 = chunks
        .remainder()
        .iter()
        .map(|v| (v - mean) * (v - mean))
        .sum();
    let var = (acc.iter().sum::<f32>() + tail) / d;
    (mean, 1.0 / (var + eps).sqrt())
}

/// Softmax of `row` in place (the one softmax of the fused ops).
#[inline]
pub fn softmax_in_place(row: &mut [f32]) {
    let max = lane_max(row);
    for v in row.iter_mut() {
        *v = fast_exp(*v - max);
    }
    let inv = 1.0 / lane_sum(row);
    for v in row.iter_mut() {
        *v *= inv;
    }
}

/// Layer norm of every row of `x` (rows of `gain.len()`) into `y`, gain and bias applied.
pub fn ln_rows(x: &[f32], gain: &[f32], bias: &[f32], eps: f32, y: &mut [f32]) {
    let d = gain.len();
    for (xr, yr) in x.chunks_exact(d).zip(y.chunks_exact_mut(d)) {
        let (mean, inv) = row_stats(xr, eps);
        for i in 0..d {
            yr[i] = (xr[i] - mean) * inv * gain[i] + bias[i];
        }
    }
}

/// The backward pass of [`ln_rows`] for output gradient `dy`: adds `∂x` into `dx` and the
/// gain's and bias's gradients into `dgain`, `dbias`.
pub fn ln_rows_backward(
    x: &[f32],
    gain: &[f32],
    dy: &[f32],
    eps: f32,
    dx: &mut [f32],
    dgain: &mut [f32],
    dbias: &mut [f32],
) {
    let d = gain.len();
    let mut xhat = vec![0.0f32; d];
    let mut dxhat = vec![0.0f32; d];
    for ((xr, dyr), dxr) in x
        .chunks_exact(d)
        .zip(dy.chunks_exact(d))
        .zip(dx.chunks_exact_mut(d))
    {
        let (mean, inv) = row_stats(xr, eps);
        for i in 0..d {
            xhat[i] = (xr[i] - mean) * inv;
            dxhat[i] = dyr[i] * gain[i];
            dgain[i] += dyr[i] * xhat[i];
            dbias[i] += dyr[i];
        }
        let s1 = lane_sum(&dxhat) / d as f32;
        let s2 = lane_dot(&dxhat, &xhat) / d as f32;
        for i in 0..d {
            dxr[i] += inv * (dxhat[i] - s1 - xhat[i] * s2);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_are_normalised_and_softmax_sums_to_one() {
        let x: Vec<f32> = (0..24).map(|i| (i as f32 * 0.7).sin() * 3.0).collect();
        let (gain, bias) = (vec![1.0f32; 12], vec![0.0f32; 12]);
        let mut y = vec![0.0f32; 24];
        ln_rows(&x, &gain, &bias, 1e-5, &mut y);
        for row in y.chunks_exact(12) {
            let mean: f32 = row.iter().sum::<f32>() / 12.0;
            let var: f32 = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / 12.0;
            assert!(
                mean.abs() < 1e-5 && (var - 1.0).abs() < 1e-3,
                "{mean} {var}"
            );
        }
        let mut row = x[..12].to_vec();
        softmax_in_place(&mut row);
        assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!(row.iter().all(|&p| p > 0.0));
    }

    #[test]
    fn the_layer_norm_backward_matches_finite_differences() {
        let d = 6;
        let x: Vec<f32> = (0..d).map(|i| (i as f32 * 1.3).cos()).collect();
        let gain: Vec<f32> = (0..d).map(|i| 0.5 + i as f32 * 0.1).collect();
        let bias = vec![0.1f32; d];
        let dy: Vec<f32> = (0..d).map(|i| (i as f32 * 0.9).sin()).collect();
        let loss = |x: &[f32]| {
            let mut y = vec![0.0f32; d];
            ln_rows(x, &gain, &bias, 1e-5, &mut y);
            y.iter()
                .zip(&dy)
                .map(|(a, b)| f64::from(a * b))
                .sum::<f64>()
        };
        let (mut dx, mut dg, mut db) = (vec![0.0f32; d], vec![0.0f32; d], vec![0.0f32; d]);
        ln_rows_backward(&x, &gain, &dy, 1e-5, &mut dx, &mut dg, &mut db);
        for i in 0..d {
            let (mut up, mut down) = (x.clone(), x.clone());
            up[i] += 1e-2;
            down[i] -= 1e-2;
            let fd = (loss(&up) - loss(&down)) / 2e-2;
            assert!(
                (f64::from(dx[i]) - fd).abs() < 1e-2,
                "dx[{i}] {} vs {fd}",
                dx[i]
            );
        }
        assert_eq!(db, dy);
    }
}
