//! A flight that outlives its supervisor: the keeper process, which spawns
//! and holds the services, and the supervisor's client of it.

pub mod client;
pub mod error;
pub mod kept;
pub mod proto;
pub mod serve;

pub use client::KeeperClient;
pub use error::{registry_path, socket_path, KeeperError};
pub use proto::KeeperConfig;
pub use serve::{is_keeper, read_registry, serve};
