//! The detector node: the residual, J_eval and the alarm (eqs. 14–16).

#[allow(unused_imports)]
use super::shared::*;
use crate::fault_detection::AlarmEpisode;
use crate::fault_detection::DetectorInput;
use crate::fault_detection::FaultDetector;
use crate::fault_detection::FaultStatus;
use crate::node::Node;
use crate::node::NodeError;
use crate::node::NodeState;
use crate::node::RunArgs;
use crate::scenario::Scenario;
use bytemuck::Pod;
use bytemuck::Zeroable;
use hoverguard_runtime::TickCtx;
use hoverguard_schemas::AltimeterSample;
use hoverguard_schemas::FaultStatusSample;
use hoverguard_schemas::VisionPose;
use hoverguard_schemas::TRACKING_UNINITIALISED;
/// Eqs. 14–16 at the outer rate on the shared sample and the pose. A
/// non-finite shared sample is rejected: the residual uses the last good one
/// and the alarm is raised, since the altimeter is plainly faulty.
pub struct DetectorNode {
    pub(crate) det: FaultDetector,
    /// The last finite shared sample [y_r, dy_r, y_i].
    pub(crate) last_good: [f64; 3],
    /// Shared samples rejected, and the tick of the last one.
    pub(crate) rejected: u64,
    pub(crate) rejected_tick: Option<u64>,
    reject: bool,
    /// The last step used a flagged shared sample (input 0).
    used_flagged: bool,
    /// A ground station sets its J_th (`mavlink.enabled`).
    commands: Commands,
}

impl DetectorNode {
    /// The evaluation's inputs: the last good shared sample (a rejected one
    /// counted once), and y_v, or y_r itself before vision's first map.
    #[inline(always)]
    fn admit(&mut self, k: u64, (a, v): (&AltimeterSample, &VisionPose)) -> DetectorInput {
        let rejected;
        (rejected, self.used_flagged) = good_shared(a, &mut self.last_good, self.reject);
        if rejected && self.rejected_tick != Some(a.shared_tick) {
            // counted once per sample, which is held over several evaluations
            self.rejected += 1;
            self.rejected_tick = Some(a.shared_tick);
        }
        let [y_r, dy_r, y_i] = self.last_good;
        // before vision's first map there is no y_v: r1 = 0, r2 alone
        let y_v = if v.tracking == TRACKING_UNINITIALISED {
            y_r
        } else {
            v.y_v
        };
        DetectorInput {
            tick: k,
            y_r,
            dy_r,
            y_i,
            y_v,
            rejected,
        }
    }
}

fn write_status(st: &mut FaultStatusSample, o: &FaultStatus, rejected: bool, j_th: f64) {
    st.r1 = o.r1;
    st.r2 = o.r2;
    st.j_eval = o.j_eval;
    st.j_th = j_th;
    st.fault = o.fault as u8;
    st.rejected = rejected as u8;
}

impl Node for DetectorNode {
    type In = (AltimeterSample, VisionPose);
    type Out = (FaultStatusSample,);
    type State = DetectorState;

    fn new(s: &Scenario, _: &RunArgs) -> Result<Self, NodeError> {
        FaultDetector::new(s.detector.clone())
            .map(|det| Self {
                det,
                last_good: [s.plant.z0, 0.0, 0.0],
                reject: s.mitigation.reject_invalid,
                rejected: 0,
                rejected_tick: None,
                used_flagged: false,
                commands: Commands::of(s),
            })
            .map_err(|e| NodeError::Config {
                node: "detector",
                source: Box::new(e),
            })
    }

    fn used_flagged(&self) -> u64 {
        self.used_flagged as u64
    }

    fn ingress(&self) -> Option<crate::node::Ingress> {
        self.commands.ingress()
    }

    /// A ground station's J_th (eq. 16), from the next evaluation on.
    fn offer(&mut self, bytes: &[u8]) -> (usize, Option<String>) {
        let c = match self.commands.take(bytes) {
            Ok(c) if c.kind == hoverguard_schemas::COMMAND_SET_J_TH => c,
            Ok(_) => return (0, None),
            Err(none) => return none,
        };
        if !(c.value.is_finite() && c.value >= 0.0) {
            return (0, Some(format!("J_th {} refused", c.value)));
        }
        self.det.set_j_th(c.value);
        (1, None)
    }

    // into the batch's loop: a call a flight cost more than inlining (cachegrind)
    #[inline(always)]
    fn step(
        &mut self,
        ctx: &TickCtx<'_>,
        input: (&AltimeterSample, &VisionPose),
        (st,): (&mut FaultStatusSample,),
    ) {
        let inp = self.admit(ctx.tick, input);
        let o = self.det.step(inp);
        write_status(st, &o, inp.rejected, self.det.j_th());
    }
}

/// The detector is memoryless but for its open alarm episode and the last
/// good shared sample; closed episodes are in its outputs (the fault flag)
/// and in reports.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct DetectorState {
    pub open: u64,
    pub first: u64,
    pub last: u64,
    pub last_good: [f64; 3],
    pub rejected: u64,
    pub has_rejected_tick: u64,
    pub rejected_tick: u64,
    /// J_th in force (a ground station may have set it).
    pub j_th: f64,
    pub cursor: CommandCursor,
}

impl NodeState<DetectorNode> for DetectorState {
    fn of(n: &DetectorNode) -> Self {
        let (open, first, last) = n
            .det
            .episodes
            .open
            .map_or((0, 0, 0), |e| (1, e.first, e.last));
        Self {
            open,
            first,
            last,
            last_good: n.last_good,
            rejected: n.rejected,
            has_rejected_tick: n.rejected_tick.is_some() as u64,
            rejected_tick: n.rejected_tick.unwrap_or(0),
            j_th: n.det.j_th(),
            cursor: n.commands.cursor,
        }
    }

    fn restore_into(&self, n: &mut DetectorNode) {
        n.det.episodes = Default::default();
        n.det.episodes.open = (self.open != 0).then_some(AlarmEpisode {
            first: self.first,
            last: self.last,
        });
        n.last_good = self.last_good;
        n.rejected = self.rejected;
        n.rejected_tick = (self.has_rejected_tick != 0).then_some(self.rejected_tick);
        n.commands.cursor = self.cursor;
        if self.j_th != n.det.j_th() {
            n.det.set_j_th(self.j_th);
        }
    }
}
