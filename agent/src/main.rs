//! `agent`: one quadrotor of a fleet, in its own process. Normally started by
//! `coordinator run`; it can be started by hand for custom setups.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use agent::process::{run_agent, AgentExit, AgentOptions};
use clap::Parser;

/// One quadrotor agent of a fleet: publishes its state, hears its neighbours over iceoryx2,
/// and flies the scenario's law until the coordinator says stop.
///
/// Example: agent --fleet demo --id 2 --scenario scenarios/paper-case2-cooperative.toml
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    /// Fleet name: namespaces every service, so fleets on one machine never mix.
    #[arg(long)]
    fleet: String,
    /// This agent's number in the scenario (from 1).
    #[arg(long)]
    id: usize,
    /// Scenario file (TOML), the same the coordinator runs.
    #[arg(long)]
    scenario: PathBuf,
    /// Pin the loop to this core.
    #[arg(long)]
    core: Option<usize>,
    /// Ask for SCHED_FIFO at this priority, mlockall and /dev/cpu_dma_latency = 0.
    #[arg(long)]
    rt_priority: Option<i32>,
    /// Write the loop's timing histograms here at the end.
    #[arg(long)]
    timing_file: Option<PathBuf>,
    /// Give up when the coordinator is silent this many seconds (before start, in lockstep,
    /// and after the last tick).
    #[arg(long, default_value_t = 30.0)]
    coordinator_timeout_s: f64,
    /// Append each interval's timing histograms to this HdrHistogram interval log (realtime).
    #[arg(long)]
    interval_log: Option<PathBuf>,
    /// Length of one interval of --interval-log, in seconds.
    #[arg(long, default_value_t = 10.0)]
    report_interval_s: f64,
    /// Get SIGTERM when the parent process dies (the coordinator passes this).
    #[arg(long)]
    exit_with_parent: bool,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    if cli.exit_with_parent {
        if let Err(e) = agent::rt::exit_with_parent() {
            eprintln!("agent {}: NOT applied: {e}", cli.id);
        }
    }
    let options = AgentOptions {
        fleet: cli.fleet,
        agent_id: cli.id,
        scenario: cli.scenario,
        core: cli.core,
        realtime_priority: cli.rt_priority,
        timing_file: cli.timing_file,
        coordinator_timeout: Duration::from_secs_f64(cli.coordinator_timeout_s.max(0.0)),
        interval_log: cli.interval_log,
        report_interval: Duration::from_secs_f64(cli.report_interval_s.max(0.001)),
    };
    match run_agent(&options, |line| eprintln!("{line}")) {
        Ok(AgentExit::Stopped) => ExitCode::SUCCESS,
        Ok(AgentExit::Terminated) => ExitCode::from(130),
        Err(error) => {
            eprintln!("error: {error}");
            ExitCode::from(2)
        }
    }
}
