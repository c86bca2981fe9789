//! The coordinator: fleet simulation, range emulation, run records, plots and design reports.

pub mod bench_fleet;
pub mod bench_transport;
pub mod fleet;
pub mod links;
pub mod machine;
pub mod mcap_out;
pub mod output;
pub mod plots;
pub mod progress;
pub mod report;
pub mod results;
pub mod simulate;
pub mod soak;
pub mod status;
pub mod supervise;
