//! The lockstep flight: the pure steps wired in REFERENCE-MODEL.md's order
//! (sample, outer if due, inner, log, integrate) on the runtime's executor.

use crate::fault_detection::{DetectorInput, FaultDetector, FaultStatus};
use crate::faults::{FaultModel, RngKind};
use crate::ftc_control::{
    InnerInput, InnerOutput, InnerPi, Law, OuterInput, OuterLaw, OuterOutput,
};
use crate::plant::{Plant, PlantInput, PlantState};
use crate::scenario::Scenario;
use crate::sensors::{SensorInput, SensorOutput, Sensors, SharedAltimeter};
use crate::slam::{Pose, Slam, SlamInput};
use hoverguard_runtime::{Lockstep, LoopId, LoopSpec, Schedule, Slot, Task, TickCtx};

mod scoring;
mod trace;

pub use scoring::{Detection, Scorer};
pub use trace::{TraceRow, TRACE_HEADER};

/// Loop names of the flight schedule, shared by the lockstep run and the
/// processes. The lockstep run uses the first three; each process wakes on
/// its own, at its phase.
pub const LOOP_INNER: &str = "inner";
pub const LOOP_OUTER: &str = "outer";
pub const LOOP_ALTIMETER: &str = "altimeter";
pub const LOOP_PLANT: &str = "plant";
pub const LOOP_SENSORS: &str = "sensors";
pub const LOOP_SLAM: &str = "slam";
pub const LOOP_DETECTOR: &str = "detector";

/// The flight schedule of a scenario: the one data structure from which both
/// the lockstep simulation and the real-time processes take their release ticks.
pub fn flight_schedule(s: &Scenario) -> Schedule {
    let t = &s.timing;
    let us = |v: u64| v * 1000;
    let l = |name: &str, period_ns: u64, phase_ns: u64| LoopSpec {
        name: name.into(),
        period_ns,
        phase_ns,
    };
    Schedule::new(
        s.tick_ns,
        vec![
            l(LOOP_INNER, s.tick_ns, us(t.phase_inner_us)),
            l(LOOP_OUTER, s.outer_period_ns, us(t.phase_outer_us)),
            l(LOOP_ALTIMETER, s.shared_period_ns, us(t.phase_sensors_us)),
            l(LOOP_PLANT, s.tick_ns, us(t.phase_plant_us)),
            l(LOOP_SENSORS, s.tick_ns, us(t.phase_sensors_us)),
            l(LOOP_SLAM, s.tick_ns, us(t.phase_slam_us)),
            l(LOOP_DETECTOR, s.outer_period_ns, us(t.phase_detector_us)),
        ],
    )
    .expect("validated scenario periods")
}

#[derive(Clone, Debug)]
pub struct FlightResult {
    pub law: Law,
    pub seed: u64,
    pub rmse: f64,
    pub detection: Detection,
    pub trace: Option<Vec<TraceRow>>,
}

/// Everything passed between the tasks within a tick.
#[derive(Default)]
struct Bus {
    truth: PlantState,
    sensed: SensorOutput,
    shared: SharedAltimeter,
    pose: Pose,
    status: FaultStatus,
    outer: OuterOutput,
    inner: InnerOutput,
}

struct SensorTask {
    s: Sensors,
    alt: LoopId,
}
impl Task<Bus> for SensorTask {
    fn run(&mut self, ctx: &TickCtx<'_>, b: &mut Bus) {
        b.sensed = self.s.step(SensorInput {
            tick: ctx.tick,
            z: b.truth.z,
            v: b.truth.v,
            shared_due: ctx.due(self.alt),
        });
        if let Some(sh) = b.sensed.shared {
            b.shared = sh;
        }
    }
}

struct SlamTask(Slam);
impl Task<Bus> for SlamTask {
    fn run(&mut self, ctx: &TickCtx<'_>, b: &mut Bus) {
        if let Some(p) = self.0.step(SlamInput {
            tick: ctx.tick,
            z: b.truth.z,
            v: b.truth.v,
        }) {
            b.pose = p;
        }
    }
}

struct DetectTask(FaultDetector);
impl Task<Bus> for DetectTask {
    fn run(&mut self, ctx: &TickCtx<'_>, b: &mut Bus) {
        b.status = self.0.step(DetectorInput {
            tick: ctx.tick,
            y_r: b.shared.y_r,
            dy_r: b.shared.dy_r,
            y_i: b.shared.y_i,
            y_v: b.pose.y_v,
        });
    }
}

struct OuterTask {
    law: OuterLaw,
    tick_s: f64,
}
impl Task<Bus> for OuterTask {
    fn run(&mut self, ctx: &TickCtx<'_>, b: &mut Bus) {
        let age = ctx.tick.saturating_sub(b.pose.capture_tick) as f64 * self.tick_s;
        b.outer = self.law.step(OuterInput {
            tick: ctx.tick,
            y_v: b.pose.y_v,
            feedback_age_s: age,
            status: b.status,
            dy_r: b.shared.dy_r,
        });
    }
}

/// The inner PI. It tracks x_f(t_k), which the plant owns, or v_ref(k)
/// itself when the low-pass is off.
struct InnerTask {
    pi: InnerPi,
    lowpass: bool,
}
struct PlantTask {
    plants: Vec<Plant>,
    inputs: Vec<PlantInput>,
}

struct Recorder {
    tick_s: f64,
    z_ref: f64,
    score: Scorer,
    trace: Option<Vec<TraceRow>>,
}

impl Task<Bus> for Recorder {
    fn run(&mut self, ctx: &TickCtx<'_>, b: &mut Bus) {
        let k = ctx.tick;
        self.score
            .push(k, b.truth.z, b.sensed.fault.active(), b.status.fault);
        if let Some(tr) = &mut self.trace {
            tr.push(TraceRow {
                t: k as f64 * self.tick_s,
                z: b.truth.z,
                v: b.truth.v,
                y_r: b.shared.y_r,
                dy_r: b.shared.dy_r,
                y_i: b.shared.y_i,
                y_v: b.pose.y_v,
                z_ref: self.z_ref,
                r1: b.status.r1,
                r2: b.status.r2,
                j_eval: b.status.j_eval,
                fault: b.status.fault as u8,
                mode: b.outer.mode as u8,
                v_ref: b.outer.v_ref,
                u_v: b.inner.u_v,
                delta: b.sensed.fault.delta,
            });
        }
    }
}

impl Task<Bus> for InnerTask {
    fn run(&mut self, _ctx: &TickCtx<'_>, b: &mut Bus) {
        let v_cmd = if self.lowpass {
            b.truth.x_f
        } else {
            b.outer.v_ref
        };
        b.inner = self.pi.step(InnerInput {
            y_range: b.sensed.y_range,
            v_cmd,
        });
    }
}

/// The plants of a batch of flights, stepped together (bit for bit as alone).
impl Task<Vec<Bus>> for PlantTask {
    fn run(&mut self, _ctx: &TickCtx<'_>, buses: &mut Vec<Bus>) {
        for (u, b) in self.inputs.iter_mut().zip(buses.iter()) {
            *u = PlantInput {
                u_z: b.inner.u_z,
                v_ref: b.outer.v_ref,
            };
        }
        Plant::step_many(&mut self.plants, &self.inputs);
        for (p, b) in self.plants.iter().zip(buses.iter_mut()) {
            b.truth = p.state();
        }
    }
}

/// Runs one task per flight of a batch, each on its own bus.
struct Each<T>(Vec<T>);
impl<T: Task<Bus>> Task<Vec<Bus>> for Each<T> {
    fn run(&mut self, ctx: &TickCtx<'_>, buses: &mut Vec<Bus>) {
        for (t, b) in self.0.iter_mut().zip(buses.iter_mut()) {
            t.run(ctx, b);
        }
    }
}

/// Flies one scenario with one law and seed.
pub fn fly(s: &Scenario, law: Law, seed: u64, rng: RngKind, record: bool) -> FlightResult {
    fly_batch(s, &[(law, seed)], rng, record)
        .pop()
        .expect("one flight")
}

/// Flies several laws on the same seed side by side (see [`fly_batch`]).
pub fn fly_laws(
    s: &Scenario,
    laws: &[Law],
    seed: u64,
    rng: RngKind,
    record: bool,
) -> Vec<FlightResult> {
    let jobs: Vec<(Law, u64)> = laws.iter().map(|&l| (l, seed)).collect();
    fly_batch(s, &jobs, rng, record)
}

/// Flies several (law, seed) flights of one scenario side by side in one
/// lockstep run. Each flight is independent and identical to flying it alone;
/// batching only lets the plants' integrations overlap on the CPU.
pub fn fly_batch(
    s: &Scenario,
    jobs: &[(Law, u64)],
    rng: RngKind,
    record: bool,
) -> Vec<FlightResult> {
    let sched = flight_schedule(s);
    let tick_s = s.tick_s();
    let inner_id = sched.id(LOOP_INNER).expect("inner loop");
    let outer_id = sched.id(LOOP_OUTER).expect("outer loop");
    let alt_id = sched.id(LOOP_ALTIMETER).expect("altimeter loop");
    let last = s.last_tick();
    let z0 = s.plant.z0;
    let n = jobs.len();
    let mut sensors = Each(
        jobs.iter()
            .map(|&(_, seed)| SensorTask {
                s: Sensors::new(
                    s.sensors.clone(),
                    FaultModel::new(&s.faults, rng, seed, tick_s),
                    s.shared_period_ns as f64 / 1e9,
                    seed,
                    z0,
                ),
                alt: alt_id,
            })
            .collect(),
    );
    let mut slam = Each(
        jobs.iter()
            .map(|&(_, seed)| SlamTask(Slam::new(s.slam.clone(), s.tick_ns, seed, z0)))
            .collect(),
    );
    let mut detect = Each(
        (0..n)
            .map(|_| DetectTask(FaultDetector::new(s.detector.clone()).expect("validated W")))
            .collect(),
    );
    let mut outer = Each(
        jobs.iter()
            .map(|&(law, _)| OuterTask {
                law: OuterLaw::new(
                    s.outer.clone(),
                    law,
                    s.tick_ns,
                    s.outer_period_ns as f64 / 1e9,
                ),
                tick_s,
            })
            .collect(),
    );
    let plants: Vec<Plant> = (0..n)
        .map(|_| Plant::new(s.plant.clone(), tick_s))
        .collect();
    let lowpass = plants[0].has_vref_filter();
    let mut inner = Each(
        (0..n)
            .map(|_| InnerTask {
                pi: InnerPi::new(s.inner.clone(), tick_s, z0),
                lowpass,
            })
            .collect(),
    );
    let mut rec = Each(
        (0..n)
            .map(|_| Recorder {
                tick_s,
                z_ref: s.outer.z_ref,
                score: Scorer::new(s),
                trace: record.then(|| Vec::with_capacity(last as usize + 1)),
            })
            .collect(),
    );
    let mut buses: Vec<Bus> = plants
        .iter()
        .map(|p| {
            let mut b = Bus {
                truth: p.state(),
                ..Default::default()
            };
            b.pose.y_v = z0;
            b
        })
        .collect();
    let mut plant = PlantTask {
        inputs: vec![PlantInput::default(); n],
        plants,
    };
    Lockstep::new(&sched).run(
        last,
        &mut buses,
        &mut [
            Slot {
                loop_id: inner_id,
                task: &mut sensors,
            },
            Slot {
                loop_id: inner_id,
                task: &mut slam,
            },
            Slot {
                loop_id: outer_id,
                task: &mut detect,
            },
            Slot {
                loop_id: outer_id,
                task: &mut outer,
            },
            Slot {
                loop_id: inner_id,
                task: &mut inner,
            },
            Slot {
                loop_id: inner_id,
                task: &mut rec,
            },
            Slot {
                loop_id: inner_id,
                task: &mut plant,
            },
        ],
    );
    jobs.iter()
        .zip(rec.0.iter_mut().zip(&detect.0))
        .map(|(&(law, seed), (r, d))| {
            let (rmse, detection) = r.score.finish(&d.0.episodes());
            FlightResult {
                law,
                seed,
                rmse,
                detection,
                trace: r.trace.take(),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flights_are_deterministic() {
        let s = Scenario::load("bebop-hover").unwrap();
        let a = fly(&s, Law::Ftc1, 3, RngKind::Pcg, true);
        let b = fly(&s, Law::Ftc1, 3, RngKind::Pcg, true);
        assert_eq!(a.trace, b.trace);
        let c = fly(&s, Law::Ftc1, 4, RngKind::Pcg, true);
        assert_ne!(a.trace, c.trace);
        assert_eq!(a.trace.as_ref().unwrap().len() as u64, s.last_tick() + 1);
    }

    #[test]
    fn a_batch_of_seeds_and_laws_equals_each_alone() {
        let s = Scenario::load("bebop-hover").unwrap();
        let jobs: Vec<(Law, u64)> = (0..7u64)
            .map(|i| (Law::ALL[(i % 3) as usize], 10 + i / 2))
            .collect();
        for (f, &(law, seed)) in fly_batch(&s, &jobs, RngKind::Pcg, true).iter().zip(&jobs) {
            let alone = fly(&s, law, seed, RngKind::Pcg, true);
            assert_eq!((f.law, f.seed), (law, seed));
            assert_eq!(f.trace, alone.trace, "{law:?} seed {seed}");
        }
    }

    #[test]
    fn side_by_side_equals_alone() {
        for name in ["paper-sim", "bebop-hover", "paper-literal"] {
            let s = Scenario::load(name).unwrap();
            let together = fly_laws(&s, &Law::ALL, 2, RngKind::Pcg, true);
            for f in together {
                let alone = fly(&s, f.law, 2, RngKind::Pcg, true);
                assert_eq!(f.trace, alone.trace, "{name} {:?}", f.law);
                assert_eq!(f.rmse, alone.rmse);
            }
        }
    }
}
