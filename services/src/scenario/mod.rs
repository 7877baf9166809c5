//! Scenarios: every parameter of one flight, as TOML, with built-ins.

use crate::check::ScenarioError;
use crate::fault_detection::DetectorConfig;
use crate::faults::Fault;
use crate::ftc_control::{InnerConfig, Law, OuterConfig};
use crate::plant::PlantConfig;
use crate::rng::RngKind;
use crate::sensors::SensorConfig;
use crate::slam::SlamConfig;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

pub mod mavlink;
mod overrides;
mod supervision;
pub mod validate;

pub use supervision::{RestartPolicy, SupervisionConfig};

/// Scoring of a flight.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MetricConfig {
    /// RMSE of z_ref − z over [rmse_from_s, rmse_to_s], end points included.
    pub rmse_from_s: f64,
    pub rmse_to_s: f64,
    /// An alarm within this long after a fault ends still counts as its detection [s].
    pub detection_grace_s: f64,
    /// False alarms that begin before this time are the start-up transient,
    /// counted apart from the flight's [s].
    #[serde(default = "default_startup_s")]
    pub startup_s: f64,
}

fn default_startup_s() -> f64 {
    1.0
}

/// What a consumer does when the sample of its tick is late.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OnTimeout {
    /// Keep waiting: the run stays deterministic (a miss is recorded).
    Wait,
    /// Use the last value and go on, as a flight would.
    Hold,
}

/// What releases a loop in `runtime launch`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Trigger {
    /// Every loop wakes on its own timer at its tick and phase.
    #[default]
    Time,
    /// Only the vehicle's node (the plant) wakes on its timer; every other
    /// loop takes its release as soon as the last one is done and wakes on
    /// its inputs of that tick. The values are those of `time` (under
    /// `wait`, bit for bit); what changes is when they are computed.
    Event,
}

/// When a node's outputs are the flight's samples.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Semantics {
    /// A step's outputs are the samples of its own release's tick (the
    /// plant's of the next): the paper's model, a chain within one tick.
    #[default]
    Synchronous,
    /// Logical Execution Time: a step at release k reads the samples of
    /// tick k, and its outputs are the samples of tick k + its LET (by
    /// default the spacing of its loop's releases in whole ticks,
    /// [`crate::graph::NodeDecl::let_ticks`]). Values are a function of the
    /// schedule: under `hold` they equal `wait`'s while no job overruns.
    Let,
}

/// What a node under LET does when a job ends past its LET's end (an
/// overrun, recorded either way). Under `wait` a late output is always
/// sent, as `wait` gives no sample up: only `stop` acts there.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Overrun {
    /// Under `hold`, the late outputs are not sent: the last ones stand.
    #[default]
    Hold,
    /// Under `hold`, as `hold`, and the node's next release is skipped
    /// (no step, no output), so that a late job does not make the next one
    /// late as well.
    Skip,
    /// The flight stops: the service exits with [`hoverguard_runtime::group::EXIT_LET_STOP`]
    /// and the launcher logs a final `let_stop` event.
    Stop,
}

impl Overrun {
    pub fn label(self) -> &'static str {
        match self {
            Overrun::Hold => "hold",
            Overrun::Skip => "skip",
            Overrun::Stop => "stop",
        }
    }
}

impl Semantics {
    fn is_synchronous(&self) -> bool {
        *self == Semantics::Synchronous
    }
}

fn is_zero(x: &u64) -> bool {
    *x == 0
}

impl Trigger {
    fn is_time(&self) -> bool {
        *self == Trigger::Time
    }
}

/// Real-time execution of the process group (`runtime launch`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimingConfig {
    pub on_timeout: OnTimeout,
    /// `time` (default) or `event`: see [`Trigger`].
    #[serde(default, skip_serializing_if = "Trigger::is_time")]
    pub trigger: Trigger,
    /// `synchronous` (default) or `let`: see [`Semantics`].
    #[serde(default, skip_serializing_if = "Semantics::is_synchronous")]
    pub semantics: Semantics,
    /// Under LET, what a node does on an overrun, by node name (a node left
    /// out: `hold`): see [`Overrun`].
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub on_overrun: BTreeMap<String, Overrun>,
    /// The longest window [µs] in which a loop of the 100 Hz chain polls for
    /// an input from another CPU instead of sleeping on its event (0: never;
    /// at most half the tick); its polling takes at most 2 % of a CPU
    /// whatever the window. Which loops spin: [`crate::graph::Graph::spins`].
    #[serde(default, skip_serializing_if = "is_zero")]
    pub spin_us: u64,
    /// With `wait`, a stream silent this long past its deadline ends the run [ms].
    pub give_up_ms: u64,
    /// The launcher sets the epoch this far after it starts the group [ms].
    pub startup_ms: u64,
    /// Wake-up offset of each loop inside the 10 ms tick [µs], by loop name;
    /// a loop left out keeps the flight graph's default.
    #[serde(default)]
    pub phase_us: BTreeMap<String, u64>,
    /// SCHED_FIFO priority of one loop's thread, by loop name, over its class's.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub priority: BTreeMap<String, i32>,
    /// CPU of one loop's thread, by loop name, over `cpu`.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub cpu_of: BTreeMap<String, usize>,
    /// SCHED_FIFO priority of the 100 Hz chain (plant, sensors, inner), and of
    /// the others (vision, detector, outer).
    pub fifo_priority_fast: i32,
    pub fifo_priority_slow: i32,
    /// CPU that every control thread is pinned to; unset: the last CPU.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "cpu_field"
    )]
    pub cpu: Option<usize>,
}

/// `timing.cpu`: a CPU number. The old `-1` ("the last CPU") is now said by
/// leaving the field out, and is refused with that advice.
fn cpu_field<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<usize>, D::Error> {
    let v = i64::deserialize(d)?;
    usize::try_from(v).map(Some).map_err(|_| {
        serde::de::Error::custom(format!(
            "{v} is not a CPU; leave `cpu` out to pin to the last CPU (it used to be -1)"
        ))
    })
}

impl TimingConfig {
    /// The CPU the control threads are pinned to.
    pub fn pin_cpu(&self) -> usize {
        self.cpu
            .unwrap_or_else(|| hoverguard_runtime::rt::cpu_count().saturating_sub(1))
    }
}

impl Default for TimingConfig {
    fn default() -> Self {
        Self {
            on_timeout: OnTimeout::Wait,
            trigger: Trigger::Time,
            semantics: Semantics::Synchronous,
            on_overrun: BTreeMap::new(),
            spin_us: 0,
            give_up_ms: 2000,
            startup_ms: 1000,
            phase_us: BTreeMap::new(),
            priority: BTreeMap::new(),
            cpu_of: BTreeMap::new(),
            fifo_priority_fast: 80,
            fifo_priority_slow: 70,
            cpu: None,
        }
    }
}

/// Published RMSE values to print beside ours.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PaperRmse {
    pub source: String,
    pub pd: f64,
    pub ftc1: f64,
    pub ftc2: f64,
}

impl PaperRmse {
    pub fn get(&self, law: Law) -> f64 {
        match law {
            Law::Pd => self.pd,
            Law::Ftc1 => self.ftc1,
            Law::Ftc2 => self.ftc2,
        }
    }
}

/// The defences against faulty data. Each is on; a fault-injection
/// harness's twin turns one off to show what it prevents (`runtime inject`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MitigationConfig {
    /// Consumers reject a sensor reading flagged invalid (non-finite, or no
    /// echo at `sensors.max_range`), keep the last good one and tell the
    /// detector.
    pub reject_invalid: bool,
    /// Subscribers check each sample's checksum and drop a corrupt one.
    pub verify_checksum: bool,
}

impl Default for MitigationConfig {
    fn default() -> Self {
        Self {
            reject_invalid: true,
            verify_checksum: true,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    pub description: String,
    /// Flight length [s]; ticks 0 … duration/tick are logged.
    pub duration_s: f64,
    /// Base tick = inner-loop period [ns].
    pub tick_ns: u64,
    /// Outer-loop period [ns] (50 ms = 20 Hz; 66 666 667 ns ≈ 15 Hz).
    pub outer_period_ns: u64,
    /// Shared altimeter period [ns] (200 ms = 5 Hz).
    pub shared_period_ns: u64,
    /// Seed of every random stream.
    pub seed: u64,
    pub rng: RngKind,
    /// Law flown by `runtime launch` when none is given.
    pub controller: Law,
    pub metric: MetricConfig,
    pub plant: PlantConfig,
    pub sensors: SensorConfig,
    pub slam: SlamConfig,
    pub detector: DetectorConfig,
    pub outer: OuterConfig,
    pub inner: InnerConfig,
    #[serde(default)]
    pub timing: TimingConfig,
    #[serde(default)]
    pub supervision: SupervisionConfig,
    #[serde(default)]
    pub degraded: crate::degraded::DegradedConfig,
    #[serde(default)]
    pub guard: crate::degraded::GuardConfig,
    #[serde(default)]
    pub mitigation: MitigationConfig,
    #[serde(default)]
    pub faults: Vec<Fault>,
    #[serde(default, skip_serializing_if = "mavlink::MavlinkConfig::is_default")]
    pub mavlink: mavlink::MavlinkConfig,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub paper_rmse: Option<PaperRmse>,
}

const BUILTINS: [(&str, &str); 3] = [
    ("paper-sim", include_str!("../../scenarios/paper-sim.toml")),
    (
        "paper-literal",
        include_str!("../../scenarios/paper-literal.toml"),
    ),
    (
        "bebop-hover",
        include_str!("../../scenarios/bebop-hover.toml"),
    ),
];

pub const BUILTIN_NAMES: [&str; 3] = ["paper-sim", "paper-literal", "bebop-hover"];

/// The TOML text of a built-in scenario.
pub fn builtin_text(name: &str) -> Option<&'static str> {
    BUILTINS.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
}

impl Scenario {
    /// The text of a built-in name or of a TOML file, and its origin for
    /// errors; `Scenario::load` (`crate::flight`) parses and checks it.
    pub fn read(name_or_path: &str) -> Result<(String, String), ScenarioError> {
        if let Some(text) = builtin_text(name_or_path) {
            return Ok((
                text.to_string(),
                format!("built-in scenario `{name_or_path}`"),
            ));
        }
        let path = Path::new(name_or_path);
        if !path.exists() {
            return Err(ScenarioError::Unknown {
                name: name_or_path.to_string(),
                builtins: &BUILTIN_NAMES,
            });
        }
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Io {
            origin: origin.clone(),
            source,
        })?;
        Ok((text, origin))
    }

    /// TOML text as a scenario, unchecked (`Scenario::from_toml` checks it).
    pub fn parse(text: &str, origin: &str) -> Result<Self, ScenarioError> {
        toml::from_str(text).map_err(|e| parse_error(text, origin, &e))
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a scenario always serialises")
    }

    /// Last logged tick: duration / tick.
    pub fn last_tick(&self) -> u64 {
        (self.duration_s * 1e9 / self.tick_ns as f64).round() as u64
    }

    pub fn tick_s(&self) -> f64 {
        self.tick_ns as f64 / 1e9
    }
}

/// Names the line and the dotted field of a TOML error, e.g.
/// `my.toml:52: field `outer.kp1`: invalid type: string "x", expected f64`.
fn parse_error(text: &str, origin: &str, e: &toml::de::Error) -> ScenarioError {
    let Some(span) = e.span() else {
        return ScenarioError::Parse {
            origin: origin.to_string(),
            message: e.message().to_string(),
        };
    };
    let line_no = text[..span.start.min(text.len())].matches('\n').count();
    let lines: Vec<&str> = text.lines().collect();
    let line = lines.get(line_no).copied().unwrap_or("");
    // the error's own line may be its table's header (`[[faults]]`)
    let table = lines[..(line_no + 1).min(lines.len())]
        .iter()
        .rev()
        .find_map(|l| {
            let t = l.trim();
            // `[timing]   # a comment` names the table `timing`
            let t = t.split('#').next().unwrap_or("").trim();
            t.starts_with('[')
                .then(|| t.trim_matches(|c| c == '[' || c == ']').trim().to_string())
        });
    let key = line
        .split_once('=')
        .map(|(k, _)| k.trim())
        .filter(|k| !k.is_empty() && !k.starts_with('['));
    let field = match (table, key) {
        (Some(t), Some(k)) => format!("field `{t}.{k}`: "),
        (None, Some(k)) => format!("field `{k}`: "),
        (Some(t), None) => format!("table `{t}`: "),
        (None, None) => String::new(),
    };
    ScenarioError::Parse {
        origin: format!("{origin}:{}", line_no + 1),
        message: format!(
            "{field}{}{}",
            e.message(),
            moved_field_hint(key.unwrap_or(""))
        ),
    }
}

/// `timing.phase_<loop>_us` became `timing.phase_us.<loop>`.
pub(crate) fn moved_phase(key: &str) -> Option<String> {
    let k = key.strip_prefix("timing.").unwrap_or(key);
    let l = k.strip_prefix("phase_")?.strip_suffix("_us")?;
    (!l.is_empty()).then(|| format!("timing.phase_us.{l}"))
}

fn moved_field_hint(key: &str) -> String {
    moved_phase(key).map_or(String::new(), |n| {
        format!(" (the phases moved: write `{n}`, in table [timing.phase_us])")
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What the scenario file `text`, named `name`, is refused with.
    fn file_refusal(text: &str, name: &str) -> String {
        Scenario::from_toml(text, name).unwrap_err().to_string()
    }

    /// An old file's text is refused, its error naming every one of `names`.
    fn refused_naming(text: &str, names: &[&str]) {
        let e = file_refusal(text, "old.toml");
        assert!(names.iter().all(|n| e.contains(n)), "{e}");
    }

    /// What `--set kv` on `s` is refused with.
    fn refusal(s: &Scenario, kv: &str) -> String {
        s.clone().with_sets(&[kv.into()]).unwrap_err().to_string()
    }

    /// `--set kv` on `s` is refused, naming each of `needles`.
    fn refused(s: &Scenario, kv: &str, needles: &[&str]) {
        let e = refusal(s, kv);
        for n in needles {
            assert!(e.contains(n), "--set {kv}: `{n}` not in: {e}");
        }
    }

    /// `s` with each `--set` of `kvs`.
    fn with(s: &Scenario, kvs: &[&str]) -> Scenario {
        let kvs: Vec<String> = kvs.iter().map(|kv| kv.to_string()).collect();
        s.clone().with_sets(&kvs).unwrap()
    }

    #[test]
    fn builtins_parse_and_round_trip() {
        for n in BUILTIN_NAMES {
            let s = Scenario::load(n).unwrap_or_else(|e| panic!("{n}: {e}"));
            assert_eq!(s.name, n);
            let back = Scenario::from_toml(&s.to_toml(), "round trip").unwrap();
            assert_eq!(back, s);
        }
    }

    #[test]
    fn the_pinned_cpu_is_optional_and_settable() {
        let s = Scenario::load("bebop-hover").unwrap();
        assert_eq!(s.timing.cpu, None, "unset: the last CPU");
        let s = s.with_sets(&["timing.cpu=0".to_string()]).unwrap();
        assert_eq!((s.timing.cpu, s.timing.pin_cpu()), (Some(0), 0));
        // the resolved file a launcher writes reads back the same
        assert_eq!(
            Scenario::from_toml(&s.to_toml(), "resolved")
                .unwrap()
                .timing
                .cpu,
            Some(0)
        );
        let e = Scenario::load("bebop-hover")
            .unwrap()
            .with_sets(&["timing.cpu=-1".to_string()])
            .unwrap_err();
        assert!(
            e.to_string().contains("timing.cpu") && e.to_string().contains("leave `cpu` out"),
            "{e}"
        );
        // a file of the old form is refused with the new advice, at its line and field
        let old = builtin_text("bebop-hover")
            .unwrap()
            .replace("# cpu = 1  ", "cpu = -1   ");
        assert!(old.contains("cpu = -1"));
        refused_naming(&old, &["field `timing.cpu`", "leave `cpu` out"]);
    }

    #[test]
    fn phases_are_a_map_by_loop_and_the_old_paths_are_handled() {
        let s = Scenario::load("bebop-hover").unwrap();
        let g = crate::flight::flight_graph();
        let inner = g.node("inner").unwrap();
        assert_eq!(g.phase_ns(&s, inner), 200_000);
        // the old --set path still sets it
        let t = with(&s, &["timing.phase_inner_us=300"]);
        assert_eq!(g.phase_ns(&t, inner), 300_000);
        // a loop left out keeps the graph's default; an unknown one is refused
        let t = with(&s, &["timing.phase_us.inner=250"]);
        assert_eq!(g.phase_ns(&t, inner), 250_000);
        // an unknown loop; phases against the edges (the detector reads
        // sensors' altimeter); a priority out of range
        for (kv, needles) in [
            (
                "timing.phase_us.nowhere=5",
                &["timing.phase_us.nowhere", "no loop"][..],
            ),
            (
                "timing.phase_us.detector=40",
                &[
                    "timing.phase_us.detector",
                    "`sensors` (50 µs) feeds `detector` (40 µs)",
                ],
            ),
            (
                "timing.priority.slam=100",
                &["timing.priority.slam", "1..=99"],
            ),
        ] {
            refused(&s, kv, needles);
        }
        // priority and CPU per loop, over the class's and `timing.cpu`
        let t = with(&s, &["timing.priority.slam=60", "timing.cpu_of.slam=0"]);
        let slam = g.node("slam").unwrap();
        assert_eq!((g.priority(&t, slam), g.cpu(&t, slam)), (60, 0));
        assert_eq!(g.priority(&t, inner), t.timing.fifo_priority_fast);
        // the vehicle's plant runs off the control CPU, where there is another
        let plant = g.node("plant").unwrap();
        let control = s.timing.pin_cpu();
        assert_eq!(g.cpu(&s, inner), control);
        if hoverguard_runtime::rt::cpu_count() >= 2 {
            assert_ne!(g.cpu(&s, plant), control);
        }
        let t0 = with(&s, &["timing.cpu_of.plant=1"]);
        assert_eq!(g.cpu(&t0, plant), 1);
        // the resolved file reads back the same
        assert_eq!(Scenario::from_toml(&t.to_toml(), "resolved").unwrap(), t);
        // a file of the old form names the new path
        let old = builtin_text("bebop-hover")
            .unwrap()
            .replace("[timing.phase_us]", "[old_phases]")
            .replace(
                "give_up_ms = 2000",
                "give_up_ms = 2000\nphase_inner_us = 200",
            );
        refused_naming(&old, &["phase_inner_us", "timing.phase_us.inner"]);
    }

    #[test]
    fn set_overrides_and_errors() {
        let s = Scenario::load("paper-sim").unwrap();
        let t = with(&s, &["outer.kp1=2", "faults.0.hi=0.3", "rng=pcg"]);
        assert_eq!(t.outer.kp1, 2.0);
        assert_eq!(t.rng, RngKind::Pcg);
        // a fault's optional fields may be set where they are absent
        let f = with(&s, &["faults.0.probability=0.5", "faults.0.target=baro"]);
        assert_eq!(f.faults[0].probability, Some(0.5));
        assert_eq!(f.faults[0].target, crate::faults::Target::Altimeter);
        refused(&s, "faults.0.probability=2", &["faults.0.probability"]);
        refused(&s, "outer.kpp=1", &["--set outer.kpp", "no field `kpp`"]);
        refused(&s, "outer.kp1=fast", &["outer.kp1", "expected a number"]);
        refused(&s, "rng=mersenne", &["mersenne"]);
        // infinite or huge values are refused by name, never a panic or an abort
        for (set, field) in [
            ("sensors.range_noise_std=inf", "sensors.range_noise_std"),
            ("slam.noise_std=inf", "slam.noise_std"),
            ("slam.latency_s=1e12", "slam.latency_s"),
        ] {
            let e = refusal(&s, set);
            assert!(e.contains(field), "{set}: {e}");
        }
        refused(&s, "plant.mass=-1", &["plant.mass", "positive"]);
    }

    #[test]
    fn bad_files_name_the_field() {
        let text = builtin_text("paper-sim")
            .unwrap()
            .replace("kp1 = 1.0", "kp1 = \"one\"");
        let e = file_refusal(&text, "my.toml");
        assert!(e.starts_with("my.toml:") && e.contains("kp1"), "{e}");
        let text = builtin_text("paper-sim")
            .unwrap()
            .replace("kd1 = 0.1", "kd1 = 0.1\nkd9 = 3");
        let e = file_refusal(&text, "my.toml");
        assert!(e.contains("kd9"), "{e}");
        let text = builtin_text("paper-sim").unwrap().replace(
            "w = [[2.0, 0.0], [0.0, 0.5]]",
            "w = [[2.0, 0.0], [0.0, -0.5]]",
        );
        let e = file_refusal(&text, "my.toml");
        assert!(
            e.contains("detector") && e.contains("positive-definite"),
            "{e}"
        );
    }
}
