//! Seed derivation shared by every service: one mixer, so that the seed of
//! an episode, a house, a minibatch order or a fuzz input is derived the
//! same way everywhere, and runs reproduce from their configured seeds.

/// SplitMix64's finaliser (Steele, Lea and Flood, 2014): a bijective,
/// well-mixed map of 64-bit words, so distinct inputs give distinct seeds.
/// Combine values by mixing in turn: `splitmix64(splitmix64(a) ^ b)`.
#[inline]
pub fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::splitmix64;

    /// The reference generator's first outputs from state 0 (each output is
    /// the finaliser of the state advanced by the golden gamma once more).
    #[test]
    fn matches_the_reference_sequence() {
        let gamma = 0x9e37_79b9_7f4a_7c15u64;
        let outputs: Vec<u64> = (0..3u64)
            .map(|i| splitmix64(i.wrapping_mul(gamma)))
            .collect();
        assert_eq!(
            outputs,
            vec![
                0xe220_a839_7b1d_cdaf,
                0x6e78_9e6a_a1b9_65f4,
                0x06c4_5d18_8009_454f
            ]
        );
    }
}
