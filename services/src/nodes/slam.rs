//! The emulated SLAM node: y_v from the truth with noise, latency and rate jitter.

#[allow(unused_imports)]
use super::shared::*;
use crate::faults::DrawState;
use crate::faults::FaultModel;
use crate::faults::Target;
use crate::faults::MAX_FAULTS;
use crate::node::Node;
use crate::node::NodeError;
use crate::node::NodeState;
use crate::node::RunArgs;
use crate::rng::Pcg64;
use crate::scenario::Scenario;
use crate::slam::Pose;
use crate::slam::Slam;
use crate::slam::MAX_SLAM_LATENCY_TICKS;
use bytemuck::Pod;
use bytemuck::Zeroable;
use hoverguard_runtime::TickCtx;
use hoverguard_schemas::PlantTruth;
use hoverguard_schemas::VisionPose;
/// The metric monocular SLAM pose: its latest pose every tick, a new frame
/// at the scenario's rate; tracking lost on demand by vision faults.
pub struct SlamNode {
    pub(crate) slam: Slam,
    pub(crate) faults: FaultModel,
    /// A ground station injects its faults (`mavlink.enabled`).
    commands: Commands,
    next_tick: u64,
}

impl Node for SlamNode {
    type In = (PlantTruth,);
    type Out = (VisionPose,);
    type State = SlamState;

    fn new(s: &Scenario, a: &RunArgs) -> Result<Self, NodeError> {
        Ok(Self {
            slam: Slam::new(s.slam.clone(), s.tick_ns, a.seed, s.plant.z0),
            faults: FaultModel::new(&s.faults, &[Target::Vision], a.rng, a.seed, s.tick_s()),
            commands: Commands::of(s),
            next_tick: 0,
        })
    }

    fn ingress(&self) -> Option<crate::node::Ingress> {
        self.commands.ingress()
    }

    /// A ground station's vision fault: OFF and INTERMITTENT lose tracking
    /// (a vision fault acts on this node only as a loss of tracking).
    fn offer(&mut self, bytes: &[u8]) -> (usize, Option<String>) {
        let c = match self.commands.take(bytes) {
            Ok(c) => c,
            Err(none) => return none,
        };
        let vision = [hoverguard_schemas::COMMAND_TARGET_VISION];
        fault_command(
            &mut self.faults,
            &c,
            &vision,
            self.next_tick,
            self.slam.pose.y_v,
        )
    }

    /// Tick 0's pose under LET, before any frame: the start's, z0 and tracking.
    fn initial(&self, (p,): (&mut VisionPose,)) {
        write_pose(p, &self.slam.pose);
    }

    fn step(&mut self, ctx: &TickCtx<'_>, (x,): (&PlantTruth,), (p,): (&mut VisionPose,)) {
        self.next_tick = ctx.tick + 1;
        let inp = vision_input(&mut self.faults, ctx.tick, x);
        self.slam.step(inp);
        write_pose(p, &self.slam.pose);
    }
}

fn write_pose(p: &mut VisionPose, pose: &Pose) {
    p.y_v = pose.y_v;
    p.capture_tick = pose.capture_tick;
    p.frame = pose.frame;
    p.tracking = pose.tracking as u8;
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct SlamState {
    pub rng: [u64; 4],
    pub next_frame_ns: u64,
    pub y_v: f64,
    pub capture_tick: u64,
    pub frame: u64,
    pub tracking: u64,
    /// Entries of the latency queue in use, oldest first.
    pub queued: u64,
    /// (z, v) of each queued tick.
    pub history: [[f64; 2]; MAX_SLAM_LATENCY_TICKS + 1],
    /// The vision faults' draws, by fault index.
    pub draws: [DrawState; MAX_FAULTS],
    /// The vision faults a ground station injected, and the next step's tick.
    pub injected: [InjectedState; crate::faults::MAX_INJECTED],
    pub next_tick: u64,
    pub cursor: CommandCursor,
}

impl NodeState<SlamNode> for SlamState {
    fn of(n: &SlamNode) -> Self {
        let mut s = Self::of_parts(&n.slam, &n.faults);
        s.injected = injected_of(&n.faults);
        s.next_tick = n.next_tick;
        s.cursor = n.commands.cursor;
        s
    }

    fn restore_into(&self, n: &mut SlamNode) {
        self.restore_parts(&mut n.slam, &mut n.faults);
        n.next_tick = self.next_tick;
        n.commands.cursor = self.cursor;
        let vision = [hoverguard_schemas::COMMAND_TARGET_VISION];
        restore_injected(&mut n.faults, &self.injected, &vision);
    }
}

impl SlamState {
    pub(crate) fn of_parts(s: &crate::slam::Slam, faults: &FaultModel) -> Self {
        let mut st = Self {
            rng: s.rng.words(),
            next_frame_ns: s.next_frame_ns,
            y_v: s.pose.y_v,
            capture_tick: s.pose.capture_tick,
            frame: s.pose.frame,
            tracking: s.pose.tracking as u64,
            queued: s.history.len() as u64,
            draws: faults.draws(),
            ..Self::zeroed()
        };
        for (o, (z, v)) in st.history.iter_mut().zip(s.history.iter()) {
            *o = [z, v];
        }
        st
    }

    /// The published pose of a source that keeps its own (tracked, replay).
    pub(crate) fn set_pose(&mut self, p: &hoverguard_schemas::VisionPose) {
        self.y_v = p.y_v;
        self.capture_tick = p.capture_tick;
        self.frame = p.frame;
        self.tracking = p.tracking as u64;
    }

    pub(crate) fn pose(&self) -> hoverguard_schemas::VisionPose {
        hoverguard_schemas::VisionPose {
            y_v: self.y_v,
            capture_tick: self.capture_tick,
            frame: self.frame,
            tracking: self.tracking as u8,
            ..Default::default()
        }
    }

    pub(crate) fn restore_parts(&self, s: &mut crate::slam::Slam, faults: &mut FaultModel) {
        faults.set_draws(&self.draws);
        s.rng = Pcg64::from_words(self.rng);
        s.next_frame_ns = self.next_frame_ns;
        s.pose = Pose {
            y_v: self.y_v,
            capture_tick: self.capture_tick,
            frame: self.frame,
            tracking: self.tracking != 0,
        };
        let n = (self.queued as usize).min(self.history.len());
        s.history = crate::slam::Queue::of(self.history[..n].iter().map(|h| (h[0], h[1])));
    }
}
