//! Sample types and service names exchanged between hoverguard processes.
//!
//! Only plain data lives here, so that every process agrees on the layout:
//! `#[repr(C)]`, `ZeroCopySend`, `[f64; N]` rather than nalgebra types, and a
//! [`Header`] on every sample. Every service name and every iceoryx2 limit
//! is defined in this crate, in [`Stream`] and [`LIMITS`].

mod header;
mod names;
// its macros, textually, for the modules below
#[macro_use]
pub mod sample;
mod bulk;
mod control;
pub mod table;
pub use bulk::*;
pub use control::*;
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
            /// The Rust name of its sample type, as [`table::LAYOUTS`] has it.
            pub const fn sample_type(self) -> &'static str {
                match self { $(Stream::$v => stringify!($t)),* }
            }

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
    use iceoryx2::prelude::ZeroCopySend;

    /// A type as text: its size, each field's offset, size and type.
    fn text(name: &str, size: usize, fields: &[table::Field]) -> String {
        let mut s = format!("{name} {size}:");
        for f in fields {
            s += &format!(" {}@{}+{}:{}", f.name, f.offset, f.size, (f.rust_type)());
        }
        s
    }

    /// The table as text.
    fn layouts() -> Vec<String> {
        (table::LAYOUTS.iter())
            .map(|t| text(t.name, t.size, t.fields))
            .collect()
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
        // MCAP plots J_eval against it). Pinned first as 0x6ca83f846685e272,
        // then re-pinned, layouts unchanged, when the text came from the
        // public table, which names `ThrustCommand::u_hold` (the test's own
        // list had left it out since 10)
        (13, 0xfee0d23ab65827fd),
    ];

    /// Each sample type's iceoryx2 name, as its `ZeroCopySend` gives it,
    /// and the bytes its checksum covers, as its `Sample` does.
    fn named<T: Sample>() -> (&'static str, usize) {
        // SAFETY: a type name is a constant of the type, read only
        let n = unsafe { <T as ZeroCopySend>::type_name() };
        (n, T::CHECKED_BYTES.min(core::mem::size_of::<T>()))
    }

    #[test]
    fn the_table_names_each_type_as_iceoryx2_and_the_checksum_do() {
        let of = |name: &str| table::layout_of(name).unwrap_or_else(|| panic!("no {name}"));
        let t = |l: &table::TypeLayout| (l.type_name.unwrap(), l.checked_bytes);
        assert_eq!(t(of("PlantTruth")), named::<PlantTruth>());
        assert_eq!(t(of("AltimeterSample")), named::<AltimeterSample>());
        assert_eq!(t(of("ImuSample")), named::<ImuSample>());
        assert_eq!(t(of("VisionPose")), named::<VisionPose>());
        assert_eq!(t(of("FaultStatusSample")), named::<FaultStatusSample>());
        assert_eq!(t(of("VelocityReference")), named::<VelocityReference>());
        assert_eq!(t(of("CommandSample")), named::<CommandSample>());
        assert_eq!(t(of("ThrustCommand")), named::<ThrustCommand>());
        assert_eq!(t(of("LoopStats")), named::<LoopStats>());
        assert_eq!(t(of("CameraFrame")), named::<CameraFrame>());
        assert_eq!(t(of("DepthImage")), named::<DepthImage>());
        assert_eq!(t(of("NodeSnapshot")), named::<NodeSnapshot>());
        assert_eq!(t(of("BulkSnapshot")), named::<BulkSnapshot>());
        for s in Stream::ALL {
            assert!(table::layout_of(s.sample_type()).is_some(), "{s:?}");
        }
    }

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
        use core::mem::offset_of;
        let a = text(
            "T",
            16,
            &[
                table::field::<A, _>("x", offset_of!(A, x), |s: &A| &s.x),
                table::field::<A, _>("y", offset_of!(A, y), |s: &A| &s.y),
            ],
        );
        let b = text(
            "T",
            16,
            &[
                table::field::<B, _>("x", offset_of!(B, x), |s: &B| &s.x),
                table::field::<B, _>("y", offset_of!(B, y), |s: &B| &s.y),
            ],
        );
        assert_ne!(fingerprint(&a), fingerprint(&b), "{a} / {b}");
    }
}
