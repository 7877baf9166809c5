//! What several vision and sensor nodes share: the shared sample's rejection, the vision input, the judge of the first height.

use crate::faults::FaultEffects;
use crate::faults::FaultInput;
use crate::faults::FaultModel;
use crate::node::NodeError;
use crate::scenario::Scenario;
use crate::slam::InitJudge;
use crate::slam::SlamInput;
use hoverguard_schemas::AltimeterSample;
use hoverguard_schemas::PlantTruth;
use hoverguard_schemas::VisionPose;
use hoverguard_schemas::SENSOR_RANGE_REJECT;
use hoverguard_schemas::SENSOR_SHARED_REJECT;
/// A consumer's side of the `commands` stream: whether it reads it
/// (`mavlink.enabled`), and the last command it took.
pub(super) struct Commands {
    on: bool,
    pub cursor: CommandCursor,
}

impl Commands {
    pub fn of(s: &Scenario) -> Self {
        Self {
            on: s.mavlink.enabled,
            cursor: CommandCursor::default(),
        }
    }

    pub fn ingress(&self) -> Option<crate::node::Ingress> {
        self.on.then_some(crate::node::Ingress::Commands)
    }

    /// The command of `bytes` (one sample, as recorded) if it is newer
    /// than the last one taken (a restarted consumer gets the stream's
    /// history again); else what `Node::offer` answers: none taken, and
    /// why when it is no command.
    pub fn take(
        &mut self,
        bytes: &[u8],
    ) -> Result<hoverguard_schemas::CommandSample, (usize, Option<String>)> {
        use hoverguard_schemas::Sample;
        let c: hoverguard_schemas::CommandSample = bytemuck::try_pod_read_unaligned(bytes)
            .map_err(|e| (0, Some(format!("not a command: {e}"))))?;
        c.validate()
            .map_err(|f| (0, Some(format!("command {}: `{f}` is not finite", c.kind))))?;
        if self.cursor.take(&c.header) {
            Ok(c)
        } else {
            Err((0, None))
        }
    }
}

/// The last command a consumer took: (its publisher's incarnation, its
/// seq) + 1 as one word each, 0 for none; every command is taken once.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct CommandCursor {
    pub incarnation: u64,
    pub seq: u64,
}

impl CommandCursor {
    fn take(&mut self, h: &hoverguard_schemas::Header) -> bool {
        let at = (h.incarnation as u64 + 1, h.seq + 1);
        if at <= (self.incarnation, self.seq) {
            return false;
        }
        (self.incarnation, self.seq) = at;
        true
    }
}

/// A ground station's fault command (MAV_CMD_INJECT_FAILURE) on `faults`
/// if its sensor is one of `targets`: injected from tick `from_tick`
/// (STUCK at `current`, the reading of the moment), or cleared.
pub(super) fn fault_command(
    faults: &mut FaultModel,
    c: &hoverguard_schemas::CommandSample,
    targets: &[u32],
    from_tick: u64,
    current: f64,
) -> (usize, Option<String>) {
    use hoverguard_schemas::{COMMAND_CLEAR_FAULT, COMMAND_FAULT, FAULT_STUCK};
    if !targets.contains(&c.target) {
        return (0, None);
    }
    match c.kind {
        COMMAND_CLEAR_FAULT => faults.clear(c.target),
        COMMAND_FAULT => {
            let f = crate::faults::Injected {
                target: c.target,
                kind: c.fault,
                value: if c.fault == FAULT_STUCK {
                    current
                } else {
                    c.value
                },
                value2: c.value2,
                from_tick,
            };
            if let Err(e) = faults.inject(f) {
                return (0, Some(e));
            }
        }
        _ => return (0, None),
    }
    (1, None)
}

/// An injected fault in a snapshot.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct InjectedState {
    pub present: u64,
    pub target: u64,
    pub kind: u64,
    pub from_tick: u64,
    pub value: f64,
    pub value2: f64,
}

/// The injected faults of `faults`, for a snapshot.
pub(super) fn injected_of(faults: &FaultModel) -> [InjectedState; crate::faults::MAX_INJECTED] {
    let mut out = [InjectedState::default(); crate::faults::MAX_INJECTED];
    for (o, f) in out.iter_mut().zip(faults.injected()) {
        *o = InjectedState {
            present: 1,
            target: f.target as u64,
            kind: f.kind as u64,
            from_tick: f.from_tick,
            value: f.value,
            value2: f.value2,
        };
    }
    out
}

/// Puts back the injected faults of a snapshot. An intermittent fault's
/// draws start again: its times after a restart are not the ones it would
/// have drawn.
pub(super) fn restore_injected(faults: &mut FaultModel, st: &[InjectedState], targets: &[u32]) {
    for t in targets {
        faults.clear(*t);
    }
    for f in st.iter().filter(|f| f.present != 0) {
        let _ = faults.inject(crate::faults::Injected {
            target: f.target as u32,
            kind: f.kind as u32,
            value: f.value,
            value2: f.value2,
            from_tick: f.from_tick,
        });
    }
}

/// The shared sample [y_r, dy_r, y_i] a consumer may act on: this one, or
/// the last good one when this one is flagged invalid and `reject` is on.
/// (rejected, a flagged one used: `Node::used_flagged`).
#[inline(always)]
pub(super) fn good_shared(
    a: &AltimeterSample,
    last_good: &mut [f64; 3],
    reject: bool,
) -> (bool, bool) {
    let flagged = a.flags & SENSOR_SHARED_REJECT != 0;
    if reject && flagged {
        (true, false)
    } else {
        *last_good = a.shared;
        (false, flagged)
    }
}

/// A vision node's input of tick k: the truth, and whether a vision fault
/// loses tracking on demand.
#[inline]
pub(super) fn vision_input(faults: &mut FaultModel, tick: u64, x: &PlantTruth) -> SlamInput {
    let mut fx = FaultEffects::default();
    faults.step_into(
        FaultInput {
            tick,
            z: x.z,
            v: x.v,
        },
        &mut fx,
    );
    let lost = fx.vision.dropout;
    SlamInput {
        tick,
        z: x.z,
        v: x.v,
        lost,
    }
}

/// Writes a vision node's pose into its output (all but the header).
pub(super) fn publish(pose: &VisionPose, p: &mut VisionPose) {
    p.y_v = pose.y_v;
    p.capture_tick = pose.capture_tick;
    p.frame = pose.frame;
    p.tracking = pose.tracking;
}

/// A vision source's setting refused when its node is built.
pub(super) fn slam_setting(e: crate::check::ScenarioError) -> NodeError {
    NodeError::Config {
        node: "slam",
        source: Box::new(e),
    }
}

/// Steps the first height's judge on the altimeter sample of release `k`.
pub(super) fn judge_step(judge: &mut InitJudge, a: &AltimeterSample, k: u64) {
    let [_, dy_r, y_i] = a.shared;
    let valid = a.flags & (SENSOR_RANGE_REJECT | SENSOR_SHARED_REJECT) == 0;
    judge.step(a.y_range, dy_r, y_i, valid, k);
}

/// Serves the requests to re-initialise due by the frame captured at
/// `capture`: how many were served now.
pub(super) fn reinits_due(at: &[u64], served: &mut u64, capture: u64) -> u64 {
    let mut n = 0;
    while at.get(*served as usize).is_some_and(|&t| t <= capture) {
        *served += 1;
        n += 1;
    }
    n
}

/// The ticks of the requests to re-initialise (`slam.init.reinit_s`), in order.
pub(super) fn reinit_ticks(s: &Scenario) -> Vec<u64> {
    let mut v: Vec<u64> = s
        .slam
        .init
        .reinit_s
        .iter()
        .map(|t| (t / s.tick_s()).round() as u64)
        .collect();
    v.sort_unstable();
    v
}

/// The judge of the first height as plain fields: (ok_since + 1 or 0,
/// readings kept, the readings).
pub(super) type JudgeFields = (u64, u64, [[f64; 2]; crate::slam::MAX_JUDGED]);

pub(super) fn judge_fields(j: &crate::slam::InitJudge) -> JudgeFields {
    let mut ranges = [[0.0; 2]; crate::slam::MAX_JUDGED];
    for (o, &(t, y)) in ranges.iter_mut().zip(&j.ranges) {
        *o = [t as f64, y];
    }
    (
        j.ok_since.map_or(0, |t| t + 1),
        j.ranges.len() as u64,
        ranges,
    )
}

pub(super) fn restore_judge(
    j: &mut crate::slam::InitJudge,
    (ok_since, queued, ranges): JudgeFields,
) {
    j.ok_since = ok_since.checked_sub(1);
    let k = (queued as usize).min(ranges.len());
    j.ranges = ranges[..k].iter().map(|r| (r[0] as u64, r[1])).collect();
}
