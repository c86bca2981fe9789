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

/// What a run writes into its directory (besides `scenario.toml`): removed before a new run
/// takes the directory, so that no file of the old run stays beside the new run's.
const RUN_ENTRIES: [&str; 12] = [
    TRAJECTORY_FILE,
    LINKS_FILE,
    SUMMARY_FILE,
    "run.mcap",
    "soak-report.json",
    "soak-intervals.jsonl",
    "timing",
    "altitude.png",
    "roll.png",
    "pitch.png",
    "yaw.png",
    "altitude_snapshots.png",
];

/// Why a directory cannot take a new run.
#[derive(Debug, thiserror::Error)]
pub enum PrepareError {
    #[error(
        "{} is not empty and holds no finished run (no {SUMMARY_FILE}): {} would be mixed with \
         the new run's records; choose another --out, or pass --force to remove the run files \
         there first",
        dir.display(),
        entries.join(", ")
    )]
    NotARunDir { dir: PathBuf, entries: Vec<String> },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// Make `dir` ready for a new run flying `scenario_path`: create it; a directory that holds an
/// earlier run (its `summary.json`) loses that run's files first; any other non-empty directory
/// is refused, unless `force`, which removes the run files found there. Files that are not a
/// run's are left alone, and so is `scenario.toml` when it is the scenario being flown.
pub fn prepare_run_dir(dir: &Path, scenario_path: &Path, force: bool) -> Result<(), PrepareError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| PrepareError::Io { path, source }
    };
    let entries: Vec<String> = match std::fs::read_dir(dir) {
        Ok(listing) => listing
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect(),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
        Err(e) => return Err(io(dir)(e)),
    };
    if !entries.is_empty() && !dir.join(SUMMARY_FILE).is_file() && !force {
        let mut entries = entries;
        entries.sort();
        return Err(PrepareError::NotARunDir {
            dir: dir.to_path_buf(),
            entries,
        });
    }
    let flying_the_copy = same_file(&dir.join(SCENARIO_FILE), scenario_path);
    let scenario_entry = (!flying_the_copy).then_some(SCENARIO_FILE);
    for name in RUN_ENTRIES.iter().copied().chain(scenario_entry) {
        let path = dir.join(name);
        let removed = if path.is_dir() {
            std::fs::remove_dir_all(&path)
        } else if path.exists() {
            std::fs::remove_file(&path)
        } else {
            Ok(())
        };
        removed.map_err(io(&path))?;
    }
    std::fs::create_dir_all(dir).map_err(io(dir))
}

/// Whether two paths name the same existing file.
pub(crate) fn same_file(a: &Path, b: &Path) -> bool {
    std::fs::canonicalize(a)
        .ok()
        .zip(std::fs::canonicalize(b).ok())
        .is_some_and(|(a, b)| a == b)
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
