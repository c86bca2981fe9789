//! The fleet's iceoryx2 services, opened the same way by agents and the coordinator.
//!
//! Limits are sized from the scenario (the defaults stop at 8 subscribers and 2 publishers per
//! service) and the configuration is built in code, so that every process of a fleet agrees
//! whatever `iceoryx2.toml` its working directory holds. A service created with smaller limits
//! cannot be opened with larger ones, so every process computes them with [`FleetSizing`].

use std::fmt::Debug;

use iceoryx2::node::{NodeCreationFailure, NodeView};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::subscriber::SubscriberCreateError;
use iceoryx2::port::update_connections::ConnectionFailure;
use iceoryx2::port::{LoanError, ReceiveError, SendError};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use iceoryx2::service::service_name::ServiceNameError;
use ipc_types::names;

use scenario::Scenario;

pub type Ipc = ipc::Service;
/// The same shared memory as [`Ipc`], its ports `Send` and `Sync` (behind a mutex): for a port
/// used from another library's threads, such as the state bridge's publishers, which Zenoh's
/// callback drives. Its ports connect to [`Ipc`]'s of the same service.
pub type SharedIpc = ipc_threadsafe::Service;
pub type Pub<T> = Publisher<Ipc, T, ()>;
pub type SharedPub<T> = Publisher<SharedIpc, T, ()>;
pub type Sub<T> = Subscriber<Ipc, T, ()>;
pub type Service<T> = PortFactory<Ipc, T, ()>;

/// What iceoryx2 refused: one variant per operation, each carrying that operation's own error
/// enum (match on it to tell its cases apart).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Iceoryx2Error {
    #[error("invalid iceoryx2 node name: {source}")]
    NodeName { source: SemanticStringError },
    #[error("invalid iceoryx2 service name: {source}")]
    ServiceName { source: ServiceNameError },
    #[error("cannot create iceoryx2 node: {source}")]
    Node { source: NodeCreationFailure },
    #[error("{}", service_error_text(source))]
    Service {
        source: PublishSubscribeOpenOrCreateError,
    },
    #[error("cannot create a publisher: {source}")]
    Publisher { source: PublisherCreateError },
    #[error("cannot create a subscriber: {source}")]
    Subscriber { source: SubscriberCreateError },
    #[error("cannot loan a sample: {source}")]
    Loan { source: LoanError },
    #[error("cannot send: {source}")]
    Send { source: SendError },
    #[error("cannot receive: {source}")]
    Receive { source: ReceiveError },
    #[error("cannot deliver the history to new subscribers: {source}")]
    Connect { source: ConnectionFailure },
}

/// Why a port of the fleet could not be set up or used: iceoryx2's error, with the node or
/// service it happened on.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{name}`: {error}")]
pub struct TransportError {
    /// The iceoryx2 node or service name.
    pub name: String,
    #[source]
    pub error: Iceoryx2Error,
}

impl Iceoryx2Error {
    /// This error on node or service `name`.
    pub fn on(self, name: &str) -> TransportError {
        TransportError {
            name: name.to_string(),
            error: self,
        }
    }
}

/// Only a payload of another type, size or alignment is refused with `IncompatibleTypes`: that
/// is what a process built from another version of the message types meets.
fn service_error_text(error: &PublishSubscribeOpenOrCreateError) -> String {
    use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
    match error {
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            PublishSubscribeOpenError::IncompatibleTypes,
        ) => format!(
            "cannot open the service: {error} (its payload type differs from this build's: a \
             process built from another version of the message types is refused this way)"
        ),
        _ => format!("cannot open the service: {error}"),
    }
}

/// The environment variable naming the iceoryx2 domain a process belongs to (unset: the
/// default one). Processes of different domains on one machine share nothing, not even
/// `/dev/shm` names: a fleet across hosts is tested on one machine with one domain per host, so
/// that only the link between the hosts joins them.
pub const DOMAIN_VARIABLE: &str = "QUADFLEET_DOMAIN";

/// Whether `domain` can name an iceoryx2 domain: the rule of a host's name (a host's domain is
/// named after it in the tests).
pub fn is_valid_domain(domain: &str) -> bool {
    scenario::hosts::is_host_name(domain)
}

/// An invalid [`DOMAIN_VARIABLE`].
#[derive(Debug, thiserror::Error)]
#[error("{DOMAIN_VARIABLE}=`{0}` is not a domain name: use 1 to 32 of a-z, 0-9, `_` or `-`, or leave it unset for this machine's default domain")]
pub struct DomainError(pub String);

/// Whether [`DOMAIN_VARIABLE`] is unset, empty or a valid domain: the coordinator refuses to
/// start otherwise (a mistyped domain must not put a host's processes in the default one).
pub fn check_domain() -> Result<(), DomainError> {
    match std::env::var(DOMAIN_VARIABLE) {
        Ok(domain) if !domain.is_empty() && !is_valid_domain(&domain) => Err(DomainError(domain)),
        _ => Ok(()),
    }
}

/// This process's domain, from [`DOMAIN_VARIABLE`]; `None` for the default domain (an unset or
/// empty value; an invalid one too, which the coordinator refuses with [`check_domain`] before
/// anything starts: its agents inherit a checked value).
pub fn domain() -> Option<String> {
    std::env::var(DOMAIN_VARIABLE)
        .ok()
        .filter(|domain| is_valid_domain(domain))
}

/// Connections of gone publishers a subscriber keeps until their last samples are read.
/// iceoryx2's default, 128, makes every subscriber allocate 128 connection slots of about
/// 3.6 KiB up front (476 KiB a subscriber, resident under `mlockall`: an agent's four took
/// 1.9 MiB, the coordinator's one per agent 119 MiB at 256 agents). A fleet's publishers go
/// away one process at a time (a kill, a restart); beyond this many at once iceoryx2 first
/// drops expired connections already read, then (warning) unread ones. At least
/// `subscriber_max_borrowed_samples` (2), which keeps a borrowed sample's connection.
pub const EXPIRED_CONNECTIONS_PER_SUBSCRIBER: usize = 8;

/// The iceoryx2 configuration every process of a fleet uses, set in code.
pub fn fleet_config() -> Config {
    domain_config(domain().as_deref())
}

/// The prefix of every file of domain `domain` (shared memory in /dev/shm among them).
fn domain_prefix(domain: &str) -> String {
    format!("iox2_{domain}_")
}

/// Where domain `domain` keeps its service and node directories and its sockets.
fn domain_root(domain: &str) -> String {
    format!("/tmp/iceoryx2/{domain}/")
}

/// The configuration of domain `domain` (`None`: the default one).
fn domain_config(domain: Option<&str>) -> Config {
    // Before anything of iceoryx2's: its defaults read the global configuration.
    quiet_global_config();
    let mut config = Config::default();
    if let Some(domain) = domain {
        // Both the file prefix and the root path: shared memory, sockets and the service and
        // node directories all move.
        if let (Ok(prefix), Ok(root)) = (
            FileName::new(domain_prefix(domain).as_bytes()),
            iceoryx2::prelude::Path::new(domain_root(domain).as_bytes()),
        ) {
            config.global.prefix = prefix;
            config.global.set_root_path(&root);
        }
    }
    config
        .defaults
        .publish_subscribe
        .subscriber_expired_connection_buffer = EXPIRED_CONNECTIONS_PER_SUBSCRIBER;
    // Clean what crashed processes left whenever a node or port is created or opened.
    config.global.node.cleanup_dead_nodes_on_creation = true;
    config.global.node.cleanup_dead_nodes_on_destruction = true;
    config.global.service.cleanup_dead_nodes_on_open = true;
    config
}

/// iceoryx2 falls back to its global configuration in a few places (cleaning a dead node whose
/// details are gone); initialise that one quietly with the defaults instead of letting it warn
/// about a missing config file in every process.
pub(crate) fn quiet_global_config() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        crate::transport_log::install();
        let level = match iceoryx2_log::get_log_level() {
            0 => LogLevel::Trace,
            1 => LogLevel::Debug,
            2 => LogLevel::Info,
            3 => LogLevel::Warn,
            4 => LogLevel::Error,
            _ => LogLevel::Fatal,
        };
        set_log_level(LogLevel::Error);
        let _ = Config::global_config();
        set_log_level(level);
    });
}

/// Create a node; our own code handles SIGINT/SIGTERM (iceoryx2's handling would only start
/// at its first wait call).
pub fn create_node(name: &str) -> Result<Node<Ipc>, TransportError> {
    create_node_with(name, &fleet_config())
}

/// Create an agent's node: as [`create_node`], but the agent does not look for dead nodes
/// itself. With every agent checking every node of the fleet when it created its node and
/// again when it opened each service the whole fleet shares (reference, links, commands,
/// records), a fleet's start-up grew with the square of its size: at 128 agents each agent
/// checked about 520 nodes, four file operations apiece. The processes that start agents clean
/// instead ([`clean_stale_resources`]): the coordinator before a fleet starts, after an agent
/// ends and before its restart, and at the end; a host before it starts agents and when a
/// fleet ends.
pub fn create_agent_node(name: &str) -> Result<Node<Ipc>, TransportError> {
    let mut config = fleet_config();
    config.global.node.cleanup_dead_nodes_on_creation = false;
    config.global.node.cleanup_dead_nodes_on_destruction = false;
    config.global.service.cleanup_dead_nodes_on_open = false;
    create_node_with(name, &config)
}

/// Create a node whose ports may be used from any thread ([`SharedIpc`]), otherwise as
/// [`create_node`].
pub fn create_shared_node(name: &str) -> Result<Node<SharedIpc>, TransportError> {
    create_node_with(name, &fleet_config())
}

fn create_node_with<S: iceoryx2::service::Service>(
    name: &str,
    config: &Config,
) -> Result<Node<S>, TransportError> {
    let node_name =
        NodeName::new(name).map_err(|source| Iceoryx2Error::NodeName { source }.on(name))?;
    NodeBuilder::new()
        .name(&node_name)
        .config(config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<S>()
        .map_err(|source| Iceoryx2Error::Node { source }.on(name))
}

/// Limits of every service of a fleet, derived from its scenario only.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FleetSizing {
    pub agent_count: usize,
    /// The most agents that hear any one agent.
    pub max_listeners_per_agent: usize,
}

/// Spare ports per service: a restarted process may overlap its dead predecessor, and tools
/// (`iox2`, `coordinator status`) may attach.
const SPARE_PORTS: usize = 4;
/// Record samples buffered for the coordinator per agent. A subscriber's buffer is per
/// publisher (one queue per connection), and each publisher's segment holds max_subscribers
/// times it: sized n x 256 as it once was, 256 agents mapped 63 MB each, 16 GB in all, which
/// `mlockall` then faulted in for most of a minute before the fleet could start.
pub const RECORD_BUFFER_PER_AGENT: usize = 256;

impl FleetSizing {
    pub fn from_scenario(scenario: &Scenario) -> Self {
        let n = scenario.agent_count();
        let mut listeners = vec![0usize; n];
        for i in 0..n {
            for j in scenario.listened_agents(i) {
                listeners[j] += 1;
            }
        }
        Self {
            agent_count: n,
            max_listeners_per_agent: listeners.into_iter().max().unwrap_or(0),
        }
    }
}

fn service_name(name: &str) -> Result<ServiceName, TransportError> {
    ServiceName::new(name).map_err(|source| Iceoryx2Error::ServiceName { source }.on(name))
}

/// Open or create a publish-subscribe service with explicit limits.
fn open_service<S: iceoryx2::service::Service, T: Debug + ZeroCopySend>(
    node: &Node<S>,
    name: &str,
    publishers: usize,
    subscribers: usize,
    buffer: usize,
    history: usize,
) -> Result<PortFactory<S, T, ()>, TransportError> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .max_publishers(publishers)
        .max_subscribers(subscribers)
        .max_nodes(publishers + subscribers + SPARE_PORTS)
        .subscriber_max_buffer_size(buffer)
        .history_size(history)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|source| Iceoryx2Error::Service { source }.on(name))
}

/// The services of one fleet, opened lazily by name.
pub struct FleetServices<'a, S: iceoryx2::service::Service = Ipc> {
    pub node: &'a Node<S>,
    pub fleet: &'a str,
    pub sizing: FleetSizing,
}

impl<S: iceoryx2::service::Service> FleetServices<'_, S> {
    /// Agent `agent_id`'s state stream: its neighbours and the coordinator subscribe; a late
    /// subscriber gets the latest state from the history.
    pub fn agent_state(
        &self,
        agent_id: usize,
    ) -> Result<PortFactory<S, ipc_types::AgentStateMsg, ()>, TransportError> {
        open_service(
            self.node,
            &names::agent_state(self.fleet, agent_id),
            1 + SPARE_PORTS,
            self.sizing.max_listeners_per_agent + 1 + SPARE_PORTS,
            // The coordinator drains it each tick in lockstep; neighbours take the latest.
            4,
            1,
        )
    }
}

impl FleetServices<'_> {
    pub fn records(&self) -> Result<Service<ipc_types::AgentStateMsg>, TransportError> {
        let n = self.sizing.agent_count;
        open_service(
            self.node,
            &names::records(self.fleet),
            n + SPARE_PORTS,
            1 + SPARE_PORTS,
            RECORD_BUFFER_PER_AGENT,
            0,
        )
    }

    pub fn reference(&self) -> Result<Service<ipc_types::ReferenceMsg>, TransportError> {
        self.broadcast(&names::reference(self.fleet), 4)
    }

    /// The link mask: each one is the whole mask (8 KiB for 256 agents), so a reader wants only
    /// the newest, and every subscriber's buffer holds one. A buffer of four made the
    /// coordinator's data segment 3.2 MiB, resident in every agent under `mlockall`.
    pub fn links(&self) -> Result<Service<ipc_types::LinkMaskMsg>, TransportError> {
        self.broadcast(&names::links(self.fleet), 1)
    }

    pub fn commands(&self) -> Result<Service<ipc_types::CommandMsg>, TransportError> {
        let n = self.sizing.agent_count;
        open_service(
            self.node,
            &names::commands(self.fleet),
            1 + SPARE_PORTS,
            n + SPARE_PORTS,
            // Commands must not be lost: Start, then one SetBlocked per event, then Stop.
            64,
            1,
        )
    }

    /// A subscriber to each of the fleet's `agent_count` state streams.
    pub fn state_subscribers(
        &self,
        agent_count: usize,
    ) -> Result<StateSubscribers, TransportError> {
        let mut subscribers = Vec::with_capacity(agent_count);
        let mut names = Vec::with_capacity(agent_count);
        for id in 1..=agent_count {
            let name = names::agent_state(self.fleet, id);
            subscribers.push(subscriber(&self.agent_state(id)?, &name, 4)?);
            names.push(name);
        }
        Ok(StateSubscribers { subscribers, names })
    }

    /// The fleet's description, for tools: sized without the scenario, since the scenario's
    /// path is what a tool learns from it.
    pub fn info(&self) -> Result<Service<ipc_types::FleetInfoMsg>, TransportError> {
        open_service(
            self.node,
            &names::info(self.fleet),
            1 + SPARE_PORTS,
            16,
            1,
            1,
        )
    }

    /// Coordinator to every agent, latest value, each subscriber buffering at most `buffer`.
    fn broadcast<T: Debug + ZeroCopySend>(
        &self,
        name: &str,
        buffer: usize,
    ) -> Result<Service<T>, TransportError> {
        open_service(
            self.node,
            name,
            1 + SPARE_PORTS,
            self.sizing.agent_count + SPARE_PORTS,
            buffer,
            1,
        )
    }
}

pub fn publisher<S: iceoryx2::service::Service, T: Debug + ZeroCopySend>(
    service: &PortFactory<S, T, ()>,
    name: &str,
) -> Result<Publisher<S, T, ()>, TransportError> {
    service
        .publisher_builder()
        .create()
        .map_err(|source| Iceoryx2Error::Publisher { source }.on(name))
}

pub fn subscriber<T: Debug + ZeroCopySend>(
    service: &Service<T>,
    name: &str,
    buffer: usize,
) -> Result<Sub<T>, TransportError> {
    service
        .subscriber_builder()
        .buffer_size(buffer)
        .create()
        .map_err(|source| Iceoryx2Error::Subscriber { source }.on(name))
}

/// Send a copy of `value`; the payloads are small plain data.
pub fn send<S: iceoryx2::service::Service, T: Debug + ZeroCopySend + Copy>(
    publisher: &Publisher<S, T, ()>,
    value: T,
    name: &str,
) -> Result<(), TransportError> {
    publisher
        .send_copy(value)
        .map(|_| ())
        .map_err(|source| Iceoryx2Error::Send { source }.on(name))
}

/// Hand every waiting sample on `subscriber` to `on_sample`, oldest first.
pub fn drain<T: Debug + ZeroCopySend + Copy>(
    subscriber: &Sub<T>,
    name: &str,
    mut on_sample: impl FnMut(T),
) -> Result<(), TransportError> {
    loop {
        let sample = subscriber
            .receive()
            .map_err(|source| Iceoryx2Error::Receive { source }.on(name))?;
        match sample {
            Some(sample) => on_sample(*sample.payload()),
            None => return Ok(()),
        }
    }
}

/// Whether a state message read from agent `from_agent`'s service (1-based) can be used: it
/// names that agent, its plant state and integral are finite, and its sequence number moves
/// past `newest_seen` (the newest sequence number already taken from that service, if any).
/// Every reader of state messages (the agents, the coordinator's range emulation and its
/// record collector) refuses by this one rule.
pub fn plausible_state(
    msg: &ipc_types::AgentStateMsg,
    from_agent: usize,
    newest_seen: Option<u64>,
) -> bool {
    msg.agent_id as usize == from_agent
        && msg.plant.iter().chain(&msg.integral).all(|v| v.is_finite())
        && newest_seen.is_none_or(|sequence| msg.sequence > sequence)
}

/// A subscriber to every agent's state stream, with the service names, indexed by agent
/// (from 0): what the coordinator and the tools watch.
pub struct StateSubscribers {
    pub subscribers: Vec<Sub<ipc_types::AgentStateMsg>>,
    pub names: Vec<String>,
}

impl StateSubscribers {
    /// Every waiting state of every agent, oldest first per agent: `on_state(index, msg)`.
    pub fn drain(
        &self,
        on_state: impl FnMut(usize, ipc_types::AgentStateMsg),
    ) -> Result<(), TransportError> {
        self.drain_some(0..self.subscribers.len(), on_state)
    }

    /// As [`StateSubscribers::drain`], for the agents of indices `agents` only.
    pub fn drain_some(
        &self,
        agents: std::ops::Range<usize>,
        mut on_state: impl FnMut(usize, ipc_types::AgentStateMsg),
    ) -> Result<(), TransportError> {
        let ports = self.subscribers.iter().zip(&self.names).enumerate();
        for (index, (subscriber, name)) in ports.skip(agents.start).take(agents.len()) {
            drain(subscriber, name, |msg| on_state(index, msg))?;
        }
        Ok(())
    }
}

/// The newest sample waiting on `subscriber`, and how many older ones were passed over.
pub fn latest<T: Debug + ZeroCopySend + Copy>(
    subscriber: &Sub<T>,
    name: &str,
) -> Result<(Option<T>, usize), TransportError> {
    let mut newest = None;
    let mut skipped = 0;
    loop {
        match subscriber.receive() {
            Ok(Some(sample)) => {
                if newest.is_some() {
                    skipped += 1;
                }
                newest = Some(*sample.payload());
            }
            Ok(None) => return Ok((newest, skipped)),
            Err(source) => return Err(Iceoryx2Error::Receive { source }.on(name)),
        }
    }
}

/// Remove what dead processes of any fleet left behind (nodes and their ports). Returns the
/// number of dead nodes cleaned.
pub fn clean_stale_resources() -> usize {
    clean_stale_resources_of(&fleet_config())
}

/// Remove what the processes of domain `domain`, all ended, left behind, and the domain's
/// directory: for a domain made for one run (`bench transport`'s echo side across the Zenoh
/// tunnel), whose processes this one started and reaped.
pub fn remove_ended_domain(domain: &str) {
    if !is_valid_domain(domain) {
        return;
    }
    clean_stale_resources_of(&domain_config(Some(domain)));
    let _ = std::fs::remove_dir_all(domain_root(domain));
    // What iceoryx2 keeps in /dev/shm for a domain as long as it exists (its global management
    // file, 16 bytes) carries the domain's prefix.
    let prefix = domain_prefix(domain);
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        for entry in entries.flatten() {
            if entry.file_name().to_string_lossy().starts_with(&prefix) {
                let _ = std::fs::remove_file(entry.path());
            }
        }
    }
}

fn clean_stale_resources_of(config: &Config) -> usize {
    let mut dead = Vec::new();
    let _ = Node::<Ipc>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
        CallbackProgression::Continue
    });
    dead.into_iter()
        .filter(|view| view.clone().try_remove_stale_resources().is_ok())
        .count()
}

/// The process id of a live node called `node_name`, if there is one.
pub fn live_node_pid(node_name: &str) -> Option<u32> {
    let config = fleet_config();
    let mut pid = None;
    let _ = Node::<Ipc>::list(&config, |state| {
        if let NodeState::Alive(view) = &state {
            let matches = view
                .details()
                .as_ref()
                .is_some_and(|d| d.name().as_str() == node_name);
            if matches {
                pid = view.id().pid::<Ipc>().ok().map(|p| p.value() as u32);
                return CallbackProgression::Stop;
            }
        }
        CallbackProgression::Continue
    });
    pid
}

/// The iceoryx2 nodes (alive or dead) and services of `fleet` present on this machine.
pub fn fleet_resources(fleet: &str) -> (Vec<String>, Vec<String>) {
    use iceoryx2::service::Service as _;
    let config = fleet_config();
    let mut nodes = Vec::new();
    let _ = Node::<Ipc>::list(&config, |state| {
        let details = match &state {
            NodeState::Alive(view) => view.details().clone(),
            NodeState::Dead(view) => view.details().clone(),
            _ => None,
        };
        if let Some(details) = details {
            let name = details.name().as_str().to_string();
            if names::fleet_of(&name) == Some(fleet) {
                nodes.push(name);
            }
        }
        CallbackProgression::Continue
    });
    let mut services = Vec::new();
    let _ = Ipc::list(&config, |service| {
        let name = service.static_details.name().as_str().to_string();
        if names::fleet_of(&name) == Some(fleet) {
            services.push(name);
        }
        CallbackProgression::Continue
    });
    (nodes, services)
}

/// A fleet with live processes on this machine, from iceoryx2's node listing.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LiveFleet {
    pub name: String,
    pub coordinator_pid: Option<u32>,
    pub agents: usize,
    /// The host this machine is to the fleet, when a `coordinator host` process flies some of
    /// its agents here.
    pub host: Option<String>,
}

/// Every fleet with a live coordinator or agent node, sorted by name.
pub fn live_fleets() -> Vec<LiveFleet> {
    let config = fleet_config();
    let mut fleets: Vec<LiveFleet> = Vec::new();
    let _ = Node::<Ipc>::list(&config, |state| {
        let NodeState::Alive(view) = &state else {
            return CallbackProgression::Continue;
        };
        let Some(details) = view.details() else {
            return CallbackProgression::Continue;
        };
        let name = details.name().as_str();
        let Some(fleet) = names::fleet_of(name) else {
            return CallbackProgression::Continue;
        };
        let index = match fleets.iter().position(|f| f.name == fleet) {
            Some(i) => i,
            None => {
                fleets.push(LiveFleet {
                    name: fleet.to_string(),
                    coordinator_pid: None,
                    agents: 0,
                    host: None,
                });
                fleets.len() - 1
            }
        };
        if name == names::coordinator_node(fleet) {
            fleets[index].coordinator_pid = view.id().pid::<Ipc>().ok().map(|p| p.value() as u32);
        } else if name.starts_with(&format!("{}{fleet}/agent/", names::PREFIX)) {
            fleets[index].agents += 1;
        } else if let Some(host) = name.strip_prefix(&format!("{}{fleet}/host/", names::PREFIX)) {
            fleets[index].host = Some(host.to_string());
        }
        CallbackProgression::Continue
    });
    fleets.sort_by(|a, b| a.name.cmp(&b.name));
    fleets
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_state_is_plausible_only_from_its_own_agent_finite_and_new() {
        let mut msg = ipc_types::AgentStateMsg::zeroed();
        msg.agent_id = 3;
        msg.sequence = 10;
        assert!(plausible_state(&msg, 3, None));
        assert!(plausible_state(&msg, 3, Some(9)));
        assert!(
            !plausible_state(&msg, 3, Some(10)),
            "an old sequence number"
        );
        assert!(!plausible_state(&msg, 2, None), "another agent's id");
        let mut broken = msg;
        broken.integral[1] = f64::NAN;
        assert!(!plausible_state(&broken, 3, None), "a non-finite integral");
        let mut broken = msg;
        broken.plant[0] = f64::INFINITY;
        assert!(
            !plausible_state(&broken, 3, None),
            "a non-finite plant state"
        );
    }
}
