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
    /// The sensor reads a fixed value on the window. PX4: `stuck`.
    #[serde(alias = "stuck")]
    StuckAt { start: f64, end: f64, value: f64 },
    /// The sensor delivers no new value on the window; the consumer holds the
    /// last. PX4: `off`.
    #[serde(alias = "off")]
    Dropout { start: f64, end: f64 },
    /// PX4 `garbage`: the reading is NaN, ±inf or a random value. A
    /// non-finite reading reaches its consumers flagged and is rejected there.
    Garbage {
        start: f64,
        end: f64,
        #[serde(default)]
        values: GarbageValues,
        /// [lo, hi] of `values = "random"`.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        range: Option<[f64; 2]>,
    },
    /// PX4 `wrong`: y = scale·x + offset on the window.
    Wrong {
        start: f64,
        end: f64,
        #[serde(default)]
        offset: f64,
        #[serde(default = "one")]
        scale: f64,
    },
    /// `SIM_SONAR_GLITCH`: on each tick of the window, with the fault's
    /// `probability`, the sensor reads `max_range`.
    Spikes {
        start: f64,
        end: f64,
        max_range: f64,
    },
    /// `SIM_BARO_DRIFT`: a bias that grows at `rate` [unit/s] and walks with
    /// `sigma` [unit/√s] from the window's start; gone at its end.
    Drift {
        start: f64,
        end: f64,
        rate: f64,
        #[serde(default)]
        sigma: f64,
    },
    /// PX4 `intermittent`: on the window the sensor stops and resumes, for
    /// exponential times of means `mean_off_s` and `mean_on_s`, off first.
    Intermittent {
        start: f64,
        end: f64,
        mean_on_s: f64,
        mean_off_s: f64,
    },
    /// Vision only: tracking lost on the window, relocalised at its end.
    TrackingLoss { start: f64, end: f64 },
    /// Transport: a sample of the target stream is not sent, with the
    /// fault's `probability`, on the window.
    Drop { start: f64, end: f64 },
    /// Transport: `bits` random bits of the payload flip after the checksum
    /// is written; the consumers reject the sample.
    Corrupt {
        start: f64,
        end: f64,
        #[serde(default = "one_bit")]
        bits: u32,
    },
    /// Transport: the sample goes out again under the previous tick's header.
    Stale { start: f64, end: f64 },
    /// Transport: the sample is sent twice.
    Duplicate { start: f64, end: f64 },
    /// Transport (`SIM_BARO_DELAY`, Toxiproxy `latency`): the sample leaves
    /// `delay_ms` ± `jitter_ms` (uniform) late, in order, at the first send
    /// of its publisher at or after that time.
    Delay {
        start: f64,
        end: f64,
        delay_ms: f64,
        #[serde(default)]
        jitter_ms: f64,
    },
    /// Transport: the sample is held back and sent after the next one, which
    /// makes it stale on arrival.
    Reorder { start: f64, end: f64 },
    /// Process: SIGKILL of the target service at `at`.
    Kill { at: f64 },
    /// Process: SIGSTOP of the target service on the window, then SIGCONT.
    Stall { start: f64, end: f64 },
    /// Process: the target service exits with `code` at `at`.
    Exit { at: f64, code: i32 },
    /// Process: the target service's nodes stop stepping at `at`, alive.
    Hang { at: f64 },
    /// A competing busy thread on `cpu` (the control CPU unless given) on the
    /// window, under SCHED_FIFO `priority` or, without one, SCHED_OTHER.
    CpuHog {
        start: f64,
        end: f64,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        cpu: Option<usize>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        priority: Option<i32>,
    },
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

fn one() -> f64 {
    1.0
}

fn one_bit() -> u32 {
    1
}

/// What `garbage` reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum GarbageValues {
    #[default]
    Nan,
    Inf,
    NegInf,
    /// NaN, +inf or −inf, drawn each tick.
    NonFinite,
    /// Uniform in `range`, finite: only the residual can tell.
    Random,
}

/// What a fault acts on: a sensor, a service's process, or a CPU.
#[derive(Clone, Debug, PartialEq, Eq, Default)]
pub enum Target {
    /// The range/baro altimeter, y = z + δ (eq. 13). PX4: `distance_sensor`, `baro`.
    #[default]
    Altimeter,
    /// The IMU's vertical velocity y_i. PX4: `accel`.
    Imu,
    /// The SLAM pose y_v. PX4: `vio`.
    Vision,
    /// A service's process, by its name in the flight graph (`runtime launch` only).
    Service(String),
    /// A stream, by its name (`runtime launch` only): its publisher's runner
    /// injects the fault, so no node knows of it.
    Stream(String),
    /// A CPU of the machine (`cpu_hog`; `runtime launch` only).
    Cpu,
}

impl Target {
    pub fn name(&self) -> &str {
        match self {
            Target::Altimeter => "altimeter",
            Target::Imu => "imu",
            Target::Vision => "vision",
            Target::Service(s) | Target::Stream(s) => s,
            Target::Cpu => "cpu",
        }
    }

    pub fn parse(s: &str) -> Self {
        match s {
            "altimeter" | "distance_sensor" | "baro" => Target::Altimeter,
            "imu" | "accel" => Target::Imu,
            "vision" | "vio" => Target::Vision,
            "cpu" => Target::Cpu,
            other
                if hoverguard_schemas::Stream::ALL
                    .iter()
                    .any(|x| x.name() == other) =>
            {
                Target::Stream(other.to_string())
            }
            other => Target::Service(other.to_string()),
        }
    }

    /// A sensor, whose faults fly in both executors.
    pub fn is_sensor(&self) -> bool {
        matches!(self, Target::Altimeter | Target::Imu | Target::Vision)
    }
}

impl Serialize for Target {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for Target {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        Ok(Target::parse(&String::deserialize(d)?))
    }
}

/// One `[[faults]]` entry: a kind with its parameters, the sensor it acts
/// on (`target`, the altimeter unless given; vision for `tracking_loss`) and
/// an optional `probability` (toxicity) of acting on each tick of its window.
#[derive(Clone, Debug, PartialEq)]
pub struct Fault {
    pub target: Target,
    pub probability: Option<f64>,
    pub spec: FaultSpec,
}

impl From<FaultSpec> for Fault {
    fn from(spec: FaultSpec) -> Self {
        let target = match spec {
            FaultSpec::TrackingLoss { .. } => Target::Vision,
            FaultSpec::CpuHog { .. } => Target::Cpu,
            // a process fault names its service; validation says so
            FaultSpec::Kill { .. }
            | FaultSpec::Stall { .. }
            | FaultSpec::Exit { .. }
            | FaultSpec::Hang { .. } => Target::Service(String::new()),
            _ if spec.is_transport() => Target::Stream(String::new()),
            _ => Target::Altimeter,
        };
        Self {
            target,
            probability: None,
            spec,
        }
    }
}

impl<'de> Deserialize<'de> for Fault {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        let mut t = toml::Table::deserialize(d)?;
        let target = t
            .remove("target")
            .map(|v| {
                Target::deserialize(v)
                    .map_err(|e| D::Error::custom(format!("field `target`: {}", e.message())))
            })
            .transpose()?;
        let probability = t
            .remove("probability")
            .map(|v| {
                f64::deserialize(v)
                    .map_err(|e| D::Error::custom(format!("field `probability`: {}", e.message())))
            })
            .transpose()?;
        let spec = FaultSpec::deserialize(toml::Value::Table(t))
            .map_err(|e| D::Error::custom(e.message()))?;
        let mut f = Fault::from(spec);
        if let Some(t) = target {
            // `altimeter` and `imu` are sensors and streams: a transport
            // fault means the stream
            f.target = match (&t, &f.target) {
                (Target::Altimeter | Target::Imu, Target::Stream(_)) => {
                    Target::Stream(t.name().to_string())
                }
                _ => t,
            };
        }
        f.probability = probability;
        Ok(f)
    }
}

impl Serialize for Fault {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::Error;
        let mut t = match toml::Value::try_from(&self.spec) {
            Ok(toml::Value::Table(t)) => t,
            Ok(_) => return Err(S::Error::custom("a fault is a table")),
            Err(e) => return Err(S::Error::custom(e.to_string())),
        };
        if self.target != Fault::from(self.spec.clone()).target || !self.target.is_sensor() {
            t.insert("target".into(), self.target.name().into());
        }
        if let Some(p) = self.probability {
            t.insert("probability".into(), p.into());
        }
        t.serialize(s)
    }
}

/// What the fault model does to one reading. 24 bytes: every sensor node
/// resets and reads three of them a tick.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct FaultEffect {
    /// Additive fault δ [m].
    pub delta: f64,
    /// The value in place of the reading, when `holds` is not [`HOLD_NONE`].
    value: f64,
    holds: u8,
    /// No new reading (`dropout`, `intermittent`; for vision, tracking lost).
    pub dropout: bool,
}

const HOLD_NONE: u8 = 0;
/// `value` is a `stuck_at` value.
const HOLD_STUCK: u8 = 1;
/// `value` replaces the reading, and may be non-finite (`garbage`,
/// `spikes`); it wins over a stuck value.
const HOLD_REPLACE: u8 = 2;

impl FaultEffect {
    pub fn active(&self) -> bool {
        self.delta != 0.0 || self.holds != HOLD_NONE || self.dropout
    }

    /// The value a `stuck_at` fault holds the reading at, unless a
    /// replacing fault acts too.
    pub fn stuck(&self) -> Option<f64> {
        (self.holds == HOLD_STUCK).then_some(self.value)
    }

    /// The value that replaces the reading (`garbage`, `spikes`).
    pub fn replace(&self) -> Option<f64> {
        (self.holds == HOLD_REPLACE).then_some(self.value)
    }

    /// The value the reading is, whatever its δ: replaced, else stuck.
    pub fn held(&self) -> Option<f64> {
        (self.holds != HOLD_NONE).then_some(self.value)
    }

    fn set_stuck(&mut self, v: f64) {
        if self.holds != HOLD_REPLACE {
            (self.value, self.holds) = (v, HOLD_STUCK);
        }
    }

    fn set_replace(&mut self, v: f64) {
        (self.value, self.holds) = (v, HOLD_REPLACE);
    }
}

/// The effects of one tick, by target.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct FaultEffects {
    pub altimeter: FaultEffect,
    pub imu: FaultEffect,
    pub vision: FaultEffect,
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
    #[inline]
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
    Garbage {
        w: Window,
        values: GarbageValues,
        range: [f64; 2],
        gen: Uniform,
    },
    Wrong {
        w: Window,
        offset: f64,
        scale: f64,
    },
    Spikes {
        w: Window,
        max_range: f64,
    },
    Drift {
        w: Window,
        rate: f64,
        sigma: f64,
        /// √tick_s, the Wiener step's scale, computed once
        sqrt_tick_s: f64,
        bias: f64,
        gen: Uniform,
    },
    Intermittent {
        w: Window,
        mean_on_ticks: f64,
        mean_off_ticks: f64,
        /// In an outage.
        off: bool,
        /// The tick of the next toggle.
        next: u64,
        gen: Uniform,
    },
    /// A process or CPU fault, which the launcher injects.
    Inert,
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
/// `services`: the services of the scenario's flight graph, which a
/// process fault may target (with `tracked`, the camera's too).
pub fn validate_faults(
    faults: &[Fault],
    services: &[&str],
    c: &crate::check::Check,
) -> Result<(), crate::check::ScenarioError> {
    // caps that keep the sensor nodes' snapshots fixed-size and the
    // faults' random streams apart from their gates'
    if faults.len() > MAX_LIST {
        return Err(c.bad(
            "",
            format!(
                "{} faults; a scenario holds at most {MAX_LIST}",
                faults.len()
            ),
        ));
    }
    let sensor = faults.iter().filter(|f| f.target.is_sensor()).count();
    if sensor > MAX_FAULTS {
        return Err(c.bad(
            "",
            format!(
                "{sensor} sensor faults; a scenario holds at most {MAX_FAULTS} (a `uniform_bursts` takes any number of windows)"
            ),
        ));
    }
    if let Some(last) = faults.iter().rposition(|f| f.target.is_sensor()) {
        if last as u64 >= GATE_STREAM {
            return Err(c.bad(
                &last.to_string(),
                format!("a sensor fault must be among the first {GATE_STREAM} entries"),
            ));
        }
    }
    for (n, f) in faults.iter().enumerate() {
        f.validate_in(&c.at(&n.to_string()), services)?;
    }
    Ok(())
}

impl Fault {
    /// `services`: those a process fault may target.
    pub fn validate_in(
        &self,
        c: &crate::check::Check,
        services: &[&str],
    ) -> Result<(), crate::check::ScenarioError> {
        if let Some(p) = self.probability {
            // 0 is a fault that never acts: the first point of a sweep
            if !(p.is_finite() && (0.0..=1.0).contains(&p)) {
                return Err(c.bad("probability", format!("must be in [0, 1], got {p}")));
            }
        }
        let kind = self.spec.kind();
        let process = matches!(
            self.spec,
            FaultSpec::Kill { .. }
                | FaultSpec::Stall { .. }
                | FaultSpec::Exit { .. }
                | FaultSpec::Hang { .. }
        );
        let transport = self.spec.is_transport();
        let streams: Vec<&str> = hoverguard_schemas::Stream::ALL
            .iter()
            .map(|x| x.name())
            .collect();
        match (&self.target, &self.spec) {
            (Target::Stream(name), _) if transport && !streams.contains(&name.as_str()) => {
                return Err(c.bad(
                    "target",
                    format!(
                        "`{kind}` acts on a stream ({}), got `{name}`",
                        streams.join(", ")
                    ),
                ))
            }
            (Target::Stream(_), _) if transport => {}
            (t, _) if transport => {
                return Err(c.bad(
                    "target",
                    format!(
                        "`{kind}` acts on a stream ({}), not on `{}`",
                        streams.join(", "),
                        t.name()
                    ),
                ))
            }
            (Target::Stream(name), _) => {
                return Err(c.bad(
                    "target",
                    format!("`{kind}` does not act on a stream; `{name}` is one"),
                ))
            }
            (Target::Cpu, FaultSpec::CpuHog { .. }) => {}
            (_, FaultSpec::CpuHog { .. }) => {
                return Err(c.bad("target", "`cpu_hog` acts on a CPU: `target = \"cpu\"`"))
            }
            (Target::Service(name), _) if process => {
                let names = services;
                if !names.contains(&name.as_str()) {
                    return Err(c.bad(
                        "target",
                        format!(
                            "`{kind}` acts on a service ({}), got `{name}`",
                            names.join(", ")
                        ),
                    ));
                }
            }
            (t, _) if process => {
                return Err(c.bad(
                    "target",
                    format!("`{kind}` acts on a service, not on the {}", t.name()),
                ))
            }
            (Target::Service(name), _) => {
                return Err(c.bad(
                    "target",
                    format!("`{kind}` acts on a sensor; `{name}` is none (altimeter, imu, vision)"),
                ))
            }
            (Target::Cpu, _) => {
                return Err(c.bad("target", format!("`{kind}` does not act on a CPU")))
            }
            (Target::Vision, FaultSpec::TrackingLoss { .. }) => {}
            (Target::Vision, _) => {
                return Err(c.bad(
                    "target",
                    format!("`{kind}` does not act on vision; vision takes `tracking_loss`"),
                ))
            }
            (t, FaultSpec::TrackingLoss { .. }) => {
                return Err(c.bad(
                    "target",
                    format!("`tracking_loss` acts on vision, not on the {}", t.name()),
                ))
            }
            (Target::Imu, FaultSpec::GroundEffect { .. }) => {
                return Err(c.bad(
                    "target",
                    "`ground_effect` depends on the height: it acts on the altimeter only",
                ))
            }
            _ => {}
        }
        if matches!(self.spec, FaultSpec::Drop { .. }) && self.probability.is_none() {
            return Err(c.bad(
                "probability",
                "`drop` needs the probability of a sample being dropped",
            ));
        }
        if self.probability.is_some() && !self.target.is_sensor() && !transport {
            return Err(c.bad(
                "probability",
                format!("`{kind}` happens once; a probability is for sensor faults"),
            ));
        }
        if matches!(self.spec, FaultSpec::Spikes { .. }) && self.probability.is_none() {
            return Err(c.bad(
                "probability",
                "`spikes` needs the probability of a spike on each tick",
            ));
        }
        self.spec.validate(c)
    }
}

impl FaultSpec {
    /// A fault of the transport, injected by a stream's publisher.
    pub fn is_transport(&self) -> bool {
        matches!(
            self,
            FaultSpec::Drop { .. }
                | FaultSpec::Corrupt { .. }
                | FaultSpec::Stale { .. }
                | FaultSpec::Duplicate { .. }
                | FaultSpec::Delay { .. }
                | FaultSpec::Reorder { .. }
        )
    }

    /// When the fault acts: its windows [start, end] in seconds; an instant
    /// fault (`kill`, `exit`, `hang`) gives [at, at].
    pub fn intervals(&self) -> Vec<[f64; 2]> {
        match self {
            FaultSpec::UniformBursts { windows, .. } => windows.clone(),
            FaultSpec::Kill { at } | FaultSpec::Exit { at, .. } | FaultSpec::Hang { at } => {
                vec![[*at, *at]]
            }
            FaultSpec::Step { start, end, .. }
            | FaultSpec::Ramp { start, end, .. }
            | FaultSpec::StuckAt { start, end, .. }
            | FaultSpec::Dropout { start, end }
            | FaultSpec::Garbage { start, end, .. }
            | FaultSpec::Wrong { start, end, .. }
            | FaultSpec::Spikes { start, end, .. }
            | FaultSpec::Drift { start, end, .. }
            | FaultSpec::Intermittent { start, end, .. }
            | FaultSpec::TrackingLoss { start, end }
            | FaultSpec::Drop { start, end }
            | FaultSpec::Corrupt { start, end, .. }
            | FaultSpec::Stale { start, end }
            | FaultSpec::Duplicate { start, end }
            | FaultSpec::Delay { start, end, .. }
            | FaultSpec::Reorder { start, end }
            | FaultSpec::Stall { start, end }
            | FaultSpec::CpuHog { start, end, .. }
            | FaultSpec::GroundEffect { start, end, .. } => vec![[*start, *end]],
        }
    }

    /// The kind's name, as a scenario writes it.
    pub fn kind(&self) -> &'static str {
        match self {
            FaultSpec::UniformBursts { .. } => "uniform_bursts",
            FaultSpec::Step { .. } => "step",
            FaultSpec::Ramp { .. } => "ramp",
            FaultSpec::StuckAt { .. } => "stuck_at",
            FaultSpec::Dropout { .. } => "dropout",
            FaultSpec::Garbage { .. } => "garbage",
            FaultSpec::Wrong { .. } => "wrong",
            FaultSpec::Spikes { .. } => "spikes",
            FaultSpec::Drift { .. } => "drift",
            FaultSpec::Intermittent { .. } => "intermittent",
            FaultSpec::TrackingLoss { .. } => "tracking_loss",
            FaultSpec::Drop { .. } => "drop",
            FaultSpec::Corrupt { .. } => "corrupt",
            FaultSpec::Stale { .. } => "stale",
            FaultSpec::Duplicate { .. } => "duplicate",
            FaultSpec::Delay { .. } => "delay",
            FaultSpec::Reorder { .. } => "reorder",
            FaultSpec::Kill { .. } => "kill",
            FaultSpec::Stall { .. } => "stall",
            FaultSpec::Exit { .. } => "exit",
            FaultSpec::Hang { .. } => "hang",
            FaultSpec::CpuHog { .. } => "cpu_hog",
            FaultSpec::GroundEffect { .. } => "ground_effect",
        }
    }

    pub fn validate(&self, c: &crate::check::Check) -> Result<(), crate::check::ScenarioError> {
        let window = |a: f64, b: f64| -> Result<(), crate::check::ScenarioError> {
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
            FaultSpec::Dropout { start, end }
            | FaultSpec::TrackingLoss { start, end }
            | FaultSpec::Stall { start, end }
            | FaultSpec::Drop { start, end }
            | FaultSpec::Stale { start, end }
            | FaultSpec::Reorder { start, end }
            | FaultSpec::Duplicate { start, end } => window(*start, *end)?,
            FaultSpec::Delay {
                start,
                end,
                delay_ms,
                jitter_ms,
            } => {
                window(*start, *end)?;
                if !(delay_ms.is_finite() && (0.0..=10_000.0).contains(delay_ms)) {
                    return Err(c.bad(
                        "delay_ms",
                        format!("must be in [0, 10000] ms, got {delay_ms}"),
                    ));
                }
                if !(jitter_ms.is_finite() && (0.0..=*delay_ms).contains(jitter_ms)) {
                    return Err(c.bad(
                        "jitter_ms",
                        format!("must be in [0, delay_ms = {delay_ms}] ms, got {jitter_ms}"),
                    ));
                }
            }
            FaultSpec::Corrupt { start, end, bits } => {
                window(*start, *end)?;
                if !(1..=64).contains(bits) {
                    return Err(c.bad("bits", format!("flips 1..=64 bits, got {bits}")));
                }
            }
            FaultSpec::Kill { at } | FaultSpec::Hang { at } => c.finite_nonneg("at", *at)?,
            FaultSpec::Exit { at, code } => {
                c.finite_nonneg("at", *at)?;
                if !(1..=255).contains(code) {
                    return Err(c.bad("code", format!("an error exit is 1..=255, got {code}")));
                }
            }
            FaultSpec::CpuHog {
                start,
                end,
                priority,
                ..
            } => {
                window(*start, *end)?;
                if let Some(p) = priority {
                    if !(1..=99).contains(p) {
                        return Err(c.bad(
                            "priority",
                            format!("must be a SCHED_FIFO priority in 1..=99, got {p}"),
                        ));
                    }
                }
            }
            FaultSpec::Garbage {
                start,
                end,
                values,
                range,
            } => {
                window(*start, *end)?;
                match (values, range) {
                    (GarbageValues::Random, None) => {
                        return Err(c.bad("range", "`values = \"random\"` needs `range = [lo, hi]`"))
                    }
                    (GarbageValues::Random, Some([lo, hi])) => {
                        c.finite("range", *lo)?;
                        c.finite("range", *hi)?;
                        if lo > hi {
                            return Err(c.bad("range", format!("[{lo}, {hi}] is not ordered")));
                        }
                    }
                    (_, Some(_)) => {
                        return Err(c.bad("range", "only `values = \"random\"` takes a range"))
                    }
                    (_, None) => {}
                }
            }
            FaultSpec::Wrong {
                start,
                end,
                offset,
                scale,
            } => {
                window(*start, *end)?;
                c.finite("offset", *offset)?;
                c.finite("scale", *scale)?;
            }
            FaultSpec::Spikes {
                start,
                end,
                max_range,
            } => {
                window(*start, *end)?;
                c.finite("max_range", *max_range)?;
            }
            FaultSpec::Drift {
                start,
                end,
                rate,
                sigma,
            } => {
                window(*start, *end)?;
                c.finite("rate", *rate)?;
                c.finite_nonneg("sigma", *sigma)?;
            }
            FaultSpec::Intermittent {
                start,
                end,
                mean_on_s,
                mean_off_s,
            } => {
                window(*start, *end)?;
                c.pos("mean_on_s", *mean_on_s)?;
                c.pos("mean_off_s", *mean_off_s)?;
            }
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
/// Faults of every level in one scenario (a chaos flight has a hundred).
pub const MAX_LIST: usize = 1024;

/// The state of one fault's random draws: the tick of its next event, the
/// value in force, its generator's words, and its probability gate's (zero
/// where a fault has none).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct DrawState {
    pub next: u64,
    pub value: f64,
    pub gen: [u64; 4],
    pub gate: [u64; 4],
}

fn gen_words(g: &Uniform) -> [u64; 4] {
    match g {
        Uniform::Simulink(g) => [g.x as u64, 0, 0, 0],
        Uniform::Pcg(g) => g.words(),
    }
}

fn set_gen(g: &mut Uniform, w: [u64; 4]) {
    match g {
        Uniform::Simulink(g) => g.x = w[0] as u32,
        Uniform::Pcg(g) => *g = Pcg64::from_words(w),
    }
}

/// Stream ids of the probability gates, apart from the faults' own (0..MAX_FAULTS).
const GATE_STREAM: u64 = 64;

/// One fault of a model: its slot in the scenario's list, its target, its
/// probability gate, and its kind's state.
#[derive(Clone, Debug)]
struct Entry {
    /// Its place among the scenario's sensor faults: its snapshot slot.
    slot: usize,
    target: Target,
    gate: Option<(f64, Uniform)>,
    kind: Active,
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
            match &e.kind {
                Active::Bursts { draw, .. } | Active::Ground { draw, .. } => {
                    (o.next, o.value, o.gen) = (draw.next, draw.value, gen_words(&draw.gen))
                }
                Active::Garbage { gen, .. } => o.gen = gen_words(gen),
                Active::Drift { bias, gen, .. } => (o.value, o.gen) = (*bias, gen_words(gen)),
                Active::Intermittent { off, next, gen, .. } => {
                    (o.next, o.value, o.gen) = (*next, *off as u8 as f64, gen_words(gen))
                }
                _ => {}
            }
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
            match &mut e.kind {
                Active::Bursts { draw, .. } | Active::Ground { draw, .. } => {
                    draw.next = s.next;
                    draw.value = s.value;
                    set_gen(&mut draw.gen, s.gen);
                }
                Active::Garbage { gen, .. } => set_gen(gen, s.gen),
                Active::Drift { bias, gen, .. } => {
                    *bias = s.value;
                    set_gen(gen, s.gen);
                }
                Active::Intermittent { off, next, gen, .. } => {
                    *next = s.next;
                    *off = s.value != 0.0;
                    set_gen(gen, s.gen);
                }
                _ => {}
            }
            if let Some((_, g)) = &mut e.gate {
                set_gen(g, s.gate);
            }
        }
    }

    /// The faults of `targets`; each draws from streams of its own index, so
    /// that adding a fault never shifts another's draws.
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
            .map(|(i, f)| Entry {
                slot: slots[i],
                target: f.target.clone(),
                gate: f
                    .probability
                    .map(|p| (p, Uniform::new(rng, seed, GATE_STREAM + i as u64))),
                kind: Active::new(&f.spec, Uniform::new(rng, seed, i as u64), tick_s),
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
            let (o, x) = match e.target {
                Target::Altimeter => (&mut out.altimeter, inp.z),
                Target::Imu => (&mut out.imu, inp.v),
                Target::Vision => (&mut out.vision, inp.z),
                // the launcher injects them; never in a sensor model
                Target::Service(_) | Target::Stream(_) | Target::Cpu => continue,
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

impl Window {
    /// The first tick from `k` on inside the window (u64::MAX: none).
    fn next_open(&self, k: u64) -> u64 {
        if k > self.last || self.first > self.last {
            u64::MAX
        } else {
            k.max(self.first)
        }
    }
}

impl Entry {
    /// The first tick from `k` on at which this fault may act or must step;
    /// before it, it has no effect and changes no state. A redrawn uniform
    /// (bursts, ground effect) catches its draws up when next read, so its
    /// values stay those of one draw a period from t = 0. A gate, and the
    /// faults that draw or integrate every tick, step every tick.
    fn quiet_from(&self, k: u64) -> u64 {
        if self.gate.is_some() {
            return k;
        }
        match &self.kind {
            Active::Inert => u64::MAX,
            Active::Bursts { windows, .. } => windows
                .iter()
                .map(|w| w.next_open(k))
                .min()
                .unwrap_or(u64::MAX),
            Active::Step { w, .. }
            | Active::Ramp { w, .. }
            | Active::Stuck { w, .. }
            | Active::Dropout { w }
            | Active::Wrong { w, .. }
            | Active::Spikes { w, .. }
            | Active::Ground { w, .. } => w.next_open(k),
            Active::Garbage { w, values, .. } => match values {
                GarbageValues::NonFinite | GarbageValues::Random => k,
                _ => w.next_open(k),
            },
            Active::Drift { .. } | Active::Intermittent { .. } => k,
        }
    }
}

impl Active {
    fn new(s: &FaultSpec, gen: Uniform, tick_s: f64) -> Self {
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
                draw: Redraw::new(*redraw_s, tick_s, gen),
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
            FaultSpec::Dropout { start, end } | FaultSpec::TrackingLoss { start, end } => {
                Active::Dropout { w: w(*start, *end) }
            }
            FaultSpec::Garbage {
                start,
                end,
                values,
                range,
            } => Active::Garbage {
                w: w(*start, *end),
                values: *values,
                range: range.unwrap_or([0.0, 0.0]),
                gen,
            },
            FaultSpec::Wrong {
                start,
                end,
                offset,
                scale,
            } => Active::Wrong {
                w: w(*start, *end),
                offset: *offset,
                scale: *scale,
            },
            FaultSpec::Spikes {
                start,
                end,
                max_range,
            } => Active::Spikes {
                w: w(*start, *end),
                max_range: *max_range,
            },
            FaultSpec::Drift {
                start,
                end,
                rate,
                sigma,
            } => Active::Drift {
                w: w(*start, *end),
                rate: *rate,
                sigma: *sigma,
                sqrt_tick_s: tick_s.sqrt(),
                bias: 0.0,
                gen,
            },
            FaultSpec::Intermittent {
                start,
                end,
                mean_on_s,
                mean_off_s,
            } => {
                let w = w(*start, *end);
                Active::Intermittent {
                    next: w.first,
                    w,
                    mean_on_ticks: mean_on_s / tick_s,
                    mean_off_ticks: mean_off_s / tick_s,
                    off: false,
                    gen,
                }
            }
            // the launcher's and the runner's: never in a sensor model
            FaultSpec::Drop { .. }
            | FaultSpec::Corrupt { .. }
            | FaultSpec::Stale { .. }
            | FaultSpec::Duplicate { .. }
            | FaultSpec::Delay { .. }
            | FaultSpec::Reorder { .. }
            | FaultSpec::Kill { .. }
            | FaultSpec::Stall { .. }
            | FaultSpec::Exit { .. }
            | FaultSpec::Hang { .. }
            | FaultSpec::CpuHog { .. } => Active::Inert,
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
                draw: Redraw::new(*redraw_s, tick_s, gen),
            },
        }
    }

    /// Adds this fault's effect at tick `k` on a reading of true value `x`
    /// (`z` the height, for the ground effect); `gated` is its probability
    /// gate's verdict for this tick.
    #[inline]
    fn apply(&mut self, k: u64, x: f64, z: f64, tick_s: f64, gated: bool, out: &mut FaultEffect) {
        match self {
            Active::Inert => {}
            Active::Bursts {
                lo,
                hi,
                windows,
                draw,
            } => {
                if gated && windows.iter().any(|w| w.contains(k)) {
                    out.delta += *lo + (*hi - *lo) * draw.at(k);
                }
            }
            Active::Step { w, magnitude } => {
                if gated && w.contains(k) {
                    out.delta += *magnitude;
                }
            }
            Active::Ramp { w, start, rate } => {
                if gated && w.contains(k) {
                    out.delta += *rate * (k as f64 * tick_s - *start);
                }
            }
            Active::Stuck { w, value } => {
                if gated && w.contains(k) {
                    out.set_stuck(*value);
                }
            }
            Active::Dropout { w } => {
                if gated && w.contains(k) {
                    out.dropout = true;
                }
            }
            Active::Garbage {
                w,
                values,
                range,
                gen,
            } => {
                // one draw a tick from t = 0 where the values are drawn
                let u = match values {
                    GarbageValues::NonFinite | GarbageValues::Random => gen.next_f64(),
                    _ => 0.0,
                };
                if gated && w.contains(k) {
                    out.set_replace(match values {
                        GarbageValues::Nan => f64::NAN,
                        GarbageValues::Inf => f64::INFINITY,
                        GarbageValues::NegInf => f64::NEG_INFINITY,
                        GarbageValues::NonFinite => [f64::NAN, f64::INFINITY, f64::NEG_INFINITY]
                            [((u * 3.0) as usize).min(2)],
                        GarbageValues::Random => range[0] + (range[1] - range[0]) * u,
                    });
                }
            }
            Active::Wrong { w, offset, scale } => {
                if gated && w.contains(k) {
                    // y = scale·x + offset, as an additive δ
                    out.delta += (*scale - 1.0) * x + *offset;
                }
            }
            Active::Spikes { w, max_range } => {
                if gated && w.contains(k) {
                    out.set_replace(*max_range);
                }
            }
            Active::Drift {
                w,
                rate,
                sigma,
                sqrt_tick_s,
                bias,
                gen,
            } => {
                // a Gaussian step by Box–Muller, two draws a tick from t = 0
                let n = if *sigma > 0.0 {
                    let (u1, u2) = (gen.next_f64(), gen.next_f64());
                    (-2.0 * (1.0 - u1).ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
                } else {
                    0.0
                };
                if w.contains(k) {
                    *bias += *rate * tick_s + *sigma * *sqrt_tick_s * n;
                    if gated {
                        out.delta += *bias;
                    }
                } else {
                    *bias = 0.0;
                }
            }
            Active::Intermittent {
                w,
                mean_on_ticks,
                mean_off_ticks,
                off,
                next,
                gen,
            } => {
                if !w.contains(k) {
                    *off = false;
                    return;
                }
                // toggles at exponential times, drawn as each phase begins
                while k >= *next {
                    *off = !*off;
                    let mean = if *off {
                        *mean_off_ticks
                    } else {
                        *mean_on_ticks
                    };
                    let u = gen.next_f64();
                    *next += ((-(1.0 - u).ln() * mean).round() as u64).max(1);
                }
                if gated && *off {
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
                if gated && w.contains(k) && z < *below_z {
                    let u = draw.at(k);
                    let depth = ((*below_z - z) / *below_z).clamp(0.0, 1.0);
                    let scale = *jitter_lo + (1.0 - *jitter_lo) * u;
                    out.delta += *gain * depth.powf(*exponent) * scale;
                }
            }
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) fn model(specs: &[FaultSpec], rng: RngKind, seed: u64, tick_s: f64) -> FaultModel {
        let f: Vec<Fault> = specs.iter().cloned().map(Fault::from).collect();
        FaultModel::new(
            &f,
            &[Target::Altimeter, Target::Imu, Target::Vision],
            rng,
            seed,
            tick_s,
        )
    }

    pub(crate) fn at(tick: u64, z: f64) -> FaultInput {
        FaultInput { tick, z, v: 0.0 }
    }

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
        let mut m = model(&[paper_bursts(true)], RngKind::Simulink, 0, 0.01);
        let mut g = SimulinkUniform::new(0);
        let draws: Vec<f64> = (0..150).map(|_| g.next_f64()).collect();
        let d: Vec<f64> = (0..=3000)
            .map(|k| m.step(at(k, 0.5)).altimeter.delta)
            .collect();
        assert_eq!(d[499], 0.0);
        assert_eq!(d[500], 0.01 + 0.19 * draws[25]);
        assert_eq!(d[519], 0.01 + 0.19 * draws[25]);
        assert_eq!(d[520], 0.01 + 0.19 * draws[26]);
        assert_eq!(d[600], 0.01 + 0.19 * draws[30]);
        assert_eq!(d[601], 0.0);
        assert_eq!(d[2800], 0.01 + 0.19 * draws[140]);
        let mut open = model(&[paper_bursts(false)], RngKind::Simulink, 0, 0.01);
        let d2: Vec<f64> = (0..=3000)
            .map(|k| open.step(at(k, 0.5)).altimeter.delta)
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
        let mut m = model(&specs, RngKind::Pcg, 7, 0.01);
        let d: Vec<f64> = (0..400)
            .map(|k| m.step(at(k, 1.0)).altimeter.delta)
            .collect();
        assert_eq!(d[99], 0.0);
        assert!((d[150] - 0.25).abs() < 1e-12);
        assert_eq!(d[300], -0.1, "a downward step");
        assert_eq!(d[351], 0.0);
        let mut s = model(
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
        assert_eq!(s.step(at(50, 1.0)).altimeter.stuck(), Some(0.7));
        assert!(!s.step(at(150, 1.0)).altimeter.active());
        assert!(s.step(at(200, 1.0)).altimeter.dropout);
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
        let mut m = model(&[spec], RngKind::Pcg, 0, 0.01);
        assert_eq!(m.step(at(0, 0.7)).altimeter.delta, 0.0);
        let a = m.step(at(1, 0.45)).altimeter.delta;
        let b = m.step(at(2, 0.30)).altimeter.delta;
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

    fn parse(text: &str) -> Result<Vec<Fault>, String> {
        #[derive(Deserialize)]
        struct F {
            faults: Vec<Fault>,
        }
        toml::from_str::<F>(text)
            .map(|f| f.faults)
            .map_err(|e| e.to_string())
    }

    #[test]
    fn px4_aliases_targets_and_probability_parse_and_round_trip() {
        let f = parse(
            r#"
[[faults]]
kind = "off"
start = 1.0
end = 2.0
[[faults]]
kind = "stuck"
target = "distance_sensor"
start = 1.0
end = 2.0
value = 0.3
[[faults]]
kind = "tracking_loss"
start = 3.0
end = 4.0
[[faults]]
kind = "wrong"
target = "accel"
start = 0.0
end = 1.0
offset = 0.2
probability = 0.5
"#,
        )
        .unwrap();
        assert_eq!(
            f[0].spec,
            FaultSpec::Dropout {
                start: 1.0,
                end: 2.0
            }
        );
        assert!(matches!(f[1].spec, FaultSpec::StuckAt { value, .. } if value == 0.3));
        assert_eq!(f[1].target, Target::Altimeter);
        assert_eq!(
            f[2].target,
            Target::Vision,
            "tracking_loss defaults to vision"
        );
        assert_eq!(
            (f[3].target.clone(), f[3].probability),
            (Target::Imu, Some(0.5))
        );
        assert!(matches!(f[3].spec, FaultSpec::Wrong { scale, .. } if scale == 1.0));
        // written back with the canonical names, and read again the same
        #[derive(Serialize)]
        struct W<'a> {
            faults: &'a [Fault],
        }
        let text = toml::to_string(&W { faults: &f }).unwrap();
        assert!(text.contains("kind = \"dropout\"") && text.contains("target = \"imu\""));
        assert_eq!(parse(&text).unwrap(), f);
        // a wrong field is named
        let e = parse("[[faults]]\nkind = \"spikes\"\nstart = 0.0\nend = 1.0\nmax_rang = 5.0\n")
            .unwrap_err();
        assert!(e.contains("max_rang"), "{e}");
        // an unknown target reads as a service name; validation names it
        let f = parse("[[faults]]\nkind = \"off\"\nstart = 0.0\nend = 1.0\ntarget = \"lidar\"\n")
            .unwrap();
        let c = crate::check::Check::new("s.toml").at("faults").at("0");
        let e = f[0]
            .validate_in(&c, &crate::flight::flight_service_names())
            .unwrap_err()
            .to_string();
        assert!(e.contains("faults.0.target") && e.contains("lidar"), "{e}");
    }

    #[test]
    fn targets_and_kinds_that_do_not_fit_are_refused_by_name() {
        let c = crate::check::Check::new("s.toml").at("faults").at("0");
        let bad = |f: Fault, field: &str| {
            let e = f
                .validate_in(&c, &crate::flight::flight_service_names())
                .unwrap_err()
                .to_string();
            assert!(e.contains(&format!("faults.0.{field}")), "{e}");
        };
        let w = |spec: FaultSpec, target: Target, probability: Option<f64>| Fault {
            target,
            probability,
            spec,
        };
        let step = FaultSpec::Step {
            start: 0.0,
            end: 1.0,
            magnitude: 0.1,
        };
        bad(w(step.clone(), Target::Vision, None), "target");
        bad(
            w(
                FaultSpec::TrackingLoss {
                    start: 0.0,
                    end: 1.0,
                },
                Target::Altimeter,
                None,
            ),
            "target",
        );
        bad(w(step.clone(), Target::Altimeter, Some(1.5)), "probability");
        bad(
            w(step.clone(), Target::Altimeter, Some(-0.1)),
            "probability",
        );
        // 0 never acts: the first point of a sweep
        assert!(w(step.clone(), Target::Altimeter, Some(0.0))
            .validate_in(&c, &crate::flight::flight_service_names())
            .is_ok());
        let spikes = FaultSpec::Spikes {
            start: 0.0,
            end: 1.0,
            max_range: 5.0,
        };
        bad(w(spikes.clone(), Target::Altimeter, None), "probability");
        assert!(w(spikes, Target::Altimeter, Some(0.1))
            .validate_in(&c, &crate::flight::flight_service_names())
            .is_ok());
        bad(
            w(
                FaultSpec::Garbage {
                    start: 0.0,
                    end: 1.0,
                    values: GarbageValues::Random,
                    range: None,
                },
                Target::Altimeter,
                None,
            ),
            "range",
        );
        assert!(w(step, Target::Imu, None)
            .validate_in(&c, &crate::flight::flight_service_names())
            .is_ok());
    }

    fn one(spec: FaultSpec, target: Target, probability: Option<f64>, seed: u64) -> FaultModel {
        FaultModel::new(
            &[Fault {
                target,
                probability,
                spec,
            }],
            &[Target::Altimeter, Target::Imu, Target::Vision],
            RngKind::Pcg,
            seed,
            0.01,
        )
    }

    #[test]
    fn garbage_wrong_and_spikes_shape_the_reading() {
        let mut g = one(
            FaultSpec::Garbage {
                start: 1.0,
                end: 2.0,
                values: GarbageValues::NonFinite,
                range: None,
            },
            Target::Altimeter,
            None,
            3,
        );
        let r: Vec<Option<f64>> = (0..300)
            .map(|k| g.step(at(k, 0.5)).altimeter.replace())
            .collect();
        assert!(r[..100].iter().all(Option::is_none) && r[201..].iter().all(Option::is_none));
        let w: Vec<f64> = r[100..=200].iter().map(|x| x.unwrap()).collect();
        assert!(w.iter().all(|x| !x.is_finite()));
        assert!(w.iter().any(|x| x.is_nan()));
        assert!(w.contains(&f64::INFINITY) && w.contains(&f64::NEG_INFINITY));
        let mut rnd = one(
            FaultSpec::Garbage {
                start: 0.0,
                end: 1.0,
                values: GarbageValues::Random,
                range: Some([-3.0, 7.0]),
            },
            Target::Altimeter,
            None,
            3,
        );
        let v: Vec<f64> = (0..100)
            .map(|k| rnd.step(at(k, 0.5)).altimeter.replace().unwrap())
            .collect();
        assert!(v.iter().all(|x| (-3.0..7.0).contains(x)));
        assert!(v.windows(2).any(|p| p[0] != p[1]));
        // wrong: y = 1.1·x + 0.2 on the IMU's velocity, not on the altimeter
        let mut wr = one(
            FaultSpec::Wrong {
                start: 0.0,
                end: 1.0,
                offset: 0.2,
                scale: 1.1,
            },
            Target::Imu,
            None,
            0,
        );
        let e = wr.step(FaultInput {
            tick: 5,
            z: 0.5,
            v: 2.0,
        });
        assert!((2.0 + e.imu.delta - (1.1 * 2.0 + 0.2)).abs() < 1e-12);
        assert!(!e.altimeter.active());
        // spikes: the share of spiking ticks is the probability
        let mut sp = one(
            FaultSpec::Spikes {
                start: 0.0,
                end: 100.0,
                max_range: 5.0,
            },
            Target::Altimeter,
            Some(0.1),
            9,
        );
        let n = (0..10_000)
            .filter(|&k| sp.step(at(k, 0.5)).altimeter.replace() == Some(5.0))
            .count();
        // binomial(10 000, 0.1): σ = 30
        assert!(
            (900..=1100).contains(&n),
            "{n} spikes in 10 000 ticks at p = 0.1"
        );
    }

    #[test]
    fn drift_walks_from_its_start_and_intermittent_alternates() {
        let mut d = one(
            FaultSpec::Drift {
                start: 1.0,
                end: 3.0,
                rate: 0.1,
                sigma: 0.0,
            },
            Target::Altimeter,
            None,
            0,
        );
        let x: Vec<f64> = (0..400)
            .map(|k| d.step(at(k, 0.5)).altimeter.delta)
            .collect();
        assert_eq!(x[99], 0.0);
        assert!((x[200] - 0.1 * 1.01).abs() < 1e-9, "{}", x[200]);
        assert!((x[300] - 0.1 * 2.01).abs() < 1e-9);
        assert_eq!(x[301], 0.0, "gone at the window's end");
        // with σ the walk spreads as σ·√t around the trend
        let spread: Vec<f64> = (0..400)
            .map(|seed| {
                let mut m = one(
                    FaultSpec::Drift {
                        start: 0.0,
                        end: 10.0,
                        rate: 0.0,
                        sigma: 0.5,
                    },
                    Target::Altimeter,
                    None,
                    seed,
                );
                (0..400)
                    .map(|k| m.step(at(k, 0.5)).altimeter.delta)
                    .last()
                    .unwrap()
            })
            .collect();
        let var = spread.iter().map(|x| x * x).sum::<f64>() / spread.len() as f64;
        // σ²·t = 0.25·4 = 1; the sample variance of 400 is within ±25 %
        assert!((0.75..1.25).contains(&var), "variance {var}");
        let mut i = one(
            FaultSpec::Intermittent {
                start: 0.0,
                end: 100.0,
                mean_on_s: 0.5,
                mean_off_s: 0.2,
            },
            Target::Altimeter,
            None,
            1,
        );
        let off: Vec<bool> = (0..10_000)
            .map(|k| i.step(at(k, 0.5)).altimeter.dropout)
            .collect();
        assert!(off[0], "an outage first");
        let share = off.iter().filter(|x| **x).count() as f64 / off.len() as f64;
        // 0.2 / (0.2 + 0.5) ≈ 0.29 over about 140 cycles
        assert!((0.2..0.38).contains(&share), "share off {share}");
        let toggles = off.windows(2).filter(|p| p[0] != p[1]).count();
        assert!((200..=360).contains(&toggles), "{toggles} toggles");
    }

    #[test]
    fn adding_a_fault_never_shifts_another_s_draws() {
        let bursts = paper_bursts(true);
        let alone = model(std::slice::from_ref(&bursts), RngKind::Pcg, 4, 0.01);
        let with = FaultModel::new(
            &[
                bursts.into(),
                Fault {
                    target: Target::Imu,
                    probability: Some(0.3),
                    spec: FaultSpec::Garbage {
                        start: 0.0,
                        end: 30.0,
                        values: GarbageValues::NonFinite,
                        range: None,
                    },
                },
            ],
            &[Target::Altimeter, Target::Imu],
            RngKind::Pcg,
            4,
            0.01,
        );
        let (mut a, mut b) = (alone, with);
        for k in 0..3000 {
            assert_eq!(
                a.step(at(k, 0.5)).altimeter,
                b.step(at(k, 0.5)).altimeter,
                "tick {k}"
            );
        }
    }

    #[test]
    fn a_restored_model_draws_on_as_the_original() {
        let faults: Vec<Fault> = vec![
            paper_bursts(true).into(),
            Fault {
                target: Target::Altimeter,
                probability: Some(0.4),
                spec: FaultSpec::Drift {
                    start: 0.5,
                    end: 20.0,
                    rate: 0.01,
                    sigma: 0.1,
                },
            },
            FaultSpec::Intermittent {
                start: 1.0,
                end: 20.0,
                mean_on_s: 0.3,
                mean_off_s: 0.1,
            }
            .into(),
            Fault {
                target: Target::Imu,
                probability: None,
                spec: FaultSpec::Garbage {
                    start: 0.0,
                    end: 20.0,
                    values: GarbageValues::Random,
                    range: Some([0.0, 1.0]),
                },
            },
        ];
        let all = [Target::Altimeter, Target::Imu];
        let mut a = FaultModel::new(&faults, &all, RngKind::Pcg, 11, 0.01);
        for k in 0..777 {
            a.step(at(k, 0.5));
        }
        let mut b = FaultModel::new(&faults, &all, RngKind::Pcg, 11, 0.01);
        b.set_draws(&a.draws());
        for k in 777..2000 {
            let (x, y) = (a.step(at(k, 0.5)), b.step(at(k, 0.5)));
            assert_eq!(x.altimeter, y.altimeter, "tick {k}");
            assert_eq!(
                x.imu.replace().map(f64::to_bits),
                y.imu.replace().map(f64::to_bits)
            );
        }
    }

    #[test]
    fn transport_and_process_faults_need_a_stream_a_service_or_the_cpu() {
        let c = crate::check::Check::new("s.toml").at("faults").at("0");
        let one = |text: &str| parse(&format!("[[faults]]\n{text}")).unwrap().remove(0);
        let ok = |text: &str| {
            one(text)
                .validate_in(&c, &crate::flight::flight_service_names())
                .map_err(|e| e.to_string())
        };
        // `altimeter` names the stream for a transport fault
        let f = one("kind = \"stale\"\ntarget = \"altimeter\"\nstart = 0.0\nend = 1.0");
        assert_eq!(f.target, Target::Stream("altimeter".into()));
        assert!(f
            .validate_in(&c, &crate::flight::flight_service_names())
            .is_ok());
        let e = ok("kind = \"drop\"\ntarget = \"pose\"\nstart = 0.0\nend = 1.0").unwrap_err();
        assert!(e.contains("faults.0.probability"), "{e}");
        let e =
            ok("kind = \"corrupt\"\ntarget = \"ftc_control\"\nstart = 0.0\nend = 1.0").unwrap_err();
        assert!(e.contains("faults.0.target") && e.contains("thrust"), "{e}");
        let e = ok("kind = \"kill\"\ntarget = \"thrust\"\nat = 1.0").unwrap_err();
        assert!(e.contains("faults.0.target"), "{e}");
        let e = ok("kind = \"exit\"\ntarget = \"sensors\"\nat = 1.0\ncode = 0").unwrap_err();
        assert!(e.contains("faults.0.code"), "{e}");
        let e = ok("kind = \"step\"\ntarget = \"plant\"\nstart = 0.0\nend = 1.0\nmagnitude = 0.1")
            .unwrap_err();
        assert!(e.contains("acts on a sensor"), "{e}");
        let e = ok("kind = \"hang\"\ntarget = \"plant\"\nat = 1.0\nprobability = 0.5").unwrap_err();
        assert!(e.contains("faults.0.probability"), "{e}");
        assert!(ok("kind = \"cpu_hog\"\nstart = 1.0\nend = 2.0\npriority = 75").is_ok());
        let e = ok("kind = \"cpu_hog\"\nstart = 1.0\nend = 2.0\npriority = 120").unwrap_err();
        assert!(e.contains("faults.0.priority"), "{e}");
        // none of them enters a sensor model
        let mut m = FaultModel::new(
            &[one("kind = \"kill\"\ntarget = \"plant\"\nat = 0.0")],
            &[Target::Altimeter, Target::Imu, Target::Vision],
            RngKind::Pcg,
            0,
            0.01,
        );
        assert_eq!(m.step(at(0, 0.5)), FaultEffects::default());
    }
}
