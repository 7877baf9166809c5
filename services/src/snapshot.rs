//! Why snapshot bytes could not be restored into a node. The node is left
//! as it was; the restart or replay that offered them says which node.

/// A snapshot refused, by what is wrong with its bytes.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum SnapshotError {
    #[error(
        "a snapshot of {got} bytes does not fit a state of {fixed} bytes{}",
        if *bulk_max > 0 { format!(" and at most {bulk_max} of bulk state") } else { String::new() }
    )]
    Size {
        got: usize,
        fixed: usize,
        bulk_max: usize,
    },
    #[error("a snapshot of {fixed} bytes: {cast}")]
    Cast {
        fixed: usize,
        cast: bytemuck::PodCastError,
    },
    #[error("{0} bytes of bulk state for a node that has none")]
    BulkForNone(usize),
    #[error("no flight {0} in the batch")]
    NoFlight(usize),
    #[error("not a tracker's snapshot")]
    NotTracker,
    #[error("the tracker's snapshot ends at byte {0}")]
    Truncated(usize),
    #[error("the tracker's snapshot ends inside a frame of {0} pixels")]
    FrameCut(usize),
    #[error("the tracker's snapshot ends before its kept frame")]
    NoKeptFrame,
    #[error("a flag of {value} at byte {at}")]
    Flag { value: u64, at: usize },
    #[error("tracking state {0}")]
    TrackState(u64),
    #[error("{n} map points, over the {max} a tracker holds")]
    Points { n: usize, max: usize },
    #[error("{what} of {pixels} pixels for a camera of {camera}")]
    Frame {
        what: &'static str,
        pixels: u64,
        camera: usize,
    },
    #[error("{0} bytes after the tracker's snapshot")]
    Trailing(usize),
    #[error("{0}")]
    Inconsistent(&'static str),
}
