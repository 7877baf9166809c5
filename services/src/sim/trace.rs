//! The trace of a flight: one row per tick, as `trace.csv` holds it.

use hoverguard_schemas::{
    AltimeterSample, FaultStatusSample, PlantTruth, ThrustCommand, VelocityReference, VisionPose,
};
use serde::Serialize;

/// The streams a trace row is made of, in [`row`]'s order.
pub type TraceStreams = (
    PlantTruth,
    AltimeterSample,
    VisionPose,
    FaultStatusSample,
    VelocityReference,
    ThrustCommand,
);

/// The row of tick `k` from the samples in force at k: the one function by
/// which the lockstep recorder and the launcher's monitor log a flight.
pub fn row(
    k: u64,
    tick_s: f64,
    z_ref: f64,
    (x, a, p, st, vr, th): (
        &PlantTruth,
        &AltimeterSample,
        &VisionPose,
        &FaultStatusSample,
        &VelocityReference,
        &ThrustCommand,
    ),
) -> TraceRow {
    TraceRow {
        t: k as f64 * tick_s,
        z: x.z,
        v: x.v,
        y_r: a.shared[0],
        dy_r: a.shared[1],
        y_i: a.shared[2],
        y_v: p.y_v,
        z_ref,
        r1: st.r1,
        r2: st.r2,
        j_eval: st.j_eval,
        fault: st.fault,
        mode: vr.mode,
        v_ref: vr.v_ref,
        u_v: th.u_v,
        delta: a.delta,
        capture_tick: p.capture_tick,
        tracking: p.tracking,
    }
}

/// One row of `trace.csv`, logged at t_k before integration.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize)]
pub struct TraceRow {
    pub t: f64,
    pub z: f64,
    pub v: f64,
    pub y_r: f64,
    pub dy_r: f64,
    pub y_i: f64,
    pub y_v: f64,
    pub z_ref: f64,
    pub r1: f64,
    pub r2: f64,
    pub j_eval: f64,
    pub fault: u8,
    pub mode: u8,
    pub v_ref: f64,
    pub u_v: f64,
    pub delta: f64,
    /// The tick of the frame behind y_v, and the vision source's state
    /// (`TRACKING_*`).
    pub capture_tick: u64,
    pub tracking: u8,
}

pub const TRACE_HEADER: &str =
    "t,z,v,y_r,dy_r,y_i,y_v,z_ref,r1,r2,j_eval,fault,mode,v_ref,u_v,delta,capture_tick,tracking";

impl TraceRow {
    /// CSV line; `{:?}` prints the shortest string that reads back bit for bit.
    pub fn csv(&self) -> String {
        format!(
            "{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{},{},{:?},{:?},{:?},{},{}",
            self.t,
            self.z,
            self.v,
            self.y_r,
            self.dy_r,
            self.y_i,
            self.y_v,
            self.z_ref,
            self.r1,
            self.r2,
            self.j_eval,
            self.fault,
            self.mode,
            self.v_ref,
            self.u_v,
            self.delta,
            self.capture_tick,
            self.tracking
        )
    }
}
