//! The agent processes: spawning them, watching them, reaping them.

use std::path::Path;
use std::process::Child;
use std::time::{Duration, Instant};

use ipc_types::AgentStateMsg;
use scenario::Scenario;

use launch::spawn_agent;

use super::error::RunError;
use super::observer::FleetObserver;
use launch::RunOptions;

/// Where an agent's process stands.
#[derive(Debug, Clone, Copy)]
pub(super) enum Phase {
    Up,
    /// Failed; restarted at `restart_at` if the policy allows.
    Down {
        restart_at: Option<Instant>,
    },
    /// Restarted, waiting to see its first state (the Rejoin command is resent meanwhile).
    Rejoining {
        since: Instant,
        resume: AgentStateMsg,
    },
}

/// One agent's process, through its restarts.
pub(super) struct AgentProcess {
    pub(super) agent_id: usize,
    pub(super) child: Option<Child>,
    pub(super) incarnation: u32,
    pub(super) restarts: u32,
    pub(super) phase: Phase,
    /// When the coordinator SIGKILLed or SIGSTOPped it, to measure how fast that is noticed.
    pub(super) faulted_at: Option<Instant>,
    /// Killed as hung; its exit is on the way.
    pub(super) kill_sent: bool,
}

/// The agent children; killed and reaped whatever way the run ends.
pub(super) struct Children {
    pub(super) children: Vec<AgentProcess>,
}

impl Children {
    /// An agent whose current process has exited (and is reaped), with its status.
    pub(super) fn exited(&mut self) -> Option<(usize, String)> {
        for process in &mut self.children {
            let Some(child) = &mut process.child else {
                continue;
            };
            if let Ok(Some(status)) = child.try_wait() {
                process.child = None;
                return Some((process.agent_id, status.to_string()));
            }
        }
        None
    }

    pub(super) fn pids(&self) -> Vec<(usize, u32)> {
        self.children
            .iter()
            .filter_map(|p| Some((p.agent_id, p.child.as_ref()?.id())))
            .collect()
    }

    pub(super) fn get(&mut self, agent_id: usize) -> &mut AgentProcess {
        &mut self.children[agent_id - 1]
    }

    /// Send `signal` to agent `agent_id`'s current process.
    pub(super) fn signal(&mut self, agent_id: usize, signal: libc::c_int) -> bool {
        match &self.children[agent_id - 1].child {
            Some(child) => {
                // SAFETY: plain kill(2) on our own, not yet reaped, child's pid.
                unsafe { libc::kill(child.id() as libc::pid_t, signal) == 0 }
            }
            None => false,
        }
    }

    /// Wait up to `grace` for every child to exit, then kill the rest; reap all.
    pub(super) fn reap(&mut self, grace: Duration) {
        let deadline = Instant::now() + grace;
        for process in &mut self.children {
            let Some(child) = &mut process.child else {
                continue;
            };
            while Instant::now() < deadline {
                if let Ok(Some(_)) = child.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            if let Ok(None) = child.try_wait() {
                let _ = child.kill();
            }
            let _ = child.wait();
            process.child = None;
        }
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        for process in &mut self.children {
            if let Some(child) = &process.child {
                // SAFETY: plain kill(2) on our own child's pid. SIGCONT wakes a stopped
                // (hung) child so that it can act on the SIGTERM.
                unsafe {
                    libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
                    libc::kill(child.id() as libc::pid_t, libc::SIGCONT);
                }
            }
        }
        self.reap(Duration::from_secs(2));
    }
}

pub(super) fn spawn_agents(
    scenario: &Scenario,
    options: &RunOptions,
    timing_dir: &Path,
    elsewhere: impl Fn(usize) -> bool,
    observer: &mut dyn FleetObserver,
) -> Result<Children, RunError> {
    let mut children = Children {
        children: Vec::new(),
    };
    for agent_id in 1..=scenario.agent_count() {
        if elsewhere(agent_id) {
            // Its host process starts and watches it; here it is only its states.
            children.children.push(AgentProcess {
                agent_id,
                child: None,
                incarnation: 0,
                restarts: 0,
                phase: Phase::Up,
                faulted_at: None,
                kill_sent: false,
            });
            continue;
        }
        let child = spawn_agent(scenario, options, timing_dir, agent_id, 0)
            .map_err(|source| RunError::Spawn { agent_id, source })?;
        observer.agent_started(agent_id, 0, child.id());
        children.children.push(AgentProcess {
            agent_id,
            child: Some(child),
            incarnation: 0,
            restarts: 0,
            phase: Phase::Up,
            faulted_at: None,
            kill_sent: false,
        });
    }
    Ok(children)
}
