//! What a host process lets a coordinator do on its machine: its own limits (given on its
//! command line), and the check every launch passes before anything starts. A coordinator
//! holding the fleet's keys is trusted to fly the fleet, not to take the machine: it cannot ask
//! for cores the host did not give, a higher real-time priority, locked memory the host does
//! not allow, more agents, or files outside the host's work directory.

use crosshost::control::LaunchRequest;
use ipc_types::names::FleetName;
use ipc_types::MAX_AGENTS;

/// The largest scenario file a host takes.
pub const MAX_SCENARIO_BYTES: usize = 1 << 20;
/// The longest interval log period and hang timeout a host takes, in seconds.
const MAX_PERIOD_S: f64 = 3600.0;
/// The fastest a fleet may be asked to run against real time.
const MAX_TIME_SCALE: f64 = 1000.0;

/// What this host allows.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HostLimits {
    /// The cores its agents may be pinned to; `None`: any online core of this machine.
    pub cores: Option<Vec<usize>>,
    /// The highest SCHED_FIFO priority an agent may run at; `None`: no real-time priority.
    pub max_fifo_priority: Option<i32>,
    /// Whether agents may lock their memory (`mlockall`).
    pub lock_memory: bool,
    /// The most agents this host flies at once.
    pub max_agents: usize,
}

impl Default for HostLimits {
    fn default() -> Self {
        Self {
            cores: None,
            max_fifo_priority: Some(DEFAULT_MAX_FIFO_PRIORITY),
            lock_memory: true,
            max_agents: DEFAULT_MAX_AGENTS,
        }
    }
}

pub use super::{DEFAULT_MAX_AGENTS, DEFAULT_MAX_FIFO_PRIORITY};

fn online_cores() -> usize {
    // SAFETY: sysconf has no preconditions.
    unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) }.max(1) as usize
}

/// Whether `name` is a plain file name for the host's copy of the scenario: no directory, no
/// `..`, at most 255 bytes, ending `.toml`.
fn is_scenario_file_name(name: &str) -> bool {
    name.len() <= 255
        && name.ends_with(".toml")
        && name != ".toml"
        && !name.contains('/')
        && !name.contains('\0')
        && !name.starts_with('.')
}

fn within(value: f64, low: f64, high: f64) -> bool {
    value.is_finite() && value >= low && value <= high
}

/// Check every field of `launch` against its bounds and this host's `limits`: the fleet's
/// name, parsed, or the reason of the first field that fails. `flying` is how many agents this
/// host flies already for the fleet (a restart replaces one of them).
pub fn check_launch(
    limits: &HostLimits,
    launch: &LaunchRequest,
    flying: usize,
) -> Result<FleetName, String> {
    let fleet = check_names(launch)?;
    check_agents(limits, launch, flying)?;
    check_periods(launch)?;
    check_resources(limits, launch)?;
    check_flight_key(launch)?;
    Ok(fleet)
}

/// The fleet's name, the scenario's file name and its size.
fn check_names(launch: &LaunchRequest) -> Result<FleetName, String> {
    let fleet = FleetName::new(&launch.fleet).map_err(|e| e.to_string())?;
    if !is_scenario_file_name(&launch.scenario_file_name) {
        return Err(format!(
            "`{}` is not a scenario file name (a plain NAME.toml)",
            launch.scenario_file_name
        ));
    }
    if launch.scenario_toml.len() > MAX_SCENARIO_BYTES {
        return Err(format!(
            "the scenario is {} bytes, more than the {MAX_SCENARIO_BYTES} this host takes",
            launch.scenario_toml.len()
        ));
    }
    Ok(fleet)
}

/// The agents to fly here (ids, each once, within `--max-agents`) and those said to fly
/// elsewhere.
fn check_agents(limits: &HostLimits, launch: &LaunchRequest, flying: usize) -> Result<(), String> {
    if launch.agents.is_empty() {
        return Err("the launch names no agent".to_string());
    }
    for (index, &agent) in launch.agents.iter().enumerate() {
        if !(1..=MAX_AGENTS).contains(&agent) {
            return Err(format!(
                "agent {agent} is not an agent id (1 to {MAX_AGENTS})"
            ));
        }
        if launch.agents[..index].contains(&agent) {
            return Err(format!("agent {agent} is named twice"));
        }
    }
    let new_agents = launch.agents.len();
    let total = if launch.incarnation == 0 {
        new_agents
    } else {
        flying.max(new_agents)
    };
    if total > limits.max_agents {
        return Err(format!(
            "{total} agents here, more than this host's --max-agents {}",
            limits.max_agents
        ));
    }
    if launch.agents_elsewhere.len() > MAX_AGENTS
        || launch
            .agents_elsewhere
            .iter()
            .any(|a| !(1..=MAX_AGENTS).contains(a) || launch.agents.contains(a))
    {
        return Err(
            "the agents said to fly elsewhere are not a set of other agent ids".to_string(),
        );
    }
    for (agent, host) in &launch.agent_hosts {
        if !launch.agents_elsewhere.contains(agent) || !scenario::hosts::is_host_name(host) {
            return Err(format!(
                "agent {agent} is said to fly on host `{host}`: not an agent elsewhere on a host \
                 of that name"
            ));
        }
    }
    Ok(())
}

/// The interval log's period, the time scale and the hang timeout.
fn check_periods(launch: &LaunchRequest) -> Result<(), String> {
    if !within(launch.report_interval_s, 0.001, MAX_PERIOD_S) {
        return Err(format!(
            "an interval log period of {} s (this host takes 0.001 to {MAX_PERIOD_S} s)",
            launch.report_interval_s
        ));
    }
    if !within(launch.time_scale, f64::MIN_POSITIVE, MAX_TIME_SCALE) {
        return Err(format!(
            "a time scale of {} (this host takes more than 0 up to {MAX_TIME_SCALE})",
            launch.time_scale
        ));
    }
    if launch.phase_groups == Some(0) {
        return Err("0 phase groups (a fleet has at least one)".to_string());
    }
    if let Some(hang) = launch.hang_timeout_s {
        if !within(hang, 0.001, MAX_PERIOD_S) {
            return Err(format!(
                "a hang timeout of {hang} s (this host takes 0.001 to {MAX_PERIOD_S} s)"
            ));
        }
    }
    Ok(())
}

/// The cores, the SCHED_FIFO priority and locked memory, against this host's limits.
fn check_resources(limits: &HostLimits, launch: &LaunchRequest) -> Result<(), String> {
    let online = online_cores();
    for &core in &launch.cores {
        let allowed = match &limits.cores {
            Some(cores) => cores.contains(&core),
            None => core < online,
        };
        if !allowed {
            return Err(match &limits.cores {
                Some(cores) => format!("core {core} is not one of this host's --cores {cores:?}"),
                None => format!("core {core} is not one of this machine's {online} cores"),
            });
        }
    }
    if let Some(priority) = launch.fifo_priority {
        match limits.max_fifo_priority {
            None => {
                return Err(format!(
                    "SCHED_FIFO priority {priority}: this host allows no real-time priority (--max-rt-priority none)"
                ))
            }
            Some(max) if !(1..=max).contains(&priority) => {
                return Err(format!(
                    "SCHED_FIFO priority {priority}: this host allows 1 to {max} (--max-rt-priority)"
                ))
            }
            Some(_) => {}
        }
    }
    if launch.lock_memory && !limits.lock_memory {
        return Err("locked memory: this host does not allow it (--no-lock-memory)".to_string());
    }
    Ok(())
}

/// The flight key: 32 lowercase hex digits.
fn check_flight_key(launch: &LaunchRequest) -> Result<(), String> {
    let key_ok = launch.flight_key.len() == 32
        && launch
            .flight_key
            .bytes()
            .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b));
    if !key_ok {
        return Err("the flight key is not 32 hex digits".to_string());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn refused(limits: &HostLimits, change: impl FnOnce(&mut LaunchRequest)) -> String {
        let mut request = LaunchRequest::example();
        change(&mut request);
        check_launch(limits, &request, 0).expect_err("refused")
    }

    #[test]
    fn a_launch_within_the_limits_is_taken() {
        assert_eq!(
            check_launch(&HostLimits::default(), &LaunchRequest::example(), 0),
            Ok(FleetName::new("case2").expect("a fleet name"))
        );
    }

    #[test]
    fn a_launch_asking_more_than_the_host_allows_is_refused_with_the_reason() {
        let strict = HostLimits {
            cores: Some(vec![1]),
            max_fifo_priority: Some(50),
            lock_memory: false,
            max_agents: 1,
        };
        let reason = refused(&strict, |_| {});
        assert!(reason.contains("--max-agents 1"), "{reason}");
        let one = |l: &mut LaunchRequest| l.agents = vec![4];
        let reason = refused(&strict, one);
        assert!(
            reason.contains("core 0") && reason.contains("--cores"),
            "{reason}"
        );
        let reason = refused(&strict, |l| {
            one(l);
            l.cores = vec![1];
        });
        assert!(
            reason.contains("priority 80") && reason.contains("1 to 50"),
            "{reason}"
        );
        let reason = refused(&strict, |l| {
            one(l);
            l.cores = vec![1];
            l.fifo_priority = Some(50);
        });
        assert!(reason.contains("locked memory"), "{reason}");
        let no_rt = HostLimits {
            max_fifo_priority: None,
            ..HostLimits::default()
        };
        assert!(refused(&no_rt, |_| {}).contains("no real-time priority"));
    }

    #[test]
    fn every_field_is_checked_before_anything_starts() {
        let limits = HostLimits::default();
        for (change, expected) in [
            (
                Box::new(|l: &mut LaunchRequest| l.scenario_file_name = "../x.toml".into())
                    as Box<dyn FnOnce(&mut LaunchRequest)>,
                "not a scenario file name",
            ),
            (
                Box::new(|l: &mut LaunchRequest| l.fleet = "a/b".into()),
                "is not a fleet name",
            ),
            (
                Box::new(|l: &mut LaunchRequest| {
                    l.scenario_toml = "#".repeat(MAX_SCENARIO_BYTES + 1)
                }),
                "bytes",
            ),
            (
                Box::new(|l: &mut LaunchRequest| l.agents = vec![4, 4]),
                "named twice",
            ),
            (
                Box::new(|l: &mut LaunchRequest| l.agents = vec![0]),
                "not an agent id",
            ),
            (
                Box::new(|l: &mut LaunchRequest| l.agents.clear()),
                "no agent",
            ),
            (
                Box::new(|l: &mut LaunchRequest| l.agents_elsewhere = vec![4]),
                "elsewhere",
            ),
            (
                Box::new(|l: &mut LaunchRequest| {
                    l.agent_hosts.insert(4, "b".into());
                }),
                "is said to fly on host `b`",
            ),
            (
                Box::new(|l: &mut LaunchRequest| {
                    l.agent_hosts.insert(3, "Host C".into());
                }),
                "is said to fly on host `Host C`",
            ),
            (
                Box::new(|l: &mut LaunchRequest| l.report_interval_s = f64::NAN),
                "interval",
            ),
            (
                Box::new(|l: &mut LaunchRequest| l.time_scale = 0.0),
                "time scale",
            ),
            (
                Box::new(|l: &mut LaunchRequest| l.phase_groups = Some(0)),
                "0 phase groups",
            ),
            (
                Box::new(|l: &mut LaunchRequest| l.hang_timeout_s = Some(-1.0)),
                "hang timeout",
            ),
            (
                Box::new(|l: &mut LaunchRequest| l.cores = vec![100_000]),
                "core 100000",
            ),
            (
                Box::new(|l: &mut LaunchRequest| l.flight_key = "x".into()),
                "flight key",
            ),
        ] {
            let reason = refused(&limits, change);
            assert!(reason.contains(expected), "{expected}: {reason}");
        }
    }
}
