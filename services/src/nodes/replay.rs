//! The replay vision node: y_v from a recorded TUM trajectory.

#[allow(unused_imports)]
use super::shared::*;
use super::slam::SlamState;
use crate::faults::FaultModel;
use crate::faults::Target;
use crate::node::Node;
use crate::node::NodeError;
use crate::node::NodeState;
use crate::node::RunArgs;
use crate::scenario::Scenario;
use crate::slam::Slam;
use hoverguard_runtime::TickCtx;
use hoverguard_schemas::PlantTruth;
use hoverguard_schemas::VisionPose;
use hoverguard_schemas::TRACKING_LOST;
use hoverguard_schemas::TRACKING_OK;
use hoverguard_schemas::TRACKING_UNINITIALISED;
/// The `replay` vision source: a real SLAM's recorded camera trajectory,
/// turned into y_v through the camera's angle, mount and the replay's
/// initial height, at the emulated source's frame timing and latency.
/// It reads nothing of the altimeter.
pub struct ReplaySlamNode {
    pub(crate) slam: Slam,
    pub(crate) faults: FaultModel,
    /// (t, y_v) of each replayed pose.
    track: Vec<(f64, f64)>,
    tick_s: f64,
    pose: VisionPose,
}

impl Node for ReplaySlamNode {
    type In = (PlantTruth,);
    type Out = (VisionPose,);
    type State = SlamState;

    fn new(s: &Scenario, a: &RunArgs) -> Result<Self, NodeError> {
        let track = s
            .slam
            .replay(&crate::check::Check::new("scenario").at("slam"))
            .map_err(slam_setting)?;
        Ok(Self {
            slam: Slam::new(s.slam.clone(), s.tick_ns, a.seed, s.plant.z0),
            faults: FaultModel::new(&s.faults, &[Target::Vision], a.rng, a.seed, s.tick_s()),
            track,
            tick_s: s.tick_s(),
            pose: VisionPose {
                y_v: s.plant.z0,
                tracking: TRACKING_UNINITIALISED,
                ..Default::default()
            },
        })
    }

    fn step(&mut self, ctx: &TickCtx<'_>, (x,): (&PlantTruth,), (p,): (&mut VisionPose,)) {
        let inp = vision_input(&mut self.faults, ctx.tick, x);
        let lost = inp.lost;
        if let Some(c) = self.slam.capture(&inp) {
            self.pose.frame += 1;
            match crate::slam::replay_at(&self.track, c.tick as f64 * self.tick_s) {
                Ok(y_v) if !lost => {
                    self.pose.y_v = y_v;
                    self.pose.capture_tick = c.tick;
                    self.pose.tracking = TRACKING_OK;
                }
                Err(true) => self.pose.tracking = TRACKING_UNINITIALISED,
                _ => self.pose.tracking = TRACKING_LOST,
            }
        }
        publish(&self.pose, p);
    }
}

impl NodeState<ReplaySlamNode> for SlamState {
    fn of(n: &ReplaySlamNode) -> Self {
        let mut st = SlamState::of_parts(&n.slam, &n.faults);
        st.set_pose(&n.pose);
        st
    }
    fn restore_into(&self, n: &mut ReplaySlamNode) {
        self.restore_parts(&mut n.slam, &mut n.faults);
        publish(&self.pose(), &mut n.pose);
    }
}
