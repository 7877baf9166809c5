//! SIMD lanes: how many flights one vector instruction carries. The level
//! is chosen at run time from the CPU's features, so one portable binary
//! (built for baseline x86-64) runs at every level its CPU has.

use serde::{Deserialize, Serialize};

/// A dispatch level, by its vector width in f64 lanes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Lanes {
    /// One flight at a time per instruction (the flights of a batch still
    /// interleave, for the CPU to overlap their dependency chains).
    Scalar,
    Sse2,
    Avx2,
    Avx512,
}

impl Lanes {
    pub const ALL: [Lanes; 4] = [Lanes::Scalar, Lanes::Sse2, Lanes::Avx2, Lanes::Avx512];

    /// f64 lanes per vector.
    pub fn width(self) -> usize {
        match self {
            Lanes::Scalar => 1,
            Lanes::Sse2 => 2,
            Lanes::Avx2 => 4,
            Lanes::Avx512 => 8,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Lanes::Scalar => "scalar",
            Lanes::Sse2 => "sse2",
            Lanes::Avx2 => "avx2",
            Lanes::Avx512 => "avx512",
        }
    }

    /// Whether this CPU runs the level.
    pub fn supported(self) -> bool {
        match self {
            Lanes::Scalar => true,
            #[cfg(target_arch = "x86_64")]
            Lanes::Sse2 => true,
            #[cfg(target_arch = "x86_64")]
            Lanes::Avx2 => std::arch::is_x86_feature_detected!("avx2"),
            #[cfg(target_arch = "x86_64")]
            Lanes::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// The widest level this CPU runs.
    pub fn detect() -> Self {
        *Self::ALL
            .iter()
            .rev()
            .find(|l| l.supported())
            .unwrap_or(&Lanes::Scalar)
    }

    /// `auto` (None: detect) or a level's name; a level this CPU lacks is an error.
    pub fn parse(s: &str) -> Result<Option<Self>, LanesError> {
        if s == "auto" {
            return Ok(None);
        }
        let l = Self::ALL
            .into_iter()
            .find(|l| l.name() == s)
            .ok_or_else(|| LanesError::Unknown(s.to_string()))?;
        if !l.supported() {
            return Err(LanesError::Unsupported {
                name: s.to_string(),
                has: Self::ALL
                    .iter()
                    .filter(|l| l.supported())
                    .map(|l| l.name())
                    .collect::<Vec<_>>()
                    .join(", "),
            });
        }
        Ok(Some(l))
    }
}

/// A SIMD level refused by name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LanesError {
    #[error("`{0}`: expected auto, scalar, sse2, avx2 or avx512")]
    Unknown(String),
    #[error("`{name}`: this CPU lacks it (it has {has})")]
    Unsupported { name: String, has: String },
}

impl std::fmt::Display for Lanes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_detected_level_is_supported_and_scalar_always_is() {
        assert!(Lanes::detect().supported());
        assert!(Lanes::Scalar.supported());
        assert_eq!(Lanes::parse("auto"), Ok(None));
        assert_eq!(Lanes::parse("scalar"), Ok(Some(Lanes::Scalar)));
        assert!(Lanes::parse("avx1024").is_err());
        for l in Lanes::ALL {
            assert_eq!(Lanes::parse(l.name()).is_ok(), l.supported(), "{l}");
        }
    }
}
