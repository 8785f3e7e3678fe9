//! Vectorisable scalar kernels: `exp` and `tanh` without libm calls or branches, and sums,
//! dot products and maxima over eight independent lanes (a single running accumulator
//! cannot be reordered by the compiler, eight can), so that loops over them vectorise.

/// `eˣ` by Cody–Waite range reduction and a degree-6 polynomial (Cephes' `expf`), within a
/// few ulp of libm, written without calls or branches so that loops over it vectorise;
/// exactly 0 below −87.3 (masked logits); saturates above 88.
#[inline]
pub fn fast_exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // Adding and subtracting 1.5·2²³ rounds to the nearest integer without a libm call.
    const ROUND: f32 = 12_582_912.0;
    let c = x.clamp(-87.3, 88.0);
    let n = (c * LOG2E + ROUND) - ROUND;
    let r = c - n * LN2_HI - n * LN2_LO;
    let p = 1.987_569_1e-4;
    let p = p * r + 1.398_199_9e-3;
    let p = p * r + 8.333_452e-3;
    let p = p * r + 4.166_579_6e-2;
    let p = p * r + 1.666_666_5e-1;
    let p = p * r + 0.5;
    let y = p * r * r + r + 1.0;
    let scale = f32::from_bits(((n as i32 + 127) as u32) << 23);
    if x < -87.3 {
        0.0
    } else {
        y * scale
    }
}

/// `Σ v` with eight independent accumulators, so that the loop vectorises (a single running
/// sum cannot be reordered by the compiler).
#[inline]
pub fn lane_sum(v: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let mut chunks = v.chunks_exact(8);
    for c in &mut chunks {
        for (a, x) in acc.iter_mut().zip(c) {
            *a += x;
        }
    }
    acc.iter().sum::<f32>() + chunks.remainder().iter().sum::<f32>()
}

/// `Σ a·b` with eight independent accumulators (see [`lane_sum`]).
#[inline]
pub fn lane_dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for i in 0..8 {
            acc[i] += x[i] * y[i];
        }
    }
    acc.iter().sum::<f32>() + ra.iter().zip(rb).map(|(x, y)| x * y).sum::<f32>()
}

/// The largest entry of `row` (`−∞` when empty), with eight lanes so that it vectorises.
#[inline]
pub fn lane_max(row: &[f32]) -> f32 {
    let mut acc = [f32::NEG_INFINITY; 8];
    let mut chunks = row.chunks_exact(8);
    for c in &mut chunks {
        for (a, &v) in acc.iter_mut().zip(c) {
            *a = if v > *a { v } else { *a };
        }
    }
    let m = acc.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
    chunks.remainder().iter().fold(m, |a, &b| a.max(b))
}

/// `tanh` as a rational function of degree 13/6 (the approximation Eigen uses), accurate to
/// a few ulp in f32 and free of libm calls, so the loop vectorises.
#[inline]
pub fn fast_tanh(x: f32) -> f32 {
    const CLAMP: f32 = 7.905_311;
    let x = x.clamp(-CLAMP, CLAMP);
    let x2 = x * x;
    let p = x2 * -2.760_768_5e-16 + 2.000_188e-13;
    let p = x2 * p + -8.604_672e-11;
    let p = x2 * p + 5.122_297e-8;
    let p = x2 * p + 1.485_722_4e-5;
    let p = x2 * p + 6.372_619_3e-4;
    let p = x2 * p + 4.893_524_6e-3;
    let q = x2 * 1.198_258_4e-6 + 1.185_347_1e-4;
    let q = x2 * q + 2.268_434_6e-3;
    let q = x2 * q + 4.893_525e-3;
    x * p / q
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_exp_matches_libm() {
        let mut worst = 0.0f32;
        for i in -870_000..880_000 {
            let x = i as f32 / 10_000.0;
            let (a, b) = (fast_exp(x), x.exp());
            worst = worst.max((a - b).abs() / b.max(f32::MIN_POSITIVE));
        }
        assert!(worst < 5e-7, "max relative error {worst}");
        assert_eq!(fast_exp(-1e9), 0.0);
        assert_eq!(fast_exp(0.0), 1.0);
    }

    #[test]
    fn lane_sums_match_plain_sums() {
        for n in [0, 1, 7, 8, 9, 100, 257] {
            let a: Vec<f32> = (0..n).map(|i| (i as f32 * 0.37).sin()).collect();
            let b: Vec<f32> = (0..n).map(|i| (i as f32 * 0.11).cos()).collect();
            let dot: f32 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
            assert!((lane_sum(&a) - a.iter().sum::<f32>()).abs() < 1e-4);
            assert!((lane_dot(&a, &b) - dot).abs() < 1e-4);
        }
    }

    #[test]
    fn fast_tanh_matches_libm() {
        let worst = (-20_000..20_000)
            .map(|i| i as f32 / 1000.0)
            .map(|x| (fast_tanh(x) - x.tanh()).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 2e-6, "max error {worst}");
    }

    #[test]
    fn lane_max_matches_a_plain_maximum() {
        for n in [1, 7, 8, 9, 100] {
            let a: Vec<f32> = (0..n).map(|i| (i as f32 * 0.37).sin()).collect();
            let plain = a.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            assert_eq!(lane_max(&a), plain);
        }
        assert_eq!(lane_max(&[]), f32::NEG_INFINITY);
    }
}
