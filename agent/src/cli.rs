//! The agent's command line ([`AgentCli`], defined in `runtime` beside the coordinator that
//! writes it), run: shared by the `agent` binary and the fault-test agents (which are the
//! same agent with one fault added).

use std::process::ExitCode;
use std::time::Duration;

pub use runtime::agent_command::AgentCli;

use crate::process::{run_agent_with, AgentExit, AgentOptions};

/// Running the agent that a command line describes.
pub trait RunAgent {
    /// Run the agent as the command line says; the process's exit status.
    fn run(self) -> ExitCode;
    /// [`RunAgent::run`], calling `after_tick` after each realtime tick (the fault agents'
    /// hook).
    fn run_with(self, after_tick: impl FnMut(u64)) -> ExitCode;
}

impl RunAgent for AgentCli {
    fn run(self) -> ExitCode {
        self.run_with(|_| {})
    }

    fn run_with(self, after_tick: impl FnMut(u64)) -> ExitCode {
        runtime::transport_log::said_briefly(|| run_agent(self, after_tick))
    }
}

/// The agent's whole life, as the command line says.
fn run_agent(cli: AgentCli, after_tick: impl FnMut(u64)) -> ExitCode {
    if cli.exit_with_parent {
        if let Err(e) = runtime::rt::exit_with_parent() {
            eprintln!("agent {}: NOT applied: {e}", cli.id);
        }
    }
    let options = AgentOptions {
        fleet: cli.fleet,
        agent_id: cli.id,
        scenario: cli.scenario,
        core: cli.core,
        realtime: runtime::rt::RealtimeSettings {
            fifo_priority: cli.rt_priority,
            lock_memory: cli.lock_memory,
            hold_cpu_dma_latency: cli.cpu_dma_latency,
        },
        timing_file: cli.timing_file,
        link_counts_file: cli.link_counts_file,
        coordinator_timeout: Duration::from_secs_f64(cli.coordinator_timeout_s.max(0.0)),
        interval_log: cli.interval_log,
        report_interval: Duration::from_secs_f64(cli.report_interval_s.max(0.001)),
        rejoin: cli.rejoin,
        watch_coordinator: !cli.exit_with_parent,
        agents_elsewhere: cli.agents_elsewhere,
    };
    match run_agent_with(&options, |line| eprintln!("{line}"), after_tick) {
        Ok(AgentExit::Stopped) => ExitCode::SUCCESS,
        Ok(AgentExit::Terminated) => ExitCode::from(130),
        Err(error) => {
            eprintln!("error: {error}");
            ExitCode::from(2)
        }
    }
}
