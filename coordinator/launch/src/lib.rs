//! What a fleet run is told ([`RunOptions`]) and how it starts an agent process from it
//! ([`spawn_agent`], with the agent's typed command line). Both the fleet here and a host
//! process that flies agents for another host's coordinator start from this.

pub mod policy;
pub mod supervise;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use ipc_types::names::FleetName;
use ipc_types::RunMode;
use runtime::agent_command::{AgentCli, DEFAULT_COORDINATOR_TIMEOUT_S};
use runtime::rt;
use scenario::Scenario;

use crate::supervise::{Injection, RestartPolicy};
use records::timing_path;

/// How long a run waits for every agent to come up, and for every host to answer, before it
/// is refused.
pub const DEFAULT_STARTUP_TIMEOUT: Duration = Duration::from_secs(30);

/// How to run a fleet.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub fleet: FleetName,
    pub mode: RunMode,
    /// Simulated seconds per wall second (realtime).
    pub time_scale: f64,
    /// Agents are spread over these cores, round robin.
    pub cores: Vec<usize>,
    /// Real-time settings: SCHED_FIFO and mlockall for the agents; `/dev/cpu_dma_latency`
    /// is held by the caller, once for the machine.
    pub realtime: rt::RealtimeSettings,
    pub agent_binary: PathBuf,
    /// How long to wait for every agent to come up and every host to answer.
    pub startup_timeout: Duration,
    /// Spread the agents' loop phases over one period (realtime).
    pub phase_groups: u32,
    /// Survey the host's pauses on the fleet's cores before the clock starts, and start it
    /// where they would delay the agents' deadlines least (realtime; `runtime::host_pauses`).
    pub place_phase: bool,
    /// Each agent appends its timing histograms every this long to
    /// `timing/agent-<id>.hlog` (realtime).
    pub report_interval: Duration,
    /// What happens to an agent process that fails during a realtime run.
    pub restart: RestartPolicy,
    /// An agent that publishes nothing for this long (wall time) is taken for hung, killed,
    /// and handled by the restart policy (realtime).
    pub hang_timeout: Duration,
    /// Faults to cause during the run (realtime).
    pub injections: Vec<Injection>,
    /// Agents run by another program than `agent_binary` (the fault-test agents), by id.
    pub agent_programs: BTreeMap<usize, PathBuf>,
    /// Also write the run as `run.mcap`.
    pub mcap: bool,
    /// Serve the run live to Foxglove (`--live`), bound before the run starts.
    pub live: Option<live::LiveServer>,
    /// Agents that fly on other hosts (`run --hosts`); `None`: every agent flies here.
    pub hosts: Option<scenario::hosts::HostsPlan>,
    /// Agents that fly on another host than the agents this process starts.
    pub agents_elsewhere: Vec<usize>,
    /// Ask each other host (`hosts`) to run the host probe beside its agents; its figures
    /// come home in `timing.hosts` (`soak`, `bench fleet`).
    pub host_probes: bool,
}

impl RunOptions {
    /// Options with the defaults for everything but the fleet name, mode and agent binary.
    pub fn new(fleet: FleetName, mode: RunMode, agent_binary: PathBuf) -> Self {
        Self {
            fleet,
            mode,
            time_scale: 1.0,
            cores: Vec::new(),
            realtime: rt::RealtimeSettings::default(),
            agent_binary,
            startup_timeout: DEFAULT_STARTUP_TIMEOUT,
            phase_groups: 1,
            place_phase: false,
            report_interval: Duration::from_secs(10),
            restart: RestartPolicy::Never,
            hang_timeout: Duration::from_millis(500),
            injections: Vec::new(),
            agent_programs: BTreeMap::new(),
            mcap: false,
            live: None,
            hosts: None,
            agents_elsewhere: Vec::new(),
            host_probes: false,
        }
    }

    /// Fly the agents that `plan` puts on other hosts there, the rest here.
    pub fn fly_on_hosts(&mut self, plan: scenario::hosts::HostsPlan) {
        self.agents_elsewhere = plan.hosts.iter().flat_map(|h| h.agents.clone()).collect();
        self.hosts = Some(plan);
    }
}

/// Start process number `incarnation` of agent `agent_id` (from 1 on, it rejoins), its files
/// in `timing_dir`. `coordinator host` starts its agents with this too.
pub fn spawn_agent(
    scenario: &Scenario,
    options: &RunOptions,
    timing_dir: &Path,
    agent_id: usize,
    incarnation: u32,
) -> std::io::Result<Child> {
    let program = options
        .agent_programs
        .get(&agent_id)
        .unwrap_or(&options.agent_binary);
    let core = runtime::rt::core_slot(&options.cores, agent_id - 1).map(|slot| options.cores[slot]);
    let command_line = AgentCli {
        fleet: options.fleet.clone(),
        id: agent_id,
        scenario: scenario.source.clone(),
        core,
        rt_priority: options.realtime.fifo_priority,
        lock_memory: options.realtime.lock_memory,
        // The coordinator holds /dev/cpu_dma_latency once for the whole fleet.
        cpu_dma_latency: false,
        timing_file: Some(timing_path(timing_dir, agent_id, incarnation, "timing")),
        link_counts_file: Some(timing_path(
            timing_dir,
            agent_id,
            incarnation,
            "network.csv",
        )),
        coordinator_timeout_s: DEFAULT_COORDINATOR_TIMEOUT_S,
        interval_log: Some(timing_path(timing_dir, agent_id, incarnation, "hlog")),
        report_interval_s: options.report_interval.as_secs_f64(),
        exit_with_parent: true,
        rejoin: incarnation > 0,
        agents_elsewhere: options.agents_elsewhere.clone(),
    };
    let mut command = Command::new(program);
    command.args(command_line.to_args()).stdin(Stdio::null());
    command.spawn()
}

/// The agent binary beside this program's (the coordinator and the agents are built into one
/// folder): `agent`, or for a coordinator of a build of its own named `NAME-coordinator`,
/// `NAME-agent` (the agents must know the laws the coordinator was built with).
pub fn agent_binary() -> std::io::Result<PathBuf> {
    let exe = std::env::current_exe()?;
    let dir = exe
        .parent()
        .ok_or_else(|| std::io::Error::other(format!("{} has no directory", exe.display())))?;
    let own_name = exe.file_name().and_then(|name| name.to_str()).unwrap_or("");
    Ok(dir.join(agent_binary_name(own_name)))
}

/// The agent program's name beside a coordinator named `coordinator_name`.
fn agent_binary_name(coordinator_name: &str) -> String {
    match coordinator_name.strip_suffix("-coordinator") {
        Some(build) if !build.is_empty() => format!("{build}-agent"),
        _ => "agent".to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::agent_binary_name;

    #[test]
    fn a_coordinator_of_its_own_build_starts_that_builds_agent() {
        assert_eq!(agent_binary_name("coordinator"), "agent");
        assert_eq!(
            agent_binary_name("finite-time-coordinator"),
            "finite-time-agent"
        );
        assert_eq!(agent_binary_name("-coordinator"), "agent");
        assert_eq!(agent_binary_name("launch-0123abcd"), "agent");
    }
}
