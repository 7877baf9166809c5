//! The vision source's settings, and the emulated metric monocular SLAM
//! (Section 3.3): y_v = z (eq. 13) plus noise, latency, frame-rate jitter and
//! tracking loss near the ground or at speed (Section 4.3). The `tracked`
//! source (`vision::odometry`) shares its frame timing and latency.

use crate::rng::pcg;
use crate::rng::Pcg64;
use rand_core::RngCore;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlamConfig {
    /// Nominal pose rate [Hz].
    pub rate_hz: f64,
    /// Each frame interval is nominal·(1 + u), u uniform in ±rate_jitter.
    pub rate_jitter: f64,
    /// Gaussian noise on y_v [m]; 0 = none.
    pub noise_std: f64,
    /// Age of the image behind each pose [s].
    pub latency_s: f64,
    /// Tracking is lost while the camera is below this height [m].
    pub lost_below_z: f64,
    /// Tracking is lost while |ż| exceeds this speed [m/s].
    pub lost_above_speed: f64,
    /// Where y_v comes from.
    #[serde(default)]
    pub source: SlamSource,
    /// The camera of the `tracked` source.
    #[serde(default)]
    pub camera: crate::vision::camera::CameraConfig,
    /// The ground it sees.
    #[serde(default)]
    pub texture: crate::vision::render::TextureConfig,
    #[serde(default)]
    pub tracked: crate::vision::odometry::TrackedConfig,
    /// When the height behind the first depth image is judged fault-free.
    #[serde(default)]
    pub init: VisionInitConfig,
    /// The `replay` source's TUM trajectory: camera poses relative to the
    /// first camera frame (ORB-SLAM's `CameraTrajectory.txt`), timestamps in
    /// flight seconds.
    #[serde(default)]
    pub replay_file: String,
    /// The vehicle's altitude at the first pose of a `replay` or
    /// `external` trajectory [m] (the height its SLAM was initialised at).
    #[serde(default)]
    pub replay_height_m: f64,
    /// Where the `external` source listens for pose lines: a loopback UDP
    /// address.
    #[serde(default = "default_external_listen")]
    pub external_listen: String,
    /// The `external` source reports tracking lost when its newest pose is
    /// older than this [s]: a SLAM that stopped sending is not a height.
    #[serde(default = "default_external_timeout")]
    pub external_timeout_s: f64,
    /// With `external`: the camera's frames and eq. 12's depth too
    /// (`bulk/frame`, `bulk/depth`), for a real SLAM to consume.
    #[serde(default)]
    pub external_frames: bool,
}

fn default_external_listen() -> String {
    "127.0.0.1:14660".into()
}

fn default_external_timeout() -> f64 {
    0.5
}

/// `slam.source`: where the pose comes from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SlamSource {
    /// The truth plus noise, latency, jitter and tracking loss.
    #[default]
    Emulated,
    /// Rendered frames tracked from pixels (`vision::odometry`).
    Tracked,
    /// A real SLAM's recorded trajectory (`slam.replay_file`), at the
    /// emulated source's frame timing.
    Replay,
    /// A real SLAM running beside the flight: its poses as UDP lines on
    /// loopback (`slam.external_listen`, `vision::external`). Only in
    /// `runtime launch`: the lockstep run has no outside.
    External,
}

/// The height of the first synthetic depth image must be fault-free
/// (Section 3.3), and vision cannot judge it, since r1 needs a y_v: it is
/// judged on r2 (the altimeter's rate against the IMU) and on the IMU's speed,
/// both small for `hold_s` on end.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VisionInitConfig {
    /// How long both must hold [s].
    pub hold_s: f64,
    /// |r2| = |dy_r − y_i| at most [m/s].
    pub r2_max: f64,
    /// |y_i| at most [m/s].
    pub speed_max: f64,
    /// The height is the range readings' straight-line fit over this long
    /// up to the capture, at the capture [s]: less noise than one reading,
    /// and no lag at a steady speed.
    pub mean_s: f64,
    /// Requests to re-initialise, at these flight times [s]: at its first
    /// frame from then on, the tracked source drops its map and starts a new
    /// one from a height judged again (flying on the altimeter meanwhile).
    pub reinit_s: Vec<f64>,
}

/// Most requests to re-initialise a flight may hold (`slam.init.reinit_s`).
pub const MAX_REINIT_REQUESTS: usize = 16;

impl Default for VisionInitConfig {
    fn default() -> Self {
        Self {
            hold_s: 0.5,
            r2_max: 0.1,
            speed_max: 0.1,
            mean_s: 0.4,
            reinit_s: Vec::new(),
        }
    }
}

impl Default for SlamConfig {
    fn default() -> Self {
        Self {
            rate_hz: 100.0,
            rate_jitter: 0.0,
            noise_std: 0.0,
            latency_s: 0.0,
            lost_below_z: f64::NEG_INFINITY,
            lost_above_speed: f64::INFINITY,
            source: SlamSource::Emulated,
            camera: Default::default(),
            texture: Default::default(),
            tracked: Default::default(),
            init: Default::default(),
            replay_file: String::new(),
            replay_height_m: 0.0,
            external_listen: default_external_listen(),
            external_timeout_s: default_external_timeout(),
            external_frames: false,
        }
    }
}

#[derive(Clone, Copy, Debug)]
pub struct SlamInput {
    pub tick: u64,
    pub z: f64,
    pub v: f64,
    /// Tracking lost on demand (a `tracking_loss` fault); relocalised when it ends.
    pub lost: bool,
}

impl SlamConfig {
    /// `tick_ns` bounds the latency a snapshot holds.
    pub fn validate(
        &self,
        c: &crate::check::Check,
        tick_ns: u64,
    ) -> Result<(), crate::check::ScenarioError> {
        c.pos("rate_hz", self.rate_hz)?;
        if !(0.0..1.0).contains(&self.rate_jitter) {
            return Err(c.bad(
                "rate_jitter",
                format!("must be in [0, 1), got {}", self.rate_jitter),
            ));
        }
        c.finite_nonneg("noise_std", self.noise_std)?;
        c.finite_nonneg("latency_s", self.latency_s)?;
        let ticks = self.latency_ticks(tick_ns) as f64;
        let cap = MAX_SLAM_LATENCY_TICKS;
        if ticks > cap as f64 {
            return Err(c.bad(
                "latency_s",
                format!(
                    "{} s is {ticks} ticks; at most {cap} ticks of latency are held",
                    self.latency_s
                ),
            ));
        }
        self.camera.validate(&c.at("camera"))?;
        self.tracked.validate(&c.at("tracked"))?;
        let t = c.at("texture");
        t.pos("tile_m", self.texture.tile_m)?;
        t.pos("edge_m", self.texture.edge_m)?;
        let i = c.at("init");
        i.finite_nonneg("hold_s", self.init.hold_s)?;
        i.pos("r2_max", self.init.r2_max)?;
        i.pos("speed_max", self.init.speed_max)?;
        i.finite_nonneg("mean_s", self.init.mean_s)?;
        if self.init.reinit_s.len() > MAX_REINIT_REQUESTS {
            return Err(i.bad(
                "reinit_s",
                format!(
                    "{} requests; at most {MAX_REINIT_REQUESTS}",
                    self.init.reinit_s.len()
                ),
            ));
        }
        for (n, t) in self.init.reinit_s.iter().enumerate() {
            if !(t.is_finite() && *t >= 0.0) {
                return Err(i.bad(
                    "reinit_s",
                    format!("request {n} is at {t} s: a flight time, finite and not negative"),
                ));
            }
        }
        if self.source == SlamSource::Replay {
            self.replay(c)?;
        }
        if self.source == SlamSource::External {
            self.external_addr(c)?;
            c.pos("replay_height_m", self.replay_height_m)?;
            c.pos("external_timeout_s", self.external_timeout_s)?;
        }
        let held = ((self.latency_s + self.init.mean_s) * 1e9 / tick_ns as f64).round();
        if held > cap as f64 {
            return Err(i.bad(
                "mean_s",
                format!("latency and mean_s are {held} ticks; at most {cap} are held"),
            ));
        }
        Ok(())
    }
}

impl SlamConfig {
    /// Ticks between a frame's capture and its pose: `latency_s` on the
    /// base tick. One rounding for every source and for `dump-rgbd`.
    pub fn latency_ticks(&self, tick_ns: u64) -> usize {
        (self.latency_s * 1e9 / tick_ns as f64).round().max(0.0) as usize
    }

    /// The camera's frame period, `rate_hz` in integer nanoseconds: the
    /// loop of the `camera` and `tracked` nodes.
    pub fn frame_period_ns(&self) -> u64 {
        (1e9 / self.rate_hz).round() as u64
    }

    /// The `external` source's address: UDP on loopback, a fixed port.
    pub fn external_addr(
        &self,
        c: &crate::check::Check,
    ) -> Result<std::net::SocketAddr, crate::check::ScenarioError> {
        let a: std::net::SocketAddr = self.external_listen.parse().map_err(|e| {
            c.bad(
                "external_listen",
                format!("`{}` is not an address:port ({e})", self.external_listen),
            )
        })?;
        if !a.ip().is_loopback() {
            return Err(c.bad(
                "external_listen",
                format!("{a} is not a loopback address: poses are taken from this machine only"),
            ));
        }
        if a.port() == 0 {
            return Err(c.bad(
                "external_listen",
                "port 0 would be a random port the SLAM cannot know",
            ));
        }
        Ok(a)
    }

    /// The replay's (t, y_v) at each pose: the first camera frame is the
    /// camera of a level vehicle at `replay_height_m`, so camera i is
    /// T_w,c0 · T_c0,ci, and y_v is its body origin's height.
    pub fn replay(
        &self,
        c: &crate::check::Check,
    ) -> Result<Vec<(f64, f64)>, crate::check::ScenarioError> {
        use crate::vision::{camera::CameraPose, tum};
        if self.replay_file.is_empty() {
            return Err(c.bad("replay_file", "source = \"replay\" needs a TUM file"));
        }
        c.pos("replay_height_m", self.replay_height_m)?;
        let text = std::fs::read_to_string(&self.replay_file).map_err(|e| {
            c.bad(
                "replay_file",
                format!("cannot read {}: {e}", self.replay_file),
            )
        })?;
        let poses = tum::parse(&text)
            .map_err(|e| c.bad("replay_file", format!("{}: {e}", self.replay_file)))?;
        if poses.is_empty() {
            return Err(c.bad("replay_file", format!("{} has no pose", self.replay_file)));
        }
        let c0 = CameraPose::of_vehicle(
            &self.camera,
            nalgebra::Vector3::new(0.0, 0.0, self.replay_height_m),
        );
        Ok(poses
            .iter()
            .map(|p| {
                (
                    p.t,
                    crate::vision::odometry::first_frame_altitude(&self.camera, &c0, &p.pose),
                )
            })
            .collect())
    }
}

/// y_v at time `t` [s] from a replay's (t, y_v): linear between the poses
/// around it. `Err(true)` before the first pose (not initialised yet),
/// `Err(false)` after the last (lost).
pub fn replay_at(track: &[(f64, f64)], t: f64) -> Result<f64, bool> {
    const EPS: f64 = 1e-9;
    let (first, last) = (track.first().ok_or(false)?, track.last().ok_or(false)?);
    if t < first.0 - EPS {
        return Err(true);
    }
    if t > last.0 + EPS {
        return Err(false);
    }
    let i = track.partition_point(|p| p.0 < t - EPS);
    let b = track[i.min(track.len() - 1)];
    if (b.0 - t).abs() <= EPS || i == 0 {
        return Ok(b.1);
    }
    let a = track[i - 1];
    Ok(a.1 + (b.1 - a.1) * (t - a.0) / (b.0 - a.0))
}

/// The judgement of `slam.init`: whether the altimeter is fault-free by r2
/// and the IMU's speed, and the height it then gives. It may be stepped at
/// any ticks (every tick in `runtime dump-rgbd`, at each frame in the
/// `tracked` node); its windows are in time. One function for both.
#[derive(Clone, Debug)]
pub struct InitJudge {
    cfg: VisionInitConfig,
    tick_s: f64,
    /// Ticks of readings kept behind the newest: the latency and the fit's window.
    keep: u64,
    /// The first tick of the current run of readings judged fault-free.
    pub(crate) ok_since: Option<u64>,
    /// (tick, range reading) of the readings kept, oldest first.
    pub(crate) ranges: VecDeque<(u64, f64)>,
}

impl InitJudge {
    pub fn new(slam: &SlamConfig, tick_ns: u64) -> Self {
        let latency = slam.latency_ticks(tick_ns) as u64;
        let mut j = Self {
            cfg: slam.init.clone(),
            tick_s: tick_ns as f64 / 1e9,
            keep: 0,
            ok_since: None,
            ranges: VecDeque::new(),
        };
        j.keep = latency + j.fit_ticks();
        j
    }

    /// The readings the fit may use: those less than `mean_s` before the capture.
    fn fit_ticks(&self) -> u64 {
        ((self.cfg.mean_s / self.tick_s).round() as u64).max(1)
    }

    /// Tick `k`'s altimeter: the range reading y, the shared dy_r and y_i,
    /// and whether no reading is flagged invalid.
    pub fn step(&mut self, y: f64, dy_r: f64, y_i: f64, valid: bool, k: u64) {
        let ok = valid && (dy_r - y_i).abs() <= self.cfg.r2_max && y_i.abs() <= self.cfg.speed_max;
        self.ok_since = if ok { self.ok_since.or(Some(k)) } else { None };
        while self
            .ranges
            .front()
            .is_some_and(|&(t, _)| t + self.keep < k || self.ranges.len() >= MAX_JUDGED)
        {
            self.ranges.pop_front();
        }
        self.ranges.push_back((k, y));
    }

    /// The height for a frame captured `age` ticks before tick `now`: the
    /// range readings over `mean_s` up to the capture, fitted by a straight
    /// line in time and read at the capture, when the judgement has held for
    /// `hold_s` by then (and still holds).
    pub fn height(&self, now: u64, age: u64) -> Option<f64> {
        let since = self.ok_since?;
        let hold = (self.cfg.hold_s / self.tick_s).round() as u64;
        let capture = now.checked_sub(age)?;
        if capture < since + hold {
            return None;
        }
        let fit = self.fit_ticks();
        let ys = || {
            self.ranges
                .iter()
                .filter(move |&&(t, _)| t <= capture && t + fit > capture)
        };
        let n = ys().count();
        if n == 0 {
            return None;
        }
        // least squares in x = t − capture, read at x = 0 (the capture)
        let nf = n as f64;
        let xm = ys().map(|&(t, _)| t as f64 - capture as f64).sum::<f64>() / nf;
        let ym = ys().map(|&(_, y)| y).sum::<f64>() / nf;
        let (mut sxy, mut sxx) = (0.0, 0.0);
        for &(t, y) in ys() {
            let dx = t as f64 - capture as f64 - xm;
            sxy += dx * (y - ym);
            sxx += dx * dx;
        }
        let slope = if sxx > 0.0 { sxy / sxx } else { 0.0 };
        Some(ym - slope * xm)
    }
}

/// Most readings an [`InitJudge`] keeps (its snapshot's size).
/// Most ticks of SLAM latency a snapshot holds (`slam.latency_s` ≤ 63 ticks).
pub const MAX_SLAM_LATENCY_TICKS: usize = 63;

pub const MAX_JUDGED: usize = MAX_SLAM_LATENCY_TICKS + 1;

/// A frame's capture: its tick and the truth then.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Capture {
    pub tick: u64,
    pub z: f64,
    pub v: f64,
}

/// A pose estimate as published, with its tracking flag.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose {
    /// y_v [m]; the last tracked value while tracking is lost.
    pub y_v: f64,
    pub tracking: bool,
    /// Tick of the image behind the last tracked y_v.
    pub capture_tick: u64,
    /// Count of frames so far (tracked or not).
    pub frame: u64,
}

/// The capture queue: (z, v) of the last ticks, oldest first, in a ring
/// of fixed size: no allocation, and a mask for the wrap.
#[derive(Clone, Debug)]
pub(crate) struct Queue {
    ring: [(f64, f64); QUEUE_CAP],
    head: usize,
    len: usize,
}

const QUEUE_CAP: usize = (MAX_SLAM_LATENCY_TICKS + 1).next_power_of_two();

impl Queue {
    /// A queue of `items`, oldest first (the newest `QUEUE_CAP` kept).
    pub(crate) fn of(items: impl IntoIterator<Item = (f64, f64)>) -> Self {
        let mut q = Self {
            ring: [(0.0, 0.0); QUEUE_CAP],
            head: 0,
            len: 0,
        };
        for it in items {
            q.push_keeping(it, QUEUE_CAP);
        }
        q
    }

    pub(crate) fn len(&self) -> usize {
        self.len
    }

    #[inline]
    fn front(&self) -> (f64, f64) {
        self.ring[self.head]
    }

    #[inline]
    fn set_front(&mut self, it: (f64, f64)) {
        self.ring[self.head] = it;
        self.len = self.len.max(1);
    }

    /// Appends `it`, dropping the oldest first if `keep` are held.
    #[inline]
    fn push_keeping(&mut self, it: (f64, f64), keep: usize) {
        if self.len >= keep.min(QUEUE_CAP) {
            self.head = (self.head + 1) & (QUEUE_CAP - 1);
            self.len -= 1;
        }
        self.ring[(self.head + self.len) & (QUEUE_CAP - 1)] = it;
        self.len += 1;
    }

    /// The entries, oldest first.
    pub(crate) fn iter(&self) -> impl Iterator<Item = (f64, f64)> + '_ {
        (0..self.len).map(|i| self.ring[(self.head + i) & (QUEUE_CAP - 1)])
    }
}

pub struct Slam {
    cfg: SlamConfig,
    tick_ns: u64,
    period_ns: f64,
    /// The frame interval without jitter, rounded once.
    period_step_ns: u64,
    pub(crate) next_frame_ns: u64,
    /// (z, v) of the last latency_ticks + 1 ticks, oldest first.
    pub(crate) history: Queue,
    pub(crate) latency_ticks: usize,
    pub(crate) rng: Pcg64,
    noise: Option<Normal<f64>>,
    pub(crate) pose: Pose,
}

impl Slam {
    pub fn new(cfg: SlamConfig, tick_ns: u64, seed: u64, z0: f64) -> Self {
        // validated to at most MAX_SLAM_LATENCY_TICKS; held to it regardless
        let latency_ticks = cfg.latency_ticks(tick_ns).min(MAX_SLAM_LATENCY_TICKS);
        let history = Queue::of([(z0, 0.0)]);
        Self {
            period_ns: 1e9 / cfg.rate_hz,
            period_step_ns: (1e9 / cfg.rate_hz).round().max(1.0) as u64,
            noise: (cfg.noise_std > 0.0)
                .then(|| Normal::new(0.0, cfg.noise_std).expect("positive std")),
            cfg,
            tick_ns,
            next_frame_ns: 0,
            history,
            latency_ticks,
            rng: pcg(seed, 202),
            pose: Pose {
                y_v: z0,
                tracking: true,
                capture_tick: 0,
                frame: 0,
            },
        }
    }

    /// Runs every base tick; returns `Some` on ticks that yield a new frame.
    #[inline]
    pub fn step(&mut self, inp: SlamInput) -> Option<Pose> {
        let c = self.capture(&inp)?;
        let tracking =
            !inp.lost && c.z >= self.cfg.lost_below_z && c.v.abs() <= self.cfg.lost_above_speed;
        self.pose.frame += 1;
        self.pose.tracking = tracking;
        if tracking {
            let n = self.noise.as_ref().map_or(0.0, |n| n.sample(&mut self.rng));
            self.pose.y_v = c.z + n;
            self.pose.capture_tick = c.tick;
        }
        Some(self.pose)
    }

    /// The frame timing alone: every base tick, `Some` on a tick whose frame
    /// is ready, with the capture `latency_s` earlier.
    #[inline(always)]
    pub fn capture(&mut self, inp: &SlamInput) -> Option<Capture> {
        // no latency: the one entry is this tick's
        let now = self.latency_ticks == 0;
        if now {
            self.history.set_front((inp.z, inp.v));
        } else {
            self.history
                .push_keeping((inp.z, inp.v), self.latency_ticks + 1);
        }
        let now_ns = inp.tick * self.tick_ns;
        if now_ns < self.next_frame_ns {
            return None;
        }
        self.next_frame_ns += if self.cfg.rate_jitter > 0.0 {
            let u = (self.rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
            let interval = self.period_ns * (1.0 + self.cfg.rate_jitter * (2.0 * u - 1.0));
            interval.round().max(1.0) as u64
        } else {
            self.period_step_ns
        };
        if now {
            return Some(Capture {
                tick: inp.tick,
                z: inp.z,
                v: inp.v,
            });
        }
        let (z, v) = self.history.front();
        Some(Capture {
            tick: inp.tick.saturating_sub((self.history.len() - 1) as u64),
            z,
            v,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The ring keeps what a deque of `keep` would, through many wraps,
    /// and rebuilds from its own entries.
    #[test]
    fn the_capture_queue_is_a_deque_of_fixed_length() {
        for keep in [1, 2, 6, MAX_SLAM_LATENCY_TICKS + 1] {
            let mut q = Queue::of([(1.0, 0.0)]);
            let mut d = VecDeque::from([(1.0, 0.0)]);
            for k in 0..300 {
                let it = (k as f64, -(k as f64));
                q.push_keeping(it, keep);
                if d.len() >= keep {
                    d.pop_front();
                }
                d.push_back(it);
                assert_eq!(
                    q.iter().collect::<Vec<_>>(),
                    Vec::from(d.clone()),
                    "{keep} {k}"
                );
                assert_eq!(q.front(), d[0]);
                let again = Queue::of(q.iter());
                assert_eq!(again.iter().collect::<Vec<_>>(), Vec::from(d.clone()));
            }
        }
    }

    #[test]
    fn noiseless_pose_is_the_height() {
        let mut s = Slam::new(SlamConfig::default(), 10_000_000, 0, 1.0);
        for k in 0..10 {
            let p = s
                .step(SlamInput {
                    tick: k,
                    z: 1.0 - 0.01 * k as f64,
                    v: -1.0,
                    lost: false,
                })
                .unwrap();
            assert_eq!(p.y_v, 1.0 - 0.01 * k as f64);
            assert_eq!(p.capture_tick, k);
        }
    }

    #[test]
    fn latency_rate_and_tracking_loss() {
        let cfg = SlamConfig {
            rate_hz: 15.0,
            rate_jitter: 0.2,
            latency_s: 0.03,
            lost_below_z: 0.3,
            ..Default::default()
        };
        let mut s = Slam::new(cfg, 10_000_000, 5, 1.0);
        let mut frames = Vec::new();
        for k in 0..1500u64 {
            let z = if k < 1000 {
                1.0 - 0.0005 * k as f64
            } else {
                0.2
            };
            if let Some(p) = s.step(SlamInput {
                tick: k,
                z,
                v: 0.0,
                lost: false,
            }) {
                frames.push((k, p));
            }
        }
        // ~15 Hz over 15 s
        assert!(
            (frames.len() as i64 - 225).abs() < 15,
            "{} frames",
            frames.len()
        );
        let (k, p) = frames[20];
        assert_eq!(p.capture_tick, k - 3);
        assert!((p.y_v - (1.0 - 0.0005 * (k - 3) as f64)).abs() < 1e-12);
        let last = frames.last().unwrap().1;
        assert!(!last.tracking, "lost below 0.3 m");
        assert!(last.capture_tick < 1403, "held the last tracked pose");
    }
}
