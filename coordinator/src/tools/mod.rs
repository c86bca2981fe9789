//! Looking at the fleets running on this machine: `list`, `status` ([`status`]), `stop`; and
//! `clean` (in the runtime: [`runtime::transport::clean_stale_resources`]).

use std::time::{Duration, Instant};

use serde::Serialize;

pub mod status;

/// One running fleet, as `coordinator list` shows it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FleetListing {
    pub fleet: String,
    /// Agents with a live iceoryx2 node.
    pub agents: usize,
    pub coordinator_pid: Option<u32>,
    /// Seconds since the coordinator process started.
    pub uptime_s: Option<f64>,
}

/// Every fleet with a live coordinator or agent node, sorted by name.
pub fn live_fleets() -> Vec<FleetListing> {
    runtime::transport::live_fleets()
        .into_iter()
        .map(|f| FleetListing {
            uptime_s: f.coordinator_pid.and_then(process_uptime_s),
            fleet: f.name,
            agents: f.agents,
            coordinator_pid: f.coordinator_pid,
        })
        .collect()
}

/// Seconds since process `pid` started, from /proc, to the clock tick.
fn process_uptime_s(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    let start_ticks: f64 = fields.get(19)?.parse().ok()?;
    // SAFETY: sysconf has no preconditions.
    let ticks_per_s = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64;
    let uptime: f64 = std::fs::read_to_string("/proc/uptime")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()?;
    Some(((uptime - start_ticks / ticks_per_s) * 100.0).round() / 100.0)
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
