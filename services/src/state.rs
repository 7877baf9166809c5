//! The nodes' snapshots: each a fixed-size plain sample of a node's whole
//! state, so that it can be turned into bytes, kept, and restored into a
//! fresh node (a restarted process) to continue the flight bit for bit.
//! Configuration is not state: a node is rebuilt from its scenario first.

use crate::fault_detection::AlarmEpisode;
use crate::faults::FaultModel;
use crate::faults::{DrawState, MAX_FAULTS};
use crate::nodes::{DetectorNode, InnerNode, OuterNode, SlamNode, TrackedSlamNode};
use crate::plant::PlantState;
use crate::rng::Pcg64;
use crate::sensors::{SensorState, Sensors, SharedAltimeter};
use crate::slam::Pose;
use bytemuck::{Pod, Zeroable};
use std::collections::VecDeque;

/// Most ticks of SLAM latency a snapshot holds (`slam.latency_s` ≤ 63 ticks).
pub const MAX_SLAM_LATENCY_TICKS: usize = 63;

#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct PlantNodeState {
    pub z: f64,
    pub v: f64,
    pub thrust: f64,
    pub x_f: f64,
}

impl PlantNodeState {
    pub fn of(s: &PlantState) -> Self {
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

/// A shared altimeter sample, with a presence flag where it is optional.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct SharedState {
    pub present: u64,
    pub tick: u64,
    pub y_r: f64,
    pub dy_r: f64,
    pub y_i: f64,
}

impl SharedState {
    fn of(s: Option<&SharedAltimeter>) -> Self {
        s.map_or(Self::default(), |s| Self {
            present: 1,
            tick: s.tick,
            y_r: s.y_r,
            dy_r: s.dy_r,
            y_i: s.y_i,
        })
    }

    fn get(&self) -> Option<SharedAltimeter> {
        (self.present != 0).then_some(SharedAltimeter {
            y_r: self.y_r,
            dy_r: self.dy_r,
            y_i: self.y_i,
            tick: self.tick,
        })
    }
}

#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct SensorsState {
    /// Noise generator of range and IMU.
    pub rng: [u64; 4],
    pub last_range: f64,
    pub last_y_i: f64,
    pub y_r_prev: f64,
    /// The sensor's last shared sample (eq. 13's derivative memory).
    pub last_shared: SharedState,
    /// The shared sample the node publishes until the next share.
    pub held: SharedState,
    /// Each fault's random draw, by fault index (MAX_FAULTS).
    pub draws: [DrawState; MAX_FAULTS],
}

impl SensorsState {
    pub fn of(s: &Sensors, held: &SharedAltimeter) -> Self {
        let st: SensorState = s.state();
        Self {
            rng: st.rng.words(),
            last_range: st.last_range,
            last_y_i: st.last_y_i,
            y_r_prev: st.y_r_prev,
            last_shared: SharedState::of(st.last_shared.as_ref()),
            held: SharedState::of(Some(held)),
            draws: s.faults.draws(),
        }
    }

    /// Restores the sensors and returns the held shared sample.
    pub fn restore_into(&self, s: &mut Sensors) -> SharedAltimeter {
        s.set_state(SensorState {
            rng: Pcg64::from_words(self.rng),
            last_range: self.last_range,
            last_y_i: self.last_y_i,
            y_r_prev: self.y_r_prev,
            last_shared: self.last_shared.get(),
        });
        s.faults.set_draws(&self.draws);
        self.held.get().unwrap_or_default()
    }
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct SlamState {
    pub rng: [u64; 4],
    pub next_frame_ns: u64,
    pub y_v: f64,
    pub capture_tick: u64,
    pub frame: u64,
    pub tracking: u64,
    /// Entries of the latency queue in use, oldest first.
    pub queued: u64,
    /// (z, v) of each queued tick.
    pub history: [[f64; 2]; MAX_SLAM_LATENCY_TICKS + 1],
    /// The vision faults' draws, by fault index.
    pub draws: [DrawState; MAX_FAULTS],
}

impl Default for SlamState {
    fn default() -> Self {
        Self::zeroed()
    }
}

impl SlamState {
    pub fn of(n: &SlamNode) -> Self {
        Self::of_parts(&n.slam, &n.faults)
    }

    pub fn restore_into(&self, n: &mut SlamNode) {
        self.restore_parts(&mut n.slam, &mut n.faults);
    }

    pub(crate) fn of_parts(s: &crate::slam::Slam, faults: &FaultModel) -> Self {
        let mut st = Self {
            rng: s.rng.words(),
            next_frame_ns: s.next_frame_ns,
            y_v: s.pose.y_v,
            capture_tick: s.pose.capture_tick,
            frame: s.pose.frame,
            tracking: s.pose.tracking as u64,
            queued: s.history.len() as u64,
            draws: faults.draws(),
            ..Self::zeroed()
        };
        for (o, (z, v)) in st.history.iter_mut().zip(&s.history) {
            *o = [*z, *v];
        }
        st
    }

    /// The published pose of a source that keeps its own (tracked, replay).
    pub(crate) fn set_pose(&mut self, p: &hoverguard_schemas::VisionPose) {
        self.y_v = p.y_v;
        self.capture_tick = p.capture_tick;
        self.frame = p.frame;
        self.tracking = p.tracking as u64;
    }

    pub(crate) fn pose(&self) -> hoverguard_schemas::VisionPose {
        hoverguard_schemas::VisionPose {
            y_v: self.y_v,
            capture_tick: self.capture_tick,
            frame: self.frame,
            tracking: self.tracking as u8,
            ..Default::default()
        }
    }

    pub(crate) fn restore_parts(&self, s: &mut crate::slam::Slam, faults: &mut FaultModel) {
        faults.set_draws(&self.draws);
        s.rng = Pcg64::from_words(self.rng);
        s.next_frame_ns = self.next_frame_ns;
        s.pose = Pose {
            y_v: self.y_v,
            capture_tick: self.capture_tick,
            frame: self.frame,
            tracking: self.tracking != 0,
        };
        let n = (self.queued as usize).min(self.history.len());
        s.history = self.history[..n]
            .iter()
            .map(|h| (h[0], h[1]))
            .collect::<VecDeque<_>>();
    }
}

/// The camera's fault draws and frame count.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct CameraState {
    pub draws: [DrawState; MAX_FAULTS],
    pub frames: u64,
}

impl Default for CameraState {
    fn default() -> Self {
        Self::zeroed()
    }
}

impl CameraState {
    pub fn of(n: &crate::nodes::CameraNode) -> Self {
        Self {
            draws: n.faults.draws(),
            frames: n.frames,
        }
    }

    pub fn restore_into(&self, n: &mut crate::nodes::CameraNode) {
        n.faults.set_draws(&self.draws);
        n.frames = self.frames;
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

impl Default for TrackedSlamState {
    fn default() -> Self {
        Self::zeroed()
    }
}

impl TrackedSlamState {
    pub fn of(n: &TrackedSlamNode) -> Self {
        Self {
            y_v: n.pose.y_v,
            capture_tick: n.pose.capture_tick,
            frame: n.pose.frame,
            tracking: n.pose.tracking as u64,
            initialised: n.initialised as u64,
            reinits: n.reinits,
        }
    }

    pub fn restore_into(&self, n: &mut TrackedSlamNode) {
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

/// The judge of the first height as plain fields: (ok_since + 1 or 0,
/// readings kept, the readings).
type JudgeFields = (u64, u64, [[f64; 2]; crate::slam::MAX_JUDGED]);

fn judge_fields(j: &crate::slam::InitJudge) -> JudgeFields {
    let mut ranges = [[0.0; 2]; crate::slam::MAX_JUDGED];
    for (o, &(t, y)) in ranges.iter_mut().zip(&j.ranges) {
        *o = [t as f64, y];
    }
    (
        j.ok_since.map_or(0, |t| t + 1),
        j.ranges.len() as u64,
        ranges,
    )
}

fn restore_judge(j: &mut crate::slam::InitJudge, (ok_since, queued, ranges): JudgeFields) {
    j.ok_since = ok_since.checked_sub(1);
    let k = (queued as usize).min(ranges.len());
    j.ranges = ranges[..k].iter().map(|r| (r[0] as u64, r[1])).collect();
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

impl Default for DepthState {
    fn default() -> Self {
        Self::zeroed()
    }
}

impl DepthState {
    pub fn of(n: &crate::nodes::DepthNode) -> Self {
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

    pub fn restore_into(&self, n: &mut crate::nodes::DepthNode) {
        restore_judge(&mut n.judge, (self.ok_since, self.queued, self.ranges));
        n.height = (self.judged != 0).then_some(self.height_m);
        n.reinits = self.reinits;
    }
}

/// Poses an `external` snapshot holds ahead of the flight's time.
pub const MAX_EXTERNAL_HELD: usize = 32;

/// The `external` source's pose, the pose in use and the first poses held
/// ahead (a SLAM that sent a whole file at once); a restart binds the
/// address again and takes new datagrams from then on.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct ExternalSlamState {
    pub y_v: f64,
    pub capture_tick: u64,
    pub frame: u64,
    pub tracking: u64,
    /// 1 + the state of the pose in use (0: none yet), and its time [s].
    pub used: u64,
    pub used_t: f64,
    pub held: u64,
    /// (t, y_v, tracking) of each pose held, oldest first.
    pub ahead: [[f64; 3]; MAX_EXTERNAL_HELD],
    pub draws: [DrawState; MAX_FAULTS],
}

impl Default for ExternalSlamState {
    fn default() -> Self {
        Self::zeroed()
    }
}

impl ExternalSlamState {
    pub fn of(n: &crate::nodes::ExternalSlamNode) -> Self {
        let mut st = Self {
            y_v: n.pose.y_v,
            capture_tick: n.pose.capture_tick,
            frame: n.pose.frame,
            tracking: n.pose.tracking as u64,
            used: n.used.map_or(0, |(_, s)| 1 + s as u64),
            used_t: n.used.map_or(0.0, |(t, _)| t),
            draws: n.faults.draws(),
            ..Self::zeroed()
        };
        for (o, r) in st.ahead.iter_mut().zip(n.poses.held()) {
            *o = [r.t, r.y_v, r.tracking as f64];
            st.held += 1;
        }
        st
    }

    pub fn restore_into(&self, n: &mut crate::nodes::ExternalSlamNode) {
        n.pose.y_v = self.y_v;
        n.pose.capture_tick = self.capture_tick;
        n.pose.frame = self.frame;
        n.pose.tracking = self.tracking as u8;
        n.used = self.used.checked_sub(1).map(|s| (self.used_t, s as u8));
        n.faults.set_draws(&self.draws);
        n.poses.clear();
        let k = (self.held as usize).min(MAX_EXTERNAL_HELD);
        for a in &self.ahead[..k] {
            n.poses.hold(crate::vision::external::Record {
                t: a[0],
                y_v: a[1],
                tracking: a[2] as u8,
            });
        }
    }
}

/// The detector is memoryless but for its open alarm episode and the last
/// good shared sample; closed episodes are in its outputs (the fault flag)
/// and in reports.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct DetectorState {
    pub open: u64,
    pub first: u64,
    pub last: u64,
    pub last_good: [f64; 3],
    pub rejected: u64,
    pub has_rejected_tick: u64,
    pub rejected_tick: u64,
}

impl DetectorState {
    pub fn of(n: &DetectorNode) -> Self {
        let (open, first, last) = n
            .det
            .episodes
            .open
            .map_or((0, 0, 0), |e| (1, e.first, e.last));
        Self {
            open,
            first,
            last,
            last_good: n.last_good,
            rejected: n.rejected,
            has_rejected_tick: n.rejected_tick.is_some() as u64,
            rejected_tick: n.rejected_tick.unwrap_or(0),
        }
    }

    pub fn restore_into(&self, n: &mut DetectorNode) {
        n.det.episodes = Default::default();
        n.det.episodes.open = (self.open != 0).then_some(AlarmEpisode {
            first: self.first,
            last: self.last,
        });
        n.last_good = self.last_good;
        n.rejected = self.rejected;
        n.rejected_tick = (self.has_rejected_tick != 0).then_some(self.rejected_tick);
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
}

impl OuterState {
    pub fn of(n: &OuterNode) -> Self {
        let l = &n.law;
        Self {
            has_last: l.last_tick.is_some() as u64,
            last_tick: l.last_tick.unwrap_or(0),
            e_prev: l.e_prev,
            e_prev_smc: l.e_prev_smc,
            last_good: n.last_good,
        }
    }

    pub fn restore_into(&self, n: &mut OuterNode) {
        let l = &mut n.law;
        l.last_tick = (self.has_last != 0).then_some(self.last_tick);
        l.e_prev = self.e_prev;
        l.e_prev_smc = self.e_prev_smc;
        n.last_good = self.last_good;
    }
}

#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct InnerState {
    pub y_prev: f64,
    pub integral: f64,
    pub rejected: u64,
    pub gap: u64,
}

impl InnerState {
    pub fn of(n: &InnerNode) -> Self {
        Self {
            y_prev: n.pi.y_prev,
            integral: n.pi.integral,
            rejected: n.rejected,
            gap: n.gap,
        }
    }

    pub fn restore_into(&self, n: &mut InnerNode) {
        n.pi.y_prev = self.y_prev;
        n.pi.integral = self.integral;
        n.rejected = self.rejected;
        n.gap = self.gap;
    }
}
