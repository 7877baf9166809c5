//! `sensors`: 100 Hz acquisition of the range reading and the IMU, with the
//! shared altimeter sample every 0.2 s, from the plant's truth.

use super::{Ctx, Input};
use crate::faults::FaultModel;
use crate::sensors::{SensorInput, Sensors, SharedAltimeter};
use crate::sim::{LOOP_ALTIMETER, LOOP_SENSORS};
use anyhow::Result;
use hoverguard_schemas::{AltimeterSample, ImuSample, PlantTruth};

pub fn run(ctx: &Ctx) -> Result<()> {
    ctx.apply_rt("acquisition", true)?;
    let s = &ctx.scenario;
    let t = ctx.transport("main")?;
    let mut truth = Input::<PlantTruth>::new(&t)?;
    let mut alt = t.publisher::<AltimeterSample>()?;
    let mut imu = t.publisher::<ImuSample>()?;
    let faults = FaultModel::new(&s.faults, ctx.rng, ctx.seed, s.tick_s());
    let mut sensors = Sensors::new(
        s.sensors.clone(),
        faults,
        s.shared_period_ns as f64 / 1e9,
        ctx.seed,
        s.plant.z0,
    );
    let shared_id = ctx.schedule.id(LOOP_ALTIMETER).expect("altimeter loop");
    let mut shared = SharedAltimeter::default();
    let result = ctx.run_loop(&t, LOOP_SENSORS, |r| {
        let k = r.tick;
        let x = truth.get(ctx, r, k)?;
        let o = sensors.step(SensorInput {
            tick: k,
            z: x.z,
            v: x.v,
            shared_due: ctx.schedule.is_due(shared_id, k),
        });
        if let Some(sh) = o.shared {
            shared = sh;
        }
        alt.publish(
            k,
            AltimeterSample {
                y_range: o.y_range,
                shared: [shared.y_r, shared.dy_r, shared.y_i],
                shared_tick: shared.tick,
                delta: o.fault.delta,
                range_valid: o.range_valid as u8,
                fault_active: o.fault.active() as u8,
                ..Default::default()
            },
        )?;
        imu.publish(
            k,
            ImuSample {
                y_i: o.y_i,
                ..Default::default()
            },
        )?;
        Ok(())
    });
    ctx.record_stream("main", &truth)?;
    result
}
