//! What an agent process is told to do ([`AgentOptions`]) and how it ended ([`AgentExit`]):
//! shared by the process's setup and its loop.

use std::path::PathBuf;
use std::time::Duration;

use ipc_types::names::FleetName;
use runtime::rt;

/// How an agent process is started.
#[derive(Debug, Clone)]
pub struct AgentOptions {
    pub fleet: FleetName,
    /// From 1, as in the scenario.
    pub agent_id: usize,
    pub scenario: PathBuf,
    pub core: Option<usize>,
    /// SCHED_FIFO, mlockall, /dev/cpu_dma_latency: each as asked.
    pub realtime: rt::RealtimeSettings,
    /// Where to leave the timing histograms at the end.
    pub timing_file: Option<PathBuf>,
    /// Where to leave the emulated network's counts per link at the end (a non-ideal
    /// `[network]` only).
    pub link_counts_file: Option<PathBuf>,
    /// Give up when the coordinator says nothing for this long.
    pub coordinator_timeout: Duration,
    /// Append every interval's histograms here (HdrHistogram interval log), realtime.
    pub interval_log: Option<PathBuf>,
    pub report_interval: Duration,
    /// A restarted agent: wait for the coordinator's Rejoin and resume from the state it
    /// carries, instead of starting the fleet from the scenario's initial state.
    pub rejoin: bool,
    /// Watch the coordinator's iceoryx2 node from a thread (for agents started by hand; a
    /// child of the coordinator learns of its death from the parent-death signal, and 64
    /// watchers scanning the node list would cost a tenth of a core).
    pub watch_coordinator: bool,
    /// Agents that fly on another host than this one (a fleet across hosts).
    pub agents_elsewhere: Vec<usize>,
}

/// How a run ended for this agent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AgentExit {
    /// The coordinator said stop.
    Stopped,
    /// SIGINT or SIGTERM.
    Terminated,
}
