//! The agent process: one quadrotor in its own OS process. It checks its options, applies the
//! process's settings (core, real-time priority), opens its iceoryx2 node and flies its
//! [`AgentLoop`], which steps with the same `control::vehicle::step_agent` as the simulator.

use std::time::Duration;

use ipc_types::names;
use runtime::rt;
use runtime::transport::{self, TransportError};
use scenario::{Scenario, ScenarioError};

use crate::agent_loop::{AgentLoop, LoopError};
pub use crate::options::{AgentExit, AgentOptions};

/// Why an agent stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error("agent {agent_id}: cannot leave the network's counts: {source}")]
    LinkCounts {
        agent_id: usize,
        #[source]
        source: runtime::link_counts::LinkCountsError,
    },
    #[error("agent {agent_id} is not in the scenario, which has agents 1 to {agent_count}")]
    UnknownAgent { agent_id: usize, agent_count: usize },
    #[error("agent {agent_id}: {source}")]
    Transport {
        agent_id: usize,
        source: TransportError,
    },
    #[error("agent {agent_id}: {source}")]
    Loop { agent_id: usize, source: LoopError },
    #[error("agent {agent_id}: {source}")]
    Timing {
        agent_id: usize,
        source: runtime::timing::TimingFileError,
    },
}

/// Run agent `options.agent_id` of fleet `options.fleet` until the coordinator stops it.
/// Settings that could not be applied are returned in the report lines (printed by the
/// binary before the loop starts).
pub fn run_agent(
    options: &AgentOptions,
    report: impl FnMut(&str),
) -> Result<AgentExit, AgentError> {
    run_agent_with(options, report, |_| {})
}

/// [`run_agent`], calling `after_tick` after each realtime tick (for the fault agents).
pub fn run_agent_with(
    options: &AgentOptions,
    mut report: impl FnMut(&str),
    after_tick: impl FnMut(u64),
) -> Result<AgentExit, AgentError> {
    // The coordinator certified this file's design before it started any agent.
    let scenario = Scenario::load_trusting_design(&options.scenario)?;
    let agent_id = options.agent_id;
    if agent_id == 0 || agent_id > scenario.agent_count() {
        return Err(AgentError::UnknownAgent {
            agent_id,
            agent_count: scenario.agent_count(),
        });
    }
    rt::install_termination_handler();
    // SCHED_FIFO comes with the process-wide settings below.
    for e in rt::set_up_timed_thread(options.core, None) {
        report(&format!("agent {agent_id}: NOT applied: {e}"));
    }
    let transport_error = |source| AgentError::Transport { agent_id, source };
    let node = transport::create_agent_node(&names::agent_node(&options.fleet, agent_id))
        .map_err(transport_error)?;
    if options.watch_coordinator {
        watch_coordinator(names::coordinator_node(&options.fleet));
    }
    let mut agent = AgentLoop::new(&scenario, options, &node).map_err(transport_error)?;
    agent
        .prepare()
        .map_err(|source| AgentError::Loop { agent_id, source })?;
    // Real time only now that everything is mapped and allocated: mlockall faults it all in
    // at SCHED_OTHER, where the fleet's SCHED_FIFO agents preempt it (a restarted agent joins
    // a fleet that is flying), and the helper threads made above stay SCHED_OTHER. The
    // coordinator asks only for what it found permitted, so a line here is news.
    let _realtime = rt::apply_realtime(options.realtime);
    for line in &_realtime.not_applied {
        report(&format!("agent {agent_id}: NOT applied: {line}"));
    }
    let exit = agent
        .run(after_tick)
        .map_err(|source| AgentError::Loop { agent_id, source });
    // The figures so far are worth keeping however the run ended.
    let counts_written = match &options.link_counts_file {
        Some(path) if !scenario.network.model.is_ideal() => {
            runtime::link_counts::write_link_counts(path, &agent.link_counts())
                .map_err(|source| AgentError::LinkCounts { agent_id, source })
        }
        _ => Ok(()),
    };
    if let Some(path) = &options.timing_file {
        let written = agent.settled_timings().total.write_to(path);
        let exit = exit?;
        written.map_err(|source| AgentError::Timing { agent_id, source })?;
        counts_written?;
        return Ok(exit);
    }
    let exit = exit?;
    counts_written?;
    Ok(exit)
}

/// How often the watchdog looks for the coordinator's iceoryx2 node (a scan costs well under
/// a millisecond, off the loop).
const COORDINATOR_WATCH_PERIOD: Duration = Duration::from_millis(200);

/// A thread that marks the coordinator lost once its node, seen alive, is alive no more: the
/// way an agent started by hand (without a parent-death signal) notices a crashed coordinator.
fn watch_coordinator(coordinator_node: String) {
    let spawned = std::thread::Builder::new()
        .name("coordinator-watch".to_string())
        .stack_size(runtime::timing::HELPER_STACK_BYTES)
        .spawn(move || {
            let mut seen = false;
            loop {
                let alive = transport::live_node_pid(&coordinator_node).is_some();
                if seen && !alive {
                    rt::note_coordinator_lost();
                    return;
                }
                seen |= alive;
                std::thread::sleep(COORDINATOR_WATCH_PERIOD);
            }
        });
    // Without the thread the parent-death signal and the silence timeout still apply.
    drop(spawned);
}
