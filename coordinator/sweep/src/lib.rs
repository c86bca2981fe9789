//! `coordinator sweep`: one scenario key stepped over a range of values, each case simulated
//! into its own run directory, one row per case (the fleet's measured answer beside what
//! `design` predicts, for the network's delay).

use std::io::Write;
use std::path::{Path, PathBuf};

use scenario::{Scenario, ScenarioError};
use serde::Serialize;

use plots::{clipped, draw_xy_plot, PlotError, PLOT_CLIP};
use records::summary::Summary;
use simulation::{simulate, SimulateError};

/// What flying one case gave.
pub enum CaseFlight {
    /// The run's summary (it says whether Ctrl-C cut it short).
    Flown(Box<Summary>),
    /// A state diverged and `simulate` stopped there (the records up to then are kept).
    Diverged,
}

/// Why a case could not be flown.
#[derive(Debug, thiserror::Error)]
pub enum CaseError {
    #[error(transparent)]
    Output(#[from] records::writer::OutputError),
    #[error(transparent)]
    Fleet(#[from] fleet::RunError),
    #[error(transparent)]
    Live(#[from] live::ServeError),
}

/// Flies one case's scenario into its directory.
pub type FlyCase<'a> = dyn FnMut(&Scenario, &Path) -> Result<CaseFlight, CaseError> + 'a;

/// How a sweep's cases fly: `simulate` (one process), or a fleet of agent processes on their
/// own clocks (`realtime`) or in lockstep.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum SweepMode {
    Simulate,
    Realtime,
    Lockstep,
}

/// How a sweep flies its cases.
pub struct Flier<'a> {
    pub mode: SweepMode,
    pub fly: Box<FlyCase<'a>>,
}

impl Flier<'_> {
    /// Every case simulated (the default).
    pub fn simulate() -> Flier<'static> {
        Flier {
            mode: SweepMode::Simulate,
            fly: Box::new(|scenario, dir| {
                match simulate(scenario, dir, &Default::default(), |_| {}) {
                    Ok(summary) => Ok(CaseFlight::Flown(Box::new(summary))),
                    Err(SimulateError::Diverged { .. }) => Ok(CaseFlight::Diverged),
                    Err(SimulateError::Output(e)) => Err(e.into()),
                    Err(SimulateError::Live(e)) => Err(e.into()),
                }
            }),
        }
    }
}

/// The swept file name of the table, as CSV and JSON, and of the plot.
pub const SWEEP_CSV: &str = "sweep.csv";
pub const SWEEP_JSON: &str = "sweep.json";
pub const SWEEP_PLOT: &str = "sweep.png";
/// The largest number of cases one sweep runs.
pub const MAX_CASES: usize = 1000;

/// Why a `--set KEY=VALUES` could not be read.
#[derive(Debug, thiserror::Error)]
pub enum SetError {
    #[error(
        "`{0}`: expected KEY=START:STEP:END or KEY=V1,V2,... (e.g. network.delay_ms=0:10:300)"
    )]
    Syntax(String),
    #[error("`{text}`: `{part}` is not a number (a sweep steps a key that takes a number)")]
    NotANumber { text: String, part: String },
    #[error("`{0}`: the step must be positive and END at least START")]
    BadRange(String),
    #[error("`{text}`: {count} cases; a sweep runs at most {MAX_CASES}")]
    TooMany { text: String, count: usize },
}

/// A key of the scenario file (dotted: `network.delay_ms`) and the values it takes.
#[derive(Debug, Clone, PartialEq)]
pub struct SweptKey {
    pub key: String,
    pub values: Vec<f64>,
}

impl SweptKey {
    /// `KEY=START:STEP:END` (END included) or `KEY=V1,V2,...`.
    pub fn parse(text: &str) -> Result<Self, SetError> {
        let (key, values) = text
            .split_once('=')
            .filter(|(k, v)| !k.trim().is_empty() && !v.trim().is_empty())
            .ok_or_else(|| SetError::Syntax(text.to_string()))?;
        let number = |part: &str| {
            part.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| SetError::NotANumber {
                    text: text.to_string(),
                    part: part.to_string(),
                })
        };
        let values = match values.split(':').collect::<Vec<_>>()[..] {
            [start, step, end] => {
                let (start, step, end) = (number(start)?, number(step)?, number(end)?);
                if step <= 0.0 || end < start {
                    return Err(SetError::BadRange(text.to_string()));
                }
                let count = ((end - start) / step + 1e-9).floor() as usize + 1;
                if count > MAX_CASES {
                    return Err(SetError::TooMany {
                        text: text.to_string(),
                        count,
                    });
                }
                // Each value from its index, so that steps do not accumulate rounding, and
                // rounded to 12 digits so that 0.05 * 3 prints as 0.15.
                (0..count)
                    .map(|i| {
                        let value = start + step * i as f64;
                        if value == 0.0 {
                            return value;
                        }
                        let scale = 10f64.powi(12 - value.abs().log10().ceil() as i32);
                        (value * scale).round() / scale
                    })
                    .collect()
            }
            [_] => values
                .split(',')
                .map(number)
                .collect::<Result<Vec<_>, _>>()?,
            _ => return Err(SetError::Syntax(text.to_string())),
        };
        Ok(Self {
            key: key.trim().to_string(),
            values,
        })
    }
}

/// Why a sweep stopped.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    #[error("{}: cannot read the scenario: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {message}", path.display())]
    Syntax { path: PathBuf, message: String },
    #[error("`{key}`: {message}")]
    Key { key: String, message: String },
    /// A swept value the scenario refuses; found before any case runs, so nothing is written.
    #[error(
        "--set {key}={value} makes a scenario that is refused (nothing was run or written): {source}"
    )]
    Case {
        key: String,
        value: f64,
        source: Box<ScenarioError>,
    },
    #[error("{}: {source}", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("case {key} = {value}: {source}")]
    Flight {
        key: String,
        value: f64,
        source: CaseError,
    },
    #[error(transparent)]
    Plot(#[from] PlotError),
}

/// One case of a sweep: the value and what the fleet did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SweepRow {
    pub value: f64,
    /// The case's run directory, relative to the sweep's.
    pub run: String,
    /// How the case's run ended, in summary.json's words: `completed` (to its end, whatever
    /// the spread), `interrupted` (Ctrl-C; the last row), `diverged` when a state became
    /// non-finite or left the physical envelope (the figures are then infinite: null in JSON);
    /// a fleet case also `recovered_as_planned`, `recovered` or `failed`.
    pub outcome: &'static str,
    pub final_spread_m: f64,
    pub peak_spread_m: f64,
    /// The worst agent's RMS tracking error.
    pub tracking_rms_m: f64,
    pub links_lost: usize,
    pub first_link_loss_s: Option<f64>,
}

impl SweepRow {
    fn from_summary(value: f64, run: String, summary: &Summary, outcome: &'static str) -> Self {
        Self {
            value,
            run,
            outcome,
            final_spread_m: summary.final_consensus_disagreement_m,
            peak_spread_m: summary.max_consensus_disagreement_m,
            tracking_rms_m: summary
                .agents
                .iter()
                .map(|a| a.rms_tracking_error_m)
                .fold(0.0, f64::max),
            links_lost: summary.links_lost.len(),
            first_link_loss_s: summary.first_link_loss_s,
        }
    }
}

/// A whole sweep's result.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SweepTable {
    pub scenario: String,
    /// How the cases flew.
    pub mode: SweepMode,
    pub key: String,
    /// What `design` predicts for the swept key, when it predicts one: the sampled delay
    /// margin of the scenario's convention, in the key's unit.
    pub predicted_limit: Option<f64>,
    pub rows: Vec<SweepRow>,
}

/// Make `out_dir` ready for a sweep: an earlier sweep's table, plot and cases are removed; a
/// directory holding anything else is refused unless `force` (its other files are kept).
pub fn prepare_sweep_dir(out_dir: &Path, force: bool) -> Result<(), SweepError> {
    let Ok(entries) = std::fs::read_dir(out_dir) else {
        return Ok(());
    };
    let io = |source| SweepError::Write {
        path: out_dir.to_path_buf(),
        source,
    };
    let names: Vec<String> = entries
        .map(|e| e.map(|e| e.file_name().to_string_lossy().into_owned()))
        .collect::<Result<_, _>>()
        .map_err(io)?;
    let is_sweep_file = |name: &str| {
        [SWEEP_CSV, SWEEP_JSON, SWEEP_PLOT].contains(&name) || name.starts_with("case-")
    };
    let others: Vec<&String> = names.iter().filter(|n| !is_sweep_file(n)).collect();
    let earlier_sweep = names.iter().any(|n| n == SWEEP_JSON);
    if !others.is_empty() && !earlier_sweep && !force {
        return Err(SweepError::Key {
            key: "--out".to_string(),
            message: format!(
                "{} holds files that are not a sweep's ({}); choose another directory, or pass \
                 --force to sweep beside them",
                out_dir.display(),
                others
                    .iter()
                    .take(3)
                    .map(|s| s.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        });
    }
    for name in names.iter().filter(|n| is_sweep_file(n)) {
        let path = out_dir.join(name);
        let removed = if path.is_dir() {
            std::fs::remove_dir_all(&path)
        } else {
            std::fs::remove_file(&path)
        };
        removed.map_err(|source| SweepError::Write { path, source })?;
    }
    Ok(())
}

/// The scenario text with `key` (dotted) set to `value`, tables created as needed.
pub fn set_key(text: &str, path: &Path, key: &str, value: f64) -> Result<String, SweepError> {
    let mut document: toml::Table = toml::from_str(text).map_err(|e| SweepError::Syntax {
        path: path.to_path_buf(),
        message: e.to_string().trim_end().to_string(),
    })?;
    let parts: Vec<&str> = key.split('.').collect();
    let (last, tables) = parts.split_last().ok_or_else(|| SweepError::Key {
        key: key.to_string(),
        message: "empty key".to_string(),
    })?;
    let mut table = &mut document;
    for part in tables {
        let entry = table
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        table = entry.as_table_mut().ok_or_else(|| SweepError::Key {
            key: key.to_string(),
            message: format!("`{part}` is not a table in the scenario"),
        })?;
    }
    // Whole numbers stay integers where the file had one (ids, seeds).
    let new = match table.get(*last) {
        Some(toml::Value::Integer(_)) if value.fract() == 0.0 => toml::Value::Integer(value as i64),
        _ => toml::Value::Float(value),
    };
    table.insert(last.to_string(), new);
    toml::to_string(&document).map_err(|e| SweepError::Key {
        key: key.to_string(),
        message: e.to_string(),
    })
}

/// What `design` predicts for `key` on `scenario`, in the key's unit.
pub fn predicted_limit(scenario: &Scenario, key: &str) -> Option<f64> {
    if key != "network.delay_ms" {
        return None;
    }
    let convention = scenario.network.model.convention;
    design::margins(scenario)
        .into_iter()
        .find(|m| m.convention == convention)
        .and_then(|m| m.sampled_crossing)
        .map(|c| c.delay * 1e3 * scenario.dt_s())
}

/// Simulate every case of `swept` on `base` (its file read again for the text each case
/// changes) into `out_dir`/case-NNN, write
/// the table and the plot of `figure`, and return the table. `on_case` is told each case as
/// it starts.
pub fn sweep(
    base: &Scenario,
    swept: &SweptKey,
    out_dir: &Path,
    figure: SweepFigure,
    mut on_case: impl FnMut(usize, f64),
    flier: &mut Flier<'_>,
) -> Result<SweepTable, SweepError> {
    let path = base.source.as_path();
    let text = std::fs::read_to_string(path).map_err(|source| SweepError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    // Every case's scenario is checked before the first runs: a value the file refuses is
    // named with the user's own file, and leaves no case directory behind.
    let mut cases = Vec::with_capacity(swept.values.len());
    for &value in &swept.values {
        let case_text = set_key(&text, path, &swept.key, value)?;
        // Checked under a name that says it is the user's file with the key set: its lines are
        // those of the derived text, not of the file.
        let derived = PathBuf::from(format!("{} with {} = {value}", path.display(), swept.key));
        Scenario::from_toml(&derived, &case_text).map_err(|source| SweepError::Case {
            key: swept.key.clone(),
            value,
            source: Box::new(source),
        })?;
        cases.push(case_text);
    }
    std::fs::create_dir_all(out_dir).map_err(|source| SweepError::Write {
        path: out_dir.to_path_buf(),
        source,
    })?;
    let mut rows = Vec::with_capacity(swept.values.len());
    for (index, (&value, case_text)) in swept.values.iter().zip(cases).enumerate() {
        on_case(index, value);
        let run = format!("case-{index:03}");
        let case_dir = out_dir.join(&run);
        std::fs::create_dir_all(&case_dir).map_err(|source| SweepError::Write {
            path: case_dir.clone(),
            source,
        })?;
        let case_path = case_dir.join(records::SCENARIO_FILE);
        std::fs::write(&case_path, case_text).map_err(|source| SweepError::Write {
            path: case_path.clone(),
            source,
        })?;
        let scenario = Scenario::load(&case_path).map_err(|source| SweepError::Case {
            key: swept.key.clone(),
            value,
            source: Box::new(source),
        })?;
        let mut interrupted = false;
        let flight = (flier.fly)(&scenario, &case_dir).map_err(|source| SweepError::Flight {
            key: swept.key.clone(),
            value,
            source,
        })?;
        let row = match flight {
            CaseFlight::Flown(summary) => {
                interrupted = summary.interrupted;
                // How the run ended, in summary.json's word: `completed` says the run went to
                // its end, not that the fleet held together (the spread columns say that).
                let outcome = summary.outcome.key();
                SweepRow::from_summary(value, run, &summary, outcome)
            }
            // The run stopped at the tick its state diverged; its records up to then are in
            // the case's directory.
            CaseFlight::Diverged => SweepRow {
                value,
                run,
                outcome: "diverged",
                final_spread_m: f64::INFINITY,
                peak_spread_m: f64::INFINITY,
                tracking_rms_m: f64::INFINITY,
                links_lost: 0,
                first_link_loss_s: None,
            },
        };
        rows.push(row);
        // Ctrl-C: the table holds the cases run so far.
        if interrupted {
            break;
        }
    }
    let table = SweepTable {
        scenario: base.name.clone(),
        mode: flier.mode,
        key: swept.key.clone(),
        predicted_limit: predicted_limit(base, &swept.key),
        rows,
    };
    write_table(out_dir, &table)?;
    draw_sweep(out_dir, &table, figure)?;
    Ok(table)
}

/// The figure a sweep plots against the swept value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SweepFigure {
    FinalSpread,
    PeakSpread,
    TrackingRms,
    LinksLost,
}

impl SweepFigure {
    fn of(self, row: &SweepRow) -> f64 {
        match self {
            SweepFigure::FinalSpread => row.final_spread_m,
            SweepFigure::PeakSpread => row.peak_spread_m,
            SweepFigure::TrackingRms => row.tracking_rms_m,
            SweepFigure::LinksLost => row.links_lost as f64,
        }
    }

    fn label(self) -> &'static str {
        match self {
            SweepFigure::FinalSpread => "final altitude spread, m",
            SweepFigure::PeakSpread => "peak altitude spread, m",
            SweepFigure::TrackingRms => "worst RMS tracking error, m",
            SweepFigure::LinksLost => "links lost",
        }
    }
}

fn write_table(out_dir: &Path, table: &SweepTable) -> Result<(), SweepError> {
    let write = |name: &str, body: &[u8]| {
        let path = out_dir.join(name);
        std::fs::File::create(&path)
            .and_then(|mut f| f.write_all(body))
            .map_err(|source| SweepError::Write { path, source })
    };
    let mut csv = format!(
        "{},run,outcome,final_spread_m,peak_spread_m,tracking_rms_m,links_lost,first_link_loss_s\n",
        table.key
    );
    for row in &table.rows {
        csv.push_str(&format!(
            "{},{},{},{},{},{},{},{}\n",
            row.value,
            row.run,
            row.outcome,
            row.final_spread_m,
            row.peak_spread_m,
            row.tracking_rms_m,
            row.links_lost,
            row.first_link_loss_s
                .map(|t| t.to_string())
                .unwrap_or_default()
        ));
    }
    write(SWEEP_CSV, csv.as_bytes())?;
    let json = serde_json::to_vec_pretty(table).map_err(|e| SweepError::Write {
        path: out_dir.join(SWEEP_JSON),
        source: e.into(),
    })?;
    write(SWEEP_JSON, &json)
}

fn draw_sweep(out_dir: &Path, table: &SweepTable, figure: SweepFigure) -> Result<(), SweepError> {
    let points: Vec<(f64, f64)> = table
        .rows
        .iter()
        .map(|row| {
            // A diverged case's figure is infinite: drawn at the clip.
            let y = figure.of(row);
            (
                row.value,
                if y.is_finite() { clipped(y) } else { PLOT_CLIP },
            )
        })
        .collect();
    let markers: Vec<(f64, String)> = table
        .predicted_limit
        .map(|limit| (limit, format!("design's margin {limit:.1}")))
        .into_iter()
        .collect();
    draw_xy_plot(
        &out_dir.join(SWEEP_PLOT),
        &format!(
            "{}: {} against {}",
            table.scenario,
            figure.label(),
            table.key
        ),
        &table.key,
        &format!("{} (clipped at {PLOT_CLIP:e})", figure.label()),
        &[(table.scenario.clone(), points)],
        &markers,
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_and_lists_parse_and_bad_ones_are_named() {
        let swept = SweptKey::parse("network.delay_ms=0:10:30").expect("range");
        assert_eq!(swept.key, "network.delay_ms");
        assert_eq!(swept.values, vec![0.0, 10.0, 20.0, 30.0]);
        let fine = SweptKey::parse("network.loss.p=0.05:0.05:0.45").expect("range");
        assert_eq!(fine.values[2], 0.15, "no float noise: {:?}", fine.values);
        assert_eq!(fine.values.len(), 9);
        let list = SweptKey::parse("comm_range_m=3,4.5").expect("list");
        assert_eq!(list.values, vec![3.0, 4.5]);
        for bad in ["delay", "=1", "k=1:0:3", "k=3:1:1", "k=a,b", "k=1:2"] {
            assert!(SweptKey::parse(bad).is_err(), "{bad}");
        }
        let err = SweptKey::parse("k=0:1e-9:10")
            .expect_err("too many")
            .to_string();
        assert!(err.contains("at most"), "{err}");
    }

    #[test]
    fn set_key_creates_tables_and_keeps_integers() {
        let text = "duration_s = 1.0\n[network]\nseed = 3\n";
        let out = set_key(text, Path::new("s.toml"), "network.seed", 7.0).expect("set");
        assert!(out.contains("seed = 7"), "{out}");
        let out = set_key(text, Path::new("s.toml"), "network.delay_ms", 20.0).expect("set");
        assert!(out.contains("delay_ms = 20.0"), "{out}");
        let out = set_key(text, Path::new("s.toml"), "soak.interval_s", 2.0).expect("new table");
        assert!(
            out.contains("[soak]") && out.contains("interval_s = 2.0"),
            "{out}"
        );
        let err = set_key(text, Path::new("s.toml"), "duration_s.x", 1.0).expect_err("not a table");
        assert!(
            err.to_string().contains("`duration_s` is not a table"),
            "{err}"
        );
    }
}
