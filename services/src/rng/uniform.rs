//! The two uniform generators behind every random fault: the Simulink-exact
//! one of REFERENCE-MODEL.md and PCG-64, for campaigns.

use super::pcg::Pcg64;
use rand_core::{RngCore, SeedableRng};
use serde::{Deserialize, Serialize};

/// Which uniform generator drives random faults.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum RngKind {
    /// Simulink's Uniform Random Number block (Park–Miller minimal standard).
    #[default]
    Simulink,
    /// PCG-64, for Monte-Carlo campaigns.
    Pcg,
}

/// Park–Miller "minimal standard" generator, x ← 16807·x mod (2³¹ − 1),
/// seeded as Simulink's Uniform Random Number block seeds it.
#[derive(Clone, Debug)]
pub struct SimulinkUniform {
    x: u32,
}

const PM_A: i64 = 16807;
const PM_M: i64 = 2_147_483_647;
const PM_Q: i64 = 127_773;
const PM_R: i64 = 2836;

impl SimulinkUniform {
    pub fn new(seed: u32) -> Self {
        let s = seed;
        let a = s >> 16;
        let b = s & 0x8000;
        let mut x = ((s.wrapping_sub(a << 16)).wrapping_add(b) << 16)
            .wrapping_add(b)
            .wrapping_add(a);
        if x < 1 {
            x = 1_144_108_930;
        }
        x = x.min(2_147_483_646);
        Self { x }
    }

    pub fn state(&self) -> u32 {
        self.x
    }

    /// Restores a state that [`SimulinkUniform::state`] gave.
    pub fn set_state(&mut self, x: u32) {
        self.x = x;
    }

    /// One step by Schrage's method, which never overflows 32 bits.
    pub fn step_schrage(x: u32) -> u32 {
        let x = x as i64;
        let hi = x / PM_Q;
        let lo = x % PM_Q;
        let mut t = PM_A * lo - PM_R * hi;
        if t < 0 {
            t += PM_M;
        }
        t as u32
    }

    /// A draw in (0, 1), taken after the step.
    pub fn next_f64(&mut self) -> f64 {
        self.x = Self::step_schrage(self.x);
        self.x as f64 * 4.656_612_875_245_797e-10
    }
}

/// A uniform source of either kind.
#[derive(Clone, Debug)]
pub enum Uniform {
    Simulink(SimulinkUniform),
    Pcg(Pcg64),
}

impl Uniform {
    /// `stream` separates independent consumers of one seed.
    pub fn new(kind: RngKind, seed: u64, stream: u64) -> Self {
        match kind {
            RngKind::Simulink => Uniform::Simulink(SimulinkUniform::new(
                (seed as u32).wrapping_add(stream as u32),
            )),
            RngKind::Pcg => Uniform::Pcg(pcg(seed, stream)),
        }
    }

    pub fn next_f64(&mut self) -> f64 {
        match self {
            Uniform::Simulink(g) => g.next_f64(),
            Uniform::Pcg(g) => (g.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64),
        }
    }
}

/// A PCG-64 stream for (seed, stream).
pub fn pcg(seed: u64, stream: u64) -> Pcg64 {
    let mut s = [0u8; 32];
    s[..8].copy_from_slice(&seed.to_le_bytes());
    s[16..24].copy_from_slice(&stream.wrapping_mul(0x9E37_79B9_7F4A_7C15).to_le_bytes());
    Pcg64::from_seed(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn simulink_seed_zero_first_draws() {
        let mut g = SimulinkUniform::new(0);
        assert_eq!(g.state(), 1_144_108_930);
        assert_eq!(g.next_f64(), 0.21895918632809036);
        assert_eq!(g.next_f64(), 0.04704461621448613);
        assert_eq!(g.next_f64(), 0.678864716868319);
        assert_eq!(SimulinkUniform::new(1).next_f64(), 0.5129089357857168);
    }

    #[test]
    fn schrage_equals_plain_64_bit_arithmetic() {
        let mut x = SimulinkUniform::new(12345).state();
        for _ in 0..100_000 {
            let plain = ((x as u64 * 16807) % 2_147_483_647) as u32;
            let s = SimulinkUniform::step_schrage(x);
            assert_eq!(s, plain);
            x = s;
        }
        for x in [1u32, 2, 127_773, 127_774, 2_147_483_646] {
            assert_eq!(
                SimulinkUniform::step_schrage(x) as u64,
                (x as u64 * 16807) % 2_147_483_647
            );
        }
    }

    #[test]
    fn pcg_is_seeded_and_distinct() {
        let a: Vec<f64> = {
            let mut u = Uniform::new(RngKind::Pcg, 3, 0);
            (0..5).map(|_| u.next_f64()).collect()
        };
        let b: Vec<f64> = {
            let mut u = Uniform::new(RngKind::Pcg, 3, 0);
            (0..5).map(|_| u.next_f64()).collect()
        };
        let c: Vec<f64> = {
            let mut u = Uniform::new(RngKind::Pcg, 4, 0);
            (0..5).map(|_| u.next_f64()).collect()
        };
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert!(a.iter().all(|x| (0.0..1.0).contains(x)));
    }
}
