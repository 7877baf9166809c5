//! The control samples: each a `#[repr(C)]` plain-data struct with a
//! [`Header`] first, small enough to be checked whole (its checksum covers
//! every byte), with the flags and codes its fields take.

use crate::sample::Sample;
use crate::Header;
use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

/// Plant state at t_k, published by `plant`: [z, v, thrust T, x_f].
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
#[repr(C)]
#[type_name("hoverguard::PlantTruth")]
pub struct PlantTruth {
    pub header: Header,
    pub z: f64,
    pub v: f64,
    pub thrust: f64,
    /// The v_ref low-pass state x_f, owned by the plant.
    pub x_f: f64,
    /// What reached the actuators at this tick's step: 0 the command as
    /// sent, 1 the hover, by the command guard, 2 the hover, the controller
    /// being down.
    pub command: u64,
}
sample!(PlantTruth, "truth", [z, v, thrust, x_f]);

/// Altimeter reading of tick k, published by `sensors` every tick, with the
/// held shared sample (y_r, dy_r, y_i) of the last 0.2 s share.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
#[repr(C)]
#[type_name("hoverguard::AltimeterSample")]
pub struct AltimeterSample {
    pub header: Header,
    /// Range reading y = z + δ for the inner loop.
    pub y_range: f64,
    /// [y_r, dy_r, y_i] of the shared sample.
    pub shared: [f64; 3],
    pub shared_tick: u64,
    /// Injected fault δ (known only in simulation; for logs and scoring).
    pub delta: f64,
    pub range_valid: u8,
    pub fault_active: u8,
    /// Which readings are not finite (a sensor fault, `SENSOR_*` bits): data
    /// for the consumers to reject, not a transport error.
    pub flags: u8,
    #[cfg_attr(feature = "serde", serde(skip))]
    pub _pad: [u8; 5],
}

/// `flags` bit: `y_range` is not finite.
pub const SENSOR_RANGE_NONFINITE: u8 = 1;
/// `flags` bit: a value of the shared sample is not finite.
pub const SENSOR_SHARED_NONFINITE: u8 = 2;
/// `flags` bit: `y_range` is at the sensor's maximum range: no echo.
pub const SENSOR_RANGE_NO_ECHO: u8 = 4;
/// `flags` bit: the shared y_r is at the sensor's maximum range.
pub const SENSOR_SHARED_NO_ECHO: u8 = 8;
/// The bits of a range reading its consumers reject.
pub const SENSOR_RANGE_REJECT: u8 = SENSOR_RANGE_NONFINITE | SENSOR_RANGE_NO_ECHO;
/// The bits of a shared sample its consumers reject.
pub const SENSOR_SHARED_REJECT: u8 = SENSOR_SHARED_NONFINITE | SENSOR_SHARED_NO_ECHO;

impl Sample for AltimeterSample {
    const NAME: &'static str = "altimeter";
    header_field!();
    /// A non-finite reading must be flagged; an unflagged one is a fault of
    /// the producer and refused.
    fn validate(&self) -> Result<(), &'static str> {
        if !self.delta.is_finite() {
            return Err("delta");
        }
        if !self.y_range.is_finite() && self.flags & SENSOR_RANGE_NONFINITE == 0 {
            return Err("y_range");
        }
        if !self.shared.iter().all(|x| x.is_finite()) && self.flags & SENSOR_SHARED_NONFINITE == 0 {
            return Err("shared");
        }
        Ok(())
    }
}

/// IMU velocity y_i of tick k.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
#[repr(C)]
#[type_name("hoverguard::ImuSample")]
pub struct ImuSample {
    pub header: Header,
    pub y_i: f64,
    /// `SENSOR_RANGE_NONFINITE` when y_i is not finite (a sensor fault).
    pub flags: u8,
    #[cfg_attr(feature = "serde", serde(skip))]
    pub _pad: [u8; 7],
}

impl Sample for ImuSample {
    const NAME: &'static str = "imu";
    header_field!();
    fn validate(&self) -> Result<(), &'static str> {
        if !self.y_i.is_finite() && self.flags & SENSOR_RANGE_NONFINITE == 0 {
            return Err("y_i");
        }
        Ok(())
    }
}

/// Latest SLAM pose as of tick k, published by `slam_bridge` every tick;
/// `frame` counts camera frames (15 Hz in bebop-hover).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
#[repr(C)]
#[type_name("hoverguard::VisionPose")]
pub struct VisionPose {
    pub header: Header,
    pub y_v: f64,
    pub capture_tick: u64,
    pub frame: u64,
    /// `TRACKING_LOST`, `TRACKING_OK` or `TRACKING_UNINITIALISED`.
    pub tracking: u8,
    #[cfg_attr(feature = "serde", serde(skip))]
    pub _pad: [u8; 7],
}
sample!(VisionPose, "pose", [y_v], key frame);

/// `VisionPose::tracking`: lost; y_v is the last tracked value.
pub const TRACKING_LOST: u8 = 0;
/// `VisionPose::tracking`: y_v is of `capture_tick`'s frame.
pub const TRACKING_OK: u8 = 1;
/// `VisionPose::tracking`: vision waits for a height judged fault-free to
/// start its map; y_v means nothing, and consumers fly on the altimeter.
pub const TRACKING_UNINITIALISED: u8 = 2;

/// Output of eqs. 14–16 at an outer tick, published by `fault_detection`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
#[repr(C)]
#[type_name("hoverguard::FaultStatus")]
pub struct FaultStatusSample {
    pub header: Header,
    pub r1: f64,
    pub r2: f64,
    pub j_eval: f64,
    /// The threshold J_th in force (the scenario's, or a ground station's):
    /// `fault` is j_eval > j_th (eq. 16) or a rejected sample.
    pub j_th: f64,
    pub fault: u8,
    /// This evaluation rejected a non-finite altimeter sample and raised the
    /// alarm on it (the residual used the last good one).
    pub rejected: u8,
    #[cfg_attr(feature = "serde", serde(skip))]
    pub _pad: [u8; 6],
}
sample!(FaultStatusSample, "fault_status", [r1, r2, j_eval, j_th]);

/// Outer-law output at an outer tick, published by `ftc_control`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
#[repr(C)]
#[type_name("hoverguard::VelocityReference")]
pub struct VelocityReference {
    pub header: Header,
    pub v_ref: f64,
    pub u_pd: f64,
    pub e: f64,
    pub sliding_surface: f64,
    /// The height reference in force [m]: the scenario's, or the last
    /// setpoint a ground station sent.
    pub z_ref: f64,
    /// 0 nominal, 1 FTC1, 2 FTC2, 3 stopped, 4 altimeter hold.
    pub mode: u8,
    /// Degraded inputs, by bit: 1 the detector is down (PD), 2 the vision
    /// service is down (command held), 4 altitude on the altimeter.
    pub degraded: u8,
    #[cfg_attr(feature = "serde", serde(skip))]
    pub _pad: [u8; 6],
}
sample!(
    VelocityReference,
    "v_ref",
    [v_ref, u_pd, e, sliding_surface, z_ref]
);

/// A command from outside the flight (a ground station, through the
/// `mavlink` service), published once; each consumer reads them without
/// blocking and applies its own at its next release.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
#[repr(C)]
#[type_name("hoverguard::Command")]
pub struct CommandSample {
    pub header: Header,
    /// One of the `COMMAND_*` codes.
    pub kind: u32,
    /// The sensor of a fault command (`COMMAND_TARGET_*`), or the law
    /// (0 PD, 1 FTC1, 2 FTC2) of [`COMMAND_SET_LAW`].
    pub target: u32,
    /// A fault command's `FAULT_*` type.
    pub fault: u32,
    #[cfg_attr(feature = "serde", serde(skip))]
    pub _pad: u32,
    /// z_ref [m], J_th, or a fault's value (an offset, a mean time).
    pub value: f64,
    pub value2: f64,
}
sample!(CommandSample, "commands", [value, value2]);

/// z_ref = `value` (SET_POSITION_TARGET_LOCAL_NED).
pub const COMMAND_SET_Z_REF: u32 = 1;
/// The outer law = `target` (DO_SET_MODE).
pub const COMMAND_SET_LAW: u32 = 2;
/// The detector's threshold J_th = `value` (PARAM_SET).
pub const COMMAND_SET_J_TH: u32 = 3;
/// A fault of type `fault` on sensor `target` (MAV_CMD_INJECT_FAILURE).
pub const COMMAND_FAULT: u32 = 4;
/// Clears the faults of sensor `target` (failure type OK).
pub const COMMAND_CLEAR_FAULT: u32 = 5;
/// Sensors a fault command names.
pub const COMMAND_TARGET_ALTIMETER: u32 = 1;
pub const COMMAND_TARGET_IMU: u32 = 2;
pub const COMMAND_TARGET_VISION: u32 = 4;
/// Fault types of [`COMMAND_FAULT`]: no new reading, the reading held,
/// NaN, an offset of `value`, off and on with mean times `value` (on) and
/// `value2` (off).
pub const FAULT_OFF: u32 = 1;
pub const FAULT_STUCK: u32 = 2;
pub const FAULT_GARBAGE: u32 = 3;
pub const FAULT_WRONG: u32 = 4;
pub const FAULT_INTERMITTENT: u32 = 7;

/// Inner-loop output of tick k, published by `ftc_control` for `plant`; it
/// carries the v_ref in force so the plant can integrate its low-pass.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
#[repr(C)]
#[type_name("hoverguard::ThrustCommand")]
pub struct ThrustCommand {
    pub header: Header,
    pub u_z: f64,
    pub u_v: f64,
    pub v_ref: f64,
    /// 1 when the sensors are down and the thrust is held.
    pub degraded: u64,
    /// The controller's recent thrust, u_z's mean over about
    /// `degraded.controller_down_s`: what the plant applies while this
    /// command is the last one it has.
    pub u_hold: f64,
}
sample!(ThrustCommand, "thrust", [u_z, u_v, v_ref, u_hold]);

/// Progress of one periodic loop, every 50 ms and while it waits: the
/// launcher's heartbeat of each node.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
#[repr(C)]
#[type_name("hoverguard::LoopStats")]
pub struct LoopStats {
    pub header: Header,
    pub jobs: u64,
    pub deadline_misses: u64,
    pub max_lateness_ns: u64,
    /// The tick of its last release (a heartbeat repeats it while it waits).
    pub last_tick: u64,
    /// 1 while it waits on an input, 0 while it runs its releases.
    pub waiting: u64,
    /// Wake-up lateness p50 and p99, and exec p99, over the loop's life so
    /// far (brought up to date every few beats): what `runtime top` shows.
    pub lateness_p50_ns: u64,
    pub lateness_p99_ns: u64,
    pub exec_p99_ns: u64,
    /// Loop name, NUL-padded.
    #[cfg_attr(feature = "serde", serde(serialize_with = "name_text"))]
    pub name: [u8; 24],
}
sample!(LoopStats, "loop_stats", []);

/// A NUL-padded name as its text, in a sample's JSON.
#[cfg(feature = "serde")]
fn name_text<S: serde::Serializer>(n: &[u8; 24], s: S) -> Result<S::Ok, S::Error> {
    let end = n.iter().position(|&b| b == 0).unwrap_or(n.len());
    s.serialize_str(&String::from_utf8_lossy(&n[..end]))
}

impl LoopStats {
    pub fn set_name(&mut self, s: &str) {
        self.name = [0; 24];
        for (d, b) in self.name.iter_mut().zip(s.bytes()) {
            *d = b;
        }
    }
    pub fn name_str(&self) -> &str {
        let n = self
            .name
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(self.name.len());
        core::str::from_utf8(&self.name[..n]).unwrap_or("?")
    }
}
