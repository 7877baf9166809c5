//! Control laws (Section 3.4): the outer PD (eq. 18), FTC1 (eq. 24), FTC2
//! (eqs. 26–27) switched by eq. 17, and the inner velocity PI (eq. 19).

use crate::fault_detection::FaultStatus;
use serde::{Deserialize, Serialize};

/// The outer law used while a fault is flagged (eq. 17).
#[derive(
    Clone,
    Copy,
    Debug,
    PartialEq,
    Eq,
    Hash,
    Serialize,
    Deserialize,
    PartialOrd,
    Ord,
    clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum Law {
    Pd,
    Ftc1,
    Ftc2,
}

impl Law {
    pub const ALL: [Law; 3] = [Law::Pd, Law::Ftc1, Law::Ftc2];
    pub fn name(self) -> &'static str {
        match self {
            Law::Pd => "pd",
            Law::Ftc1 => "ftc1",
            Law::Ftc2 => "ftc2",
        }
    }
}

/// Which signal picks k_a+ or k_a− in eq. 24.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KaSign {
    /// The sign of r2, as in the authors' model.
    R2,
    /// The sign of the altimeter's own derivative, as in their flight code.
    DyR,
}

/// The sign in front of k_s·sign(s) in eq. 27.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SmcSign {
    /// −k_s·sign(s), as the authors' model has it.
    Minus,
    /// +k_s·sign(s), as eq. 27 prints it.
    Plus,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OuterConfig {
    /// Height reference z_ref [m] (constant, so ż_ref = z̈_ref = 0).
    pub z_ref: f64,
    /// PD gains of eq. 18.
    pub kp1: f64,
    pub kd1: f64,
    /// FTC1 gains k_a+ (r2 > 0) and k_a− of eq. 24.
    pub ka_pos: f64,
    pub ka_neg: f64,
    pub ka_sign: KaSign,
    /// FTC2 sliding-surface gain k_e (eq. 26) and switching gain k_s (eq. 27).
    pub k_e: f64,
    pub k_s: f64,
    pub smc_sign: SmcSign,
    /// |v_ref| limit of the nominal law [m/s]; inf = none.
    pub v_ref_limit: f64,
    /// |v_ref| limit once an FTC term is added [m/s]; inf = none.
    pub v_ref_limit_ftc: f64,
    /// Feedback older than this stops the controller (v_ref = 0) [s]; inf = never.
    pub feedback_timeout_s: f64,
}

impl Default for OuterConfig {
    fn default() -> Self {
        Self {
            z_ref: 0.5,
            kp1: 1.0,
            kd1: 0.1,
            ka_pos: 0.3,
            ka_neg: 0.1,
            ka_sign: KaSign::R2,
            k_e: 1.7,
            k_s: 0.01,
            smc_sign: SmcSign::Minus,
            v_ref_limit: f64::INFINITY,
            v_ref_limit_ftc: f64::INFINITY,
            feedback_timeout_s: f64::INFINITY,
        }
    }
}

/// Which law produced v_ref.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[repr(u8)]
pub enum Mode {
    #[default]
    Nominal = 0,
    Ftc1 = 1,
    Ftc2 = 2,
    /// Feedback too old: the controller stopped.
    Stopped = 3,
    /// Vision is down or has no map yet: altitude held on the altimeter.
    AltimeterHold = 4,
}

/// A mode code that no [`Mode`] has (a sample from another build, or corrupt).
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown mode code {0} (known: 0 nominal, 1 FTC1, 2 FTC2, 3 stopped, 4 altimeter hold)")]
pub struct UnknownMode(pub u64);

impl TryFrom<u64> for Mode {
    type Error = UnknownMode;
    fn try_from(code: u64) -> Result<Self, UnknownMode> {
        match code {
            0 => Ok(Mode::Nominal),
            1 => Ok(Mode::Ftc1),
            2 => Ok(Mode::Ftc2),
            3 => Ok(Mode::Stopped),
            4 => Ok(Mode::AltimeterHold),
            c => Err(UnknownMode(c)),
        }
    }
}

impl TryFrom<u8> for Mode {
    type Error = UnknownMode;
    fn try_from(code: u8) -> Result<Self, UnknownMode> {
        Mode::try_from(code as u64)
    }
}

impl Mode {
    /// How the mode reads in progress lines and reports.
    pub fn label(self) -> &'static str {
        match self {
            Mode::Nominal => "PD/nominal",
            Mode::Ftc1 => "FTC1",
            Mode::Ftc2 => "FTC2",
            Mode::Stopped => "stopped",
            Mode::AltimeterHold => "altimeter hold",
        }
    }
}

#[derive(Clone, Copy, Debug)]
pub struct OuterInput {
    pub tick: u64,
    /// SLAM height y_v [m].
    pub y_v: f64,
    /// Age of y_v at use [s].
    pub feedback_age_s: f64,
    pub status: FaultStatus,
    /// Shared altimeter derivative, for `KaSign::DyR`.
    pub dy_r: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct OuterOutput {
    pub v_ref: f64,
    pub mode: Mode,
    /// e = z_ref − y_v.
    pub e: f64,
    /// Eq. 18.
    pub u_pd: f64,
    /// s of eq. 26.
    pub sliding_surface: f64,
}

/// Simulink's sign: −1, 0 or +1.
pub fn sign(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// k_a of eq. 24: k_a+ when the selecting signal is positive, else k_a−.
pub fn ka_select(selector: f64, ka_pos: f64, ka_neg: f64) -> f64 {
    if selector > 0.0 {
        ka_pos
    } else {
        ka_neg
    }
}

/// Sliding surface s = ė + k_e·e (eq. 26).
pub fn sliding_surface(de: f64, e: f64, k_e: f64) -> f64 {
    de + k_e * e
}

impl OuterConfig {
    pub fn validate(
        &self,
        c: &crate::scenario::Check,
    ) -> Result<(), crate::scenario::ScenarioError> {
        for (f, v) in [
            ("z_ref", self.z_ref),
            ("kp1", self.kp1),
            ("kd1", self.kd1),
            ("ka_pos", self.ka_pos),
            ("ka_neg", self.ka_neg),
            ("k_e", self.k_e),
            ("k_s", self.k_s),
        ] {
            c.finite(f, v)?;
        }
        c.limit("v_ref_limit", self.v_ref_limit)?;
        c.limit("v_ref_limit_ftc", self.v_ref_limit_ftc)?;
        c.limit("feedback_timeout_s", self.feedback_timeout_s)
    }
}

impl InnerConfig {
    pub fn validate(
        &self,
        c: &crate::scenario::Check,
    ) -> Result<(), crate::scenario::ScenarioError> {
        c.finite("kp2", self.kp2)?;
        c.finite("ki2", self.ki2)?;
        c.pos("mass", self.mass)?;
        c.pos("gravity", self.gravity)?;
        c.limit("u_v_limit", self.u_v_limit)?;
        c.limit("v_cmd_limit", self.v_cmd_limit)
    }
}

pub struct OuterLaw {
    cfg: OuterConfig,
    law: Law,
    tick_ns: u64,
    nominal_dt: f64,
    pub(crate) last_tick: Option<u64>,
    pub(crate) e_prev: f64,
    pub(crate) e_prev_smc: f64,
}

impl OuterLaw {
    /// `period_s` is the nominal outer period, used for the first derivative.
    pub fn new(cfg: OuterConfig, law: Law, tick_ns: u64, period_s: f64) -> Self {
        Self {
            cfg,
            law,
            tick_ns,
            nominal_dt: period_s,
            last_tick: None,
            e_prev: 0.0,
            e_prev_smc: 0.0,
        }
    }

    pub fn law(&self) -> Law {
        self.law
    }

    pub fn step(&mut self, inp: OuterInput) -> OuterOutput {
        let c = &self.cfg;
        let e = c.z_ref - inp.y_v;
        let dt = match self.last_tick {
            Some(t) => ((inp.tick - t) as u128 * self.tick_ns as u128) as f64 / 1e9,
            None => {
                // e_prev starts at e(0): the first PD derivative is 0
                self.e_prev = e;
                self.nominal_dt
            }
        };
        self.last_tick = Some(inp.tick);
        // eq. 18, ż_ref = 0
        let u_pd = c.kp1 * e + c.kd1 * (e - self.e_prev) / dt;
        // eq. 26–27, z̈_ref = 0; e_prev,smc starts at 0
        let de = (e - self.e_prev_smc) / dt;
        let s = sliding_surface(de, e, c.k_e);
        self.e_prev = e;
        self.e_prev_smc = e;

        let u_nom = u_pd.clamp(-c.v_ref_limit, c.v_ref_limit);
        let (v_ref, mode) = if inp.feedback_age_s > c.feedback_timeout_s {
            (0.0, Mode::Stopped)
        } else if !inp.status.fault {
            (u_nom, Mode::Nominal)
        } else {
            match self.law {
                Law::Pd => (u_nom, Mode::Nominal),
                Law::Ftc1 => {
                    let sel = match c.ka_sign {
                        KaSign::R2 => inp.status.r2,
                        KaSign::DyR => inp.dy_r,
                    };
                    // eq. 23–24: u_a = k_a·r2
                    let u = u_nom + ka_select(sel, c.ka_pos, c.ka_neg) * inp.status.r2;
                    (u.clamp(-c.v_ref_limit_ftc, c.v_ref_limit_ftc), Mode::Ftc1)
                }
                Law::Ftc2 => {
                    let ks = match c.smc_sign {
                        SmcSign::Minus => -c.k_s,
                        SmcSign::Plus => c.k_s,
                    };
                    let u = c.k_e * de + ks * sign(s);
                    (u.clamp(-c.v_ref_limit_ftc, c.v_ref_limit_ftc), Mode::Ftc2)
                }
            }
        };
        OuterOutput {
            v_ref,
            mode,
            e,
            u_pd,
            sliding_surface: s,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InnerConfig {
    /// PI gains of eq. 19.
    pub kp2: f64,
    pub ki2: f64,
    /// |u_v| limit [m/s²] (g/2 in the model); inf = none.
    pub u_v_limit: f64,
    /// |v_cmd| limit on the filtered reference [m/s]; inf = none.
    pub v_cmd_limit: f64,
    /// Mass and gravity for u_z = m·(g + u_v) (eq. 4).
    pub mass: f64,
    pub gravity: f64,
}

impl Default for InnerConfig {
    fn default() -> Self {
        Self {
            kp2: 10.0,
            ki2: 10.0,
            u_v_limit: 9.81 / 2.0,
            v_cmd_limit: 1.0,
            mass: 0.5,
            gravity: 9.81,
        }
    }
}

#[derive(Clone, Copy, Debug)]
pub struct InnerInput {
    /// Range reading y [m] (faulty).
    pub y_range: f64,
    /// Velocity reference the inner loop tracks (x_f, or v_ref) [m/s].
    pub v_cmd: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct InnerOutput {
    pub u_v: f64,
    /// Thrust command u_z [N].
    pub u_z: f64,
    /// dy = (y − y_prev)/T_v.
    pub dy: f64,
}

/// Inner velocity PI of eq. 19 on the differentiated range reading.
pub struct InnerPi {
    cfg: InnerConfig,
    dt: f64,
    pub(crate) y_prev: f64,
    pub(crate) integral: f64,
}

impl InnerPi {
    /// `y0` is the previous reading at start (z(0) in the model).
    pub fn new(cfg: InnerConfig, tick_s: f64, y0: f64) -> Self {
        Self {
            cfg,
            dt: tick_s,
            y_prev: y0,
            integral: 0.0,
        }
    }

    pub fn integral(&self) -> f64 {
        self.integral
    }

    /// Its thrust while its range input is down: the integral's, without
    /// integrating or differentiating a reading that does not change.
    pub fn hold(&self) -> InnerOutput {
        let c = &self.cfg;
        let u_v = self.integral.clamp(-c.u_v_limit, c.u_v_limit);
        InnerOutput {
            u_v,
            u_z: c.mass * (c.gravity + u_v),
            dy: 0.0,
        }
    }

    pub fn step(&mut self, inp: InnerInput) -> InnerOutput {
        self.step_over(inp, 1)
    }

    /// A step whose reading comes `ticks` ticks after the last one used (its
    /// inputs in between were rejected): the derivative spans them.
    pub fn step_over(&mut self, inp: InnerInput, ticks: u64) -> InnerOutput {
        let c = &self.cfg;
        let dy = if ticks <= 1 {
            (inp.y_range - self.y_prev) / self.dt
        } else {
            (inp.y_range - self.y_prev) / (self.dt * ticks as f64)
        };
        self.y_prev = inp.y_range;
        let v_cmd = inp.v_cmd.clamp(-c.v_cmd_limit, c.v_cmd_limit);
        let e_v = v_cmd - dy;
        let u_v = (c.kp2 * e_v + self.integral).clamp(-c.u_v_limit, c.u_v_limit);
        // forward Euler, no anti-windup
        self.integral += c.ki2 * self.dt * e_v;
        InnerOutput {
            u_v,
            u_z: c.mass * (c.gravity + u_v),
            dy,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn status(r2: f64, fault: bool) -> FaultStatus {
        FaultStatus {
            r1: 0.0,
            r2,
            j_eval: 0.0,
            fault,
        }
    }

    #[test]
    fn ka_selection_by_sign() {
        assert_eq!(ka_select(0.1, 0.3, 0.1), 0.3);
        assert_eq!(ka_select(-0.1, 0.3, 0.1), 0.1);
        assert_eq!(ka_select(0.0, 0.3, 0.1), 0.1);
        let cfg = OuterConfig::default();
        let run = |r2: f64| {
            let mut o = OuterLaw::new(cfg.clone(), Law::Ftc1, 10_000_000, 0.05);
            o.step(OuterInput {
                tick: 0,
                y_v: 0.5,
                feedback_age_s: 0.0,
                status: status(r2, true),
                dy_r: 0.0,
            })
        };
        // e = 0, so v_ref = k_a·r2
        assert!((run(0.5).v_ref - 0.15).abs() < 1e-15);
        assert!((run(-0.5).v_ref + 0.05).abs() < 1e-15);
        assert_eq!(run(0.5).mode, Mode::Ftc1);
    }

    #[test]
    fn pd_by_hand_and_switching() {
        let mut o = OuterLaw::new(OuterConfig::default(), Law::Ftc1, 10_000_000, 0.05);
        let a = o.step(OuterInput {
            tick: 0,
            y_v: 1.0,
            feedback_age_s: 0.0,
            status: status(0.0, false),
            dy_r: 0.0,
        });
        assert_eq!(a.u_pd, -0.5, "first derivative is 0");
        let b = o.step(OuterInput {
            tick: 5,
            y_v: 0.9,
            feedback_age_s: 0.0,
            status: status(0.0, false),
            dy_r: 0.0,
        });
        // e = −0.4, de = 0.1/0.05 = 2: −0.4 + 0.1·2
        assert!((b.u_pd - (-0.2)).abs() < 1e-12);
        assert_eq!(b.mode, Mode::Nominal);
        assert_eq!(b.v_ref, b.u_pd);
    }

    #[test]
    fn sliding_surface_sign_and_smc_law() {
        assert_eq!(sliding_surface(0.2, -0.1, 1.7), 0.2 - 0.17);
        assert!(sliding_surface(-0.2, 0.1, 1.7) < 0.0);
        let cfg = OuterConfig::default();
        let mut o = OuterLaw::new(cfg.clone(), Law::Ftc2, 10_000_000, 0.05);
        o.step(OuterInput {
            tick: 0,
            y_v: 0.5,
            feedback_age_s: 0.0,
            status: status(0.0, false),
            dy_r: 0.0,
        });
        // e goes 0 -> −0.01: de = −0.2, s = −0.2 − 0.017 < 0
        let out = o.step(OuterInput {
            tick: 5,
            y_v: 0.51,
            feedback_age_s: 0.0,
            status: status(0.1, true),
            dy_r: 0.0,
        });
        assert!(out.sliding_surface < 0.0);
        // model sign: u = k_e·de − k_s·sign(s) = −0.34 + 0.01
        assert!((out.v_ref - (1.7 * -0.2 + 0.01)).abs() < 1e-12);
        assert_eq!(out.mode, Mode::Ftc2);
        let mut p = OuterLaw::new(
            OuterConfig {
                smc_sign: SmcSign::Plus,
                ..cfg
            },
            Law::Ftc2,
            10_000_000,
            0.05,
        );
        p.step(OuterInput {
            tick: 0,
            y_v: 0.5,
            feedback_age_s: 0.0,
            status: status(0.0, false),
            dy_r: 0.0,
        });
        let out = p.step(OuterInput {
            tick: 5,
            y_v: 0.51,
            feedback_age_s: 0.0,
            status: status(0.1, true),
            dy_r: 0.0,
        });
        assert!(
            (out.v_ref - (1.7 * -0.2 - 0.01)).abs() < 1e-12,
            "eq. 27 as printed"
        );
    }

    #[test]
    fn stale_feedback_stops_the_controller() {
        let cfg = OuterConfig {
            feedback_timeout_s: 0.5,
            ..Default::default()
        };
        let mut o = OuterLaw::new(cfg, Law::Pd, 10_000_000, 0.05);
        let out = o.step(OuterInput {
            tick: 0,
            y_v: 1.0,
            feedback_age_s: 0.6,
            status: status(0.0, false),
            dy_r: 0.0,
        });
        assert_eq!((out.v_ref, out.mode), (0.0, Mode::Stopped));
    }

    #[test]
    fn pi_clamp() {
        let mut pi = InnerPi::new(InnerConfig::default(), 0.01, 1.0);
        // v_cmd clamps to −1; dy = 0; e_v = −1; kp·e_v = −10 clamps to −g/2
        let o = pi.step(InnerInput {
            y_range: 1.0,
            v_cmd: -3.0,
        });
        assert_eq!(o.u_v, -9.81 / 2.0);
        assert!((o.u_z - 0.5 * (9.81 - 4.905)).abs() < 1e-12);
        assert!(
            (pi.integral() + 10.0 * 0.01).abs() < 1e-15,
            "the integral winds up unclamped"
        );
        // inside the limits: e_v = 0.1 - 0 -> u = 1 + I
        let mut pi = InnerPi::new(InnerConfig::default(), 0.01, 1.0);
        let o = pi.step(InnerInput {
            y_range: 1.0,
            v_cmd: 0.1,
        });
        assert!((o.u_v - 1.0).abs() < 1e-12);
        let mut lit = InnerPi::new(
            InnerConfig {
                u_v_limit: f64::INFINITY,
                v_cmd_limit: f64::INFINITY,
                ..Default::default()
            },
            0.01,
            1.0,
        );
        assert_eq!(
            lit.step(InnerInput {
                y_range: 1.0,
                v_cmd: -3.0
            })
            .u_v,
            -30.0
        );
    }
}
