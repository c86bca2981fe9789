//! What the coordinator hears from the other hosts while the fleet flies.

use launch::supervise::InjectionKind;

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
    /// A host caused the injected fault `kind` to an agent, as asked.
    Signalled {
        agent_id: usize,
        kind: InjectionKind,
        host: String,
    },
    /// A host did not cause the injected fault `kind` to an agent (why).
    SignalFailed {
        agent_id: usize,
        kind: InjectionKind,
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
