//! The agent's command line, shared by the `agent` binary and the fault-test agents (which
//! are the same agent with one fault added).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use crate::process::{run_agent_with, AgentExit, AgentOptions};

/// One quadrotor agent of a fleet: publishes its state, hears its neighbours over iceoryx2,
/// and flies the scenario's law until the coordinator says stop.
///
/// Example: agent --fleet demo --id 2 --scenario scenarios/paper-case2-cooperative.toml
#[derive(Debug, Clone, clap::Parser)]
#[command(version, about)]
pub struct AgentCli {
    /// Fleet name: namespaces every service, so fleets on one machine never mix.
    #[arg(long)]
    pub fleet: String,
    /// This agent's number in the scenario (from 1).
    #[arg(long)]
    pub id: usize,
    /// Scenario file (TOML), the same the coordinator runs.
    #[arg(long)]
    pub scenario: PathBuf,
    /// Pin the loop to this core.
    #[arg(long)]
    pub core: Option<usize>,
    /// Run the loop SCHED_FIFO at this priority.
    #[arg(long)]
    pub rt_priority: Option<i32>,
    /// Lock all memory (mlockall), so the loop never page-faults.
    #[arg(long)]
    pub lock_memory: bool,
    /// Hold /dev/cpu_dma_latency at 0 while the agent runs (the coordinator holds it once for
    /// its whole fleet instead).
    #[arg(long)]
    pub cpu_dma_latency: bool,
    /// Write the loop's timing histograms here at the end.
    #[arg(long)]
    pub timing_file: Option<PathBuf>,
    /// Write what the emulated network did on each link this agent hears here at the end
    /// (only when the scenario's `[network]` delays or loses anything).
    #[arg(long)]
    pub link_counts_file: Option<PathBuf>,
    /// Give up when the coordinator is silent this many seconds (before start, in lockstep,
    /// and after the last tick).
    #[arg(long, default_value_t = 30.0)]
    pub coordinator_timeout_s: f64,
    /// Append each interval's timing histograms to this HdrHistogram interval log (realtime).
    #[arg(long)]
    pub interval_log: Option<PathBuf>,
    /// Length of one interval of --interval-log, in seconds.
    #[arg(long, default_value_t = 10.0)]
    pub report_interval_s: f64,
    /// Hold and exit when the parent process dies (the coordinator passes this).
    #[arg(long)]
    pub exit_with_parent: bool,
    /// A restarted agent: wait for the coordinator's Rejoin command and resume from the state
    /// it carries (the coordinator passes this when it restarts a failed agent).
    #[arg(long)]
    pub rejoin: bool,
    /// Agents that fly on another host (a fleet across hosts: their one-hop latency is also
    /// reported apart), e.g. 4,5.
    #[arg(long, value_delimiter = ',')]
    pub agents_elsewhere: Vec<usize>,
}

impl AgentCli {
    /// Run the agent as the command line says; the process's exit status.
    pub fn run(self) -> ExitCode {
        self.run_with(|_| {})
    }

    /// [`AgentCli::run`], calling `after_tick` after each realtime tick (the fault agents'
    /// hook).
    pub fn run_with(self, after_tick: impl FnMut(u64)) -> ExitCode {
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
