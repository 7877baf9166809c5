//! The flight's loops as [`Node`](crate::node::Node)s: each maps samples to one pure step
//! and back, and nothing else; one node to a file, with its snapshot's
//! plain state beside it.

mod camera;
mod depth;
mod detector;
mod external;
mod inner;
mod mavlink;
mod outer;
mod plant;
mod replay;
mod sensors;
mod shared;
mod slam;
mod tracked;

pub use camera::{CameraNode, CameraState};
pub use depth::{DepthNode, DepthState};
pub use detector::{DetectorNode, DetectorState};
pub use external::{ExternalSlamNode, ExternalSlamState, MAX_EXTERNAL_HELD};
pub use inner::{InnerNode, InnerState};
pub use mavlink::{MavlinkNode, MavlinkState};
pub use outer::{OuterNode, OuterState};
pub use plant::PlantNodeState;
pub use replay::ReplaySlamNode;
pub use sensors::{SensorsNode, SensorsState, SharedState, LOOP_ALTIMETER};
pub use shared::{CommandCursor, InjectedState};
pub use slam::{SlamNode, SlamState};
pub use tracked::{TrackedSlamNode, TrackedSlamState};
