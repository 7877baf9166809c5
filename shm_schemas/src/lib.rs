//! Sample types and service names exchanged between hoverguard processes.
//!
//! Only plain data lives here, so that every process agrees on the layout:
//! `#[repr(C)]`, `ZeroCopySend`, `[f64; N]` rather than nalgebra types, and a
//! [`Header`] on every sample. Every service name and every iceoryx2 limit
//! is defined in this crate, in [`Stream`] and [`LIMITS`].

use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

mod header;
mod names;
// its macros, textually, for the modules below
#[macro_use]
pub mod sample;
mod bulk;
pub use bulk::*;
pub use header::Header;
pub use names::*;
pub use sample::{checksum, Sample};

/// Bumped on any change of a sample layout or meaning. Compared when a
/// process opens a stream; a mismatch is refused with both versions named.
pub const SCHEMA_VERSION: u32 = 13;

/// Attribute key under which each stream records its schema version.
pub const SCHEMA_ATTRIBUTE: &str = "hoverguard.schema_version";

/// Declares the built-in streams, one entry each: variant, name, sample type.
macro_rules! streams {
    ($($v:ident = $name:literal : $t:ty),* $(,)?) => {
        /// The built-in streams: a publish-subscribe service plus the event
        /// service that wakes its subscribers. A node may also publish a stream
        /// of its own: any [`Sample`] names its stream.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum Stream { $($v),* }

        impl Stream {
            pub const ALL: &'static [Stream] = &[$(Stream::$v),*];

            pub const fn name(self) -> &'static str {
                match self { $(Stream::$v => $name),* }
            }

            /// Publish-subscribe service name of this stream in run `run`.
            pub fn service_name(self, run: &str) -> String {
                service_name(run, self.name())
            }

            /// Event service that pairs with it.
            pub fn event_name(self, run: &str) -> String {
                event_name(run, self.name())
            }
        }

        // each entry's sample type names the entry's stream
        $(const _: () = assert!(same_str(<$t as Sample>::NAME, $name));)*
    };
}

const fn same_str(a: &str, b: &str) -> bool {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    if a.len() != b.len() {
        return false;
    }
    let mut i = 0;
    while i < a.len() {
        if a[i] != b[i] {
            return false;
        }
        i += 1;
    }
    true
}

streams! {
    Truth = "truth": PlantTruth,
    Altimeter = "altimeter": AltimeterSample,
    Imu = "imu": ImuSample,
    Pose = "pose": VisionPose,
    FaultStatus = "fault_status": FaultStatusSample,
    VelocityRef = "v_ref": VelocityReference,
    Thrust = "thrust": ThrustCommand,
    LoopStats = "loop_stats": LoopStats,
    Commands = "commands": CommandSample,
    Frame = "bulk/frame": CameraFrame,
    Depth = "bulk/depth": DepthImage,
}

/// The control streams: each allows exactly one publisher, so that no second
/// process can command the vehicle while the owner lives.
pub const CONTROL_STREAMS: &[Stream] = &[
    Stream::Truth,
    Stream::Altimeter,
    Stream::Imu,
    Stream::Pose,
    Stream::FaultStatus,
    Stream::VelocityRef,
    Stream::Thrust,
    Stream::Commands,
];

/// The iceoryx2 limits of one stream that differ between streams.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StreamLimits {
    pub max_publishers: usize,
    pub max_subscribers: usize,
    /// Largest subscriber buffer any port may ask for.
    pub subscriber_max_buffer: usize,
    /// Samples a late subscriber receives on connection: a replacement of a
    /// restarted node needs the inputs of the ticks it redoes.
    pub history: usize,
    /// Samples a subscriber may hold at once.
    pub max_borrowed: usize,
}

/// Subscriber buffer of the launcher on a state stream.
pub const STATE_BUFFER: usize = 64;

/// The limits of stream `stream`. Control streams take one publisher. A
/// state stream (4 KiB samples) has one publisher, the launcher as its
/// subscriber, a small buffer and a history of one: its data segment is
/// sized by subscribers × buffer, so the common limits would map 32 MiB.
pub fn limits_of(stream: &str) -> StreamLimits {
    if stream == Stream::Frame.name() {
        // as any bulk stream, but a restarted tracker and depth node redo
        // up to two releases from frames they had read, while the camera
        // runs up to two frames past them (the flight waits at the outer
        // loop): the camera keeps the last six for a late subscriber, which
        // buffers them
        StreamLimits {
            max_publishers: 1,
            max_subscribers: 2,
            subscriber_max_buffer: 6,
            history: 6,
            // catching up through them, a consumer holds the frame in
            // force and one ahead while it receives the next
            max_borrowed: 3,
        }
    } else if stream.starts_with(BULK_STATE_PREFIX) {
        // one subscriber, the launcher, and megabyte chunks: as few as work
        StreamLimits {
            max_publishers: 1,
            max_subscribers: 1,
            subscriber_max_buffer: 2,
            history: 0,
            // the one held as current and the one being received
            max_borrowed: 2,
        }
    } else if stream.starts_with(BULK_PREFIX) {
        // a segment holds subscribers × buffer chunks: megabyte chunks stay few
        StreamLimits {
            max_publishers: 1,
            max_subscribers: 2,
            subscriber_max_buffer: 2,
            history: 0,
            // the one in use and the next: each is a chunk of every segment
            max_borrowed: 2,
        }
    } else if stream.starts_with("state/") {
        StreamLimits {
            max_publishers: 1,
            max_subscribers: 2,
            subscriber_max_buffer: STATE_BUFFER,
            history: 1,
            max_borrowed: LIMITS.max_borrowed,
        }
    } else {
        StreamLimits {
            max_publishers: if CONTROL_STREAMS.iter().any(|s| s.name() == stream) {
                1
            } else {
                LIMITS.max_publishers
            },
            max_subscribers: LIMITS.max_subscribers,
            subscriber_max_buffer: LIMITS.subscriber_max_buffer,
            history: LIMITS.history,
            max_borrowed: LIMITS.max_borrowed,
        }
    }
}

/// iceoryx2 limits of every stream. Whoever creates a service first fixes its
/// limits, so every process opens every stream with these.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    pub max_publishers: usize,
    pub max_subscribers: usize,
    pub max_nodes: usize,
    /// Largest subscriber buffer any port may ask for.
    pub subscriber_max_buffer: usize,
    /// Buffer of a control-path subscriber: how many ticks it may fall behind.
    pub control_buffer: usize,
    /// Buffer of the launcher's monitor, which drains every few ticks.
    pub monitor_buffer: usize,
    /// Samples a late subscriber still receives on connection.
    pub history: usize,
    /// Samples a subscriber may hold borrowed at once: the one in use and
    /// one of a later tick, plus one being received.
    pub max_borrowed: usize,
    pub max_listeners: usize,
    pub max_notifiers: usize,
}

pub const LIMITS: Limits = Limits {
    max_publishers: 8,
    max_subscribers: 8,
    max_nodes: 16,
    subscriber_max_buffer: 1024,
    control_buffer: 128,
    monitor_buffer: 1024,
    history: 128,
    max_borrowed: 4,
    max_listeners: 16,
    max_notifiers: 8,
};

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
sample!(PlantTruth, Stream::Truth.name(), [z, v, thrust, x_f]);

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
    const NAME: &'static str = Stream::Altimeter.name();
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
    const NAME: &'static str = Stream::Imu.name();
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
sample!(VisionPose, Stream::Pose.name(), [y_v], key frame);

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
sample!(
    FaultStatusSample,
    Stream::FaultStatus.name(),
    [r1, r2, j_eval, j_th]
);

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
    Stream::VelocityRef.name(),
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
sample!(CommandSample, Stream::Commands.name(), [value, value2]);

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
sample!(
    ThrustCommand,
    Stream::Thrust.name(),
    [u_z, u_v, v_ref, u_hold]
);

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
sample!(LoopStats, Stream::LoopStats.name(), []);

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_checksum_sees_every_bit_but_its_own_field() {
        let mut t = PlantTruth {
            z: 0.5,
            v: -0.1,
            thrust: 4.2,
            command: 1,
            ..Default::default()
        };
        t.header.tick = 7;
        let c = checksum(&t);
        t.header.checksum = 0xdead_beef;
        assert_eq!(checksum(&t), c, "its own field is not covered");
        let n = core::mem::size_of::<PlantTruth>();
        for byte in 0..n {
            if (32..40).contains(&byte) {
                continue; // the checksum field
            }
            for bit in 0..8 {
                let mut f = t;
                bytemuck::bytes_of_mut(&mut f)[byte] ^= 1 << bit;
                assert_ne!(checksum(&f), c, "flip of bit {bit} of byte {byte}");
            }
        }
    }

    #[test]
    fn names_are_distinct_and_scoped_by_run() {
        let mut names: Vec<String> = Stream::ALL.iter().map(|s| s.service_name("r1")).collect();
        names.extend(Stream::ALL.iter().map(|s| s.event_name("r1")));
        let n = names.len();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), n);
        assert_ne!(
            Stream::Truth.service_name("a"),
            Stream::Truth.service_name("b")
        );
    }

    #[test]
    fn non_finite_fields_are_named() {
        let mut s = AltimeterSample::default();
        assert_eq!(s.validate(), Ok(()));
        s.shared[1] = f64::NAN;
        assert_eq!(s.validate(), Err("shared"));
        let t = PlantTruth {
            v: f64::INFINITY,
            ..Default::default()
        };
        assert_eq!(t.validate(), Err("v"));
    }

    #[test]
    fn layouts_are_stable() {
        assert_eq!(core::mem::size_of::<Header>(), 40);
        assert_eq!(core::mem::size_of::<PlantTruth>(), 80);
        assert_eq!(
            core::mem::size_of::<AltimeterSample>(),
            40 + 8 + 24 + 8 + 8 + 8
        );
        let mut l = LoopStats::default();
        l.set_name("inner");
        assert_eq!(l.name_str(), "inner");
    }
}

#[cfg(test)]
mod layout {
    //! The layout of every sample type, pinned to [`SCHEMA_VERSION`]: a change
    //! of any field's offset, size or type, or of a type's size, changes the
    //! fingerprint, and must come with a new schema version.
    use super::*;

    fn type_of<T>(_: &T) -> &'static str {
        core::any::type_name::<T>()
    }

    macro_rules! layout {
        ($t:ty { $($f:ident),* }) => {{
            let v = <$t>::default();
            let mut s = format!("{} {}:", stringify!($t), core::mem::size_of::<$t>());
            $( s += &format!(" {}@{}+{}:{}", stringify!($f), core::mem::offset_of!($t, $f), core::mem::size_of_val(&v.$f), type_of(&v.$f)); )*
            s
        }};
    }

    fn layouts() -> Vec<String> {
        vec![
            layout!(Header {
                tick,
                publish_ns,
                seq,
                schema_version,
                incarnation,
                checksum
            }),
            layout!(PlantTruth {
                header,
                z,
                v,
                thrust,
                x_f,
                command
            }),
            layout!(AltimeterSample {
                header,
                y_range,
                shared,
                shared_tick,
                delta,
                range_valid,
                fault_active,
                flags,
                _pad
            }),
            layout!(ImuSample {
                header,
                y_i,
                flags,
                _pad
            }),
            layout!(VisionPose {
                header,
                y_v,
                capture_tick,
                frame,
                tracking,
                _pad
            }),
            layout!(FaultStatusSample {
                header,
                r1,
                r2,
                j_eval,
                j_th,
                fault,
                rejected,
                _pad
            }),
            layout!(VelocityReference {
                header,
                v_ref,
                u_pd,
                e,
                sliding_surface,
                z_ref,
                mode,
                degraded,
                _pad
            }),
            layout!(CommandSample {
                header,
                kind,
                target,
                fault,
                _pad,
                value,
                value2
            }),
            layout!(ThrustCommand {
                header,
                u_z,
                u_v,
                v_ref,
                degraded
            }),
            layout!(LoopStats {
                header,
                jobs,
                deadline_misses,
                max_lateness_ns,
                last_tick,
                waiting,
                lateness_p50_ns,
                lateness_p99_ns,
                exec_p99_ns,
                name
            }),
            layout!(CameraFrame {
                header,
                capture_tick,
                frame,
                width,
                height,
                unusable,
                _pad,
                pixels
            }),
            layout!(DepthImage {
                header,
                capture_tick,
                frame,
                height_m,
                width,
                height,
                valid,
                _pad,
                depth
            }),
            layout!(NodeSnapshot {
                header,
                resume_tick,
                len,
                _pad,
                state
            }),
            layout!(BulkSnapshot {
                header,
                resume_tick,
                len,
                _pad,
                state
            }),
        ]
    }

    /// FNV-1a over the layout text: stable across builds and platforms of one
    /// pointer width.
    fn fingerprint(text: &str) -> u64 {
        text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
        })
    }

    /// (schema version, fingerprint of its layouts). A layout change adds a
    /// line here and bumps SCHEMA_VERSION.
    const PINNED: &[(u32, u64)] = &[
        (1, 0xef9ca505c73382ea),
        (2, 0x6b93c1b6d259bddd),
        (3, 0xc37dd2120461a2b8),
        (4, 0x5b91e838ffbb759e),
        // 5: the checksum's hash (four word lanes), layouts as in 4
        (5, 0x5b91e838ffbb759e),
        // 6: `VisionPose::tracking` gains 2, no map yet; layouts as in 4
        (6, 0x5b91e838ffbb759e),
        // 7: the camera's frame, `bulk/frame`
        (7, 0xd010b97732ec4526),
        // 8: eq. 12's depth paired with each frame, `bulk/depth`
        (8, 0xc5972abcca7b6eab),
        // 9: a node's snapshot too large for 4 KiB, `bulk/state/<node>`
        (9, 0x822b8383f34d8526),
        // 10: `ThrustCommand::u_hold`, what a plant holding the command applies
        (10, 0xa648f90e777e3e35),
        // 11: `LoopStats` carries lateness p50/p99 and exec p99, for `runtime top`
        (11, 0xef73ba4f860e8598),
        // 12: `VelocityReference::z_ref`, the `commands` stream (`CommandSample`);
        // `Header` in a module of its own, which its path in the text names
        (12, 0x896b0ab367d881ca),
        // 13: `FaultStatusSample::j_th`, the threshold in force (a flight's
        // MCAP plots J_eval against it)
        (13, 0x6ca83f846685e272),
    ];

    #[test]
    fn every_sample_layout_is_pinned_to_the_schema_version() {
        let text = layouts().join("\n");
        let fp = fingerprint(&text);
        let pinned = PINNED
            .iter()
            .find(|(v, _)| *v == SCHEMA_VERSION)
            .map(|p| p.1);
        assert_eq!(
            pinned,
            Some(fp),
            "the sample layouts of SCHEMA_VERSION {SCHEMA_VERSION} changed (fingerprint {fp:#018x}); bump SCHEMA_VERSION and pin the new fingerprint:\n{text}"
        );
    }

    #[test]
    fn the_fingerprint_sees_two_swapped_fields() {
        #[derive(Default)]
        #[repr(C)]
        struct A {
            x: f64,
            y: f64,
        }
        #[derive(Default)]
        #[repr(C)]
        struct B {
            y: f64,
            x: f64,
        }
        let a = layout!(A { x, y }).replace("A ", "T ");
        let b = layout!(B { x, y }).replace("B ", "T ");
        assert_ne!(fingerprint(&a), fingerprint(&b), "{a} / {b}");
    }
}
