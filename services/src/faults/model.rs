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
    rng: RngKind,
    seed: u64,
    /// Faults a ground station injected, as commanded (kept for a restart).
    injected: Vec<Injected>,
    /// No fault acts before this tick, and none need step until then: the
    /// effects are none without a look at the faults (most ticks of a
    /// flight are outside every window).
    quiet_until: u64,
}

/// A fault a ground station injected: its sensor, its `FAULT_*` type,
/// its values and its first tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Injected {
    /// `COMMAND_TARGET_*`.
    pub target: u32,
    pub kind: u32,
    pub value: f64,
    pub value2: f64,
    pub from_tick: u64,
}

/// Injected faults a model holds at once; more are refused.
pub const MAX_INJECTED: usize = 4;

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
        for e in self.faults.iter().filter(|e| e.slot != usize::MAX) {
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
        for e in self.faults.iter_mut().filter(|e| e.slot != usize::MAX) {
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
            rng,
            seed,
            injected: Vec::new(),
            quiet_until: 0,
        }
    }

    /// Faults injected so far and not cleared, oldest first.
    pub fn injected(&self) -> &[Injected] {
        &self.injected
    }

    /// Injects `f` from its first tick until [`FaultModel::clear`] (PX4's
    /// failure types on the harness's faults: OFF a dropout, STUCK stuck at
    /// `value`, GARBAGE NaN, WRONG an offset, INTERMITTENT off and on).
    pub fn inject(&mut self, f: Injected) -> Result<(), String> {
        use super::sensor::SensorFault as F;
        use hoverguard_schemas::*;
        if self.injected.len() >= MAX_INJECTED {
            return Err(format!(
                "{MAX_INJECTED} injected faults are already in force"
            ));
        }
        let reading = match f.target {
            COMMAND_TARGET_ALTIMETER => Reading::Altimeter,
            COMMAND_TARGET_IMU => Reading::Imu,
            COMMAND_TARGET_VISION => Reading::Vision,
            t => return Err(format!("no sensor {t}")),
        };
        let (start, end) = (f.from_tick as f64 * self.tick_s, 1e9);
        let spec = match f.kind {
            FAULT_OFF => F::Dropout { start, end },
            FAULT_STUCK => F::StuckAt {
                start,
                end,
                value: f.value,
            },
            FAULT_GARBAGE => F::Garbage {
                start,
                end,
                values: Default::default(),
                range: None,
            },
            FAULT_WRONG => F::Wrong {
                start,
                end,
                offset: f.value,
                scale: 1.0,
            },
            FAULT_INTERMITTENT => F::Intermittent {
                start,
                end,
                mean_on_s: f.value,
                mean_off_s: f.value2,
            },
            k => return Err(format!("no fault type {k}")),
        };
        // streams apart from every scenario fault's
        let stream = 1 << 20 | (self.injected.len() as u64) << 8 | f.kind as u64;
        self.faults.push(Entry {
            slot: usize::MAX,
            reading,
            gate: None,
            kind: Active::new(
                &spec,
                Uniform::new(self.rng, self.seed, stream),
                self.tick_s,
            ),
        });
        self.injected.push(f);
        self.quiet_until = 0;
        Ok(())
    }

    /// Clears every injected fault of `target`.
    pub fn clear(&mut self, target: u32) {
        let mut i = 0;
        let mut keep = Vec::new();
        self.faults.retain(|e| {
            if e.slot != usize::MAX {
                return true;
            }
            let f = self.injected[i];
            i += 1;
            let k = f.target != target;
            if k {
                keep.push(f);
            }
            k
        });
        self.injected = keep;
        self.quiet_until = 0;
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
        // all zeros, as `Default`, in a few wide stores, not a store a field
        *out = bytemuck::Zeroable::zeroed();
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
