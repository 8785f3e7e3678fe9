//! Operand packing for the bf16 kernels: an operand of a product is rounded to bf16 once,
//! then laid out as the tiles the kernels load whole (1 KiB each, zero-padded at the
//! edges), so a kernel never checks a bound or converts inside its inner loop.
//!
//! - `A` (the left operand, `[m, k]`): tile `(it, q)` holds rows `16·it..` and depths
//!   `32·q..` as [16 rows][32 bf16].
//! - `B` (the right operand, `[k, n]`), in the pair-interleaved ("VNNI") layout the dot
//!   instructions read: tile `(jt, q)` holds depths `32·q..` and columns `16·jt..` as
//!   [16 depth pairs][16 columns][2 bf16].
//!
//! Row-tile and column-tile counts are rounded up to even numbers (the AMX kernel works on
//! 2 × 2 tile blocks).

use super::hw::{self, Avx512Bf16, TILE_ELEMS};
use crate::linalg::Transpose;

/// Tile counts `(mt, nt, kt)` of a `[m, k]·[k, n]` product.
pub(crate) fn tile_counts(m: usize, k: usize, n: usize) -> (usize, usize, usize) {
    let even = |x: usize| x.div_ceil(16).next_multiple_of(2);
    (even(m), even(n), k.div_ceil(32))
}

/// `N` floats of `s` from `from` on, zero past its end.
#[inline(always)]
fn chunk<const N: usize>(s: &[f32], from: usize) -> [f32; N] {
    if let Some(Ok(full)) = s.get(from..from + N).map(<[f32; N]>::try_from) {
        return full;
    }
    let mut out = [0.0; N];
    if from < s.len() {
        let take = (s.len() - from).min(N);
        out[..take].copy_from_slice(&s[from..from + take]);
    }
    out
}

/// Row `r` of a `[rows, width]` matrix, empty past the last row (a zero-padding row).
#[inline(always)]
fn row(s: &[f32], width: usize, r: usize) -> &[f32] {
    s.get(r * width..(r + 1) * width).unwrap_or(&[])
}

/// The 16 × 16 transpose of a block of bf16 pairs (moved as `u32`s): `out[i][j] = x[j][i]`.
#[inline(always)]
pub(crate) fn transpose_pairs(x: &[[u16; 32]; 16], out: &mut [u16]) {
    for (j, line) in x.iter().enumerate() {
        for i in 0..16 {
            out[i * 32 + 2 * j] = line[2 * i];
            out[i * 32 + 2 * j + 1] = line[2 * i + 1];
        }
    }
}

/// The two roundings the packers need, scalar or vectorised (bit-identical).
pub(crate) trait Rounding: Copy {
    /// 32 floats to bf16.
    fn bf16_32(self, x: &[f32; 32]) -> [u16; 32];
    /// Two 16-float rows to bf16, interleaved `[lo₀, hi₀, lo₁, …]`.
    fn bf16_pairs(self, lo: &[f32; 16], hi: &[f32; 16]) -> [u16; 32];
    /// The 16 × 16 transpose of a block of bf16 pairs into a tile (`out`: 512 u16).
    fn transpose_pairs(self, x: &[[u16; 32]; 16], out: &mut [u16]);
}

/// Rounding one float at a time ([`hw::bf16_bits`]).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Scalar;

impl Rounding for Scalar {
    #[inline(always)]
    fn bf16_32(self, x: &[f32; 32]) -> [u16; 32] {
        std::array::from_fn(|i| hw::bf16_bits(x[i]))
    }
    #[inline(always)]
    fn bf16_pairs(self, lo: &[f32; 16], hi: &[f32; 16]) -> [u16; 32] {
        std::array::from_fn(|i| hw::bf16_bits(if i % 2 == 0 { lo[i / 2] } else { hi[i / 2] }))
    }
    #[inline(always)]
    fn transpose_pairs(self, x: &[[u16; 32]; 16], out: &mut [u16]) {
        transpose_pairs(x, out)
    }
}

/// Packs `op(A)` (`[m, k]`; `a` stored `[m, k]`, or `[k, m]` when transposed) into `out`.
pub(crate) fn pack_a(
    a: &[f32],
    ta: Transpose,
    dims: (usize, usize),
    (mt, kt): (usize, usize),
    out: &mut Vec<u16>,
    simd: Option<Avx512Bf16>,
) {
    out.resize(mt * kt * TILE_ELEMS, 0);
    match simd {
        Some(s) => hw::pack_a_simd(s, a, ta, dims, kt, out),
        None => pack_a_with(Scalar, a, ta, dims, kt, out),
    }
}

/// Packs `op(B)` (`[k, n]`; `b` stored `[k, n]`, or `[n, k]` when transposed) into `out`.
pub(crate) fn pack_b(
    b: &[f32],
    tb: Transpose,
    dims: (usize, usize),
    (nt, kt): (usize, usize),
    out: &mut Vec<u16>,
    simd: Option<Avx512Bf16>,
) {
    out.resize(nt * kt * TILE_ELEMS, 0);
    match simd {
        Some(s) => hw::pack_b_simd(s, b, tb, dims, kt, out),
        None => pack_b_with(Scalar, b, tb, dims, kt, out),
    }
}

/// [`pack_a`] into `out` (already sized) with rounding `rd`.
#[inline(always)]
pub(crate) fn pack_a_with<R: Rounding>(
    rd: R,
    a: &[f32],
    ta: Transpose,
    (m, k): (usize, usize),
    kt: usize,
    out: &mut [u16],
) {
    for (t, tile) in out.chunks_exact_mut(TILE_ELEMS).enumerate() {
        let (it, q) = (t / kt, t % kt);
        match ta {
            Transpose::No => {
                for (r, line) in tile.chunks_exact_mut(32).enumerate() {
                    let x: [f32; 32] = chunk(row(a, k, it * 16 + r), q * 32);
                    line.copy_from_slice(&rd.bf16_32(&x));
                }
            }
            Transpose::Yes => {
                // Stored rows p (the depth) hold the columns i: interleave depth pairs, then
                // transpose the 16 × 16 block of pairs into tile rows.
                let mut vnni = [[0u16; 32]; 16];
                for (pr, line) in vnni.iter_mut().enumerate() {
                    let p = q * 32 + 2 * pr;
                    let lo: [f32; 16] = chunk(row(a, m, p), it * 16);
                    let hi: [f32; 16] = chunk(row(a, m, p + 1), it * 16);
                    *line = rd.bf16_pairs(&lo, &hi);
                }
                rd.transpose_pairs(&vnni, tile);
            }
        }
    }
}

/// [`pack_b`] into `out` (already sized) with rounding `rd`.
#[inline(always)]
pub(crate) fn pack_b_with<R: Rounding>(
    rd: R,
    b: &[f32],
    tb: Transpose,
    (k, n): (usize, usize),
    kt: usize,
    out: &mut [u16],
) {
    for (t, tile) in out.chunks_exact_mut(TILE_ELEMS).enumerate() {
        let (jt, q) = (t / kt, t % kt);
        match tb {
            Transpose::No => {
                for (pr, line) in tile.chunks_exact_mut(32).enumerate() {
                    let p = q * 32 + 2 * pr;
                    let lo: [f32; 16] = chunk(row(b, n, p), jt * 16);
                    let hi: [f32; 16] = chunk(row(b, n, p + 1), jt * 16);
                    line.copy_from_slice(&rd.bf16_pairs(&lo, &hi));
                }
            }
            Transpose::Yes => {
                // Stored rows j (the columns) hold the depth: 32 consecutive depths are 16
                // pairs already; transpose the block so that pair rows come first.
                let mut rows = [[0u16; 32]; 16];
                for (col, line) in rows.iter_mut().enumerate() {
                    let x: [f32; 32] = chunk(row(b, k, jt * 16 + col), q * 32);
                    *line = rd.bf16_32(&x);
                }
                rd.transpose_pairs(&rows, tile);
            }
        }
    }
}
