//! A pure step's arithmetic over the flights of a batch, in SIMD lanes.
//!
//! A step is written once, as the text of one flight (`#[inline(always)]`,
//! branches as selects). A [`Kernel`] lays W flights out one array per
//! variable and runs that text over them in a loop; [`run`] calls the loop
//! compiled for the level's registers, so LLVM turns it into vector
//! instructions. Each flight is the same IEEE operations in the same order
//! as alone (Rust never contracts a multiply-add), so it is bit for bit what
//! it is alone, at every level.

use hoverguard_runtime::lanes::Lanes;

/// Flights a kernel carries at once: one AVX-512 vector, two AVX2, four SSE2.
pub const WIDTH: usize = 8;

/// The lanes of one step: inputs gathered, `run` over every lane, outputs
/// scattered by the caller.
pub trait Kernel {
    /// The step's text over every lane; `#[inline(always)]`, so that it is
    /// compiled into each level's copy of [`run`].
    fn run(&mut self);
}

/// Lanes made of one set of constants: a batch fills one only with flights
/// whose constants are equal (the same [`LanesOf::consts_id`]).
pub trait LanesOf: Kernel {
    /// A law, a PI, a detector: what the lanes take their constants from.
    type Consts;
    fn of(c: &Self::Consts) -> Self;
    /// Equal for equal constants.
    fn consts_id(c: &Self::Consts) -> u32;
}

/// Runs `k` at level `l` (one the CPU supports: `Lanes::supported`).
#[inline]
pub fn run<K: Kernel>(l: Lanes, k: &mut K) {
    match l {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: a level is set only when the CPU has it (`Lanes::parse`,
        // `Lanes::detect`, `Plant::set_lanes`); checked again here
        Lanes::Avx2 if l.supported() => unsafe { on_avx2(k) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above
        Lanes::Avx512 if l.supported() => unsafe { on_avx512(k) },
        // x86-64's baseline has SSE2
        _ => k.run(),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn on_avx2<K: Kernel>(k: &mut K) {
    k.run()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn on_avx512<K: Kernel>(k: &mut K) {
    k.run()
}

/// A number for each distinct list of words met in this process, equal
/// exactly when the words are: a batch checks that its flights share the
/// constants of a kernel with one compare a flight.
pub fn intern(words: &[u64]) -> u32 {
    use std::collections::HashMap;
    use std::sync::{Mutex, OnceLock};
    static IDS: OnceLock<Mutex<HashMap<Vec<u64>, u32>>> = OnceLock::new();
    let mut ids = IDS
        .get_or_init(Default::default)
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    let next = ids.len() as u32;
    *ids.entry(words.to_vec()).or_insert(next)
}

/// `f64::clamp` as two compare-and-selects (a lane mask each): the same
/// result for every input, NaN included (`x` itself), without its assert.
#[inline(always)]
pub fn clamp(x: f64, lo: f64, hi: f64) -> f64 {
    let x = if x < lo { lo } else { x };
    if x > hi {
        hi
    } else {
        x
    }
}

/// As `if m { a } else { b }`, for a mask held as a lane word.
#[inline(always)]
pub fn select(m: u64, a: f64, b: f64) -> f64 {
    if m != 0 {
        a
    } else {
        b
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clamp_is_f64_clamp_for_every_input() {
        let xs = [
            f64::NAN,
            -f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            0.0,
            -0.0,
            1.5,
            -1.5,
            0.2,
            -7.0,
            f64::MIN_POSITIVE / 2.0,
        ];
        for x in xs {
            for l in [0.0, 1.0, f64::INFINITY] {
                let (a, b) = (clamp(x, -l, l), x.clamp(-l, l));
                assert_eq!(a.to_bits(), b.to_bits(), "{x} in ±{l}: {a} against {b}");
            }
        }
        assert_eq!(select(1, 2.0, 3.0), 2.0);
        assert_eq!(select(0, 2.0, 3.0), 3.0);
    }
}
