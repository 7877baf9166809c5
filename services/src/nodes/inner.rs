//! The inner node: the velocity PI on the altimeter (eq. 19), and the guard.

#[allow(unused_imports)]
use super::shared::*;
use crate::degraded::age_s;
use crate::ftc_control::InnerPi;
use crate::ftc_control::PiTick;
use crate::node::Node;
use crate::node::NodeError;
use crate::node::NodeState;
use crate::node::RunArgs;
use crate::scenario::Scenario;
use bytemuck::Pod;
use bytemuck::Zeroable;
use hoverguard_runtime::TickCtx;
use hoverguard_schemas::AltimeterSample;
use hoverguard_schemas::PlantTruth;
use hoverguard_schemas::ThrustCommand;
use hoverguard_schemas::VelocityReference;
use hoverguard_schemas::SENSOR_RANGE_REJECT;
/// The inner PI of eq. 19 on the range reading. It tracks x_f(t_k), which
/// the plant owns, or v_ref itself when the low-pass is off.
pub struct InnerNode {
    pub(crate) pi: InnerPi,
    lowpass: bool,
    tick_s: f64,
    sensors_down_s: f64,
    /// Invalid range readings rejected, and the ticks since the last good one.
    pub(crate) rejected: u64,
    pub(crate) gap: u64,
    reject: bool,
    /// The last step used a flagged range reading (input 0).
    used_flagged: bool,
    /// u_z's mean over about `degraded.controller_down_s` (an EMA of gain
    /// `hold_gain` a tick): the command's `u_hold`.
    pub(crate) u_mean: f64,
    hold_gain: f64,
}

impl InnerNode {
    /// Writes `u_hold` once `u_z` is written: what a plant holding this
    /// command applies. Not the last u_z, whose proportional term answers one
    /// noisy reading and may sit at ±`u_v_limit`; not the integral alone,
    /// which drops the braking of a transient.
    #[inline(always)]
    fn hold_of(&mut self, u: &mut ThrustCommand) {
        self.u_mean += self.hold_gain * (u.u_z - self.u_mean);
        u.u_hold = self.u_mean;
    }

    /// The tick's bookkeeping, before the PI's arithmetic: the sensors-down
    /// mode and the rejection of a flagged reading (both a hold: the thrust
    /// of the integral, the last good reading kept as the derivative's base).
    #[inline(always)]
    fn admit(
        &mut self,
        k: u64,
        (a, x, r): (&AltimeterSample, &PlantTruth, &VelocityReference),
        u: &mut ThrustCommand,
    ) -> PiTick {
        // sensors down: hold the thrust rather than integrate a frozen reading
        let down = age_s(k, &a.header, self.tick_s) > self.sensors_down_s;
        u.degraded = down as u64;
        u.v_ref = r.v_ref;
        let flagged = a.flags & SENSOR_RANGE_REJECT != 0;
        let garbage = self.reject && flagged;
        self.rejected += garbage as u64;
        let hold = down || garbage;
        // a hold does not read y (the last good one stays the base)
        self.used_flagged = flagged && !hold;
        let ticks = if hold {
            self.gap += garbage as u64;
            1
        } else {
            std::mem::take(&mut self.gap) + 1
        };
        PiTick {
            y: a.y_range,
            v_cmd: if self.lowpass { x.x_f } else { r.v_ref },
            ticks,
            hold,
        }
    }
}

impl Node for InnerNode {
    type In = (AltimeterSample, PlantTruth, VelocityReference);
    type Out = (ThrustCommand,);
    type State = InnerState;

    fn new(s: &Scenario, _: &RunArgs) -> Result<Self, NodeError> {
        Ok(Self {
            // the hover, m·g, before any command
            u_mean: s.inner.mass * s.inner.gravity,
            hold_gain: (s.tick_s() / s.degraded.controller_down_s).min(1.0),
            pi: InnerPi::new(s.inner.clone(), s.tick_s(), s.plant.z0),
            lowpass: s.plant.vref_filter_tau > 0.0,
            tick_s: s.tick_s(),
            sensors_down_s: s.degraded.sensors_down_s,
            rejected: 0,
            gap: 0,
            reject: s.mitigation.reject_invalid,
            used_flagged: false,
        })
    }

    fn used_flagged(&self) -> u64 {
        self.used_flagged as u64
    }

    /// Tick 0's command under LET, before any step: the hover it starts
    /// from, held alike.
    fn initial(&self, (u,): (&mut ThrustCommand,)) {
        u.u_z = self.u_mean;
        u.u_v = 0.0;
        u.v_ref = 0.0;
        u.degraded = 0;
        u.u_hold = self.u_mean;
    }

    // into the batch's loop: a call a flight cost more than inlining (cachegrind)
    #[inline(always)]
    fn step(
        &mut self,
        ctx: &TickCtx<'_>,
        input: (&AltimeterSample, &PlantTruth, &VelocityReference),
        (u,): (&mut ThrustCommand,),
    ) {
        let t = self.admit(ctx.tick, input, u);
        let o = self.pi.apply(t);
        u.u_z = o.u_z;
        u.u_v = o.u_v;
        self.hold_of(u);
    }
}

#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct InnerState {
    pub y_prev: f64,
    pub integral: f64,
    pub rejected: u64,
    pub gap: u64,
    pub u_mean: f64,
}

impl NodeState<InnerNode> for InnerState {
    fn of(n: &InnerNode) -> Self {
        Self {
            y_prev: n.pi.y_prev,
            integral: n.pi.integral,
            rejected: n.rejected,
            gap: n.gap,
            u_mean: n.u_mean,
        }
    }

    fn restore_into(&self, n: &mut InnerNode) {
        n.pi.y_prev = self.y_prev;
        n.pi.integral = self.integral;
        n.rejected = self.rejected;
        n.gap = self.gap;
        n.u_mean = self.u_mean;
    }
}
