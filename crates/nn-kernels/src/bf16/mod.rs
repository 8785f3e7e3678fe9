//! bf16 matrix products with fp32 accumulation: the CPU's matrix unit (AMX) where the CPU
//! and OS allow it, else AVX-512 BF16 dot products, else the fp32 path.
//!
//! A product in [`Precision::Bf16`] rounds both operands to bfloat16 (8 significant bits,
//! round to nearest even), multiplies exactly and accumulates in fp32. Parameters, their
//! gradients and the optimiser state stay fp32 ("fp32 master weights"): only the operands
//! of the three products of a layer (forward, ∂x, ∂W) are rounded, on the fly.
//!
//! The kernel path is chosen once per process ([`kernel_path`]) and can be forced lower
//! with the environment variable `PBRL_KERNELS` (`fp32`, `avx512-bf16`, `amx` or `auto`),
//! e.g. to run everything on a CPU without AMX. Same inputs, precision and kernel path give
//! bit-identical results; different paths differ in the order of fp32 additions.
//!
//! ## Error bound
//! With `u = 2⁻⁸` (bf16's unit roundoff) and `γ_k = k·2⁻²⁴ / (1 − k·2⁻²⁴)` (fp32 recursive
//! summation of `k` terms), an element `c = c₀ + Σ_p a_p·b_p` of a bf16 product satisfies
//!
//! `|ĉ − c| ≤ ((2u + u²)(1 + γ_{k+1}) + γ_{k+1}) · (|c₀| + Σ_p |a_p|·|b_p|) + (k+1)·2⁻¹²⁶`:
//! each rounded operand is `x(1 + δ)`, `|δ| ≤ u`, so each product is off by at most
//! `(2u + u²)|a_p b_p|` and is exact in fp32 (8 + 8 significant bits ≤ 24); the sum of `k + 1`
//! terms adds the summation error, and flushing a denormal partial sum to zero adds at most
//! 2⁻¹²⁶ per addition. [`bf16_error_bound`] returns the factor, the tests hold every kernel
//! to it.

mod hw;
mod pack;

use crate::linalg::{matmul, Transpose};
use serde::{Deserialize, Serialize};
use std::cell::RefCell;
use std::fmt;
use std::str::FromStr;
use std::sync::OnceLock;

/// Arithmetic of a learner's matrix products.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// fp32 operands and accumulation (the default; every kept result was computed so).
    #[default]
    Fp32,
    /// bf16 operands, fp32 accumulation, fp32 master weights.
    Bf16,
}

impl Precision {
    /// The name used in settings files, flags and result tables.
    pub fn name(self) -> &'static str {
        match self {
            Precision::Fp32 => "fp32",
            Precision::Bf16 => "bf16",
        }
    }

    /// Whether it is the default, fp32 (configs omit the field then, so files written
    /// before the setting existed read the same: `skip_serializing_if = "Precision::is_fp32"`).
    pub fn is_fp32(&self) -> bool {
        *self == Precision::Fp32
    }
}

impl fmt::Display for Precision {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Precision {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "fp32" => Ok(Precision::Fp32),
            "bf16" => Ok(Precision::Bf16),
            other => Err(format!(
                "unknown precision `{other}`: expected fp32 or bf16"
            )),
        }
    }
}

/// The hardware path bf16 products run on in this process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum KernelPath {
    /// AMX tiles (`tdpbf16ps`).
    Amx,
    /// AVX-512 BF16 dot products (`vdpbf16ps`).
    Avx512Bf16,
    /// No bf16 hardware (or forced off): bf16 requests run in fp32.
    Fp32,
}

impl KernelPath {
    /// The name `PBRL_KERNELS` accepts and the benches print.
    pub fn name(self) -> &'static str {
        match self {
            KernelPath::Amx => "amx",
            KernelPath::Avx512Bf16 => "avx512-bf16",
            KernelPath::Fp32 => "fp32",
        }
    }

    /// The arithmetic a product requested at `precision` actually gets on this path.
    pub fn effective(self, precision: Precision) -> Precision {
        match self {
            KernelPath::Fp32 => Precision::Fp32,
            _ => precision,
        }
    }
}

impl fmt::Display for KernelPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The environment variable that caps the kernel path.
pub const KERNELS_ENV: &str = "PBRL_KERNELS";

/// The highest path `PBRL_KERNELS` allows: `None` for unset or `auto`, an error naming the
/// accepted values otherwise.
pub fn kernel_cap(value: Option<&str>) -> Result<Option<KernelPath>, String> {
    match value.map(str::trim) {
        None | Some("") | Some("auto") => Ok(None),
        Some("amx") => Ok(Some(KernelPath::Amx)),
        Some("avx512-bf16") => Ok(Some(KernelPath::Avx512Bf16)),
        Some("fp32") => Ok(Some(KernelPath::Fp32)),
        Some(other) => Err(format!(
            "{KERNELS_ENV}={other}: expected auto, amx, avx512-bf16 or fp32"
        )),
    }
}

#[derive(Debug, Clone, Copy)]
struct Kernels {
    path: KernelPath,
    amx: Option<hw::Amx>,
    avx: Option<hw::Avx512Bf16>,
}

fn kernels() -> &'static Kernels {
    static KERNELS: OnceLock<Kernels> = OnceLock::new();
    KERNELS.get_or_init(|| {
        // An unreadable or unknown value caps nothing here; the CLI rejects it up front.
        let cap = kernel_cap(std::env::var(KERNELS_ENV).ok().as_deref())
            .ok()
            .flatten();
        let allow_amx = cap.is_none() || cap == Some(KernelPath::Amx);
        let allow_avx = allow_amx || cap == Some(KernelPath::Avx512Bf16);
        let avx = hw::Avx512Bf16::detect().filter(|_| allow_avx);
        let amx = if allow_amx { hw::Amx::detect() } else { None };
        let path = match (amx, avx) {
            (Some(_), _) => KernelPath::Amx,
            (None, Some(_)) => KernelPath::Avx512Bf16,
            (None, None) => KernelPath::Fp32,
        };
        Kernels { path, amx, avx }
    })
}

/// The bf16 kernel path of this thread: the process's (detected once; see the module
/// docs) unless [`with_kernel_path`] forces another.
pub fn kernel_path() -> KernelPath {
    FORCED.with(|f| f.get()).unwrap_or(kernels().path)
}

/// `ε(k)` of the module docs' bound: `|ĉ − c| ≤ ε(k)·(|c₀| + Σ_p |a_p||b_p|) + (k+1)·2⁻¹²⁶`
/// for a bf16 product of inner dimension `k`.
pub fn bf16_error_bound(k: usize) -> f64 {
    let u = 2f64.powi(-8);
    let t = (k + 1) as f64 * 2f64.powi(-24);
    let gamma = t / (1.0 - t);
    (2.0 * u + u * u) * (1.0 + gamma) + gamma
}

/// `x` rounded to bf16 and back (the value a bf16 product sees).
pub fn round_to_bf16(x: f32) -> f32 {
    f32::from_bits(u32::from(hw::bf16_bits(x)) << 16)
}

/// Products with a dimension below this run in fp32 on every path: the bf16 kernels pad
/// each dimension to whole tiles (rows and columns to 32, depth to 32), so a product with a
/// dimension of, say, 1 (a network's scalar output layer) would do up to 32× the work, and
/// its fp32 product is both faster and exact to fp32.
pub const MIN_BF16_DIM: usize = 16;

#[derive(Default)]
struct Scratch {
    a: Vec<u16>,
    b: Vec<u16>,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

/// [`matmul`] at `precision`: `C (+)= op(A)·op(B)`, shapes and transposition as there.
/// `Precision::Fp32`, a process on the fp32 kernel path, or a product with a dimension
/// below [`MIN_BF16_DIM`] is exactly [`matmul`].
///
/// # Panics
/// When a slice length does not match its shape; a programming error, never user input.
#[allow(clippy::too_many_arguments)]
pub fn matmul_precision(
    precision: Precision,
    c: &mut [f32],
    a: &[f32],
    ta: Transpose,
    b: &[f32],
    tb: Transpose,
    m: usize,
    k: usize,
    n: usize,
    accumulate: bool,
) {
    let ks = kernels();
    let path = kernel_path();
    if precision == Precision::Fp32 || path == KernelPath::Fp32 || m.min(k).min(n) < MIN_BF16_DIM {
        matmul(c, a, ta, b, tb, m, k, n, accumulate);
        return;
    }
    assert_eq!(c.len(), m * n, "matmul: C must be {m}x{n}");
    assert_eq!(a.len(), m * k, "matmul: A must hold {m}x{k}");
    assert_eq!(b.len(), k * n, "matmul: B must hold {k}x{n}");
    let (mt, nt, kt) = pack::tile_counts(m, k, n);
    SCRATCH.with(|s| {
        let s = &mut *s.borrow_mut();
        pack::pack_a(a, ta, (m, k), (mt, kt), &mut s.a, ks.avx);
        pack::pack_b(b, tb, (k, n), (nt, kt), &mut s.b, ks.avx);
        match (path, ks.amx, ks.avx) {
            (KernelPath::Amx, Some(amx), _) => {
                hw::amx_gemm(amx, c, &s.a, &s.b, (m, n), (mt, nt, kt), accumulate)
            }
            (_, _, Some(avx)) => {
                hw::avx512_gemm(avx, c, &s.a, &s.b, (m, n), (mt, nt, kt), accumulate)
            }
            // Unreachable: a path other than fp32 is only ever chosen (or forced) when its
            // token exists, and AMX is only detected on CPUs that have AVX-512 BF16; fall
            // back to fp32 rather than panic.
            _ => matmul(c, a, ta, b, tb, m, k, n, accumulate),
        }
    });
}

/// Runs `f` with the bf16 products of this thread forced onto `path` where the CPU has it
/// (for the tests and benches that compare paths in one process); returns `None` when the
/// CPU lacks `path`.
pub fn with_kernel_path<R>(path: KernelPath, f: impl FnOnce() -> R) -> Option<R> {
    let ks = kernels();
    let available = match path {
        KernelPath::Amx => ks.amx.is_some(),
        KernelPath::Avx512Bf16 => ks.avx.is_some(),
        KernelPath::Fp32 => true,
    };
    if !available {
        return None;
    }
    FORCED.with(|forced| {
        let previous = forced.replace(Some(path));
        let out = f();
        forced.set(previous);
        Some(out)
    })
}

thread_local! {
    static FORCED: std::cell::Cell<Option<KernelPath>> = const { std::cell::Cell::new(None) };
}

#[cfg(test)]
mod tests;
