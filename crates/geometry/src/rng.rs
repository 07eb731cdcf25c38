//! Reproducible random streams.
//!
//! Every random draw in isorl comes from the run's seed. Where a quantity is redrawn at each
//! gradient step (SIGReg's projection directions), the stream is derived from the pair
//! `(seed, step)` and a purpose tag, so that step `n` draws the same numbers whether the run
//! got there uninterrupted or after a resume, and two purposes never share a stream.

use rand::rngs::{StdRng, Xoshiro256PlusPlus};
use rand::SeedableRng;

/// SplitMix64 finaliser: a cheap, well-mixed bijection on `u64`.
pub fn mix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// A generator for one `(seed, step, purpose)` triple.
pub fn stream(seed: u64, step: u64, purpose: u64) -> StdRng {
    let key = mix64(mix64(mix64(seed) ^ step) ^ purpose);
    StdRng::seed_from_u64(key)
}

/// A fast generator (Xoshiro256++) for one `(seed, step, purpose)` triple, where thousands of
/// numbers are drawn per gradient step (SIGReg's directions: 4 096 normals a step at D = 256,
/// 54 µs from ChaCha12, 3× less from this).
pub fn fast_stream(seed: u64, step: u64, purpose: u64) -> Xoshiro256PlusPlus {
    let key = mix64(mix64(mix64(seed) ^ step) ^ purpose);
    Xoshiro256PlusPlus::seed_from_u64(key)
}

/// Purpose tags, one per kind of draw, so streams never collide.
pub mod purpose {
    /// SIGReg projection directions.
    pub const SIGREG_DIRECTIONS: u64 = 0x5167_5245_4744_4952;
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngExt;

    #[test]
    fn streams_repeat_for_the_same_key_and_differ_across_keys() {
        let a: Vec<u64> = (0..4).map(|_| stream(1, 7, 3).random()).collect();
        let mut s = stream(1, 7, 3);
        let b: Vec<u64> = (0..4).map(|_| s.random()).collect();
        assert_eq!(a[0], b[0]);
        let c: u64 = stream(1, 8, 3).random();
        let d: u64 = stream(2, 7, 3).random();
        let e: u64 = stream(1, 7, 4).random();
        assert!(c != b[0] && d != b[0] && e != b[0]);
    }
}
