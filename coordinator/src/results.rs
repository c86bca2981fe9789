//! Looking at finished runs: `coordinator report`, `plot` and `compare` read a run directory
//! (summary.json, the copied scenario.toml, the records) and print or draw it again.

use std::path::{Path, PathBuf};

use scenario::{Scenario, ScenarioError};
use serde_json::{json, Value};

use crate::output::{SCENARIO_FILE, SUMMARY_FILE};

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
    #[error("{}: not valid JSON: {source}", path.display())]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("the scenario of run {}: {source}", dir.display())]
    Scenario { dir: PathBuf, source: ScenarioError },
}

/// A finished run, as its directory holds it.
#[derive(Debug, Clone)]
pub struct RunDir {
    pub dir: PathBuf,
    pub summary: Value,
    /// `soak-report.json`, for a soak.
    pub soak: Option<Value>,
}

fn read_json(path: &Path) -> Result<Value, RunDirError> {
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
        let soak_path = dir.join("soak-report.json");
        Ok(RunDir {
            dir: dir.to_path_buf(),
            summary: read_json(&summary_path)?,
            soak: soak_path
                .is_file()
                .then(|| read_json(&soak_path))
                .transpose()?,
        })
    }

    /// The scenario the run flew: its copy in the run directory, else the original file.
    pub fn scenario(&self) -> Result<Scenario, RunDirError> {
        let copy = self.dir.join(SCENARIO_FILE);
        let path = if copy.is_file() {
            copy
        } else {
            PathBuf::from(self.summary["source"].as_str().unwrap_or_default())
        };
        Scenario::load(&path).map_err(|source| RunDirError::Scenario {
            dir: self.dir.clone(),
            source,
        })
    }

    pub fn label(&self) -> String {
        self.dir.file_name().map_or_else(
            || self.dir.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        )
    }
}

fn number(value: &Value, digits: usize) -> String {
    value
        .as_f64()
        .map_or("-".to_string(), |v| format!("{v:.digits$}"))
}

/// `coordinator report`: the run's summary as tables.
pub fn report_text(run: &RunDir) -> String {
    let s = &run.summary;
    let mut out = format!(
        "run {}: scenario `{}`, {} agents, {} s at {} Hz, controller {}\n",
        run.dir.display(),
        s["scenario"].as_str().unwrap_or("?"),
        s["agent_count"],
        s["duration_s"],
        s["loop_rate_hz"],
        s["controller"].as_str().unwrap_or("?"),
    );
    match s["first_link_loss_s"].as_f64() {
        Some(t) => {
            let lost: Vec<String> = s["links_lost"]
                .as_array()
                .map(|pairs| pairs.iter().map(|p| format!("{}-{}", p[0], p[1])).collect())
                .unwrap_or_default();
            out.push_str(&format!(
                "links: first lost at t = {t} s; lost at least once: {} ({} events)\n",
                lost.join(", "),
                s["link_events"]
            ));
        }
        None => out.push_str("links: none lost\n"),
    }
    out.push_str(&format!(
        "closest approach {} m; altitude spread max {} m, final {} m; {} record ticks\n\n",
        number(&s["min_pairwise_distance_m"], 3),
        number(&s["max_consensus_disagreement_m"], 3),
        number(&s["final_consensus_disagreement_m"], 4),
        s["record_ticks"],
    ));
    out.push_str(&format!(
        "{:<6} {:>16} {:>14} {:>15} {:>11} {:>15}\n",
        "agent", "final error m", "rms error m", "control effort", "thrust sat", "min distance m"
    ));
    for a in s["agents"].as_array().into_iter().flatten() {
        out.push_str(&format!(
            "{:<6} {:>16} {:>14} {:>15} {:>11} {:>15}\n",
            a["id"].to_string(),
            number(&a["final_tracking_error_m"], 4),
            number(&a["rms_tracking_error_m"], 4),
            number(&a["control_effort"], 2),
            a["thrust_saturations"].to_string(),
            number(&a["min_distance_to_others_m"], 3),
        ));
    }
    if s.get("timing").is_some_and(|t| t.get("fleet").is_some()) {
        out.push_str(&crate::report::timing_table(&s["timing"]));
    }
    if let Some(faults) = s["faults"].as_array().filter(|f| !f.is_empty()) {
        out.push_str("\nfaults:\n");
        for f in faults {
            out.push_str(&format!(
                "  {:>9} s (t = {} s) agent {}: {}: {}\n",
                number(&f["wall_s"], 3),
                number(&f["sim_t_s"], 3),
                f["agent"],
                f["kind"].as_str().unwrap_or("?"),
                f["detail"].as_str().unwrap_or(""),
            ));
        }
    }
    if let Some(soak) = &run.soak {
        let verdict = if soak["pass"].as_bool() == Some(true) {
            "PASS"
        } else {
            "FAIL"
        };
        out.push_str(&format!(
            "\nsoak: {verdict} after {} s; worst interval lateness p99 {} us, overrun rate {}, rss growth {} KiB\n",
            number(&soak["wall_s"], 0),
            number(&soak["worst_interval_lateness_p99_us"], 1),
            number(&soak["overrun_rate"], 5),
            number(&soak["rss_growth_kib"], 0),
        ));
        for failure in soak["failures"].as_array().into_iter().flatten() {
            out.push_str(&format!("  - {}\n", failure.as_str().unwrap_or("?")));
        }
    }
    out
}

/// One compared figure: its name and each run's value.
struct Row {
    name: &'static str,
    a: Option<f64>,
    b: Option<f64>,
    digits: usize,
}

fn mean_over_agents(summary: &Value, key: &str) -> Option<f64> {
    let values: Vec<f64> = summary["agents"]
        .as_array()?
        .iter()
        .filter_map(|a| a[key].as_f64())
        .collect();
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

fn sum_over_agents(summary: &Value, key: &str) -> Option<f64> {
    let values = summary["agents"].as_array()?;
    Some(values.iter().filter_map(|a| a[key].as_f64()).sum())
}

fn compare_rows(a: &Value, b: &Value) -> Vec<Row> {
    let both = |name, digits, f: &dyn Fn(&Value) -> Option<f64>| Row {
        name,
        a: f(a),
        b: f(b),
        digits,
    };
    vec![
        both("first link loss (s)", 3, &|s| {
            s["first_link_loss_s"].as_f64()
        }),
        both("links lost at least once", 0, &|s| {
            s["links_lost"].as_array().map(|l| l.len() as f64)
        }),
        both("link events", 0, &|s| s["link_events"].as_f64()),
        both("closest approach (m)", 3, &|s| {
            s["min_pairwise_distance_m"].as_f64()
        }),
        both("max altitude spread (m)", 3, &|s| {
            s["max_consensus_disagreement_m"].as_f64()
        }),
        both("final altitude spread (m)", 4, &|s| {
            s["final_consensus_disagreement_m"].as_f64()
        }),
        both("mean rms tracking error (m)", 4, &|s| {
            mean_over_agents(s, "rms_tracking_error_m")
        }),
        both("mean final tracking error (m)", 4, &|s| {
            mean_over_agents(s, "final_tracking_error_m")
        }),
        both("total control effort", 2, &|s| {
            sum_over_agents(s, "control_effort")
        }),
        both("wake lateness p99 (us)", 1, &|s| {
            s["timing"]["fleet"]["wake_lateness_ns"]["p99"]
                .as_f64()
                .map(|ns| ns / 1e3)
        }),
        both("deadline overruns", 0, &|s| {
            s["timing"]["fleet"]["deadline_overruns"].as_f64()
        }),
    ]
}

/// `coordinator compare`: two runs' figures side by side, with B - A.
pub fn compare_text(a: &RunDir, b: &RunDir) -> String {
    let (label_a, label_b) = (a.label(), b.label());
    let mut out = format!(
        "A = {} ({})\nB = {} ({})\n\n{:<32} {:>14} {:>14} {:>14}\n",
        a.dir.display(),
        a.summary["scenario"].as_str().unwrap_or("?"),
        b.dir.display(),
        b.summary["scenario"].as_str().unwrap_or("?"),
        "",
        short(&label_a),
        short(&label_b),
        "B - A"
    );
    for row in compare_rows(&a.summary, &b.summary) {
        let cell = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.*}", row.digits));
        let delta = row.a.zip(row.b).map(|(x, y)| y - x);
        out.push_str(&format!(
            "{:<32} {:>14} {:>14} {:>14}\n",
            row.name,
            cell(row.a),
            cell(row.b),
            cell(delta)
        ));
    }
    out
}

fn short(label: &str) -> String {
    if label.chars().count() <= 14 {
        label.to_string()
    } else {
        let tail: String = label
            .chars()
            .rev()
            .take(13)
            .collect::<Vec<_>>()
            .into_iter()
            .rev()
            .collect();
        format!("~{tail}")
    }
}

pub fn compare_json(a: &RunDir, b: &RunDir) -> Value {
    let rows: Vec<Value> = compare_rows(&a.summary, &b.summary)
        .into_iter()
        .map(|r| json!({ "figure": r.name, "a": r.a, "b": r.b, "b_minus_a": r.a.zip(r.b).map(|(x, y)| y - x) }))
        .collect();
    json!({ "a": a.dir, "b": b.dir, "figures": rows })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compare_rows_take_differences_and_skip_missing_figures() {
        let a = json!({"first_link_loss_s": 80.44, "links_lost": [[4, 5]], "link_events": 2,
            "agents": [{"rms_tracking_error_m": 1.0}, {"rms_tracking_error_m": 3.0}]});
        let b = json!({"first_link_loss_s": null, "links_lost": [], "link_events": 0,
            "agents": [{"rms_tracking_error_m": 0.5}, {"rms_tracking_error_m": 0.5}]});
        let rows = compare_rows(&a, &b);
        let row = |name: &str| rows.iter().find(|r| r.name == name).expect("row");
        assert_eq!(row("first link loss (s)").b, None);
        assert_eq!(row("links lost at least once").a, Some(1.0));
        assert_eq!(row("mean rms tracking error (m)").a, Some(2.0));
        assert_eq!(row("mean rms tracking error (m)").b, Some(0.5));
        assert_eq!(row("wake lateness p99 (us)").a, None);
    }
}
