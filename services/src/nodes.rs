//! The flight's loops as [`Node`]s: each maps samples to one pure step
//! and back, and nothing else. The graph that connects them is
//! [`crate::graph::flight_graph`].

use crate::degraded::{age_s, plant_command, DegradedConfig};
use crate::fault_detection::{DetectorInput, DetectorLanes, FaultDetector, FaultStatus};
use crate::faults::{FaultEffects, FaultInput, FaultModel, Target};
use crate::ftc_control::{
    InnerPi, Mode, OuterInput, OuterLanes, OuterLaw, OuterOutput, PiLanes, PiTick,
};
use crate::graph::LOOP_ALTIMETER;
use crate::node::{step_in_lanes, BatchIo, InLanes, Node, NodeError, RunArgs};
use crate::plant::{CommandPath, Plant, PlantInput, PlantState};
use crate::scenario::Scenario;
use crate::sensors::{SensorInput, Sensors, SharedAltimeter};
use crate::slam::{InitJudge, Pose, Slam, SlamInput};
use crate::state;
use crate::vision::odometry::{Odometry, Outcome};
use crate::vision::{depth, render, CameraConfig, CameraPose, TextureConfig};
use hoverguard_runtime::lanes::Lanes;
use hoverguard_runtime::{LoopId, TickCtx};
use hoverguard_schemas::{
    AltimeterSample, CameraFrame, FaultStatusSample, ImuSample, PlantTruth, ThrustCommand,
    VelocityReference, VisionPose, SENSOR_RANGE_NONFINITE, SENSOR_RANGE_NO_ECHO,
    SENSOR_RANGE_REJECT, SENSOR_SHARED_NONFINITE, SENSOR_SHARED_NO_ECHO, SENSOR_SHARED_REJECT,
    TRACKING_LOST, TRACKING_OK, TRACKING_UNINITIALISED,
};
use nalgebra::Vector3;

/// The shared sample [y_r, dy_r, y_i] a consumer may act on: this one, or
/// the last good one when this one is flagged invalid and `reject` is on.
/// True when rejected.
fn good_shared(a: &AltimeterSample, last_good: &mut [f64; 3], reject: bool) -> bool {
    if reject && a.flags & SENSOR_SHARED_REJECT != 0 {
        true
    } else {
        *last_good = a.shared;
        false
    }
}

/// The plant (eqs. 1–5, 32): it owns z, v, T and the v_ref low-pass x_f.
/// Its truth leads its input by a tick: step k integrates to t_k+1.
impl Node for Plant {
    type In = (ThrustCommand,);
    type Out = (PlantTruth,);
    type State = state::PlantNodeState;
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
                let (_, (truth,)) = io.get(c * chunk + i);
                write_truth(truth, &p.state());
                truth.command = cmd[i];
            }
        }
    }

    fn snapshot(&self) -> Self::State {
        state::PlantNodeState::of(&self.state())
    }

    fn restore(&mut self, s: &Self::State) {
        self.set_state(s.get());
    }
}

/// The plant's input path: the command guard, and the hover thrust while
/// the controller is down (`crate::degraded`).
fn command_in(p: &Plant, k: u64, u: &ThrustCommand) -> (PlantInput, u64) {
    let cp = &p.command_path;
    let (u_z, v_ref, command) = plant_command(
        u.u_z,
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

/// 100 Hz acquisition of range and IMU, with the 0.2 s shared sample.
pub struct SensorsNode {
    sensors: Sensors,
    /// The shared sample in force, held between shares.
    shared: SharedAltimeter,
    altimeter: LoopId,
}

impl Node for SensorsNode {
    type In = (PlantTruth,);
    type Out = (AltimeterSample, ImuSample);
    type State = state::SensorsState;

    fn new(s: &Scenario, a: &RunArgs) -> Result<Self, NodeError> {
        let faults = FaultModel::new(
            &s.faults,
            &[Target::Altimeter, Target::Imu],
            a.rng,
            a.seed,
            s.tick_s(),
        );
        Ok(Self {
            sensors: Sensors::new(
                s.sensors.clone(),
                faults,
                s.shared_period_ns as f64 / 1e9,
                a.seed,
                s.plant.z0,
            ),
            shared: SharedAltimeter::default(),
            altimeter: a.schedule.id(LOOP_ALTIMETER).map_err(|e| NodeError {
                node: "sensors",
                problem: e.to_string(),
            })?,
        })
    }

    fn step(
        &mut self,
        ctx: &TickCtx<'_>,
        (x,): (&PlantTruth,),
        (alt, imu): (&mut AltimeterSample, &mut ImuSample),
    ) {
        let o = self.sensors.step(SensorInput {
            tick: ctx.tick,
            z: x.z,
            v: x.v,
            shared_due: ctx.due(self.altimeter),
        });
        if let Some(sh) = o.shared {
            self.shared = sh;
        }
        alt.y_range = o.y_range;
        alt.shared = [self.shared.y_r, self.shared.dy_r, self.shared.y_i];
        alt.shared_tick = self.shared.tick;
        alt.delta = o.fault.delta;
        alt.range_valid = o.range_valid as u8;
        alt.fault_active = (o.fault.active() || o.imu_fault.active()) as u8;
        // a non-finite reading is data: flagged for the consumers to reject
        alt.flags = if o.y_range.is_finite() {
            0
        } else {
            SENSOR_RANGE_NONFINITE
        } | if alt.shared.iter().all(|x| x.is_finite()) {
            0
        } else {
            SENSOR_SHARED_NONFINITE
        };
        if let Some(m) = self.sensors.config().max_range {
            // no echo: at the sensor's maximum range
            if o.y_range >= m {
                alt.flags |= SENSOR_RANGE_NO_ECHO;
            }
            if alt.shared[0] >= m {
                alt.flags |= SENSOR_SHARED_NO_ECHO;
            }
        }
        imu.y_i = o.y_i;
        imu.flags = if o.y_i.is_finite() {
            0
        } else {
            SENSOR_RANGE_NONFINITE
        };
    }

    fn snapshot(&self) -> Self::State {
        state::SensorsState::of(&self.sensors, &self.shared)
    }

    fn restore(&mut self, s: &Self::State) {
        self.shared = s.restore_into(&mut self.sensors);
    }
}

/// The metric monocular SLAM pose: its latest pose every tick, a new frame
/// at the scenario's rate; tracking lost on demand by vision faults.
pub struct SlamNode {
    pub(crate) slam: Slam,
    pub(crate) faults: FaultModel,
}

impl Node for SlamNode {
    type In = (PlantTruth,);
    type Out = (VisionPose,);
    type State = state::SlamState;

    fn new(s: &Scenario, a: &RunArgs) -> Result<Self, NodeError> {
        Ok(Self {
            slam: Slam::new(s.slam.clone(), s.tick_ns, a.seed, s.plant.z0),
            faults: FaultModel::new(&s.faults, &[Target::Vision], a.rng, a.seed, s.tick_s()),
        })
    }

    fn step(&mut self, ctx: &TickCtx<'_>, (x,): (&PlantTruth,), (p,): (&mut VisionPose,)) {
        let inp = vision_input(&mut self.faults, ctx.tick, x);
        self.slam.step(inp);
        let pose: &Pose = &self.slam.pose;
        p.y_v = pose.y_v;
        p.capture_tick = pose.capture_tick;
        p.frame = pose.frame;
        p.tracking = pose.tracking as u8;
    }

    fn snapshot(&self) -> Self::State {
        state::SlamState::of(self)
    }

    fn restore(&mut self, s: &Self::State) {
        s.restore_into(self);
    }
}

/// A vision node's input of tick k: the truth, and whether a vision fault
/// loses tracking on demand.
#[inline]
fn vision_input(faults: &mut FaultModel, tick: u64, x: &PlantTruth) -> SlamInput {
    let mut fx = FaultEffects::default();
    faults.step_into(
        FaultInput {
            tick,
            z: x.z,
            v: x.v,
        },
        &mut fx,
    );
    let lost = fx.vision.dropout;
    SlamInput {
        tick,
        z: x.z,
        v: x.v,
        lost,
    }
}

/// Writes a vision node's pose into its output (all but the header).
fn publish(pose: &VisionPose, p: &mut VisionPose) {
    p.y_v = pose.y_v;
    p.capture_tick = pose.capture_tick;
    p.frame = pose.frame;
    p.tracking = pose.tracking;
}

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
    type State = state::CameraState;

    fn new(s: &Scenario, a: &RunArgs) -> Result<Self, NodeError> {
        Ok(Self {
            faults: FaultModel::new(&s.faults, &[Target::Vision], a.rng, a.seed, s.tick_s()),
            cam: s.slam.camera.clone(),
            tex: s.slam.texture.clone(),
            frames: 0,
        })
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

    fn snapshot(&self) -> Self::State {
        state::CameraState::of(self)
    }

    fn restore(&mut self, s: &Self::State) {
        s.restore_into(self);
    }
}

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
    type State = state::TrackedSlamState;
    const LEAD: u64 = 1;

    fn new(s: &Scenario, a: &RunArgs) -> Result<Self, NodeError> {
        let c = &s.slam.camera;
        Ok(Self {
            cam: c.clone(),
            odo: Odometry::new(c, &s.slam.tracked, crate::faults::pcg(a.seed, 203)),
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

    fn snapshot(&self) -> Self::State {
        state::TrackedSlamState::of(self)
    }

    fn restore(&mut self, s: &Self::State) {
        s.restore_into(self);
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

    fn restore_bulk(&mut self, bytes: &[u8]) -> Result<(), String> {
        let px = self.pixels();
        let word = |i: usize| {
            bytes
                .get(i..i + 8)
                .map(|w| u64::from_le_bytes(w.try_into().expect("8 bytes")))
                .ok_or("the tracker's snapshot ends before its kept frame")
        };
        let (n, len) = (word(0)?, word(8)?);
        let last = match len {
            0 => None,
            l if l == px as u64 && bytes.len() >= 16 + px => Some((n, bytes[16..16 + px].to_vec())),
            l => return Err(format!("a kept frame of {l} pixels for a camera of {px}")),
        };
        self.odo
            .restore_from(&bytes[16 + last.as_ref().map_or(0, |_| px)..])?;
        self.last = last;
        Ok(())
    }
}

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
    type State = state::DepthState;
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

    fn snapshot(&self) -> Self::State {
        state::DepthState::of(self)
    }

    fn restore(&mut self, s: &Self::State) {
        s.restore_into(self);
    }
}

/// A vision source's setting refused when its node is built.
fn slam_setting(e: crate::scenario::ScenarioError) -> NodeError {
    NodeError {
        node: "slam",
        problem: e.to_string(),
    }
}

/// Steps the first height's judge on the altimeter sample of release `k`.
fn judge_step(judge: &mut InitJudge, a: &AltimeterSample, k: u64) {
    let [_, dy_r, y_i] = a.shared;
    let valid = a.flags & (SENSOR_RANGE_REJECT | SENSOR_SHARED_REJECT) == 0;
    judge.step(a.y_range, dy_r, y_i, valid, k);
}

/// Serves the requests to re-initialise due by the frame captured at
/// `capture`: how many were served now.
fn reinits_due(at: &[u64], served: &mut u64, capture: u64) -> u64 {
    let mut n = 0;
    while at.get(*served as usize).is_some_and(|&t| t <= capture) {
        *served += 1;
        n += 1;
    }
    n
}

/// The ticks of the requests to re-initialise (`slam.init.reinit_s`), in order.
fn reinit_ticks(s: &Scenario) -> Vec<u64> {
    let mut v: Vec<u64> = s
        .slam
        .init
        .reinit_s
        .iter()
        .map(|t| (t / s.tick_s()).round() as u64)
        .collect();
    v.sort_unstable();
    v
}

/// The `replay` vision source: a real SLAM's recorded camera trajectory,
/// turned into y_v through the camera's angle, mount and the replay's
/// initial height, at the emulated source's frame timing and latency.
/// It reads nothing of the altimeter.
pub struct ReplaySlamNode {
    pub(crate) slam: Slam,
    pub(crate) faults: FaultModel,
    /// (t, y_v) of each replayed pose.
    track: Vec<(f64, f64)>,
    tick_s: f64,
    pose: VisionPose,
}

impl Node for ReplaySlamNode {
    type In = (PlantTruth,);
    type Out = (VisionPose,);
    type State = state::SlamState;

    fn new(s: &Scenario, a: &RunArgs) -> Result<Self, NodeError> {
        let track = s
            .slam
            .replay(&crate::scenario::Check::new("scenario").at("slam"))
            .map_err(slam_setting)?;
        Ok(Self {
            slam: Slam::new(s.slam.clone(), s.tick_ns, a.seed, s.plant.z0),
            faults: FaultModel::new(&s.faults, &[Target::Vision], a.rng, a.seed, s.tick_s()),
            track,
            tick_s: s.tick_s(),
            pose: VisionPose {
                y_v: s.plant.z0,
                tracking: TRACKING_UNINITIALISED,
                ..Default::default()
            },
        })
    }

    fn step(&mut self, ctx: &TickCtx<'_>, (x,): (&PlantTruth,), (p,): (&mut VisionPose,)) {
        let inp = vision_input(&mut self.faults, ctx.tick, x);
        let lost = inp.lost;
        if let Some(c) = self.slam.capture(&inp) {
            self.pose.frame += 1;
            match crate::slam::replay_at(&self.track, c.tick as f64 * self.tick_s) {
                Ok(y_v) if !lost => {
                    self.pose.y_v = y_v;
                    self.pose.capture_tick = c.tick;
                    self.pose.tracking = TRACKING_OK;
                }
                Err(true) => self.pose.tracking = TRACKING_UNINITIALISED,
                _ => self.pose.tracking = TRACKING_LOST,
            }
        }
        publish(&self.pose, p);
    }

    fn snapshot(&self) -> Self::State {
        let mut st = state::SlamState::of_parts(&self.slam, &self.faults);
        st.set_pose(&self.pose);
        st
    }

    fn restore(&mut self, s: &Self::State) {
        s.restore_parts(&mut self.slam, &mut self.faults);
        publish(&s.pose(), &mut self.pose);
    }
}

/// The `external` vision source: a real SLAM running beside the flight,
/// whose poses come in as UDP lines (`vision::external`). At each tick it
/// publishes the newest pose stamped at or before the tick's time, turned
/// into y_v as a replay's is; none yet is uninitialised, a pose older than
/// `slam.external_timeout_s` is lost. It reads nothing of the altimeter
/// (the truth only for the scenario's vision faults, as `replay` does).
pub struct ExternalSlamNode {
    pub(crate) faults: FaultModel,
    pub(crate) poses: crate::vision::external::ExternalPoses,
    listen: std::net::SocketAddr,
    tick_s: f64,
    timeout_s: f64,
    /// The capture time of the pose in use [s], and its state.
    pub(crate) used: Option<(f64, u8)>,
    pub(crate) pose: VisionPose,
}

impl Node for ExternalSlamNode {
    type In = (PlantTruth,);
    type Out = (VisionPose,);
    type State = state::ExternalSlamState;

    fn new(s: &Scenario, a: &RunArgs) -> Result<Self, NodeError> {
        let listen = s
            .slam
            .external_addr(&crate::scenario::Check::new("scenario").at("slam"))
            .map_err(slam_setting)?;
        Ok(Self {
            faults: FaultModel::new(&s.faults, &[Target::Vision], a.rng, a.seed, s.tick_s()),
            poses: crate::vision::external::ExternalPoses::new(
                &s.slam.camera,
                s.slam.replay_height_m,
            ),
            listen,
            tick_s: s.tick_s(),
            timeout_s: s.slam.external_timeout_s,
            used: None,
            pose: VisionPose {
                y_v: s.plant.z0,
                tracking: TRACKING_UNINITIALISED,
                ..Default::default()
            },
        })
    }

    fn ingress(&self) -> Option<std::net::SocketAddr> {
        Some(self.listen)
    }

    fn offer(&mut self, datagram: &[u8]) -> (usize, Option<String>) {
        self.poses.offer(datagram)
    }

    fn step(&mut self, ctx: &TickCtx<'_>, (x,): (&PlantTruth,), (p,): (&mut VisionPose,)) {
        let lost = vision_input(&mut self.faults, ctx.tick, x).lost;
        // half a tick of slack: a capture time is a tick's time in decimals
        let now = ctx.tick as f64 * self.tick_s;
        if let Some(r) = self.poses.take_at(now + 0.5 * self.tick_s) {
            if self.used.is_none_or(|(t, _)| r.t > t) {
                self.pose.frame += 1;
                self.used = Some((r.t, r.tracking));
                if r.tracking == TRACKING_OK {
                    self.pose.y_v = r.y_v;
                    self.pose.capture_tick = (r.t / self.tick_s).round() as u64;
                }
            }
        }
        self.pose.tracking = match self.used {
            None => TRACKING_UNINITIALISED,
            Some(_) if lost => TRACKING_LOST,
            Some((t, s)) if s == TRACKING_OK && now - t > self.timeout_s => TRACKING_LOST,
            Some((_, s)) => s,
        };
        publish(&self.pose, p);
    }

    fn snapshot(&self) -> Self::State {
        state::ExternalSlamState::of(self)
    }

    fn restore(&mut self, s: &Self::State) {
        s.restore_into(self);
    }
}

/// Eqs. 14–16 at the outer rate on the shared sample and the pose. A
/// non-finite shared sample is rejected: the residual uses the last good one
/// and the alarm is raised, since the altimeter is plainly faulty.
pub struct DetectorNode {
    pub(crate) det: FaultDetector,
    /// The last finite shared sample [y_r, dy_r, y_i].
    pub(crate) last_good: [f64; 3],
    /// Shared samples rejected, and the tick of the last one.
    pub(crate) rejected: u64,
    pub(crate) rejected_tick: Option<u64>,
    reject: bool,
    /// The level at which a batch of these evaluates (`crate::lanes`).
    lanes: Lanes,
}

impl DetectorNode {
    /// The evaluation's inputs: the last good shared sample (a rejected one
    /// counted once), and y_v, or y_r itself before vision's first map.
    #[inline(always)]
    fn admit(&mut self, k: u64, (a, v): (&AltimeterSample, &VisionPose)) -> DetectorInput {
        let rejected = good_shared(a, &mut self.last_good, self.reject);
        if rejected && self.rejected_tick != Some(a.shared_tick) {
            // counted once per sample, which is held over several evaluations
            self.rejected += 1;
            self.rejected_tick = Some(a.shared_tick);
        }
        let [y_r, dy_r, y_i] = self.last_good;
        // before vision's first map there is no y_v: r1 = 0, r2 alone
        let y_v = if v.tracking == TRACKING_UNINITIALISED {
            y_r
        } else {
            v.y_v
        };
        DetectorInput {
            tick: k,
            y_r,
            dy_r,
            y_i,
            y_v,
            rejected,
        }
    }
}

fn write_status(st: &mut FaultStatusSample, o: &FaultStatus, rejected: bool) {
    st.r1 = o.r1;
    st.r2 = o.r2;
    st.j_eval = o.j_eval;
    st.fault = o.fault as u8;
    st.rejected = rejected as u8;
}

impl InLanes for DetectorNode {
    type Lanes = DetectorLanes<{ crate::lanes::WIDTH }>;
    /// Whether the shared sample was rejected.
    type Kept = bool;
    fn lanes(&self) -> Lanes {
        self.lanes
    }
    fn consts_id(&self) -> u32 {
        self.det.consts_id
    }
    fn new_lanes(&self) -> Self::Lanes {
        DetectorLanes::of(&self.det)
    }
    #[inline(always)]
    fn set(
        &mut self,
        tick: u64,
        l: &mut Self::Lanes,
        i: usize,
        input: (&AltimeterSample, &VisionPose),
        _: (&mut FaultStatusSample,),
    ) -> bool {
        let inp = self.admit(tick, input);
        l.set(i, &inp);
        inp.rejected
    }
    #[inline(always)]
    fn take(
        &mut self,
        tick: u64,
        l: &Self::Lanes,
        i: usize,
        rejected: bool,
        (st,): (&mut FaultStatusSample,),
    ) {
        write_status(st, &l.take(i, &mut self.det, tick), rejected);
    }
}

impl Node for DetectorNode {
    type In = (AltimeterSample, VisionPose);
    type Out = (FaultStatusSample,);
    type State = state::DetectorState;

    fn new(s: &Scenario, a: &RunArgs) -> Result<Self, NodeError> {
        FaultDetector::new(s.detector.clone())
            .map(|det| Self {
                det,
                last_good: [s.plant.z0, 0.0, 0.0],
                reject: s.mitigation.reject_invalid,
                rejected: 0,
                rejected_tick: None,
                lanes: a.lanes,
            })
            .map_err(|e| NodeError {
                node: "detector",
                problem: e.to_string(),
            })
    }

    fn step(
        &mut self,
        ctx: &TickCtx<'_>,
        input: (&AltimeterSample, &VisionPose),
        (st,): (&mut FaultStatusSample,),
    ) {
        let inp = self.admit(ctx.tick, input);
        let o = self.det.step(inp);
        write_status(st, &o, inp.rejected);
    }

    /// The detectors of a batch in SIMD lanes (`DetectorLanes`), the
    /// rejections and alarm episodes per flight; each flight bit for bit as alone.
    fn step_batch(nodes: &mut [Self], ctx: &TickCtx<'_>, io: &mut BatchIo<'_, Self>) {
        step_in_lanes(nodes, ctx, io)
    }

    fn snapshot(&self) -> Self::State {
        state::DetectorState::of(self)
    }

    fn restore(&mut self, s: &Self::State) {
        s.restore_into(self);
    }
}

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
    /// The level at which a batch of these steps its laws (`crate::lanes`).
    lanes: Lanes,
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
        good_shared(a, &mut self.last_good, self.reject);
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
        out.degraded = degraded;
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

impl InLanes for OuterNode {
    type Lanes = OuterLanes<{ crate::lanes::WIDTH }>;
    /// Whether the altitude came from the altimeter.
    type Kept = bool;
    fn lanes(&self) -> Lanes {
        self.lanes
    }
    fn consts_id(&self) -> u32 {
        self.law.gains_id
    }
    fn new_lanes(&self) -> Self::Lanes {
        OuterLanes::of(&self.law)
    }
    #[inline(always)]
    fn set(
        &mut self,
        tick: u64,
        l: &mut Self::Lanes,
        i: usize,
        input: (&VisionPose, &FaultStatusSample, &AltimeterSample),
        (out,): (&mut VelocityReference,),
    ) -> bool {
        let (inp, altimeter) = self.admit(tick, input, out);
        l.set(i, &mut self.law, &inp);
        altimeter
    }
    #[inline(always)]
    fn take(
        &mut self,
        _: u64,
        l: &Self::Lanes,
        i: usize,
        altimeter: bool,
        (out,): (&mut VelocityReference,),
    ) {
        write_v_ref(out, &l.take(i, &mut self.law), altimeter);
    }
}

impl Node for OuterNode {
    type In = (VisionPose, FaultStatusSample, AltimeterSample);
    type Out = (VelocityReference,);
    type State = state::OuterState;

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
            lanes: a.lanes,
        })
    }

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

    /// The laws of a batch in SIMD lanes (`OuterLanes`, eq. 17's switch a
    /// mask), the degraded modes per flight; each flight bit for bit as alone.
    fn step_batch(nodes: &mut [Self], ctx: &TickCtx<'_>, io: &mut BatchIo<'_, Self>) {
        step_in_lanes(nodes, ctx, io)
    }

    fn snapshot(&self) -> Self::State {
        state::OuterState::of(self)
    }

    fn restore(&mut self, s: &Self::State) {
        s.restore_into(self);
    }
}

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
    /// The level at which a batch of these steps its PIs (`crate::lanes`).
    lanes: Lanes,
}

impl InnerNode {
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
        let garbage = self.reject && a.flags & SENSOR_RANGE_REJECT != 0;
        self.rejected += garbage as u64;
        let hold = down || garbage;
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

impl InLanes for InnerNode {
    type Lanes = PiLanes<{ crate::lanes::WIDTH }>;
    type Kept = ();
    fn lanes(&self) -> Lanes {
        self.lanes
    }
    fn consts_id(&self) -> u32 {
        self.pi.gains_id
    }
    fn new_lanes(&self) -> Self::Lanes {
        PiLanes::of(&self.pi)
    }
    #[inline(always)]
    fn set(
        &mut self,
        tick: u64,
        l: &mut Self::Lanes,
        i: usize,
        input: (&AltimeterSample, &PlantTruth, &VelocityReference),
        (u,): (&mut ThrustCommand,),
    ) {
        let t = self.admit(tick, input, u);
        l.set(i, &self.pi, t);
    }
    #[inline(always)]
    fn take(&mut self, _: u64, l: &Self::Lanes, i: usize, _: (), (u,): (&mut ThrustCommand,)) {
        (u.u_v, u.u_z) = l.take(i, &mut self.pi);
    }
}

impl Node for InnerNode {
    type In = (AltimeterSample, PlantTruth, VelocityReference);
    type Out = (ThrustCommand,);
    type State = state::InnerState;

    fn new(s: &Scenario, a: &RunArgs) -> Result<Self, NodeError> {
        Ok(Self {
            pi: InnerPi::new(s.inner.clone(), s.tick_s(), s.plant.z0),
            lowpass: s.plant.vref_filter_tau > 0.0,
            tick_s: s.tick_s(),
            sensors_down_s: s.degraded.sensors_down_s,
            rejected: 0,
            gap: 0,
            reject: s.mitigation.reject_invalid,
            lanes: a.lanes,
        })
    }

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
    }

    /// The PIs of a batch in SIMD lanes (`PiLanes`), the bookkeeping per
    /// flight; each flight bit for bit as alone.
    fn step_batch(nodes: &mut [Self], ctx: &TickCtx<'_>, io: &mut BatchIo<'_, Self>) {
        step_in_lanes(nodes, ctx, io)
    }

    fn snapshot(&self) -> Self::State {
        state::InnerState::of(self)
    }

    fn restore(&mut self, s: &Self::State) {
        s.restore_into(self);
    }
}
