//! The contract between the coordinator and agent processes: `#[repr(C)]` message types and
//! the service naming scheme. Nothing else lives here.

/// The largest fleet the transport is sized for.
pub const MAX_AGENTS: usize = 256;
