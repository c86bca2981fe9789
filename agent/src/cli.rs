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
        if self.exit_with_parent {
            if let Err(e) = runtime::rt::exit_with_parent() {
                eprintln!("agent {}: NOT applied: {e}", self.id);
            }
        }
        let options = AgentOptions {
            fleet: self.fleet,
            agent_id: self.id,
            scenario: self.scenario,
            core: self.core,
            realtime: runtime::rt::RealtimeSettings {
                fifo_priority: self.rt_priority,
                lock_memory: self.lock_memory,
                hold_cpu_dma_latency: self.cpu_dma_latency,
            },
            timing_file: self.timing_file,
            link_counts_file: self.link_counts_file,
            coordinator_timeout: Duration::from_secs_f64(self.coordinator_timeout_s.max(0.0)),
            interval_log: self.interval_log,
            report_interval: Duration::from_secs_f64(self.report_interval_s.max(0.001)),
            rejoin: self.rejoin,
            watch_coordinator: !self.exit_with_parent,
            agents_elsewhere: self.agents_elsewhere,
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
}
