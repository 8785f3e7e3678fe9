//! Denormal floats flushed to zero on the current thread.
//!
//! A float below `f32::MIN_POSITIVE` (≈ 1.2e-38) is *denormal*, and on x86-64 every
//! arithmetic instruction that reads or produces one takes a slow microcode path, about a
//! hundred times the normal cost. Training produces them in ordinary ways (softmax weights
//! of keys a query ignores, products of small gradients), and then the matrix products that
//! consume them slow down: a paper-size Preference Transformer step went from 0.14 s to
//! 0.22–0.26 s within its first dozen training steps on this project's CPU, back to 0.14 s
//! with flushing on. Flushing (the FTZ and DAZ bits of `MXCSR`, the default in several ML
//! frameworks) rounds such values to zero instead; results stay deterministic.
//!
//! The setting belongs to a thread: [`FlushDenormals`] sets it for a scope and restores the
//! previous one, [`flush_denormals`] sets it for good (e.g. in a rayon pool's
//! `start_handler`). On other architectures both do nothing.
#![allow(unsafe_code)]

/// FTZ (bit 15) and DAZ (bit 6) of `MXCSR`.
#[cfg(target_arch = "x86_64")]
const FTZ_DAZ: u32 = 0x8040;

#[cfg(target_arch = "x86_64")]
fn read() -> u32 {
    // SAFETY: reading MXCSR has no preconditions on x86-64 (SSE is part of the baseline).
    #[allow(deprecated)]
    unsafe {
        std::arch::x86_64::_mm_getcsr()
    }
}

#[cfg(target_arch = "x86_64")]
fn write(v: u32) {
    // SAFETY: `v` is a value read from MXCSR with at most the FTZ and DAZ bits changed,
    // both of which are defined on every x86-64 CPU; no exception masks are altered.
    #[allow(deprecated)]
    unsafe {
        std::arch::x86_64::_mm_setcsr(v)
    }
}

/// Flushes denormals to zero on the calling thread from now on.
pub fn flush_denormals() {
    #[cfg(target_arch = "x86_64")]
    write(read() | FTZ_DAZ);
}

/// Whether the calling thread flushes denormals to zero (always `false` off x86-64).
pub fn denormals_flushed() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        read() & FTZ_DAZ == FTZ_DAZ
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Flushes denormals to zero on the calling thread while it lives, then restores the
/// thread's previous setting.
#[derive(Debug)]
#[must_use = "flushing stops when the guard is dropped"]
pub struct FlushDenormals {
    #[cfg(target_arch = "x86_64")]
    previous: u32,
}

impl FlushDenormals {
    /// Starts flushing on the calling thread.
    pub fn new() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            let previous = read();
            write(previous | FTZ_DAZ);
            Self { previous }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            Self {}
        }
    }
}

impl Default for FlushDenormals {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for FlushDenormals {
    fn drop(&mut self) {
        #[cfg(target_arch = "x86_64")]
        write(self.previous);
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use std::hint::black_box;

    use super::*;

    /// `1e-30 · 1e-10`: denormal (≈ 1e-40) unless flushed.
    fn tiny_product() -> f32 {
        black_box(1e-30f32) * black_box(1e-10f32)
    }

    #[test]
    fn the_guard_flushes_while_it_lives_and_restores_after() {
        std::thread::spawn(|| {
            assert!(!denormals_flushed());
            assert!(tiny_product() > 0.0, "denormal results are kept by default");
            {
                let _flush = FlushDenormals::new();
                assert!(denormals_flushed());
                assert_eq!(tiny_product(), 0.0);
                // DAZ: a denormal input reads as zero.
                let denormal = black_box(f32::from_bits(1));
                assert_eq!(denormal * black_box(1e30f32), 0.0);
                // Normal arithmetic is untouched.
                assert_eq!(black_box(1.5f32) * black_box(2.0f32), 3.0);
            }
            assert!(!denormals_flushed());
            assert!(tiny_product() > 0.0);
            flush_denormals();
            assert_eq!(tiny_product(), 0.0);
        })
        .join()
        .expect("test thread");
    }
}
