//! Altimeter fault library (eq. 13: y_r = z + δ) and the two uniform
//! generators: the Simulink-exact one of REFERENCE-MODEL.md and PCG.

use crate::rng::Pcg64;
use rand_core::{RngCore, SeedableRng};
use serde::{Deserialize, Serialize};

/// Which uniform generator drives random faults.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum RngKind {
    /// Simulink's Uniform Random Number block (Park–Miller minimal standard).
    #[default]
    Simulink,
    /// PCG-64, for Monte-Carlo campaigns.
    Pcg,
}

/// Park–Miller "minimal standard" generator, x ← 16807·x mod (2³¹ − 1),
/// seeded as Simulink's Uniform Random Number block seeds it.
#[derive(Clone, Debug)]
pub struct SimulinkUniform {
    x: u32,
}

const PM_A: i64 = 16807;
const PM_M: i64 = 2_147_483_647;
const PM_Q: i64 = 127_773;
const PM_R: i64 = 2836;

impl SimulinkUniform {
    pub fn new(seed: u32) -> Self {
        let s = seed;
        let a = s >> 16;
        let b = s & 0x8000;
        let mut x = ((s.wrapping_sub(a << 16)).wrapping_add(b) << 16)
            .wrapping_add(b)
            .wrapping_add(a);
        if x < 1 {
            x = 1_144_108_930;
        }
        x = x.min(2_147_483_646);
        Self { x }
    }

    pub fn state(&self) -> u32 {
        self.x
    }

    /// One step by Schrage's method, which never overflows 32 bits.
    pub fn step_schrage(x: u32) -> u32 {
        let x = x as i64;
        let hi = x / PM_Q;
        let lo = x % PM_Q;
        let mut t = PM_A * lo - PM_R * hi;
        if t < 0 {
            t += PM_M;
        }
        t as u32
    }

    /// A draw in (0, 1), taken after the step.
    pub fn next_f64(&mut self) -> f64 {
        self.x = Self::step_schrage(self.x);
        self.x as f64 * 4.656_612_875_245_797e-10
    }
}

/// A uniform source of either kind.
#[derive(Clone, Debug)]
pub enum Uniform {
    Simulink(SimulinkUniform),
    Pcg(Pcg64),
}

impl Uniform {
    /// `stream` separates independent consumers of one seed.
    pub fn new(kind: RngKind, seed: u64, stream: u64) -> Self {
        match kind {
            RngKind::Simulink => Uniform::Simulink(SimulinkUniform::new(
                (seed as u32).wrapping_add(stream as u32),
            )),
            RngKind::Pcg => Uniform::Pcg(pcg(seed, stream)),
        }
    }

    pub fn next_f64(&mut self) -> f64 {
        match self {
            Uniform::Simulink(g) => g.next_f64(),
            Uniform::Pcg(g) => (g.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64),
        }
    }
}

/// A PCG-64 stream for (seed, stream).
pub fn pcg(seed: u64, stream: u64) -> Pcg64 {
    let mut s = [0u8; 32];
    s[..8].copy_from_slice(&seed.to_le_bytes());
    s[16..24].copy_from_slice(&stream.wrapping_mul(0x9E37_79B9_7F4A_7C15).to_le_bytes());
    Pcg64::from_seed(s)
}

/// One fault of the library. Times are in seconds; windows are closed,
/// `[start, end]`, unless `include_end` is false.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum FaultSpec {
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
    /// The sensor reads a fixed value on the window.
    StuckAt { start: f64, end: f64, value: f64 },
    /// The sensor delivers no new value on the window; the consumer holds the last.
    Dropout { start: f64, end: f64 },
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

/// What the fault model does to one reading.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct FaultEffect {
    /// Additive fault δ [m].
    pub delta: f64,
    /// Replace the reading with this value.
    pub stuck: Option<f64>,
    /// No new reading.
    pub dropout: bool,
}

impl FaultEffect {
    pub fn active(&self) -> bool {
        self.delta != 0.0 || self.stuck.is_some() || self.dropout
    }
}

#[derive(Clone, Debug)]
struct Window {
    first: u64,
    last: u64,
}

impl Window {
    fn new(start: f64, end: f64, include_end: bool, tick_s: f64) -> Self {
        let first = (start / tick_s - 1e-9).ceil().max(0.0) as u64;
        let last_f = (end / tick_s + 1e-9).floor();
        let last = if include_end || (last_f * tick_s - end).abs() > 1e-9 * tick_s.max(1.0) {
            last_f
        } else {
            last_f - 1.0
        };
        Self {
            first,
            last: last.max(-1.0) as u64,
        }
    }
    fn contains(&self, k: u64) -> bool {
        k >= self.first && k <= self.last
    }
}

/// A redrawn uniform: draw j serves ticks j·n … j·n + n − 1.
#[derive(Clone, Debug)]
struct Redraw {
    ticks: u64,
    /// First tick that needs the next draw.
    next: u64,
    value: f64,
    gen: Uniform,
}

impl Redraw {
    fn new(redraw_s: f64, tick_s: f64, gen: Uniform) -> Self {
        Self {
            ticks: ((redraw_s / tick_s).round() as u64).max(1),
            next: 0,
            value: 0.0,
            gen,
        }
    }
    #[inline]
    fn at(&mut self, k: u64) -> f64 {
        // draws advance with time from t = 0, one per period, used or not
        while k >= self.next {
            self.value = self.gen.next_f64();
            self.next += self.ticks;
        }
        self.value
    }
}

#[derive(Clone, Debug)]
enum Active {
    Bursts {
        lo: f64,
        hi: f64,
        windows: Vec<Window>,
        draw: Redraw,
    },
    Step {
        w: Window,
        magnitude: f64,
    },
    Ramp {
        w: Window,
        start: f64,
        rate: f64,
    },
    Stuck {
        w: Window,
        value: f64,
    },
    Dropout {
        w: Window,
    },
    Ground {
        w: Window,
        below_z: f64,
        gain: f64,
        exponent: f64,
        jitter_lo: f64,
        draw: Redraw,
    },
}

/// Checks every fault of a scenario (`c` is the `faults` table).
pub fn validate_faults(
    faults: &[FaultSpec],
    c: &crate::scenario::Check,
) -> Result<(), crate::scenario::ScenarioError> {
    // a cap that keeps the sensors node's snapshot fixed-size
    if faults.len() > MAX_FAULTS {
        return Err(c.bad(
            "",
            format!(
                "{} faults; a scenario holds at most {MAX_FAULTS}",
                faults.len()
            ),
        ));
    }
    for (n, f) in faults.iter().enumerate() {
        f.validate(&c.at(&n.to_string()))?;
    }
    Ok(())
}

impl FaultSpec {
    pub fn validate(
        &self,
        c: &crate::scenario::Check,
    ) -> Result<(), crate::scenario::ScenarioError> {
        let window = |a: f64, b: f64| -> Result<(), crate::scenario::ScenarioError> {
            c.finite("start", a)?;
            c.finite("end", b)?;
            if a > b {
                return Err(c.bad("start", format!("start {a} s is after end {b} s")));
            }
            Ok(())
        };
        match self {
            FaultSpec::UniformBursts {
                lo,
                hi,
                redraw_s,
                windows,
                ..
            } => {
                c.finite("lo", *lo)?;
                c.finite("hi", *hi)?;
                c.pos("redraw_s", *redraw_s)?;
                for w in windows {
                    window(w[0], w[1]).map_err(|_| {
                        c.bad(
                            "windows",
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
                c.finite("magnitude", *magnitude)?;
            }
            FaultSpec::Ramp { start, end, rate } => {
                window(*start, *end)?;
                c.finite("rate", *rate)?;
            }
            FaultSpec::StuckAt { start, end, value } => {
                window(*start, *end)?;
                c.finite("value", *value)?;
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
                c.pos("below_z", *below_z)?;
                c.finite("gain", *gain)?;
                c.pos("exponent", *exponent)?;
                c.pos("redraw_s", *redraw_s)?;
                if !(0.0..=1.0).contains(jitter_lo) {
                    return Err(c.bad("jitter_lo", format!("must be in [0, 1], got {jitter_lo}")));
                }
            }
        }
        Ok(())
    }
}

/// Most faults of one scenario: the snapshot of a sensors node is fixed-size.
pub const MAX_FAULTS: usize = 8;

/// The state of one fault's random draw: the tick that needs the next draw,
/// the value in force and the generator's words (zero for a fault without one).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct DrawState {
    pub next: u64,
    pub value: f64,
    pub gen: [u64; 4],
}

impl Redraw {
    fn state(&self) -> DrawState {
        DrawState {
            next: self.next,
            value: self.value,
            gen: match &self.gen {
                Uniform::Simulink(g) => [g.x as u64, 0, 0, 0],
                Uniform::Pcg(g) => g.words(),
            },
        }
    }

    fn set_state(&mut self, d: &DrawState) {
        self.next = d.next;
        self.value = d.value;
        match &mut self.gen {
            Uniform::Simulink(g) => g.x = d.gen[0] as u32,
            Uniform::Pcg(g) => *g = Pcg64::from_words(d.gen),
        }
    }
}

/// The fault model: a sum of library faults, evaluated once per tick.
#[derive(Clone, Debug)]
pub struct FaultModel {
    faults: Vec<Active>,
    tick_s: f64,
}

/// Inputs of one evaluation: the tick and the true height.
#[derive(Clone, Copy, Debug)]
pub struct FaultInput {
    pub tick: u64,
    pub z: f64,
}

impl FaultModel {
    /// The random draws' states, by fault index.
    pub fn draws(&self) -> [DrawState; MAX_FAULTS] {
        let mut d = [DrawState::default(); MAX_FAULTS];
        for (o, f) in d.iter_mut().zip(&self.faults) {
            if let Active::Bursts { draw, .. } | Active::Ground { draw, .. } = f {
                *o = draw.state();
            }
        }
        d
    }

    pub fn set_draws(&mut self, d: &[DrawState; MAX_FAULTS]) {
        for (f, s) in self.faults.iter_mut().zip(d) {
            if let Active::Bursts { draw, .. } | Active::Ground { draw, .. } = f {
                draw.set_state(s);
            }
        }
    }

    pub fn new(specs: &[FaultSpec], rng: RngKind, seed: u64, tick_s: f64) -> Self {
        let faults = specs
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let gen = || Uniform::new(rng, seed, i as u64);
                let w = |a: f64, b: f64| Window::new(a, b, true, tick_s);
                match s {
                    FaultSpec::UniformBursts {
                        lo,
                        hi,
                        redraw_s,
                        windows,
                        include_end,
                    } => Active::Bursts {
                        lo: *lo,
                        hi: *hi,
                        windows: windows
                            .iter()
                            .map(|[a, b]| Window::new(*a, *b, *include_end, tick_s))
                            .collect(),
                        draw: Redraw::new(*redraw_s, tick_s, gen()),
                    },
                    FaultSpec::Step {
                        start,
                        end,
                        magnitude,
                    } => Active::Step {
                        w: w(*start, *end),
                        magnitude: *magnitude,
                    },
                    FaultSpec::Ramp { start, end, rate } => Active::Ramp {
                        w: w(*start, *end),
                        start: *start,
                        rate: *rate,
                    },
                    FaultSpec::StuckAt { start, end, value } => Active::Stuck {
                        w: w(*start, *end),
                        value: *value,
                    },
                    FaultSpec::Dropout { start, end } => Active::Dropout { w: w(*start, *end) },
                    FaultSpec::GroundEffect {
                        start,
                        end,
                        below_z,
                        gain,
                        exponent,
                        redraw_s,
                        jitter_lo,
                    } => Active::Ground {
                        w: w(*start, *end),
                        below_z: *below_z,
                        gain: *gain,
                        exponent: *exponent,
                        jitter_lo: *jitter_lo,
                        draw: Redraw::new(*redraw_s, tick_s, gen()),
                    },
                }
            })
            .collect();
        Self { faults, tick_s }
    }

    /// Fault effect at tick k. Must be called once per tick in order: random
    /// draws advance with time, from t = 0, whether or not a window is open.
    pub fn step(&mut self, inp: FaultInput) -> FaultEffect {
        let k = inp.tick;
        let mut out = FaultEffect::default();
        for f in &mut self.faults {
            match f {
                Active::Bursts {
                    lo,
                    hi,
                    windows,
                    draw,
                } => {
                    let u = draw.at(k);
                    if windows.iter().any(|w| w.contains(k)) {
                        out.delta += *lo + (*hi - *lo) * u;
                    }
                }
                Active::Step { w, magnitude } => {
                    if w.contains(k) {
                        out.delta += *magnitude;
                    }
                }
                Active::Ramp { w, start, rate } => {
                    if w.contains(k) {
                        out.delta += *rate * (k as f64 * self.tick_s - *start);
                    }
                }
                Active::Stuck { w, value } => {
                    if w.contains(k) {
                        out.stuck = Some(*value);
                    }
                }
                Active::Dropout { w } => {
                    if w.contains(k) {
                        out.dropout = true;
                    }
                }
                Active::Ground {
                    w,
                    below_z,
                    gain,
                    exponent,
                    jitter_lo,
                    draw,
                } => {
                    let u = draw.at(k);
                    if w.contains(k) && inp.z < *below_z {
                        let depth = ((*below_z - inp.z) / *below_z).clamp(0.0, 1.0);
                        let scale = *jitter_lo + (1.0 - *jitter_lo) * u;
                        out.delta += *gain * depth.powf(*exponent) * scale;
                    }
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn simulink_seed_zero_first_draws() {
        let mut g = SimulinkUniform::new(0);
        assert_eq!(g.state(), 1_144_108_930);
        assert_eq!(g.next_f64(), 0.21895918632809036);
        assert_eq!(g.next_f64(), 0.04704461621448613);
        assert_eq!(g.next_f64(), 0.678864716868319);
        assert_eq!(SimulinkUniform::new(1).next_f64(), 0.5129089357857168);
    }

    #[test]
    fn schrage_equals_plain_64_bit_arithmetic() {
        let mut x = SimulinkUniform::new(12345).state();
        for _ in 0..100_000 {
            let plain = ((x as u64 * 16807) % 2_147_483_647) as u32;
            let s = SimulinkUniform::step_schrage(x);
            assert_eq!(s, plain);
            x = s;
        }
        for x in [1u32, 2, 127_773, 127_774, 2_147_483_646] {
            assert_eq!(
                SimulinkUniform::step_schrage(x) as u64,
                (x as u64 * 16807) % 2_147_483_647
            );
        }
    }

    fn paper_bursts(include_end: bool) -> FaultSpec {
        FaultSpec::UniformBursts {
            lo: 0.01,
            hi: 0.2,
            redraw_s: 0.2,
            windows: vec![[5.0, 6.0], [15.0, 17.0], [25.0, 28.0]],
            include_end,
        }
    }

    #[test]
    fn bursts_draw_from_time_zero_and_respect_windows() {
        let mut m = FaultModel::new(&[paper_bursts(true)], RngKind::Simulink, 0, 0.01);
        let mut g = SimulinkUniform::new(0);
        let draws: Vec<f64> = (0..150).map(|_| g.next_f64()).collect();
        let d: Vec<f64> = (0..=3000)
            .map(|k| m.step(FaultInput { tick: k, z: 0.5 }).delta)
            .collect();
        assert_eq!(d[499], 0.0);
        assert_eq!(d[500], 0.01 + 0.19 * draws[25]);
        assert_eq!(d[519], 0.01 + 0.19 * draws[25]);
        assert_eq!(d[520], 0.01 + 0.19 * draws[26]);
        assert_eq!(d[600], 0.01 + 0.19 * draws[30]);
        assert_eq!(d[601], 0.0);
        assert_eq!(d[2800], 0.01 + 0.19 * draws[140]);
        let mut open = FaultModel::new(&[paper_bursts(false)], RngKind::Simulink, 0, 0.01);
        let d2: Vec<f64> = (0..=3000)
            .map(|k| open.step(FaultInput { tick: k, z: 0.5 }).delta)
            .collect();
        assert_eq!(d2[599], d[599]);
        assert_eq!(d2[600], 0.0);
        assert_eq!(d2[2800], 0.0);
    }

    #[test]
    fn library_shapes() {
        let specs = vec![
            FaultSpec::Ramp {
                start: 1.0,
                end: 2.0,
                rate: 0.5,
            },
            FaultSpec::Step {
                start: 3.0,
                end: 3.5,
                magnitude: -0.1,
            },
        ];
        let mut m = FaultModel::new(&specs, RngKind::Pcg, 7, 0.01);
        let d: Vec<f64> = (0..400)
            .map(|k| m.step(FaultInput { tick: k, z: 1.0 }).delta)
            .collect();
        assert_eq!(d[99], 0.0);
        assert!((d[150] - 0.25).abs() < 1e-12);
        assert_eq!(d[300], -0.1, "a downward step");
        assert_eq!(d[351], 0.0);
        let mut s = FaultModel::new(
            &[
                FaultSpec::StuckAt {
                    start: 0.0,
                    end: 1.0,
                    value: 0.7,
                },
                FaultSpec::Dropout {
                    start: 2.0,
                    end: 2.0,
                },
            ],
            RngKind::Pcg,
            0,
            0.01,
        );
        assert_eq!(s.step(FaultInput { tick: 50, z: 1.0 }).stuck, Some(0.7));
        assert!(!s.step(FaultInput { tick: 150, z: 1.0 }).active());
        assert!(s.step(FaultInput { tick: 200, z: 1.0 }).dropout);
    }

    #[test]
    fn ground_effect_fault_grows_as_height_falls() {
        let spec = FaultSpec::GroundEffect {
            start: 0.0,
            end: 100.0,
            below_z: 0.6,
            gain: 0.3,
            exponent: 1.0,
            redraw_s: 0.2,
            jitter_lo: 1.0,
        };
        let mut m = FaultModel::new(&[spec], RngKind::Pcg, 0, 0.01);
        assert_eq!(m.step(FaultInput { tick: 0, z: 0.7 }).delta, 0.0);
        let a = m.step(FaultInput { tick: 1, z: 0.45 }).delta;
        let b = m.step(FaultInput { tick: 2, z: 0.30 }).delta;
        assert!((a - 0.3 * 0.25).abs() < 1e-12);
        assert!((b - 0.3 * 0.5).abs() < 1e-12);
    }

    #[test]
    fn pcg_is_seeded_and_distinct() {
        let a: Vec<f64> = {
            let mut u = Uniform::new(RngKind::Pcg, 3, 0);
            (0..5).map(|_| u.next_f64()).collect()
        };
        let b: Vec<f64> = {
            let mut u = Uniform::new(RngKind::Pcg, 3, 0);
            (0..5).map(|_| u.next_f64()).collect()
        };
        let c: Vec<f64> = {
            let mut u = Uniform::new(RngKind::Pcg, 4, 0);
            (0..5).map(|_| u.next_f64()).collect()
        };
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert!(a.iter().all(|x| (0.0..1.0).contains(x)));
    }
}
