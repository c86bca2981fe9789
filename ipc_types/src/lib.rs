//! The contract between the coordinator and agent processes: `#[repr(C)]` message types and
//! the service naming scheme. Nothing else lives here.
//!
//! Every type carries a versioned `#[type_name]`: iceoryx2 compares name, size and alignment
//! when a port opens a service, so a process built from another version of this contract is
//! refused (`IncompatibleTypes`) instead of misreading the bytes.

use iceoryx2::prelude::ZeroCopySend;

/// The largest fleet the transport is sized for.
pub const MAX_AGENTS: usize = 1024;
/// The most links (pairs of agents that some graph of a run links) the link mask holds:
/// 8 KiB of bits, a ring of 1,024 agents has 1,024 links, every pair of 362 agents 65,341.
pub const MAX_LINKS: usize = 65_536;
/// Plant states per agent: position, velocity, attitude, attitude rates.
pub const PLANT_STATES: usize = 12;
/// Tracked channels per agent: altitude, roll, pitch, yaw, then x and y (formation flight).
pub const CHANNELS: usize = 6;
/// Words of an agent bitset.
pub const AGENT_WORDS: usize = MAX_AGENTS / 64;
/// Words of a link bitset.
pub const LINK_WORDS: usize = MAX_LINKS / 64;

/// One agent's state at one tick, published after each tick on the agent's state service and,
/// at record ticks, on the fleet's record service.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quadfleet.AgentState.v2")]
pub struct AgentStateMsg {
    /// Agent number, from 1.
    pub agent_id: u32,
    /// [`AgentStateMsg::FLAG_READY`] and future flags.
    pub flags: u32,
    /// Counts every message this agent published on this service, from 0.
    pub sequence: u64,
    /// The state is the one at the start of this tick.
    pub tick: u64,
    /// CLOCK_MONOTONIC at send, nanoseconds.
    pub send_time_ns: u64,
    /// [x, y, z, x', y', z', phi, theta, psi, phi', theta', psi'].
    pub plant: [f64; PLANT_STATES],
    /// The controller's integral states xi, per channel (v2: x and y added).
    pub integral: [f64; CHANNELS],
    /// Running integral of the squared virtual inputs.
    pub control_effort: f64,
    /// Running count of ticks with a saturated thrust command.
    pub thrust_saturations: u64,
}

impl AgentStateMsg {
    /// Set on the tick-0 state once the agent holds the first state of every neighbour it
    /// hears: from then on it can compute tick 0 exactly as the simulator does.
    pub const FLAG_READY: u32 = 1;
    /// Set while the reference reaches this agent (it leads): the coordinator sees a change of
    /// leader in it.
    pub const FLAG_LEADER: u32 = 2;

    /// All fields zero (agent 0 does not exist, so this is never a valid state).
    pub const fn zeroed() -> Self {
        Self {
            agent_id: 0,
            flags: 0,
            sequence: 0,
            tick: 0,
            send_time_ns: 0,
            plant: [0.0; PLANT_STATES],
            integral: [0.0; CHANNELS],
            control_effort: 0.0,
            thrust_saturations: 0,
        }
    }
}

/// r(t) per channel, published by the coordinator.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quadfleet.Reference.v2")]
pub struct ReferenceMsg {
    /// The tick whose time the sample belongs to.
    pub tick: u64,
    /// Per channel (v2: x and y added).
    pub values: [f64; CHANNELS],
}

/// Which links are up, one bit per link: link k is the k-th pair of agents (a < b, from 0) in
/// the sorted list of the pairs some graph of the run links (`control::topology`'s
/// `link_pairs` of the run's union graph and `link_number`, which the coordinator and every
/// agent compute alike). A bit per link
/// rather than a matrix over agents: the mask stays 8 KiB at any fleet size, and an agent
/// reads only its own links' bits. (v2: was a 256 x 256 matrix.)
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quadfleet.LinkMask.v2")]
pub struct LinkMaskMsg {
    /// The tick whose positions decided this mask.
    pub tick: u64,
    /// Bit k of word k / 64: link k is up.
    pub up: [u64; LINK_WORDS],
}

impl LinkMaskMsg {
    pub fn all_up(tick: u64) -> Self {
        Self {
            tick,
            up: [u64::MAX; LINK_WORDS],
        }
    }

    pub fn is_up(&self, link: usize) -> bool {
        self.up[link / 64] & (1 << (link % 64)) != 0
    }

    pub fn set(&mut self, link: usize, up: bool) {
        let bit = 1u64 << (link % 64);
        if up {
            self.up[link / 64] |= bit;
        } else {
            self.up[link / 64] &= !bit;
        }
    }
}

/// What a [`CommandMsg`] asks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("quadfleet.CommandKind.v3")]
pub enum CommandKind {
    /// Begin the run: realtime agents start their clocks at `start_time_ns`.
    Start,
    /// Lockstep: every agent may compute tick `tick`.
    Tick,
    /// Stop and exit.
    Stop,
    /// The agents in `agents` are held by an obstacle from now on; the others are free.
    SetBlocked,
    /// Realtime: the restarted agents in `agents` join the running fleet, on the clock given
    /// by `start_time_ns`, `time_scale` and `phase_groups`, from the state in `resume`
    /// (their predecessor's last published state; their sequence continues after it).
    Rejoin,
    /// Nothing yet: the coordinator is still bringing the fleet up. Sent every second until
    /// Start, so that the first agents up know it is alive while a large fleet starts.
    Wait,
}

/// How the run is paced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("quadfleet.RunMode.v1")]
pub enum RunMode {
    /// The agents' own clocks drive the loop.
    Realtime,
    /// Ticks advance when every agent has produced the previous one.
    Lockstep,
}

/// A run command from the coordinator.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quadfleet.Command.v6")]
pub struct CommandMsg {
    pub kind: CommandKind,
    pub mode: RunMode,
    /// Start, realtime: the agents' loop phases fall into this many groups spread evenly over
    /// one period (`runtime::schedule::LoopSchedule`): 1 (or 0) puts every agent on the same
    /// phase, N (the agent count) gives each agent its own, agent i waking i/N of a period
    /// after agent 1. (v3: was a 0/1 flag.)
    pub phase_groups: u32,
    pub _padding: u32,
    pub sequence: u64,
    pub tick: u64,
    /// CLOCK_MONOTONIC instant of tick 0 (Start, realtime).
    pub start_time_ns: u64,
    /// Simulated seconds per wall second (Start, realtime).
    pub time_scale: f64,
    /// Bitset of agent indices: the blocked ones (SetBlocked), the rejoining ones (Rejoin).
    /// (v6: 1,024 agents.)
    pub agents: [u64; AGENT_WORDS],
    /// Rejoin: the state to resume from (v4: an `AgentState.v2`).
    pub resume: AgentStateMsg,
}

impl CommandMsg {
    pub fn new(kind: CommandKind, mode: RunMode, sequence: u64, tick: u64) -> Self {
        Self {
            kind,
            mode,
            phase_groups: 1,
            _padding: 0,
            sequence,
            tick,
            start_time_ns: 0,
            time_scale: 1.0,
            agents: [0; AGENT_WORDS],
            resume: AgentStateMsg::zeroed(),
        }
    }

    pub fn agent_flag(&self, index: usize) -> bool {
        self.agents[index / 64] & (1 << (index % 64)) != 0
    }

    pub fn set_agent_flag(&mut self, index: usize) {
        self.agents[index / 64] |= 1 << (index % 64);
    }
}

/// Bytes of a path in [`FleetInfoMsg`].
pub const PATH_BYTES: usize = 1024;

/// What a running fleet is, published by its coordinator (latest value kept for late
/// subscribers): how `coordinator status` finds the scenario and the run directory.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quadfleet.FleetInfo.v2")]
pub struct FleetInfoMsg {
    pub coordinator_pid: u32,
    pub agent_count: u32,
    pub loop_rate_hz: f64,
    pub duration_s: f64,
    pub time_scale: f64,
    /// CLOCK_MONOTONIC instant of tick 0; 0 while the fleet is starting up.
    pub start_time_ns: u64,
    /// Absolute path of the scenario file the agents read, UTF-8, NUL-padded.
    pub scenario_path: [u8; PATH_BYTES],
    /// Absolute path of the run directory, UTF-8, NUL-padded.
    pub out_dir: [u8; PATH_BYTES],
    /// Absolute path of the hosts file saying which agents fly on other hosts, UTF-8,
    /// NUL-padded; empty for a fleet on one host.
    pub hosts_path: [u8; PATH_BYTES],
}

impl FleetInfoMsg {
    /// `text` as a NUL-padded field, or `None` if it does not fit.
    pub fn path_field(text: &str) -> Option<[u8; PATH_BYTES]> {
        let bytes = text.as_bytes();
        if bytes.len() >= PATH_BYTES || bytes.contains(&0) {
            return None;
        }
        let mut field = [0u8; PATH_BYTES];
        field[..bytes.len()].copy_from_slice(bytes);
        Some(field)
    }

    /// The text of a NUL-padded field.
    pub fn path_text(field: &[u8; PATH_BYTES]) -> Option<&str> {
        let end = field.iter().position(|&b| b == 0).unwrap_or(PATH_BYTES);
        std::str::from_utf8(&field[..end]).ok()
    }
}

/// Service and node names, all under `quadfleet/<fleet>/` so that two fleets on one machine
/// never see each other's messages.
pub mod names {
    /// A fleet's name, checked once where it comes in (a flag, a scenario's name, a host's
    /// launch): 1 to 64 of `[A-Za-z0-9_-]`, so that it can stand in every service name.
    #[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
    pub struct FleetName(String);

    /// Why a text is not a fleet name.
    #[derive(Debug, Clone, PartialEq, Eq)]
    pub struct FleetNameError {
        pub name: String,
    }

    impl std::fmt::Display for FleetNameError {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            write!(
                f,
                "`{}` is not a fleet name: use 1 to {} letters, digits, `_` or `-`",
                self.name,
                FleetName::MAX_LEN
            )
        }
    }

    impl std::error::Error for FleetNameError {}

    impl FleetName {
        /// The longest fleet name, in characters.
        pub const MAX_LEN: usize = 64;

        /// Whether `c` may stand in a fleet name.
        fn allowed(c: char) -> bool {
            c.is_ascii_alphanumeric() || c == '_' || c == '-'
        }

        pub fn new(name: &str) -> Result<FleetName, FleetNameError> {
            let valid =
                !name.is_empty() && name.len() <= Self::MAX_LEN && name.chars().all(Self::allowed);
            if valid {
                Ok(FleetName(name.to_string()))
            } else {
                Err(FleetNameError {
                    name: name.to_string(),
                })
            }
        }

        /// The fleet name made from `name` (a scenario's, which may hold spaces): every
        /// other character becomes `-`, cut to 64.
        pub fn from_scenario_name(name: &str) -> FleetName {
            let mut fleet: String = name
                .chars()
                .map(|c| if Self::allowed(c) { c } else { '-' })
                .take(Self::MAX_LEN)
                .collect();
            if fleet.is_empty() {
                fleet.push_str("fleet");
            }
            FleetName(fleet)
        }

        pub fn as_str(&self) -> &str {
            &self.0
        }
    }

    impl std::str::FromStr for FleetName {
        type Err = FleetNameError;
        fn from_str(name: &str) -> Result<FleetName, FleetNameError> {
            FleetName::new(name)
        }
    }

    impl std::ops::Deref for FleetName {
        type Target = str;
        fn deref(&self) -> &str {
            &self.0
        }
    }

    impl std::fmt::Display for FleetName {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str(&self.0)
        }
    }

    impl PartialEq<str> for FleetName {
        fn eq(&self, other: &str) -> bool {
            self.0 == other
        }
    }

    impl PartialEq<FleetName> for String {
        fn eq(&self, other: &FleetName) -> bool {
            *self == other.0
        }
    }

    pub const PREFIX: &str = "quadfleet/";

    /// The state stream of agent `agent_id` (from 1).
    pub fn agent_state(fleet: &str, agent_id: usize) -> String {
        format!("{PREFIX}{fleet}/agent/{agent_id}/state")
    }

    /// The agent (from 1) whose state stream `name` is, if it is one of `fleet`'s.
    pub fn state_agent(fleet: &str, name: &str) -> Option<usize> {
        let id = name
            .strip_prefix(PREFIX)?
            .strip_prefix(fleet)?
            .strip_prefix("/agent/")?
            .strip_suffix("/state")?;
        id.parse().ok().filter(|&id| agent_state(fleet, id) == name)
    }

    /// Every agent's state at the record ticks, for the coordinator.
    pub fn records(fleet: &str) -> String {
        format!("{PREFIX}{fleet}/records")
    }

    pub fn reference(fleet: &str) -> String {
        format!("{PREFIX}{fleet}/reference")
    }

    pub fn links(fleet: &str) -> String {
        format!("{PREFIX}{fleet}/links")
    }

    pub fn commands(fleet: &str) -> String {
        format!("{PREFIX}{fleet}/commands")
    }

    pub fn info(fleet: &str) -> String {
        format!("{PREFIX}{fleet}/info")
    }

    /// A `coordinator status` watching the fleet.
    pub fn status_node(fleet: &str, pid: u32) -> String {
        format!("{PREFIX}{fleet}/status-{pid}")
    }

    pub fn agent_node(fleet: &str, agent_id: usize) -> String {
        format!("{PREFIX}{fleet}/agent/{agent_id}")
    }

    pub fn coordinator_node(fleet: &str) -> String {
        format!("{PREFIX}{fleet}/coordinator")
    }

    /// The `coordinator host` process of host `host`, flying some of the fleet's agents.
    pub fn host_node(fleet: &str, host: &str) -> String {
        format!("{PREFIX}{fleet}/host/{host}")
    }

    /// The link carrying the fleet's services to and from the other hosts, on host `host`.
    pub fn link_node(fleet: &str, host: &str) -> String {
        format!("{PREFIX}{fleet}/link/{host}")
    }

    /// The fleet a node or service name belongs to, if it is one of ours.
    pub fn fleet_of(name: &str) -> Option<&str> {
        name.strip_prefix(PREFIX)?.split('/').next()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn link_mask_sets_one_link() {
        let mut mask = LinkMaskMsg::all_up(0);
        mask.set(200, false);
        assert!(!mask.is_up(200));
        assert!(mask.is_up(199) && mask.is_up(201) && mask.is_up(MAX_LINKS - 1));
        mask.set(200, true);
        assert!(mask.is_up(200));
    }

    #[test]
    fn paths_round_trip_through_the_info_message() {
        let field = FleetInfoMsg::path_field("/runs/case 2/é").expect("fits");
        assert_eq!(FleetInfoMsg::path_text(&field), Some("/runs/case 2/é"));
        assert!(FleetInfoMsg::path_field(&"x".repeat(PATH_BYTES)).is_none());
    }

    #[test]
    fn names_are_namespaced_by_fleet() {
        assert_eq!(names::agent_state("a", 2), "quadfleet/a/agent/2/state");
        assert_eq!(names::fleet_of(&names::records("b-1")), Some("b-1"));
        assert_eq!(
            names::state_agent("a", &names::agent_state("a", 12)),
            Some(12)
        );
        for other in [
            names::agent_state("ab", 12),
            names::records("a"),
            "quadfleet/a/agent/012/state".to_string(),
            "quadfleet/a/agent/x/state".to_string(),
        ] {
            assert_eq!(names::state_agent("a", &other), None, "{other}");
        }
        assert!(names::FleetName::new("case2_test-7").is_ok());
        assert!(names::FleetName::new("a/b").is_err() && names::FleetName::new("").is_err());
        assert!(names::FleetName::new(&"f".repeat(65)).is_err());
        assert_eq!(
            names::FleetName::from_scenario_name("Case 2: délai").as_str(),
            "Case-2--d-lai"
        );
        let long = names::FleetName::from_scenario_name(&"x y".repeat(40));
        assert!(names::FleetName::new(&long).is_ok());
        assert_eq!(names::FleetName::from_scenario_name("").as_str(), "fleet");
    }
}
