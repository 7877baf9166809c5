//! Every sample's layout as data: its fields in order, each with its C
//! type, array length, offset and size, for nodes in other languages (the
//! generated `hoverguard_schemas.h` and `hoverguard_schemas.py`). Checked
//! against the Rust types at compile time: the offsets are the compiler's,
//! and the fields of each type must cover it byte for byte, so a field left
//! out fails the build.

use crate::bulk::{BulkSnapshot, CameraFrame, DepthImage, NodeSnapshot};
use crate::control::{
    AltimeterSample, CommandSample, FaultStatusSample, ImuSample, LoopStats, PlantTruth,
    ThrustCommand, VelocityReference, VisionPose,
};
use crate::Header;

/// A field's element type as C and Python's ctypes name it.
pub trait CType {
    /// The C type of one element (`double`, `uint64_t`, `hg_header_t`).
    const C: &'static str;
    /// Its ctypes type (`ctypes.c_double`, `Header`).
    const PY: &'static str;
    /// Elements: 0 for a scalar, N for `[T; N]`.
    const LEN: usize = 0;
}

macro_rules! c_types {
    ($($t:ty => $c:literal, $py:literal;)*) => {
        $(impl CType for $t {
            const C: &'static str = $c;
            const PY: &'static str = $py;
        })*
    };
}

c_types! {
    f64 => "double", "ctypes.c_double";
    f32 => "float", "ctypes.c_float";
    u64 => "uint64_t", "ctypes.c_uint64";
    u32 => "uint32_t", "ctypes.c_uint32";
    u8 => "uint8_t", "ctypes.c_uint8";
    Header => "hg_header_t", "Header";
}

impl<T: CType, const N: usize> CType for [T; N] {
    const C: &'static str = T::C;
    const PY: &'static str = T::PY;
    const LEN: usize = N;
}

/// One field of a sample.
#[derive(Debug, Clone, Copy)]
pub struct Field {
    pub name: &'static str,
    pub offset: usize,
    pub size: usize,
    pub c_type: &'static str,
    pub py_type: &'static str,
    /// Elements: 0 for a scalar.
    pub len: usize,
    /// Rust's name of the type (what the layout fingerprint reads).
    pub rust_type: fn() -> &'static str,
}

/// One sample type.
#[derive(Debug, Clone, Copy)]
pub struct TypeLayout {
    /// The Rust name (`PlantTruth`), the Python class's.
    pub name: &'static str,
    /// The C struct's typedef (`hg_plant_truth_t`).
    pub c_name: &'static str,
    /// The iceoryx2 type name every process of a stream must give
    /// (`hoverguard::PlantTruth`); `None` for the header, which is no sample.
    pub type_name: Option<&'static str>,
    pub size: usize,
    pub align: usize,
    /// The bytes its checksum covers, from the start ([`crate::checksum`]):
    /// all of a control sample, the header and a few fields of a bulk one;
    /// 0 for the header.
    pub checked_bytes: usize,
    pub fields: &'static [Field],
}

/// A field of `S` of type `T`, at `offset`; `_get` names its type.
pub const fn field<S, T: CType>(name: &'static str, offset: usize, _get: fn(&S) -> &T) -> Field {
    Field {
        name,
        offset,
        size: core::mem::size_of::<T>(),
        c_type: T::C,
        py_type: T::PY,
        len: T::LEN,
        rust_type: core::any::type_name::<T>,
    }
}

/// Whether `fields` cover a type of `size` bytes, each after the last
/// with no gap: no field left out, none overlapping.
pub const fn covers(fields: &[Field], size: usize) -> bool {
    let mut at = 0;
    let mut i = 0;
    while i < fields.len() {
        if fields[i].offset != at {
            return false;
        }
        at += fields[i].size;
        i += 1;
    }
    at == size
}

macro_rules! layout {
    (Header, $c:literal, [$($f:ident),* $(,)?]) => {
        layout!(@ Header, $c, None, 0, [$($f),*])
    };
    ($t:ident, $c:literal, $tn:literal, [$($f:ident),* $(,)?]) => {
        layout!(@ $t, $c, Some($tn), {
            let (a, b) = (<$t as crate::Sample>::CHECKED_BYTES, core::mem::size_of::<$t>());
            if a < b { a } else { b }
        }, [$($f),*])
    };
    (@ $t:ident, $c:literal, $tn:expr, $checked:expr, [$($f:ident),*]) => {{
        const FIELDS: &[Field] = &[$(field::<$t, _>(
            stringify!($f),
            core::mem::offset_of!($t, $f),
            |s: &$t| &s.$f,
        )),*];
        const _: () = assert!(
            covers(FIELDS, core::mem::size_of::<$t>()),
            concat!(stringify!($t), ": the table's fields do not cover it byte for byte")
        );
        TypeLayout {
            name: stringify!($t),
            c_name: $c,
            type_name: $tn,
            size: core::mem::size_of::<$t>(),
            align: core::mem::align_of::<$t>(),
            checked_bytes: $checked,
            fields: FIELDS,
        }
    }};
}

/// Every sample type, the header first (the generated files define it
/// before the types that hold it).
pub const LAYOUTS: &[TypeLayout] = &[
    layout!(
        Header,
        "hg_header_t",
        [tick, publish_ns, seq, schema_version, incarnation, checksum]
    ),
    layout!(
        PlantTruth,
        "hg_plant_truth_t",
        "hoverguard::PlantTruth",
        [header, z, v, thrust, x_f, command]
    ),
    layout!(
        AltimeterSample,
        "hg_altimeter_sample_t",
        "hoverguard::AltimeterSample",
        [
            header,
            y_range,
            shared,
            shared_tick,
            delta,
            range_valid,
            fault_active,
            flags,
            _pad
        ]
    ),
    layout!(
        ImuSample,
        "hg_imu_sample_t",
        "hoverguard::ImuSample",
        [header, y_i, flags, _pad]
    ),
    layout!(
        VisionPose,
        "hg_vision_pose_t",
        "hoverguard::VisionPose",
        [header, y_v, capture_tick, frame, tracking, _pad]
    ),
    layout!(
        FaultStatusSample,
        "hg_fault_status_t",
        "hoverguard::FaultStatus",
        [header, r1, r2, j_eval, j_th, fault, rejected, _pad]
    ),
    layout!(
        VelocityReference,
        "hg_velocity_reference_t",
        "hoverguard::VelocityReference",
        [
            header,
            v_ref,
            u_pd,
            e,
            sliding_surface,
            z_ref,
            mode,
            degraded,
            _pad
        ]
    ),
    layout!(
        CommandSample,
        "hg_command_t",
        "hoverguard::Command",
        [header, kind, target, fault, _pad, value, value2]
    ),
    layout!(
        ThrustCommand,
        "hg_thrust_command_t",
        "hoverguard::ThrustCommand",
        [header, u_z, u_v, v_ref, degraded, u_hold]
    ),
    layout!(
        LoopStats,
        "hg_loop_stats_t",
        "hoverguard::LoopStats",
        [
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
        ]
    ),
    layout!(
        CameraFrame,
        "hg_camera_frame_t",
        "hoverguard::CameraFrame",
        [
            header,
            capture_tick,
            frame,
            width,
            height,
            unusable,
            _pad,
            pixels
        ]
    ),
    layout!(
        DepthImage,
        "hg_depth_image_t",
        "hoverguard::DepthImage",
        [
            header,
            capture_tick,
            frame,
            height_m,
            width,
            height,
            valid,
            _pad,
            depth
        ]
    ),
    layout!(
        NodeSnapshot,
        "hg_node_snapshot_t",
        "hoverguard::NodeSnapshot",
        [header, resume_tick, len, _pad, state]
    ),
    layout!(
        BulkSnapshot,
        "hg_bulk_snapshot_t",
        "hoverguard::BulkSnapshot",
        [header, resume_tick, len, _pad, state]
    ),
];

/// The layout of the type named `name` (`PlantTruth`).
pub fn layout_of(name: &str) -> Option<&'static TypeLayout> {
    LAYOUTS.iter().find(|l| l.name == name)
}
