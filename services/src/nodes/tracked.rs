//! The tracked vision node: monocular odometry on the camera's frames, its map started from eq. 12's depth.

use super::shared::*;
use crate::node::Node;
use crate::node::NodeError;
use crate::node::NodeState;
use crate::node::RunArgs;
use crate::scenario::Scenario;
#[allow(unused_imports)]
use crate::snapshot::SnapshotError;
use crate::vision::camera::CameraConfig;
use crate::vision::odometry::Odometry;
use crate::vision::odometry::Outcome;
use bytemuck::Pod;
use bytemuck::Zeroable;
use hoverguard_runtime::TickCtx;
use hoverguard_schemas::CameraFrame;
use hoverguard_schemas::VisionPose;
use hoverguard_schemas::TRACKING_LOST;
use hoverguard_schemas::TRACKING_OK;
use hoverguard_schemas::TRACKING_UNINITIALISED;
/// The `tracked` vision source: it tracks each camera frame from its pixels
/// (`vision::odometry`) and publishes the pose at the next frame, so that
/// a frame has a frame period to be tracked in (`LEAD`). Its inputs are the
/// frames and the depth stream, nothing else: its first map starts on the
/// first frame whose eq. 12 depth is valid (the depth node's height judged
/// fault-free by `slam.init`), with that image's depths, and it then tracks
/// the frame at hand from it. Until then the pose says
/// `TRACKING_UNINITIALISED`.
pub struct TrackedSlamNode {
    cam: CameraConfig,
    odo: Odometry,
    pub(crate) initialised: bool,
    /// While no map: the number and pixels of the last frame, which the
    /// depth of a later release pairs with (its depth comes `lead` after it).
    pub(crate) last: Option<(u64, Vec<u8>)>,
    pub(crate) pose: VisionPose,
    /// The ticks of the requests to re-initialise (`slam.init.reinit_s`), in order.
    reinit_at: Vec<u64>,
    /// Requests served so far.
    pub(crate) reinits: u64,
}

impl TrackedSlamNode {
    /// A new, empty map: a depth image made after the request starts it.
    pub(crate) fn restart_map(&mut self, was_initialised: bool) {
        self.odo.reset();
        self.initialised = false;
        self.last = None;
        if was_initialised {
            self.pose.tracking = TRACKING_UNINITIALISED;
        }
    }

    fn pixels(&self) -> usize {
        (self.cam.width * self.cam.height) as usize
    }
}

impl Node for TrackedSlamNode {
    type In = (CameraFrame, hoverguard_schemas::DepthImage);
    type Out = (VisionPose,);
    type State = TrackedSlamState;
    const LEAD: u64 = 1;

    fn new(s: &Scenario, a: &RunArgs) -> Result<Self, NodeError> {
        let c = &s.slam.camera;
        Ok(Self {
            cam: c.clone(),
            odo: Odometry::new(c, &s.slam.tracked, crate::rng::pcg(a.seed, 203)),
            initialised: false,
            last: None,
            pose: VisionPose {
                y_v: s.plant.z0,
                tracking: TRACKING_UNINITIALISED,
                ..Default::default()
            },
            reinit_at: reinit_ticks(s),
            reinits: 0,
        })
    }

    /// The odometry's, and the frame kept until the first map.
    fn heap_bytes(&self) -> usize {
        self.odo.heap_bytes() + self.pixels()
    }

    fn initial(&self, (p,): (&mut VisionPose,)) {
        publish(&self.pose, p);
    }

    fn step(
        &mut self,
        _ctx: &TickCtx<'_>,
        (f, d): (&CameraFrame, &hoverguard_schemas::DepthImage),
        (p,): (&mut VisionPose,),
    ) {
        // a request to re-initialise: a new map from a height judged again
        // (the depth node serves the same requests at the same frames)
        for _ in 0..reinits_due(&self.reinit_at, &mut self.reinits, f.capture_tick) {
            let was = self.initialised;
            self.restart_map(was);
        }
        let lost = f.unusable != 0;
        let px = self.pixels();
        let frame = &f.pixels[..px.min(f.pixels.len())];
        self.pose.frame = f.frame;
        if !self.initialised {
            // the depth in force pairs with an earlier frame: the kept one's
            let paired = d.valid != 0
                && d.width == self.cam.width
                && d.height == self.cam.height
                && self.last.as_ref().is_some_and(|(n, _)| *n == d.frame);
            if let Some((_, pixels)) = self.last.as_ref().filter(|_| paired) {
                self.initialised = self.odo.initialise(pixels, &d.depth[..px], d.height_m);
            }
            if self.initialised {
                self.last = None;
            }
        }
        let outcome = if self.initialised {
            self.odo.step(frame, lost)
        } else {
            Outcome::Uninitialised
        };
        if !self.initialised && !lost {
            // kept for the depth of this frame, which a later release reads
            let (n, pixels) = self.last.get_or_insert_with(|| (0, vec![0; px]));
            *n = f.frame;
            pixels.copy_from_slice(frame);
        }
        match outcome {
            Outcome::Tracked { y_v, .. } => {
                self.pose.y_v = y_v;
                self.pose.capture_tick = f.capture_tick;
                self.pose.tracking = TRACKING_OK;
            }
            Outcome::Lost => self.pose.tracking = TRACKING_LOST,
            Outcome::Uninitialised => self.pose.tracking = TRACKING_UNINITIALISED,
        }
        publish(&self.pose, p);
    }

    // the map, the last frame and the keyframe it is tracked from (or, with
    // no map yet, the frame kept for its depth): a restarted tracker goes on
    // with its map, as every node with its state. Two frames at most: a
    // frame is kept only while the odometry is reset, which holds none.
    const BULK_STATE_BYTES: usize =
        crate::vision::odometry::snapshot_bytes(hoverguard_schemas::FRAME_MAX_PIXELS) + 16;

    fn snapshot_bulk(&self, out: &mut [u8]) -> usize {
        // the kept frame first (its number, its length, its pixels), then the map
        let kept = self.last.as_ref().filter(|_| !self.initialised);
        let (n, pixels) = kept.map_or((0, &[][..]), |(n, p)| (*n, &p[..]));
        out[..8].copy_from_slice(&n.to_le_bytes());
        out[8..16].copy_from_slice(&(pixels.len() as u64).to_le_bytes());
        let at = 16 + pixels.len();
        out[16..at].copy_from_slice(pixels);
        at + self.odo.snapshot_into(&mut out[at..])
    }

    fn restore_bulk(&mut self, bytes: &[u8]) -> Result<(), SnapshotError> {
        let px = self.pixels();
        let word = |i: usize| {
            bytes
                .get(i..i + 8)
                .map(|w| u64::from_le_bytes(w.try_into().expect("8 bytes")))
                .ok_or(SnapshotError::NoKeptFrame)
        };
        let (n, len) = (word(0)?, word(8)?);
        let last = match len {
            0 => None,
            l if l == px as u64 && bytes.len() >= 16 + px => Some((n, bytes[16..16 + px].to_vec())),
            l => {
                return Err(SnapshotError::Frame {
                    what: "a kept frame",
                    pixels: l,
                    camera: px,
                })
            }
        };
        self.odo
            .restore_from(&bytes[16 + last.as_ref().map_or(0, |_| px)..])?;
        self.last = last;
        Ok(())
    }
}

/// The tracked source's pose and flags; its map and frames are its bulk
/// state (`TrackedSlamNode::snapshot_bulk`).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct TrackedSlamState {
    pub y_v: f64,
    pub capture_tick: u64,
    pub frame: u64,
    pub tracking: u64,
    pub initialised: u64,
    /// Requests to re-initialise served.
    pub reinits: u64,
}

impl NodeState<TrackedSlamNode> for TrackedSlamState {
    fn of(n: &TrackedSlamNode) -> Self {
        Self {
            y_v: n.pose.y_v,
            capture_tick: n.pose.capture_tick,
            frame: n.pose.frame,
            tracking: n.pose.tracking as u64,
            initialised: n.initialised as u64,
            reinits: n.reinits,
        }
    }

    fn restore_into(&self, n: &mut TrackedSlamNode) {
        n.pose.y_v = self.y_v;
        n.pose.capture_tick = self.capture_tick;
        n.pose.frame = self.frame;
        n.pose.tracking = self.tracking as u8;
        n.reinits = self.reinits;
        // the map and the kept frame are the node's bulk state
        // (`Odometry::restore_from`)
        n.initialised = self.initialised != 0;
    }
}
