//! `summary.json`: what a run shows at the end, written by `simulate`, `run` and `soak` and
//! read back by `report`, `compare`, `soak` and `bench` through these same types. Its JSON
//! Schema, generated from them, is `docs/schemas/summary.schema.json`.

use comm_range::LinkCause;
use hdrhistogram::Histogram;
use runtime::timing::{Figure, LoopTimings};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// A realtime run whose ticks overran their deadline more often than this did not keep its
/// clock (also a soak's default limit).
pub const DEFAULT_MAX_OVERRUN_RATE: f64 = scenario::SoakThreshold::OverrunRate.default_value();

/// `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Summary {
    /// The scenario's name.
    pub scenario: String,
    /// The scenario file the run was started from.
    pub source: String,
    /// The law the fleet flew (`[law] kind`): `consensus` (the paper's), `li2013`, or one the
    /// program was built with.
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
    /// Pairs [a, b], a < b, numbered from 1, that were lost at least once, for any cause.
    pub links_lost: Vec<[usize; 2]>,
    /// Each pair's losses by cause (`range`, `loss`, `topology`, `agent_down`): how often and
    /// when first. A pair the starting graph does not link is not counted as lost.
    #[serde(default)]
    pub link_losses: Vec<LinkLossSummary>,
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
    /// What the emulated network did on each directed link (a scenario with a non-ideal
    /// `[network]`, every mode; in a fleet run each agent's own counts, summed over its
    /// processes: a process killed before it left took its counts with it).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub network: Vec<LinkNetworkSummary>,
    /// A change of leader the fleet made itself (`[failover]`, realtime runs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub handover: Option<HandoverSummary>,
    /// How the run ended, from its faults (see [`RunOutcome`]); the exit status follows it.
    #[serde(default)]
    pub outcome: RunOutcome,
    /// What the scenario file asks for that is allowed but probably not meant (two agents at
    /// one point, links out of range at t = 0), said when the run started.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub scenario_warnings: Vec<String>,
    /// What the run did that the scenario probably did not mean: an agent that diverged, came
    /// down on the ground, or fell far below its start with no ground to stop it.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<String>,
    /// Formation flight (`[formation]`): how well the fleet held its shape.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub formation: Option<FormationSummary>,
    /// The separation the scenario asks for (`min_separation_m`) and its breaches.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub separation: Option<SeparationSummary>,
    /// The live view (`--live`): where it was served, and what its viewers got and missed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub live: Option<LiveSummary>,
}

/// `summary.json`'s `live`: the Foxglove live view of the run. It never holds the run up: a
/// message it cannot take at once is dropped and counted, here.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LiveSummary {
    /// Where the WebSocket server listened (`ADDR:PORT`).
    pub address: String,
    /// Messages the run handed to the view.
    pub messages: u64,
    /// Of those, dropped before any viewer was looked at: the view's own queue was full (its
    /// thread behind the run).
    pub dropped: u64,
    /// Every viewer that connected, in order.
    pub clients: Vec<LiveClientSummary>,
}

/// One viewer of the live view.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LiveClientSummary {
    /// Its address (`ADDR:PORT`).
    pub address: String,
    /// Messages sent to it (on the channels it subscribed to).
    pub sent: u64,
    /// Messages of its subscriptions it missed: its queue was full, it not reading fast enough.
    pub dropped: u64,
}

/// One agent's loop timing over one interval of its interval log, as `run.mcap` and the live
/// view carry it (`/timing/intervals`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TimingInterval {
    /// Simulated time at the interval's end.
    pub t_s: f64,
    /// The agent, numbered from 1.
    pub agent: usize,
    /// Ticks the interval holds.
    pub ticks: u64,
    /// p99 of the wake-up lateness over the interval, in microseconds.
    pub wake_lateness_p99_us: f64,
    /// Deadlines missed in the interval.
    pub overruns: u64,
}

/// `summary.json`'s `formation`. An agent's formation error at a record tick is the distance
/// (3D) from its position less its offset to the fleet's mean of the same: how far it is from
/// its place in the shape, wherever the shape itself is (its lag behind r(t) is the tracking
/// error).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct FormationSummary {
    /// The largest formation error of any agent at any record tick.
    pub max_formation_error_m: f64,
    /// RMS over agents and record ticks.
    pub rms_formation_error_m: f64,
    /// The largest formation error of any agent at the last record.
    pub final_formation_error_m: f64,
    /// Shape changes (`[[formation.shape]]`), in seconds.
    pub shape_changes_s: Vec<f64>,
    pub agents: Vec<AgentFormationSummary>,
}

/// One agent's formation error (see [`FormationSummary`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct AgentFormationSummary {
    /// Agent number, from 1.
    pub id: usize,
    pub max_formation_error_m: f64,
    pub rms_formation_error_m: f64,
    pub final_formation_error_m: f64,
}

/// `summary.json`'s `separation`: pairs of agents closer than the scenario's
/// `min_separation_m`, checked at every record tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SeparationSummary {
    pub min_separation_m: f64,
    /// Times a pair came closer than `min_separation_m` (each entry into a breach counts once).
    pub breaches: u64,
    /// Pairs [a, b], a < b, that breached at least once.
    pub pairs: Vec<[usize; 2]>,
    pub first_breach_s: Option<f64>,
}

/// How a run ended, judged from its fault record. A failure counts as recovered when the
/// agent's process was restarted and rejoined, or when it was the leader and its `[failover]`
/// successor took over; it was planned when `--inject` caused it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum RunOutcome {
    /// No agent failed. Exit status 0.
    #[default]
    Completed,
    /// Every failure was injected and every one recovered. Exit status 0.
    RecoveredAsPlanned,
    /// Every failure recovered, but at least one was not injected: an agent crashed or hung
    /// on its own and the restart policy brought it back. Exit status 3.
    Recovered,
    /// An agent was down at the end (no restart, or the restarts ran out) and no successor
    /// took its place, or record rows never came and no failure says why. Exit status 1.
    Failed,
    /// Ctrl-C ended the run early. Exit status 130.
    Interrupted,
    /// `simulate` stopped where a state became non-finite or left the physical envelope (the
    /// records up to then are kept). Exit status 2.
    Diverged,
}

impl RunOutcome {
    /// The outcome from the faults of a run that was not interrupted, the agents whose
    /// process was down at its end and the record rows that never came
    /// (`timing.missing_record_rows`).
    pub fn judge(
        faults: &[FaultEvent],
        agents_down_at_end: &[usize],
        handover: Option<&HandoverSummary>,
        missing_record_rows: u64,
    ) -> RunOutcome {
        let replaced = |agent: usize| handover.is_some_and(|h| h.from == agent);
        if agents_down_at_end.iter().any(|&agent| !replaced(agent)) {
            return RunOutcome::Failed;
        }
        if failure_count(faults) == 0 {
            // Rows missing with no failure to explain them: something silenced agents
            // unnoticed, and the run did not fly as its records would have it.
            return if missing_record_rows == 0 {
                RunOutcome::Completed
            } else {
                RunOutcome::Failed
            };
        }
        // Each failure (an `exited` line) is planned when an injection of the same agent
        // came after its previous failure.
        let mut injected = std::collections::HashSet::new();
        let mut all_planned = true;
        for fault in faults {
            match fault.kind {
                FaultKind::InjectedKill | FaultKind::InjectedHang => {
                    injected.insert(fault.agent);
                }
                FaultKind::Exited => all_planned &= injected.remove(&fault.agent),
                _ => {}
            }
        }
        if all_planned {
            RunOutcome::RecoveredAsPlanned
        } else {
            RunOutcome::Recovered
        }
    }

    /// The key summary.json spells it with (`recovered_as_planned`).
    pub const fn key(self) -> &'static str {
        match self {
            RunOutcome::Completed => "completed",
            RunOutcome::RecoveredAsPlanned => "recovered_as_planned",
            RunOutcome::Recovered => "recovered",
            RunOutcome::Failed => "failed",
            RunOutcome::Interrupted => "interrupted",
            RunOutcome::Diverged => "diverged",
        }
    }

    pub const fn exit_code(self) -> u8 {
        match self {
            RunOutcome::Completed | RunOutcome::RecoveredAsPlanned => 0,
            RunOutcome::Recovered => 3,
            RunOutcome::Failed => 1,
            RunOutcome::Interrupted => 130,
            RunOutcome::Diverged => 2,
        }
    }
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
    /// None when the leader had sent nothing.
    pub detection_latency_ns: Option<u64>,
    /// Simulated time of the old leader's first state as a follower, when it came back
    /// (restarted, or only late) and stepped down for its successor.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub old_leader_stepped_down_s: Option<f64>,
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

/// One pair's losses for one cause.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LinkLossSummary {
    /// [a, b], a < b, numbered from 1.
    pub agents: [usize; 2],
    /// Why it was lost (the `cause` column of `links.csv`).
    pub cause: LinkCause,
    pub times: usize,
    pub first_s: f64,
}

impl LinkNetworkSummary {
    /// The counts of the link over which agent index `receiver` hears `sender`.
    pub fn from_counts(
        receiver: usize,
        sender: usize,
        counts: &control::network::LinkCounts,
    ) -> Self {
        Self {
            from: sender + 1,
            to: receiver + 1,
            lost_packets: counts.lost_packets,
            used_ticks: counts.used_ticks,
            held_ticks: counts.held_ticks,
            missing_ticks: counts.missing_ticks,
            mean_age_ticks: counts.age_ticks_sum as f64 / counts.used_ticks.max(1) as f64,
        }
    }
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
    /// The lowest altitude over the record ticks.
    #[serde(default)]
    pub min_altitude_m: Option<f64>,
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
    /// How many phase groups the agents' wake-ups were spread over, a period / groups apart
    /// (1: all at once; the agent count: each its own; more: each its own and the last
    /// groups empty).
    #[serde(default = "one_group")]
    pub phase_groups: u32,
    /// Agents that left no timing file and no interval (numbers from 1).
    pub agents_without_timing: Vec<usize>,
    /// Every agent's figures merged.
    pub fleet: LoopFigures,
    pub agents: Vec<AgentTiming>,
    /// Agent states the coordinator refused (wrong agent, non-finite, sequence backwards).
    pub rejected_states_at_coordinator: u64,
    /// Realtime: the latest any agent's state reached the coordinator past its tick's
    /// deadline (wake-up lateness plus compute, looked at once a millisecond, or once a tick
    /// in a fleet slower than 1 kHz): the progress line's `latest state`.
    #[serde(default)]
    pub latest_state_past_deadline_ns: Option<u64>,
    /// Record rows that never reached the coordinator.
    pub missing_record_rows: u64,
    /// Record rows the link lost on the way that the coordinator had from their agents' host
    /// instead (asked for when overdue); they are in the records like any other.
    pub record_rows_from_hosts: u64,
    /// Agents whose process was down when the run ended (numbers from 1).
    pub agents_down_at_end: Vec<usize>,
    /// Where in its period the realtime clock started, from a survey of the host's pauses
    /// (absent: not placed, `--no-phase-placement` or lockstep).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub phase_placement: Option<PhasePlacement>,
    /// A fleet across hosts (`--hosts`): each host's agents, with the probe that ran beside
    /// them where one did (`soak`, `bench fleet`); the coordinator's own host first, as
    /// `(coordinator)`. Empty on one host.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub hosts: Vec<HostTiming>,
    /// Realtime: what this host's agents' ticks cost against what their cores give, measured
    /// over the first second of flight (absent: lockstep, or the fleet flew too briefly).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub capacity: Option<Capacity>,
}

/// What a fleet's ticks cost against what its cores give: the agents' CPU per wake-up times
/// the agents times the rate, beside the cores less what else ran on them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Capacity {
    /// The agents measured (this host's).
    pub agents: usize,
    pub rate_hz: f64,
    /// How long the measure ran (wall seconds, from just after the fleet's start).
    pub window_s: f64,
    /// The agents' CPU per wake-up (a tick, or a late wake-up that caught up on several: a
    /// fleet over capacity wakes less often than its rate, and this is what each wake-up took).
    pub cpu_per_tick_us: f64,
    /// What the agents need to run every tick: CPU per tick x agents x rate, in cores.
    pub needed_cores: f64,
    /// The cores the agents were given (every online core when not pinned).
    pub cores: usize,
    /// What else used those cores meanwhile (the coordinator, other processes, interrupts, the
    /// hypervisor's steal), in cores.
    pub host_share_cores: f64,
    /// The fleet needs more than the cores less the host's share.
    pub over_capacity: bool,
}

impl Capacity {
    /// The measure of `agents` agents at `rate_hz` that used `agents_cpu_s` and woke
    /// `wake_ups` times in `window_s`, on `cores` cores that were idle `cores_idle_s` in all:
    /// what the agents could have had is their own time and the idle time, the rest was the
    /// host's.
    pub fn measured(
        agents: usize,
        rate_hz: f64,
        window_s: f64,
        agents_cpu_s: f64,
        wake_ups: u64,
        cores: usize,
        cores_idle_s: f64,
    ) -> Option<Capacity> {
        if wake_ups == 0 || window_s <= 0.0 {
            return None;
        }
        let cpu_per_tick_s = agents_cpu_s / wake_ups as f64;
        let needed_cores = cpu_per_tick_s * agents as f64 * rate_hz;
        let available_cores = (agents_cpu_s + cores_idle_s) / window_s;
        let host_share_cores = (cores as f64 - available_cores).clamp(0.0, cores as f64);
        Some(Capacity {
            agents,
            rate_hz,
            window_s,
            cpu_per_tick_us: cpu_per_tick_s * 1e6,
            needed_cores,
            cores,
            host_share_cores,
            over_capacity: needed_cores > cores as f64 - host_share_cores,
        })
    }

    /// In a line: `over capacity: the fleet needs 2.31 cores at 1000 Hz (64 agents x 36.1 us
    /// a tick); its 2 cores give 1.79 (2 less the host's share of 0.21)`.
    pub fn describe(&self) -> String {
        let has = self.cores as f64 - self.host_share_cores;
        let cores = match self.cores {
            1 => "1 core gives".to_string(),
            n => format!("{n} cores give"),
        };
        format!(
            "{}: the fleet needs {:.2} cores at {} Hz ({} agents x {:.1} us a tick); its \
             {cores} {has:.2} ({} less the host's share of {:.2}), measured over {:.1} s",
            if self.over_capacity {
                "OVER CAPACITY"
            } else {
                "capacity"
            },
            self.needed_cores,
            self.rate_hz,
            self.agents,
            self.cpu_per_tick_us,
            self.cores,
            self.host_share_cores,
            self.window_s,
        )
    }
}

/// The name `timing.hosts` gives the coordinator's own host.
pub const COORDINATOR_HOST: &str = "(coordinator)";

/// One host's entry of the timing report of a fleet across hosts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct HostTiming {
    /// The hosts file's name of the host, or `(coordinator)`.
    pub host: String,
    /// The agents that flew there (numbers from 1).
    pub agents: Vec<usize>,
    /// Their figures merged.
    pub figures: LoopFigures,
    /// The host probe beside them: threads with the fleet's period, priority and that host's
    /// cores that do nothing else (absent: no probe ran there, or its file did not come home).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub probe: Option<ProbeFigures>,
}

impl HostTiming {
    /// Give the coordinator's own host's entry of `hosts` (if any) the probe that ran beside its
    /// agents here: the other hosts' probes come home with their files, this one does not.
    pub fn set_probe_here(hosts: &mut [HostTiming], lateness_ns: &Histogram<u64>, period_ns: u64) {
        if let Some(here) = hosts.iter_mut().find(|h| h.host == COORDINATOR_HOST) {
            here.probe = Some(ProbeFigures::of(lateness_ns, period_ns));
        }
    }

    /// Deadline overruns per tick of the host's agents (`None` with no tick).
    pub fn overrun_rate(&self) -> Option<f64> {
        (self.figures.ticks > 0)
            .then(|| self.figures.deadline_overruns as f64 / self.figures.ticks as f64)
    }
}

/// What a host probe measured over a run.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct ProbeFigures {
    /// Its threads' wake-ups, each deadline counted.
    pub wake_ups: u64,
    /// Wake-ups later than one period: the host's counterpart of the agents' overruns.
    pub overruns: u64,
    /// How late its threads woke after each deadline.
    pub lateness_ns: Percentiles,
}

impl ProbeFigures {
    /// The figures of a probe's lateness over a run of wall period `period_ns`.
    pub fn of(lateness_ns: &Histogram<u64>, period_ns: u64) -> Self {
        Self {
            wake_ups: lateness_ns.len(),
            overruns: runtime::probe::overruns(lateness_ns, period_ns),
            lateness_ns: Percentiles::of(lateness_ns),
        }
    }

    /// Overruns per wake-up (`None` with no wake-up: a rate of nothing is not zero).
    pub fn overrun_rate(&self) -> Option<f64> {
        (self.wake_ups > 0).then(|| self.overruns as f64 / self.wake_ups as f64)
    }
}

/// `timing.phase_placement`: where in its period the fleet's clock started, chosen from a
/// survey of the host's pauses on the fleet's cores just before (`runtime::host_pauses`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "outcome", rename_all = "snake_case")]
pub enum PhasePlacement {
    Placed {
        /// The cores surveyed.
        cores: Vec<usize>,
        /// How long each was surveyed (ms).
        survey_ms: f64,
        /// The share of the survey in which a timer would have fired late: a thread one
        /// priority above the agents slept to deadlines 40 us apart, and every wake-up more
        /// than 30 us late counts until it came.
        paused_fraction: f64,
        longest_pause_us: f64,
        /// Tick 0 was this far into a period of CLOCK_MONOTONIC (us); each agent's phase comes
        /// on top.
        start_phase_us: f64,
        /// What the surveyed pauses would have added to an agent's wake-up, on average per
        /// tick, at that start ...
        expected_lateness_us: f64,
        /// ... at a start chosen at random (what a clock not placed gets, on average) ...
        random_expected_lateness_us: f64,
        /// ... and at the worst start.
        worst_expected_lateness_us: f64,
        /// Per core surveyed (one entry for a fleet not pinned: the probe's one thread, not
        /// pinned either), where a host probe beside the fleet (`soak`, `bench fleet`)
        /// woke: this long after each tick's start (us), beside the core's agent that the
        /// pauses would delay most and at least 40 us clear of every agent's deadline there.
        #[serde(default)]
        probe_phase_us: Vec<f64>,
    },
    /// No survey could be made; the clock started where it fell.
    SurveyFailed { error: String },
}

impl PhasePlacement {
    pub fn of(
        survey: &runtime::host_pauses::PauseSurvey,
        placement: &runtime::host_pauses::Placement,
    ) -> Self {
        PhasePlacement::Placed {
            cores: survey.cores.clone(),
            survey_ms: survey.span_ns as f64 / 1e6,
            paused_fraction: survey.paused_fraction(),
            longest_pause_us: survey.longest_pause_ns() as f64 / 1e3,
            start_phase_us: placement.start_phase_ns as f64 / 1e3,
            expected_lateness_us: placement.expected_lateness_ns / 1e3,
            random_expected_lateness_us: placement.random_expected_lateness_ns / 1e3,
            worst_expected_lateness_us: placement.worst_expected_lateness_ns / 1e3,
            probe_phase_us: placement
                .probe_phases_ns
                .iter()
                .map(|&ns| ns as f64 / 1e3)
                .collect(),
        }
    }

    pub fn failed(error: &runtime::host_pauses::SurveyError) -> Self {
        PhasePlacement::SurveyFailed {
            error: error.to_string(),
        }
    }

    /// One line for people: what the survey saw and where the clock started.
    pub fn describe(&self) -> String {
        match self {
            PhasePlacement::Placed {
                survey_ms,
                paused_fraction,
                longest_pause_us,
                start_phase_us,
                expected_lateness_us,
                random_expected_lateness_us,
                worst_expected_lateness_us,
                ..
            } => format!(
                "phase placement: timers fired late {:.2} % of a {survey_ms:.0} ms survey of the \
                 fleet's cores (by up to {longest_pause_us:.0} us); the clock started \
                 {start_phase_us:.0} us into its period, where that adds {expected_lateness_us:.2} \
                 us to a tick on average ({random_expected_lateness_us:.2} us at a random start, \
                 {worst_expected_lateness_us:.2} us at the worst)",
                paused_fraction * 100.0
            ),
            PhasePlacement::SurveyFailed { error } => {
                format!("phase placement: not done ({error}); the clock started where it fell")
            }
        }
    }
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
    /// `one_hop_latency_ns` of the neighbours on another host only (count 0 on one host).
    #[serde(default)]
    pub cross_host_one_hop_latency_ns: Percentiles,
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
            cross_host_one_hop_latency_ns: of(Figure::CrossHostOneHopLatency),
        }
    }

    pub fn figure(&self, figure: Figure) -> &Percentiles {
        match figure {
            Figure::WakeLateness => &self.wake_lateness_ns,
            Figure::OneHopLatency => &self.one_hop_latency_ns,
            Figure::DataAge => &self.data_age_ns,
            Figure::Compute => &self.compute_ns,
            Figure::CrossHostOneHopLatency => &self.cross_host_one_hop_latency_ns,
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
    /// Wall-clock seconds since the fleet started, when the coordinator saw the event (or
    /// caused it).
    pub wall_s: f64,
    /// Simulated time of the event: for `hung`, the time of the agent's last state (where it
    /// stopped), not of the kill that followed.
    pub sim_t_s: f64,
    /// Agent number, from 1.
    pub agent: usize,
    pub kind: FaultKind,
    pub detail: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn capacity_is_the_cpu_per_wake_up_for_every_tick_against_the_cores_less_the_hosts_share() {
        // 64 agents at 1 kHz over 0.8 s: 51,200 wake-ups in 1.28 CPU s (25 us each), on two
        // cores idle 0.1 s in all: the host took 0.275 of a core; 1.6 needed, 1.725 left.
        let fits = Capacity::measured(64, 1000.0, 0.8, 1.28, 51_200, 2, 0.1).expect("measured");
        assert!((fits.cpu_per_tick_us - 25.0).abs() < 1e-9);
        assert!((fits.needed_cores - 1.6).abs() < 1e-9);
        assert!((fits.host_share_cores - 0.275).abs() < 1e-9);
        assert!(!fits.over_capacity, "{fits:?}");
        // Over capacity the agents wake less often than their rate; each wake-up's cost still
        // says what every tick would need: 1.5 CPU s for 40,000 wake-ups is 2.4 cores.
        let over = Capacity::measured(64, 1000.0, 0.8, 1.5, 40_000, 2, 0.02).expect("measured");
        assert!((over.needed_cores - 2.4).abs() < 1e-9);
        assert!(over.over_capacity);
        assert!(
            over.describe().starts_with(
                "OVER CAPACITY: the fleet needs 2.40 cores at 1000 Hz (64 agents x 37.5 us a tick); its 2 cores give 1.90 (2 less the host's share of 0.10)"
            ),
            "{}",
            over.describe()
        );
        assert_eq!(Capacity::measured(64, 1000.0, 0.8, 1.5, 0, 2, 1.6), None);
    }

    fn fault(agent: usize, kind: FaultKind) -> FaultEvent {
        FaultEvent {
            wall_s: 0.0,
            sim_t_s: 0.0,
            agent,
            kind,
            detail: String::new(),
        }
    }

    fn handover(from: usize) -> HandoverSummary {
        HandoverSummary {
            from,
            to: from + 1,
            leader_last_state_s: 1.0,
            taken_over_s: 1.5,
            detection_latency_ns: Some(500_000_000),
            old_leader_stepped_down_s: None,
        }
    }

    #[test]
    fn outcomes_tell_a_planned_recovery_from_a_failure() {
        use FaultKind::*;
        assert_eq!(RunOutcome::judge(&[], &[], None, 0), RunOutcome::Completed);
        // Rows that never came, and no fault to say why: not completed.
        assert_eq!(RunOutcome::judge(&[], &[], None, 12), RunOutcome::Failed);
        let injected = [
            fault(3, InjectedKill),
            fault(3, Exited),
            fault(3, Restarted),
            fault(3, Rejoined),
        ];
        assert_eq!(
            RunOutcome::judge(&injected, &[], None, 0),
            RunOutcome::RecoveredAsPlanned
        );
        // The same agent failing again on its own is not planned.
        let again = [&injected[..], &[fault(3, Exited), fault(3, Restarted)]].concat();
        assert_eq!(
            RunOutcome::judge(&again, &[], None, 0),
            RunOutcome::Recovered
        );
        let hung = [
            fault(2, Hung),
            fault(2, Exited),
            fault(2, Restarted),
            fault(2, Rejoined),
        ];
        assert_eq!(
            RunOutcome::judge(&hung, &[], None, 0),
            RunOutcome::Recovered
        );
        assert_eq!(
            RunOutcome::judge(&injected, &[3], None, 0),
            RunOutcome::Failed
        );
        // A killed leader whose successor took over is recovered; without one it is a failure.
        let leader = [fault(1, InjectedKill), fault(1, Exited)];
        assert_eq!(
            RunOutcome::judge(&leader, &[1], Some(&handover(1)), 0),
            RunOutcome::RecoveredAsPlanned
        );
        assert_eq!(
            RunOutcome::judge(&leader, &[1], None, 0),
            RunOutcome::Failed
        );
        assert_eq!(RunOutcome::Recovered.exit_code(), 3);
        assert_eq!(RunOutcome::Failed.key(), "failed");
    }
}
