//! A fleet across hosts (issue 13): the coordinator's side ([`remote`]) and the host process
//! (`coordinator host`, [`serve`]). Both need the feature `cross-host`; without it a hosts
//! file is still read and checked, and refused with [`NOT_BUILT`].

mod error;
mod events;
#[cfg(feature = "cross-host")]
pub mod limits;
mod link_timing;
#[cfg(feature = "cross-host")]
mod log_mirror;
#[cfg(feature = "cross-host")]
pub mod remote;
#[cfg(feature = "cross-host")]
pub mod serve;

pub use error::{HostsError, INSECURE_WARNING, NOT_BUILT};
pub use events::{HostEvent, RowsAnswer};
pub use link_timing::{link_period, link_priority};

use launch::RunOptions;

/// `coordinator host`'s default highest real-time priority for its agents: the agents' own
/// default priority.
pub const DEFAULT_MAX_FIFO_PRIORITY: i32 = 80;
/// `coordinator host`'s default most agents at once.
pub const DEFAULT_MAX_AGENTS: usize = 64;

/// The other hosts of a run, if it has any (a run without `--hosts` has none).
pub struct Hosts {
    #[cfg(feature = "cross-host")]
    remote: Option<remote::RemoteFleet>,
}

impl Hosts {
    /// Reach the hosts of `options.hosts` and have them start their agents (nothing to do
    /// without a hosts plan), their interval logs copied into `timing_dir` as they fly. The
    /// fleet's services must exist here already.
    pub fn launch(
        scenario: &scenario::Scenario,
        options: &RunOptions,
        timing_dir: &std::path::Path,
    ) -> Result<Hosts, HostsError> {
        #[cfg(feature = "cross-host")]
        {
            let remote = match &options.hosts {
                Some(plan) => Some(remote::RemoteFleet::launch(
                    plan, scenario, options, timing_dir,
                )?),
                None => None,
            };
            Ok(Hosts { remote })
        }
        #[cfg(not(feature = "cross-host"))]
        {
            let _ = (scenario, timing_dir);
            match options.hosts {
                Some(_) => Err(HostsError::NotBuilt),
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
    pub fn start_agent(&mut self, agent_id: usize, incarnation: u32) -> Result<(), HostsError> {
        #[cfg(feature = "cross-host")]
        {
            match &mut self.remote {
                Some(remote) => remote.start_agent(agent_id, incarnation),
                None => Err(HostsError::NotBuilt),
            }
        }
        #[cfg(not(feature = "cross-host"))]
        {
            let _ = (agent_id, incarnation);
            Err(HostsError::NotBuilt)
        }
    }

    /// Ask agent `agent_id`'s host to cause the injected fault `kind` to its process
    /// `incarnation`; the answer comes as a [`HostEvent`].
    pub fn inject(
        &mut self,
        agent_id: usize,
        incarnation: u32,
        kind: launch::supervise::InjectionKind,
    ) -> Result<(), HostsError> {
        #[cfg(feature = "cross-host")]
        {
            match &mut self.remote {
                Some(remote) => remote.inject(agent_id, incarnation, kind),
                None => Err(HostsError::NotBuilt),
            }
        }
        #[cfg(not(feature = "cross-host"))]
        {
            let _ = (agent_id, incarnation, kind);
            Err(HostsError::NotBuilt)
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
