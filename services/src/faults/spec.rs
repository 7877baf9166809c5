//! One `[[faults]]` entry: its mechanism's kind, its target and its
//! probability, as a scenario writes it and as it is checked.

use super::cpu::{self, CpuFault};
use super::process::{self, ProcessFault};
use super::sensor::{self, SensorFault};
use super::target::Target;
use super::transport::{self, TransportFault};
use crate::check::{Check, ScenarioError};
use serde::{Deserialize, Serialize};

/// A fault of the library, by the mechanism that injects it. A scenario
/// writes it flat, `kind = "…"` beside its fields, whatever its mechanism.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(untagged)]
pub enum FaultSpec {
    /// A sensor model's: both executors fly it.
    Sensor(SensorFault),
    /// A stream publisher's.
    Transport(TransportFault),
    /// The launcher's, on a service's process.
    Process(ProcessFault),
    /// The launcher's, on a CPU.
    Cpu(CpuFault),
}

impl From<SensorFault> for FaultSpec {
    fn from(f: SensorFault) -> Self {
        FaultSpec::Sensor(f)
    }
}

impl From<TransportFault> for FaultSpec {
    fn from(f: TransportFault) -> Self {
        FaultSpec::Transport(f)
    }
}

impl From<ProcessFault> for FaultSpec {
    fn from(f: ProcessFault) -> Self {
        FaultSpec::Process(f)
    }
}

impl From<CpuFault> for FaultSpec {
    fn from(f: CpuFault) -> Self {
        FaultSpec::Cpu(f)
    }
}

impl FaultSpec {
    /// Reads a fault's table by its `kind`, with the mechanism's own serde
    /// messages (a missing or misspelt field is named).
    pub fn from_table(t: toml::Table) -> Result<Self, toml::de::Error> {
        let kind = match t.get("kind") {
            Some(toml::Value::String(k)) => k.clone(),
            Some(_) => String::new(),
            None => return Err(serde::de::Error::missing_field("kind")),
        };
        let v = toml::Value::Table(t);
        let is = |kinds: &[&str]| kinds.contains(&kind.as_str());
        if is(transport::KINDS) {
            TransportFault::deserialize(v).map(FaultSpec::Transport)
        } else if is(process::KINDS) {
            ProcessFault::deserialize(v).map(FaultSpec::Process)
        } else if is(cpu::KINDS) {
            CpuFault::deserialize(v).map(FaultSpec::Cpu)
        } else if is(sensor::KINDS)
            || sensor::ALIASES.iter().any(|(a, _)| *a == kind)
            || kind.is_empty()
        {
            // not a string: serde's own message says what `kind` is
            SensorFault::deserialize(v).map(FaultSpec::Sensor)
        } else {
            let names = [sensor::KINDS, transport::KINDS, process::KINDS, cpu::KINDS]
                .concat()
                .join("`, `");
            Err(serde::de::Error::custom(format!(
                "unknown variant `{kind}`, expected one of `{names}`"
            )))
        }
    }

    /// The kind's name, as a scenario writes it.
    pub fn kind(&self) -> &'static str {
        match self {
            FaultSpec::Sensor(f) => f.kind(),
            FaultSpec::Transport(f) => f.kind(),
            FaultSpec::Process(f) => f.kind(),
            FaultSpec::Cpu(f) => f.kind(),
        }
    }

    /// A fault of the transport, injected by a stream's publisher.
    pub fn is_transport(&self) -> bool {
        matches!(self, FaultSpec::Transport(_))
    }

    /// When the fault acts: its windows [start, end] in seconds; an instant
    /// fault (`kill`, `exit`, `hang`) gives [at, at].
    pub fn intervals(&self) -> Vec<[f64; 2]> {
        match self {
            FaultSpec::Sensor(f) => f.intervals(),
            FaultSpec::Transport(f) => vec![f.window()],
            FaultSpec::Process(f) => vec![f.window()],
            FaultSpec::Cpu(f) => vec![f.window()],
        }
    }

    pub fn validate(&self, c: &Check) -> Result<(), ScenarioError> {
        match self {
            FaultSpec::Sensor(f) => f.validate(c),
            FaultSpec::Transport(f) => f.validate(c),
            FaultSpec::Process(f) => f.validate(c),
            FaultSpec::Cpu(f) => f.validate(c),
        }
    }
}

/// One `[[faults]]` entry: a kind with its parameters, what it acts on
/// (`target`: the altimeter unless given; vision for `tracking_loss`; a
/// stream, a service or the CPU by mechanism) and an optional `probability`
/// (toxicity) of acting on each tick of its window.
#[derive(Clone, Debug, PartialEq)]
pub struct Fault {
    pub target: Target,
    pub probability: Option<f64>,
    pub spec: FaultSpec,
}

impl From<FaultSpec> for Fault {
    fn from(spec: FaultSpec) -> Self {
        let target = match spec {
            FaultSpec::Sensor(SensorFault::TrackingLoss { .. }) => Target::Vision,
            FaultSpec::Sensor(_) => Target::Altimeter,
            // a stream or a process fault names its own; validation says so
            FaultSpec::Transport(_) => Target::Stream(String::new()),
            FaultSpec::Process(_) => Target::Service(String::new()),
            FaultSpec::Cpu(_) => Target::Cpu,
        };
        Self {
            target,
            probability: None,
            spec,
        }
    }
}

impl From<SensorFault> for Fault {
    fn from(f: SensorFault) -> Self {
        FaultSpec::from(f).into()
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
        let spec = FaultSpec::from_table(t).map_err(|e| D::Error::custom(e.message()))?;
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

/// Most sensor faults of one scenario: the snapshot of a sensors node is
/// fixed-size.
pub const MAX_FAULTS: usize = 8;
/// Faults of every mechanism in one scenario (a chaos flight has a hundred).
pub const MAX_LIST: usize = 1024;
/// Stream ids of the probability gates, apart from the faults' own
/// (0..GATE_STREAM).
pub(crate) const GATE_STREAM: u64 = 64;

/// Checks every fault of a scenario (`c` is the `faults` table).
/// `services`: the services of the scenario's flight graph, which a
/// process fault may target (with `tracked`, the camera's too).
pub fn validate_faults(
    faults: &[Fault],
    services: &[&str],
    c: &Check,
) -> Result<(), ScenarioError> {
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
    pub fn validate_in(&self, c: &Check, services: &[&str]) -> Result<(), ScenarioError> {
        if let Some(p) = self.probability {
            // 0 is a fault that never acts: the first point of a sweep
            if !(p.is_finite() && (0.0..=1.0).contains(&p)) {
                return Err(c.bad("probability", format!("must be in [0, 1], got {p}")));
            }
        }
        self.validate_target(c, services)?;
        match &self.spec {
            FaultSpec::Transport(f) => f.validate_probability(self.probability, c)?,
            FaultSpec::Sensor(f) => f.validate_probability(self.probability, c)?,
            FaultSpec::Process(_) | FaultSpec::Cpu(_) if self.probability.is_some() => {
                return Err(c.bad(
                    "probability",
                    format!(
                        "`{}` happens once; a probability is for sensor faults",
                        self.spec.kind()
                    ),
                ))
            }
            _ => {}
        }
        self.spec.validate(c)
    }

    /// Each mechanism acts on its own kind of target.
    fn validate_target(&self, c: &Check, services: &[&str]) -> Result<(), ScenarioError> {
        let kind = self.spec.kind();
        let bad = |problem: String| Err(c.bad("target", problem));
        match (&self.spec, &self.target) {
            (FaultSpec::Transport(_), Target::Stream(name)) => {
                let streams = stream_names();
                if streams.contains(&name.as_str()) {
                    return Ok(());
                }
                bad(format!(
                    "`{kind}` acts on a stream ({}), got `{name}`",
                    streams.join(", ")
                ))
            }
            (FaultSpec::Transport(_), t) => bad(format!(
                "`{kind}` acts on a stream ({}), not on `{}`",
                stream_names().join(", "),
                t.name()
            )),
            (_, Target::Stream(name)) => bad(format!(
                "`{kind}` does not act on a stream; `{name}` is one"
            )),
            (FaultSpec::Cpu(_), Target::Cpu) => Ok(()),
            (FaultSpec::Cpu(_), _) => bad("`cpu_hog` acts on a CPU: `target = \"cpu\"`".into()),
            (FaultSpec::Process(_), Target::Service(name)) => {
                if services.contains(&name.as_str()) {
                    return Ok(());
                }
                bad(format!(
                    "`{kind}` acts on a service ({}), got `{name}`",
                    services.join(", ")
                ))
            }
            (FaultSpec::Process(_), t) => bad(format!(
                "`{kind}` acts on a service, not on the {}",
                t.name()
            )),
            (FaultSpec::Sensor(_), Target::Service(name)) => bad(format!(
                "`{kind}` acts on a sensor; `{name}` is none (altimeter, imu, vision)"
            )),
            (FaultSpec::Sensor(_), Target::Cpu) => bad(format!("`{kind}` does not act on a CPU")),
            (FaultSpec::Sensor(f), t) => f.validate_target(t, c),
        }
    }
}

fn stream_names() -> Vec<&'static str> {
    hoverguard_schemas::Stream::ALL
        .iter()
        .map(|x| x.name())
        .collect()
}
