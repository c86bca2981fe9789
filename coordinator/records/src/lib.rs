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

use control::vehicle::{AgentState, TickTotals, CHANNELS};

pub mod intervals;
pub mod mcap;
pub mod reader;
pub mod replay;
pub mod report;
pub mod sink;
pub mod soak_report;
pub mod summary;
pub mod tables;
pub mod writer;

/// Every file or folder a run directory may hold: the one home of their names. A new run
/// removes each of them (but the scenario it flies) before it writes, so that nothing of an
/// earlier run stays beside its records.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunFile {
    Trajectory,
    Links,
    Summary,
    /// The scenario a run flew, copied into its directory (for `plot`, `report`, `compare`).
    Scenario,
    Mcap,
    SoakReport,
    SoakIntervals,
    /// The agents' own timing files ([`timing_path`]).
    TimingDir,
    Plot(RunPlot),
}

impl RunFile {
    /// Every entry but the plots (those are [`RunPlot::ALL`]).
    const RECORDS: [RunFile; 8] = [
        RunFile::Trajectory,
        RunFile::Links,
        RunFile::Summary,
        RunFile::Scenario,
        RunFile::Mcap,
        RunFile::SoakReport,
        RunFile::SoakIntervals,
        RunFile::TimingDir,
    ];

    /// Every entry a run directory may hold.
    pub fn all() -> impl Iterator<Item = RunFile> {
        Self::RECORDS
            .into_iter()
            .chain(RunPlot::ALL.into_iter().map(RunFile::Plot))
    }

    pub const fn name(self) -> &'static str {
        match self {
            RunFile::Trajectory => "trajectory.csv",
            RunFile::Links => "links.csv",
            RunFile::Summary => "summary.json",
            RunFile::Scenario => "scenario.toml",
            RunFile::Mcap => "run.mcap",
            RunFile::SoakReport => "soak-report.json",
            RunFile::SoakIntervals => "soak-intervals.jsonl",
            RunFile::TimingDir => "timing",
            RunFile::Plot(plot) => plot.name(),
        }
    }

    /// Its path in the run directory `dir`.
    pub fn path(self, dir: &Path) -> PathBuf {
        dir.join(self.name())
    }
}

/// Every plot `plot` (and the runs that draw their plots) may write into a run directory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunPlot {
    /// One channel against time, in channel order ([`CHANNEL_NAMES`](control::vehicle::CHANNEL_NAMES)).
    Channel(usize),
    AltitudeSnapshots,
    /// Formation flight seen from above.
    TopView,
}

impl RunPlot {
    pub const ALL: [RunPlot; CHANNELS + 2] = [
        RunPlot::Channel(0),
        RunPlot::Channel(1),
        RunPlot::Channel(2),
        RunPlot::Channel(3),
        RunPlot::Channel(4),
        RunPlot::Channel(5),
        RunPlot::AltitudeSnapshots,
        RunPlot::TopView,
    ];

    pub const fn name(self) -> &'static str {
        match self {
            RunPlot::Channel(channel) => CHANNEL_PLOT_FILES[channel],
            RunPlot::AltitudeSnapshots => "altitude_snapshots.png",
            RunPlot::TopView => "top_view.png",
        }
    }
}

const CHANNEL_PLOT_FILES: [&str; CHANNELS] = [
    "altitude.png",
    "roll.png",
    "pitch.png",
    "yaw.png",
    "position_x.png",
    "position_y.png",
];

pub const TRAJECTORY_FILE: &str = RunFile::Trajectory.name();
pub const LINKS_FILE: &str = RunFile::Links.name();
pub const SUMMARY_FILE: &str = RunFile::Summary.name();
pub const SCENARIO_FILE: &str = RunFile::Scenario.name();

/// One agent's state at one record tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordRow {
    pub tick: u64,
    /// Agent index (0-based; written 1-based).
    pub agent: usize,
    pub state: AgentState,
    pub totals: TickTotals,
}

/// A path a command other than the run itself was asked to write, that is a file of a run.
#[derive(Debug, thiserror::Error)]
#[error(
    "{} is {} of the run in {}: writing it would destroy that run's records; choose another path",
    path.display(),
    file.name(),
    dir.display()
)]
pub struct RunFileTaken {
    pub path: PathBuf,
    pub dir: PathBuf,
    pub file: RunFile,
}

/// Refuse `path` when it names one of a run directory's own files in a directory that holds a
/// run (its `summary.json` or `soak-report.json`): only the run writes those (and `plot` its
/// plots).
pub fn refuse_run_file(path: &Path) -> Result<(), RunFileTaken> {
    let dir = match path.parent() {
        Some(parent) if !parent.as_os_str().is_empty() => parent,
        _ => Path::new("."),
    };
    let holds_run = [RunFile::Summary, RunFile::SoakReport]
        .iter()
        .any(|file| file.path(dir).is_file());
    let name = path.file_name().and_then(|n| n.to_str());
    match RunFile::all().find(|file| Some(file.name()) == name) {
        Some(file) if holds_run => Err(RunFileTaken {
            path: path.to_path_buf(),
            dir: dir.to_path_buf(),
            file,
        }),
        _ => Ok(()),
    }
}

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
    #[error("the run directory {} (--out) is a file, not a directory", dir.display())]
    NotADirectory { dir: PathBuf },
    #[error("cannot write into the run directory {} (--out): {source}", dir.display())]
    NotWritable {
        dir: PathBuf,
        source: std::io::Error,
    },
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
    if dir.exists() && !dir.is_dir() {
        return Err(PrepareError::NotADirectory {
            dir: dir.to_path_buf(),
        });
    }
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
    let entries = RunFile::all().filter(|file| *file != RunFile::Scenario || !flying_the_copy);
    for entry in entries {
        let path = entry.path(dir);
        let removed = if path.is_dir() {
            std::fs::remove_dir_all(&path)
        } else if path.exists() {
            std::fs::remove_file(&path)
        } else {
            Ok(())
        };
        removed.map_err(io(&path))?;
    }
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    // Found now, not by the first record of a fleet already flying.
    let probe = dir.join(".quadfleet-write-check");
    std::fs::write(&probe, b"")
        .and_then(|()| std::fs::remove_file(&probe))
        .map_err(|source| PrepareError::NotWritable {
            dir: dir.to_path_buf(),
            source,
        })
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

/// Agent `agent_id`'s process number `incarnation`, as its files and the soak's lines name it:
/// `agent-3`, then `agent-3.r1` after a restart.
pub fn process_key(agent_id: usize, incarnation: u32) -> String {
    if incarnation == 0 {
        format!("agent-{agent_id}")
    } else {
        format!("agent-{agent_id}.r{incarnation}")
    }
}

/// The agent and process number of a timing file's name (`agent-3.r1.hlog` with `ext`
/// "hlog": agent 3, process 1), as [`timing_path`] names them; `None` for any other name.
pub fn parse_timing_file(name: &str, ext: &str) -> Option<(usize, u32)> {
    let key = name.strip_suffix(ext)?.strip_suffix('.')?;
    let process = key.strip_prefix("agent-")?;
    let (agent, incarnation) = match process.split_once(".r") {
        Some((agent, incarnation)) => (agent, incarnation.parse().ok()?),
        None => (process, 0),
    };
    let agent = agent.parse().ok().filter(|&id| id >= 1)?;
    // Only the one spelling process_key writes ("agent-03" is not agent 3's).
    (process_key(agent, incarnation) == key).then_some((agent, incarnation))
}

/// Where agent `agent_id`'s process number `incarnation` leaves a timing file (`ext`
/// "timing" or "hlog"): `agent-3.timing`, then `agent-3.r1.timing` after a restart.
pub fn timing_path(dir: &Path, agent_id: usize, incarnation: u32, ext: &str) -> PathBuf {
    dir.join(format!("{}.{ext}", process_key(agent_id, incarnation)))
}

/// Where the probe that ran beside host `host`'s agents left its wake-up lateness, in the
/// timing directory its host sends home (`host-b.probe`; `runtime::probe::write_lateness`).
pub fn host_probe_path(dir: &Path, host: &str) -> PathBuf {
    dir.join(format!("host-{host}.probe"))
}

/// Where the merged histogram of one figure of agent `agent_id` goes (`agent-3-wake_lateness.hgrm`).
pub fn histogram_path(dir: &Path, agent_id: usize, figure_key: &str) -> PathBuf {
    dir.join(format!("agent-{agent_id}-{figure_key}.hgrm"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_timing_files_name_gives_back_its_agent_and_process() {
        for (agent, incarnation) in [(1, 0), (3, 0), (3, 1), (256, 12)] {
            let path = timing_path(Path::new("t"), agent, incarnation, "hlog");
            let name = path.file_name().and_then(|n| n.to_str()).expect("name");
            assert_eq!(parse_timing_file(name, "hlog"), Some((agent, incarnation)));
        }
        for name in [
            "agent-3.timing",
            "agent-0.hlog",
            "agent-03.hlog",
            "agent-3.r01.hlog",
            "agent-3.r.hlog",
            "agent-.hlog",
            "host-b.probe",
            "agent-3-wake_lateness.hgrm",
        ] {
            assert_eq!(parse_timing_file(name, "hlog"), None, "{name}");
        }
    }

    /// A run into a directory that held a formation run's plots (`top_view.png`,
    /// `position_x.png`, ...) leaves none of them beside its own records.
    #[test]
    fn a_new_run_removes_every_plot_an_earlier_run_drew() {
        let dir = tempfile::tempdir().expect("temp dir");
        let scenario = dir.path().join("elsewhere.toml");
        std::fs::write(&scenario, "").expect("scenario");
        let run = dir.path().join("run");
        std::fs::create_dir_all(RunFile::TimingDir.path(&run)).expect("timing dir");
        for entry in RunFile::all().filter(|e| *e != RunFile::TimingDir) {
            std::fs::write(entry.path(&run), "old").expect("old file");
        }
        std::fs::write(run.join("notes.txt"), "mine").expect("user file");
        prepare_run_dir(&run, &scenario, false).expect("prepare");
        for entry in RunFile::all() {
            assert!(!entry.path(&run).exists(), "{} stayed", entry.name());
        }
        assert!(
            run.join("notes.txt").exists(),
            "a file of the user's was removed"
        );
    }

    #[test]
    fn a_file_of_a_run_is_refused_and_any_other_taken() {
        let dir = tempfile::tempdir().expect("temp dir");
        let run = dir.path();
        assert!(
            refuse_run_file(&RunFile::Summary.path(run)).is_ok(),
            "no run there yet"
        );
        std::fs::write(RunFile::Summary.path(run), "{}").expect("summary");
        let refused = refuse_run_file(&RunFile::Summary.path(run)).expect_err("the run's summary");
        assert!(
            refused.to_string().contains("summary.json of the run in"),
            "{refused}"
        );
        assert!(refuse_run_file(&RunFile::Plot(RunPlot::TopView).path(run)).is_err());
        assert!(refuse_run_file(&run.join("report.json")).is_ok());
    }

    #[test]
    fn every_entry_has_its_own_name() {
        let names: std::collections::BTreeSet<&str> = RunFile::all().map(RunFile::name).collect();
        assert_eq!(names.len(), RunFile::all().count());
    }
}
