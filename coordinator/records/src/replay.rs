//! A finished run's records read back as the rows and link events that wrote them
//! (`trajectory.csv`, `links.csv`): the one reader of those files, for `coordinator replay`
//! and the plots.

use std::path::{Path, PathBuf};

use comm_range::{LinkCause, LinkEvent};
use control::plant::PlantState;
use control::vehicle::{AgentState, TickTotals, CHANNELS};
use scenario::Scenario;

use crate::writer::TrajectoryColumn;
use crate::{RecordRow, LINKS_FILE, TRAJECTORY_FILE};

/// Why a run's records could not be read back.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("{}: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}:{line}: {message}", path.display())]
    Parse {
        path: PathBuf,
        line: usize,
        message: String,
    },
}

/// A run's records: every record tick's rows, in order, and its link events.
#[derive(Debug, Clone)]
pub struct Records {
    pub ticks: Vec<Vec<RecordRow>>,
    pub link_events: Vec<LinkEvent>,
}

/// Read `trajectory.csv` and `links.csv` of the run in `dir`, which flew `scenario`.
pub fn read_records(dir: &Path, scenario: &Scenario) -> Result<Records, ReplayError> {
    Ok(Records {
        ticks: read_rows(dir, scenario)?,
        link_events: read_link_events(dir, scenario)?,
    })
}

/// Every record tick's rows of the run in `dir` (`trajectory.csv`), in order.
pub fn read_rows(dir: &Path, scenario: &Scenario) -> Result<Vec<Vec<RecordRow>>, ReplayError> {
    let trajectory = dir.join(TRAJECTORY_FILE);
    let mut ticks: Vec<Vec<RecordRow>> = Vec::new();
    for (line, fields) in data_lines(&trajectory)? {
        let number = |column: TrajectoryColumn| -> Result<f64, ReplayError> {
            field(&fields, column as usize)
                .parse::<f64>()
                .map_err(|_| parse_error(&trajectory, line, column.name()))
        };
        let tick = (number(TrajectoryColumn::Time)? * scenario.loop_rate_hz).round() as u64;
        let agent = (number(TrajectoryColumn::Agent)? as usize)
            .checked_sub(1)
            .ok_or_else(|| parse_error(&trajectory, line, TrajectoryColumn::Agent.name()))?;
        let mut values = [0.0; 12 + CHANNELS];
        for (offset, value) in values.iter_mut().enumerate() {
            let column = TrajectoryColumn::ALL[TrajectoryColumn::X as usize + offset];
            *value = number(column)?;
        }
        let mut plant = [0.0; 12];
        plant.copy_from_slice(&values[..12]);
        let mut integral = [0.0; CHANNELS];
        integral.copy_from_slice(&values[12..]);
        let row = RecordRow {
            tick,
            agent,
            state: AgentState {
                plant: PlantState { values: plant },
                integral,
            },
            totals: TickTotals {
                control_effort: number(TrajectoryColumn::ControlEffort)?,
                thrust_saturations: number(TrajectoryColumn::ThrustSaturations)? as u64,
            },
        };
        match ticks.last_mut() {
            Some(rows) if rows.first().is_some_and(|r| r.tick == tick) => rows.push(row),
            _ => ticks.push(vec![row]),
        }
    }
    Ok(ticks)
}

/// The link events of the run in `dir` (`links.csv`), in order.
pub fn read_link_events(dir: &Path, scenario: &Scenario) -> Result<Vec<LinkEvent>, ReplayError> {
    let path = dir.join(LINKS_FILE);
    let mut events = Vec::new();
    for (line, fields) in data_lines(&path)? {
        let bad = |what: &str| parse_error(&path, line, what);
        let t_s: f64 = field(&fields, 0).parse().map_err(|_| bad("t_s"))?;
        let agent = |index: usize, name: &str| {
            field(&fields, index)
                .parse::<usize>()
                .ok()
                .and_then(|id| id.checked_sub(1))
                .ok_or_else(|| bad(name))
        };
        let cause = LinkCause::ALL
            .into_iter()
            .find(|c| c.key() == field(&fields, 4))
            .ok_or_else(|| bad("cause"))?;
        events.push(LinkEvent {
            tick: (t_s * scenario.loop_rate_hz).round() as u64,
            agent_a: agent(1, "agent_a")?,
            agent_b: agent(2, "agent_b")?,
            lost: field(&fields, 3) == "lost",
            cause,
        });
    }
    Ok(events)
}

/// The lines after a CSV file's header, numbered from 2, split at commas.
fn data_lines(path: &Path) -> Result<Vec<(usize, Vec<String>)>, ReplayError> {
    let text = std::fs::read_to_string(path).map_err(|source| ReplayError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(text
        .lines()
        .enumerate()
        .skip(1)
        .filter(|(_, line)| !line.is_empty())
        .map(|(index, line)| (index + 1, line.split(',').map(str::to_string).collect()))
        .collect())
}

fn field(fields: &[String], index: usize) -> &str {
    fields.get(index).map_or("", String::as_str)
}

fn parse_error(path: &Path, line: usize, column: &str) -> ReplayError {
    ReplayError::Parse {
        path: path.to_path_buf(),
        line,
        message: format!("column `{column}` is missing or not a number"),
    }
}
