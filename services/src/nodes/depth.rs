//! The depth node: eq. 12 beside each frame, at the judged height.

#[allow(unused_imports)]
use super::shared::*;
use crate::node::Node;
use crate::node::NodeError;
use crate::node::NodeState;
use crate::node::RunArgs;
use crate::scenario::Scenario;
use crate::slam::InitJudge;
use crate::vision::camera::CameraConfig;
use crate::vision::depth;
use bytemuck::Pod;
use bytemuck::Zeroable;
use hoverguard_runtime::TickCtx;
use hoverguard_schemas::AltimeterSample;
use hoverguard_schemas::CameraFrame;
/// Eq. 12's depth image paired with each frame, for an RGB-D SLAM (the
/// paper's ORB-SLAM2 takes frames and depth): at the height judged
/// fault-free by `slam.init` (the tracked source's first map is made from it),
/// held from then on; a request to re-initialise judges it again. Before a
/// height is judged the image is published with `valid` = 0. It leads as
/// the tracker does (its frame is rendered after the capture tick).
pub struct DepthNode {
    cam: CameraConfig,
    pub(crate) judge: InitJudge,
    /// The height judged fault-free, once judged.
    pub(crate) height: Option<f64>,
    /// Eq. 12 at that height: the same image every frame, filled once and
    /// copied into each loan.
    image: Option<(f64, Vec<f32>)>,
    reinit_at: Vec<u64>,
    pub(crate) reinits: u64,
}

impl Node for DepthNode {
    type In = (CameraFrame, AltimeterSample);
    type Out = (hoverguard_schemas::DepthImage,);
    type State = DepthState;
    const LEAD: u64 = 1;

    fn new(s: &Scenario, _a: &RunArgs) -> Result<Self, NodeError> {
        Ok(Self {
            cam: s.slam.camera.clone(),
            judge: InitJudge::new(&s.slam, s.tick_ns),
            height: None,
            image: None,
            reinit_at: reinit_ticks(s),
            reinits: 0,
        })
    }

    /// The depth image, twice: a new height's is made before the old one goes.
    fn heap_bytes(&self) -> usize {
        2 * (self.cam.width * self.cam.height) as usize * size_of::<f32>()
    }

    fn initial(&self, (d,): (&mut hoverguard_schemas::DepthImage,)) {
        // tick 0's image pairs with no frame yet: no depth
        d.capture_tick = 0;
        d.frame = 0;
        d.width = self.cam.width;
        d.height = self.cam.height;
        d.height_m = 0.0;
        d.valid = 0;
    }

    fn step(
        &mut self,
        ctx: &TickCtx<'_>,
        (f, a): (&CameraFrame, &AltimeterSample),
        (d,): (&mut hoverguard_schemas::DepthImage,),
    ) {
        let k = ctx.tick;
        judge_step(&mut self.judge, a, k);
        if reinits_due(&self.reinit_at, &mut self.reinits, f.capture_tick) > 0 {
            self.height = None;
        }
        if self.height.is_none() {
            self.height = self.judge.height(k, k.saturating_sub(f.capture_tick));
        }
        d.capture_tick = f.capture_tick;
        d.frame = f.frame;
        d.width = self.cam.width;
        d.height = self.cam.height;
        let px = (self.cam.width * self.cam.height) as usize;
        match self.height {
            Some(h0) => {
                // eq. 12 at the judged height, the camera level: the
                // tracker's first map, as `runtime dump-rgbd --depth-height init`
                if self.image.as_ref().is_none_or(|(h, _)| *h != h0) {
                    let mut v = vec![0.0; px];
                    depth::fill_level_f32(&self.cam, h0, &mut v);
                    self.image = Some((h0, v));
                }
                if let Some((_, v)) = &self.image {
                    d.depth[..px].copy_from_slice(v);
                }
                d.height_m = h0;
                d.valid = 1;
            }
            None => {
                d.height_m = 0.0;
                d.valid = 0;
            }
        }
    }
}

/// The depth node's judgement of the first height, and the height.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct DepthState {
    /// The first tick of the run of readings judged fault-free, plus one (0: none).
    pub ok_since: u64,
    /// 1 once a height is judged, and the height [m].
    pub judged: u64,
    pub height_m: f64,
    pub reinits: u64,
    pub queued: u64,
    /// (tick, range reading) of the readings kept, oldest first.
    pub ranges: [[f64; 2]; crate::slam::MAX_JUDGED],
}

impl NodeState<DepthNode> for DepthState {
    fn of(n: &DepthNode) -> Self {
        let (ok_since, queued, ranges) = judge_fields(&n.judge);
        Self {
            ok_since,
            judged: n.height.is_some() as u64,
            height_m: n.height.unwrap_or(0.0),
            reinits: n.reinits,
            queued,
            ranges,
        }
    }

    fn restore_into(&self, n: &mut DepthNode) {
        restore_judge(&mut n.judge, (self.ok_since, self.queued, self.ranges));
        n.height = (self.judged != 0).then_some(self.height_m);
        n.reinits = self.reinits;
    }
}
