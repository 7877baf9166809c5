//! `slam_bridge`: the vision pose. Today it emulates the metric monocular
//! SLAM (noise, latency, frame-rate jitter, tracking loss); it publishes its
//! latest pose every tick, and a new frame arrives at the scenario's rate.

use super::{Ctx, Input};
use crate::sim::LOOP_SLAM;
use crate::slam::{Pose, Slam, SlamInput};
use anyhow::Result;
use hoverguard_schemas::{PlantTruth, VisionPose};

pub fn run(ctx: &Ctx) -> Result<()> {
    ctx.apply_rt("vision", false)?;
    let s = &ctx.scenario;
    let t = ctx.transport("main")?;
    let mut truth = Input::<PlantTruth>::new(&t)?;
    let mut pose_out = t.publisher::<VisionPose>()?;
    let mut slam = Slam::new(s.slam.clone(), s.tick_ns, ctx.seed, s.plant.z0);
    let mut pose = Pose {
        y_v: s.plant.z0,
        tracking: true,
        capture_tick: 0,
        frame: 0,
    };
    let result = ctx.run_loop(&t, LOOP_SLAM, |r| {
        let k = r.tick;
        let x = truth.get(ctx, r, k)?;
        if let Some(np) = slam.step(SlamInput {
            tick: k,
            z: x.z,
            v: x.v,
        }) {
            pose = np;
        }
        let sample = VisionPose {
            y_v: pose.y_v,
            capture_tick: pose.capture_tick,
            frame: pose.frame,
            tracking: pose.tracking as u8,
            ..Default::default()
        };
        pose_out.publish(k, sample)?;
        Ok(())
    });
    ctx.record_stream("main", &truth)?;
    result
}
