//! `coordinator simulate`: the whole fleet in this process.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};

use super::output::{
    finish_plots, load_scenario, parse_json_target, print_run_warnings, print_summary_line,
    JsonTarget,
};
use super::progress::Progress;

/// `coordinator simulate`'s flags.
#[derive(clap::Args)]
pub struct SimulateArgs {
    /// Scenario file (TOML).
    pub scenario: PathBuf,
    /// Directory for trajectory.csv, links.csv, summary.json and the plots.
    #[arg(long)]
    pub out: PathBuf,
    /// Skip the PNG plots.
    #[arg(long)]
    pub no_plots: bool,
    /// Also write the run as run.mcap (Foxglove, ROS 2 tools).
    #[arg(long)]
    pub mcap: bool,
    #[command(flatten)]
    pub live: super::live::LiveArgs,
    /// With --live: simulated seconds per wall second to keep to [default: 1, real time].
    #[arg(long, requires = "live", value_parser = parse_time_scale)]
    pub time_scale: Option<f64>,
    /// Print summary.json at the end instead of the text: on stdout (`--json`, `--json -`) or
    /// into FILE (`--json FILE`).
    #[arg(long, value_name = "FILE", num_args = 0..=1, default_missing_value = "-", value_parser = parse_json_target)]
    pub json: Option<JsonTarget>,
    /// No progress bar and no summary: a plain progress line now and then, and errors.
    #[arg(long)]
    pub quiet: bool,
    /// Take an --out directory that holds files but no finished run: remove the run files
    /// there first (a directory holding an earlier run is always emptied of its files).
    #[arg(long)]
    pub force: bool,
}

/// `coordinator simulate`.
pub fn simulate(args: SimulateArgs) -> Result<ExitCode> {
    let quiet = args.quiet || JsonTarget::is_stdout(&args.json);
    let out = &args.out;
    let scenario = load_scenario(&args.scenario)?;
    let live = args.live.bind(quiet)?;
    records::prepare_run_dir(out, &scenario.source, args.force)?;
    let outputs = simulation::SimulateOutputs {
        mcap: args.mcap,
        pace: live.is_some().then(|| args.time_scale.unwrap_or(1.0)),
        live,
    };
    runtime::rt::install_termination_handler();
    let started = std::time::Instant::now();
    let mut progress = Progress::new("simulate", scenario.duration_s, "s", quiet);
    let summary = simulation::simulate(&scenario, out, &outputs, |t_s| {
        progress.set(t_s, &format!("t = {t_s:.1} s"));
    });
    progress.finish();
    let summary = summary.with_context(|| format!("writing the run into {}", out.display()))?;
    print_run_warnings(&summary);
    let elapsed = started.elapsed().as_secs_f64();
    if !quiet {
        println!(
            "simulated {} s of {} ({} agents) in {:.3} s ({:.0}x real time)",
            scenario.duration_s,
            scenario.name,
            scenario.agent_count(),
            elapsed,
            scenario.duration_s / elapsed.max(1e-9)
        );
        print_summary_line(&summary);
    }
    finish_plots(out, &scenario, args.no_plots, quiet);
    if !quiet {
        println!("records in {}", out.display());
    }
    if let Some(target) = &args.json {
        target.write(&summary)?;
    }
    if summary.interrupted {
        println!(
            "interrupted: {} record ticks kept in {}",
            summary.record_ticks,
            out.display()
        );
        return Ok(ExitCode::from(130));
    }
    Ok(ExitCode::SUCCESS)
}

/// `--time-scale`: a positive number.
pub fn parse_time_scale(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(scale) if scale.is_finite() && scale > 0.0 => Ok(scale),
        _ => Err(format!(
            "`{text}`: give a positive number of simulated seconds per wall second"
        )),
    }
}
