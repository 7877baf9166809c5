//! An exact sum of f64 values: a fixed-point integer over every bit a
//! finite f64 can have, so that adding in any order, or merging partial
//! sums from any sharding, gives the same sum, and its value is the exact
//! sum rounded once (to nearest, ties to even).

use serde::{Deserialize, Serialize};

/// Bits per limb; a limb holds them plus room for deferred carries.
const BITS: u32 = 32;
/// Bit 0 weighs 2^-1074 (the least subnormal); the largest finite f64
/// reaches bit 2098; 67 limbs leave 46 bits above for carries and sign.
const LIMBS: usize = 67;
/// Additions between carry propagations: each adds < 2^32 to a limb, so an
/// i64 limb cannot overflow before 2^31 of them.
const DEFER: u32 = 1 << 30;

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ExactSum {
    limbs: [i64; LIMBS],
    pending: u32,
    nan: u64,
    pos_inf: u64,
    neg_inf: u64,
}

impl Default for ExactSum {
    fn default() -> Self {
        Self {
            limbs: [0; LIMBS],
            pending: 0,
            nan: 0,
            pos_inf: 0,
            neg_inf: 0,
        }
    }
}

impl ExactSum {
    pub fn add(&mut self, x: f64) {
        if !x.is_finite() {
            if x.is_nan() {
                self.nan += 1;
            } else if x > 0.0 {
                self.pos_inf += 1;
            } else {
                self.neg_inf += 1;
            }
            return;
        }
        let bits = x.to_bits();
        let exp = ((bits >> 52) & 0x7ff) as u32;
        let frac = bits & ((1u64 << 52) - 1);
        // x = m · 2^(shift - 1074)
        let (m, shift) = if exp == 0 {
            (frac, 0)
        } else {
            (frac | (1u64 << 52), exp - 1)
        };
        if m == 0 {
            return;
        }
        let (limb, off) = ((shift / BITS) as usize, shift % BITS);
        let wide = (m as u128) << off;
        let neg = bits >> 63 == 1;
        for k in 0..3 {
            let part = ((wide >> (BITS * k)) & 0xffff_ffff) as i64;
            if part != 0 {
                self.limbs[limb + k as usize] += if neg { -part } else { part };
            }
        }
        self.pending += 1;
        if self.pending >= DEFER {
            self.carry();
        }
    }

    /// x² exactly, as its rounded product and the product's error.
    pub fn add_square(&mut self, x: f64) {
        let hi = x * x;
        self.add(hi);
        if hi.is_finite() {
            self.add(x.mul_add(x, -hi));
        }
    }

    pub fn merge(&mut self, o: &ExactSum) {
        self.carry();
        let mut o = o.clone();
        o.carry();
        for (a, b) in self.limbs.iter_mut().zip(o.limbs) {
            *a += b;
        }
        self.pending = 1;
        self.carry();
        self.nan += o.nan;
        self.pos_inf += o.pos_inf;
        self.neg_inf += o.neg_inf;
    }

    /// Every limb but the top one into [0, 2^32); the top one keeps the sign.
    fn carry(&mut self) {
        if self.pending == 0 {
            return;
        }
        for i in 0..LIMBS - 1 {
            let c = self.limbs[i] >> BITS;
            self.limbs[i] -= c << BITS;
            self.limbs[i + 1] += c;
        }
        self.pending = 0;
    }

    /// The exact sum, rounded once to the nearest f64 (ties to even); NaN
    /// for a NaN or for +∞ and −∞ both added, ±∞ for either alone or past
    /// the largest finite f64, as IEEE addition gives.
    pub fn value(&self) -> f64 {
        if self.nan > 0 || (self.pos_inf > 0 && self.neg_inf > 0) {
            return f64::NAN;
        }
        if self.pos_inf > 0 {
            return f64::INFINITY;
        }
        if self.neg_inf > 0 {
            return f64::NEG_INFINITY;
        }
        let mut s = self.clone();
        s.carry();
        let neg = s.limbs[LIMBS - 1] < 0;
        let mut mag = [0u64; LIMBS];
        // two's complement across the limbs for a negative sum
        let mut borrow = 1u64;
        for (i, m) in mag.iter_mut().enumerate() {
            let l = s.limbs[i] as u64 & 0xffff_ffff;
            *m = if neg {
                let v = (!l & 0xffff_ffff) + borrow;
                borrow = v >> BITS;
                v & 0xffff_ffff
            } else {
                l
            };
        }
        let Some(top) = mag.iter().rposition(|&m| m != 0) else {
            return 0.0;
        };
        // bit length of the magnitude, in units of 2^-1074
        let len = top as u32 * BITS + (64 - mag[top].leading_zeros());
        let bit = |i: u32| (mag[(i / BITS) as usize] >> (i % BITS)) & 1;
        let v = if len <= 64 {
            // below 2^-1010: one conversion rounds; the scaling is exact
            let t = (0..len).fold(0u64, |t, i| t | (bit(i) << i));
            t as f64 * f64::from_bits(1)
        } else {
            let low = len - 64;
            let mut t = (0..64).fold(0u64, |t, i| t | (bit(low + i) << i));
            // sticky: any bit below the 64 kept decides a tie
            if (0..low).any(|i| bit(i) == 1) {
                t |= 1;
            }
            // t · 2^(low - 1074), scaled in exact steps
            let mut v = t as f64;
            let mut k = low as i32 - 1074;
            while k != 0 {
                let step = k.clamp(-1000, 1000);
                v *= f64::from_bits(((step + 1023) as u64) << 52);
                k -= step;
            }
            v
        };
        if neg {
            -v
        } else {
            v
        }
    }
}

/// As JSON: the non-zero limbs, carried, by index, and the non-finite counts.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Wire {
    limbs: Vec<(usize, i64)>,
    nan: u64,
    pos_inf: u64,
    neg_inf: u64,
}

impl Serialize for ExactSum {
    fn serialize<S: serde::Serializer>(&self, ser: S) -> Result<S::Ok, S::Error> {
        let mut s = self.clone();
        s.carry();
        Wire {
            limbs: s
                .limbs
                .iter()
                .enumerate()
                .filter(|(_, &l)| l != 0)
                .map(|(i, &l)| (i, l))
                .collect(),
            nan: s.nan,
            pos_inf: s.pos_inf,
            neg_inf: s.neg_inf,
        }
        .serialize(ser)
    }
}

impl<'de> Deserialize<'de> for ExactSum {
    fn deserialize<D: serde::Deserializer<'de>>(de: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        let w = Wire::deserialize(de)?;
        let mut s = ExactSum {
            nan: w.nan,
            pos_inf: w.pos_inf,
            neg_inf: w.neg_inf,
            ..Default::default()
        };
        for (i, l) in w.limbs {
            let top = i == LIMBS - 1;
            if i >= LIMBS || (!top && !(0..1i64 << BITS).contains(&l)) {
                return Err(D::Error::custom(format!(
                    "limb {i} = {l}: not a carried exact sum (limbs 0..{} in [0, 2^32))",
                    LIMBS - 1
                )));
            }
            s.limbs[i] = l;
        }
        Ok(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sum(xs: &[f64]) -> f64 {
        let mut s = ExactSum::default();
        xs.iter().for_each(|&x| s.add(x));
        s.value()
    }

    fn xorshift(seed: u64) -> impl FnMut() -> u64 {
        let mut g = hoverguard_services::rng::XorShift64(seed | 1);
        move || g.next_u64()
    }

    /// Multiples of 2^-e with |n| < 2^60: their exact sum is an i128 times
    /// 2^-e, which `as f64` rounds to nearest, ties to even.
    #[test]
    fn equals_an_exact_integer_sum_rounded_once() {
        let mut r = xorshift(7);
        for case in 0..400 {
            let e: i32 = [0, 40, 600, 1074][case % 4];
            let len = 1 + (r() % 300) as usize;
            let span = 1 + (r() % 60) as u32;
            let ns: Vec<i64> = (0..len)
                .map(|_| {
                    let n = (r() >> (64 - span)) as i64;
                    if r() & 1 == 1 {
                        -n
                    } else {
                        n
                    }
                })
                .collect();
            let scale = 2f64.powi(-e.min(1000)) * 2f64.powi(-(e - 1000).max(0));
            let xs: Vec<f64> = ns.iter().map(|&n| n as f64 * scale).collect();
            // only cases whose terms are exact (n fits 53 bits after scaling)
            if xs.iter().zip(&ns).any(|(x, &n)| (x / scale) as i64 != n) {
                continue;
            }
            let total: i128 = ns.iter().map(|&n| n as i128).sum();
            let want = total as f64 * scale;
            assert_eq!(
                sum(&xs).to_bits(),
                want.to_bits(),
                "case {case}: e {e}, {ns:?}"
            );
        }
    }

    #[test]
    fn any_order_and_any_split_give_the_same_sum() {
        let mut r = xorshift(11);
        let xs: Vec<f64> = (0..5000)
            .map(|_| f64::from_bits(r() & !(0x7ffu64 << 52) | ((r() % 2047) << 52)))
            .collect();
        let whole = sum(&xs);
        let mut rev = xs.clone();
        rev.reverse();
        assert_eq!(sum(&rev).to_bits(), whole.to_bits());
        for cut in [0, 1, 977, 4999, 5000] {
            let (mut a, mut b) = (ExactSum::default(), ExactSum::default());
            xs[..cut].iter().for_each(|&x| a.add(x));
            xs[cut..].iter().for_each(|&x| b.add(x));
            a.merge(&b);
            assert_eq!(a.value().to_bits(), whole.to_bits(), "cut {cut}");
            let back: ExactSum = serde_json::from_str(&serde_json::to_string(&a).unwrap()).unwrap();
            assert_eq!(back.value().to_bits(), whole.to_bits());
        }
    }

    #[test]
    fn cancellation_subnormals_and_non_finite_values() {
        let tiny = f64::from_bits(1);
        assert_eq!(sum(&[1e308, 1e308, -1e308, -1e308, 1e-308]), 1e-308);
        assert_eq!(sum(&[1.0, 1e-30, -1.0]), 1e-30);
        assert_eq!(sum(&[tiny, tiny, tiny]).to_bits(), 3);
        assert_eq!(sum(&[f64::MAX, f64::MAX]), f64::INFINITY);
        assert_eq!(sum(&[-f64::MAX, -f64::MAX, f64::MAX]), -f64::MAX);
        assert_eq!(sum(&[-0.5, 0.25]), -0.25);
        assert_eq!(sum(&[]).to_bits(), 0);
        // a tie (1 + 2^-53) rounds to even (1); a hair above rounds up
        assert_eq!(sum(&[1.0, 2f64.powi(-53)]), 1.0);
        assert_eq!(sum(&[1.0, 2f64.powi(-53), tiny]), 1.0 + f64::EPSILON);
        assert_eq!(sum(&[0.1; 10]), 1.0);
        assert!(sum(&[1.0, f64::NAN]).is_nan());
        assert!(sum(&[f64::INFINITY, f64::NEG_INFINITY]).is_nan());
        assert_eq!(sum(&[f64::INFINITY, 1.0]), f64::INFINITY);
        let mut sq = ExactSum::default();
        let x = 1.0 + f64::EPSILON;
        sq.add_square(x);
        sq.add(-1.0);
        // (1+ε)² − 1 = 2ε + ε², exactly, then rounded once
        assert_eq!(sq.value(), 2.0 * f64::EPSILON + f64::EPSILON * f64::EPSILON);
    }

    #[test]
    fn a_bad_wire_form_is_refused() {
        assert!(serde_json::from_str::<ExactSum>(
            r#"{"limbs":[[3,-1]],"nan":0,"pos_inf":0,"neg_inf":0}"#
        )
        .is_err());
        assert!(serde_json::from_str::<ExactSum>(
            r#"{"limbs":[[67,1]],"nan":0,"pos_inf":0,"neg_inf":0}"#
        )
        .is_err());
    }
}
