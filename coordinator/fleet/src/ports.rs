//! The coordinator's iceoryx2 ports: reference, links, commands, info out; states and records in.

use std::path::Path;

use iceoryx2::port::update_connections::UpdateConnections;
use ipc_types::{
    names, AgentStateMsg, CommandKind, CommandMsg, FleetInfoMsg, LinkMaskMsg, ReferenceMsg, RunMode,
};
use runtime::transport::{self, Iceoryx2Error, Pub, StateSubscribers, Sub, TransportError};
use scenario::Scenario;

use launch::RunOptions;

/// The coordinator's ports.
pub(super) struct Ports {
    pub(super) states: StateSubscribers,
    pub(super) records: Sub<AgentStateMsg>,
    pub(super) reference: Pub<ReferenceMsg>,
    pub(super) links: Pub<LinkMaskMsg>,
    pub(super) commands: Pub<CommandMsg>,
    pub(super) info: Pub<FleetInfoMsg>,
    pub(super) info_msg: FleetInfoMsg,
    /// The services' names, made once: a send's error names its service, and the loop must not
    /// build a name on every send.
    pub(super) names: ServiceNames,
    pub(super) command_sequence: u64,
    pub(super) mode: RunMode,
}

/// The names of the services the coordinator publishes on.
pub(super) struct ServiceNames {
    reference: String,
    links: String,
    commands: String,
    info: String,
}

impl ServiceNames {
    pub(super) fn of(fleet: &str) -> Self {
        Self {
            reference: names::reference(fleet),
            links: names::links(fleet),
            commands: names::commands(fleet),
            info: names::info(fleet),
        }
    }
}

impl Ports {
    pub(super) fn command(
        &mut self,
        kind: CommandKind,
        tick: u64,
        fill: impl FnOnce(&mut CommandMsg),
    ) -> Result<(), TransportError> {
        let mut command = CommandMsg::new(kind, self.mode, self.command_sequence, tick);
        fill(&mut command);
        self.command_sequence += 1;
        transport::send(&self.commands, command, &self.names.commands)
    }

    /// Hand the fleet's description to tools that attached since the last call (a publisher
    /// delivers its history to a new subscriber only when it sends or updates connections).
    pub(super) fn serve_info(&self) -> Result<(), TransportError> {
        self.info
            .update_connections()
            .map_err(|source| Iceoryx2Error::Connect { source }.on(&self.names.info))
    }

    /// Say what this fleet is (again, with the start time once it is known).
    pub(super) fn publish_info(&mut self, start_time_ns: u64) -> Result<(), TransportError> {
        self.info_msg.start_time_ns = start_time_ns;
        transport::send(&self.info, self.info_msg, &self.names.info)
    }

    /// The reference r(t) of `tick`, for the leader (and whoever else listens).
    pub(super) fn publish_reference(
        &self,
        scenario: &Scenario,
        tick: u64,
    ) -> Result<(), TransportError> {
        let reference = ReferenceMsg {
            tick,
            values: scenario.reference_for_tick(tick),
        };
        transport::send(&self.reference, reference, &self.names.reference)
    }

    pub(super) fn publish_links(&self, mask: &LinkMaskMsg) -> Result<(), TransportError> {
        let name = &self.names.links;
        let sample = self
            .links
            .loan_uninit()
            .map_err(|source| Iceoryx2Error::Loan { source }.on(name))?;
        sample
            .write_payload(*mask)
            .send()
            .map(|_| ())
            .map_err(|source| Iceoryx2Error::Send { source }.on(name))
    }
}

/// The fleet's description for tools (`coordinator status`); paths too long to fit are left
/// empty.
pub(super) fn fleet_info(
    scenario: &Scenario,
    options: &RunOptions,
    out_dir: &Path,
) -> FleetInfoMsg {
    let absolute = |path: &Path| {
        std::fs::canonicalize(path)
            .ok()
            .and_then(|p| FleetInfoMsg::path_field(&p.to_string_lossy()))
            .unwrap_or([0; ipc_types::PATH_BYTES])
    };
    FleetInfoMsg {
        coordinator_pid: std::process::id(),
        agent_count: scenario.agent_count() as u32,
        loop_rate_hz: scenario.loop_rate_hz,
        duration_s: scenario.duration_s,
        time_scale: options.time_scale,
        start_time_ns: 0,
        scenario_path: absolute(&scenario.source),
        out_dir: absolute(out_dir),
        hosts_path: options
            .hosts
            .as_ref()
            .map_or([0; ipc_types::PATH_BYTES], |plan| absolute(&plan.source)),
    }
}

/// Take every agent's newest valid state. A state with non-finite values, another agent's id
/// or a sequence number that does not move forward is refused; returns how many were.
pub(super) fn poll_states(
    ports: &Ports,
    latest: &mut [Option<AgentStateMsg>],
) -> Result<u64, TransportError> {
    poll_states_of(ports, latest, 0..latest.len())
}

/// As [`poll_states`], for the agents of indices `agents` only.
pub(super) fn poll_states_of(
    ports: &Ports,
    latest: &mut [Option<AgentStateMsg>],
    agents: std::ops::Range<usize>,
) -> Result<u64, TransportError> {
    let mut rejected = 0;
    ports.states.drain_some(agents, |i, msg| {
        let valid = runtime::transport::plausible_state(&msg, i + 1, latest[i].map(|l| l.sequence));
        if valid {
            latest[i] = Some(msg);
        } else {
            rejected += 1;
        }
    })?;
    Ok(rejected)
}
