//! `coordinator run`: the fleet as agent processes.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};

use launch::supervise::parse_duration;

use super::fleet_flags::{fleet_options, FleetArgs, HostsArgs, RestartArg};
use super::output::{
    finish_plots, load_scenario, parse_json_target, print_faults, print_run_warnings,
    print_summary_line, JsonTarget,
};
use super::progress::Progress;

/// `coordinator run`'s flags.
#[derive(clap::Args)]
pub struct RunArgs {
    /// Scenario file (TOML).
    pub scenario: PathBuf,
    /// Directory for the records, summary.json (with `timing`), timing/*.hgrm and plots.
    #[arg(long)]
    pub out: PathBuf,
    /// `realtime`: the agents' clocks drive the loop; `lockstep`: ticks advance when every
    /// agent has produced the previous one (byte-identical to `simulate`).
    #[arg(long, value_enum, default_value_t = Mode::Realtime)]
    pub mode: Mode,
    #[command(flatten)]
    pub fleet: FleetArgs,
    /// Take an --out directory that holds files but no finished run: remove the run files
    /// there first (a directory holding an earlier run is always emptied of its files).
    #[arg(long)]
    pub force: bool,
    /// Length of one interval of the agents' timing/agent-<id>.hlog interval logs, e.g. 10s
    /// or 500ms (a bare number is seconds; at least 1ms).
    #[arg(long, alias = "report-interval-s", value_parser = parse_report_interval, default_value = "10s")]
    pub report_interval: std::time::Duration,
    /// What happens to a failed agent process (realtime): `never` flies on without it,
    /// `on-failure` restarts it (see --max-restarts, --restart-backoff).
    #[arg(long, value_enum, default_value_t = RestartArg::Never)]
    pub restart: RestartArg,
    #[command(flatten)]
    pub hosts: HostsArgs,
    /// Skip the PNG plots.
    #[arg(long)]
    pub no_plots: bool,
    /// Print summary.json at the end instead of the text: on stdout (`--json`, `--json -`) or
    /// into FILE (`--json FILE`).
    #[arg(long, value_name = "FILE", num_args = 0..=1, default_missing_value = "-", value_parser = parse_json_target)]
    pub json: Option<JsonTarget>,
    /// No progress bar and no summary: a plain progress line now and then, and errors.
    #[arg(long)]
    pub quiet: bool,
}

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum Mode {
    Realtime,
    Lockstep,
}

/// An interval log's length: at least 1 ms (an agent cannot report more often than that).
pub fn parse_report_interval(text: &str) -> Result<std::time::Duration, String> {
    let length = parse_duration(text).map_err(|e| e.to_string())?;
    if length < std::time::Duration::from_millis(1) {
        return Err(format!("`{text}`: give an interval of at least 1ms"));
    }
    Ok(length)
}

/// `coordinator run`.
pub fn run(args: RunArgs) -> Result<ExitCode> {
    let quiet = args.quiet || JsonTarget::is_stdout(&args.json);
    let out = &args.out;
    let scenario = load_scenario(&args.scenario)?;
    let mode = match args.mode {
        Mode::Realtime => ipc_types::RunMode::Realtime,
        Mode::Lockstep => ipc_types::RunMode::Lockstep,
    };
    let (mut options, _cpu_dma_latency) =
        fleet_options(&args.fleet, &scenario, mode, args.restart, quiet)?;
    args.hosts.place(&args.fleet, &scenario, &mut options)?;
    records::prepare_run_dir(out, &scenario.source, args.force)?;
    options.report_interval = args.report_interval;
    let mut progress = Progress::new("run", scenario.duration_s, "s", quiet);
    let result = fleet::run_fleet(&scenario, &options, out, &mut progress);
    progress.finish();
    let result = result.with_context(|| {
        format!(
            "running fleet `{}` ({})",
            options.fleet,
            scenario.source.display()
        )
    })?;
    if !quiet {
        if result.interrupted {
            println!(
                "interrupted: {} record ticks kept in {}",
                result.summary.record_ticks,
                out.display()
            );
        }
        print_summary_line(&result.summary);
        if let Some(timing) = &result.summary.timing {
            print!("{}", records::tables::timing_table(timing));
        }
        print_faults(&result.faults);
    }
    for problem in &result.host_problems {
        eprintln!("warning: {problem}");
    }
    print_run_warnings(&result.summary);
    if let Some(warning) = result
        .summary
        .timing
        .as_ref()
        .and_then(|t| records::tables::fell_behind_warning(t, &scenario))
    {
        eprintln!("{warning}");
    }
    finish_plots(out, &scenario, args.no_plots, quiet);
    if !quiet {
        println!("records in {}", out.display());
    }
    if let Some(target) = &args.json {
        target.write(&result.summary)?;
    }
    let outcome = result.summary.outcome;
    print_outcome(&result);
    Ok(ExitCode::from(outcome.exit_code()))
}

/// What the outcome of a run means, when it is more than "completed".
fn print_outcome(result: &fleet::RunResult) {
    let failures = records::summary::failure_count(&result.faults);
    use records::summary::RunOutcome;
    match result.summary.outcome {
        RunOutcome::Completed | RunOutcome::Interrupted | RunOutcome::Diverged => {}
        RunOutcome::RecoveredAsPlanned => eprintln!(
            "recovered as planned: {failures} injected agent failure(s), each recovered (see \
             `faults` in summary.json)"
        ),
        RunOutcome::Recovered => eprintln!(
            "the run completed and every agent recovered, but not every one of the {failures} \
             agent failure(s) was injected (see `faults` in summary.json); exit status 3"
        ),
        RunOutcome::Failed if result.agents_down_at_end.is_empty() => eprintln!(
            "the run flew to its end, but {} record row(s) never came and no agent failure \
             explains them (see `timing.missing_record_rows` in summary.json); exit status 1",
            result
                .summary
                .timing
                .as_ref()
                .map_or(0, |t| t.missing_record_rows)
        ),
        RunOutcome::Failed => eprintln!(
            "the run completed, but {failures} agent failure(s) happened and agent(s) {} were \
             down at the end (see `faults` in summary.json)",
            result
                .agents_down_at_end
                .iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}
