//! Reproducible random streams.
//!
//! Every random draw in isorl comes from the run's seed. Where a quantity is redrawn at each
//! gradient step (SIGReg's projection directions), the stream is derived from the pair
//! `(seed, step)` and a purpose tag, so that step `n` draws the same numbers whether the run
//! got there uninterrupted or after a resume, and two purposes never share a stream.
//!
//! Both generators are named algorithms (ChaCha12 and Xoshiro256++), never `StdRng`, which
//! rand documents as free to change between versions: a checkpoint written today must
//! resume to the same numbers after a dependency update. A golden-value test pins them.

use rand::rngs::{ChaCha12Rng, Xoshiro256PlusPlus};
use rand::SeedableRng;

/// SplitMix64 finaliser: a cheap, well-mixed bijection on `u64`.
pub fn mix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// A generator for one `(seed, step, purpose)` triple.
pub fn stream(seed: u64, step: u64, purpose: u64) -> ChaCha12Rng {
    let key = mix64(mix64(mix64(seed) ^ step) ^ purpose);
    ChaCha12Rng::seed_from_u64(key)
}

/// A fast generator (Xoshiro256++) for one `(seed, step, purpose)` triple, where thousands of
/// numbers are drawn per gradient step (SIGReg's directions: 4 096 normals a step at D = 256,
/// where ChaCha12 is about 3× slower).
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

    /// The first outputs of both streams, recorded from this code: a dependency update
    /// that changes either generator (or its seeding) fails here instead of silently
    /// breaking exact resume of old checkpoints.
    #[test]
    fn streams_keep_their_golden_values() {
        let slow: Vec<u64> = {
            let mut s = stream(1, 2, 3);
            (0..3).map(|_| s.random()).collect()
        };
        let fast: Vec<u64> = {
            let mut s = fast_stream(1, 2, 3);
            (0..3).map(|_| s.random()).collect()
        };
        assert_eq!(slow, GOLDEN_STREAM);
        assert_eq!(fast, GOLDEN_FAST_STREAM);
    }

    const GOLDEN_STREAM: [u64; 3] = [
        14_575_963_436_943_940_302,
        134_857_971_185_206_486,
        4_197_857_015_776_319_198,
    ];
    const GOLDEN_FAST_STREAM: [u64; 3] = [
        5_298_041_080_994_355_231,
        17_864_264_540_299_904_093,
        12_163_302_920_390_429_877,
    ];
}
