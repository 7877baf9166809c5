//! The external vision node: poses of a SLAM running beside the flight, over UDP.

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
use crate::scenario::Scenario;
use bytemuck::Pod;
use bytemuck::Zeroable;
use hoverguard_runtime::TickCtx;
use hoverguard_schemas::PlantTruth;
use hoverguard_schemas::VisionPose;
use hoverguard_schemas::TRACKING_LOST;
use hoverguard_schemas::TRACKING_OK;
use hoverguard_schemas::TRACKING_UNINITIALISED;
/// The `external` vision source: a real SLAM running beside the flight,
/// whose poses come in as UDP lines (`vision::external`). At each tick it
/// publishes the newest pose stamped at or before the tick's time, turned
/// into y_v as a replay's is; none yet is uninitialised, a pose older than
/// `slam.external_timeout_s` is lost. It reads nothing of the altimeter
/// (the truth only for the scenario's vision faults, as `replay` does).
pub struct ExternalSlamNode {
    pub(crate) faults: FaultModel,
    pub(crate) poses: crate::vision::external::ExternalPoses,
    listen: std::net::SocketAddr,
    tick_s: f64,
    timeout_s: f64,
    /// The capture time of the pose in use [s], and its state.
    pub(crate) used: Option<(f64, u8)>,
    pub(crate) pose: VisionPose,
}

impl Node for ExternalSlamNode {
    type In = (PlantTruth,);
    type Out = (VisionPose,);
    type State = ExternalSlamState;

    fn new(s: &Scenario, a: &RunArgs) -> Result<Self, NodeError> {
        let listen = s
            .slam
            .external_addr(&crate::check::Check::new("scenario").at("slam"))
            .map_err(slam_setting)?;
        Ok(Self {
            faults: FaultModel::new(&s.faults, &[Target::Vision], a.rng, a.seed, s.tick_s()),
            poses: crate::vision::external::ExternalPoses::new(
                &s.slam.camera,
                s.slam.replay_height_m,
            ),
            listen,
            tick_s: s.tick_s(),
            timeout_s: s.slam.external_timeout_s,
            used: None,
            pose: VisionPose {
                y_v: s.plant.z0,
                tracking: TRACKING_UNINITIALISED,
                ..Default::default()
            },
        })
    }

    fn ingress(&self) -> Option<crate::node::Ingress> {
        Some(crate::node::Ingress::Udp(self.listen))
    }

    fn offer(&mut self, datagram: &[u8]) -> (usize, Option<String>) {
        self.poses.offer(datagram)
    }

    fn step(&mut self, ctx: &TickCtx<'_>, (x,): (&PlantTruth,), (p,): (&mut VisionPose,)) {
        let lost = vision_input(&mut self.faults, ctx.tick, x).lost;
        // half a tick of slack: a capture time is a tick's time in decimals
        let now = ctx.tick as f64 * self.tick_s;
        if let Some(r) = self.poses.take_at(now + 0.5 * self.tick_s) {
            if self.used.is_none_or(|(t, _)| r.t > t) {
                self.pose.frame += 1;
                self.used = Some((r.t, r.tracking));
                if r.tracking == TRACKING_OK {
                    self.pose.y_v = r.y_v;
                    self.pose.capture_tick = (r.t / self.tick_s).round() as u64;
                }
            }
        }
        self.pose.tracking = match self.used {
            None => TRACKING_UNINITIALISED,
            Some(_) if lost => TRACKING_LOST,
            Some((t, s)) if s == TRACKING_OK && now - t > self.timeout_s => TRACKING_LOST,
            Some((_, s)) => s,
        };
        publish(&self.pose, p);
    }
}

/// Poses an `external` snapshot holds ahead of the flight's time.
pub const MAX_EXTERNAL_HELD: usize = 32;

/// The `external` source's pose, the pose in use and the first poses held
/// ahead (a SLAM that sent a whole file at once); a restart binds the
/// address again and takes new datagrams from then on.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct ExternalSlamState {
    pub y_v: f64,
    pub capture_tick: u64,
    pub frame: u64,
    pub tracking: u64,
    /// 1 + the state of the pose in use (0: none yet), and its time [s].
    pub used: u64,
    pub used_t: f64,
    pub held: u64,
    /// (t, y_v, tracking) of each pose held, oldest first.
    pub ahead: [[f64; 3]; MAX_EXTERNAL_HELD],
    pub draws: [DrawState; MAX_FAULTS],
}

impl NodeState<ExternalSlamNode> for ExternalSlamState {
    fn of(n: &ExternalSlamNode) -> Self {
        let mut st = Self {
            y_v: n.pose.y_v,
            capture_tick: n.pose.capture_tick,
            frame: n.pose.frame,
            tracking: n.pose.tracking as u64,
            used: n.used.map_or(0, |(_, s)| 1 + s as u64),
            used_t: n.used.map_or(0.0, |(t, _)| t),
            draws: n.faults.draws(),
            ..Self::zeroed()
        };
        for (o, r) in st.ahead.iter_mut().zip(n.poses.held()) {
            *o = [r.t, r.y_v, r.tracking as f64];
            st.held += 1;
        }
        st
    }

    fn restore_into(&self, n: &mut ExternalSlamNode) {
        n.pose.y_v = self.y_v;
        n.pose.capture_tick = self.capture_tick;
        n.pose.frame = self.frame;
        n.pose.tracking = self.tracking as u8;
        n.used = self.used.checked_sub(1).map(|s| (self.used_t, s as u8));
        n.faults.set_draws(&self.draws);
        n.poses.clear();
        let k = (self.held as usize).min(MAX_EXTERNAL_HELD);
        for a in &self.ahead[..k] {
            n.poses.hold(crate::vision::external::Record {
                t: a[0],
                y_v: a[1],
                tracking: a[2] as u8,
            });
        }
    }
}
