//! Random streams. A run has one `u64` seed; every stream (environment, exploration,
//! initialisation, sampling) is derived from it by name, so adding a stream never shifts
//! another and the same seed always gives the same numbers.

use rand::SeedableRng;

/// The generator used everywhere: PCG-64 (MCG variant), small, fast and serialisable.
pub type Rng = rand_pcg::Pcg64Mcg;

/// SplitMix64's finaliser: a bijective 64-bit mix.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A 64-bit seed derived from a run seed and a stream name (FNV-1a of the name, then mixed).
pub fn derive_seed(seed: u64, stream: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in stream.bytes() {
        h = (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3);
    }
    mix(mix(seed) ^ h)
}

/// The generator for stream `stream` of the run seeded with `seed`.
pub fn stream(seed: u64, stream: &str) -> Rng {
    Rng::seed_from_u64(derive_seed(seed, stream))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng as _;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: u64 = stream(7, "env").random();
        let b: u64 = stream(7, "env").random();
        let c: u64 = stream(7, "agent").random();
        let d: u64 = stream(8, "env").random();
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_ne!(a, d);
    }
}
