//! Sample types and service names exchanged between hoverguard processes.
//!
//! Only plain data lives here, so that every process agrees on the layout.

/// Bumped on any change of a sample layout or meaning.
pub const SCHEMA_VERSION: u32 = 1;
