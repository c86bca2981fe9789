//! Why a fleet run failed.

use std::path::PathBuf;

use runtime::transport::TransportError;

use records::writer::OutputError;

/// Why a fleet run failed.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Live(#[from] live::ServeError),
    #[error("fleet `{fleet}` is already running (coordinator pid {pid}); pick another --fleet or stop it")]
    FleetRunning { fleet: String, pid: u32 },
    #[error("the agent binary {} does not exist (build the workspace: cargo build --release --workspace)", .0.display())]
    NoAgentBinary(PathBuf),
    #[error("starting agent {agent_id}: {source}")]
    Spawn {
        agent_id: usize,
        source: std::io::Error,
    },
    #[error("agent {agent_id} exited before the end of the run ({status})")]
    AgentDied { agent_id: usize, status: String },
    #[error("restarting agent {agent_id}: {source}")]
    Restart {
        agent_id: usize,
        source: std::io::Error,
    },
    #[error("agents {} did not come up within {seconds:.0} s", control::design::agent_list(.missing))]
    StartupTimeout { missing: Vec<usize>, seconds: f64 },
    #[error("the fleet fell behind: the last record tick had not arrived {seconds:.1} s after the scenario's end")]
    FellBehind { seconds: f64 },
    #[error(transparent)]
    Hosts(#[from] hosts::HostsError),
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error(transparent)]
    Output(#[from] OutputError),
    #[error(transparent)]
    Records(#[from] records::sink::SinkError),
}
