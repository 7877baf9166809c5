//! `plant`: integrates the z-axis model between 10 ms ticks. It owns z, v, T
//! and the v_ref low-pass x_f, publishes them at each tick, and waits for the
//! thrust command of that tick before integrating.

use super::{Ctx, Input};
use crate::plant::{Plant, PlantInput};
use crate::sim::LOOP_PLANT;
use anyhow::Result;
use hoverguard_runtime::clock::monotonic_ns;
use hoverguard_runtime::hist::LatencyHist;
use hoverguard_schemas::{PlantTruth, ThrustCommand};

pub fn run(ctx: &Ctx) -> Result<()> {
    ctx.apply_rt("plant", true)?;
    let t = ctx.transport("main")?;
    let mut truth = t.publisher::<PlantTruth>()?;
    let mut thrust = Input::<ThrustCommand>::new(&t)?;
    let mut plant = Plant::new(ctx.scenario.plant.clone(), ctx.scenario.tick_s());
    let mut e2e = LatencyHist::new();
    let result = ctx.run_loop(&t, LOOP_PLANT, |r| {
        let s = plant.state();
        let published = truth.publish(
            r.tick,
            PlantTruth {
                z: s.z,
                v: s.v,
                thrust: s.thrust,
                x_f: s.x_f,
                ..Default::default()
            },
        )?;
        if r.tick < ctx.last_tick {
            let cmd = thrust.get(ctx, r, r.tick)?;
            e2e.record(monotonic_ns().saturating_sub(published));
            plant.step(PlantInput {
                u_z: cmd.u_z,
                v_ref: cmd.v_ref,
            });
        }
        Ok(())
    });
    ctx.record_stream("main", &thrust)?;
    ctx.record_end_to_end(&e2e)?;
    result
}
