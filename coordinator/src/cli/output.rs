//! What every command prints or writes the same way: `--json`, new files beside runs, errors, scenario and run warnings, the summary line and the plots.

use std::path::{Path, PathBuf};

use anyhow::Result;
use scenario::Scenario;

use records::summary::{FaultEvent, Summary};

/// Where `--json` sends its document: standard output (`--json`, `--json -`) or a file
/// (`--json FILE`), the same for every command.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum JsonTarget {
    Stdout,
    File(PathBuf),
}

/// A file a command is to write beside the runs it reads: its folder must exist, and it must not
/// be one of a run's own files.
pub fn parse_new_file(text: &str) -> Result<PathBuf, String> {
    let path = PathBuf::from(text);
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        if !dir.is_dir() {
            return Err(format!("the folder {} does not exist", dir.display()));
        }
    }
    records::refuse_run_file(&path).map_err(|e| e.to_string())?;
    Ok(path)
}

pub fn parse_json_target(text: &str) -> Result<JsonTarget, String> {
    Ok(match text {
        "-" => JsonTarget::Stdout,
        "" => return Err("give a file name, or - for stdout".to_string()),
        path => JsonTarget::File(parse_new_file(path)?),
    })
}

impl JsonTarget {
    /// Whether the document goes to stdout (the text output then stays off it).
    pub fn is_stdout(target: &Option<JsonTarget>) -> bool {
        matches!(target, Some(JsonTarget::Stdout))
    }

    /// Write `value` as one pretty-printed document.
    pub fn write(&self, value: &impl serde::Serialize) -> anyhow::Result<()> {
        use anyhow::Context;
        let text = serde_json::to_string_pretty(value)? + "\n";
        match self {
            JsonTarget::Stdout => {
                print!("{text}");
                Ok(())
            }
            JsonTarget::File(path) => std::fs::write(path, text)
                .with_context(|| format!("writing --json {}", path.display())),
        }
    }
}

/// The error and its causes on one line, leaving out a cause whose text an outer message
/// already carries (many of our errors name their source in their own message).
pub fn error_text(error: &anyhow::Error) -> String {
    let mut text = String::new();
    for cause in error.chain() {
        let cause = cause.to_string();
        if !text.contains(&cause) {
            if !text.is_empty() {
                text.push_str(": ");
            }
            text.push_str(&cause);
        }
    }
    text
}

/// Load a scenario that a command is about to fly, saying its warnings (on stderr) first.
pub fn load_scenario(path: &Path) -> Result<Scenario> {
    let scenario = Scenario::load(path)?;
    print_scenario_warnings(&scenario);
    Ok(scenario)
}

pub fn print_scenario_warnings(scenario: &Scenario) {
    for warning in &scenario.warnings {
        eprintln!("warning: {warning}");
    }
}

/// The physics warnings of a finished run, on stderr whatever else is printed.
pub fn print_run_warnings(summary: &Summary) {
    for warning in &summary.warnings {
        eprintln!("warning: {warning}");
    }
}

pub fn print_summary_line(summary: &Summary) {
    match summary.first_link_loss_s {
        Some(t) => println!(
            "first link loss at t = {t} s; links lost: {}",
            summary
                .links_lost
                .iter()
                .map(|[a, b]| format!("{a}-{b}"))
                .collect::<Vec<_>>()
                .join(", ")
        ),
        None => println!("no link was lost"),
    }
    for agent in &summary.agents {
        println!(
            "  agent {}: final tracking error {:.4} m, rms {:.4} m",
            agent.id, agent.final_tracking_error_m, agent.rms_tracking_error_m
        );
    }
    if let Some(live) = &summary.live {
        println!("{}", records::report::live_text(live));
    }
}

/// Plots are drawn after the records are safe on disk; failing to draw them is reported but
/// does not fail the run.
pub fn finish_plots(out: &Path, scenario: &Scenario, no_plots: bool, quiet: bool) {
    if no_plots {
        return;
    }
    // The records are on disk; Ctrl-C while drawing ends the command (`plot` redraws).
    runtime::rt::restore_default_termination();
    match plots::draw_run_plots(out, scenario) {
        Ok(plots) if !quiet => println!("plots: {}", plots_text(&plots)),
        Ok(_) => {}
        Err(e) => eprintln!("warning: plots not drawn: {e}"),
    }
}

pub fn plots_text(plots: &plots::RunPlots) -> String {
    if plots.flat_channels.is_empty() {
        plots.files.len().to_string()
    } else {
        format!("{} ({})", plots.files.len(), flat_text(plots))
    }
}

pub fn flat_text(plots: &plots::RunPlots) -> String {
    format!(
        "{} stayed at 0 for every agent and the reference: not drawn",
        plots.flat_channels.join(", ")
    )
}

pub fn print_faults(faults: &[FaultEvent]) {
    if faults.is_empty() {
        return;
    }
    println!("faults:");
    for f in faults {
        println!(
            "  {:>8.3} s (t = {:.3} s) agent {}: {}: {}",
            f.wall_s,
            f.sim_t_s,
            f.agent,
            f.kind.key(),
            f.detail
        );
    }
}
