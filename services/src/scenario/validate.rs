//! The checks that keep a scenario from describing a meaningless flight.

use super::{Scenario, ScenarioError};
use crate::fault_detection::FaultDetector;
use crate::faults::FaultSpec;

impl Scenario {
    /// Checks every field that would make a flight meaningless.
    pub fn validate(&self, origin: &str) -> Result<(), ScenarioError> {
        let bad = |field: &str, problem: String| ScenarioError::Invalid {
            origin: origin.to_string(),
            field: field.to_string(),
            problem,
        };
        let pos = |field: &str, v: f64| -> Result<(), ScenarioError> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(bad(
                    field,
                    format!("must be a positive, finite number, got {v}"),
                ))
            }
        };
        let nonneg = |field: &str, v: f64| -> Result<(), ScenarioError> {
            if !v.is_nan() && v >= 0.0 {
                Ok(())
            } else {
                Err(bad(field, format!("must be zero or more, got {v}")))
            }
        };
        let finite = |field: &str, v: f64| -> Result<(), ScenarioError> {
            if v.is_finite() {
                Ok(())
            } else {
                Err(bad(field, format!("must be finite, got {v}")))
            }
        };
        pos("duration_s", self.duration_s)?;
        if self.tick_ns == 0 {
            return Err(bad("tick_ns", "must be positive".into()));
        }
        for (f, p) in [
            ("outer_period_ns", self.outer_period_ns),
            ("shared_period_ns", self.shared_period_ns),
        ] {
            if p < self.tick_ns {
                return Err(bad(
                    f,
                    format!("{p} ns is shorter than tick_ns = {} ns", self.tick_ns),
                ));
            }
        }
        if !ordered(self.metric.rmse_from_s, self.metric.rmse_to_s) {
            return Err(bad(
                "metric.rmse_from_s",
                "must not exceed metric.rmse_to_s".into(),
            ));
        }
        nonneg("metric.detection_grace_s", self.metric.detection_grace_s)?;
        let p = &self.plant;
        pos("plant.mass", p.mass)?;
        pos("plant.gravity", p.gravity)?;
        nonneg("plant.drag", p.drag)?;
        pos("plant.rotor_radius", p.rotor_radius)?;
        if !above(p.ground_effect_z_min_factor, 1.0) {
            return Err(bad(
                "plant.ground_effect_z_min_factor",
                format!(
                    "must exceed 1 so eq. 32 stays finite, got {}",
                    p.ground_effect_z_min_factor
                ),
            ));
        }
        nonneg("plant.actuator_tau", p.actuator_tau)?;
        nonneg("plant.vref_filter_tau", p.vref_filter_tau)?;
        finite("plant.z0", p.z0)?;
        finite("plant.v0", p.v0)?;
        finite("plant.thrust0", p.thrust0)?;
        if p.rk4_substeps == 0 {
            return Err(bad("plant.rk4_substeps", "must be at least 1".into()));
        }
        nonneg("sensors.range_noise_std", self.sensors.range_noise_std)?;
        nonneg("sensors.imu_noise_std", self.sensors.imu_noise_std)?;
        let s = &self.slam;
        pos("slam.rate_hz", s.rate_hz)?;
        if !(0.0..1.0).contains(&s.rate_jitter) {
            return Err(bad(
                "slam.rate_jitter",
                format!("must be in [0, 1), got {}", s.rate_jitter),
            ));
        }
        nonneg("slam.noise_std", s.noise_std)?;
        nonneg("slam.latency_s", s.latency_s)?;
        if let Err(e) = FaultDetector::new(self.detector.clone()) {
            return Err(bad("detector", e.to_string()));
        }
        let o = &self.outer;
        for (f, v) in [
            ("outer.z_ref", o.z_ref),
            ("outer.kp1", o.kp1),
            ("outer.kd1", o.kd1),
            ("outer.ka_pos", o.ka_pos),
            ("outer.ka_neg", o.ka_neg),
            ("outer.k_e", o.k_e),
            ("outer.k_s", o.k_s),
        ] {
            finite(f, v)?;
        }
        if !above(o.v_ref_limit, 0.0) {
            return Err(bad("outer.v_ref_limit", "must be positive".into()));
        }
        if !above(o.v_ref_limit_ftc, 0.0) {
            return Err(bad("outer.v_ref_limit_ftc", "must be positive".into()));
        }
        if !above(o.feedback_timeout_s, 0.0) {
            return Err(bad("outer.feedback_timeout_s", "must be positive".into()));
        }
        let i = &self.inner;
        finite("inner.kp2", i.kp2)?;
        finite("inner.ki2", i.ki2)?;
        pos("inner.mass", i.mass)?;
        pos("inner.gravity", i.gravity)?;
        if !above(i.u_v_limit, 0.0) || !above(i.v_cmd_limit, 0.0) {
            return Err(bad(
                "inner.u_v_limit",
                "limits must be positive (inf for none)".into(),
            ));
        }
        let t = &self.timing;
        for (f, v) in [
            ("timing.fifo_priority_fast", t.fifo_priority_fast),
            ("timing.fifo_priority_slow", t.fifo_priority_slow),
        ] {
            if !(1..=99).contains(&v) {
                return Err(bad(
                    f,
                    format!("must be a SCHED_FIFO priority in 1..=99, got {v}"),
                ));
            }
        }
        for (n, f) in self.faults.iter().enumerate() {
            let field = |x: &str| format!("faults.{n}.{x}");
            let window = |a: f64, b: f64| -> Result<(), ScenarioError> {
                finite(&field("start"), a)?;
                finite(&field("end"), b)?;
                if a > b {
                    return Err(bad(
                        &field("start"),
                        format!("start {a} s is after end {b} s"),
                    ));
                }
                Ok(())
            };
            match f {
                FaultSpec::UniformBursts {
                    lo,
                    hi,
                    redraw_s,
                    windows,
                    ..
                } => {
                    finite(&field("lo"), *lo)?;
                    finite(&field("hi"), *hi)?;
                    pos(&field("redraw_s"), *redraw_s)?;
                    for w in windows {
                        window(w[0], w[1]).map_err(|_| {
                            bad(
                                &field("windows"),
                                format!("window {w:?} is not an ordered pair of finite times"),
                            )
                        })?;
                    }
                }
                FaultSpec::Step {
                    start,
                    end,
                    magnitude,
                } => {
                    window(*start, *end)?;
                    finite(&field("magnitude"), *magnitude)?;
                }
                FaultSpec::Ramp { start, end, rate } => {
                    window(*start, *end)?;
                    finite(&field("rate"), *rate)?;
                }
                FaultSpec::StuckAt { start, end, value } => {
                    window(*start, *end)?;
                    finite(&field("value"), *value)?;
                }
                FaultSpec::Dropout { start, end } => window(*start, *end)?,
                FaultSpec::GroundEffect {
                    start,
                    end,
                    below_z,
                    gain,
                    exponent,
                    redraw_s,
                    jitter_lo,
                } => {
                    window(*start, *end)?;
                    pos(&field("below_z"), *below_z)?;
                    finite(&field("gain"), *gain)?;
                    pos(&field("exponent"), *exponent)?;
                    pos(&field("redraw_s"), *redraw_s)?;
                    if !(0.0..=1.0).contains(jitter_lo) {
                        return Err(bad(
                            &field("jitter_lo"),
                            format!("must be in [0, 1], got {jitter_lo}"),
                        ));
                    }
                }
            }
        }
        // caps that keep every node's snapshot fixed-size
        if self.faults.len() > crate::faults::MAX_FAULTS {
            return Err(bad(
                "faults",
                format!(
                    "{} faults; a scenario holds at most {}",
                    self.faults.len(),
                    crate::faults::MAX_FAULTS
                ),
            ));
        }
        let latency_ticks = (self.slam.latency_s * 1e9 / self.tick_ns as f64).round();
        if latency_ticks > crate::state::MAX_SLAM_LATENCY_TICKS as f64 {
            return Err(bad(
                "slam.latency_s",
                format!(
                    "{} s is {latency_ticks} ticks; at most {} ticks of latency are held",
                    self.slam.latency_s,
                    crate::state::MAX_SLAM_LATENCY_TICKS
                ),
            ));
        }
        crate::graph::flight_graph().validate(self, origin)
    }
}

/// `x > floor`, false for NaN: validation reads `!above(x, 0.0)` as "not a positive number".
fn above(x: f64, floor: f64) -> bool {
    x > floor
}

/// `a <= b`, false when either is NaN.
fn ordered(a: f64, b: f64) -> bool {
    a <= b
}
