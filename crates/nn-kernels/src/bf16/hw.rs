//! Every `unsafe` operation of the bf16 kernels, in one audited module: CPU and OS feature
//! detection, the request for AMX tile state, the AMX tile kernel, the AVX-512 BF16 kernel
//! and the vectorised f32 → bf16 conversion.
//!
//! Soundness rests on two things. (1) The instructions exist: the kernels can only be
//! called with a capability token ([`Amx`], [`Avx512Bf16`]) that the detection functions
//! hand out after checking CPUID, the OS's XSAVE state and (for AMX) the kernel's grant of
//! tile data to this process. (2) Every memory access is in bounds: each public function
//! asserts the slice lengths its pointer arithmetic relies on before the first `unsafe`
//! block, so the functions are safe to call with any arguments.
#![allow(unsafe_code)]

#[cfg(not(target_arch = "x86_64"))]
use super::pack::Scalar;
use super::pack::{self, Rounding};
use crate::linalg::Transpose;

/// Proof that this process may run AMX-BF16 instructions (CPU support, OS support, tile
/// data granted). Only [`Amx::detect`] makes one.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Amx(());

/// Proof that the CPU runs AVX-512F and AVX-512 BF16 instructions. Only
/// [`Avx512Bf16::detect`] makes one.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Avx512Bf16(());

/// Rows of an accumulator or operand tile, and bytes per tile row.
const TILE_ROWS: usize = 16;
const TILE_BYTES_PER_ROW: usize = 64;
/// `u16` elements in one packed operand tile (16 rows × 32 bf16).
pub(crate) const TILE_ELEMS: usize = TILE_ROWS * TILE_BYTES_PER_ROW / 2;

impl Avx512Bf16 {
    pub(crate) fn detect() -> Option<Self> {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f")
                && std::is_x86_feature_detected!("avx512bf16")
            {
                return Some(Self(()));
            }
        }
        None
    }
}

impl Amx {
    /// Checks CPUID (AMX-TILE, AMX-BF16), XCR0 (the OS saves tile state) and asks Linux for
    /// permission to use tile data (`arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA)`,
    /// granted per process, idempotent).
    pub(crate) fn detect() -> Option<Self> {
        #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
        {
            use std::arch::x86_64::{__cpuid, __cpuid_count};
            // CPUID exists on every x86-64 CPU; leaf 0 reports the highest leaf.
            let max_leaf = __cpuid(0).eax;
            if max_leaf < 7 {
                return None;
            }
            let (l7, l1) = (__cpuid_count(7, 0), __cpuid(1));
            let amx_bf16 = (l7.edx >> 22) & 1 == 1;
            let amx_tile = (l7.edx >> 24) & 1 == 1;
            let osxsave = (l1.ecx >> 27) & 1 == 1;
            if !(amx_bf16 && amx_tile && osxsave) {
                return None;
            }
            let (lo, _hi): (u32, u32);
            // SAFETY: OSXSAVE is set, so XGETBV is enabled; register 0 is XCR0.
            unsafe {
                std::arch::asm!("xgetbv", in("ecx") 0u32, out("eax") lo, out("edx") _hi,
                    options(nomem, nostack, preserves_flags));
            }
            // XTILECFG (bit 17) and XTILEDATA (bit 18) enabled by the OS.
            if lo & (0b11 << 17) != 0b11 << 17 {
                return None;
            }
            const ARCH_PRCTL: i64 = 158;
            const ARCH_REQ_XCOMP_PERM: i64 = 0x1023;
            const XFEATURE_XTILEDATA: i64 = 18;
            let ret: i64;
            // SAFETY: the arch_prctl system call with these arguments only changes which
            // XSAVE features the kernel allows this process; it reads and writes no memory
            // of ours. The syscall instruction clobbers rcx and r11, declared here.
            unsafe {
                std::arch::asm!("syscall",
                    inlateout("rax") ARCH_PRCTL => ret,
                    in("rdi") ARCH_REQ_XCOMP_PERM,
                    in("rsi") XFEATURE_XTILEDATA,
                    lateout("rcx") _, lateout("r11") _,
                    options(nostack));
            }
            if ret == 0 {
                return Some(Self(()));
            }
        }
        None
    }
}

/// f32 → bf16, round to nearest even, as `vcvtneps2bf16` does it: denormal inputs become
/// signed zero, NaNs stay quiet NaNs with their sign and top payload bits.
pub(crate) fn bf16_bits(x: f32) -> u16 {
    let b = x.to_bits();
    if x.is_nan() {
        return ((b >> 16) as u16) | 0x0040;
    }
    if b & 0x7f80_0000 == 0 {
        return ((b >> 16) & 0x8000) as u16;
    }
    let round = 0x7fff + ((b >> 16) & 1);
    (b.wrapping_add(round) >> 16) as u16
}

/// The vectorised rounding; only made from an [`Avx512Bf16`] token.
#[derive(Debug, Clone, Copy)]
pub(crate) struct SimdRounding(pub(crate) Avx512Bf16);

impl Rounding for SimdRounding {
    #[inline(always)]
    fn bf16_32(self, x: &[f32; 32]) -> [u16; 32] {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the token proves AVX-512F/BW/BF16; the arrays fix every length.
        unsafe {
            x86::bf16_32(x)
        }
        #[cfg(not(target_arch = "x86_64"))]
        Scalar.bf16_32(x)
    }
    #[inline(always)]
    fn bf16_pairs(self, lo: &[f32; 16], hi: &[f32; 16]) -> [u16; 32] {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as in `bf16_32`.
        unsafe {
            x86::bf16_pairs(lo, hi)
        }
        #[cfg(not(target_arch = "x86_64"))]
        Scalar.bf16_pairs(lo, hi)
    }
    #[inline(always)]
    fn transpose_pairs(self, x: &[[u16; 32]; 16], out: &mut [u16]) {
        let out: &mut [u16; TILE_ELEMS] = (&mut out[..TILE_ELEMS])
            .try_into()
            .expect("a tile holds 512 u16");
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as in `bf16_32`; both blocks are 1 KiB by type.
        unsafe {
            x86::transpose_pairs(x, out)
        }
        #[cfg(not(target_arch = "x86_64"))]
        Scalar.transpose_pairs(x, out)
    }
}

/// [`pack::pack_a_with`] compiled for AVX-512 (so the rounding inlines).
pub(crate) fn pack_a_simd(
    s: Avx512Bf16,
    a: &[f32],
    ta: Transpose,
    dims: (usize, usize),
    kt: usize,
    out: &mut [u16],
) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: the token proves the target features; the packer itself is safe code.
    unsafe {
        x86::pack_a(SimdRounding(s), a, ta, dims, kt, out)
    }
    #[cfg(not(target_arch = "x86_64"))]
    pack::pack_a_with(SimdRounding(s), a, ta, dims, kt, out)
}

/// [`pack::pack_b_with`] compiled for AVX-512.
pub(crate) fn pack_b_simd(
    s: Avx512Bf16,
    b: &[f32],
    tb: Transpose,
    dims: (usize, usize),
    kt: usize,
    out: &mut [u16],
) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: as in `pack_a_simd`.
    unsafe {
        x86::pack_b(SimdRounding(s), b, tb, dims, kt, out)
    }
    #[cfg(not(target_arch = "x86_64"))]
    pack::pack_b_with(SimdRounding(s), b, tb, dims, kt, out)
}

/// `C (+)= A·B` on packed bf16 operands with the AMX tile unit.
///
/// `ap`: `mt` row tiles × `kt` depth tiles of [16 rows][32 k]; `bp`: `nt` column tiles ×
/// `kt` depth tiles of [16 k-pairs][16 columns][2]; `mt`, `nt` even. `C` is `[m, n]`
/// row-major with `m ≤ 16·mt`, `n ≤ 16·nt`; the padding rows and columns are never written.
#[allow(clippy::too_many_arguments)]
pub(crate) fn amx_gemm(
    _: Amx,
    c: &mut [f32],
    ap: &[u16],
    bp: &[u16],
    (m, n): (usize, usize),
    (mt, nt, kt): (usize, usize, usize),
    accumulate: bool,
) {
    assert!(
        mt.is_multiple_of(2) && nt.is_multiple_of(2),
        "amx: tile counts must be even"
    );
    assert_eq!(c.len(), m * n, "amx: C length");
    assert!(
        m <= mt * TILE_ROWS && n <= nt * TILE_ROWS,
        "amx: C exceeds its tiles"
    );
    assert_eq!(ap.len(), mt * kt * TILE_ELEMS, "amx: packed A length");
    assert_eq!(bp.len(), nt * kt * TILE_ELEMS, "amx: packed B length");
    #[cfg(target_arch = "x86_64")]
    x86::amx_gemm(c, ap, bp, (m, n), (mt, nt, kt), accumulate);
}

/// `C (+)= A·B` on the same packed operands as [`amx_gemm`], with `vdpbf16ps`; any tile
/// counts.
pub(crate) fn avx512_gemm(
    _: Avx512Bf16,
    c: &mut [f32],
    ap: &[u16],
    bp: &[u16],
    (m, n): (usize, usize),
    (mt, nt, kt): (usize, usize, usize),
    accumulate: bool,
) {
    assert_eq!(c.len(), m * n, "avx512 bf16: C length");
    assert!(
        m <= mt * TILE_ROWS && n <= nt * TILE_ROWS,
        "avx512 bf16: C exceeds its tiles"
    );
    assert_eq!(
        ap.len(),
        mt * kt * TILE_ELEMS,
        "avx512 bf16: packed A length"
    );
    assert_eq!(
        bp.len(),
        nt * kt * TILE_ELEMS,
        "avx512 bf16: packed B length"
    );
    #[cfg(target_arch = "x86_64")]
    // SAFETY: the token proves AVX-512F/BF16; the lengths were checked above.
    unsafe {
        x86::dp_gemm(c, ap, bp, (m, n), (mt, nt, kt), accumulate)
    };
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{pack, SimdRounding, TILE_BYTES_PER_ROW, TILE_ELEMS, TILE_ROWS};
    use crate::linalg::Transpose;

    /// # Safety
    /// AVX-512F, BW and BF16 present (the packer is safe code; the features let the
    /// rounding inline).
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    pub(super) unsafe fn pack_a(
        rd: SimdRounding,
        a: &[f32],
        ta: Transpose,
        dims: (usize, usize),
        kt: usize,
        out: &mut [u16],
    ) {
        pack::pack_a_with(rd, a, ta, dims, kt, out)
    }

    /// # Safety
    /// As [`pack_a`].
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    pub(super) unsafe fn pack_b(
        rd: SimdRounding,
        b: &[f32],
        tb: Transpose,
        dims: (usize, usize),
        kt: usize,
        out: &mut [u16],
    ) {
        pack::pack_b_with(rd, b, tb, dims, kt, out)
    }
    use std::arch::asm;
    use std::arch::x86_64::*;

    /// # Safety
    /// AVX-512F, BW and BF16 present.
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    pub(super) unsafe fn bf16_32(x: &[f32; 32]) -> [u16; 32] {
        // SAFETY: 32 floats readable at x, 16 at x + 16.
        let h = unsafe {
            _mm512_cvtne2ps_pbh(
                _mm512_loadu_ps(x.as_ptr().add(16)),
                _mm512_loadu_ps(x.as_ptr()),
            )
        };
        std::mem::transmute::<__m512bh, [u16; 32]>(h)
    }

    /// The 16 × 16 transpose of 32-bit elements (bf16 pairs): unpack 32-bit and 64-bit
    /// halves within 128-bit lanes, then two rounds of 128-bit lane shuffles.
    ///
    /// # Safety
    /// AVX-512F present.
    #[inline]
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn transpose_pairs(x: &[[u16; 32]; 16], out: &mut [u16; TILE_ELEMS]) {
        // SAFETY: each row is 64 bytes, `out` 16 × 64 bytes.
        unsafe {
            let r: [__m512i; 16] =
                std::array::from_fn(|i| _mm512_loadu_si512(x[i].as_ptr() as *const __m512i));
            let t: [__m512i; 16] = std::array::from_fn(|i| {
                let (a, b) = (r[i & !1], r[i | 1]);
                if i % 2 == 0 {
                    _mm512_unpacklo_epi32(a, b)
                } else {
                    _mm512_unpackhi_epi32(a, b)
                }
            });
            // u[4g + c] holds column c (and c + 4, c + 8, c + 12) of rows 4g..4g+4.
            let u: [__m512i; 16] = std::array::from_fn(|i| {
                let (g, c) = (i / 4, i % 4);
                let (a, b) = (t[4 * g + c / 2], t[4 * g + 2 + c / 2]);
                if c % 2 == 0 {
                    _mm512_unpacklo_epi64(a, b)
                } else {
                    _mm512_unpackhi_epi64(a, b)
                }
            });
            // v[c] / v[4 + c]: lanes {0, 2} / {1, 3} of rows 0–7; v[8 + …]: rows 8–15.
            let v: [__m512i; 16] = std::array::from_fn(|i| {
                let (half, odd, c) = (i / 8, (i / 4) % 2, i % 4);
                let (a, b) = (u[8 * half + c], u[8 * half + 4 + c]);
                if odd == 0 {
                    _mm512_shuffle_i32x4::<0x88>(a, b)
                } else {
                    _mm512_shuffle_i32x4::<0xdd>(a, b)
                }
            });
            for col in 0..16 {
                let (hi, c) = (col / 8, col % 8);
                let (a, b) = (v[c], v[8 + c]);
                let o = if hi == 0 {
                    _mm512_shuffle_i32x4::<0x88>(a, b)
                } else {
                    _mm512_shuffle_i32x4::<0xdd>(a, b)
                };
                _mm512_storeu_si512(out.as_mut_ptr().add(col * 32) as *mut __m512i, o);
            }
        }
    }

    /// # Safety
    /// AVX-512F, BW and BF16 present.
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    pub(super) unsafe fn bf16_pairs(lo: &[f32; 16], hi: &[f32; 16]) -> [u16; 32] {
        const IDX: [u16; 32] = {
            let mut idx = [0u16; 32];
            let mut i = 0;
            while i < 16 {
                idx[2 * i] = i as u16;
                idx[2 * i + 1] = 16 + i as u16;
                i += 1;
            }
            idx
        };
        // SAFETY: 16 floats readable at each of lo and hi; IDX holds 32 u16.
        unsafe {
            let h = _mm512_cvtne2ps_pbh(_mm512_loadu_ps(hi.as_ptr()), _mm512_loadu_ps(lo.as_ptr()));
            let idx = _mm512_loadu_si512(IDX.as_ptr() as *const __m512i);
            let v = _mm512_permutexvar_epi16(idx, std::mem::transmute::<__m512bh, __m512i>(h));
            std::mem::transmute::<__m512i, [u16; 32]>(v)
        }
    }

    /// The 64-byte tile configuration: palette 1, tiles 0–7 all 16 rows × 64 bytes.
    #[repr(C, align(64))]
    struct TileConfig([u8; 64]);

    impl TileConfig {
        fn uniform() -> Self {
            let mut cfg = [0u8; 64];
            cfg[0] = 1;
            for t in 0..8 {
                cfg[16 + 2 * t] = TILE_BYTES_PER_ROW as u8;
                cfg[48 + t] = TILE_ROWS as u8;
            }
            Self(cfg)
        }
    }

    /// Loads accumulator tile `t` from `ptr` (rows `stride` bytes apart).
    ///
    /// # Safety
    /// AMX usable, a tile configuration loaded, 16 rows × 64 bytes readable at `ptr`.
    unsafe fn load_acc(t: usize, ptr: *const f32, stride: usize) {
        // SAFETY: guaranteed by the caller.
        unsafe {
            match t {
                0 => {
                    asm!("tileloadd tmm0, [{p} + {s}*1]", p = in(reg) ptr, s = in(reg) stride, options(nostack, readonly))
                }
                1 => {
                    asm!("tileloadd tmm1, [{p} + {s}*1]", p = in(reg) ptr, s = in(reg) stride, options(nostack, readonly))
                }
                2 => {
                    asm!("tileloadd tmm2, [{p} + {s}*1]", p = in(reg) ptr, s = in(reg) stride, options(nostack, readonly))
                }
                _ => {
                    asm!("tileloadd tmm3, [{p} + {s}*1]", p = in(reg) ptr, s = in(reg) stride, options(nostack, readonly))
                }
            }
        }
    }

    /// Stores accumulator tile `t` to `ptr` (rows `stride` bytes apart).
    ///
    /// # Safety
    /// AMX usable, a tile configuration loaded, 16 rows × 64 bytes writable at `ptr`.
    unsafe fn store_acc(t: usize, ptr: *mut f32, stride: usize) {
        // SAFETY: guaranteed by the caller.
        unsafe {
            match t {
                0 => {
                    asm!("tilestored [{p} + {s}*1], tmm0", p = in(reg) ptr, s = in(reg) stride, options(nostack))
                }
                1 => {
                    asm!("tilestored [{p} + {s}*1], tmm1", p = in(reg) ptr, s = in(reg) stride, options(nostack))
                }
                2 => {
                    asm!("tilestored [{p} + {s}*1], tmm2", p = in(reg) ptr, s = in(reg) stride, options(nostack))
                }
                _ => {
                    asm!("tilestored [{p} + {s}*1], tmm3", p = in(reg) ptr, s = in(reg) stride, options(nostack))
                }
            }
        }
    }

    /// Zeroes accumulator tile `t`.
    ///
    /// # Safety
    /// AMX usable, a tile configuration loaded.
    unsafe fn zero_acc(t: usize) {
        // SAFETY: guaranteed by the caller.
        unsafe {
            match t {
                0 => asm!("tilezero tmm0", options(nomem, nostack)),
                1 => asm!("tilezero tmm1", options(nomem, nostack)),
                2 => asm!("tilezero tmm2", options(nomem, nostack)),
                _ => asm!("tilezero tmm3", options(nomem, nostack)),
            }
        }
    }

    /// See [`super::amx_gemm`]; the caller checked every length and holds the AMX token.
    pub(super) fn amx_gemm(
        c: &mut [f32],
        ap: &[u16],
        bp: &[u16],
        (m, n): (usize, usize),
        (mt, nt, kt): (usize, usize, usize),
        accumulate: bool,
    ) {
        let cfg = TileConfig::uniform();
        let row_bytes = TILE_BYTES_PER_ROW;
        let c_stride = n * 4;
        let mut edge = [[0f32; TILE_ROWS * TILE_ROWS]; 4];
        // SAFETY: the config is 64-byte aligned and valid (palette 1, 8 tiles of 16 × 64
        // bytes, within every AMX implementation's limits).
        unsafe { asm!("ldtilecfg [{}]", in(reg) cfg.0.as_ptr(), options(nostack, readonly)) };
        for ib in (0..mt).step_by(2) {
            for jb in (0..nt).step_by(2) {
                // Accumulator t covers row tile ib + t/2, column tile jb + t%2.
                let origin = |t: usize| ((ib + t / 2) * TILE_ROWS, (jb + t % 2) * TILE_ROWS);
                for (t, buf) in edge.iter_mut().enumerate() {
                    let (i0, j0) = origin(t);
                    let full = i0 + TILE_ROWS <= m && j0 + TILE_ROWS <= n;
                    if accumulate && full {
                        // SAFETY: rows i0..i0+16, columns j0..j0+16 lie inside C (`full`).
                        unsafe { load_acc(t, c.as_ptr().add(i0 * n + j0), c_stride) };
                    } else if accumulate && i0 < m && j0 < n {
                        buf.fill(0.0);
                        for r in 0..(m - i0).min(TILE_ROWS) {
                            let w = (n - j0).min(TILE_ROWS);
                            buf[r * TILE_ROWS..r * TILE_ROWS + w]
                                .copy_from_slice(&c[(i0 + r) * n + j0..][..w]);
                        }
                        // SAFETY: `buf` is one 16 × 16 f32 tile, rows 64 bytes apart.
                        unsafe { load_acc(t, buf.as_ptr(), row_bytes) };
                    } else {
                        // SAFETY: a configuration is loaded.
                        unsafe { zero_acc(t) };
                    }
                }
                for q in 0..kt {
                    let a0 = ap[(ib * kt + q) * TILE_ELEMS..][..TILE_ELEMS].as_ptr();
                    let a1 = ap[((ib + 1) * kt + q) * TILE_ELEMS..][..TILE_ELEMS].as_ptr();
                    let b0 = bp[(jb * kt + q) * TILE_ELEMS..][..TILE_ELEMS].as_ptr();
                    let b1 = bp[((jb + 1) * kt + q) * TILE_ELEMS..][..TILE_ELEMS].as_ptr();
                    // SAFETY: each pointer addresses one whole 1 KiB tile (the slicing above
                    // is bounds-checked); tiles 4–7 hold operands, 0–3 the accumulators.
                    unsafe {
                        asm!(
                            "tileloadd tmm4, [{a0} + {s}*1]",
                            "tileloadd tmm5, [{a1} + {s}*1]",
                            "tileloadd tmm6, [{b0} + {s}*1]",
                            "tileloadd tmm7, [{b1} + {s}*1]",
                            "tdpbf16ps tmm0, tmm4, tmm6",
                            "tdpbf16ps tmm1, tmm4, tmm7",
                            "tdpbf16ps tmm2, tmm5, tmm6",
                            "tdpbf16ps tmm3, tmm5, tmm7",
                            a0 = in(reg) a0, a1 = in(reg) a1, b0 = in(reg) b0, b1 = in(reg) b1,
                            s = in(reg) row_bytes,
                            options(nostack, readonly),
                        );
                    }
                }
                for (t, buf) in edge.iter_mut().enumerate() {
                    let (i0, j0) = origin(t);
                    if i0 >= m || j0 >= n {
                        continue;
                    }
                    if i0 + TILE_ROWS <= m && j0 + TILE_ROWS <= n {
                        // SAFETY: the tile lies inside C.
                        unsafe { store_acc(t, c.as_mut_ptr().add(i0 * n + j0), c_stride) };
                    } else {
                        // SAFETY: `buf` is one 16 × 16 f32 tile.
                        unsafe { store_acc(t, buf.as_mut_ptr(), row_bytes) };
                        let w = (n - j0).min(TILE_ROWS);
                        for r in 0..(m - i0).min(TILE_ROWS) {
                            c[(i0 + r) * n + j0..][..w]
                                .copy_from_slice(&buf[r * TILE_ROWS..r * TILE_ROWS + w]);
                        }
                    }
                }
            }
        }
        // SAFETY: releases the tile state this function configured.
        unsafe { asm!("tilerelease", options(nomem, nostack)) };
    }

    /// See [`super::avx512_gemm`].
    ///
    /// # Safety
    /// AVX-512F/BF16 present; the lengths checked by the caller.
    #[target_feature(enable = "avx512f,avx512bf16")]
    pub(super) unsafe fn dp_gemm(
        c: &mut [f32],
        ap: &[u16],
        bp: &[u16],
        (m, n): (usize, usize),
        (mt, nt, kt): (usize, usize, usize),
        accumulate: bool,
    ) {
        for it in 0..mt {
            let rows = m.saturating_sub(it * TILE_ROWS).min(TILE_ROWS);
            if rows == 0 {
                break;
            }
            for jt in 0..nt {
                let j0 = jt * TILE_ROWS;
                let cols = n.saturating_sub(j0).min(TILE_ROWS);
                if cols == 0 {
                    break;
                }
                let mask: __mmask16 = if cols == 16 {
                    0xffff
                } else {
                    (1u16 << cols) - 1
                };
                let mut acc = [_mm512_setzero_ps(); TILE_ROWS];
                if accumulate {
                    for (r, a) in acc.iter_mut().enumerate().take(rows) {
                        let p = c[(it * TILE_ROWS + r) * n + j0..][..cols].as_ptr();
                        // SAFETY: the mask covers only the `cols` elements of the slice.
                        *a = unsafe { _mm512_maskz_loadu_ps(mask, p) };
                    }
                }
                for q in 0..kt {
                    let at = ap[(it * kt + q) * TILE_ELEMS..][..TILE_ELEMS].as_ptr() as *const u32;
                    let bt = bp[(jt * kt + q) * TILE_ELEMS..][..TILE_ELEMS].as_ptr();
                    for pr in 0..TILE_ROWS {
                        // SAFETY: tile row `pr` is 32 u16 inside the 1 KiB tile `bt` points to.
                        let bv: __m512bh = unsafe {
                            std::mem::transmute::<__m512i, __m512bh>(_mm512_loadu_si512(
                                bt.add(pr * 32) as *const __m512i,
                            ))
                        };
                        for (r, a) in acc.iter_mut().enumerate() {
                            // SAFETY: pair `pr` of row `r` is u32 number r·16 + pr < 256 of
                            // the tile (read unaligned: the tile is only 2-byte aligned).
                            let pair = unsafe { at.add(r * 16 + pr).read_unaligned() };
                            let av = std::mem::transmute::<__m512i, __m512bh>(_mm512_set1_epi32(
                                pair as i32,
                            ));
                            *a = _mm512_dpbf16_ps(*a, av, bv);
                        }
                    }
                }
                for (r, a) in acc.iter().enumerate().take(rows) {
                    let p = c[(it * TILE_ROWS + r) * n + j0..][..cols].as_mut_ptr();
                    // SAFETY: the mask covers only the `cols` elements of the slice.
                    unsafe { _mm512_mask_storeu_ps(p, mask, *a) };
                }
            }
        }
    }
}
