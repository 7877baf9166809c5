//! The bulk samples: camera frames, depth images and node snapshots, each
//! too large for the derives, read and written in place in shared memory.

use crate::sample::Sample;
use crate::Header;
use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

/// Pixels of the largest camera frame: 640×480, the default.
pub const FRAME_MAX_PIXELS: usize = 640 * 480;

/// One grayscale camera frame, published by `camera` at each frame release
/// and read in place by the vision node: rendered straight into the loan,
/// never copied. Row-major, `width`×`height` u8 pixels from `pixels[0]`;
/// the rest of `pixels` is unused.
#[derive(Clone, Copy, Debug)]
#[repr(C)]
pub struct CameraFrame {
    pub header: Header,
    /// The tick of the exposure (the truth the frame shows).
    pub capture_tick: u64,
    /// Frames the camera has produced, this one included.
    pub frame: u64,
    pub width: u32,
    pub height: u32,
    /// 1 when the frame cannot be tracked (a vision fault: the camera too
    /// close, too fast or blinded); the vision node reports tracking loss.
    pub unusable: u8,
    pub _pad: [u8; 7],
    pub pixels: [u8; FRAME_MAX_PIXELS],
}

/// The traits a bulk sample's array too long for the derives needs, and a
/// zeroed `Default`.
macro_rules! bulk_sample {
    ($t:ty, $name:literal) => {
        // SAFETY (every use): repr(C) and no padding, asserted beside each
        // use; any bit pattern is a valid sample
        unsafe impl Zeroable for $t {}
        // SAFETY: as above.
        unsafe impl Pod for $t {}
        // SAFETY: plain data with no pointers, one layout in every process.
        unsafe impl ZeroCopySend for $t {
            unsafe fn type_name() -> &'static str {
                $name
            }
        }

        impl Default for $t {
            fn default() -> Self {
                Zeroable::zeroed()
            }
        }
    };
}

// a Pod header, u64s, u32s, then u8s summing to a multiple of 8
bulk_sample!(CameraFrame, "hoverguard::CameraFrame");
const _: () = assert!(
    core::mem::size_of::<CameraFrame>()
        == core::mem::size_of::<Header>() + 8 + 8 + 4 + 4 + 1 + 7 + FRAME_MAX_PIXELS
);

impl Sample for CameraFrame {
    const NAME: &'static str = "bulk/frame";
    // a frame's integrity is its header and sequence: 300 KiB are not
    // hashed at 15 Hz (the bench measures what that would cost)
    const CHECKED_BYTES: usize = core::mem::size_of::<Header>() + 32;
    header_field!();
    fn validate(&self) -> Result<(), &'static str> {
        if self.width as usize * self.height as usize > FRAME_MAX_PIXELS {
            return Err("width");
        }
        Ok(())
    }
    fn link_key(&self, _tick: u64) -> u64 {
        self.frame
    }
}

/// The synthetic depth image of eq. 12 paired with one camera frame,
/// published by `slam_bridge` for an RGB-D SLAM: z-depth in metres, f32,
/// row-major like the frame; NaN where a pixel's ray misses the ground.
/// Written in place into the loan and read in place.
#[derive(Clone, Copy, Debug)]
#[repr(C)]
pub struct DepthImage {
    pub header: Header,
    /// The capture tick of the frame it pairs with.
    pub capture_tick: u64,
    /// That frame's number (`CameraFrame::frame`).
    pub frame: u64,
    /// The height it was made from [m] (the height judged fault-free).
    pub height_m: f64,
    pub width: u32,
    pub height: u32,
    /// 1 once a height is judged fault-free; 0 before (no depth yet: the
    /// pixels mean nothing).
    pub valid: u8,
    pub _pad: [u8; 7],
    pub depth: [f32; FRAME_MAX_PIXELS],
}

// a Pod header, u64s, an f64, u32s, 8 u8s, then f32s
bulk_sample!(DepthImage, "hoverguard::DepthImage");
// a Pod header, a u64, two u32s, then u8s summing to a multiple of 8
bulk_sample!(BulkSnapshot, "hoverguard::BulkSnapshot");
const _: () = assert!(
    core::mem::size_of::<BulkSnapshot>()
        == core::mem::size_of::<Header>() + 8 + 4 + 4 + MAX_BULK_STATE_BYTES
        && MAX_BULK_STATE_BYTES.is_multiple_of(8)
);

impl Sample for BulkSnapshot {
    const NAME: &'static str = "bulk/state";
    // as a frame's: the header and the sequence, not the megabyte
    const CHECKED_BYTES: usize = core::mem::size_of::<Header>() + 16;
    header_field!();
    fn validate(&self) -> Result<(), &'static str> {
        if self.len as usize > MAX_BULK_STATE_BYTES {
            return Err("len");
        }
        Ok(())
    }
    fn link_key(&self, _tick: u64) -> u64 {
        self.resume_tick
    }
}
const _: () = assert!(
    core::mem::size_of::<DepthImage>()
        == core::mem::size_of::<Header>() + 8 + 8 + 8 + 4 + 4 + 1 + 7 + 4 * FRAME_MAX_PIXELS
);

impl Sample for DepthImage {
    const NAME: &'static str = "bulk/depth";
    // as a frame's: the header and the metadata, not 1.2 MiB
    const CHECKED_BYTES: usize = core::mem::size_of::<Header>() + 40;
    header_field!();
    fn validate(&self) -> Result<(), &'static str> {
        if self.width as usize * self.height as usize > FRAME_MAX_PIXELS {
            return Err("width");
        }
        if self.valid != 0 && !(self.height_m.is_finite() && self.height_m > 0.0) {
            return Err("height_m");
        }
        Ok(())
    }
    fn link_key(&self, _tick: u64) -> u64 {
        self.frame
    }
}

/// Largest node state a snapshot carries.
pub const MAX_STATE_BYTES: usize = 4096;

/// A node's whole state, published after each of its releases on
/// [`state_stream`]: restoring it and running from `resume_tick` continues
/// the node bit for bit (the launcher keeps the last few for a restart).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[repr(C)]
#[type_name("hoverguard::NodeSnapshot")]
pub struct NodeSnapshot {
    pub header: Header,
    /// The first release the node has not run.
    pub resume_tick: u64,
    /// Bytes of `state` in use.
    pub len: u32,
    pub _pad: u32,
    pub state: [u8; MAX_STATE_BYTES],
}

impl Default for NodeSnapshot {
    fn default() -> Self {
        Zeroable::zeroed()
    }
}
sample!(NodeSnapshot, "state", []);

/// Largest state a bulk snapshot carries: two frames' pixels (a tracker's
/// last frame and its keyframe's, or with no map the frame kept for its
/// depth) and 192 KiB for its map and the rest.
pub const MAX_BULK_STATE_BYTES: usize = 2 * FRAME_MAX_PIXELS + 192 * 1024;

/// The snapshot of a node whose state outgrows [`NodeSnapshot`] (the
/// tracked vision source's map and frames), on [`bulk_state_stream`]: the
/// same meaning, written in place into the loan.
#[derive(Clone, Copy, Debug)]
#[repr(C)]
pub struct BulkSnapshot {
    pub header: Header,
    /// The first release the node has not run.
    pub resume_tick: u64,
    /// Bytes of `state` in use.
    pub len: u32,
    pub _pad: u32,
    pub state: [u8; MAX_BULK_STATE_BYTES],
}
