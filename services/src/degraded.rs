//! What the nodes do while a service they read from is down (a missing
//! *process*, not a sensor fault), and the command guard in the plant's
//! input path. Both are pure functions of the input samples: an input's age
//! is its header's tick against the release's. In lockstep, and under
//! `wait`, every input is the one in force, so none of this ever acts there
//! and Table 1 does not move.

use crate::check::{Check, ScenarioError};
use hoverguard_schemas::Header;
use serde::{Deserialize, Serialize};

/// When an input counts as down, and how long a held command lasts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DegradedConfig {
    /// A pose older than this: the vision service is down [s]. The outer law
    /// then holds its command (on the last pose) for `vision_hold_s`, at most
    /// `outer.feedback_timeout_s`, and then holds altitude on the altimeter,
    /// in mode 4 (`altimeter hold`), an alarm.
    pub vision_down_s: f64,
    pub vision_hold_s: f64,
    /// A fault status older than this: the detector is down, and the outer
    /// law falls back to PD [s].
    pub detector_down_s: f64,
    /// A range reading older than this: the sensors are down, and the inner
    /// loop holds its thrust (its integral's, without integrating) [s].
    pub sensors_down_s: f64,
    /// A thrust command older than this: the controller is down, and the
    /// plant (standing in for the actuators) applies the hover thrust [s].
    pub controller_down_s: f64,
}

impl Default for DegradedConfig {
    fn default() -> Self {
        // three outer periods for the 15 Hz streams, five ticks for the 100 Hz ones
        Self {
            vision_down_s: 0.2,
            vision_hold_s: 1.0,
            detector_down_s: 0.2,
            sensors_down_s: 0.05,
            controller_down_s: 0.05,
        }
    }
}

impl DegradedConfig {
    pub fn validate(&self, c: &Check) -> Result<(), ScenarioError> {
        for (f, v) in [
            ("vision_down_s", self.vision_down_s),
            ("vision_hold_s", self.vision_hold_s),
            ("detector_down_s", self.detector_down_s),
            ("sensors_down_s", self.sensors_down_s),
            ("controller_down_s", self.controller_down_s),
        ] {
            if !(v.is_finite() && (0.0..=3600.0).contains(&v)) {
                return Err(c.bad(f, format!("must be in [0, 3600] s, got {v}")));
            }
        }
        Ok(())
    }
}

/// The command guard: the physical range of what reaches the actuators.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GuardConfig {
    /// Off only to reproduce a model without one (paper-literal diverges,
    /// and that is its result).
    pub enabled: bool,
    /// Largest thrust, as a multiple of the hover thrust m·g.
    pub max_thrust_factor: f64,
    /// Largest |v_ref| [m/s].
    pub max_v_ref: f64,
}

impl Default for GuardConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            max_thrust_factor: 2.0,
            max_v_ref: 2.0,
        }
    }
}

impl GuardConfig {
    pub fn validate(&self, c: &Check) -> Result<(), ScenarioError> {
        if !(self.max_thrust_factor.is_finite() && (1.0..=100.0).contains(&self.max_thrust_factor))
        {
            return Err(c.bad(
                "max_thrust_factor",
                format!(
                    "must be in [1, 100] (× m·g), got {}",
                    self.max_thrust_factor
                ),
            ));
        }
        if !(self.max_v_ref.is_finite() && self.max_v_ref > 0.0 && self.max_v_ref <= 100.0) {
            return Err(c.bad(
                "max_v_ref",
                format!("must be in (0, 100] m/s, got {}", self.max_v_ref),
            ));
        }
        Ok(())
    }
}

/// How old an input is at tick `k` [s]: infinite before any sample came.
pub fn age_s(k: u64, h: &Header, tick_s: f64) -> f64 {
    if h.is_void() {
        return f64::INFINITY;
    }
    // the sample of its tick, most ticks: 0 × tick_s without the u64 → f64
    // conversion (no one instruction for it below AVX-512)
    match k.saturating_sub(h.tick) {
        0 => 0.0 * tick_s,
        d => d as f64 * tick_s,
    }
}

/// What reached the plant's actuators, as `PlantTruth::command` says.
pub const COMMAND_AS_SENT: u64 = 0;
pub const COMMAND_GUARDED: u64 = 1;
pub const COMMAND_HOVER_CONTROLLER_DOWN: u64 = 2;

/// The guard and the controller-down mode in the plant's input path:
/// (u_z, v_ref, what was applied). A command older than its tick (held
/// under `hold`: late, lost, or its controller dead) applies its `u_hold`,
/// the controller's mean thrust of the last `controller_down_s`: its own
/// u_z answered one reading, and on a noisy one its proportional part may be
/// anywhere in ±`u_v_limit`, which held for `controller_down_s` would leave
/// the vehicle moving at up to `u_v_limit`·`controller_down_s` (0.25 m/s on
/// bebop-hover).
pub fn plant_command(
    (u_z, u_hold): (f64, f64),
    v_ref: f64,
    age_s: f64,
    hover_n: f64,
    d: &DegradedConfig,
    g: &GuardConfig,
) -> (f64, f64, u64) {
    if age_s > d.controller_down_s {
        return (hover_n, 0.0, COMMAND_HOVER_CONTROLLER_DOWN);
    }
    let u_z = if age_s > 0.0 { u_hold } else { u_z };
    let thrust_ok = u_z.is_finite() && (0.0..=g.max_thrust_factor * hover_n).contains(&u_z);
    let v_ok = v_ref.is_finite() && v_ref.abs() <= g.max_v_ref;
    if !g.enabled || (thrust_ok && v_ok) {
        (u_z, v_ref, COMMAND_AS_SENT)
    } else {
        (hover_n, 0.0, COMMAND_GUARDED)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_guard_replaces_what_no_actuator_can_apply() {
        let (d, g) = (DegradedConfig::default(), GuardConfig::default());
        let hover = 0.5 * 9.81;
        assert_eq!(
            plant_command((5.0, 4.9), 0.1, 0.0, hover, &d, &g),
            (5.0, 0.1, 0)
        );
        for (u, v) in [(-1.0, 0.0), (3.0 * hover, 0.0), (f64::NAN, 0.0), (5.0, 9.0)] {
            assert_eq!(
                plant_command((u, hover), v, 0.0, hover, &d, &g),
                (hover, 0.0, COMMAND_GUARDED),
                "{u} {v}"
            );
        }
        // a held command: its hold thrust, guarded as any
        assert_eq!(
            plant_command((9.0, 4.9), 0.1, 0.02, hover, &d, &g),
            (4.9, 0.1, 0)
        );
        assert_eq!(
            plant_command((5.0, f64::NAN), 0.1, 0.02, hover, &d, &g),
            (hover, 0.0, COMMAND_GUARDED)
        );
        // a command older than controller_down_s: the hover, whatever it says
        assert_eq!(
            plant_command((5.0, 4.9), 0.1, 0.06, hover, &d, &g),
            (hover, 0.0, COMMAND_HOVER_CONTROLLER_DOWN)
        );
        // no command yet (a void header) is infinitely old
        let void = Header::default();
        assert_eq!(age_s(10, &void, 0.01), f64::INFINITY);
    }
}
