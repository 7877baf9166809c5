//! The `mavlink` node: the ground station's endpoint in the flight graph.
//! It reads the flight's samples and its socket's datagrams, and writes
//! telemetry datagrams and `commands`; only the processes run it.

use crate::check::Check;
use crate::mavlink::telemetry::{Telemetry, STREAMS};
use crate::mavlink::wire::read_key;
use crate::mavlink::{Endpoint, Params, Severity, INPUTS};
use crate::node::{Ingress, Node, NodeError, NodeState, Outbox, RunArgs};
use crate::scenario::Scenario;
use bytemuck::{Pod, Zeroable};
use hoverguard_runtime::TickCtx;
use hoverguard_schemas::{
    AltimeterSample, FaultStatusSample, ImuSample, VelocityReference, VisionPose, TRACKING_OK,
};
use std::net::SocketAddr;

pub struct MavlinkNode {
    endpoint: Endpoint,
    bind: SocketAddr,
    gcs: SocketAddr,
    tick_s: f64,
    /// The warning of an endpoint without a key, sent with its first step.
    warned: bool,
}

impl Node for MavlinkNode {
    type In = (
        AltimeterSample,
        ImuSample,
        VisionPose,
        FaultStatusSample,
        VelocityReference,
    );
    type Out = ();
    type State = MavlinkState;

    fn new(s: &Scenario, a: &RunArgs) -> Result<Self, NodeError> {
        let m = &s.mavlink;
        let c = Check::new("scenario").at("mavlink");
        let config = |e: Box<dyn std::error::Error + Send + Sync>| NodeError::Config {
            node: "mavlink",
            source: e,
        };
        let bind = m.bind_addr(&c).map_err(|e| config(e.into()))?;
        let gcs = m.gcs_addr(&c).map_err(|e| config(e.into()))?;
        let key = match m.key_file.as_str() {
            "" => {
                eprintln!("mavlink: no signing key (mavlink.key_file): anyone who can reach {bind} can command the vehicle");
                None
            }
            p => Some(read_key(p).map_err(|e| config(e.into()))?),
        };
        let params = Params {
            sys_failure_en: m.sys_failure_en,
            j_th: s.detector.j_th,
            law: a.law as u8,
        };
        let range = s.sensors.max_range.unwrap_or(f64::INFINITY).min(650.0);
        let mut endpoint = Endpoint::new(m, key.as_ref(), params, range);
        endpoint.vision_faults = s.slam.source == crate::slam::SlamSource::Emulated;
        Ok(Self {
            endpoint,
            bind,
            gcs,
            tick_s: s.tick_s(),
            warned: false,
        })
    }

    fn ingress(&self) -> Option<Ingress> {
        Some(Ingress::Udp(self.bind))
    }

    fn egress(&self) -> Option<SocketAddr> {
        Some(self.gcs)
    }

    fn offer(&mut self, datagram: &[u8]) -> (usize, Option<String>) {
        self.endpoint.offer(datagram)
    }

    fn step(
        &mut self,
        ctx: &TickCtx<'_>,
        (a, i, p, st, vr): (
            &AltimeterSample,
            &ImuSample,
            &VisionPose,
            &FaultStatusSample,
            &VelocityReference,
        ),
        (): (),
    ) {
        if !std::mem::replace(&mut self.warned, true) && !self.endpoint.signing() {
            self.endpoint.text(
                Severity::MAV_SEVERITY_WARNING,
                "no signing key: anyone on the port commands",
            );
        }
        let t = Telemetry {
            tick: ctx.tick,
            t_s: ctx.tick as f64 * self.tick_s,
            y_range: a.y_range,
            height: vr.z_ref - vr.e,
            vz: i.y_i,
            z_ref: vr.z_ref,
            r1: st.r1,
            r2: st.r2,
            j_eval: st.j_eval,
            alarm: st.fault != 0,
            vision_ok: p.tracking == TRACKING_OK,
            imu_ok: i.y_i.is_finite(),
            mode: vr.mode,
            degraded: vr.degraded,
            incarnations: [
                a.header.incarnation,
                i.header.incarnation,
                p.header.incarnation,
                st.header.incarnation,
                vr.header.incarnation,
            ],
        };
        debug_assert_eq!(INPUTS.len(), t.incarnations.len());
        self.endpoint.step(&t);
    }

    fn take_outbox(&mut self, out: &mut Outbox) {
        let (d, c) = self.endpoint.take();
        out.datagrams.extend(d);
        out.commands.extend(c);
    }

    fn publishes_commands(&self) -> bool {
        true
    }
}

/// What a restart keeps: the parameters, the intervals and the counts.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct MavlinkState {
    pub sys_failure_en: u64,
    pub j_th: f64,
    pub law: u64,
    pub intervals_us: [u64; STREAMS.len()],
    pub garbage: u64,
    pub unsigned: u64,
    pub values: u64,
}

impl NodeState<MavlinkNode> for MavlinkState {
    fn of(n: &MavlinkNode) -> Self {
        let e = &n.endpoint;
        Self {
            sys_failure_en: e.params.sys_failure_en as u64,
            j_th: e.params.j_th,
            law: e.params.law as u64,
            intervals_us: e.intervals_us.map(|v| v as u64),
            garbage: e.refused.garbage,
            unsigned: e.refused.unsigned,
            values: e.refused.values,
        }
    }

    fn restore_into(&self, n: &mut MavlinkNode) {
        let e = &mut n.endpoint;
        e.params = Params {
            sys_failure_en: self.sys_failure_en != 0,
            j_th: self.j_th,
            law: self.law.min(2) as u8,
        };
        e.intervals_us = self.intervals_us.map(|v| v.min(u32::MAX as u64) as u32);
        e.refused.garbage = self.garbage;
        e.refused.unsigned = self.unsigned;
        e.refused.values = self.values;
    }
}
