//! Branch-free pieces of a pure step's arithmetic, and the ids by which a
//! batch of plants checks that its flights share constants.
//!
//! The laws' and the detector's texts use [`clamp`] and [`select`] (a
//! compare and a select each) in place of branches: the same result for
//! every input, NaN included. Those texts once ran in SIMD lanes too; the
//! gathers around them cost more instructions than the lanes saved
//! (1002 against 971 a flight-tick, `docs/campaigns.md`), so they run per
//! flight.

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
