//! `fault_detection`: eqs. 14–16 at the outer-loop rate, on the shared
//! altimeter sample and the vision pose of the tick.

use super::{Ctx, Input};
use crate::fault_detection::{DetectorInput, FaultDetector};
use crate::sim::LOOP_DETECTOR;
use anyhow::Result;
use hoverguard_schemas::{AltimeterSample, FaultStatusSample, VisionPose};

pub fn run(ctx: &Ctx) -> Result<()> {
    ctx.apply_rt("detector", false)?;
    let t = ctx.transport("main")?;
    let mut alt = Input::<AltimeterSample>::new(&t)?;
    let mut pose = Input::<VisionPose>::new(&t)?;
    let mut status = t.publisher::<FaultStatusSample>()?;
    let mut det = FaultDetector::new(ctx.scenario.detector.clone())?;
    let result = ctx.run_loop(&t, LOOP_DETECTOR, |r| {
        let k = r.tick;
        let a = alt.get(ctx, r, k)?;
        let v = pose.get(ctx, r, k)?;
        let st = det.step(DetectorInput {
            tick: k,
            y_r: a.shared[0],
            dy_r: a.shared[1],
            y_i: a.shared[2],
            y_v: v.y_v,
        });
        status.publish(
            k,
            FaultStatusSample {
                r1: st.r1,
                r2: st.r2,
                j_eval: st.j_eval,
                fault: st.fault as u8,
                ..Default::default()
            },
        )?;
        Ok(())
    });
    ctx.record_stream("main", &alt)?;
    ctx.record_stream("main", &pose)?;
    result
}
