//! The coordinator: it designs, simulates and flies fleets, and keeps and reads their records.
//!
//! Modules, each using only those above it (`tests/module_layers.rs` checks that no module
//! uses one that uses it back):
//! - [`range`]: emulation of the communication range (which links are up).
//! - [`records`]: a run directory: its typed files, their writers and readers, tables and plots.
//! - [`design`]: what `coordinator design` reports.
//! - [`simulate`]: the whole fleet in one process.
//! - [`supervise`]: the restart policy, injected faults and the hang rule.
//! - [`launch`]: what a fleet run is told, and an agent process started from it.
//! - [`hosts`]: the other hosts of a fleet across hosts, and the host process.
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
