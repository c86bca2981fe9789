//! Looking at the fleets running on this machine: `list`, `status` ([`status`]), `stop`; and
//! `clean` (in the runtime: [`runtime::transport::clean_stale_resources`]).

use std::time::{Duration, Instant};

use serde::Serialize;

pub mod status;

/// One running fleet, as `coordinator list` shows it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FleetListing {
    pub fleet: String,
    /// Agents with a live iceoryx2 node on this machine.
    pub agents: usize,
    pub coordinator_pid: Option<u32>,
    /// Seconds since the coordinator process started.
    pub uptime_s: Option<f64>,
    /// For a fleet across hosts whose coordinator runs here: which agents fly where (the
    /// coordinator's own host first, as `host: null`). Empty for a fleet on one host.
    pub hosts: Vec<HostAgents>,
    /// The host this machine is to the fleet, when a `coordinator host` process flies some of
    /// its agents here (its coordinator is elsewhere).
    pub this_host: Option<String>,
}

/// The agents of a fleet across hosts that fly on one host.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HostAgents {
    /// As the hosts file names it; `None`: the coordinator's own host.
    pub host: Option<String>,
    pub agents: Vec<usize>,
}

/// Every fleet with a live coordinator, agent or host node, sorted by name.
pub fn live_fleets() -> Vec<FleetListing> {
    runtime::transport::live_fleets()
        .into_iter()
        .map(|f| FleetListing {
            uptime_s: f.coordinator_pid.and_then(process_uptime_s),
            hosts: f
                .coordinator_pid
                .map(|_| hosts_of(&f.name))
                .unwrap_or_default(),
            fleet: f.name,
            agents: f.agents,
            coordinator_pid: f.coordinator_pid,
            this_host: f.host,
        })
        .collect()
}

/// Which agents of `fleet` fly where, from its description; empty for a fleet on one host or
/// one that does not say (still starting, say).
fn hosts_of(fleet: &str) -> Vec<HostAgents> {
    let Ok(node) =
        runtime::transport::create_node(&ipc_types::names::status_node(fleet, std::process::id()))
    else {
        return Vec::new();
    };
    let Ok(info) = status::read_info(&node, fleet) else {
        return Vec::new();
    };
    let Ok(placement) = status::placement(fleet, &info, info.agent_count as usize) else {
        return Vec::new();
    };
    if placement.iter().all(Option::is_none) {
        return Vec::new();
    }
    let mut hosts: Vec<HostAgents> = Vec::new();
    for (index, host) in placement.into_iter().enumerate() {
        match hosts.iter_mut().find(|h| h.host == host) {
            Some(entry) => entry.agents.push(index + 1),
            None => hosts.push(HostAgents {
                host,
                agents: vec![index + 1],
            }),
        }
    }
    // The coordinator's own host first.
    hosts.sort_by_key(|h| h.host.is_some());
    hosts
}

/// Seconds since process `pid` started, to the hundredth.
fn process_uptime_s(pid: u32) -> Option<f64> {
    let age_s = runtime::procfs::process_age_s(runtime::procfs::Pid::Of(pid))?;
    Some((age_s * 100.0).round() / 100.0)
}

/// Why `coordinator stop` could not stop a fleet.
#[derive(Debug, thiserror::Error)]
pub enum StopError {
    #[error("fleet `{0}` is not running (see `coordinator list`)")]
    NotRunning(String),
    #[error("cannot signal coordinator pid {pid}: {source}")]
    Signal { pid: u32, source: std::io::Error },
    #[error("fleet `{fleet}` (coordinator pid {pid}) did not stop within {seconds:.0} s")]
    StillRunning {
        fleet: String,
        pid: u32,
        seconds: f64,
    },
}

/// SIGINT to the fleet's coordinator (as Ctrl-C: it keeps its records), then wait until its
/// node is gone. Returns the coordinator's pid.
pub fn stop_fleet(fleet: &str, wait: Duration) -> Result<u32, StopError> {
    let node = ipc_types::names::coordinator_node(fleet);
    let Some(pid) = runtime::transport::live_node_pid(&node) else {
        return Err(StopError::NotRunning(fleet.to_string()));
    };
    // SAFETY: kill(2) with a pid iceoryx2 reported for a live node.
    if unsafe { libc::kill(pid as libc::pid_t, libc::SIGINT) } != 0 {
        let source = std::io::Error::last_os_error();
        return Err(StopError::Signal { pid, source });
    }
    let deadline = Instant::now() + wait;
    while runtime::transport::live_node_pid(&node).is_some() {
        if Instant::now() > deadline {
            return Err(StopError::StillRunning {
                fleet: fleet.to_string(),
                pid,
                seconds: wait.as_secs_f64(),
            });
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(pid)
}
