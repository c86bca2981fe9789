//! A finished run read back: its directory's `summary.json`, `soak-report.json` and copy of
//! the scenario, through the same types that wrote them.

use std::path::{Path, PathBuf};

use scenario::{Scenario, ScenarioError};
use serde::de::DeserializeOwned;

use crate::soak_report::SoakReport;
use crate::summary::Summary;
use crate::{RunFile, SCENARIO_FILE, SUMMARY_FILE};

/// Why a run directory could not be read.
#[derive(Debug, thiserror::Error)]
pub enum RunDirError {
    #[error("{}: not a run directory (no {SUMMARY_FILE}; runs are written by `simulate`, `run` and `soak` with --out)", .0.display())]
    NotARun(PathBuf),
    #[error("{}: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: not a summary this coordinator can read: {source}", path.display())]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("the scenario of run {}: {source}", dir.display())]
    Scenario { dir: PathBuf, source: ScenarioError },
    /// The records are shorter than the summary says they are: the file was cut (a full disk,
    /// a copy stopped half-way), and nothing read from it would be the whole run.
    #[error(
        "{}: {found}, but {SUMMARY_FILE} says the run wrote {expected}: the file was cut short, \
         and what it holds is not the run its summary describes",
        path.display()
    )]
    Truncated {
        path: PathBuf,
        found: String,
        expected: String,
    },
}

/// A finished run, as its directory holds it.
#[derive(Debug, Clone)]
pub struct RunDir {
    pub dir: PathBuf,
    pub summary: Summary,
    /// `soak-report.json`, for a soak.
    pub soak: Option<SoakReport>,
}

fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T, RunDirError> {
    let text = std::fs::read_to_string(path).map_err(|source| RunDirError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|source| RunDirError::Json {
        path: path.to_path_buf(),
        source,
    })
}

impl RunDir {
    pub fn open(dir: &Path) -> Result<RunDir, RunDirError> {
        let summary_path = dir.join(SUMMARY_FILE);
        if !summary_path.is_file() {
            return Err(RunDirError::NotARun(dir.to_path_buf()));
        }
        let soak_path = RunFile::SoakReport.path(dir);
        let run = RunDir {
            dir: dir.to_path_buf(),
            summary: read_json(&summary_path)?,
            soak: soak_path
                .is_file()
                .then(|| read_json(&soak_path))
                .transpose()?,
        };
        run.check_trajectory()?;
        Ok(run)
    }

    /// Refuse a `trajectory.csv` that ends mid-row, or with fewer record ticks than the
    /// summary counted.
    fn check_trajectory(&self) -> Result<(), RunDirError> {
        use std::io::BufRead;
        let path = RunFile::Trajectory.path(&self.dir);
        let file = match std::fs::File::open(&path) {
            Ok(file) => file,
            // A run directory without its trajectory: the readers that need it say so.
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
            Err(source) => return Err(RunDirError::Read { path, source }),
        };
        let expected = self.summary.record_ticks;
        let truncated = |found: String| RunDirError::Truncated {
            path: path.clone(),
            found,
            expected: format!("{expected} record ticks"),
        };
        // Streamed, one row at a time: a long soak's trajectory is tens of megabytes.
        // Rows are written tick by tick; a tick is the distinct time in the first column.
        let mut reader = std::io::BufReader::new(file);
        let (mut row, mut time) = (Vec::new(), Vec::new());
        let (mut ticks, mut header) = (0u64, true);
        loop {
            row.clear();
            let read = reader
                .read_until(b'\n', &mut row)
                .map_err(|source| RunDirError::Read {
                    path: path.clone(),
                    source,
                })?;
            if read == 0 {
                break;
            }
            if row.last() != Some(&b'\n') {
                return Err(truncated("its last row stops part-way".to_string()));
            }
            if header {
                header = false;
                continue;
            }
            let row_time = row.split(|&b| b == b',').next().unwrap_or(&[]);
            if row_time != time.as_slice() {
                ticks += 1;
                time.clear();
                time.extend_from_slice(row_time);
            }
        }
        if ticks < expected {
            return Err(truncated(format!("it holds {ticks} record ticks")));
        }
        Ok(())
    }

    /// The scenario the run flew: its copy in the run directory, else the original file.
    pub fn scenario(&self) -> Result<Scenario, RunDirError> {
        let copy = self.dir.join(SCENARIO_FILE);
        let path = if copy.is_file() {
            copy
        } else {
            PathBuf::from(&self.summary.source)
        };
        Scenario::load(&path).map_err(|source| RunDirError::Scenario {
            dir: self.dir.clone(),
            source,
        })
    }

    /// The run's directory name, with "(interrupted)" for a run Ctrl-C cut short: plot legends
    /// and titles must not pass it off as a whole run.
    pub fn label(&self) -> String {
        let name = self.dir.file_name().map_or_else(
            || self.dir.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        if self.summary.interrupted {
            format!("{name} (interrupted)")
        } else {
            name
        }
    }
}
