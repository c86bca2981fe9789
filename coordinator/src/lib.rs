//! The coordinator: fleet simulation, range emulation, run records, plots and design reports.

pub mod fleet;
pub mod links;
pub mod output;
pub mod plots;
pub mod report;
pub mod simulate;
