//! The plant as the vehicle's node: thrust in, truth out, one tick ahead.

#[allow(unused_imports)]
use super::shared::*;
use crate::degraded::age_s;
use crate::degraded::plant_command;
use crate::node::BatchIo;
use crate::node::Node;
use crate::node::NodeError;
use crate::node::NodeState;
use crate::node::RunArgs;
use crate::plant::CommandPath;
use crate::plant::Plant;
use crate::plant::PlantInput;
use crate::plant::PlantState;
use crate::scenario::Scenario;
use bytemuck::Pod;
use bytemuck::Zeroable;
use hoverguard_runtime::TickCtx;
use hoverguard_schemas::PlantTruth;
use hoverguard_schemas::ThrustCommand;
/// The plant (eqs. 1–5, 32): it owns z, v, T and the v_ref low-pass x_f.
/// Its truth leads its input by a tick: step k integrates to t_k+1.
impl Node for Plant {
    type In = (ThrustCommand,);
    type Out = (PlantTruth,);
    type State = PlantNodeState;
    const LEAD: u64 = 1;

    fn new(s: &Scenario, a: &RunArgs) -> Result<Self, NodeError> {
        let mut p = Plant::new(s.plant.clone(), s.tick_s());
        p.set_lanes(a.lanes);
        p.command_path = CommandPath {
            degraded: s.degraded.clone(),
            guard: s.guard.clone(),
            tick_s: s.tick_s(),
        };
        Ok(p)
    }

    fn initial(&self, (truth,): (&mut PlantTruth,)) {
        write_truth(truth, &self.state());
    }

    fn step(&mut self, ctx: &TickCtx<'_>, (u,): (&ThrustCommand,), (truth,): (&mut PlantTruth,)) {
        let (input, command) = command_in(self, ctx.tick, u);
        let s = Plant::step(self, input);
        write_truth(truth, &s);
        truth.command = command;
    }

    /// Integrates the plants of a batch side by side (`Plant::step_many`).
    fn step_batch(nodes: &mut [Self], ctx: &TickCtx<'_>, io: &mut BatchIo<'_, Self>) {
        // a chunk is one of step_many's groups at the widest level
        const CHUNK: usize = 16;
        let chunk = nodes
            .first()
            .map_or(1, |p| Plant::group_size(p.lanes))
            .min(CHUNK);
        let mut u = [PlantInput::default(); CHUNK];
        let mut cmd = [0u64; CHUNK];
        for (c, plants) in nodes.chunks_mut(chunk).enumerate() {
            for (i, p) in plants.iter().enumerate() {
                let ((th,), _) = io.get(c * chunk + i);
                (u[i], cmd[i]) = command_in(p, ctx.tick, th);
            }
            Plant::step_many(plants, &u[..plants.len()]);
            for (i, p) in plants.iter().enumerate() {
                let (truth,) = io.outs(c * chunk + i);
                write_truth(truth, &p.state());
                truth.command = cmd[i];
            }
        }
    }
}

impl NodeState<Plant> for PlantNodeState {
    fn of(p: &Plant) -> Self {
        Self::of_state(&p.state())
    }
    fn restore_into(&self, p: &mut Plant) {
        p.set_state(self.get());
    }
}

/// The plant's input path: the command guard, a held command's hold
/// thrust, and the hover thrust while the controller is down
/// (`crate::degraded`).
fn command_in(p: &Plant, k: u64, u: &ThrustCommand) -> (PlantInput, u64) {
    let cp = &p.command_path;
    let (u_z, v_ref, command) = plant_command(
        (u.u_z, u.u_hold),
        u.v_ref,
        age_s(k, &u.header, cp.tick_s),
        p.hover_thrust(),
        &cp.degraded,
        &cp.guard,
    );
    (PlantInput { u_z, v_ref }, command)
}

fn write_truth(t: &mut PlantTruth, s: &PlantState) {
    t.z = s.z;
    t.v = s.v;
    t.thrust = s.thrust;
    t.x_f = s.x_f;
}

#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct PlantNodeState {
    pub z: f64,
    pub v: f64,
    pub thrust: f64,
    pub x_f: f64,
}

impl PlantNodeState {
    pub fn of_state(s: &PlantState) -> Self {
        Self {
            z: s.z,
            v: s.v,
            thrust: s.thrust,
            x_f: s.x_f,
        }
    }

    pub fn get(&self) -> PlantState {
        PlantState {
            z: self.z,
            v: self.v,
            thrust: self.thrust,
            x_f: self.x_f,
        }
    }
}
