//! What a caller of [`run_fleet`](super::run_fleet) hears while the fleet flies.

use launch::supervise::FaultEvent;
use records::summary::Capacity;

/// What a caller of [`run_fleet`] hears while the fleet flies (progress bars, soak monitors).
pub trait FleetObserver {
    /// About once per simulated second.
    fn progress(&mut self, _status: &FleetStatus) {}
    /// An agent process was started (`incarnation` 0 at the start, then one per restart).
    fn agent_started(&mut self, _agent_id: usize, _incarnation: u32, _pid: u32) {}
    fn fault(&mut self, _event: &FaultEvent) {}
    /// The fleet's clock starts at `start_ns` (CLOCK_MONOTONIC; lockstep: now): every agent
    /// flies from then on, and the agents' interval logs count their intervals from it. Where
    /// the clock was placed, `probe_phases_ns` says where a host probe's thread on each core
    /// should stand (`runtime::host_pauses::Placement::probe_phases_ns`).
    fn started(&mut self, _start_ns: u64, _probe_phases_ns: Option<&[u64]>) {}
    /// Realtime: an agent's newest state, sent at `send_time_ns` (CLOCK_MONOTONIC), `late_ns`
    /// past its tick's deadline (the coordinator looks at the newest state once a millisecond,
    /// or once a tick in a fleet slower than 1 kHz).
    fn state_seen(&mut self, _agent_id: usize, _send_time_ns: u64, _late_ns: u64) {}
    /// Realtime, within a second of flying: what this host's agents' ticks cost against what
    /// their cores give (`capacity.over_capacity` when they need more).
    fn capacity(&mut self, _capacity: &Capacity) {}
}

/// Observes nothing.
impl FleetObserver for () {}

/// The fleet at one moment.
#[derive(Debug, Clone, PartialEq)]
pub struct FleetStatus {
    pub sim_t_s: f64,
    pub duration_s: f64,
    pub wall_s: f64,
    pub links_up: usize,
    pub links_total: usize,
    pub agents_up: usize,
    pub agent_count: usize,
    /// Agent processes that failed so far (`records::summary::failure_count`).
    pub failures: usize,
    /// Realtime: the latest any agent published a state past its tick's deadline so far
    /// (wake-up lateness plus compute): the timing report's `latest_state_past_deadline_ns`.
    pub worst_lateness_ms: Option<f64>,
}
