//! The coordinator's loop while the fleet flies: lockstep or realtime, range emulation,
//! events, faults and restarts.

use std::path::Path;
use std::time::{Duration, Instant};

use control::plant::PlantState;
use ipc_types::{AgentStateMsg, CommandKind, LinkMaskMsg};
use runtime::schedule::{wall_period_ns, LoopSchedule};
use runtime::transport::{self, TransportError};
use runtime::{host_pauses, rt};
use scenario::Scenario;

use comm_range::{LinkTracker, PositionHistory};
use hosts::HostEvent;
use launch::supervise::{
    self, FaultEvent, FaultKind, InjectionKind, InjectionSchedule, RestartPolicy,
};
use records::sink::RecordSink;
use records::summary::{HandoverSummary, PhasePlacement};

use super::capacity::CapacityWatch;
use super::children::{Children, Phase};
use super::collector::RecordCollector;
use super::error::RunError;
use super::observer::{FleetObserver, FleetStatus};
use super::ports::{poll_states, poll_states_of, Ports};
use ipc_types::RunMode;
use launch::{spawn_agent, RunOptions};

/// Send SetBlocked when the set of blocked agents at `tick` changed.
pub(super) fn apply_events(
    scenario: &Scenario,
    ports: &mut Ports,
    blocked: &mut [bool],
    tick: u64,
) -> Result<(), TransportError> {
    let t_s = scenario.tick_time_s(tick);
    let mut changed = false;
    for (i, b) in blocked.iter_mut().enumerate() {
        let now = scenario.is_blocked(i, t_s);
        changed |= now != *b;
        *b = now;
    }
    if changed {
        ports.command(CommandKind::SetBlocked, tick, |c| {
            for (i, b) in blocked.iter().enumerate() {
                if *b {
                    c.set_agent_flag(i);
                }
            }
        })?;
    }
    Ok(())
}

/// Judge the links at `tick` on the agents' positions (each pair at a tick both ends have
/// reached), write their events and bring the mask up to date; whether the mask changed.
pub(super) fn update_links(
    links: &mut LinkTracker,
    mask: &mut LinkMaskMsg,
    tick: u64,
    positions: &PositionHistory,
    sink: &mut RecordSink,
) -> Result<bool, RunError> {
    // Written as they come: the loop allocates nothing.
    let mut written = Ok(());
    links.update(
        tick,
        |a, b| positions.distance_m(a, b),
        |event| {
            if written.is_ok() {
                written = sink.link_event(event);
            }
        },
    );
    written?;
    // The mask is the range's and the processes' (the agents apply loss and the graph
    // themselves), which a link down for another cause can change without an event.
    let mut changed = false;
    for (link, &(a, b)) in links.pairs().iter().enumerate() {
        let up = links.is_up(a, b);
        if mask.is_up(link) != up {
            mask.set(link, up);
            changed = true;
        }
    }
    mask.tick = tick;
    Ok(changed)
}

/// The coordinator's own period in realtime mode (wall clock).
pub(super) const COORDINATOR_PERIOD_NS: u64 = 1_000_000;
/// Coordinator periods between two looks for exited children (one waitpid per child each):
/// a dead agent is noticed within this many milliseconds.
pub(super) const EXIT_CHECK_PERIODS: u64 = 16;
/// Coordinator periods between two Rejoin commands to an agent that has not rejoined yet.
pub(super) const REJOIN_RESEND_PERIODS: u64 = 10;
/// Coordinator periods between two hand-outs of the fleet's description to new tools.
pub(super) const INFO_PERIODS: u64 = 100;
/// A restarted agent that has not rejoined within this long has failed again.
pub(super) const REJOIN_TIMEOUT: Duration = Duration::from_secs(10);

/// How much longer than the hang timeout another host's agent may be silent before the
/// coordinator gives up on it itself. Its host judges it at the hang timeout (it hears its
/// agents whatever the network does, so it can tell hung from cut) and its report takes a few
/// milliseconds to come; the coordinator's own verdict, which cannot, is for the silence nobody
/// explained: a host process stopped, or the network to it down.
pub(super) const HOST_VERDICT_GRACE: Duration = Duration::from_millis(500);

/// Which agents' state streams a realtime coordinator period reads: every one when the
/// fleet ticks once a coordinator period or faster, else each in its turn, about once a tick
/// of its own: ten reads for each new state at 100 Hz cost the coordinator of 512 agents
/// 10.6-12.9 % of a core in flight, the turns 8.3-9.4 %. Nothing is lost by the turns: each
/// stream buffers four states and the coordinator uses the newest; the lateness figures come
/// from the states' own send times.
pub(super) struct StateTurns {
    agent_count: usize,
    per_period: usize,
    next: usize,
}

impl StateTurns {
    pub(super) fn new(agent_count: usize, fleet_wall_period_ns: u64) -> Self {
        let per_period =
            (agent_count as u64 * COORDINATOR_PERIOD_NS).div_ceil(fleet_wall_period_ns);
        Self {
            agent_count,
            per_period: (per_period as usize).clamp(1, agent_count.max(1)),
            next: 0,
        }
    }

    /// The agents to read this period: one range, or two where the turn wraps round.
    pub(super) fn take(&mut self) -> [std::ops::Range<usize>; 2] {
        let start = self.next;
        let end = start + self.per_period;
        self.next = end % self.agent_count.max(1);
        if end <= self.agent_count {
            [start..end, 0..0]
        } else {
            [start..self.agent_count, 0..end - self.agent_count]
        }
    }
}

/// How long an agent has been silent at `now_ns`, by its newest state `last` (counted from
/// the fleet's start at the earliest).
fn silence(last: &AgentStateMsg, clock: &FleetClock, now_ns: u64) -> Duration {
    Duration::from_nanos(now_ns.saturating_sub(last.send_time_ns.max(clock.start_ns)))
}

/// When a period sends the link mask.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum LinksOut {
    /// Every period (lockstep: each granted tick carries it).
    Always,
    /// When it changed (realtime: the agents keep the last one).
    OnChange,
}

/// What a mode loop borrows from its flight: the run's settings and the fleet's parts.
pub(super) struct LoopParts<'a> {
    pub(super) scenario: &'a Scenario,
    pub(super) options: &'a RunOptions,
    pub(super) timing_dir: &'a Path,
    /// Each agent's newest state, from its ready state on.
    pub(super) latest: &'a mut [Option<AgentStateMsg>],
    pub(super) ports: &'a mut Ports,
    pub(super) children: &'a mut Children,
    pub(super) hosts: &'a mut hosts::Hosts,
    /// The run's records, written off the loop.
    pub(super) sink: &'a mut RecordSink,
    pub(super) collector: &'a mut RecordCollector,
    pub(super) observer: &'a mut dyn FleetObserver,
}

/// What both mode loops work on: the borrowed parts and the state of the run they fly.
pub(super) struct ModeLoop<'a> {
    pub(super) parts: LoopParts<'a>,
    pub(super) links: LinkTracker,
    /// Each agent's recent positions, for the range.
    pub(super) positions: PositionHistory,
    pub(super) mask: Box<LinkMaskMsg>,
    pub(super) blocked: Vec<bool>,
    pub(super) faults: Vec<FaultEvent>,
    /// What the flight could not do as asked (an injected fault another host did not cause).
    pub(super) warnings: Vec<String>,
    pub(super) run_started: Instant,
    pub(super) rejected_states: u64,
    pub(super) injections: InjectionSchedule,
    pub(super) worst_lateness_ns: Option<u64>,
    /// The sequence of each agent's state last looked at for lateness.
    pub(super) lateness_seen: Vec<u64>,
    /// When each agent's newest state reached the coordinator.
    pub(super) heard: Vec<Heard>,
    /// The leader's newest state, while it leads, and the change of leader once seen.
    pub(super) leader_last: Option<AgentStateMsg>,
    pub(super) handover: Option<HandoverSummary>,
    /// Where in its period the realtime clock is to start, and why (`place_clock`).
    pub(super) placement: Option<ClockPlacement>,
    /// Realtime: whether this host's agents fit their cores, from the first second of flight.
    pub(super) capacity: Option<CapacityWatch>,
}

impl<'a> ModeLoop<'a> {
    /// A run about to fly on `parts`: every link up, nobody blocked, no fault yet, the clock
    /// of the run started now. `rejected_states` counts the implausible states seen at
    /// start-up.
    pub(super) fn new(
        parts: LoopParts<'a>,
        rejected_states: u64,
        placement: Option<ClockPlacement>,
    ) -> Self {
        let scenario = parts.scenario;
        let n = scenario.agent_count();
        ModeLoop {
            links: LinkTracker::new(
                &scenario.graphs,
                scenario.comm_range_m,
                &scenario.network.model,
            ),
            positions: PositionHistory::new(&scenario.initial_states),
            mask: Box::new(LinkMaskMsg::all_up(0)),
            blocked: vec![false; n],
            faults: Vec::new(),
            warnings: Vec::new(),
            run_started: Instant::now(),
            rejected_states,
            injections: InjectionSchedule::new(&parts.options.injections),
            worst_lateness_ns: None,
            lateness_seen: vec![u64::MAX; n],
            heard: vec![Heard::default(); n],
            leader_last: None,
            handover: None,
            placement,
            capacity: None,
            parts,
        }
    }
}

/// When the coordinator last got a new state of an agent, by its own clock: another host's
/// agent is judged silent by this, not by the state's send time, since two hosts' clocks need
/// not agree.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Heard {
    sequence: u64,
    at_ns: u64,
}

/// Where in its period a realtime fleet's clock is to start.
pub(super) struct ClockPlacement {
    pub(super) report: PhasePlacement,
    /// The wall period and where in it the clock starts and a host probe stands (`None`: the
    /// survey failed).
    pub(super) placed: Option<(u64, host_pauses::Placement)>,
}

/// With `place_phase` (realtime): survey the host's pauses on the fleet's cores and choose
/// where in its period the clock starts. Called before the agents are started, so that the
/// survey sees the host and not 64 agents polling for their Start; the host's fixed pauses do
/// not move meanwhile. A survey that fails leaves the start where it falls, and says why.
pub(super) fn place_clock(scenario: &Scenario, options: &RunOptions) -> Option<ClockPlacement> {
    if !options.place_phase || options.mode != RunMode::Realtime {
        return None;
    }
    let n = scenario.agent_count();
    let schedule = |index: usize| {
        LoopSchedule::new(
            0,
            scenario.dt_s(),
            options.time_scale,
            options.phase_groups,
            index,
            n,
        )
    };
    let period_ns = schedule(0).period_ns;
    // The agents of this host only: the survey is of this host's cores.
    let agents: Vec<host_pauses::AgentPhase> = (0..n)
        .filter(|index| !options.agents_elsewhere.contains(&(index + 1)))
        .map(|index| host_pauses::AgentPhase {
            core_slot: rt::core_slot(&options.cores, index),
            phase_ns: schedule(index).phase_ns,
        })
        .collect();
    let priority = runtime::probe::priority_beside(options.realtime.fifo_priority);
    Some(
        match host_pauses::survey(&options.cores, priority, host_pauses::SURVEY_SPAN) {
            Ok(survey) => {
                let placement = host_pauses::place(&survey, period_ns, &agents);
                ClockPlacement {
                    report: PhasePlacement::of(&survey, &placement),
                    placed: Some((period_ns, placement)),
                }
            }
            Err(error) => ClockPlacement {
                report: PhasePlacement::failed(&error),
                placed: None,
            },
        },
    )
}

/// The realtime clock every agent follows.
#[derive(Debug, Clone, Copy)]
pub(super) struct FleetClock {
    pub(super) start_ns: u64,
    pub(super) time_scale: f64,
    pub(super) phase_groups: u32,
}

impl ModeLoop<'_> {
    pub(super) fn poll_states(&mut self) -> Result<(), TransportError> {
        self.rejected_states += poll_states(self.parts.ports, self.parts.latest)?;
        self.watch_handover();
        Ok(())
    }

    /// As [`ModeLoop::poll_states`], for the agents whose turn it is.
    fn poll_states_in_turn(&mut self, turns: &mut StateTurns) -> Result<(), TransportError> {
        for agents in turns.take() {
            self.rejected_states += poll_states_of(self.parts.ports, self.parts.latest, agents)?;
        }
        self.watch_handover();
        Ok(())
    }

    /// `[failover]`: note the leader's newest state, and the successor's first state as the
    /// leader.
    fn watch_handover(&mut self) {
        let Some(failover) = self.parts.scenario.failover else {
            return;
        };
        let leader = self.parts.scenario.graphs.leader_at(0);
        if let Some(handover) = &mut self.handover {
            // The old leader back as a follower: its first state without the flag.
            if handover.old_leader_stepped_down_s.is_none() {
                if let Some(msg) = self.parts.latest[leader] {
                    let after = self.parts.scenario.tick_time_s(msg.tick) > handover.taken_over_s;
                    if after && msg.flags & AgentStateMsg::FLAG_LEADER == 0 {
                        handover.old_leader_stepped_down_s =
                            Some(self.parts.scenario.tick_time_s(msg.tick));
                    }
                }
            }
            return;
        }
        if let Some(msg) = self.parts.latest[leader] {
            self.leader_last = Some(msg);
        }
        let Some(successor) = self.parts.latest[failover.successor] else {
            return;
        };
        if successor.flags & AgentStateMsg::FLAG_LEADER == 0 {
            return;
        }
        let last = self.leader_last;
        self.handover = Some(HandoverSummary {
            from: leader + 1,
            to: failover.successor + 1,
            leader_last_state_s: last.map_or(0.0, |m| self.parts.scenario.tick_time_s(m.tick)),
            taken_over_s: self.parts.scenario.tick_time_s(successor.tick),
            detection_latency_ns: last
                .map(|m| successor.send_time_ns.saturating_sub(m.send_time_ns)),
            old_leader_stepped_down_s: None,
        });
    }

    pub(super) fn plants(&self) -> Vec<PlantState> {
        self.parts
            .latest
            .iter()
            .enumerate()
            .map(|(i, s)| {
                s.map_or(self.parts.scenario.initial_states[i], |m| PlantState {
                    values: m.plant,
                })
            })
            .collect()
    }

    /// Agents killed as hung whose exit has not been noticed yet.
    fn killed_not_ended(&self) -> usize {
        let children = &self.parts.children.children;
        children
            .iter()
            .filter(|p| matches!(p.phase, Phase::Up) && p.kill_sent)
            .count()
    }

    /// Each agent's newest plant state into `plants` and into the position history (in
    /// place: the loop allocates nothing).
    fn refresh_plants(&mut self, plants: &mut [PlantState]) {
        for (agent, (plant, msg)) in plants.iter_mut().zip(self.parts.latest.iter()).enumerate() {
            if let Some(msg) = msg {
                plant.values = msg.plant;
                self.positions.record(agent, msg.tick, plant);
            }
        }
    }

    pub(super) fn status(&self, sim_t_s: f64) -> FleetStatus {
        let pairs = self.links.pairs();
        FleetStatus {
            sim_t_s,
            duration_s: self.parts.scenario.duration_s,
            wall_s: self.run_started.elapsed().as_secs_f64(),
            links_up: pairs
                .iter()
                .filter(|(a, b)| self.links.is_up(*a, *b))
                .count(),
            links_total: pairs.len(),
            agents_up: self
                .parts
                .children
                .children
                .iter()
                .filter(|p| matches!(p.phase, Phase::Up) && !p.kill_sent)
                .count(),
            agent_count: self.parts.scenario.agent_count(),
            // An agent killed as hung is a failure from the kill on, not from its exit's notice.
            failures: records::summary::failure_count(&self.faults) + self.killed_not_ended(),
            worst_lateness_ms: self.worst_lateness_ns.map(|ns| ns as f64 / 1e6),
        }
    }

    /// One period of the coordinator's work, the same in both modes: the agents' newest
    /// states into the range emulation (judged at `state_tick`), the link mask out, the
    /// events and the reference of `tick` out, and the record rows in. Allocates nothing
    /// (`tests` below count it).
    pub(super) fn coordinate(
        &mut self,
        plants: &mut [PlantState],
        state_tick: u64,
        tick: u64,
        links_out: LinksOut,
    ) -> Result<(), RunError> {
        let changed = self.judge_links(plants, state_tick)?;
        if changed || links_out == LinksOut::Always {
            self.parts.ports.publish_links(&self.mask)?;
        }
        apply_events(
            self.parts.scenario,
            self.parts.ports,
            &mut self.blocked,
            tick,
        )?;
        self.parts
            .ports
            .publish_reference(self.parts.scenario, tick)?;
        self.collect_records()
    }

    /// The agents' newest states into the range emulation, judged at `state_tick`; whether
    /// the mask changed.
    fn judge_links(
        &mut self,
        plants: &mut [PlantState],
        state_tick: u64,
    ) -> Result<bool, RunError> {
        self.refresh_plants(plants);
        update_links(
            &mut self.links,
            &mut self.mask,
            state_tick,
            &self.positions,
            self.parts.sink,
        )
    }

    /// The record rows that came, into the run's files.
    fn collect_records(&mut self) -> Result<(), RunError> {
        self.parts
            .collector
            .drain(&self.parts.ports.records, self.parts.sink, self.parts.hosts)
    }

    /// Returns whether a termination signal cut the run short.
    pub(super) fn lockstep(&mut self) -> Result<bool, RunError> {
        let scenario = self.parts.scenario;
        let ticks = scenario.tick_count();
        let mut plants = self.plants();
        self.parts.ports.publish_info(rt::monotonic_ns())?;
        self.parts.ports.command(CommandKind::Start, 0, |_| {})?;
        self.parts.observer.started(rt::monotonic_ns(), None);
        let progress_every = (scenario.loop_rate_hz as u64).max(1);
        for tick in 0..=ticks {
            // Wait for every agent's state of this tick.
            let mut polls = 0u64;
            loop {
                self.poll_states()?;
                if self
                    .parts
                    .latest
                    .iter()
                    .all(|s| s.is_some_and(|s| s.tick == tick))
                {
                    break;
                }
                polls += 1;
                if polls.is_multiple_of(1024) {
                    if rt::termination_requested() {
                        return Ok(true);
                    }
                    // Lockstep cannot go on without every agent, here or elsewhere.
                    let ended = self.parts.children.exited();
                    if let Some((agent_id, status)) =
                        ended.or_else(|| self.host_events(tick).into_iter().next())
                    {
                        return Err(RunError::AgentDied { agent_id, status });
                    }
                }
                if polls > 64 {
                    std::thread::yield_now();
                }
            }
            if tick == ticks {
                // The last states are in: their records and link events, and no more ticks.
                self.judge_links(&mut plants, tick)?;
                self.collect_records()?;
                break;
            }
            if tick.is_multiple_of(progress_every) {
                self.parts.ports.serve_info()?;
                let status = self.status(scenario.tick_time_s(tick));
                self.parts.observer.progress(&status);
            }
            // Every agent is at `tick`: the mask goes out each tick, for the agents to step on.
            self.coordinate(&mut plants, tick, tick, LinksOut::Always)?;
            self.parts.ports.command(CommandKind::Tick, tick, |_| {})?;
        }
        // The last record tick may still be on its way.
        let deadline = Instant::now() + Duration::from_secs(5);
        while self.parts.collector.next_tick <= ticks && Instant::now() < deadline {
            self.parts.collector.drain(
                &self.parts.ports.records,
                self.parts.sink,
                self.parts.hosts,
            )?;
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(false)
    }

    /// Starts the realtime fleet's clock: r(0) and the initial mask out before anyone starts,
    /// then Start with the clock, placed where the host's pauses delay the agents least.
    fn start_clock(&mut self, plants: &mut [PlantState]) -> Result<FleetClock, RunError> {
        let options = self.parts.options;
        // Give every agent time to see Start before tick 0.
        let earliest_ns = rt::monotonic_ns() + 100_000_000;
        let clock = FleetClock {
            start_ns: match self.placement.as_ref().and_then(|p| p.placed.as_ref()) {
                Some((period_ns, placed)) => {
                    host_pauses::align_start(earliest_ns, *period_ns, placed.start_phase_ns)
                }
                None => earliest_ns,
            },
            time_scale: options.time_scale,
            phase_groups: options.phase_groups,
        };
        // Publish r(0) and the initial mask before anyone starts.
        self.poll_states()?;
        self.coordinate(plants, 0, 0, LinksOut::Always)?;
        self.parts.ports.publish_info(clock.start_ns)?;
        self.parts.ports.command(CommandKind::Start, 0, |c| {
            c.start_time_ns = clock.start_ns;
            c.time_scale = clock.time_scale;
            c.phase_groups = clock.phase_groups;
        })?;
        let probe_phases_ns = self
            .placement
            .as_ref()
            .and_then(|p| p.placed.as_ref())
            .map(|(_, placed)| placed.probe_phases_ns.as_slice());
        self.parts.observer.started(clock.start_ns, probe_phases_ns);
        Ok(clock)
    }

    /// Returns whether a termination signal cut the run short.
    pub(super) fn realtime(&mut self) -> Result<bool, RunError> {
        let scenario = self.parts.scenario;
        let ticks = scenario.tick_count();
        let mut plants = self.plants();
        let clock = self.start_clock(&mut plants)?;
        self.capacity = self.watch_capacity(&clock);
        let end_wall_ns = clock.start_ns + (scenario.duration_s / clock.time_scale * 1e9) as u64;
        let give_up_ns = end_wall_ns + 10_000_000_000;
        let mut iteration = 0u64;
        let mut last_progress_s = -1.0;
        let mut turns = StateTurns::new(
            scenario.agent_count(),
            wall_period_ns(scenario.dt_s(), clock.time_scale),
        );
        while self.parts.collector.next_tick <= ticks {
            iteration += 1;
            rt::sleep_until_ns(
                clock.start_ns.saturating_sub(100_000_000) + iteration * COORDINATOR_PERIOD_NS,
            );
            let now_ns = rt::monotonic_ns();
            if rt::termination_requested() {
                return Ok(true);
            }
            if now_ns > give_up_ns {
                return Err(RunError::FellBehind {
                    seconds: (now_ns - end_wall_ns) as f64 * 1e-9,
                });
            }
            let sim_t_s = (now_ns.saturating_sub(clock.start_ns)) as f64 * 1e-9 * clock.time_scale;
            let tick = ((sim_t_s * scenario.loop_rate_hz) as u64).min(ticks);
            self.poll_states_in_turn(&mut turns)?;
            self.note_arrivals(now_ns);
            self.track_lateness(&clock);
            self.judge_capacity();
            if iteration.is_multiple_of(EXIT_CHECK_PERIODS) {
                self.supervise(tick, &clock, now_ns)?;
            }
            if iteration.is_multiple_of(REJOIN_RESEND_PERIODS) {
                self.rejoin_restarted(&clock, tick)?;
            }
            if iteration.is_multiple_of(INFO_PERIODS) {
                self.parts.ports.serve_info()?;
            }
            let since_start = Duration::from_nanos(now_ns.saturating_sub(clock.start_ns));
            // Faults are for the flight, not for the wait for the last records.
            if tick < ticks {
                for kind in self.injections.due(since_start) {
                    self.inject(kind, tick);
                }
            }
            let state_tick = self
                .parts
                .latest
                .iter()
                .flatten()
                .map(|m| m.tick)
                .max()
                .unwrap_or(0);
            self.coordinate(&mut plants, state_tick, tick, LinksOut::OnChange)?;
            if sim_t_s - last_progress_s >= 1.0 {
                last_progress_s = sim_t_s;
                let status = self.status(sim_t_s.min(scenario.duration_s));
                self.parts.observer.progress(&status);
                self.parts.sink.flush()?;
            }
        }
        Ok(false)
    }

    /// Measure whether this host's agents fit their cores, from the fleet's start on.
    fn watch_capacity(&self, clock: &FleetClock) -> Option<CapacityWatch> {
        let pids = self.parts.children.pids();
        let n = self.parts.scenario.agent_count();
        let here = (1..=n).map(|id| pids.iter().any(|p| p.0 == id)).collect();
        let wall_rate_hz = self.parts.scenario.loop_rate_hz * clock.time_scale;
        CapacityWatch::start(
            clock.start_ns,
            pids.into_iter().map(|p| p.1).collect(),
            here,
            self.parts.options.cores.clone(),
            wall_rate_hz,
            runtime::probe::priority_beside(self.parts.options.realtime.fifo_priority),
        )
    }

    /// Leave the agents' wake-ups for the capacity measure; say its result when it comes.
    fn judge_capacity(&mut self) {
        let Some(watch) = &mut self.capacity else {
            return;
        };
        watch.count(self.parts.latest);
        if let Some(capacity) = watch.take_new() {
            self.parts.observer.capacity(&capacity);
            if capacity.over_capacity {
                self.warnings.push(capacity.describe());
            }
        }
    }

    /// Note, at `now_ns`, which agents' states are new since the last look.
    fn note_arrivals(&mut self, now_ns: u64) {
        for (heard, state) in self.heard.iter_mut().zip(self.parts.latest.iter()) {
            if let Some(state) = state {
                if state.sequence != heard.sequence || heard.at_ns == 0 {
                    *heard = Heard {
                        sequence: state.sequence,
                        at_ns: now_ns,
                    };
                }
            }
        }
    }

    /// An agent publishes its state of tick k once it has computed tick k-1: how far past
    /// tick k-1's deadline that was.
    pub(super) fn track_lateness(&mut self, clock: &FleetClock) {
        let n = self.parts.scenario.agent_count();
        for (i, state) in self.parts.latest.iter().enumerate() {
            let Some(state) = state else { continue };
            if state.tick == 0 || self.lateness_seen[i] == state.sequence {
                continue;
            }
            self.lateness_seen[i] = state.sequence;
            let schedule = LoopSchedule::new(
                clock.start_ns,
                self.parts.scenario.dt_s(),
                clock.time_scale,
                clock.phase_groups,
                i,
                n,
            );
            let late_ns = state
                .send_time_ns
                .saturating_sub(schedule.deadline_ns(state.tick - 1));
            self.worst_lateness_ns =
                Some(self.worst_lateness_ns.map_or(late_ns, |w| w.max(late_ns)));
            self.parts
                .observer
                .state_seen(i + 1, state.send_time_ns, late_ns);
        }
    }

    pub(super) fn fault(&mut self, agent_id: usize, tick: u64, kind: FaultKind, detail: String) {
        let event = FaultEvent {
            wall_s: self.run_started.elapsed().as_secs_f64(),
            sim_t_s: self.parts.scenario.tick_time_s(tick),
            agent: agent_id,
            kind,
            detail,
        };
        self.parts.observer.fault(&event);
        self.faults.push(event);
    }

    /// What the other hosts said since the last look: the agents that ended there, each with
    /// how (their hung verdicts recorded as faults), and the processes they started.
    fn host_events(&mut self, tick: u64) -> Vec<(usize, String)> {
        let mut ended: Vec<(usize, String)> = Vec::new();
        for event in self.parts.hosts.events() {
            match event {
                // A host process that went took its agents with it: those flying. One being
                // restarted already may have been started by the host's next process (a host
                // killed outright is gone only when its session's lease runs out, after the
                // silence rule gave up on its agents); if not, its rejoin times out.
                HostEvent::Gone { host, agents } => {
                    let children = &mut *self.parts.children;
                    let flying = agents
                        .into_iter()
                        .filter(|&id| matches!(children.get(id).phase, Phase::Up));
                    ended.extend(flying.map(|id| {
                        let why = format!(
                            "host `{host}` is gone (its host process ended or cannot be reached)"
                        );
                        (id, why)
                    }));
                }
                // Its agents start anew once their restarts are due.
                HostEvent::Back { .. } => {}
                HostEvent::AgentExited {
                    agent_id,
                    incarnation,
                    status,
                    hung,
                } => {
                    // An older process's end (one given up on) is old news.
                    let process = self.parts.children.get(agent_id);
                    if process.incarnation == incarnation {
                        // Unless the coordinator gave up on its silence first.
                        let judged = matches!(process.phase, Phase::Down { .. });
                        if let (Some(why), false) = (hung, judged) {
                            self.fault(agent_id, tick, FaultKind::Hung, why);
                        }
                        ended.push((agent_id, status));
                    }
                }
                HostEvent::Started {
                    agent_id,
                    incarnation,
                    pid,
                } => {
                    self.parts
                        .observer
                        .agent_started(agent_id, incarnation, pid.unwrap_or(0));
                }
                HostEvent::StartFailed {
                    agent_id,
                    incarnation,
                    reason,
                } => {
                    if self.parts.children.get(agent_id).incarnation == incarnation {
                        ended.push((agent_id, format!("its host did not start it: {reason}")));
                    }
                }
                HostEvent::Signalled {
                    agent_id,
                    kind,
                    host,
                } => {
                    let (fault, what) = injected(kind);
                    let detail = format!("{what} by --inject (on host `{host}`)");
                    self.fault(agent_id, tick, fault, detail);
                }
                HostEvent::SignalFailed {
                    agent_id,
                    kind,
                    reason,
                } => {
                    let (_, what) = injected(kind);
                    self.parts.children.get(agent_id).faulted_at = None;
                    self.warnings.push(format!(
                        "--inject: {what} of agent {agent_id} was not done: {reason}"
                    ));
                }
            }
        }
        ended
    }

    /// Agent `index`'s newest state: `last`, or, when `last` is older than the hang timeout, a
    /// newer one its stream holds. The streams are read in turns ([`StateTurns`]): after the
    /// coordinator itself was held up (its cores taken by the agents), an agent whose turn has
    /// not come yet would look silent since the hold-up, so its stream is read before it is
    /// judged hung.
    fn newest_state(
        &mut self,
        index: usize,
        last: AgentStateMsg,
        clock: &FleetClock,
        now_ns: u64,
    ) -> Result<AgentStateMsg, RunError> {
        if silence(&last, clock, now_ns) <= self.parts.options.hang_timeout {
            return Ok(last);
        }
        self.rejected_states +=
            poll_states_of(self.parts.ports, self.parts.latest, index..index + 1)?;
        Ok(self.parts.latest[index].unwrap_or(last))
    }

    /// Notice agents that exited or hung, and restart those whose time has come.
    pub(super) fn supervise(
        &mut self,
        tick: u64,
        clock: &FleetClock,
        now_ns: u64,
    ) -> Result<(), RunError> {
        let ticks = self.parts.scenario.tick_count();
        // Agents that ended, here or on another host, each with how.
        let mut ended = self.host_events(tick);
        // Hung: up, not finished, and silent for longer than the timeout.
        for index in 0..self.parts.scenario.agent_count() {
            let agent_id = index + 1;
            let process = self.parts.children.get(agent_id);
            if !matches!(process.phase, Phase::Up) || process.kill_sent {
                continue;
            }
            let Some(last) = self.parts.latest[index] else {
                continue;
            };
            if process.child.is_none() {
                self.judge_silence_elsewhere(index, last.tick, clock, now_ns);
                continue;
            }
            let last = self.newest_state(index, last, clock, now_ns)?;
            let silent = silence(&last, clock, now_ns);
            if let Some(why) =
                supervise::hung(silent, last.tick, ticks, self.parts.options.hang_timeout)
            {
                self.parts.children.signal(agent_id, libc::SIGKILL);
                self.parts.children.get(agent_id).kill_sent = true;
                // Drawn where it stopped: its last state's tick, not the kill's.
                self.fault(
                    agent_id,
                    last.tick,
                    FaultKind::Hung,
                    format!("{why}; killed"),
                );
                // Its exit is handled below, now or at the next look.
            }
        }
        while let Some(exit) = self.parts.children.exited() {
            ended.push(exit);
        }
        for (agent_id, status) in ended {
            self.agent_down(agent_id, tick, status);
        }
        // Restarts that are due.
        for index in 0..self.parts.scenario.agent_count() {
            let agent_id = index + 1;
            let process = self.parts.children.get(agent_id);
            let Phase::Down {
                restart_at: Some(at),
            } = process.phase
            else {
                continue;
            };
            if Instant::now() < at {
                continue;
            }
            let Some(resume) = self.parts.latest[index] else {
                continue;
            };
            let incarnation = process.incarnation + 1;
            let elsewhere = self.parts.hosts.host_of(agent_id).is_some();
            if elsewhere {
                // Its host process gone: the restart waits until it is back.
                if !self.parts.hosts.host_present(agent_id) {
                    continue;
                }
                self.parts.hosts.start_agent(agent_id, incarnation)?;
            } else {
                let child = spawn_agent(
                    self.parts.scenario,
                    self.parts.options,
                    self.parts.timing_dir,
                    agent_id,
                    incarnation,
                )
                .map_err(|source| RunError::Restart { agent_id, source })?;
                self.parts
                    .observer
                    .agent_started(agent_id, incarnation, child.id());
                self.parts.children.get(agent_id).child = Some(child);
            }
            let process = self.parts.children.get(agent_id);
            process.kill_sent = false;
            process.incarnation = incarnation;
            process.restarts += 1;
            process.phase = Phase::Rejoining {
                since: Instant::now(),
                resume,
            };
        }
        Ok(())
    }

    /// Another host's agent (index `index`, newest state of tick `last_tick`) that has reached
    /// the coordinator with nothing for longer than the hang timeout and its host's grace, its
    /// host having said nothing of it, is given up on: whatever silenced it (its host process
    /// stopped, the network to it down, a stop this coordinator did not send), the fleet flies
    /// without it and the restart policy applies (a restart asks its host to end the old process).
    fn judge_silence_elsewhere(
        &mut self,
        index: usize,
        last_tick: u64,
        clock: &FleetClock,
        now_ns: u64,
    ) {
        let agent_id = index + 1;
        let heard_ns = self.heard[index].at_ns.max(clock.start_ns);
        let silent = Duration::from_nanos(now_ns.saturating_sub(heard_ns));
        let timeout = self.parts.options.hang_timeout + HOST_VERDICT_GRACE;
        let ticks = self.parts.scenario.tick_count();
        let Some(why) = supervise::hung(silent, last_tick, ticks, timeout) else {
            return;
        };
        let host = self
            .parts
            .hosts
            .host_of(agent_id)
            .unwrap_or("?")
            .to_string();
        let detail = format!(
            "{why}, and host `{host}` said nothing of it: its host process or the network to it \
             is silent"
        );
        self.fault(agent_id, last_tick, FaultKind::Hung, detail);
        self.agent_down(
            agent_id,
            last_tick,
            format!("given up on (on host `{host}`)"),
        );
    }

    /// Agent `agent_id`'s process ended (`status` says how): its links go down, and the
    /// restart policy says whether and when its next process starts.
    fn agent_down(&mut self, agent_id: usize, tick: u64, status: String) {
        let process = self.parts.children.get(agent_id);
        if matches!(process.phase, Phase::Down { .. }) {
            return;
        }
        let noticed = process
            .faulted_at
            .take()
            .map(|at| {
                format!(
                    "; noticed {:.0} ms after the fault",
                    at.elapsed().as_secs_f64() * 1e3
                )
            })
            .unwrap_or_default();
        let restarts = process.restarts;
        let restart_in = self.parts.options.restart.next_restart_after(restarts);
        process.phase = Phase::Down {
            restart_at: restart_in.map(|wait| Instant::now() + wait),
        };
        self.links.set_agent_down(agent_id - 1, true);
        self.fault(
            agent_id,
            tick,
            FaultKind::Exited,
            format!("{status}{noticed}"),
        );
        match restart_in {
            Some(wait) => {
                let detail = format!("restart {} in {:.1} s", restarts + 1, wait.as_secs_f64());
                self.fault(agent_id, tick, FaultKind::Restarted, detail);
            }
            None => {
                let detail = match self.parts.options.restart {
                    RestartPolicy::Never => "restart policy `never`".to_string(),
                    RestartPolicy::OnFailure { max_restarts, .. } => {
                        format!("restarted {max_restarts} time(s) already, the limit")
                    }
                };
                self.fault(agent_id, tick, FaultKind::GaveUp, detail);
            }
        }
        // Its node and ports are stale now: remove them before a successor opens its own.
        transport::clean_stale_resources();
    }

    /// Tell restarted agents to rejoin, until their state shows they have.
    pub(super) fn rejoin_restarted(
        &mut self,
        clock: &FleetClock,
        tick: u64,
    ) -> Result<(), RunError> {
        for index in 0..self.parts.scenario.agent_count() {
            let agent_id = index + 1;
            let Phase::Rejoining { since, resume } = self.parts.children.get(agent_id).phase else {
                continue;
            };
            let rejoined = self.parts.latest[index].is_some_and(|s| s.sequence > resume.sequence);
            if rejoined {
                self.parts.children.get(agent_id).phase = Phase::Up;
                self.links.set_agent_down(index, false);
                let detail = format!(
                    "flying again {:.0} ms after its restart, from its state of tick {}",
                    since.elapsed().as_secs_f64() * 1e3,
                    resume.tick
                );
                self.fault(agent_id, tick, FaultKind::Rejoined, detail);
                continue;
            }
            if since.elapsed() > REJOIN_TIMEOUT {
                // Counts as failing again: the exit check restarts or gives up.
                self.parts.children.get(agent_id).phase = Phase::Up;
                let seconds = REJOIN_TIMEOUT.as_secs();
                if self.parts.hosts.host_of(agent_id).is_some() {
                    // Its host ends the process when asked for the next one.
                    self.fault(
                        agent_id,
                        tick,
                        FaultKind::Hung,
                        format!("not back within {seconds} s"),
                    );
                    self.agent_down(agent_id, tick, "given up on".to_string());
                } else {
                    self.parts.children.get(agent_id).kill_sent = true;
                    self.parts.children.signal(agent_id, libc::SIGKILL);
                    let detail = format!("not back within {seconds} s; killed");
                    self.fault(agent_id, tick, FaultKind::Hung, detail);
                }
                continue;
            }
            self.parts.ports.command(CommandKind::Rejoin, tick, |c| {
                c.set_agent_flag(index);
                c.start_time_ns = clock.start_ns;
                c.time_scale = clock.time_scale;
                c.phase_groups = clock.phase_groups;
                c.resume = resume;
            })?;
        }
        Ok(())
    }

    pub(super) fn inject(&mut self, kind: InjectionKind, tick: u64) {
        let children = &self.parts.children.children;
        let hosts = &*self.parts.hosts;
        let eligible = |agent_id: usize| {
            let process = &children[agent_id - 1];
            let reachable = process.child.is_some() || hosts.host_present(agent_id);
            matches!(process.phase, Phase::Up) && reachable
        };
        let victim = match kind {
            InjectionKind::KillLeader => {
                let leader = self.parts.scenario.graphs.leader_at(tick) + 1;
                eligible(leader).then_some(leader)
            }
            _ => self
                .injections
                .victim(self.parts.scenario.agent_count(), eligible),
        };
        let Some(agent_id) = victim else {
            return;
        };
        let (fault, what) = injected(kind);
        if self.parts.hosts.host_of(agent_id).is_some() {
            // Its host sends the signal; the fault is recorded when it says it did.
            let incarnation = self.parts.children.get(agent_id).incarnation;
            match self.parts.hosts.inject(agent_id, incarnation, kind) {
                Ok(()) => self.parts.children.get(agent_id).faulted_at = Some(Instant::now()),
                Err(error) => self.warnings.push(format!(
                    "--inject: {what} of agent {agent_id} was not done: {error}"
                )),
            }
            return;
        }
        let signal = match kind {
            InjectionKind::KillAgent | InjectionKind::KillLeader => libc::SIGKILL,
            InjectionKind::HangAgent => libc::SIGSTOP,
        };
        if self.parts.children.signal(agent_id, signal) {
            self.parts.children.get(agent_id).faulted_at = Some(Instant::now());
            self.fault(agent_id, tick, fault, format!("{what} by --inject"));
        }
    }
}

/// The fault an injection records and the signal it sends, by name.
fn injected(kind: InjectionKind) -> (FaultKind, &'static str) {
    match kind {
        InjectionKind::KillAgent | InjectionKind::KillLeader => {
            (FaultKind::InjectedKill, "SIGKILL")
        }
        InjectionKind::HangAgent => (FaultKind::InjectedHang, "SIGSTOP"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Which agents `periods` coordinator periods read, counted per agent.
    fn reads(turns: &mut StateTurns, agent_count: usize, periods: usize) -> Vec<usize> {
        let mut read = vec![0; agent_count];
        for _ in 0..periods {
            for agents in turns.take() {
                for i in agents {
                    read[i] += 1;
                }
            }
        }
        read
    }

    #[test]
    fn every_agent_is_read_once_a_tick_of_its_own() {
        // 1,024 agents at 100 Hz: 103 a period, every one within a fleet period of 10.
        let mut turns = StateTurns::new(1024, 10_000_000);
        assert!(reads(&mut turns, 1024, 10).iter().all(|&n| n >= 1));
        // 5 agents at 800 Hz (200 Hz at time scale 4): 4 a period, wrapping round.
        let mut turns = StateTurns::new(5, 1_250_000);
        assert_eq!(turns.take(), [0..4, 0..0]);
        assert_eq!(turns.take(), [4..5, 0..3]);
        assert!(reads(&mut turns, 5, 5).iter().all(|&n| n >= 3));
        // At 1 kHz and faster every period reads every agent, as before.
        for period_ns in [1_000_000, 500_000] {
            let mut turns = StateTurns::new(64, period_ns);
            assert_eq!(reads(&mut turns, 64, 3), vec![3; 64]);
        }
    }
}
