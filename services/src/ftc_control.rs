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

/// Simulink's sign: −1, 0 or +1 (0 for NaN), as two selects.
#[inline(always)]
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
#[inline(always)]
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
    pub fn validate(&self, c: &crate::check::Check) -> Result<(), crate::check::ScenarioError> {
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
    pub fn validate(&self, c: &crate::check::Check) -> Result<(), crate::check::ScenarioError> {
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
    gains: OuterGains,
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
        let gains = OuterGains::of(&cfg);
        Self {
            gains,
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

    pub fn z_ref(&self) -> f64 {
        self.cfg.z_ref
    }

    /// A new height reference: the error's memory carries over, so that
    /// the PD's derivative sees the step in z_ref once, as eq. 18 would.
    pub fn set_z_ref(&mut self, z_ref: f64) {
        self.cfg.z_ref = z_ref;
    }

    /// Another law of eq. 17 in flight. Every state carries over: the last
    /// tick and both error memories (e_prev of eq. 18, of eq. 26) are of the
    /// same error whatever the law; only the FTC term in force changes.
    pub fn set_law(&mut self, law: Law) {
        self.law = law;
    }

    pub fn step(&mut self, inp: OuterInput) -> OuterOutput {
        let t = self.admit(&inp);
        let [v_ref, u_pd, s] = outer_text(&self.gains, t);
        self.e_prev = t.e;
        self.e_prev_smc = t.e;
        OuterOutput {
            v_ref,
            mode: mode_of(t.stopped, t.law, self.law),
            e: t.e,
            u_pd,
            sliding_surface: s,
        }
    }

    /// The step's bookkeeping, before its arithmetic: the derivative's
    /// interval and its first value, the stop and the law in force.
    #[inline(always)]
    fn admit(&mut self, inp: &OuterInput) -> OuterTick {
        let c = &self.cfg;
        let e = c.z_ref - inp.y_v;
        let dt = match self.last_tick {
            // a u64 product when it fits: the same f64, without u128's library call
            Some(t) => match (inp.tick - t).checked_mul(self.tick_ns) {
                Some(ns) => ns as f64 / 1e9,
                None => ((inp.tick - t) as u128 * self.tick_ns as u128) as f64 / 1e9,
            },
            None => {
                // e_prev starts at e(0): the first PD derivative is 0
                self.e_prev = e;
                self.nominal_dt
            }
        };
        self.last_tick = Some(inp.tick);
        OuterTick {
            e,
            e_prev: self.e_prev,
            e_prev_smc: self.e_prev_smc,
            dt,
            stopped: (inp.feedback_age_s > c.feedback_timeout_s) as u64,
            // eq. 17: the FTC term only while a fault is flagged
            law: if inp.status.fault { self.law as u64 } else { 0 },
            sel: match c.ka_sign {
                KaSign::R2 => inp.status.r2,
                KaSign::DyR => inp.dy_r,
            },
            r2: inp.status.r2,
        }
    }
}

/// The outer law's constants as its one text reads them.
#[derive(Clone, Copy, Debug, PartialEq)]
struct OuterGains {
    kp1: f64,
    kd1: f64,
    ka_pos: f64,
    ka_neg: f64,
    k_e: f64,
    /// ∓k_s of eq. 27, by `smc_sign`.
    ks: f64,
    v_ref_limit: f64,
    v_ref_limit_ftc: f64,
}

impl OuterGains {
    fn of(c: &OuterConfig) -> Self {
        Self {
            kp1: c.kp1,
            kd1: c.kd1,
            ka_pos: c.ka_pos,
            ka_neg: c.ka_neg,
            k_e: c.k_e,
            ks: match c.smc_sign {
                SmcSign::Minus => -c.k_s,
                SmcSign::Plus => c.k_s,
            },
            v_ref_limit: c.v_ref_limit,
            v_ref_limit_ftc: c.v_ref_limit_ftc,
        }
    }
}

/// What one release gives the outer law's arithmetic.
#[derive(Clone, Copy, Debug)]
struct OuterTick {
    e: f64,
    e_prev: f64,
    e_prev_smc: f64,
    dt: f64,
    /// Feedback too old: v_ref = 0.
    stopped: u64,
    /// `Law as u64` while a fault is flagged, else 0 (PD).
    law: u64,
    /// The signal that picks k_a± (eq. 24), and r2.
    sel: f64,
    r2: f64,
}

/// One release of the outer law for one flight: PD (eq. 18), FTC1 (eqs.
/// 23–24), FTC2 (eqs. 26–27) and the switch of eq. 17, every branch a
/// select; returns [v_ref, u_pd, s].
#[inline(always)]
fn outer_text(g: &OuterGains, t: OuterTick) -> [f64; 3] {
    use crate::lanes::{clamp, select};
    let e = t.e;
    // eq. 18, ż_ref = 0
    let u_pd = g.kp1 * e + g.kd1 * (e - t.e_prev) / t.dt;
    // eq. 26–27, z̈_ref = 0; e_prev,smc starts at 0
    let de = (e - t.e_prev_smc) / t.dt;
    let s = sliding_surface(de, e, g.k_e);
    let u_nom = clamp(u_pd, -g.v_ref_limit, g.v_ref_limit);
    // eq. 23–24: u_a = k_a·r2
    let u_ftc1 = u_nom + ka_select(t.sel, g.ka_pos, g.ka_neg) * t.r2;
    let u_ftc2 = g.k_e * de + g.ks * sign(s);
    let ftc = clamp(
        select((t.law == Law::Ftc1 as u64) as u64, u_ftc1, u_ftc2),
        -g.v_ref_limit_ftc,
        g.v_ref_limit_ftc,
    );
    let nominal = (t.law == Law::Pd as u64) as u64;
    let v_ref = select(t.stopped, 0.0, select(nominal, u_nom, ftc));
    [v_ref, u_pd, s]
}

/// The mode a release is in (eq. 17).
#[inline(always)]
fn mode_of(stopped: u64, in_force: u64, law: Law) -> Mode {
    if stopped != 0 {
        Mode::Stopped
    } else if in_force == Law::Pd as u64 {
        Mode::Nominal
    } else if law == Law::Ftc1 {
        Mode::Ftc1
    } else {
        Mode::Ftc2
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
    gains: PiGains,
    dt: f64,
    pub(crate) y_prev: f64,
    pub(crate) integral: f64,
}

/// Eq. 19's constants as its one text reads them.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
struct PiGains {
    kp2: f64,
    /// k_i2·T_v, the integral's increment per unit of e_v.
    ki2_dt: f64,
    u_v_limit: f64,
    v_cmd_limit: f64,
    mass: f64,
    gravity: f64,
}

/// One tick of the PI for one flight: a step over `span` seconds since the
/// last reading used, or (`hold`) the thrust of the integral alone, without
/// integrating or differentiating. The one text of the step and the hold;
/// returns [u_v, u_z, dy, y_prev, integral].
#[inline(always)]
fn pi_text(
    g: &PiGains,
    y_prev: f64,
    integral: f64,
    (y, v_cmd, span): (f64, f64, f64),
    hold: u64,
) -> [f64; 5] {
    use crate::lanes::{clamp, select};
    let dy = (y - y_prev) / span;
    let v_cmd = clamp(v_cmd, -g.v_cmd_limit, g.v_cmd_limit);
    let e_v = v_cmd - dy;
    let u_v = clamp(
        select(hold, integral, g.kp2 * e_v + integral),
        -g.u_v_limit,
        g.u_v_limit,
    );
    [
        u_v,
        g.mass * (g.gravity + u_v),
        select(hold, 0.0, dy),
        select(hold, y_prev, y),
        // forward Euler, no anti-windup
        select(hold, integral, integral + g.ki2_dt * e_v),
    ]
}

/// What one tick gives the PI: a reading `ticks` ticks after the last one
/// used, or a hold.
#[derive(Clone, Copy, Debug)]
pub(crate) struct PiTick {
    pub y: f64,
    pub v_cmd: f64,
    pub ticks: u64,
    pub hold: bool,
}

impl InnerPi {
    /// `y0` is the previous reading at start (z(0) in the model).
    pub fn new(c: InnerConfig, tick_s: f64, y0: f64) -> Self {
        let gains = PiGains {
            kp2: c.kp2,
            ki2_dt: c.ki2 * tick_s,
            u_v_limit: c.u_v_limit,
            v_cmd_limit: c.v_cmd_limit,
            mass: c.mass,
            gravity: c.gravity,
        };
        Self {
            gains,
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
    pub fn hold(&mut self) -> InnerOutput {
        self.apply(PiTick {
            y: self.y_prev,
            v_cmd: 0.0,
            ticks: 1,
            hold: true,
        })
    }

    pub fn step(&mut self, inp: InnerInput) -> InnerOutput {
        self.step_over(inp, 1)
    }

    /// A step whose reading comes `ticks` ticks after the last one used (its
    /// inputs in between were rejected): the derivative spans them.
    pub fn step_over(&mut self, inp: InnerInput, ticks: u64) -> InnerOutput {
        self.apply(PiTick {
            y: inp.y_range,
            v_cmd: inp.v_cmd,
            ticks,
            hold: false,
        })
    }

    /// The derivative's span [s] for a reading `ticks` ticks after the last.
    #[inline(always)]
    fn span(&self, ticks: u64) -> f64 {
        if ticks <= 1 {
            self.dt
        } else {
            self.dt * ticks as f64
        }
    }

    pub(crate) fn apply(&mut self, t: PiTick) -> InnerOutput {
        let [u_v, u_z, dy, y_prev, integral] = pi_text(
            &self.gains,
            self.y_prev,
            self.integral,
            (t.y, t.v_cmd, self.span(t.ticks)),
            t.hold as u64,
        );
        self.y_prev = y_prev;
        self.integral = integral;
        InnerOutput { u_v, u_z, dy }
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

    /// Eq. 19 as it was written before the one text: branches and
    /// `f64::clamp`, the reference the step must equal.
    fn pi_by_branches(c: &InnerConfig, dt: f64, st: &mut (f64, f64), t: PiTick) -> (f64, f64) {
        let (y_prev, integral) = st;
        if t.hold {
            let u_v = integral.clamp(-c.u_v_limit, c.u_v_limit);
            return (u_v, c.mass * (c.gravity + u_v));
        }
        let dy = if t.ticks <= 1 {
            (t.y - *y_prev) / dt
        } else {
            (t.y - *y_prev) / (dt * t.ticks as f64)
        };
        *y_prev = t.y;
        let v_cmd = t.v_cmd.clamp(-c.v_cmd_limit, c.v_cmd_limit);
        let e_v = v_cmd - dy;
        let u_v = (c.kp2 * e_v + *integral).clamp(-c.u_v_limit, c.u_v_limit);
        *integral += c.ki2 * dt * e_v;
        (u_v, c.mass * (c.gravity + u_v))
    }

    #[test]
    fn the_pi_equals_eq19_by_branches_bit_for_bit() {
        const WIDTH: usize = 8;
        let mut g = crate::rng::XorShift64(0x2545_f491_4f6c_dd1d);
        let mut draw = move || g.next_f64();
        let bits = |x: f64| if x.is_nan() { u64::MAX } else { x.to_bits() };
        {
            for inf in [false, true] {
                // one set of gains, finite or not
                let cfg = InnerConfig {
                    kp2: 20.0 * draw(),
                    ki2: 20.0 * draw(),
                    u_v_limit: if inf { f64::INFINITY } else { 5.0 * draw() },
                    v_cmd_limit: if inf { f64::INFINITY } else { 2.0 * draw() },
                    mass: 0.1 + draw(),
                    gravity: 9.81,
                };
                let cfgs = vec![cfg; WIDTH];
                let mut alone: Vec<InnerPi> = cfgs
                    .iter()
                    .map(|c| InnerPi::new(c.clone(), 0.01, 0.5))
                    .collect();
                let mut refs: Vec<(f64, f64)> = vec![(0.5, 0.0); WIDTH];
                for k in 0..400usize {
                    let ticks: Vec<PiTick> = (0..WIDTH)
                        .map(|i| PiTick {
                            y: match (k + 3 * i) % 29 {
                                0 => f64::NAN,
                                1 => f64::INFINITY,
                                2 => -0.0,
                                _ => 0.5 + 0.1 * (draw() - 0.5),
                            },
                            v_cmd: 4.0 * (draw() - 0.5),
                            ticks: 1 + (k + i) as u64 % 4 / 3 * (1 + (k % 5) as u64),
                            hold: (k * 7 + i) % 11 == 0,
                        })
                        .collect();
                    for (i, t) in ticks.into_iter().enumerate() {
                        let (ru_v, ru_z) = pi_by_branches(&cfgs[i], 0.01, &mut refs[i], t);
                        let want = [ru_v, ru_z, refs[i].0, refs[i].1].map(bits);
                        let o = alone[i].apply(t);
                        let lone = [o.u_v, o.u_z, alone[i].y_prev, alone[i].integral].map(bits);
                        assert_eq!(lone, want, "tick {k}, flight {i}: {t:?}");
                        // a state gone non-finite stays so: start that flight afresh
                        if !(refs[i].0.is_finite() && refs[i].1.is_finite()) {
                            refs[i] = (0.5, 0.0);
                            alone[i] = InnerPi::new(cfgs[i].clone(), 0.01, 0.5);
                        }
                    }
                }
            }
        }
    }

    /// Eq. 17's law as it was written before the one text: branches,
    /// `f64::clamp`, `sign` and `ka_select`; the reference of the step.
    /// `st` is (last tick, e_prev, e_prev_smc).
    fn outer_by_branches(
        c: &OuterConfig,
        law: Law,
        st: &mut (Option<u64>, f64, f64),
        inp: OuterInput,
    ) -> OuterOutput {
        let e = c.z_ref - inp.y_v;
        let dt = match st.0 {
            Some(t) => ((inp.tick - t) as u128 * 10_000_000u128) as f64 / 1e9,
            None => {
                st.1 = e;
                0.05
            }
        };
        st.0 = Some(inp.tick);
        let u_pd = c.kp1 * e + c.kd1 * (e - st.1) / dt;
        let de = (e - st.2) / dt;
        let s = sliding_surface(de, e, c.k_e);
        (st.1, st.2) = (e, e);
        let u_nom = u_pd.clamp(-c.v_ref_limit, c.v_ref_limit);
        let (v_ref, mode) = if inp.feedback_age_s > c.feedback_timeout_s {
            (0.0, Mode::Stopped)
        } else if !inp.status.fault {
            (u_nom, Mode::Nominal)
        } else {
            match law {
                Law::Pd => (u_nom, Mode::Nominal),
                Law::Ftc1 => {
                    let sel = match c.ka_sign {
                        KaSign::R2 => inp.status.r2,
                        KaSign::DyR => inp.dy_r,
                    };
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

    #[test]
    fn the_outer_laws_equal_eq17_by_branches_bit_for_bit() {
        const WIDTH: usize = 8;
        let mut g = crate::rng::XorShift64(0x9e37_79b9_7f4a_7c15);
        let mut draw = move || g.next_f64();
        let bits = |o: &OuterOutput| {
            [o.v_ref, o.e, o.u_pd, o.sliding_surface].map(|x| {
                if x.is_nan() {
                    u64::MAX
                } else {
                    x.to_bits()
                }
            })
        };
        let mut switched = [0usize; 5];
        {
            for (ka_sign, smc_sign, limited) in [
                (KaSign::R2, SmcSign::Minus, false),
                (KaSign::DyR, SmcSign::Plus, true),
            ] {
                let lim = |x: f64| if limited { x } else { f64::INFINITY };
                let cfg = OuterConfig {
                    ka_sign,
                    smc_sign,
                    v_ref_limit: lim(0.4),
                    v_ref_limit_ftc: lim(0.3),
                    feedback_timeout_s: 0.5,
                    ..Default::default()
                };
                let laws: Vec<Law> = (0..WIDTH).map(|i| Law::ALL[i % 3]).collect();
                let mut alone: Vec<OuterLaw> = laws
                    .iter()
                    .map(|&l| OuterLaw::new(cfg.clone(), l, 10_000_000, 0.05))
                    .collect();
                let mut refs = vec![(None, 0.0, 0.0); WIDTH];
                let mut tick = 0u64;
                for k in 0..300usize {
                    tick += 6 + (k % 2) as u64;
                    let inps: Vec<OuterInput> = (0..WIDTH)
                        .map(|i| OuterInput {
                            tick,
                            y_v: match (k + 5 * i) % 37 {
                                0 => f64::NAN,
                                1 => 0.5, // e = 0: sign 0
                                _ => 0.3 + 0.4 * draw(),
                            },
                            feedback_age_s: if (k + i) % 17 == 0 { 0.6 } else { 0.1 },
                            status: FaultStatus {
                                r1: 0.0,
                                r2: if (k + i) % 13 == 0 { 0.0 } else { draw() - 0.5 },
                                j_eval: 0.0,
                                fault: (k / 7 + i) % 3 != 0,
                            },
                            dy_r: draw() - 0.5,
                        })
                        .collect();
                    for (i, inp) in inps.into_iter().enumerate() {
                        let want = outer_by_branches(&cfg, laws[i], &mut refs[i], inp);
                        let lone = alone[i].step(inp);
                        let at = format!("release {k}, flight {i} ({:?}): {inp:?}", laws[i]);
                        assert_eq!((bits(&lone), lone.mode), (bits(&want), want.mode), "{at}");
                        switched[want.mode as usize] += 1;
                        // a state gone non-finite stays so: start that flight afresh
                        if !(refs[i].1.is_finite() && refs[i].2.is_finite()) {
                            refs[i] = (None, 0.0, 0.0);
                            alone[i] = OuterLaw::new(cfg.clone(), laws[i], 10_000_000, 0.05);
                        }
                    }
                }
            }
        }
        // every mode but the altimeter hold (the node's, not the law's) was met
        assert!(switched[..4].iter().all(|&n| n > 0), "{switched:?}");
    }
}
