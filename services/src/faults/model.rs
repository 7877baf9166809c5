//! The sensor fault model: the sum of a scenario's sensor faults on some
//! readings, stepped once per tick, the same in both executors.

use super::active::{gen_words, set_gen, Active, DrawState};
use super::effect::{FaultEffect, FaultEffects};
use super::spec::{Fault, FaultSpec, GATE_STREAM, MAX_FAULTS};
use super::target::Target;
use crate::rng::{RngKind, Uniform};

/// Which reading a sensor fault acts on.
#[derive(Clone, Copy, Debug)]
enum Reading {
    Altimeter,
    Imu,
    Vision,
}

/// One fault of a model: its slot in the scenario's list, its reading, its
/// probability gate, and its kind's state.
#[derive(Clone, Debug)]
struct Entry {
    /// Its place among the scenario's sensor faults: its snapshot slot.
    slot: usize,
    reading: Reading,
    gate: Option<(f64, Uniform)>,
    kind: Active,
}

impl Entry {
    /// The first tick from `k` on at which this fault may act or must step
    /// ([`Active::quiet_from`]); a gate draws every tick.
    fn quiet_from(&self, k: u64) -> u64 {
        if self.gate.is_some() {
            return k;
        }
        self.kind.quiet_from(k)
    }
}

/// The fault model: a sum of library faults on some targets, evaluated once
/// per tick.
#[derive(Clone, Debug)]
pub struct FaultModel {
    faults: Vec<Entry>,
    tick_s: f64,
    /// No fault acts before this tick, and none need step until then: the
    /// effects are none without a look at the faults (most ticks of a
    /// flight are outside every window).
    quiet_until: u64,
}

/// Inputs of one evaluation: the tick, the true height and vertical velocity.
#[derive(Clone, Copy, Debug)]
pub struct FaultInput {
    pub tick: u64,
    pub z: f64,
    pub v: f64,
}

impl FaultModel {
    /// The random draws' states, by fault index.
    pub fn draws(&self) -> [DrawState; MAX_FAULTS] {
        let mut d = [DrawState::default(); MAX_FAULTS];
        for e in &self.faults {
            let o = &mut d[e.slot];
            e.kind.save(o);
            if let Some((_, g)) = &e.gate {
                o.gate = gen_words(g);
            }
        }
        d
    }

    pub fn set_draws(&mut self, d: &[DrawState; MAX_FAULTS]) {
        // judged again at the next step
        self.quiet_until = 0;
        for e in &mut self.faults {
            let s = &d[e.slot];
            e.kind.restore(s);
            if let Some((_, g)) = &mut e.gate {
                set_gen(g, s.gate);
            }
        }
    }

    /// The sensor faults of `targets`; each draws from streams of its own
    /// index, so that adding a fault never shifts another's draws. Faults of
    /// other mechanisms have no place in a sensor model and are left out.
    pub fn new(faults: &[Fault], targets: &[Target], rng: RngKind, seed: u64, tick_s: f64) -> Self {
        let slots: Vec<usize> = faults
            .iter()
            .scan(0, |n, f| {
                let here = *n;
                *n += f.target.is_sensor() as usize;
                Some(here)
            })
            .collect();
        let faults = faults
            .iter()
            .enumerate()
            .filter(|(_, f)| targets.contains(&f.target))
            .filter_map(|(i, f)| {
                let reading = match f.target {
                    Target::Altimeter => Reading::Altimeter,
                    Target::Imu => Reading::Imu,
                    Target::Vision => Reading::Vision,
                    Target::Service(_) | Target::Stream(_) | Target::Cpu => return None,
                };
                let FaultSpec::Sensor(spec) = &f.spec else {
                    return None;
                };
                Some(Entry {
                    slot: slots[i],
                    reading,
                    gate: f
                        .probability
                        .map(|p| (p, Uniform::new(rng, seed, GATE_STREAM + i as u64))),
                    kind: Active::new(spec, Uniform::new(rng, seed, i as u64), tick_s),
                })
            })
            .collect();
        Self {
            faults,
            tick_s,
            quiet_until: 0,
        }
    }

    /// Fault effects at tick k. Must be called once per tick in order: random
    /// draws advance with time, from t = 0, whether or not a window is open.
    pub fn step(&mut self, inp: FaultInput) -> FaultEffects {
        let mut out = FaultEffects::default();
        self.step_into(inp, &mut out);
        out
    }

    /// As [`FaultModel::step`], into `out` (reset first): the 144-byte
    /// result is not copied out of a return slot (a memcpy call, measured
    /// at a tenth of a campaign's time).
    #[inline]
    pub fn step_into(&mut self, inp: FaultInput, out: &mut FaultEffects) {
        *out = FaultEffects::default();
        // inline: a quiet tick costs its caller a compare, not a call
        if inp.tick >= self.quiet_until {
            self.step_faults(inp, out);
        }
    }

    fn step_faults(&mut self, inp: FaultInput, out: &mut FaultEffects) {
        let k = inp.tick;
        for e in &mut self.faults {
            // the gate draws every tick, so its stream depends on time alone
            let gated = match &mut e.gate {
                Some((p, g)) => g.next_f64() < *p,
                None => true,
            };
            let (o, x): (&mut FaultEffect, f64) = match e.reading {
                Reading::Altimeter => (&mut out.altimeter, inp.z),
                Reading::Imu => (&mut out.imu, inp.v),
                Reading::Vision => (&mut out.vision, inp.z),
            };
            e.kind.apply(k, x, inp.z, self.tick_s, gated, o);
        }
        self.quiet_until = self
            .faults
            .iter()
            .map(|e| e.quiet_from(k + 1))
            .min()
            .unwrap_or(u64::MAX);
    }
}
