//! The `tracked` vision source: a metric visual odometry in the way
//! ORB-SLAM2's RGB-D mode works, from pixels alone.
//!
//! - **Initialisation.** Corners of the first frame get their depth from the
//!   synthetic depth image (eq. 12 at a height judged fault-free), which makes
//!   them 3D map points on the ground. The world frame is the ground's, with
//!   the vehicle level at (0, 0, h₀): the origin keyframe, fixed from then on.
//! - **Tracking.** Each point is tracked from the last frame by pyramidal
//!   Lucas–Kanade, started where the constant-velocity pose predicts it; the
//!   pose comes from P3P + RANSAC and a refinement on the inliers.
//! - **Keyframes.** When too few points remain, corners of the current frame
//!   become new points, by intersecting their rays with the ground from the
//!   *tracked* pose: eq. 12 at the tracked height, never the altimeter's.
//! - **Loss and relocalisation.** Too few inliers (or a loss on demand) loses
//!   tracking; then each frame is matched against the last keyframe until the
//!   pose is found again. Nothing is reported while lost.
//!
//! Why the altimeter's faults cannot reach y_v after initialisation: nothing
//! here reads it again.

use super::camera::{ray, CameraConfig, CameraPose};
use super::features::{detect, track, DetectConfig, KltConfig, Plane, Pyramid};
use super::pnp::{ransac, Intrinsics, Match, Pose, RansacConfig};
use crate::rng::Pcg64;
use crate::snapshot::SnapshotError;
use nalgebra::{Matrix3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// Settings of the `tracked` source (`[slam.tracked]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackedConfig {
    /// Points in the map at most.
    pub max_points: usize,
    /// A keyframe is added when fewer points than this are tracked.
    pub keyframe_below: usize,
    /// FAST's threshold [gray levels].
    pub fast_threshold: u8,
    /// Fewer inliers than this is a tracking loss.
    pub min_inliers: usize,
    /// RANSAC's inlier threshold [px].
    pub inlier_px: f64,
    /// Pyramid levels of the tracker.
    pub pyramid_levels: usize,
}

impl Default for TrackedConfig {
    fn default() -> Self {
        Self {
            max_points: 150,
            keyframe_below: 80,
            fast_threshold: 10,
            min_inliers: 15,
            inlier_px: 2.0,
            pyramid_levels: 4,
        }
    }
}

impl TrackedConfig {
    pub fn validate(&self, c: &crate::check::Check) -> Result<(), crate::check::ScenarioError> {
        if !(8..=MAX_POINTS).contains(&self.max_points) {
            return Err(c.bad(
                "max_points",
                format!("must be in [8, {MAX_POINTS}], got {}", self.max_points),
            ));
        }
        if self.keyframe_below > self.max_points {
            return Err(c.bad(
                "keyframe_below",
                format!(
                    "{} is over max_points ({})",
                    self.keyframe_below, self.max_points
                ),
            ));
        }
        if !(4..=self.max_points).contains(&self.min_inliers) {
            return Err(c.bad(
                "min_inliers",
                format!("must be in [4, max_points], got {}", self.min_inliers),
            ));
        }
        c.pos("inlier_px", self.inlier_px)?;
        if !(1..=6).contains(&self.pyramid_levels) {
            return Err(c.bad(
                "pyramid_levels",
                format!("must be in [1, 6], got {}", self.pyramid_levels),
            ));
        }
        Ok(())
    }
}

/// The most map points a tracker holds (the bound of its snapshot).
pub const MAX_POINTS: usize = 2048;

/// Bytes of a map point in a snapshot: world (3 f64) and pixel (2 f64).
const POINT_BYTES: usize = 5 * 8;

/// The most bytes of [`Odometry::snapshot_into`] for frames of `pixels`:
/// the fixed fields, two point sets (the tracked points and the
/// keyframe's) and two frames (the last one, which Lucas–Kanade tracks
/// from, and the keyframe's, which relocalisation matches against).
pub const fn snapshot_bytes(pixels: usize) -> usize {
    SNAPSHOT_HEAD + 2 * (8 + MAX_POINTS * POINT_BYTES) + 2 * (8 + pixels)
}

/// The fixed fields of a snapshot: tag, size, state, generator, counts,
/// pose, motion and the keyframe's pose (each pose 12 f64 and a flag).
const SNAPSHOT_HEAD: usize = 8 + 8 + 8 + 32 + 40 + 3 * (8 + 96);

/// "HGODOM1\0": a snapshot's first word, so that other bytes are refused.
const SNAPSHOT_TAG: u64 = u64::from_le_bytes(*b"HGODOM1\0");

/// Writes little-endian words into a byte slice.
struct Put<'a> {
    out: &'a mut [u8],
    at: usize,
}

impl Put<'_> {
    fn u64(&mut self, v: u64) {
        self.out[self.at..self.at + 8].copy_from_slice(&v.to_le_bytes());
        self.at += 8;
    }
    fn f64(&mut self, v: f64) {
        self.u64(v.to_bits());
    }
    fn pose(&mut self, p: Option<&Pose>) {
        self.u64(p.is_some() as u64);
        let p = p.copied().unwrap_or(Pose {
            r: Matrix3::zeros(),
            t: Vector3::zeros(),
        });
        p.r.iter().chain(p.t.iter()).for_each(|&v| self.f64(v));
    }
    fn points(&mut self, ps: &[MapPoint]) {
        self.u64(ps.len() as u64);
        for p in ps {
            p.world
                .iter()
                .chain(p.pixel.iter())
                .for_each(|&v| self.f64(v));
        }
    }
    /// A frame's pixels, from its pyramid's base (u8 values held as f32).
    fn frame(&mut self, p: Option<&Pyramid>, pixels: usize) {
        self.u64(p.is_some() as u64);
        if let Some(p) = p {
            for (o, &v) in self.out[self.at..self.at + pixels]
                .iter_mut()
                .zip(&p.levels[0].px)
            {
                *o = v as u8;
            }
            self.at += pixels;
        }
    }
}

/// Reads what [`Put`] wrote; every read is checked against the end.
struct Get<'a> {
    b: &'a [u8],
    at: usize,
}

impl Get<'_> {
    fn u64(&mut self) -> Result<u64, SnapshotError> {
        let w = self
            .b
            .get(self.at..self.at + 8)
            .ok_or(SnapshotError::Truncated(self.b.len()))?;
        self.at += 8;
        Ok(u64::from_le_bytes(w.try_into().expect("8 bytes")))
    }
    fn f64(&mut self) -> Result<f64, SnapshotError> {
        self.u64().map(f64::from_bits)
    }
    fn flag(&mut self) -> Result<bool, SnapshotError> {
        match self.u64()? {
            0 => Ok(false),
            1 => Ok(true),
            value => Err(SnapshotError::Flag {
                value,
                at: self.at - 8,
            }),
        }
    }
    fn pose(&mut self) -> Result<Option<Pose>, SnapshotError> {
        let some = self.flag()?;
        let mut v = [0.0; 12];
        for x in &mut v {
            *x = self.f64()?;
        }
        Ok(some.then(|| Pose {
            r: Matrix3::from_column_slice(&v[..9]),
            t: Vector3::new(v[9], v[10], v[11]),
        }))
    }
    fn points(&mut self) -> Result<Vec<MapPoint>, SnapshotError> {
        let n = self.u64()? as usize;
        if n > MAX_POINTS {
            return Err(SnapshotError::Points { n, max: MAX_POINTS });
        }
        (0..n)
            .map(|_| {
                Ok(MapPoint {
                    world: Vector3::new(self.f64()?, self.f64()?, self.f64()?),
                    pixel: Vector2::new(self.f64()?, self.f64()?),
                })
            })
            .collect()
    }
    fn frame(&mut self, pixels: usize) -> Result<Option<&[u8]>, SnapshotError> {
        if !self.flag()? {
            return Ok(None);
        }
        let f = self
            .b
            .get(self.at..self.at + pixels)
            .ok_or(SnapshotError::FrameCut(pixels))?;
        self.at += pixels;
        Ok(Some(f))
    }
}

/// A map point: on the ground, in the world, and where it was last seen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapPoint {
    pub world: Vector3<f64>,
    pub pixel: Vector2<f64>,
}

struct Keyframe {
    pyramid: Pyramid,
    points: Vec<MapPoint>,
    pose: Pose,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TrackState {
    /// No map yet: waiting for a frame with enough corners.
    Uninitialised,
    Tracking,
    Lost,
}

/// What one frame gave.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Outcome {
    /// The camera pose, the vehicle's altitude y_v from it, the inliers and
    /// whether this frame became a keyframe (or relocalised).
    Tracked {
        pose: CameraPose,
        y_v: f64,
        inliers: usize,
        keyframe: bool,
        relocalised: bool,
    },
    Lost,
    Uninitialised,
}

/// Counts over a flight.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counts {
    pub frames: u64,
    pub tracked: u64,
    pub keyframes: u64,
    pub losses: u64,
    pub relocalisations: u64,
}

pub struct Odometry {
    cam: CameraConfig,
    k: Intrinsics,
    cfg: TrackedConfig,
    detect: DetectConfig,
    klt: KltConfig,
    ransac: RansacConfig,
    state: TrackState,
    points: Vec<MapPoint>,
    prev: Option<Pyramid>,
    pose: Option<Pose>,
    /// The last frame-to-frame motion, for the constant-velocity prediction.
    motion: Option<Pose>,
    keyframe: Option<Keyframe>,
    rng: Pcg64,
    pub counts: Counts,
}

fn compose(a: &Pose, b: &Pose) -> Pose {
    Pose {
        r: a.r * b.r,
        t: a.r * b.t + a.t,
    }
}

fn inverse(a: &Pose) -> Pose {
    let rt = a.r.transpose();
    Pose {
        r: rt,
        t: -(rt * a.t),
    }
}

/// x_c = R·x_w + t of a camera pose.
pub fn pose_of_camera(c: &CameraPose) -> Pose {
    let r = c.r_wc.transpose();
    Pose {
        r,
        t: -(r * c.centre),
    }
}

pub fn camera_of_pose(p: &Pose) -> CameraPose {
    let r_wc = p.r.transpose();
    CameraPose {
        r_wc,
        centre: -(r_wc * p.t),
    }
}

/// The vehicle's altitude from its camera's pose: the body origin is the
/// optical centre less the mount, turned by R_wb = R_wc·R_bcᵀ.
pub fn altitude_of(cam: &CameraConfig, c: &CameraPose) -> f64 {
    let r_wb: Matrix3<f64> = c.r_wc * cam.r_body_camera().transpose();
    (c.centre - r_wb * Vector3::from(cam.mount_m)).z
}

impl Odometry {
    pub fn new(cam: &CameraConfig, cfg: &TrackedConfig, rng: Pcg64) -> Self {
        Self {
            k: Intrinsics {
                fx: cam.fx,
                fy: cam.fy,
                cx: cam.cx,
                cy: cam.cy,
            },
            cam: cam.clone(),
            detect: DetectConfig {
                fast_threshold: cfg.fast_threshold,
                ..Default::default()
            },
            klt: KltConfig::default(),
            ransac: RansacConfig {
                threshold_px: cfg.inlier_px,
                min_inliers: cfg.min_inliers,
                ..Default::default()
            },
            cfg: cfg.clone(),
            state: TrackState::Uninitialised,
            points: Vec::new(),
            prev: None,
            pose: None,
            motion: None,
            keyframe: None,
            rng,
            counts: Counts::default(),
        }
    }

    pub fn state(&self) -> TrackState {
        self.state
    }

    fn pixels(&self) -> usize {
        (self.cam.width * self.cam.height) as usize
    }

    /// The most heap a step holds at once: four pyramids (the keyframe's,
    /// the last frame's, this frame's and its copy for a new keyframe) and
    /// the map's points four times over (map, keyframe, tracked, kept),
    /// with a quarter more for the allocator's gaps.
    pub fn heap_bytes(&self) -> usize {
        let (mut w, mut h) = (self.cam.width as usize, self.cam.height as usize);
        let mut pyramid = 0;
        for _ in 0..self.cfg.pyramid_levels.max(1) {
            pyramid += w * h * size_of::<f32>();
            (w, h) = (w / 2, h / 2);
        }
        let points = self.cfg.max_points * size_of::<MapPoint>();
        (4 * pyramid + 4 * points) * 5 / 4
    }

    /// Writes the whole state (the map, the last frame and the keyframe's
    /// pixels, the poses, the generator and the counts) into `out`, at
    /// least [`snapshot_bytes`] long for this camera; returns the bytes used.
    pub fn snapshot_into(&self, out: &mut [u8]) -> usize {
        let px = self.pixels();
        let mut w = Put { out, at: 0 };
        w.u64(SNAPSHOT_TAG);
        w.u64(px as u64);
        w.u64(match self.state {
            TrackState::Uninitialised => 0,
            TrackState::Tracking => 1,
            TrackState::Lost => 2,
        });
        self.rng.words().into_iter().for_each(|v| w.u64(v));
        let c = &self.counts;
        [
            c.frames,
            c.tracked,
            c.keyframes,
            c.losses,
            c.relocalisations,
        ]
        .into_iter()
        .for_each(|v| w.u64(v));
        w.pose(self.pose.as_ref());
        w.pose(self.motion.as_ref());
        w.pose(self.keyframe.as_ref().map(|k| &k.pose));
        w.points(&self.points);
        w.points(self.keyframe.as_ref().map_or(&[][..], |k| &k.points));
        w.frame(self.prev.as_ref(), px);
        w.frame(self.keyframe.as_ref().map(|k| &k.pyramid), px);
        w.at
    }

    /// Restores what [`Odometry::snapshot_into`] wrote, from a tracker of
    /// the same camera and settings; on an error nothing changes.
    pub fn restore_from(&mut self, bytes: &[u8]) -> Result<(), SnapshotError> {
        let px = self.pixels();
        let mut r = Get { b: bytes, at: 0 };
        if r.u64()? != SNAPSHOT_TAG {
            return Err(SnapshotError::NotTracker);
        }
        let n = r.u64()?;
        if n != px as u64 {
            return Err(SnapshotError::Frame {
                what: "frames",
                pixels: n,
                camera: px,
            });
        }
        let state = match r.u64()? {
            0 => TrackState::Uninitialised,
            1 => TrackState::Tracking,
            2 => TrackState::Lost,
            v => return Err(SnapshotError::TrackState(v)),
        };
        let mut words = [0u64; 4];
        for x in &mut words {
            *x = r.u64()?;
        }
        let counts = Counts {
            frames: r.u64()?,
            tracked: r.u64()?,
            keyframes: r.u64()?,
            losses: r.u64()?,
            relocalisations: r.u64()?,
        };
        let pose = r.pose()?;
        let motion = r.pose()?;
        let kf_pose = r.pose()?;
        let points = r.points()?;
        let kf_points = r.points()?;
        let prev = r.frame(px)?.map(|f| self.pyramid(f));
        let kf_pyramid = r.frame(px)?.map(|f| self.pyramid(f));
        if r.at != bytes.len() {
            return Err(SnapshotError::Trailing(bytes.len() - r.at));
        }
        let keyframe = match (kf_pose, kf_pyramid) {
            (Some(pose), Some(pyramid)) => Some(Keyframe {
                pyramid,
                points: kf_points,
                pose,
            }),
            (None, None) => None,
            _ => {
                return Err(SnapshotError::Inconsistent(
                    "a keyframe without its pose or its frame",
                ))
            }
        };
        // what `step` relies on of each state
        let whole = match state {
            TrackState::Uninitialised => true,
            TrackState::Tracking => pose.is_some() && prev.is_some(),
            TrackState::Lost => true,
        };
        if !whole {
            return Err(SnapshotError::Inconsistent(
                "tracking without a pose or a last frame",
            ));
        }
        self.state = state;
        self.rng = Pcg64::from_words(words);
        self.counts = counts;
        self.pose = pose;
        self.motion = motion;
        self.points = points;
        self.prev = prev;
        self.keyframe = keyframe;
        Ok(())
    }

    pub fn points(&self) -> &[MapPoint] {
        &self.points
    }

    fn pyramid(&self, frame: &[u8]) -> Pyramid {
        let (w, h) = (self.cam.width as usize, self.cam.height as usize);
        Pyramid::new(Plane::of_u8(w, h, frame), self.cfg.pyramid_levels)
    }

    /// Corners of `frame` away from the tracked points, best first, at most `room`.
    fn corners(&self, frame: &[u8], room: usize) -> Vec<(f64, f64)> {
        let (w, h) = (self.cam.width as usize, self.cam.height as usize);
        let cell = self.detect.cell_px.max(1);
        let cw = w.div_ceil(cell);
        let mut taken = vec![false; cw * h.div_ceil(cell)];
        for p in &self.points {
            let (i, j) = (p.pixel.x as usize / cell, p.pixel.y as usize / cell);
            if let Some(t) = taken.get_mut(j * cw + i) {
                *t = true;
            }
        }
        detect(frame, w, h, &self.detect, &|i, j| taken[j * cw + i])
            .into_iter()
            .take(room)
            .map(|c| (c.x, c.y))
            .collect()
    }

    /// Starts the map on `frame`, with `depth` its synthetic depth image
    /// (metres, NaN where invalid) made at vehicle altitude `h0`. False when
    /// the frame has too few corners (a textureless ground): no map, no pose.
    pub fn initialise(&mut self, frame: &[u8], depth: &[f32], h0: f64) -> bool {
        let cam = CameraPose::of_vehicle(&self.cam, Vector3::new(0.0, 0.0, h0));
        self.points.clear();
        let w = self.cam.width as usize;
        for (u, v) in self.corners(frame, self.cfg.max_points) {
            let d = depth[v as usize * w + u as usize];
            if d.is_finite() && d > 0.0 {
                self.points.push(MapPoint {
                    world: cam.centre + cam.r_wc * (ray(&self.cam, u, v) * d as f64),
                    pixel: Vector2::new(u, v),
                });
            }
        }
        if self.points.len() < self.cfg.min_inliers {
            self.points.clear();
            self.state = TrackState::Uninitialised;
            return false;
        }
        let pose = pose_of_camera(&cam);
        let pyramid = self.pyramid(frame);
        self.keyframe = Some(Keyframe {
            pyramid: pyramid.clone(),
            points: self.points.clone(),
            pose,
        });
        self.prev = Some(pyramid);
        self.pose = Some(pose);
        self.motion = None;
        self.state = TrackState::Tracking;
        self.counts.keyframes += 1;
        true
    }

    /// Forgets the map: the next initialisation starts a new one.
    pub fn reset(&mut self) {
        self.state = TrackState::Uninitialised;
        self.points.clear();
        self.prev = None;
        self.pose = None;
        self.motion = None;
        self.keyframe = None;
    }

    /// Tracks `frame`. `lose` drops tracking on demand (a `tracking_loss`
    /// fault): the map is kept, and relocalisation starts when it ends.
    pub fn step(&mut self, frame: &[u8], lose: bool) -> Outcome {
        self.counts.frames += 1;
        match self.state {
            TrackState::Uninitialised => return Outcome::Uninitialised,
            _ if lose => {
                self.lose();
                return Outcome::Lost;
            }
            TrackState::Tracking => {}
            TrackState::Lost => return self.relocalise(frame),
        }
        let pyr = self.pyramid(frame);
        let last = self.pose.expect("tracking has a pose");
        let predicted = self.motion.as_ref().map_or(last, |m| compose(m, &last));
        let prev = self.prev.take().expect("tracking has a last frame");
        let from: Vec<MapPoint> = std::mem::take(&mut self.points);
        match self.solve(&prev, &pyr, &from, &predicted) {
            Some((pose, kept)) => {
                self.motion = Some(compose(&pose, &inverse(&last)));
                self.accept(frame, pyr, pose, kept, false)
            }
            None => {
                self.lose();
                Outcome::Lost
            }
        }
    }

    fn lose(&mut self) {
        if self.state == TrackState::Tracking {
            self.counts.losses += 1;
        }
        self.state = TrackState::Lost;
        self.points.clear();
        self.prev = None;
        self.motion = None;
    }

    /// Tracks `from` (seen in `prev`) into `next` and solves the pose.
    fn solve(
        &mut self,
        prev: &Pyramid,
        next: &Pyramid,
        from: &[MapPoint],
        predicted: &Pose,
    ) -> Option<(Pose, Vec<MapPoint>)> {
        let mut seen = Vec::with_capacity(from.len());
        let mut ms = Vec::with_capacity(from.len());
        for p in from {
            let guess = self
                .k
                .project(&predicted.apply(&p.world))
                .unwrap_or(p.pixel);
            if let Some((x, y)) = track(
                prev,
                next,
                (p.pixel.x, p.pixel.y),
                (guess.x, guess.y),
                &self.klt,
            ) {
                let pixel = Vector2::new(x, y);
                seen.push(MapPoint {
                    world: p.world,
                    pixel,
                });
                ms.push(Match {
                    world: p.world,
                    pixel,
                });
            }
        }
        let (pose, inl) = ransac(&self.k, &ms, Some(predicted), &self.ransac, &mut self.rng)?;
        let kept = seen
            .into_iter()
            .zip(inl)
            .filter_map(|(p, i)| i.then_some(p))
            .collect();
        Some((pose, kept))
    }

    /// Matches the last keyframe against `frame`, from the last known pose.
    fn relocalise(&mut self, frame: &[u8]) -> Outcome {
        let Some(kf) = self.keyframe.take() else {
            return Outcome::Lost;
        };
        let pyr = self.pyramid(frame);
        let guess = self.pose.unwrap_or(kf.pose);
        let found = self.solve(&kf.pyramid, &pyr, &kf.points, &guess);
        self.keyframe = Some(kf);
        match found {
            Some((pose, kept)) => {
                self.counts.relocalisations += 1;
                self.state = TrackState::Tracking;
                self.motion = None;
                self.accept(frame, pyr, pose, kept, true)
            }
            None => Outcome::Lost,
        }
    }

    fn accept(
        &mut self,
        frame: &[u8],
        pyr: Pyramid,
        pose: Pose,
        kept: Vec<MapPoint>,
        relocalised: bool,
    ) -> Outcome {
        let inliers = kept.len();
        self.points = kept;
        let cam = camera_of_pose(&pose);
        let keyframe = self.points.len() < self.cfg.keyframe_below;
        if keyframe {
            // new points at the tracked pose: their rays meet the ground
            // z = 0, which is eq. 12 at the tracked height and attitude
            let room = self.cfg.max_points - self.points.len();
            for (u, v) in self.corners(frame, room) {
                let dir = cam.r_wc * ray(&self.cam, u, v);
                if dir.z < -1e-9 && cam.centre.z > 0.0 {
                    let world = cam.centre + dir * (-cam.centre.z / dir.z);
                    self.points.push(MapPoint {
                        world,
                        pixel: Vector2::new(u, v),
                    });
                }
            }
            self.keyframe = Some(Keyframe {
                pyramid: pyr.clone(),
                points: self.points.clone(),
                pose,
            });
            self.counts.keyframes += 1;
        }
        self.prev = Some(pyr);
        self.pose = Some(pose);
        self.counts.tracked += 1;
        Outcome::Tracked {
            pose: cam,
            y_v: altitude_of(&self.cam, &cam),
            inliers,
            keyframe,
            relocalised,
        }
    }
}

/// y_v of a camera pose in ORB-SLAM's convention (relative to the first
/// camera frame `c0`, in the world): camera i is T_w,c0 · T_c0,ci, and y_v
/// is its body origin's height.
pub fn first_frame_altitude(
    cam: &crate::vision::camera::CameraConfig,
    c0: &crate::vision::camera::CameraPose,
    p: &nalgebra::Isometry3<f64>,
) -> f64 {
    let r = p.rotation.to_rotation_matrix().into_inner();
    let ci = crate::vision::camera::CameraPose {
        r_wc: c0.r_wc * r,
        centre: c0.r_wc * p.translation.vector + c0.centre,
    };
    altitude_of(cam, &ci)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::pcg;
    use crate::vision::{
        depth,
        render::{self, TextureConfig, TextureKind},
    };

    fn frame(cam: &CameraConfig, tex: &TextureConfig, z: f64) -> Vec<u8> {
        let mut f = vec![0u8; (cam.width * cam.height) as usize];
        let pose = CameraPose::of_vehicle(cam, Vector3::new(0.0, 0.0, z));
        render::render(cam, &pose, tex, &mut f);
        f
    }

    fn depth_at(cam: &CameraConfig, z: f64) -> Vec<f32> {
        let pose = CameraPose::of_vehicle(cam, Vector3::new(0.0, 0.0, z));
        let mut d = vec![0f32; (cam.width * cam.height) as usize];
        depth::fill_f32(cam, &pose, pose.height(), &mut d);
        d
    }

    /// The default camera and ground, and an odometry of generator stream
    /// `seed` that started its map at height `z`.
    fn started_at(seed: u64, z: f64) -> (CameraConfig, TextureConfig, Odometry) {
        let cam = CameraConfig::default();
        let tex = TextureConfig::default();
        let mut odo = Odometry::new(&cam, &TrackedConfig::default(), pcg(seed, 203));
        assert!(odo.initialise(&frame(&cam, &tex, z), &depth_at(&cam, z), z));
        (cam, tex, odo)
    }

    #[test]
    fn a_descent_is_tracked_to_the_millimetre_through_keyframes() {
        let (cam, tex, mut odo) = started_at(1, 1.0);
        let mut sq = 0.0;
        let n = 90;
        for k in 1..=n {
            // 1.0 m to 0.46 m at 0.4 m/s, 15 frames a second
            let z = 1.0 - 0.006 * k as f64;
            match odo.step(&frame(&cam, &tex, z), false) {
                Outcome::Tracked { y_v, .. } => sq += (y_v - z) * (y_v - z),
                o => panic!("frame {k} at {z} m: {o:?}"),
            }
        }
        let rmse = (sq / n as f64).sqrt();
        assert!(rmse < 1e-3, "rmse {rmse} m");
        assert!(odo.counts.keyframes >= 2, "{:?}", odo.counts);
    }

    #[test]
    fn a_textureless_ground_is_never_initialised_and_gives_no_height() {
        let cam = CameraConfig::default();
        let tex = TextureConfig {
            kind: TextureKind::Flat,
            ..Default::default()
        };
        let mut odo = Odometry::new(&cam, &TrackedConfig::default(), pcg(1, 203));
        let f = frame(&cam, &tex, 1.0);
        assert!(!odo.initialise(&f, &depth_at(&cam, 1.0), 1.0));
        assert_eq!(odo.step(&f, false), Outcome::Uninitialised);
    }

    #[test]
    fn a_loss_on_demand_relocalises_against_the_keyframe() {
        let (cam, tex, mut odo) = started_at(2, 0.8);
        assert!(matches!(
            odo.step(&frame(&cam, &tex, 0.79), false),
            Outcome::Tracked { .. }
        ));
        assert_eq!(odo.step(&frame(&cam, &tex, 0.78), true), Outcome::Lost);
        assert_eq!(odo.state(), TrackState::Lost);
        match odo.step(&frame(&cam, &tex, 0.775), false) {
            Outcome::Tracked {
                y_v, relocalised, ..
            } => {
                assert!(relocalised);
                assert!((y_v - 0.775).abs() < 1e-3, "{y_v}");
            }
            o => panic!("{o:?}"),
        }
        assert_eq!(odo.counts.relocalisations, 1);
        assert_eq!(odo.counts.losses, 1);
    }
}
