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
/// One `commands` sample offered to a node (its bytes, as recorded), or
/// why it is none.
pub(super) fn command_of(bytes: &[u8]) -> Result<hoverguard_schemas::CommandSample, String> {
    use hoverguard_schemas::Sample;
    let c: hoverguard_schemas::CommandSample =
        bytemuck::try_pod_read_unaligned(bytes).map_err(|e| format!("not a command: {e}"))?;
    c.validate()
        .map_err(|f| format!("command {}: `{f}` is not finite", c.kind))?;
    Ok(c)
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
