//! The camera node: renders each frame of the seeded ground into a loan.

#[allow(unused_imports)]
use super::shared::*;
use crate::faults::DrawState;
use crate::faults::FaultModel;
use crate::faults::Target;
use crate::faults::MAX_FAULTS;
use crate::node::Node;
use crate::node::NodeError;
use crate::node::NodeState;
use crate::node::RunArgs;
use crate::scenario::Scenario;
use crate::vision::camera::CameraConfig;
use crate::vision::camera::CameraPose;
use crate::vision::render;
use crate::vision::render::TextureConfig;
use bytemuck::Pod;
use bytemuck::Zeroable;
use hoverguard_runtime::TickCtx;
use hoverguard_schemas::CameraFrame;
use hoverguard_schemas::PlantTruth;
use nalgebra::Vector3;
/// The camera: at each frame release it renders the textured ground from
/// the camera at the vehicle's true height (the simulated world, as the
/// plant is) straight into the frame's loan. A vision fault (tracking loss
/// near the ground or at speed, or on demand) marks the frame unusable and
/// leaves it unrendered. It runs beside the plant, on the vehicle's CPU.
pub struct CameraNode {
    pub(crate) faults: FaultModel,
    cam: CameraConfig,
    tex: TextureConfig,
    pub(crate) frames: u64,
}

impl Node for CameraNode {
    type In = (PlantTruth,);
    type Out = (CameraFrame,);
    type State = CameraState;

    fn new(s: &Scenario, a: &RunArgs) -> Result<Self, NodeError> {
        Ok(Self {
            faults: FaultModel::new(&s.faults, &[Target::Vision], a.rng, a.seed, s.tick_s()),
            cam: s.slam.camera.clone(),
            tex: s.slam.texture.clone(),
            frames: 0,
        })
    }

    fn heap_bytes(&self) -> usize {
        crate::vision::render::scratch_bytes(&self.cam)
    }

    fn step(&mut self, ctx: &TickCtx<'_>, (x,): (&PlantTruth,), (f,): (&mut CameraFrame,)) {
        let k = ctx.tick;
        let lost = vision_input(&mut self.faults, k, x).lost;
        self.frames += 1;
        f.capture_tick = k;
        f.frame = self.frames;
        f.width = self.cam.width;
        f.height = self.cam.height;
        f.unusable = lost as u8;
        if !lost {
            let px = (self.cam.width * self.cam.height) as usize;
            let pose = CameraPose::of_vehicle(&self.cam, Vector3::new(0.0, 0.0, x.z));
            render::render(&self.cam, &pose, &self.tex, &mut f.pixels[..px]);
        }
    }
}

/// The camera's fault draws and frame count.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct CameraState {
    pub draws: [DrawState; MAX_FAULTS],
    pub frames: u64,
}

impl NodeState<CameraNode> for CameraState {
    fn of(n: &CameraNode) -> Self {
        Self {
            draws: n.faults.draws(),
            frames: n.frames,
        }
    }

    fn restore_into(&self, n: &mut CameraNode) {
        n.faults.set_draws(&self.draws);
        n.frames = self.frames;
    }
}
