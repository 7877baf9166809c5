//! Faults of a sensor model (eq. 13: y_r = z + δ): they change what the
//! altimeter, the IMU or the SLAM pose read, the same in both executors.

use super::target::Target;
use crate::check::{Check, ScenarioError};
use serde::{Deserialize, Serialize};

/// A fault of a sensor. Times are in seconds; windows are closed,
/// `[start, end]`, unless `include_end` is false.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum SensorFault {
    /// The paper's fault (Section 4.2): δ = lo + (hi − lo)·u_j inside the
    /// windows, with u_j redrawn every `redraw_s` from t = 0. A negative range
    /// makes a downward fault.
    UniformBursts {
        lo: f64,
        hi: f64,
        redraw_s: f64,
        windows: Vec<[f64; 2]>,
        include_end: bool,
    },
    /// δ = magnitude on the window; negative is a downward fault.
    Step {
        start: f64,
        end: f64,
        magnitude: f64,
    },
    /// A gradual fault: δ = rate·(t − start) on the window.
    Ramp { start: f64, end: f64, rate: f64 },
    /// The sensor reads a fixed value on the window. PX4: `stuck`.
    #[serde(alias = "stuck")]
    StuckAt { start: f64, end: f64, value: f64 },
    /// The sensor delivers no new value on the window; the consumer holds the
    /// last. PX4: `off`.
    #[serde(alias = "off")]
    Dropout { start: f64, end: f64 },
    /// PX4 `garbage`: the reading is NaN, ±inf or a random value. A
    /// non-finite reading reaches its consumers flagged and is rejected there.
    Garbage {
        start: f64,
        end: f64,
        #[serde(default)]
        values: GarbageValues,
        /// [lo, hi] of `values = "random"`.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        range: Option<[f64; 2]>,
    },
    /// PX4 `wrong`: y = scale·x + offset on the window.
    Wrong {
        start: f64,
        end: f64,
        #[serde(default)]
        offset: f64,
        #[serde(default = "one")]
        scale: f64,
    },
    /// `SIM_SONAR_GLITCH`: on each tick of the window, with the fault's
    /// `probability`, the sensor reads `max_range`.
    Spikes {
        start: f64,
        end: f64,
        max_range: f64,
    },
    /// `SIM_BARO_DRIFT`: a bias that grows at `rate` [unit/s] and walks with
    /// `sigma` [unit/√s] from the window's start; gone at its end.
    Drift {
        start: f64,
        end: f64,
        rate: f64,
        #[serde(default)]
        sigma: f64,
    },
    /// PX4 `intermittent`: on the window the sensor stops and resumes, for
    /// exponential times of means `mean_off_s` and `mean_on_s`, off first.
    Intermittent {
        start: f64,
        end: f64,
        mean_on_s: f64,
        mean_off_s: f64,
    },
    /// Vision only: tracking lost on the window, relocalised at its end.
    TrackingLoss { start: f64, end: f64 },
    /// Height-dependent fault of the ground effect (Section 4.1): below
    /// `below_z`, δ = gain·((below_z − z)/below_z)^exponent, optionally
    /// scaled by a fresh uniform in [jitter_lo, 1] every `redraw_s` and
    /// confined to the window. A negative gain pulls the reading down.
    GroundEffect {
        start: f64,
        end: f64,
        below_z: f64,
        gain: f64,
        exponent: f64,
        redraw_s: f64,
        jitter_lo: f64,
    },
}

/// The sensor faults' kinds, as [`SensorFault::kind`] names them.
pub const KINDS: &[&str] = &[
    "uniform_bursts",
    "step",
    "ramp",
    "stuck_at",
    "dropout",
    "garbage",
    "wrong",
    "spikes",
    "drift",
    "intermittent",
    "tracking_loss",
    "ground_effect",
];

/// PX4's names, read as the kind beside them (the variants' serde aliases).
pub const ALIASES: &[(&str, &str)] = &[("stuck", "stuck_at"), ("off", "dropout")];

fn one() -> f64 {
    1.0
}

/// What `garbage` reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum GarbageValues {
    #[default]
    Nan,
    Inf,
    NegInf,
    /// NaN, +inf or −inf, drawn each tick.
    NonFinite,
    /// Uniform in `range`, finite: only the residual can tell.
    Random,
}

impl SensorFault {
    /// The kind's name, as a scenario writes it.
    pub fn kind(&self) -> &'static str {
        match self {
            SensorFault::UniformBursts { .. } => "uniform_bursts",
            SensorFault::Step { .. } => "step",
            SensorFault::Ramp { .. } => "ramp",
            SensorFault::StuckAt { .. } => "stuck_at",
            SensorFault::Dropout { .. } => "dropout",
            SensorFault::Garbage { .. } => "garbage",
            SensorFault::Wrong { .. } => "wrong",
            SensorFault::Spikes { .. } => "spikes",
            SensorFault::Drift { .. } => "drift",
            SensorFault::Intermittent { .. } => "intermittent",
            SensorFault::TrackingLoss { .. } => "tracking_loss",
            SensorFault::GroundEffect { .. } => "ground_effect",
        }
    }

    /// When the fault acts: its windows [start, end] in seconds.
    pub fn intervals(&self) -> Vec<[f64; 2]> {
        match self {
            SensorFault::UniformBursts { windows, .. } => windows.clone(),
            SensorFault::Step { start, end, .. }
            | SensorFault::Ramp { start, end, .. }
            | SensorFault::StuckAt { start, end, .. }
            | SensorFault::Dropout { start, end }
            | SensorFault::Garbage { start, end, .. }
            | SensorFault::Wrong { start, end, .. }
            | SensorFault::Spikes { start, end, .. }
            | SensorFault::Drift { start, end, .. }
            | SensorFault::Intermittent { start, end, .. }
            | SensorFault::TrackingLoss { start, end }
            | SensorFault::GroundEffect { start, end, .. } => vec![[*start, *end]],
        }
    }

    /// A sensor fault's targets (`t` a sensor): vision takes
    /// `tracking_loss` alone, and `ground_effect` acts on the altimeter only.
    pub fn validate_target(&self, t: &Target, c: &Check) -> Result<(), ScenarioError> {
        let kind = self.kind();
        match (t, self) {
            (Target::Vision, SensorFault::TrackingLoss { .. }) => Ok(()),
            (Target::Vision, _) => Err(c.bad(
                "target",
                format!("`{kind}` does not act on vision; vision takes `tracking_loss`"),
            )),
            (t, SensorFault::TrackingLoss { .. }) => Err(c.bad(
                "target",
                format!("`tracking_loss` acts on vision, not on the {}", t.name()),
            )),
            (Target::Imu, SensorFault::GroundEffect { .. }) => Err(c.bad(
                "target",
                "`ground_effect` depends on the height: it acts on the altimeter only",
            )),
            _ => Ok(()),
        }
    }

    /// `spikes` happens by its probability alone.
    pub fn validate_probability(&self, p: Option<f64>, c: &Check) -> Result<(), ScenarioError> {
        if matches!(self, SensorFault::Spikes { .. }) && p.is_none() {
            return Err(c.bad(
                "probability",
                "`spikes` needs the probability of a spike on each tick",
            ));
        }
        Ok(())
    }

    pub fn validate(&self, c: &Check) -> Result<(), ScenarioError> {
        if let SensorFault::UniformBursts {
            lo,
            hi,
            redraw_s,
            windows,
            ..
        } = self
        {
            c.finite("lo", *lo)?;
            c.finite("hi", *hi)?;
            c.pos("redraw_s", *redraw_s)?;
            for w in windows {
                c.window(w[0], w[1]).map_err(|_| {
                    c.bad(
                        "windows",
                        format!("window {w:?} is not an ordered pair of finite times"),
                    )
                })?;
            }
            return Ok(());
        }
        // every other kind acts on one window, checked first
        for [start, end] in self.intervals() {
            c.window(start, end)?;
        }
        match self {
            SensorFault::Step { magnitude: x, .. }
            | SensorFault::Ramp { rate: x, .. }
            | SensorFault::StuckAt { value: x, .. }
            | SensorFault::Spikes { max_range: x, .. } => c.finite(self.field(), *x),
            SensorFault::Garbage { values, range, .. } => validate_garbage(*values, *range, c),
            SensorFault::Wrong { offset, scale, .. } => {
                c.finite("offset", *offset)?;
                c.finite("scale", *scale)
            }
            SensorFault::Drift { rate, sigma, .. } => {
                c.finite("rate", *rate)?;
                c.finite_nonneg("sigma", *sigma)
            }
            SensorFault::Intermittent {
                mean_on_s,
                mean_off_s,
                ..
            } => {
                c.pos("mean_on_s", *mean_on_s)?;
                c.pos("mean_off_s", *mean_off_s)
            }
            SensorFault::GroundEffect {
                below_z,
                gain,
                exponent,
                redraw_s,
                jitter_lo,
                ..
            } => {
                c.pos("below_z", *below_z)?;
                c.finite("gain", *gain)?;
                c.pos("exponent", *exponent)?;
                c.pos("redraw_s", *redraw_s)?;
                if !(0.0..=1.0).contains(jitter_lo) {
                    return Err(c.bad("jitter_lo", format!("must be in [0, 1], got {jitter_lo}")));
                }
                Ok(())
            }
            SensorFault::UniformBursts { .. }
            | SensorFault::Dropout { .. }
            | SensorFault::TrackingLoss { .. } => Ok(()),
        }
    }

    /// The one parameter of a one-parameter kind.
    fn field(&self) -> &'static str {
        match self {
            SensorFault::Step { .. } => "magnitude",
            SensorFault::Ramp { .. } => "rate",
            SensorFault::StuckAt { .. } => "value",
            SensorFault::Spikes { .. } => "max_range",
            _ => "",
        }
    }
}

fn validate_garbage(
    values: GarbageValues,
    range: Option<[f64; 2]>,
    c: &Check,
) -> Result<(), ScenarioError> {
    match (values, range) {
        (GarbageValues::Random, None) => {
            Err(c.bad("range", "`values = \"random\"` needs `range = [lo, hi]`"))
        }
        (GarbageValues::Random, Some([lo, hi])) => {
            c.finite("range", lo)?;
            c.finite("range", hi)?;
            if lo > hi {
                return Err(c.bad("range", format!("[{lo}, {hi}] is not ordered")));
            }
            Ok(())
        }
        (_, Some(_)) => Err(c.bad("range", "only `values = \"random\"` takes a range")),
        (_, None) => Ok(()),
    }
}
