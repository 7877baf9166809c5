//! The checker each config's `validate()` uses: it names the file (or
//! `--set`), the dotted field and what is wrong; and the error it gives.
//! The bottom of the crate: every config's module may use it.

/// Why a scenario was refused: the file or flag, the field, the problem.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("{origin}: cannot read")]
    Io {
        origin: String,
        source: std::io::Error,
    },
    #[error("{origin}: {message}")]
    Parse { origin: String, message: String },
    #[error("{origin}: field `{field}`: {problem}")]
    Invalid {
        origin: String,
        field: String,
        problem: String,
    },
    #[error("--set {key}: {problem}")]
    Set { key: String, problem: String },
    #[error("unknown scenario `{name}`: not a built-in ({}) and no such file", builtins.join(", "))]
    Unknown {
        name: String,
        builtins: &'static [&'static str],
    },
}

/// Checks fields under `prefix` (e.g. `plant`) of a scenario from `origin`.
pub struct Check<'a> {
    origin: &'a str,
    prefix: String,
}

impl<'a> Check<'a> {
    pub fn new(origin: &'a str) -> Self {
        Self {
            origin,
            prefix: String::new(),
        }
    }

    /// The checker of a sub-table: `plant`, `faults.2`, …
    pub fn at(&self, table: &str) -> Check<'a> {
        Check {
            origin: self.origin,
            prefix: self.field(table),
        }
    }

    fn field(&self, f: &str) -> String {
        if self.prefix.is_empty() {
            f.to_string()
        } else if f.is_empty() {
            self.prefix.clone()
        } else {
            format!("{}.{f}", self.prefix)
        }
    }

    /// The error for field `f`.
    pub fn bad(&self, f: &str, problem: impl Into<String>) -> ScenarioError {
        ScenarioError::Invalid {
            origin: self.origin.to_string(),
            field: self.field(f),
            problem: problem.into(),
        }
    }

    pub fn pos(&self, f: &str, v: f64) -> Result<(), ScenarioError> {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(self.bad(f, format!("must be a positive, finite number, got {v}")))
        }
    }

    pub fn nonneg(&self, f: &str, v: f64) -> Result<(), ScenarioError> {
        if !v.is_nan() && v >= 0.0 {
            Ok(())
        } else {
            Err(self.bad(f, format!("must be zero or more, got {v}")))
        }
    }

    /// Zero or more, and finite (a standard deviation, a time constant).
    pub fn finite_nonneg(&self, f: &str, v: f64) -> Result<(), ScenarioError> {
        if v.is_finite() && v >= 0.0 {
            Ok(())
        } else {
            Err(self.bad(f, format!("must be a finite number, zero or more, got {v}")))
        }
    }

    pub fn finite(&self, f: &str, v: f64) -> Result<(), ScenarioError> {
        if v.is_finite() {
            Ok(())
        } else {
            Err(self.bad(f, format!("must be finite, got {v}")))
        }
    }

    /// A window `[start, end]` of finite, ordered times.
    pub fn window(&self, start: f64, end: f64) -> Result<(), ScenarioError> {
        self.finite("start", start)?;
        self.finite("end", end)?;
        if start > end {
            return Err(self.bad("start", format!("start {start} s is after end {end} s")));
        }
        Ok(())
    }

    /// A count `v` of at most `max` (`unit` follows the number: " ms", "").
    pub fn at_most(&self, f: &str, v: u64, max: u64, unit: &str) -> Result<(), ScenarioError> {
        if v <= max {
            Ok(())
        } else {
            Err(self.bad(f, format!("must be at most {max}{unit}, got {v}")))
        }
    }

    /// `v > 0`, where infinity means "no limit"; false for NaN.
    pub fn limit(&self, f: &str, v: f64) -> Result<(), ScenarioError> {
        if v > 0.0 {
            Ok(())
        } else {
            Err(self.bad(f, format!("must be positive (inf for none), got {v}")))
        }
    }
}

/// Why a node could not be built from its scenario.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    /// Its part of the scenario was refused.
    #[error("node `{node}`")]
    Config {
        node: &'static str,
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// Its loop is not in the flight's schedule.
    #[error("node `{node}`")]
    Schedule {
        node: &'static str,
        source: hoverguard_runtime::ScheduleError,
    },
    #[error("node `{node}`: it listens on UDP {addr} (slam.source = \"external\"), an outside input that only `runtime launch` has; fly a launch's recorded datagrams with `runtime sim --inputs DIR` or `runtime replay DIR`, or record the poses and fly them with slam.source = \"replay\"")]
    OutsideInput {
        node: &'static str,
        addr: std::net::SocketAddr,
    },
}
