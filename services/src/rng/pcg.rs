//! PCG-64 (XSL-RR 128/64), the generator of `rand_pcg::Pcg64`, with its state
//! in the open so that a node's snapshot can hold it. Its streams equal
//! rand_pcg's draw for draw (tested), so no figure moves.

use rand_core::{impls, RngCore, SeedableRng};

const MULTIPLIER: u128 = 0x2360_ED05_1FC6_5DA4_4385_DF64_9FCC_F645;

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Pcg64 {
    state: u128,
    increment: u128,
}

impl Pcg64 {
    fn from_state_incr(state: u128, increment: u128) -> Self {
        let mut p = Self { state, increment };
        p.state = p.state.wrapping_add(p.increment);
        p.step();
        p
    }

    #[inline]
    fn step(&mut self) {
        self.state = self
            .state
            .wrapping_mul(MULTIPLIER)
            .wrapping_add(self.increment);
    }

    /// The generator as four words: state then increment, low word first.
    pub fn words(&self) -> [u64; 4] {
        [
            self.state as u64,
            (self.state >> 64) as u64,
            self.increment as u64,
            (self.increment >> 64) as u64,
        ]
    }

    pub fn from_words(w: [u64; 4]) -> Self {
        Self {
            state: w[0] as u128 | (w[1] as u128) << 64,
            increment: w[2] as u128 | (w[3] as u128) << 64,
        }
    }
}

impl SeedableRng for Pcg64 {
    type Seed = [u8; 32];

    fn from_seed(seed: Self::Seed) -> Self {
        let w = |i: usize| u64::from_le_bytes(seed[8 * i..8 * i + 8].try_into().expect("8 bytes"));
        let state = w(0) as u128 | (w(1) as u128) << 64;
        let incr = w(2) as u128 | (w(3) as u128) << 64;
        Self::from_state_incr(state, incr | 1)
    }
}

impl RngCore for Pcg64 {
    #[inline]
    fn next_u32(&mut self) -> u32 {
        self.next_u64() as u32
    }

    #[inline]
    fn next_u64(&mut self) -> u64 {
        self.step();
        // XSL-RR output
        let s = self.state;
        let rot = (s >> 122) as u32;
        let xsl = ((s >> 64) as u64) ^ (s as u64);
        xsl.rotate_right(rot)
    }

    fn fill_bytes(&mut self, dest: &mut [u8]) {
        impls::fill_bytes_via_next(self, dest)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn draws_equal_rand_pcg() {
        for seed in [0u64, 1, 7, u64::MAX, 0x9E37_79B9_7F4A_7C15] {
            let mut s = [0u8; 32];
            s[..8].copy_from_slice(&seed.to_le_bytes());
            s[16..24].copy_from_slice(&seed.rotate_left(17).to_le_bytes());
            let mut ours = Pcg64::from_seed(s);
            let mut theirs = rand_pcg::Pcg64::from_seed(s);
            let n = Normal::<f64>::new(0.0, 1.0).unwrap();
            for _ in 0..1000 {
                assert_eq!(ours.next_u64(), theirs.next_u64());
                assert_eq!(
                    n.sample(&mut ours).to_bits(),
                    n.sample(&mut theirs).to_bits()
                );
            }
            let mut a = Pcg64::seed_from_u64(seed);
            let mut b = rand_pcg::Pcg64::seed_from_u64(seed);
            assert_eq!(a.next_u64(), b.next_u64());
        }
    }

    #[test]
    fn words_round_trip() {
        let mut g = Pcg64::seed_from_u64(3);
        g.next_u64();
        let mut h = Pcg64::from_words(g.words());
        assert_eq!(g.next_u64(), h.next_u64());
    }
}
