//! A fleet across hosts (issue 13): the coordinator's side ([`remote`]) and the host process
//! (`coordinator host`, [`serve`]). Both need the feature `cross-host`; without it a hosts
//! file is still read and checked, and refused with [`NOT_BUILT`].

#[cfg(feature = "cross-host")]
pub mod remote;
#[cfg(feature = "cross-host")]
pub mod serve;

/// What a coordinator built without the feature says when asked to fly across hosts.
pub const NOT_BUILT: &str = "this coordinator was built without fleets across hosts: build it \
     with `cargo build --release --workspace --features cross-host`";

/// The link thread's SCHED_FIFO priority for agents at `agent_priority`: two above them (the
/// host probe runs one above), so that a core busy with agents never holds a sample back.
pub fn link_priority(agent_priority: Option<i32>) -> Option<i32> {
    agent_priority.map(|p| (p + 2).min(99))
}

/// The wall period the link between hosts wakes at, at least, to send what this host's agents
/// published: a quarter of the fleet's wall tick, from 50 us to 1 ms (lockstep has no clock
/// of its own). A state then waits a quarter tick at most before it crosses: at 1 kHz the
/// cross-host one-hop latency's p50 went from 1.8 ms at a full tick to 0.8 ms at 200 us.
pub fn link_period(scenario: &scenario::Scenario, time_scale: f64) -> std::time::Duration {
    let tick_s = scenario.dt_s() / time_scale.max(1e-9);
    std::time::Duration::from_secs_f64((tick_s / 4.0).clamp(50e-6, 1e-3))
}

use crate::fleet::{RunError, RunOptions};

/// What the coordinator hears from the other hosts while the fleet flies.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum HostEvent {
    /// A host process went (ended, or cannot be reached), and with it `agents`.
    Gone { host: String, agents: Vec<usize> },
    /// A host process that went is there again: its agents can be started anew.
    Back { host: String },
    /// An agent's process `incarnation` ended on its host without being asked to.
    AgentExited {
        agent_id: usize,
        incarnation: u32,
        status: String,
        /// Why its host killed it, when it took it for hung.
        hung: Option<String>,
    },
    /// A host started process `incarnation` of an agent, as asked.
    Started {
        agent_id: usize,
        incarnation: u32,
        pid: Option<u32>,
    },
    /// A host could not start process `incarnation` of an agent.
    StartFailed {
        agent_id: usize,
        incarnation: u32,
        reason: String,
    },
}

/// The record rows the other hosts sent when asked (they keep what their agents published, for
/// the rows the link lost on the way).
pub struct RowsAnswer {
    pub states: Vec<ipc_types::AgentStateMsg>,
    /// Whether every host asked answered (one that did not may have the rows still).
    pub answered_all: bool,
}

impl RowsAnswer {
    /// No rows yet, and no host that failed to answer.
    pub fn empty() -> Self {
        Self {
            states: Vec::new(),
            answered_all: true,
        }
    }
}

/// The other hosts of a run, if it has any (a run without `--hosts` has none).
pub struct Hosts {
    #[cfg(feature = "cross-host")]
    remote: Option<remote::RemoteFleet>,
}

impl Hosts {
    /// Reach the hosts of `options.hosts` and have them start their agents (nothing to do
    /// without a hosts plan). The fleet's services must exist here already.
    pub fn launch(scenario: &scenario::Scenario, options: &RunOptions) -> Result<Hosts, RunError> {
        #[cfg(feature = "cross-host")]
        {
            let remote = match &options.hosts {
                Some(plan) => Some(remote::RemoteFleet::launch(
                    plan,
                    scenario,
                    options,
                    options.startup_timeout,
                )?),
                None => None,
            };
            Ok(Hosts { remote })
        }
        #[cfg(not(feature = "cross-host"))]
        {
            let _ = scenario;
            match options.hosts {
                Some(_) => Err(RunError::NoCrossHost),
                None => Ok(Hosts {}),
            }
        }
    }

    /// The host agent `agent_id` flies on, when not this one.
    pub fn host_of(&self, agent_id: usize) -> Option<&str> {
        #[cfg(feature = "cross-host")]
        {
            self.remote.as_ref()?.host_of(agent_id)
        }
        #[cfg(not(feature = "cross-host"))]
        {
            let _ = agent_id;
            None
        }
    }

    /// Whether agent `agent_id`, flying on another host, can be started there now (its host
    /// process is there).
    pub fn host_present(&self, agent_id: usize) -> bool {
        #[cfg(feature = "cross-host")]
        {
            self.remote
                .as_ref()
                .is_some_and(|remote| remote.host_present(agent_id))
        }
        #[cfg(not(feature = "cross-host"))]
        {
            let _ = agent_id;
            false
        }
    }

    /// What the other hosts said or did since the last call.
    pub fn events(&mut self) -> Vec<HostEvent> {
        #[cfg(feature = "cross-host")]
        {
            self.remote
                .as_mut()
                .map(remote::RemoteFleet::events)
                .unwrap_or_default()
        }
        #[cfg(not(feature = "cross-host"))]
        {
            Vec::new()
        }
    }

    /// Ask agent `agent_id`'s host to start its process `incarnation`; the answer comes as a
    /// [`HostEvent`].
    pub fn start_agent(&mut self, agent_id: usize, incarnation: u32) -> Result<(), RunError> {
        #[cfg(feature = "cross-host")]
        {
            match &mut self.remote {
                Some(remote) => remote.start_agent(agent_id, incarnation),
                None => Err(RunError::NoCrossHost),
            }
        }
        #[cfg(not(feature = "cross-host"))]
        {
            let _ = (agent_id, incarnation);
            Err(RunError::NoCrossHost)
        }
    }

    /// Ask the other hosts for the record rows their agents published for ticks
    /// `from_tick..=to_tick`; the answer is [`Hosts::take_rows`]. Nothing is asked while an
    /// earlier question is out, or without other hosts.
    pub fn ask_rows(&mut self, from_tick: u64, to_tick: u64) {
        #[cfg(feature = "cross-host")]
        if let Some(remote) = &mut self.remote {
            remote.ask_rows(from_tick, to_tick);
        }
        #[cfg(not(feature = "cross-host"))]
        let _ = (from_tick, to_tick);
    }

    /// Whether a question for record rows is out.
    pub fn rows_waiting(&self) -> bool {
        #[cfg(feature = "cross-host")]
        {
            self.remote
                .as_ref()
                .is_some_and(remote::RemoteFleet::rows_waiting)
        }
        #[cfg(not(feature = "cross-host"))]
        {
            false
        }
    }

    /// The answer to [`Hosts::ask_rows`], once every host answered or could not.
    pub fn take_rows(&mut self) -> Option<RowsAnswer> {
        #[cfg(feature = "cross-host")]
        {
            self.remote.as_mut()?.take_rows()
        }
        #[cfg(not(feature = "cross-host"))]
        {
            None
        }
    }

    /// Stop the other hosts' agents and bring their files into `timing_dir`; one line per
    /// problem.
    pub fn stop(&mut self, timing_dir: &std::path::Path) -> Vec<String> {
        #[cfg(feature = "cross-host")]
        {
            self.remote
                .take()
                .map(|remote| remote.stop(timing_dir))
                .unwrap_or_default()
        }
        #[cfg(not(feature = "cross-host"))]
        {
            let _ = timing_dir;
            Vec::new()
        }
    }
}
