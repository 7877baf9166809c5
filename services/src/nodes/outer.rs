//! The outer node: PD, FTC1 or FTC2 on the SLAM height (eqs. 17–27).

#[allow(unused_imports)]
use super::shared::*;
use crate::degraded::age_s;
use crate::degraded::DegradedConfig;
use crate::fault_detection::FaultStatus;
use crate::ftc_control::Mode;
use crate::ftc_control::OuterInput;
use crate::ftc_control::OuterLaw;
use crate::ftc_control::OuterOutput;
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
use hoverguard_schemas::VelocityReference;
use hoverguard_schemas::VisionPose;
use hoverguard_schemas::TRACKING_UNINITIALISED;
/// The outer law of eq. 17 (PD, FTC1 or FTC2) on the pose.
pub struct OuterNode {
    pub(crate) law: OuterLaw,
    tick_s: f64,
    degraded: DegradedConfig,
    /// How long a held command lasts with the vision service down [s].
    vision_hold_s: f64,
    /// The last finite shared sample [y_r, dy_r, y_i].
    pub(crate) last_good: [f64; 3],
    reject: bool,
    /// The last step used a flagged shared sample (input 2).
    used_flagged: bool,
    /// A ground station's setpoints and law (`mavlink.enabled`).
    commands: Commands,
    /// The tick of the last setpoint taken, and the ticks after which a
    /// setpoint stream counts as stopped (z_ref is held all the same).
    pub(crate) setpoint_tick: Option<u64>,
    setpoint_timeout_ticks: u64,
}

impl OuterNode {
    /// The release's degraded modes, before the law: what the law is fed
    /// with the detector or vision down, or no map yet; and whether the
    /// altitude comes from the altimeter. Writes `out.degraded`.
    #[inline(always)]
    fn admit(
        &mut self,
        k: u64,
        (v, st, a): (&VisionPose, &FaultStatusSample, &AltimeterSample),
        out: &mut VelocityReference,
    ) -> (OuterInput, bool) {
        self.used_flagged = good_shared(a, &mut self.last_good, self.reject).1;
        let [good_y_r, good_dy_r, _] = self.last_good;
        let d = &self.degraded;
        let mut status = FaultStatus {
            r1: st.r1,
            r2: st.r2,
            j_eval: st.j_eval,
            fault: st.fault != 0,
        };
        let mut degraded = 0;
        // detector down: PD (no fault, no r2)
        if age_s(k, &st.header, self.tick_s) > d.detector_down_s {
            status = FaultStatus::default();
            degraded |= 1;
        }
        // vision down: the command on the last pose for a while, then the
        // altitude on the altimeter (a pose that never came: at once)
        let vision_age = age_s(k, &v.header, self.tick_s);
        let (y_v, feedback_age_s, altimeter) = if v.tracking == TRACKING_UNINITIALISED {
            // vision has no map yet: the altitude on the altimeter
            degraded |= 4;
            (good_y_r, 0.0, true)
        } else if vision_age <= d.vision_down_s {
            (
                v.y_v,
                k.saturating_sub(v.capture_tick) as f64 * self.tick_s,
                false,
            )
        } else if vision_age <= d.vision_down_s + self.vision_hold_s {
            degraded |= 2;
            (v.y_v, 0.0, false)
        } else {
            degraded |= 2 | 4;
            (good_y_r, 0.0, true)
        };
        if altimeter {
            status = FaultStatus::default();
        }
        if self
            .setpoint_tick
            .is_some_and(|t| k.saturating_sub(t) > self.setpoint_timeout_ticks)
        {
            // the stream stopped: the last z_ref holds, never an estimate
            degraded |= 8;
        }
        out.degraded = degraded;
        out.z_ref = self.law.z_ref();
        let inp = OuterInput {
            tick: k,
            y_v,
            feedback_age_s,
            status,
            dy_r: good_dy_r,
        };
        (inp, altimeter)
    }
}

fn write_v_ref(out: &mut VelocityReference, o: &OuterOutput, altimeter: bool) {
    out.v_ref = o.v_ref;
    out.u_pd = o.u_pd;
    out.e = o.e;
    out.sliding_surface = o.sliding_surface;
    out.mode = if altimeter {
        Mode::AltimeterHold as u8
    } else {
        o.mode as u8
    };
}

impl Node for OuterNode {
    type In = (VisionPose, FaultStatusSample, AltimeterSample);
    type Out = (VelocityReference,);
    type State = OuterState;

    fn new(s: &Scenario, a: &RunArgs) -> Result<Self, NodeError> {
        Ok(Self {
            law: OuterLaw::new(
                s.outer.clone(),
                a.law,
                s.tick_ns,
                s.outer_period_ns as f64 / 1e9,
            ),
            tick_s: s.tick_s(),
            degraded: s.degraded.clone(),
            vision_hold_s: s.degraded.vision_hold_s.min(s.outer.feedback_timeout_s),
            last_good: [s.plant.z0, 0.0, 0.0],
            reject: s.mitigation.reject_invalid,
            used_flagged: false,
            commands: Commands::of(s),
            setpoint_tick: None,
            // 0.5 s, judged in ticks
            setpoint_timeout_ticks: (0.5 / s.tick_s()).round() as u64,
        })
    }

    fn ingress(&self) -> Option<crate::node::Ingress> {
        self.commands.ingress()
    }

    /// A ground station's setpoint or law, applied at the next step.
    fn offer(&mut self, bytes: &[u8]) -> (usize, Option<String>) {
        use hoverguard_schemas::{COMMAND_SET_LAW, COMMAND_SET_Z_REF};
        let c = match self.commands.take(bytes) {
            Ok(c) => c,
            Err(none) => return none,
        };
        match c.kind {
            COMMAND_SET_Z_REF => {
                self.law.set_z_ref(c.value);
                self.setpoint_tick = Some(c.header.tick);
            }
            COMMAND_SET_LAW => match crate::ftc_control::Law::ALL.get(c.target as usize) {
                Some(l) => self.law.set_law(*l),
                None => return (0, Some(format!("no law {}", c.target))),
            },
            _ => return (0, None),
        }
        (1, None)
    }

    fn used_flagged(&self) -> u64 {
        (self.used_flagged as u64) << 2
    }

    // into the batch's loop: a call a flight cost more than inlining (cachegrind)
    #[inline(always)]
    fn step(
        &mut self,
        ctx: &TickCtx<'_>,
        input: (&VisionPose, &FaultStatusSample, &AltimeterSample),
        (out,): (&mut VelocityReference,),
    ) {
        let (inp, altimeter) = self.admit(ctx.tick, input, out);
        let o = self.law.step(inp);
        write_v_ref(out, &o, altimeter);
    }
}

#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct OuterState {
    pub has_last: u64,
    pub last_tick: u64,
    pub e_prev: f64,
    pub e_prev_smc: f64,
    pub last_good: [f64; 3],
    /// What a ground station set: z_ref, the law, 1 + the last setpoint's tick.
    pub z_ref: f64,
    pub law: u64,
    pub setpoint_tick: u64,
    pub cursor: CommandCursor,
}

impl NodeState<OuterNode> for OuterState {
    fn of(n: &OuterNode) -> Self {
        let l = &n.law;
        Self {
            has_last: l.last_tick.is_some() as u64,
            last_tick: l.last_tick.unwrap_or(0),
            e_prev: l.e_prev,
            e_prev_smc: l.e_prev_smc,
            last_good: n.last_good,
            z_ref: l.z_ref(),
            law: l.law() as u64,
            setpoint_tick: n.setpoint_tick.map_or(0, |t| t + 1),
            cursor: n.commands.cursor,
        }
    }

    fn restore_into(&self, n: &mut OuterNode) {
        let l = &mut n.law;
        l.last_tick = (self.has_last != 0).then_some(self.last_tick);
        l.e_prev = self.e_prev;
        l.e_prev_smc = self.e_prev_smc;
        l.set_z_ref(self.z_ref);
        if let Some(law) = crate::ftc_control::Law::ALL.get(self.law as usize) {
            l.set_law(*law);
        }
        n.last_good = self.last_good;
        n.setpoint_tick = self.setpoint_tick.checked_sub(1);
        n.commands.cursor = self.cursor;
    }
}
