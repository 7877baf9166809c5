//! The z-axis plant of the authors' model (REFERENCE-MODEL.md): eq. 4 with
//! actuator lag, drag, the ground effect of eq. 32 and the v_ref low-pass,
//! integrated with RK4 between ticks.

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantConfig {
    /// Vehicle mass m [kg].
    pub mass: f64,
    /// Gravity g [m/s²].
    pub gravity: f64,
    /// Linear drag b [N·s/m]; 0 disables it.
    pub drag: f64,
    /// Rotor radius R of eq. 32 [m] (4 × 0.0762 in the paper).
    pub rotor_radius: f64,
    /// Apply the ground effect of eq. 32.
    pub ground_effect: bool,
    /// z inside eq. 32 is clamped to at least this factor × R/4.
    pub ground_effect_z_min_factor: f64,
    /// Actuator lag time constant [s] of T' = (u_z − T)/τ; 0 makes T = u_z.
    pub actuator_tau: f64,
    /// v_ref low-pass time constant [s] of x_f' = (v_ref − x_f)/τ; 0 passes v_ref through.
    pub vref_filter_tau: f64,
    /// Initial height z(0) [m].
    pub z0: f64,
    /// Initial velocity v(0) [m/s].
    pub v0: f64,
    /// Initial thrust T(0) [N]; the model starts at 0, so the vehicle drops first.
    pub thrust0: f64,
    /// RK4 sub-steps per base tick.
    pub rk4_substeps: u32,
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self {
            mass: 0.5,
            gravity: 9.81,
            drag: 0.05,
            rotor_radius: 4.0 * 0.0762,
            ground_effect: true,
            ground_effect_z_min_factor: 1.02,
            actuator_tau: 0.1,
            vref_filter_tau: 0.05,
            z0: 1.0,
            v0: 0.0,
            thrust0: 0.0,
            rk4_substeps: 5,
        }
    }
}

/// Ground-effect thrust ratio T_IGE / T_OGE of eq. 32, with z clamped to
/// `z_min` so that it stays finite.
pub fn ground_effect_ratio(z: f64, rotor_radius: f64, z_min: f64) -> f64 {
    let z = z.max(z_min);
    1.0 / (1.0 - rotor_radius * rotor_radius / (16.0 * z * z))
}

/// Continuous state of the plant.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct PlantState {
    pub z: f64,
    pub v: f64,
    /// Rotor thrust T [N].
    pub thrust: f64,
    /// Filtered velocity reference x_f [m/s].
    pub x_f: f64,
}

/// Inputs held constant over one tick.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct PlantInput {
    /// Commanded thrust u_z [N] (eq. 4).
    pub u_z: f64,
    /// Outer-loop velocity reference v_ref [m/s], input of the low-pass.
    pub v_ref: f64,
}

#[derive(Clone, Debug)]
pub struct Plant {
    cfg: PlantConfig,
    state: PlantState,
    h: f64,
    substeps: u32,
    inv_m: f64,
    b_over_m: f64,
    inv_tau_a: f64,
    inv_tau_f: f64,
    r2_16: f64,
    z_min: f64,
}

impl Plant {
    pub fn new(cfg: PlantConfig, tick_s: f64) -> Self {
        let substeps = cfg.rk4_substeps.max(1);
        let state = PlantState { z: cfg.z0, v: cfg.v0, thrust: cfg.thrust0, x_f: 0.0 };
        Self {
            h: tick_s / substeps as f64,
            substeps,
            inv_m: 1.0 / cfg.mass,
            b_over_m: cfg.drag / cfg.mass,
            inv_tau_a: if cfg.actuator_tau > 0.0 { 1.0 / cfg.actuator_tau } else { 0.0 },
            inv_tau_f: if cfg.vref_filter_tau > 0.0 { 1.0 / cfg.vref_filter_tau } else { 0.0 },
            r2_16: cfg.rotor_radius * cfg.rotor_radius / 16.0,
            z_min: cfg.ground_effect_z_min_factor * cfg.rotor_radius / 4.0,
            cfg,
            state,
        }
    }

    pub fn config(&self) -> &PlantConfig {
        &self.cfg
    }

    /// State at the current tick t_k.
    pub fn state(&self) -> PlantState {
        self.state
    }

    /// Restores a published state (used to resume a restarted process).
    pub fn set_state(&mut self, s: PlantState) {
        self.state = s;
    }

    /// The velocity command the inner loop tracks at t_k: x_f, or v_ref when
    /// the low-pass is off.
    pub fn filtered_vref(&self, v_ref_now: f64) -> f64 {
        if self.inv_tau_f > 0.0 {
            self.state.x_f
        } else {
            v_ref_now
        }
    }

    /// State derivative; the flags are constants so each variant compiles
    /// without branches on the hot path.
    #[inline(always)]
    fn deriv<const LAG: bool, const GE: bool, const LP: bool>(&self, s: &[f64; 4], u: &PlantInput) -> [f64; 4] {
        let [z, v, t, xf] = *s;
        let thrust = if LAG { t } else { u.u_z };
        let t_ge = if GE {
            // a plain compare (maxsd) rather than f64::max, whose NaN rule lengthens the chain
            let zc = if z > self.z_min { z } else { self.z_min };
            let z2 = zc * zc;
            // T / (1 − R²/(16 z²)) = T·z² / (z² − R²/16), eq. 32
            thrust * z2 / (z2 - self.r2_16)
        } else {
            thrust
        };
        let dv = t_ge * self.inv_m - self.b_over_m * v - self.cfg.gravity;
        let dt = if LAG { (u.u_z - t) * self.inv_tau_a } else { 0.0 };
        let dxf = if LP { (u.v_ref - xf) * self.inv_tau_f } else { 0.0 };
        [v, dv, dt, dxf]
    }

    fn integrate<const LAG: bool, const GE: bool, const LP: bool>(&self, u: &PlantInput) -> [f64; 4] {
        let mut s = [self.state.z, self.state.v, self.state.thrust, self.state.x_f];
        let h = self.h;
        let (h2, h6) = (0.5 * h, h / 6.0);
        for _ in 0..self.substeps {
            let k1 = self.deriv::<LAG, GE, LP>(&s, u);
            let k2 = self.deriv::<LAG, GE, LP>(&add(&s, &k1, h2), u);
            let k3 = self.deriv::<LAG, GE, LP>(&add(&s, &k2, h2), u);
            let k4 = self.deriv::<LAG, GE, LP>(&add(&s, &k3, h), u);
            for i in 0..4 {
                s[i] += h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
        }
        s
    }

    /// Integrates from t_k to t_k+1 with the inputs held (RK4).
    pub fn step(&mut self, u: PlantInput) -> PlantState {
        let lag = self.inv_tau_a > 0.0;
        let lp = self.inv_tau_f > 0.0;
        let mut s = match (lag, self.cfg.ground_effect, lp) {
            (true, true, true) => self.integrate::<true, true, true>(&u),
            (true, true, false) => self.integrate::<true, true, false>(&u),
            (true, false, true) => self.integrate::<true, false, true>(&u),
            (true, false, false) => self.integrate::<true, false, false>(&u),
            (false, true, true) => self.integrate::<false, true, true>(&u),
            (false, true, false) => self.integrate::<false, true, false>(&u),
            (false, false, true) => self.integrate::<false, false, true>(&u),
            (false, false, false) => self.integrate::<false, false, false>(&u),
        };
        if !lag {
            s[2] = u.u_z;
        }
        if !lp {
            s[3] = u.v_ref;
        }
        self.state = PlantState { z: s[0], v: s[1], thrust: s[2], x_f: s[3] };
        self.state
    }
}

#[inline]
fn add(a: &[f64; 4], k: &[f64; 4], h: f64) -> [f64; 4] {
    [a[0] + h * k[0], a[1] + h * k[1], a[2] + h * k[2], a[3] + h * k[3]]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ground_effect_ratio_by_hand() {
        let r = 4.0 * 0.0762; // 0.3048
        // z = 0.5: R²/(16 z²) = 0.09290304/4 = 0.02322576 -> 1/0.97677424
        let want = 1.0 / (1.0 - 0.092_903_04 / 4.0);
        assert!((ground_effect_ratio(0.5, r, 0.0) - want).abs() < 1e-15);
        assert!((ground_effect_ratio(0.5, r, 0.0) - 1.023_778_02).abs() < 1e-8);
        // far from the ground the ratio tends to 1
        assert!((ground_effect_ratio(100.0, r, 0.0) - 1.0).abs() < 1e-5);
        // below the clamp the ratio is that of z_min = 1.02·R/4: 1/(1 − 1/1.0404)
        let z_min = 1.02 * r / 4.0;
        let at_min = 1.0 / (1.0 - 1.0 / (1.02f64 * 1.02));
        assert!((ground_effect_ratio(0.0, r, z_min) - at_min).abs() < 1e-9);
        assert!(ground_effect_ratio(0.0, r, z_min).is_finite());
    }

    #[test]
    fn hover_thrust_holds_height_without_ground_effect() {
        let cfg = PlantConfig { ground_effect: false, thrust0: 0.5 * 9.81, ..Default::default() };
        let mut p = Plant::new(cfg, 0.01);
        for _ in 0..100 {
            p.step(PlantInput { u_z: 0.5 * 9.81, v_ref: 0.0 });
        }
        assert!((p.state().z - 1.0).abs() < 1e-12);
    }

    #[test]
    fn thrust_starts_at_zero_so_the_vehicle_drops() {
        let mut p = Plant::new(PlantConfig::default(), 0.01);
        let s = p.step(PlantInput { u_z: 0.5 * 9.81, v_ref: 0.0 });
        assert!(s.v < 0.0 && s.z < 1.0);
        // the lag gives T(0.01) = u_z·(1 − e^{−0.1}) to RK4 accuracy
        let want = 0.5 * 9.81 * (1.0 - (-0.1f64).exp());
        assert!((s.thrust - want).abs() < 1e-9, "{} vs {}", s.thrust, want);
    }

    #[test]
    fn free_fall_matches_closed_form() {
        let cfg = PlantConfig { ground_effect: false, drag: 0.0, actuator_tau: 0.0, z0: 10.0, ..Default::default() };
        let mut p = Plant::new(cfg, 0.01);
        for _ in 0..100 {
            p.step(PlantInput { u_z: 0.0, v_ref: 0.0 });
        }
        assert!((p.state().z - (10.0 - 0.5 * 9.81)).abs() < 1e-10);
        assert!((p.state().v + 9.81).abs() < 1e-10);
    }
}
