//! Seed derivation, the one home for every crate: each sub-run of an experiment (a worker,
//! an episode, an agent, a query round) gets its own stream from the run's seed, so results
//! depend on the seed alone, never on thread scheduling.
//!
//! Two derivations exist, and both are kept because kept datasets and results were produced
//! with them (changing either changes every number downstream):
//! - [`derive()`]: a well-mixed seed of sub-run `index` (two SplitMix64 finalisers);
//! - [`keyed`]: `seed ^ index · gamma`, a cheap key for a seeded generator that mixes its
//!   seed itself (`StdRng::seed_from_u64`, SplitMix64), with the odd `gamma` naming the stream
//!   family ([`GOLDEN_GAMMA`] for episodes and query rounds, [`DERIVE_GAMMA`] for agents).

/// SplitMix64's increment, 2⁶⁴/φ rounded to odd.
pub const GOLDEN_GAMMA: u64 = 0x9e37_79b9_7f4a_7c15;

/// The odd multiplier that separates the indices of [`derive()`].
pub const DERIVE_GAMMA: u64 = 0xd605_bbb5_8c8a_bbd9;

/// SplitMix64's output for state `z`: a well-mixed 64-bit function of its input.
pub fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(GOLDEN_GAMMA);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The seed of sub-run `index` of a run seeded `seed`.
pub fn derive(seed: u64, index: u64) -> u64 {
    mix(mix(seed) ^ index.wrapping_mul(DERIVE_GAMMA))
}

/// `seed ^ index · gamma`: the key of stream `index` of family `gamma` for a generator that
/// mixes its seed itself. A constant salt is `keyed(seed, 1, SALT)`.
pub fn keyed(seed: u64, index: u64, gamma: u64) -> u64 {
    seed ^ index.wrapping_mul(gamma)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn derivations_are_the_published_constants() {
        // SplitMix64 from state 0 yields 0xe220a8397b1dcdaf (Vigna's reference output).
        assert_eq!(mix(0), 0xe220_a839_7b1d_cdaf);
        assert_ne!(derive(7, 0), derive(7, 1));
        assert_ne!(derive(7, 0), derive(8, 0));
        assert_eq!(keyed(5, 0, GOLDEN_GAMMA), 5);
        assert_eq!(keyed(5, 2, 3), 5 ^ 6);
    }
}
