//! The coordinator: it designs, simulates and flies fleets, and keeps and reads their records.
//!
//! Layers, each using only those above it:
//! - [`range`]: emulation of the communication range (which links are up).
//! - [`records`]: a run directory: its typed files, their writers and readers, tables and plots.
//! - [`design`]: what `coordinator design` reports.
//! - [`simulate`]: the whole fleet in one process.
//! - [`fleet`]: the fleet as agent processes over iceoryx2, and their supervision.
//! - [`soak`], [`bench`]: long runs judged against thresholds, and latency benchmarks.
//! - [`sweep`]: one scenario key stepped over values, one simulated case each.
//! - [`tools`]: looking at running fleets (list, status, stop, clean).

pub mod bench;
pub mod design;
pub mod fleet;
pub mod hosts;
pub mod launch;
pub mod range;
pub mod records;
pub mod simulate;
pub mod soak;
pub mod supervise;
pub mod sweep;
pub mod tools;
