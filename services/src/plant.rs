//! The z-axis plant of the authors' model (REFERENCE-MODEL.md): eq. 4 with
//! actuator lag, drag, the ground effect of eq. 32 and the v_ref low-pass,
//! integrated with RK4 between ticks.

use hoverguard_runtime::lanes::Lanes;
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

impl PlantConfig {
    pub fn validate(&self, c: &crate::check::Check) -> Result<(), crate::check::ScenarioError> {
        c.pos("mass", self.mass)?;
        c.pos("gravity", self.gravity)?;
        c.nonneg("drag", self.drag)?;
        c.pos("rotor_radius", self.rotor_radius)?;
        // eq. 32 stays finite only above z = R/4
        if self.ground_effect_z_min_factor.partial_cmp(&1.0) != Some(std::cmp::Ordering::Greater) {
            return Err(c.bad(
                "ground_effect_z_min_factor",
                format!(
                    "must exceed 1 so eq. 32 stays finite, got {}",
                    self.ground_effect_z_min_factor
                ),
            ));
        }
        c.finite_nonneg("actuator_tau", self.actuator_tau)?;
        c.finite_nonneg("vref_filter_tau", self.vref_filter_tau)?;
        c.finite("z0", self.z0)?;
        c.finite("v0", self.v0)?;
        c.finite("thrust0", self.thrust0)?;
        if self.rk4_substeps == 0 {
            return Err(c.bad("rk4_substeps", "must be at least 1"));
        }
        Ok(())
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

/// Constants of the integration, derived once from the configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Coeffs {
    h: f64,
    substeps: u32,
    inv_m: f64,
    b_over_m: f64,
    gravity: f64,
    inv_tau_a: f64,
    inv_tau_f: f64,
    r2_16: f64,
    z_min: f64,
    ground_effect: bool,
}

impl Coeffs {
    /// Every field's bits: two plants whose words are equal step alike.
    fn words(&self) -> [u64; 9] {
        [
            self.h.to_bits(),
            self.substeps as u64 | (self.ground_effect as u64) << 32,
            self.inv_m.to_bits(),
            self.b_over_m.to_bits(),
            self.gravity.to_bits(),
            self.inv_tau_a.to_bits(),
            self.inv_tau_f.to_bits(),
            self.r2_16.to_bits(),
            self.z_min.to_bits(),
        ]
    }

    /// One RK4 sub-step of one plant, [z, v, T, x_f] with inputs (u_z, v_ref):
    /// the one text of the integration, which every layout and SIMD level
    /// runs, so that each plant's arithmetic is the same IEEE operations in
    /// the same order everywhere (no fused multiply-add: Rust never contracts).
    ///
    /// A lone flight is bound by the latency of the (z, v) chain, which holds
    /// the division of eq. 32 at every stage, so the stages are written to keep
    /// that chain short: with T_m = T/m and c = R²/16,
    ///   v' = T_m·z²/(z² − c) − (b/m)·v − g = (T_m − (b/m)·v − g) + T_m·c/(z² − c),
    /// and each stage height z + a·v_s is expanded so that it waits on one
    /// multiply-add after the previous acceleration. T and x_f obey linear
    /// equations of their own and are staged beside the chain.
    #[inline(always)]
    fn substep<const LAG: bool, const GE: bool, const LP: bool>(
        &self,
        s: [f64; 4],
        uz: f64,
        vr: f64,
    ) -> [f64; 4] {
        let h = self.h;
        let (h2, h6) = (0.5 * h, h / 6.0);
        let (hh2, hh, h6h) = (h2 * h2, h * h2, h6 * h);
        let (c, zmin, bm, g, im) = (
            self.r2_16,
            self.z_min,
            self.b_over_m,
            self.gravity,
            self.inv_m,
        );
        // acceleration at height z for thrust stage T (as T/m and T·c/m) and velocity v
        let accel = |z: f64, tm: f64, tmc: f64, v: f64| -> f64 {
            let base = tm - bm * v - g;
            if GE {
                // a compare and a select (a lane mask), not f64::max, whose NaN
                // rule lengthens the chain
                let zc = if z > zmin { z } else { zmin };
                base + tmc / (zc * zc - c)
            } else {
                base
            }
        };
        let [z, v, t, xf] = s;
        // thrust stages: T' = (u_z − T)/τ
        let (t1, t2, t3, t4, t_new) = if LAG {
            let d1 = (uz - t) * self.inv_tau_a;
            let t2 = t + h2 * d1;
            let d2 = (uz - t2) * self.inv_tau_a;
            let t3 = t + h2 * d2;
            let d3 = (uz - t3) * self.inv_tau_a;
            let t4 = t + h * d3;
            let d4 = (uz - t4) * self.inv_tau_a;
            (t, t2, t3, t4, t + h6 * (d1 + 2.0 * d2 + 2.0 * d3 + d4))
        } else {
            (uz, uz, uz, uz, uz)
        };
        let (m1, m2, m3, m4) = (t1 * im, t2 * im, t3 * im, t4 * im);
        let zv = z + h2 * v;
        let a1 = accel(z, m1, m1 * c, v);
        let v2 = v + h2 * a1;
        let a2 = accel(zv, m2, m2 * c, v2);
        let z3 = zv + hh2 * a1;
        let v3 = v + h2 * a2;
        let a3 = accel(z3, m3, m3 * c, v3);
        let z4 = (z + h * v) + hh * a2;
        let v4 = v + h * a3;
        let a4 = accel(z4, m4, m4 * c, v4);
        let xf_new = if LP {
            let d1 = (vr - xf) * self.inv_tau_f;
            let d2 = (vr - (xf + h2 * d1)) * self.inv_tau_f;
            let d3 = (vr - (xf + h2 * d2)) * self.inv_tau_f;
            let d4 = (vr - (xf + h * d3)) * self.inv_tau_f;
            xf + h6 * (d1 + 2.0 * d2 + 2.0 * d3 + d4)
        } else {
            xf
        };
        // z + h/6·(v + 2v2 + 2v3 + v4), with v4 = v + h·a3 split off
        let z_new = (z + h6 * (2.0 * v + 2.0 * v2 + 2.0 * v3)) + h6h * a3;
        let v_new = v + h6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4);
        [z_new, v_new, t_new, xf_new]
    }

    /// RK4 over one tick for the N plants of `b`, interleaved so that the
    /// CPU overlaps their dependency chains (or, laid out as `Soa`, in
    /// whole vectors).
    #[inline(always)]
    fn integrate<const LAG: bool, const GE: bool, const LP: bool, B: Batch>(&self, b: &mut B) {
        for _ in 0..self.substeps {
            for p in 0..B::N {
                let (s, uz, vr) = b.get(p);
                b.set(p, self.substep::<LAG, GE, LP>(s, uz, vr));
            }
        }
    }

    /// One tick of the plants of `b`.
    #[inline(always)]
    fn run<B: Batch>(&self, b: &mut B) {
        let lag = self.inv_tau_a > 0.0;
        let lp = self.inv_tau_f > 0.0;
        match (lag, self.ground_effect, lp) {
            (true, true, true) => self.integrate::<true, true, true, B>(b),
            (true, true, false) => self.integrate::<true, true, false, B>(b),
            (true, false, true) => self.integrate::<true, false, true, B>(b),
            (true, false, false) => self.integrate::<true, false, false, B>(b),
            (false, true, true) => self.integrate::<false, true, true, B>(b),
            (false, true, false) => self.integrate::<false, true, false, B>(b),
            (false, false, true) => self.integrate::<false, false, true, B>(b),
            (false, false, false) => self.integrate::<false, false, false, B>(b),
        }
        if !(lag && lp) {
            // without the lag (filter), T (x_f) follows its input at once
            for p in 0..B::N {
                let (mut s, uz, vr) = b.get(p);
                if !lag {
                    s[2] = uz;
                }
                if !lp {
                    s[3] = vr;
                }
                b.set(p, s);
            }
        }
    }
}

/// N plants' states [z, v, T, x_f] and inputs (u_z, v_ref), in some layout.
trait Batch {
    const N: usize;
    fn gather(plants: &[Plant], inputs: &[PlantInput]) -> Self;
    fn get(&self, p: usize) -> ([f64; 4], f64, f64);
    fn set(&mut self, p: usize, s: [f64; 4]);
}

/// One array per plant: the interleaved scalar layout.
struct Aos<const N: usize> {
    s: [[f64; 4]; N],
    u: [PlantInput; N],
}

impl<const N: usize> Batch for Aos<N> {
    const N: usize = N;
    #[inline(always)]
    fn gather(plants: &[Plant], inputs: &[PlantInput]) -> Self {
        Self {
            s: std::array::from_fn(|p| to_array(&plants[p].state)),
            u: std::array::from_fn(|p| inputs[p]),
        }
    }
    #[inline(always)]
    fn get(&self, p: usize) -> ([f64; 4], f64, f64) {
        (self.s[p], self.u[p].u_z, self.u[p].v_ref)
    }
    #[inline(always)]
    fn set(&mut self, p: usize, s: [f64; 4]) {
        self.s[p] = s;
    }
}

/// N plants' states and inputs, one array per variable: the lanes' layout.
struct Soa<const N: usize> {
    z: [f64; N],
    v: [f64; N],
    t: [f64; N],
    xf: [f64; N],
    uz: [f64; N],
    vr: [f64; N],
}

impl<const N: usize> Batch for Soa<N> {
    const N: usize = N;
    #[inline(always)]
    fn gather(plants: &[Plant], inputs: &[PlantInput]) -> Self {
        Self {
            z: std::array::from_fn(|p| plants[p].state.z),
            v: std::array::from_fn(|p| plants[p].state.v),
            t: std::array::from_fn(|p| plants[p].state.thrust),
            xf: std::array::from_fn(|p| plants[p].state.x_f),
            uz: std::array::from_fn(|p| inputs[p].u_z),
            vr: std::array::from_fn(|p| inputs[p].v_ref),
        }
    }
    #[inline(always)]
    fn get(&self, p: usize) -> ([f64; 4], f64, f64) {
        (
            [self.z[p], self.v[p], self.t[p], self.xf[p]],
            self.uz[p],
            self.vr[p],
        )
    }
    #[inline(always)]
    fn set(&mut self, p: usize, s: [f64; 4]) {
        [self.z[p], self.v[p], self.t[p], self.xf[p]] = s;
    }
}

// One copy of the kernel per level, compiled for that level's registers;
// `Lanes::supported` is checked before any is called.
fn soa_sse2<const N: usize>(c: &Coeffs, s: &mut Soa<N>) {
    c.run(s)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn soa_avx2<const N: usize>(c: &Coeffs, s: &mut Soa<N>) {
    c.run(s)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn soa_avx512<const N: usize>(c: &Coeffs, s: &mut Soa<N>) {
    c.run(s)
}

/// Plants stepped together per group: two vectors, so that the CPU
/// overlaps their division chains.
fn group(l: Lanes) -> usize {
    match l {
        Lanes::Scalar => 6,
        l => 2 * l.width(),
    }
}

/// A number for each distinct set of coefficients met in this process,
/// equal exactly when their bits are.
fn coeffs_id(c: &Coeffs) -> u32 {
    crate::lanes::intern(&c.words())
}

#[derive(Clone, Debug)]
pub struct Plant {
    cfg: PlantConfig,
    state: PlantState,
    c: Coeffs,
    /// Equal for plants of equal coefficients (see [`coeffs_id`]): a group
    /// is checked with one compare a plant, not nine words.
    coeffs_id: u32,
    /// How a batch of plants is stepped: bit for bit the same at every level.
    pub(crate) lanes: Lanes,
    /// The command guard and the controller-down mode of its input path.
    pub(crate) command_path: CommandPath,
}

/// The plant's input path as a node: what it does with a command that is
/// out of range, or too old.
#[derive(Clone, Debug, Default)]
pub(crate) struct CommandPath {
    pub degraded: crate::degraded::DegradedConfig,
    pub guard: crate::degraded::GuardConfig,
    pub tick_s: f64,
}

impl Plant {
    /// The hover thrust m·g [N].
    pub fn hover_thrust(&self) -> f64 {
        self.cfg.mass * self.cfg.gravity
    }
}

impl Plant {
    pub fn new(cfg: PlantConfig, tick_s: f64) -> Self {
        let substeps = cfg.rk4_substeps.max(1);
        let state = PlantState {
            z: cfg.z0,
            v: cfg.v0,
            thrust: cfg.thrust0,
            x_f: 0.0,
        };
        let c = Coeffs {
            h: tick_s / substeps as f64,
            substeps,
            inv_m: 1.0 / cfg.mass,
            b_over_m: cfg.drag / cfg.mass,
            gravity: cfg.gravity,
            inv_tau_a: if cfg.actuator_tau > 0.0 {
                1.0 / cfg.actuator_tau
            } else {
                0.0
            },
            inv_tau_f: if cfg.vref_filter_tau > 0.0 {
                1.0 / cfg.vref_filter_tau
            } else {
                0.0
            },
            r2_16: cfg.rotor_radius * cfg.rotor_radius / 16.0,
            z_min: cfg.ground_effect_z_min_factor * cfg.rotor_radius / 4.0,
            ground_effect: cfg.ground_effect,
        };
        Self {
            cfg,
            state,
            coeffs_id: coeffs_id(&c),
            c,
            lanes: Lanes::Scalar,
            command_path: CommandPath::default(),
        }
    }

    pub fn config(&self) -> &PlantConfig {
        &self.cfg
    }

    /// State at the current tick t_k.
    pub fn state(&self) -> PlantState {
        self.state
    }

    /// Puts the plant in state `s` (a restored snapshot).
    pub fn set_state(&mut self, s: PlantState) {
        self.state = s;
    }

    /// Whether the v_ref low-pass is integrated (else the inner loop uses v_ref).
    pub fn has_vref_filter(&self) -> bool {
        self.c.inv_tau_f > 0.0
    }

    /// Integrates from t_k to t_k+1 with the inputs held (RK4).
    pub fn step(&mut self, u: PlantInput) -> PlantState {
        let mut b = Aos::<1>::gather(std::slice::from_ref(self), &[u]);
        self.c.run(&mut b);
        self.state = from_array(&b.s[0]);
        self.state
    }

    /// The level at which [`Plant::step_many`] steps a batch this plant leads.
    pub fn set_lanes(&mut self, l: Lanes) {
        self.lanes = if l.supported() { l } else { Lanes::Scalar };
    }

    /// Plants that [`Plant::step_many`] takes in one group at `l`.
    pub fn group_size(l: Lanes) -> usize {
        group(l)
    }

    /// Steps several plants of one configuration; bit for bit the same as
    /// stepping each alone. The first plant's level says how: in groups of
    /// two vectors of SIMD lanes, the rest as below.
    pub fn step_many(plants: &mut [Plant], inputs: &[PlantInput]) {
        assert_eq!(plants.len(), inputs.len(), "one input per plant");
        let mut i = 0;
        let lanes = plants.first().map_or(Lanes::Scalar, |p| p.lanes);
        while i < plants.len() {
            let (p, u) = (&mut plants[i..], &inputs[i..]);
            let done = match lanes {
                Lanes::Scalar => None,
                Lanes::Sse2 => Self::step_group::<Soa<4>>(p, u, soa_sse2::<4>)
                    .or_else(|| Self::step_group::<Soa<2>>(p, u, soa_sse2::<2>)),
                #[cfg(target_arch = "x86_64")]
                // SAFETY: set_lanes keeps only levels this CPU supports
                Lanes::Avx2 => {
                    Self::step_group::<Soa<8>>(p, u, |c, s| unsafe { soa_avx2::<8>(c, s) }).or_else(
                        || Self::step_group::<Soa<4>>(p, u, |c, s| unsafe { soa_avx2::<4>(c, s) }),
                    )
                }
                #[cfg(target_arch = "x86_64")]
                Lanes::Avx512 => {
                    Self::step_group::<Soa<16>>(p, u, |c, s| unsafe { soa_avx512::<16>(c, s) })
                        .or_else(|| {
                            Self::step_group::<Soa<8>>(p, u, |c, s| unsafe {
                                soa_avx512::<8>(c, s)
                            })
                        })
                }
                #[cfg(not(target_arch = "x86_64"))]
                _ => None,
            };
            match done {
                Some(n) => i += n,
                None => break,
            }
        }
        while i < plants.len() {
            let (p, u) = (&mut plants[i..], &inputs[i..]);
            i += Self::step_group::<Aos<6>>(p, u, Coeffs::run)
                .or_else(|| Self::step_group::<Aos<3>>(p, u, Coeffs::run))
                .or_else(|| Self::step_group::<Aos<2>>(p, u, Coeffs::run))
                .unwrap_or_else(|| {
                    p[0].step(u[0]);
                    1
                });
        }
    }

    /// Steps the first `B::N` plants together, laid out as `B`, if there are
    /// that many of one configuration.
    fn step_group<B: Batch>(
        plants: &mut [Plant],
        inputs: &[PlantInput],
        kernel: impl Fn(&Coeffs, &mut B),
    ) -> Option<usize> {
        let (c, id) = plants.first().map(|p| (p.c, p.coeffs_id))?;
        if plants.len() < B::N || !plants[..B::N].iter().all(|p| p.coeffs_id == id) {
            return None;
        }
        let mut b = B::gather(plants, inputs);
        kernel(&c, &mut b);
        for (p, plant) in plants[..B::N].iter_mut().enumerate() {
            plant.state = from_array(&b.get(p).0);
        }
        Some(B::N)
    }
}

fn to_array(s: &PlantState) -> [f64; 4] {
    [s.z, s.v, s.thrust, s.x_f]
}

fn from_array(s: &[f64; 4]) -> PlantState {
    PlantState {
        z: s[0],
        v: s[1],
        thrust: s[2],
        x_f: s[3],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lanes_step_every_plant_bit_for_bit_as_alone() {
        // states near and below the ground-effect floor, fast and slow,
        // lag and filter on and off, and non-finite inputs
        let mut g = crate::rng::XorShift64(0x9e37_79b9_7f4a_7c15);
        let mut draw = move || g.next_f64();
        for (lag, ge, lp) in [
            (0.05, true, 0.1),
            (0.0, true, 0.0),
            (0.05, false, 0.0),
            (0.0, false, 0.2),
        ] {
            let cfg = PlantConfig {
                actuator_tau: lag,
                ground_effect: ge,
                vref_filter_tau: lp,
                ..Default::default()
            };
            for lanes in Lanes::ALL.into_iter().filter(|l| l.supported()) {
                let n = 37;
                let mut many: Vec<Plant> = (0..n)
                    .map(|_| {
                        let mut p = Plant::new(cfg.clone(), 0.01);
                        p.set_state(PlantState {
                            z: -0.05 + 2.0 * draw(),
                            v: 4.0 * draw() - 2.0,
                            thrust: 10.0 * draw(),
                            x_f: draw() - 0.5,
                        });
                        p.set_lanes(lanes);
                        p
                    })
                    .collect();
                let mut alone = many.clone();
                for k in 0..50 {
                    let u: Vec<PlantInput> = (0..n)
                        .map(|i| PlantInput {
                            u_z: match (k + i) % 23 {
                                0 => f64::NAN,
                                1 => f64::INFINITY,
                                _ => 10.0 * draw(),
                            },
                            v_ref: draw() - 0.5,
                        })
                        .collect();
                    Plant::step_many(&mut many, &u);
                    for (p, u) in alone.iter_mut().zip(&u) {
                        p.step(*u);
                    }
                    for (i, (a, b)) in many.iter().zip(&alone).enumerate() {
                        // every NaN alike: IEEE 754 leaves a NaN result's sign and payload open
                        let bits = |s: PlantState| {
                            [s.z, s.v, s.thrust, s.x_f].map(|x| {
                                if x.is_nan() {
                                    u64::MAX
                                } else {
                                    x.to_bits()
                                }
                            })
                        };
                        assert_eq!(
                            bits(a.state()),
                            bits(b.state()),
                            "{lanes} plant {i} tick {k}"
                        );
                    }
                }
            }
        }
    }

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
        let cfg = PlantConfig {
            ground_effect: false,
            thrust0: 0.5 * 9.81,
            ..Default::default()
        };
        let mut p = Plant::new(cfg, 0.01);
        for _ in 0..100 {
            p.step(PlantInput {
                u_z: 0.5 * 9.81,
                v_ref: 0.0,
            });
        }
        assert!((p.state().z - 1.0).abs() < 1e-12);
    }

    #[test]
    fn ground_effect_hover_equilibrium_follows_eq_32() {
        // in ground effect the rotors lift T·z²/(z² − R²/16): hovering at z
        // needs T = m·g·(1 − R²/(16 z²)), less than m·g (eq. 32)
        let r = 4.0 * 0.0762;
        let z = 0.3;
        let hover = 0.5 * 9.81 * (1.0 - r * r / (16.0 * z * z));
        let cfg = PlantConfig {
            z0: z,
            thrust0: hover,
            ..Default::default()
        };
        let mut p = Plant::new(cfg.clone(), 0.01);
        for _ in 0..200 {
            p.step(PlantInput {
                u_z: hover,
                v_ref: 0.0,
            });
        }
        assert!(
            (p.state().z - z).abs() < 1e-9 && p.state().v.abs() < 1e-9,
            "{:?}",
            p.state()
        );
        // the out-of-ground-effect hover thrust m·g climbs there
        let cfg = PlantConfig {
            thrust0: 0.5 * 9.81,
            ..cfg
        };
        let mut p = Plant::new(cfg, 0.01);
        let s = p.step(PlantInput {
            u_z: 0.5 * 9.81,
            v_ref: 0.0,
        });
        let want_accel = 9.81 * (1.0 / (1.0 - r * r / (16.0 * z * z)) - 1.0);
        assert!(
            (s.v / 0.01 - want_accel).abs() < 0.01 * want_accel,
            "v after one tick {} vs a·t {}",
            s.v,
            want_accel * 0.01
        );
    }

    #[test]
    fn thrust_starts_at_zero_so_the_vehicle_drops() {
        let mut p = Plant::new(PlantConfig::default(), 0.01);
        let s = p.step(PlantInput {
            u_z: 0.5 * 9.81,
            v_ref: 0.0,
        });
        assert!(s.v < 0.0 && s.z < 1.0);
        // the lag gives T(0.01) = u_z·(1 − e^{−0.1}) to RK4 accuracy
        let want = 0.5 * 9.81 * (1.0 - (-0.1f64).exp());
        assert!((s.thrust - want).abs() < 1e-9, "{} vs {}", s.thrust, want);
    }

    #[test]
    fn batched_plants_equal_lone_plants_bit_for_bit() {
        let cfg = PlantConfig::default();
        let mut lone: Vec<Plant> = (0..5).map(|_| Plant::new(cfg.clone(), 0.01)).collect();
        let mut batch = lone.clone();
        for k in 0..300 {
            let u: Vec<PlantInput> = (0..5)
                .map(|p| PlantInput {
                    u_z: 4.0 + 0.3 * p as f64 + 0.001 * k as f64,
                    v_ref: -0.1 * p as f64,
                })
                .collect();
            for (p, u) in lone.iter_mut().zip(&u) {
                p.step(*u);
            }
            Plant::step_many(&mut batch, &u);
        }
        for (a, b) in lone.iter().zip(&batch) {
            assert_eq!(a.state(), b.state());
        }
    }

    #[test]
    fn free_fall_matches_closed_form() {
        let cfg = PlantConfig {
            ground_effect: false,
            drag: 0.0,
            actuator_tau: 0.0,
            z0: 10.0,
            ..Default::default()
        };
        let mut p = Plant::new(cfg, 0.01);
        for _ in 0..100 {
            p.step(PlantInput {
                u_z: 0.0,
                v_ref: 0.0,
            });
        }
        assert!((p.state().z - (10.0 - 0.5 * 9.81)).abs() < 1e-10);
        assert!((p.state().v + 9.81).abs() < 1e-10);
    }
}
