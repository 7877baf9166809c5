//! The header every sample carries.

use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

/// Carried by every sample.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
#[repr(C)]
pub struct Header {
    /// Logical tick k of the 10 ms base grid that this sample belongs to.
    pub tick: u64,
    /// Publish time, CLOCK_MONOTONIC nanoseconds.
    pub publish_ns: u64,
    /// Per-publisher sequence number, from 0.
    pub seq: u64,
    pub schema_version: u32,
    /// How many times the publishing service was restarted: `seq` starts
    /// again at 0 in each incarnation, which is no replay and no gap.
    pub incarnation: u32,
    /// FNV-1a of the whole sample with this field zero (`checksum`),
    /// written last by the publisher and checked by every consumer: a sample
    /// that fails it is corrupt, never acted on.
    pub checksum: u64,
}

impl Header {
    /// No sample ever came: a consumer's placeholder, never to be used as data.
    pub fn is_void(&self) -> bool {
        self.schema_version == 0
    }
}
