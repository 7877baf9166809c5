//! The paper's flight: its graph's table (the nodes, their services,
//! periods, phases and classes), the vision node `slam.source` swaps in,
//! and the checks and loading of a scenario against that graph. The top
//! of the crate's world: the executors' entry points build on it.

use crate::check::{Check, ScenarioError};
use crate::faults::validate_faults;
use crate::graph::{Class, Graph, NodeDecl, Period, SubLoop};
use crate::kind::KindOf;
use crate::nodes::{
    CameraNode, DepthNode, DetectorNode, ExternalSlamNode, InnerNode, MavlinkNode, OuterNode,
    ReplaySlamNode, SensorsNode, SlamNode, TrackedSlamNode, LOOP_ALTIMETER,
};
use crate::plant::Plant;
use crate::scenario::validate::{MAX_DURATION_S, MAX_PERIOD_NS, MAX_TICKS, MIN_TICK_NS};
use crate::scenario::Scenario;
use hoverguard_runtime::ScheduleError;
use std::marker::PhantomData;
use std::sync::Arc;

/// The flight graph of scenario `s`: the paper's, with the vision node its
/// `slam.source` names.
pub fn graph_of(s: &Scenario) -> Graph {
    flight_graph().for_scenario(s)
}

/// The paper's flight: five services, six nodes. Adding a node is one entry here.
pub fn flight_graph() -> Graph {
    use Class::*;
    use Period::*;
    Graph {
        nodes: vec![
            NodeDecl::of::<Plant>("plant", "plant", Tick, 0, Fast).on_vehicle(),
            NodeDecl::of::<SensorsNode>("sensors", "sensors", Tick, 50, Fast),
            NodeDecl::of::<SlamNode>("slam", "slam_bridge", Tick, 50, Slow),
            NodeDecl::of::<DetectorNode>("detector", "fault_detection", Outer, 100, Slow),
            NodeDecl::of::<OuterNode>("outer", "ftc_control", Outer, 150, Slow),
            NodeDecl::of::<InnerNode>("inner", "ftc_control", Tick, 200, Fast),
        ],
        sub_loops: vec![SubLoop {
            name: LOOP_ALTIMETER,
            period: Shared,
            owner: "sensors",
        }],
    }
}

/// The services of the paper's flight graph, in the order of its nodes.
pub fn flight_service_names() -> Vec<&'static str> {
    flight_graph().service_names()
}

impl Graph {
    /// The same graph with the vision node that `s.slam.source` names, in
    /// the same service, loop and phase.
    pub fn for_scenario(mut self, s: &Scenario) -> Self {
        use crate::graph::NodeKind;
        use crate::slam::SlamSource;
        let kind: Option<Arc<dyn NodeKind>> = match s.slam.source {
            SlamSource::Emulated => None,
            SlamSource::Tracked => Some(Arc::new(KindOf::<TrackedSlamNode>(PhantomData))),
            SlamSource::Replay => Some(Arc::new(KindOf::<ReplaySlamNode>(PhantomData))),
            SlamSource::External => Some(Arc::new(KindOf::<ExternalSlamNode>(PhantomData))),
        };
        if let (Some(kind), Some(n)) = (kind, self.nodes.iter_mut().find(|n| n.name == "slam")) {
            n.due_at_next_release = kind.lead() > 0;
            n.lead_ticks = kind.lead();
            n.kind = kind;
        }
        let tracked = s.slam.source == SlamSource::Tracked;
        if tracked {
            // the tracker steps on each frame and publishes its pose
            // `latency_s` after the capture: that long to track it in
            if let Some(n) = self.nodes.iter_mut().find(|n| n.name == "slam") {
                n.period = Period::Frame;
                n.lead_ticks = s.slam.latency_ticks(s.tick_ns) as u64;
            }
        }
        // frames and depth for the tracker, or for a real SLAM outside
        if tracked || (s.slam.source == SlamSource::External && s.slam.external_frames) {
            // the camera is the vehicle's, beside the plant: its rendering
            // is the simulated world's, not the flight computer's work
            let at = self
                .nodes
                .iter()
                .position(|n| n.name == "slam")
                .unwrap_or(0);
            self.nodes.insert(
                at,
                NodeDecl::of::<CameraNode>("camera", "camera", Period::Frame, 10, Class::Slow)
                    .on_vehicle()
                    .due_at_next_release(),
            );
            // eq. 12's depth beside each frame, for an RGB-D SLAM; it leads
            // as the tracker does, since its frame comes after the capture
            let mut depth =
                NodeDecl::of::<DepthNode>("depth", "slam_bridge", Period::Frame, 60, Class::Slow);
            depth.lead_ticks = s.slam.latency_ticks(s.tick_ns) as u64;
            self.nodes.insert(at + 2, depth);
        }
        if s.timing.semantics == crate::scenario::Semantics::Let {
            self.set_let(s);
        }
        if s.mavlink.enabled {
            // last: the lockstep graph, without it, keeps every index
            self.nodes.push(
                NodeDecl::of::<MavlinkNode>(
                    "mavlink",
                    "mavlink",
                    Period::Outer,
                    5000,
                    Class::Background,
                )
                .for_outside(),
            );
        }
        self
    }

    /// Logical Execution Time on every node: a step's outputs are the
    /// samples of tick release + LET, due by its next release.
    fn set_let(&mut self, s: &Scenario) {
        for n in &mut self.nodes {
            n.under_let = true;
            n.due_at_next_release = true;
            n.on_overrun = s.timing.on_overrun.get(n.name).copied().unwrap_or_default();
            if n.lead_ticks == 0 {
                let spacing = (n.period.ns(s) / s.tick_ns).max(1);
                n.lead_ticks = n.let_ticks.unwrap_or(spacing);
            }
        }
    }

    /// The graph the lockstep executor flies: without the nodes that serve
    /// the outside (always last, so every other node keeps its index).
    pub fn lockstep(&self) -> Graph {
        Graph {
            nodes: self.nodes.iter().filter(|n| !n.outside).cloned().collect(),
            sub_loops: self.sub_loops.clone(),
        }
    }
}

impl Scenario {
    /// A built-in name, or a path to a TOML file, checked.
    pub fn load(name_or_path: &str) -> Result<Self, ScenarioError> {
        let (text, origin) = Scenario::read(name_or_path)?;
        Self::from_toml(&text, &origin)
    }

    /// A scenario's TOML text, checked.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ScenarioError> {
        let s = Scenario::parse(text, origin)?;
        s.validate(origin)?;
        Ok(s)
    }

    /// Applies `key=value` overrides, e.g. `outer.kp1=0.8` or
    /// `faults.0.hi=0.3`, and checks the result.
    pub fn with_sets(self, sets: &[String]) -> Result<Self, ScenarioError> {
        if sets.is_empty() {
            return Ok(self);
        }
        let s = self.apply_sets(sets)?;
        s.validate("--set")?;
        Ok(s)
    }

    /// Checks every field that would make a flight meaningless.
    pub fn validate(&self, origin: &str) -> Result<(), ScenarioError> {
        let c = Check::new(origin);
        c.pos("duration_s", self.duration_s)?;
        if self.duration_s > MAX_DURATION_S {
            return Err(c.bad(
                "duration_s",
                format!(
                    "must be at most {MAX_DURATION_S} s (a day), got {}",
                    self.duration_s
                ),
            ));
        }
        if !(MIN_TICK_NS..=MAX_PERIOD_NS).contains(&self.tick_ns) {
            return Err(c.bad(
                "tick_ns",
                format!(
                    "must be in [{MIN_TICK_NS}, {MAX_PERIOD_NS}] ns, got {}",
                    self.tick_ns
                ),
            ));
        }
        for (f, v) in [
            ("outer_period_ns", self.outer_period_ns),
            ("shared_period_ns", self.shared_period_ns),
        ] {
            c.at_most(f, v, MAX_PERIOD_NS, " ns")?;
        }
        // a trace row per tick is kept: bound the ticks, not just the seconds
        let ticks = self.duration_s * 1e9 / self.tick_ns as f64;
        if ticks > MAX_TICKS as f64 {
            return Err(c.bad(
                "duration_s",
                format!(
                    "{} s at tick_ns = {} is {ticks:.0} ticks; at most {MAX_TICKS}",
                    self.duration_s, self.tick_ns
                ),
            ));
        }
        let g = graph_of(self);
        g.try_schedule(self)
            .map_err(|e| schedule_error(&c, &g, e))?;
        self.metric.validate(&c.at("metric"))?;
        self.plant.validate(&c.at("plant"))?;
        self.sensors.validate(&c.at("sensors"))?;
        self.slam.validate(&c.at("slam"), self.tick_ns)?;
        self.detector.validate(&c.at("detector"))?;
        self.outer.validate(&c.at("outer"))?;
        self.inner.validate(&c.at("inner"))?;
        self.timing.validate(&c.at("timing"), self.tick_ns)?;
        self.degraded.validate(&c.at("degraded"))?;
        self.guard.validate(&c.at("guard"))?;
        self.supervision.validate(
            &c.at("supervision"),
            &g.stop_order(self),
            self.timing.give_up_ms,
        )?;
        self.mavlink.validate(&c.at("mavlink"))?;
        validate_faults(&self.faults, &g.service_names(), &c.at("faults"))?;
        g.validate(self, origin)
    }
}

/// A schedule's refusal, as the scenario field that caused it.
fn schedule_error(c: &Check, g: &Graph, e: ScheduleError) -> ScenarioError {
    let period_field = |loop_name: &str| {
        let p = g
            .nodes
            .iter()
            .find(|n| n.name == loop_name)
            .map(|n| n.period)
            .or_else(|| {
                g.sub_loops
                    .iter()
                    .find(|l| l.name == loop_name)
                    .map(|l| l.period)
            });
        match p {
            Some(Period::Outer) => "outer_period_ns",
            Some(Period::Shared) => "shared_period_ns",
            _ => "tick_ns",
        }
    };
    match &e {
        ScheduleError::ZeroBase => c.bad("tick_ns", "must be positive"),
        ScheduleError::PeriodBelowBase { name, .. } => c.bad(period_field(name), e.to_string()),
        ScheduleError::PhaseOutsideTick { name, .. } => {
            c.bad(&format!("timing.phase_us.{name}"), e.to_string())
        }
        ScheduleError::Duplicate(_) | ScheduleError::Unknown(_) => c.bad("graph", e.to_string()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The plant's output is answered in its own tick under synchronous
    /// semantics, and 2 ticks later under LET (the sensors' LET and the
    /// inner loop's, on the altimeter's path; the inner loop's own read of
    /// truth is 1); the slow loops' paths are not the plant's rate.
    #[test]
    fn the_plants_output_is_answered_in_its_tick_and_under_let_two_later() {
        let s = Scenario::load("paper-sim").unwrap();
        let l = s
            .clone()
            .with_sets(&["timing.semantics=let".into()])
            .unwrap();
        assert_eq!(graph_of(&s).answer_ticks("plant"), Some(0));
        assert_eq!(graph_of(&l).answer_ticks("plant"), Some(2));
        assert_eq!(graph_of(&l).answer_ticks("nowhere"), None);
    }

    /// `timing.on_overrun.<node>` reaches its node under LET, and is refused
    /// naming the field without LET, for a node not in the graph or of the
    /// outside (no LET), and for an outcome that is not one.
    #[test]
    fn on_overrun_reaches_its_node_and_a_bad_one_is_refused_naming_it() {
        use crate::scenario::Overrun;
        let s = Scenario::load("paper-sim").unwrap();
        let set = |kvs: &[&str]| {
            let kvs: Vec<String> = kvs.iter().map(|k| k.to_string()).collect();
            s.clone().with_sets(&kvs)
        };
        let refused = |kvs: &[&str], needles: &[&str]| {
            let e = set(kvs).unwrap_err().to_string();
            assert!(needles.iter().all(|n| e.contains(n)), "{kvs:?}: {e}");
        };
        refused(
            &["timing.on_overrun.outer=stop"],
            &["timing.on_overrun.outer", "only under LET"],
        );
        let let_ = "timing.semantics=let";
        refused(
            &[let_, "timing.on_overrun.nowhere=skip"],
            &["timing.on_overrun.nowhere", "no loop"],
        );
        refused(
            &[let_, "timing.on_overrun.outer=later"],
            &["later", "`hold`, `skip`, `stop`", "timing.on_overrun.outer"],
        );
        refused(
            &[
                let_,
                "mavlink.enabled=true",
                "timing.on_overrun.mavlink=skip",
            ],
            &["timing.on_overrun.mavlink", "serves the outside"],
        );
        let l = set(&[let_, "timing.on_overrun.outer=stop"]).unwrap();
        let g = graph_of(&l);
        let of = |n: &str| g.nodes.iter().find(|d| d.name == n).unwrap().on_overrun;
        assert_eq!(
            (of("outer"), of("detector")),
            (Overrun::Stop, Overrun::Hold)
        );
        let back = Scenario::from_toml(&l.to_toml(), "round trip").unwrap();
        assert_eq!(back, l);
    }

    /// Under LET every node leads by its loop's spacing in whole ticks (a
    /// node that leads of itself keeps its own lead), is due at its next
    /// release and is staged; a declared LET is kept; the graph is valid.
    #[test]
    fn under_let_every_node_leads_by_its_let() {
        let sets = ["timing.semantics=let".to_string()];
        let s = Scenario::load("paper-sim").unwrap();
        let l = s.clone().with_sets(&sets).unwrap();
        let (sync, g) = (graph_of(&s), graph_of(&l));
        assert_eq!(sync.nodes.len(), g.nodes.len());
        for (a, b) in sync.nodes.iter().zip(&g.nodes) {
            assert!(!a.under_let, "{}", a.name);
            assert!(b.under_let && b.due_at_next_release, "{}", b.name);
            let spacing = (b.period.ns(&l) / l.tick_ns).max(1);
            let want = if a.lead_ticks > 0 {
                a.lead_ticks
            } else {
                spacing
            };
            assert_eq!(b.lead_ticks, want, "{}", b.name);
        }
        let lead = |g: &Graph, n: &str| g.nodes.iter().find(|d| d.name == n).unwrap().lead_ticks;
        // 50 ms loops on the 10 ms tick
        assert_eq!((lead(&g, "outer"), lead(&g, "detector")), (5, 5));
        assert_eq!((lead(&g, "plant"), lead(&g, "inner")), (1, 1));
        g.validate(&l, "test").unwrap();
        let mut declared = flight_graph();
        let at = declared
            .nodes
            .iter()
            .position(|n| n.name == "outer")
            .unwrap();
        declared.nodes[at] = declared.nodes[at].clone().with_let_ticks(2);
        assert_eq!(lead(&declared.for_scenario(&l), "outer"), 2);
    }

    /// `semantics` takes its two names and refuses others, naming the field.
    #[test]
    fn semantics_is_checked_by_name() {
        let s = Scenario::load("paper-sim").unwrap();
        let e = s
            .with_sets(&["timing.semantics=logical".to_string()])
            .unwrap_err();
        let msg = format!("{e}");
        assert!(msg.contains("timing.semantics"), "{msg}");
        let text = crate::scenario::builtin_text("paper-sim").unwrap().to_string()
            + "\n[[faults]]\nkind = \"job_delay\"\ntarget = \"plant\"\nstart = 0.0\nend = 1.0\nmax_share = 2.5\n";
        let e = Scenario::from_toml(&text, "bad.toml").unwrap_err();
        let msg = format!("{e}");
        assert!(
            msg.contains("max_share") && msg.contains("bad.toml"),
            "{msg}"
        );
    }
}
