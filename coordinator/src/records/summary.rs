//! `summary.json`: what a run shows at the end, written by `simulate`, `run` and `soak` and
//! read back by `report`, `compare`, `soak` and `bench` through these same types. Its JSON
//! Schema, generated from them, is `docs/schemas/summary.schema.json`.

use hdrhistogram::Histogram;
use runtime::timing::{Figure, LoopTimings};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// A realtime run whose ticks overran their deadline more often than this did not keep its
/// clock (also a soak's default limit).
pub const DEFAULT_MAX_OVERRUN_RATE: f64 = 0.01;

/// `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Summary {
    /// The scenario's name.
    pub scenario: String,
    /// The scenario file the run was started from.
    pub source: String,
    /// `consensus` or `li2013`.
    pub controller: String,
    pub agent_count: usize,
    /// Simulated seconds the scenario asked for (an interrupted run stopped earlier: see
    /// `interrupted` and `record_ticks`).
    pub duration_s: f64,
    pub loop_rate_hz: f64,
    pub record_rate_hz: f64,
    pub comm_range_m: Option<f64>,
    /// Record ticks written to `trajectory.csv`.
    pub record_ticks: u64,
    pub first_link_loss_s: Option<f64>,
    /// Pairs [a, b], a < b, numbered from 1, that were lost at least once.
    pub links_lost: Vec<[usize; 2]>,
    /// Lines of `links.csv`: every loss and every restoration.
    pub link_events: usize,
    /// Over the record ticks, the closest two agents came (3D).
    pub min_pairwise_distance_m: Option<f64>,
    /// Spread of the altitudes (max - min) at the last record.
    pub final_consensus_disagreement_m: f64,
    /// The largest spread of the altitudes over the record ticks.
    pub max_consensus_disagreement_m: f64,
    pub agents: Vec<AgentSummary>,
    /// The loop's timing (fleet runs only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timing: Option<TimingReport>,
    /// Agent failures, restarts and injected faults (fleet runs).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub faults: Vec<FaultEvent>,
    /// Ctrl-C ended the run early; the records up to then are complete.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub interrupted: bool,
    /// What the emulated network did on each directed link (`simulate` of a scenario with a
    /// non-ideal `[network]`; fleet runs do not report it yet).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub network: Vec<LinkNetworkSummary>,
    /// A change of leader the fleet made itself (`[failover]`, realtime runs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub handover: Option<HandoverSummary>,
}

/// The successor taking over from a silent leader, as the coordinator saw it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct HandoverSummary {
    /// The leader that fell silent, numbered from 1.
    pub from: usize,
    /// The agent that took over.
    pub to: usize,
    /// Simulated time of the leader's last state.
    pub leader_last_state_s: f64,
    /// Simulated time of the successor's first state as the leader.
    pub taken_over_s: f64,
    /// Wall time from the leader's last state to the successor's first state as the leader
    /// (both send times): the silence limit plus the detection's own delay.
    pub detection_latency_ms: f64,
}

/// One directed link of the emulated network over a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LinkNetworkSummary {
    /// The agent whose state the link carries, numbered from 1 ...
    pub from: usize,
    /// ... and the agent that hears it.
    pub to: usize,
    /// Packets the network lost.
    pub lost_packets: u64,
    /// Ticks whose term used a state (delivered, possibly held).
    pub used_ticks: u64,
    /// Ticks whose term used a state older than the link's largest delay (a lost packet held).
    pub held_ticks: u64,
    /// Ticks with no term from this neighbour (dropped, or held too long).
    pub missing_ticks: u64,
    /// Mean age of the states used, in ticks (the delay the law saw).
    pub mean_age_ticks: f64,
}

impl Summary {
    /// Simulated seconds the records reach: the planned duration, or less for an interrupted
    /// run (its last record tick).
    pub fn flown_s(&self) -> f64 {
        (self.record_ticks.saturating_sub(1) as f64 / self.record_rate_hz).min(self.duration_s)
    }

    /// For an interrupted run, a line that says so and how far it got.
    pub fn interrupted_text(&self) -> Option<String> {
        self.interrupted.then(|| {
            format!(
                "interrupted at t = {:.1} s of the planned {} s: its final figures are those at \
                 t = {:.1} s, not the scenario's end",
                self.flown_s(),
                self.duration_s,
                self.flown_s()
            )
        })
    }
}

/// Per-agent figures of `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct AgentSummary {
    /// Agent number, from 1.
    pub id: usize,
    /// |z_i - r_z| at the last record.
    pub final_tracking_error_m: f64,
    /// RMS of z_i - r_z over the record ticks.
    pub rms_tracking_error_m: f64,
    /// |angle - reference| of roll, pitch and yaw at the last record.
    pub final_attitude_error_rad: [f64; 3],
    /// Integral of the squared virtual inputs.
    pub control_effort: f64,
    pub thrust_saturations: u64,
    /// Closest approach to any other agent over the record ticks.
    pub min_distance_to_others_m: Option<f64>,
    pub final_position_m: [f64; 3],
}

/// How the fleet's ticks were driven.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum RunModeName {
    /// Ticks advanced when every agent had published the previous one.
    Lockstep,
    /// The agents' own clocks drove the loop.
    Realtime,
}

impl From<ipc_types::RunMode> for RunModeName {
    fn from(mode: ipc_types::RunMode) -> Self {
        match mode {
            ipc_types::RunMode::Lockstep => RunModeName::Lockstep,
            ipc_types::RunMode::Realtime => RunModeName::Realtime,
        }
    }
}

/// `summary.json`'s `timing`: how the fleet's loops kept time, per agent and over the fleet.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TimingReport {
    pub mode: RunModeName,
    /// Simulated seconds per wall second.
    pub time_scale: f64,
    pub fleet_name: String,
    pub interrupted: bool,
    /// Wall seconds from the fleet's start to its end.
    pub wall_s: f64,
    /// Cores the agents were spread over (empty: not pinned).
    pub cores: Vec<usize>,
    /// The agents' SCHED_FIFO priority, if any.
    pub realtime_priority: Option<i32>,
    /// The agents locked their memory (mlockall).
    #[serde(default)]
    pub memory_locked: bool,
    /// `/dev/cpu_dma_latency` was held at 0 during the run.
    #[serde(default)]
    pub cpu_dma_latency_held: bool,
    pub stagger_phases: bool,
    /// How many phase groups the agents' wake-ups were spread over (1: all at once; the
    /// agent count: each its own).
    #[serde(default = "one_group")]
    pub phase_groups: u32,
    /// Agents that left no timing file and no interval (numbers from 1).
    pub agents_without_timing: Vec<usize>,
    /// Every agent's figures merged.
    pub fleet: LoopFigures,
    pub agents: Vec<AgentTiming>,
    /// Agent states the coordinator refused (wrong agent, non-finite, sequence backwards).
    pub rejected_states_at_coordinator: u64,
    /// Record rows that never reached the coordinator.
    pub missing_record_rows: u64,
    /// Agents whose process was down when the run ended (numbers from 1).
    pub agents_down_at_end: Vec<usize>,
}

fn one_group() -> u32 {
    1
}

impl TimingReport {
    /// Deadline overruns per tick over the fleet (`None` for a run with no tick).
    pub fn overrun_rate(&self) -> Option<f64> {
        (self.fleet.ticks > 0)
            .then(|| self.fleet.deadline_overruns as f64 / self.fleet.ticks as f64)
    }
}

/// One agent's entry of the timing report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct AgentTiming {
    /// Agent number, from 1.
    pub id: usize,
    #[serde(flatten)]
    pub figures: LoopFigures,
    /// Processes the agent had (1 + restarts).
    pub processes: u32,
    /// CPU seconds its processes used over the run.
    pub cpu_s: Option<f64>,
    /// The same, as a percentage of one core over the run's wall time.
    pub cpu_percent: Option<f64>,
    /// Peak resident memory (VmHWM) of its last process.
    pub peak_rss_kib: Option<u64>,
}

/// The loop's counters and its four figures, for one agent or the whole fleet.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct LoopFigures {
    pub ticks: u64,
    /// Ticks whose work ended after the next tick's deadline.
    pub deadline_overruns: u64,
    /// Neighbour samples replaced before they were read (sequence gaps).
    pub overwritten_samples: u64,
    /// Neighbour states too old to use (counted as a lost link).
    pub stale_neighbour_uses: u64,
    /// Neighbour messages refused as invalid.
    pub rejected_messages: u64,
    /// Ticks a late loop integrated in one go, without their own wake-up and exchange (also
    /// counted as deadline overruns).
    #[serde(default)]
    pub caught_up_ticks: u64,
    /// How late the loop woke after each deadline.
    pub wake_lateness_ns: Percentiles,
    /// From a neighbour's send to this agent's receipt.
    pub one_hop_latency_ns: Percentiles,
    /// Age of a neighbour's state when the law used it.
    pub data_age_ns: Percentiles,
    /// From the wake-up to the published state.
    pub compute_ns: Percentiles,
}

impl LoopFigures {
    pub fn of(timings: &LoopTimings) -> Self {
        let c = timings.counters;
        let of = |figure| Percentiles::of(timings.histogram(figure));
        Self {
            ticks: c.ticks,
            deadline_overruns: c.deadline_overruns,
            overwritten_samples: c.overwritten_samples,
            stale_neighbour_uses: c.stale_neighbour_uses,
            rejected_messages: c.rejected_messages,
            caught_up_ticks: c.caught_up_ticks,
            wake_lateness_ns: of(Figure::WakeLateness),
            one_hop_latency_ns: of(Figure::OneHopLatency),
            data_age_ns: of(Figure::DataAge),
            compute_ns: of(Figure::Compute),
        }
    }

    pub fn figure(&self, figure: Figure) -> &Percentiles {
        match figure {
            Figure::WakeLateness => &self.wake_lateness_ns,
            Figure::OneHopLatency => &self.one_hop_latency_ns,
            Figure::DataAge => &self.data_age_ns,
            Figure::Compute => &self.compute_ns,
        }
    }
}

/// count, p50, p99, p99.9 and max of one histogram, in its unit (ns); only `count` when empty.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
pub struct Percentiles {
    pub count: u64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p50: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p99: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p99_9: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max: Option<u64>,
}

impl Percentiles {
    pub fn of(histogram: &Histogram<u64>) -> Self {
        if histogram.is_empty() {
            return Self::default();
        }
        Self {
            count: histogram.len(),
            p50: Some(histogram.value_at_quantile(0.5)),
            p99: Some(histogram.value_at_quantile(0.99)),
            p99_9: Some(histogram.value_at_quantile(0.999)),
            max: Some(histogram.max()),
        }
    }
}

/// What happened to an agent process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// `--inject` killed it (SIGKILL).
    InjectedKill,
    /// `--inject` stopped it (SIGSTOP): it hangs without dying.
    InjectedHang,
    /// It published nothing for longer than the hang timeout; the coordinator killed it.
    Hung,
    /// Its process ended before the run did.
    Exited,
    /// A new process was started for it.
    Restarted,
    /// The new process is flying: its state reached the coordinator.
    Rejoined,
    /// The restart policy allows no further restart: it stays down.
    GaveUp,
}

impl FaultKind {
    /// The kind as files and lines spell it (`injected_kill`).
    pub const fn key(self) -> &'static str {
        match self {
            FaultKind::InjectedKill => "injected_kill",
            FaultKind::InjectedHang => "injected_hang",
            FaultKind::Hung => "hung",
            FaultKind::Exited => "exited",
            FaultKind::Restarted => "restarted",
            FaultKind::Rejoined => "rejoined",
            FaultKind::GaveUp => "gave_up",
        }
    }
}

/// How many agent processes failed, counted once each however many lines a failure writes (an
/// injected kill is `injected_kill`, then `exited`, then `restarted` or `gave_up`): the process
/// exits. The live line and the end of a run count with this.
pub fn failure_count(faults: &[FaultEvent]) -> usize {
    faults
        .iter()
        .filter(|f| f.kind == FaultKind::Exited)
        .count()
}

/// One line of a run's fault record (`faults` in summary.json).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct FaultEvent {
    /// Wall-clock seconds since the fleet started.
    pub wall_s: f64,
    /// Simulated time.
    pub sim_t_s: f64,
    /// Agent number, from 1.
    pub agent: usize,
    pub kind: FaultKind,
    pub detail: String,
}
