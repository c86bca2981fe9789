//! A run directory: what `simulate`, `run` and `soak` write and `report`, `plot` and `compare`
//! read. The files and their types:
//!
//! | file | type |
//! | --- | --- |
//! | `summary.json` | [`summary::Summary`] (with [`summary::TimingReport`] for fleet runs) |
//! | `soak-report.json`, `soak-intervals.jsonl` | [`soak_report::SoakReport`], [`soak_report::IntervalLine`] |
//! | `trajectory.csv`, `links.csv`, `run.mcap` | written by [`writer::RunWriter`] |
//! | `timing/agent-<id>.timing`, `.hlog`, `.hgrm` | [`timing_path`]; the agents' own figures |

use std::path::{Path, PathBuf};

use control::vehicle::{AgentState, TickTotals};

pub mod mcap;
pub mod plots;
pub mod reader;
pub mod report;
pub mod soak_report;
pub mod summary;
pub mod tables;
pub mod writer;

pub const TRAJECTORY_FILE: &str = "trajectory.csv";
pub const LINKS_FILE: &str = "links.csv";
pub const SUMMARY_FILE: &str = "summary.json";
/// The scenario a run flew, copied into its directory (for `plot`, `report`, `compare`).
pub const SCENARIO_FILE: &str = "scenario.toml";

/// One agent's state at one record tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordRow {
    pub tick: u64,
    /// Agent index (0-based; written 1-based).
    pub agent: usize,
    pub state: AgentState,
    pub totals: TickTotals,
}

/// The JSON Schemas of the record files, generated from their types: `(file name in
/// docs/schemas, schema)`. `tests/schemas.rs` checks that the shipped ones are these.
pub fn schemas() -> Vec<(&'static str, schemars::Schema)> {
    vec![
        (
            "summary.schema.json",
            schemars::schema_for!(summary::Summary),
        ),
        (
            "soak-report.schema.json",
            schemars::schema_for!(soak_report::SoakReport),
        ),
        (
            "soak-interval.schema.json",
            schemars::schema_for!(soak_report::IntervalLine),
        ),
    ]
}

/// Where agent `agent_id`'s process number `incarnation` leaves a timing file (`ext`
/// "timing" or "hlog"): `agent-3.timing`, then `agent-3.r1.timing` after a restart.
pub fn timing_path(dir: &Path, agent_id: usize, incarnation: u32, ext: &str) -> PathBuf {
    if incarnation == 0 {
        dir.join(format!("agent-{agent_id}.{ext}"))
    } else {
        dir.join(format!("agent-{agent_id}.r{incarnation}.{ext}"))
    }
}
