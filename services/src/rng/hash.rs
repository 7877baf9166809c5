//! The small hashes and generators: SplitMix64's mix for draws that depend
//! on their key alone, and a xorshift for tests' random inputs.

/// SplitMix64's finalizer (Stafford's mix 13): a bijection of u64 whose
/// outputs pass as independent for distinct inputs.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// One SplitMix64 output for the state `x`.
#[inline]
pub fn splitmix64(x: u64) -> u64 {
    mix64(x.wrapping_add(0x9E37_79B9_7F4A_7C15))
}

/// The top 53 bits of `z` as a uniform in [0, 1).
#[inline]
pub fn unit_f64(z: u64) -> f64 {
    (z >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// A uniform draw in [0, 1) from (seed, fault, key, lane) alone: the
/// transport faults' and the chaos schedule's, which need no state.
pub fn draw(seed: u64, fault: u64, key: u64, lane: u64) -> f64 {
    unit_f64(mix64(
        seed ^ fault.wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ key.wrapping_mul(0xBF58_476D_1CE4_E5B9)
            ^ lane.wrapping_mul(0x94D0_49BB_1331_11EB),
    ))
}

/// Marsaglia's xorshift64 (13, 7, 17): cheap random inputs for tests. A
/// zero state stays zero.
#[derive(Clone, Debug)]
pub struct XorShift64(pub u64);

impl XorShift64 {
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        self.0 = x;
        x
    }

    /// A uniform in [0, 1) from the top 53 bits.
    pub fn next_f64(&mut self) -> f64 {
        unit_f64(self.next_u64())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitmix64_gives_the_reference_sequence() {
        // SplitMix64 seeded 0 (Vigna's splitmix64.c): its first outputs
        let mut s = 0u64;
        let mut next = || {
            let z = splitmix64(s);
            s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
            z
        };
        assert_eq!(next(), 0xE220_A839_7B1D_CDAF);
        assert_eq!(next(), 0x6E78_9E6A_A1B9_65F4);
        assert_eq!(next(), 0x06C4_5D18_8009_454F);
    }

    #[test]
    fn xorshift_gives_marsaglia_s_sequence_and_draws_in_the_unit_interval() {
        let mut x = XorShift64(1);
        assert_eq!(x.next_u64(), 1082269761);
        let mut y = XorShift64(88172645463325252);
        assert_eq!(y.next_u64(), 8748534153485358512);
        assert!((0..10_000).all(|_| (0.0..1.0).contains(&y.next_f64())));
        let d: Vec<f64> = (0..4).map(|k| draw(7, 3, k, 0)).collect();
        assert!(d.iter().all(|u| (0.0..1.0).contains(u)));
        assert_eq!(draw(7, 3, 2, 0), d[2], "a draw depends on its key alone");
    }
}
