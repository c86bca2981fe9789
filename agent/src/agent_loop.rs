//! The agent's loop, in three phases as copper-rs lays out a task: [`AgentLoop::new`] creates
//! every port and buffer the loop will touch; the run flies tick by tick ([`AgentLoop::tick`]
//! in real time, or ticks granted one by one in lockstep); the stop phase hands the last
//! interval to the reporter and waits for the coordinator's Stop.
//!
//! Inside a tick there is no allocation of ours, no lock and no I/O other than iceoryx2's
//! shared-memory ports (`tests/zero_alloc.rs` counts the allocations of 10,000 ticks; iceoryx2
//! 0.10 itself allocates one `Rc` per sample sent).

use std::path::PathBuf;
use std::time::Duration;

use control::network::{DelayConvention, LinkInbox, StateHistory};
use control::plant::PlantState;
use control::position::FormationSchedule;
use control::topology::{link_number, TopologySchedule};
use control::vehicle::{
    step_agent, step_down, take_over, AgentConfig, AgentState, TickInput, TickTotals, CHANNELS,
};
use iceoryx2::port::update_connections::UpdateConnections;
use ipc_types::{
    names, AgentStateMsg, CommandKind, CommandMsg, LinkMaskMsg, ReferenceMsg, RunMode,
};
use runtime::rt;
use runtime::schedule::LoopSchedule;
use runtime::timing::{
    prepare_interval_reporter, AgentTimings, Figure, PreparedReporter, TimingFileError,
};
use runtime::transport::{
    self, FleetServices, FleetSizing, Iceoryx2Error, Ipc, Pub, Sub, TransportError,
};
use scenario::Scenario;

use crate::options::{AgentExit, AgentOptions};

/// How often an agent waiting for Start or Rejoin looks for it. Well inside the coordinator's
/// 100 ms between Start and tick 0; every look is a SCHED_FIFO wake-up with a connection
/// update, and the agents up first look while the rest start: at 200 us, 128 waiting agents
/// kept both cores busy and starved the coordinator that was to start them (the fleet began
/// 0.6 s late; without the real-time settings it did not start within 30 s); at 2 ms, 256 took
/// 9.8-10.2 s to fly, at 10 ms 6.5-8.2 s, at 25 ms 7.6-8.1 s (readiness, a neighbour's state
/// seen at a look, came later).
const WAIT_POLL_PERIOD: Duration = Duration::from_millis(10);
/// The looks per second a whole waiting fleet may take: 256 agents at [`WAIT_POLL_PERIOD`].
/// A larger fleet looks less often, so that its waiting agents leave the coordinator the
/// cores it needs to bring them up and to collect their records at the end: 1,024 agents
/// waiting 1 ms apart after their flight starved it until they gave up, 30 s later.
const FLEET_WAIT_LOOKS_PER_S: f64 = 25_600.0;

/// How often an agent of a fleet of `agent_count` looks for the coordinator's word while it
/// waits (for Start, Rejoin or Stop): every [`WAIT_POLL_PERIOD`], or less often in a fleet
/// of more than 256; at 1,024, every 40 ms, still well inside the 100 ms before tick 0.
fn wait_poll_period(agent_count: usize) -> Duration {
    WAIT_POLL_PERIOD.max(Duration::from_secs_f64(
        agent_count as f64 / FLEET_WAIT_LOOKS_PER_S,
    ))
}
/// How long an agent holds its vehicle once the coordinator is gone, before it exits.
const COORDINATOR_LOST_HOLD_NS: u64 = 1_000_000_000;

/// Why the loop stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum LoopError {
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error("no word from the coordinator for {0:.1} s; giving up")]
    CoordinatorSilent(f64),
    /// The coordinator died; the vehicle was held this many seconds.
    #[error("the coordinator is gone; held the vehicle for {0:.1} s and exited")]
    CoordinatorLost(f64),
    /// Without its interval log a soak would judge this agent without figures: refuse to fly.
    #[error("cannot write the interval log: {0}")]
    IntervalLog(#[source] TimingFileError),
}

/// What a tick says about the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    Continue,
    Exit(AgentExit),
}

/// A neighbour's stream and what was last accepted from it.
struct NeighbourPort {
    index: usize,
    subscriber: Sub<AgentStateMsg>,
    service: String,
    last: Option<AgentStateMsg>,
    /// Lockstep: a state of a later tick than the one being computed, kept for its tick
    /// (a fast neighbour can be one tick ahead).
    ahead: Option<AgentStateMsg>,
    /// The emulated network between that neighbour and this agent; each packet keeps its send
    /// time.
    inbox: LinkInbox<u64>,
    /// It flies on another host: its latency also counts in the cross-host figure.
    cross_host: bool,
    /// Its link's bit in the link mask; `None` for a pair no graph links (the leader's
    /// `[failover]` successor), which the range never takes down.
    link: Option<usize>,
    /// The newest mask's bit for it.
    link_up: bool,
}

impl NeighbourPort {
    fn accept(&mut self, msg: AgentStateMsg, now_ns: u64, timings: &mut AgentTimings) {
        if let Some(last) = self.last {
            // Samples the neighbour sent that this agent never saw.
            let missed = msg.sequence.saturating_sub(last.sequence + 1);
            timings.count(|c| c.overwritten_samples += missed);
        }
        // Tick 0's state was sent while the fleet was still starting up.
        if msg.tick > 0 {
            let latency_ns = now_ns.saturating_sub(msg.send_time_ns);
            timings.record(Figure::OneHopLatency, latency_ns);
            if self.cross_host {
                timings.record(Figure::CrossHostOneHopLatency, latency_ns);
            }
        }
        self.inbox.offer(
            msg.tick,
            &PlantState { values: msg.plant },
            msg.send_time_ns,
        );
        self.last = Some(msg);
    }
}

/// A publisher with its service's name (for errors).
struct Outbox<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Copy + 'static> {
    publisher: Pub<T>,
    name: String,
}

impl<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Copy + 'static> Outbox<T> {
    fn open(service: &transport::Service<T>, name: String) -> Result<Self, TransportError> {
        Ok(Self {
            publisher: transport::publisher(service, &name)?,
            name,
        })
    }

    fn send(&self, value: T) -> Result<(), TransportError> {
        transport::send(&self.publisher, value, &self.name)
    }
}

/// A subscriber with its service's name (for errors).
struct Inbox<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Copy + 'static> {
    subscriber: Sub<T>,
    name: String,
}

/// The realtime run's clock and interval reports, set by [`AgentLoop::start_realtime`].
struct RealtimeRun {
    schedule: LoopSchedule,
    next_report_ns: u64,
    holding_since_ns: Option<u64>,
}

/// How the wait before the run ended (once per run: its size does not matter).
#[allow(clippy::large_enum_variant)]
enum Begin {
    Realtime { start: CommandMsg, first_tick: u64 },
    Lockstep,
    Exit(AgentExit),
}

/// What the coordinator asked since the last look.
enum Pending {
    Nothing,
    Tick(u64),
    Start(CommandMsg),
    Rejoin(CommandMsg),
    Stop,
}

/// One agent's loop: everything it touches, created before it starts.
pub struct AgentLoop {
    agent_id: usize,
    index: usize,
    config: AgentConfig,
    scenario_ticks: u64,
    record_every: u64,
    agent_count: usize,
    state: AgentState,
    totals: TickTotals,
    sequence: u64,
    record_sequence: u64,
    state_out: Outbox<AgentStateMsg>,
    record_out: Outbox<AgentStateMsg>,
    neighbours: Vec<NeighbourPort>,
    /// This agent's own past states, for terms that compare them with delayed neighbours.
    history: StateHistory,
    convention: DelayConvention,
    /// Who hears whom at each tick (scheduled switches of the graph).
    graphs: TopologySchedule,
    /// Set when this agent is the `[failover]` successor: the leader to watch, and the ticks of
    /// silence after which it takes over.
    failover: Option<(usize, u64)>,
    /// The tick this agent took over from a silent leader.
    took_over_at: Option<u64>,
    /// Set when this agent is the leader a `[failover]` successor may replace: the successor,
    /// whose states it watches (a port of its own when the graph does not have it hear it).
    successor: Option<usize>,
    /// The tick this agent stopped leading because its successor leads (it came back after
    /// the handover: restarted, or only late).
    stepped_down_at: Option<u64>,
    /// Only the leader hears the reference (Q = diag(1, 0, ..., 0)).
    reference_in: Option<Inbox<ReferenceMsg>>,
    links_in: Inbox<LinkMaskMsg>,
    commands_in: Inbox<CommandMsg>,
    reference: [f64; CHANNELS],
    /// The tick the newest reference is of.
    reference_tick: Option<u64>,
    /// Every agent's formation offset over the run (empty outside formation flight).
    formation: FormationSchedule,
    /// The tick of the newest link mask (its bits are in the neighbours' `link_up`).
    links_tick: u64,
    blocked: bool,
    timings: AgentTimings,
    last_command_ns: u64,
    interval_log: Option<PathBuf>,
    /// Made ready before the wait for Start, begun at Start (realtime).
    prepared_reporter: Option<PreparedReporter>,
    report_interval_ns: u64,
    coordinator_timeout_ns: u64,
    /// How often it looks for the coordinator's word while it waits ([`wait_poll_period`]).
    wait_poll: Duration,
    /// Waiting for a Rejoin (a restarted agent).
    rejoining: bool,
    realtime: Option<RealtimeRun>,
}

/// A port for each neighbour agent `options.agent_id` hears in `scenario`, on any graph.
fn neighbour_ports(
    scenario: &Scenario,
    options: &AgentOptions,
    services: &FleetServices,
) -> Result<Vec<NeighbourPort>, TransportError> {
    let index = options.agent_id - 1;
    let pairs = scenario.graphs.union().link_pairs();
    let mut neighbours = Vec::new();
    for j in scenario.listened_agents(index) {
        let service = names::agent_state(services.fleet, j + 1);
        // Room for one state ahead in lockstep, and some slack.
        let subscriber = transport::subscriber(&services.agent_state(j + 1)?, &service, 4)?;
        neighbours.push(NeighbourPort {
            index: j,
            subscriber,
            service,
            last: None,
            ahead: None,
            inbox: LinkInbox::new(&scenario.network.model, index, j),
            cross_host: options.agents_elsewhere.contains(&(j + 1)),
            link: link_number(&pairs, index, j),
            link_up: true,
        });
    }
    Ok(neighbours)
}

impl AgentLoop {
    /// Start: open every port and allocate every buffer the run will use.
    pub fn new(
        scenario: &Scenario,
        options: &AgentOptions,
        node: &iceoryx2::prelude::Node<Ipc>,
    ) -> Result<Self, TransportError> {
        let agent_id = options.agent_id;
        let index = agent_id - 1;
        let fleet = options.fleet.as_str();
        let services = FleetServices {
            node,
            fleet,
            sizing: FleetSizing::from_scenario(scenario),
        };
        let state_out = Outbox::open(
            &services.agent_state(agent_id)?,
            names::agent_state(fleet, agent_id),
        )?;
        let record_out = Outbox::open(&services.records()?, names::records(fleet))?;
        let neighbours = neighbour_ports(scenario, options, &services)?;
        // The leader watches its successor's states, to step down once it leads.
        let watched_successor = scenario
            .failover
            .map(|f| f.successor)
            .filter(|_| scenario.graphs.leader_at(0) == index);
        let config = scenario.agent_config(index);
        let reference_in = if scenario.hears_reference(index) {
            let name = names::reference(fleet);
            Some(Inbox {
                subscriber: transport::subscriber(&services.reference()?, &name, 1)?,
                name,
            })
        } else {
            None
        };
        let links_name = names::links(fleet);
        let links_in = Inbox {
            subscriber: transport::subscriber(&services.links()?, &links_name, 1)?,
            name: links_name,
        };
        let commands_name = names::commands(fleet);
        let commands_in = Inbox {
            subscriber: transport::subscriber(&services.commands()?, &commands_name, 64)?,
            name: commands_name,
        };
        Ok(Self {
            agent_id,
            index,
            config,
            scenario_ticks: scenario.tick_count(),
            record_every: scenario.record_every_ticks(),
            agent_count: scenario.agent_count(),
            state: AgentState::at(scenario.initial_states[index]),
            totals: TickTotals::default(),
            sequence: 0,
            record_sequence: 0,
            state_out,
            record_out,
            neighbours,
            history: StateHistory::new(scenario.network.model.history_ticks()),
            convention: scenario.network.model.convention,
            graphs: scenario.graphs.clone(),
            failover: scenario
                .failover
                .filter(|f| f.successor == index)
                .map(|f| (scenario.graphs.leader_at(0), f.silence_ticks)),
            took_over_at: None,
            successor: watched_successor,
            stepped_down_at: None,
            reference_in,
            links_in,
            commands_in,
            reference: [0.0; CHANNELS],
            reference_tick: None,
            formation: scenario
                .formation
                .as_ref()
                .map(|f| f.schedule.clone())
                .unwrap_or_default(),
            links_tick: 0,
            blocked: false,
            timings: AgentTimings::new(),
            last_command_ns: rt::monotonic_ns(),
            interval_log: options.interval_log.clone(),
            prepared_reporter: None,
            report_interval_ns: options.report_interval.as_nanos().max(1) as u64,
            coordinator_timeout_ns: options.coordinator_timeout.as_nanos() as u64,
            wait_poll: wait_poll_period(scenario.agent_count()),
            rejoining: options.rejoin,
            realtime: None,
        })
    }

    /// The whole run's timing figures so far.
    /// The run's figures, the reporter's sum of its intervals added in (see
    /// [`AgentTimings::settle`]): for the end of the run, however it ended.
    pub fn settled_timings(&mut self) -> &AgentTimings {
        self.timings.settle(rt::monotonic_ns());
        &self.timings
    }

    /// What the emulated network did on each link this agent hears: (receiver, sender,
    /// counts), this agent the receiver.
    pub fn link_counts(&self) -> Vec<runtime::link_counts::LinkCountsRow> {
        let heard = self.graphs.union().hears(self.index);
        self.neighbours
            .iter()
            .filter(|n| heard.contains(&n.index))
            .map(|n| (self.index, n.index, n.inbox.counts()))
            .collect()
    }

    /// What the run allocates before it flies: the interval reporter's thread and histograms.
    /// Called before the process takes its real-time settings (see `process::run_agent_with`).
    pub fn prepare(&mut self) -> Result<(), LoopError> {
        if let Some(path) = &self.interval_log {
            self.prepared_reporter =
                Some(prepare_interval_reporter(path).map_err(LoopError::IntervalLog)?);
        }
        Ok(())
    }

    /// The run, from the first command to the last: wait for Start (or Rejoin), fly, stop.
    /// `after_tick` is called after each realtime tick (the fault agents add their fault
    /// there; the agent passes a no-op). [`AgentLoop::prepare`] comes first; without it the
    /// interval reporter is made at Start ([`AgentLoop::start_realtime`]).
    pub fn run(&mut self, mut after_tick: impl FnMut(u64)) -> Result<AgentExit, LoopError> {
        let begin = if self.rejoining {
            self.wait_for_rejoin()?
        } else {
            self.wait_for_start()?
        };
        let (start, first_tick) = match begin {
            Begin::Realtime { start, first_tick } => (start, first_tick),
            Begin::Lockstep => return self.run_lockstep(),
            Begin::Exit(exit) => return Ok(exit),
        };
        self.start_realtime(&start)?;
        let schedule = self.schedule(&start);
        let mut tick = first_tick;
        while tick < self.scenario_ticks {
            rt::sleep_until_ns(schedule.deadline_ns(tick));
            let overdue = schedule
                .ticks_overdue(tick, rt::monotonic_ns())
                .min(self.scenario_ticks - 1 - tick);
            if overdue > 0 {
                self.catch_up(tick, overdue)?;
                tick += overdue;
            }
            if let Flow::Exit(exit) = self.tick(tick)? {
                return Ok(exit);
            }
            after_tick(tick);
            tick += 1;
        }
        self.stop_realtime()
    }

    /// Before the fleet starts: announce this agent (tick 0's state), then, once every
    /// neighbour's first state is here, announce it ready; the coordinator starts the fleet when
    /// every agent is ready.
    fn wait_for_start(&mut self) -> Result<Begin, LoopError> {
        self.publish(0)?;
        let mut announced_ready = false;
        loop {
            if rt::termination_requested() {
                return Ok(Begin::Exit(AgentExit::Terminated));
            }
            match self.poll_commands()? {
                Pending::Start(start) if start.mode == RunMode::Lockstep => {
                    return Ok(Begin::Lockstep)
                }
                Pending::Start(start) => {
                    return Ok(Begin::Realtime {
                        start,
                        first_tick: 0,
                    })
                }
                Pending::Stop => return Ok(Begin::Exit(AgentExit::Stopped)),
                _ => {}
            }
            self.check_coordinator()?;
            // Late subscribers receive the history (this tick-0 state) on the next update.
            self.state_out
                .publisher
                .update_connections()
                .map_err(|source| Iceoryx2Error::Connect { source }.on(&self.state_out.name))?;
            self.refresh_inputs(rt::monotonic_ns(), Some(0))?;
            if !announced_ready && self.neighbours.iter().all(|n| n.last.is_some()) {
                let mut ready = self.message(0, self.sequence);
                ready.flags |= AgentStateMsg::FLAG_READY;
                self.sequence += 1;
                self.state_out.send(ready)?;
                announced_ready = true;
            }
            std::thread::sleep(self.wait_poll);
        }
    }

    /// A restarted agent: wait for the coordinator's Rejoin, take the predecessor's last
    /// state from it, and join the running fleet's clock at the next tick.
    fn wait_for_rejoin(&mut self) -> Result<Begin, LoopError> {
        let command = loop {
            if rt::termination_requested() {
                return Ok(Begin::Exit(AgentExit::Terminated));
            }
            match self.poll_commands()? {
                Pending::Rejoin(command) => break command,
                Pending::Stop => return Ok(Begin::Exit(AgentExit::Stopped)),
                _ => {}
            }
            self.check_coordinator()?;
            std::thread::sleep(self.wait_poll);
        };
        self.rejoining = false;
        let resume = command.resume;
        self.state = AgentState {
            plant: PlantState {
                values: resume.plant,
            },
            integral: resume.integral,
        };
        self.totals = TickTotals {
            control_effort: resume.control_effort,
            thrust_saturations: resume.thrust_saturations,
        };
        // Neighbours refuse a sequence that goes backwards: continue the predecessor's.
        self.sequence = resume.sequence + 1;
        // The plant stood still while no process flew it; it resumes at the current tick.
        let period_ns = self.schedule(&command).period_ns;
        let elapsed_ns = rt::monotonic_ns().saturating_sub(command.start_time_ns);
        let first_tick = (elapsed_ns / period_ns + 1)
            .max(resume.tick)
            .min(self.scenario_ticks);
        // The burst chains have memory: replay them to here now rather than in the first tick.
        for neighbour in &mut self.neighbours {
            neighbour.inbox.decide_losses_to(first_tick);
        }
        self.publish(first_tick)?;
        Ok(Begin::Realtime {
            start: command,
            first_tick,
        })
    }

    fn schedule(&self, start: &CommandMsg) -> LoopSchedule {
        LoopSchedule::new(
            start.start_time_ns,
            self.config.dt_s,
            start.time_scale,
            start.phase_groups,
            self.index,
            self.agent_count,
        )
    }

    /// Set the fleet clock from `start` and start the interval reporter: the last step before
    /// the first realtime tick.
    pub fn start_realtime(&mut self, start: &CommandMsg) -> Result<(), LoopError> {
        self.connect_inputs()?;
        let prepared = match self.prepared_reporter.take() {
            Some(prepared) => Some(prepared),
            None => match &self.interval_log {
                Some(path) => {
                    Some(prepare_interval_reporter(path).map_err(LoopError::IntervalLog)?)
                }
                None => None,
            },
        };
        if let Some(prepared) = prepared {
            let (handoff, handle) = prepared
                .begin(start.start_time_ns)
                .map_err(LoopError::IntervalLog)?;
            self.timings.interval = Some(handoff);
            self.timings.reporter = Some(handle);
        }
        // Interval boundaries are multiples of the interval from the fleet's start, also for
        // an agent that rejoins later.
        let since_start_ns = rt::monotonic_ns().saturating_sub(start.start_time_ns);
        let next_report_ns = start.start_time_ns
            + (since_start_ns / self.report_interval_ns + 1) * self.report_interval_ns;
        self.realtime = Some(RealtimeRun {
            schedule: self.schedule(start),
            next_report_ns,
            holding_since_ns: None,
        });
        Ok(())
    }

    /// Connect every subscriber to the publishers that are there now: a connection allocates,
    /// and is better made here than in a tick.
    fn connect_inputs(&self) -> Result<(), TransportError> {
        let connect = |subscriber: &dyn UpdateConnections, name: &str| {
            subscriber
                .update_connections()
                .map_err(|source| Iceoryx2Error::Connect { source }.on(name))
        };
        for neighbour in &self.neighbours {
            connect(&neighbour.subscriber, &neighbour.service)?;
        }
        if let Some(reference_in) = &self.reference_in {
            connect(&reference_in.subscriber, &reference_in.name)?;
        }
        connect(&self.links_in.subscriber, &self.links_in.name)?;
        connect(&self.commands_in.subscriber, &self.commands_in.name)
    }

    /// One realtime tick, just after its deadline: take the inputs, step the law and the
    /// plant, publish the new state, count the timing.
    pub fn tick(&mut self, tick: u64) -> Result<Flow, LoopError> {
        let Some(run) = &self.realtime else {
            return Ok(Flow::Exit(AgentExit::Stopped));
        };
        let schedule = run.schedule;
        let deadline_ns = schedule.deadline_ns(tick);
        let wake_ns = rt::monotonic_ns();
        self.timings
            .record(Figure::WakeLateness, wake_ns.saturating_sub(deadline_ns));
        if rt::termination_requested() {
            return Ok(Flow::Exit(AgentExit::Terminated));
        }
        self.hold_if_coordinator_lost(wake_ns)?;
        if let Pending::Stop = self.poll_commands()? {
            return Ok(Flow::Exit(AgentExit::Stopped));
        }
        self.refresh_inputs(wake_ns, None)?;
        self.step_realtime(tick, wake_ns, schedule.stale_after_ns(), schedule.period_ns);
        self.publish(tick + 1)?;
        self.end_tick(wake_ns, deadline_ns + schedule.period_ns);
        Ok(Flow::Continue)
    }

    /// Overload policy: woken when `count` more deadlines after `tick`'s have passed, the loop
    /// integrates those ticks in one go, from the inputs it has now, and publishes only their
    /// records; `tick + count` then runs as a normal tick. Each caught-up tick's lateness is
    /// recorded as if it had woken now. Running every missed tick with its
    /// own exchange would keep the core busy until caught up: a late `SCHED_FIFO` agent would
    /// starve the others on its core, which would then fall late and do the same. Every tick
    /// is still integrated (the simulated time stays the scenario's), each one counted in
    /// `caught_up_ticks` and as a deadline overrun.
    fn catch_up(&mut self, tick: u64, count: u64) -> Result<(), TransportError> {
        let Some(run) = &self.realtime else {
            return Ok(());
        };
        let schedule = run.schedule;
        let stale_after_ns = schedule.stale_after_ns();
        let wake_ns = rt::monotonic_ns();
        self.refresh_inputs(wake_ns, None)?;
        for late_tick in tick..tick + count {
            // Each missed deadline counts, as a periodic wake-up that ran every tick (or
            // cyclictest) would count it: a stall weighs the same in every histogram.
            self.timings.record(
                Figure::WakeLateness,
                wake_ns.saturating_sub(schedule.deadline_ns(late_tick)),
            );
            self.step_realtime(late_tick, wake_ns, stale_after_ns, schedule.period_ns);
            // The record of a caught-up tick is still due (trajectory.csv has every row).
            if (late_tick + 1).is_multiple_of(self.record_every) {
                self.publish_record(late_tick + 1)?;
            }
        }
        self.timings.count(|c| {
            c.caught_up_ticks += count;
            c.deadline_overruns += count;
        });
        Ok(())
    }

    /// Without a coordinator there is no reference and no range emulation: hold the vehicle
    /// where it is for a while, then give up.
    fn hold_if_coordinator_lost(&mut self, wake_ns: u64) -> Result<(), LoopError> {
        if !rt::coordinator_lost() {
            return Ok(());
        }
        let Some(run) = &mut self.realtime else {
            return Ok(());
        };
        let since_ns = *run.holding_since_ns.get_or_insert(wake_ns);
        self.blocked = true;
        let held_ns = wake_ns - since_ns;
        if held_ns >= COORDINATOR_LOST_HOLD_NS {
            return Err(LoopError::CoordinatorLost(held_ns as f64 * 1e-9));
        }
        Ok(())
    }

    /// The tick's own figures; at an interval's end, the interval goes to the reporter.
    fn end_tick(&mut self, wake_ns: u64, next_deadline_ns: u64) {
        let done_ns = rt::monotonic_ns();
        self.timings
            .record(Figure::Compute, done_ns.saturating_sub(wake_ns));
        if done_ns > next_deadline_ns {
            self.timings.count(|c| c.deadline_overruns += 1);
        }
        let Some(run) = &mut self.realtime else {
            return;
        };
        if done_ns >= run.next_report_ns {
            if let Some(interval) = &mut self.timings.interval {
                interval.rotate(done_ns);
            }
            run.next_report_ns += self.report_interval_ns;
        }
    }

    /// Stop: hand over the last, partial interval, then stay until the coordinator has what
    /// it needs and says stop.
    pub fn stop_realtime(&mut self) -> Result<AgentExit, LoopError> {
        self.timings.settle(rt::monotonic_ns());
        self.realtime = None;
        self.last_command_ns = rt::monotonic_ns();
        loop {
            if rt::termination_requested() {
                return Ok(AgentExit::Terminated);
            }
            if let Pending::Stop = self.poll_commands()? {
                return Ok(AgentExit::Stopped);
            }
            self.check_coordinator()?;
            std::thread::sleep(self.wait_poll);
        }
    }

    /// Whether the reference's terms act on this agent at `tick`: it leads by the graph and
    /// has not stepped down, or it took over.
    fn leads(&self, tick: u64) -> bool {
        self.took_over_at.is_some()
            || (self.graphs.leader_at(tick) == self.index && self.stepped_down_at.is_none())
    }

    /// The newest state accepted from agent index `agent`, if this agent listens to it.
    fn last_state_of(&self, agent: usize) -> Option<AgentStateMsg> {
        self.neighbours
            .iter()
            .find(|n| n.index == agent)
            .and_then(|n| n.last)
    }

    /// The leader whose successor now leads (its states say so) steps down at `tick`, without
    /// a jump in its input, and follows from then on: a fleet has one leader.
    fn step_down_for_successor(&mut self, tick: u64) {
        let Some(successor) = self.successor else {
            return;
        };
        if !self.leads(tick) || self.took_over_at.is_some() {
            return;
        }
        let successor_leads = self
            .last_state_of(successor)
            .is_some_and(|last| last.flags & AgentStateMsg::FLAG_LEADER != 0);
        if successor_leads {
            let offset_m = self.formation.offset_at(self.index, tick);
            step_down(&self.config, &mut self.state, &self.reference, &offset_m);
            self.stepped_down_at = Some(tick);
        }
    }

    fn message(&self, tick: u64, sequence: u64) -> AgentStateMsg {
        let leads = self.leads(tick);
        AgentStateMsg {
            agent_id: self.agent_id as u32,
            flags: if leads { AgentStateMsg::FLAG_LEADER } else { 0 },
            sequence,
            tick,
            send_time_ns: rt::monotonic_ns(),
            plant: self.state.plant.values,
            integral: self.state.integral,
            control_effort: self.totals.control_effort,
            thrust_saturations: self.totals.thrust_saturations,
        }
    }

    /// Publish the state at the start of `tick`, and record it at record ticks.
    fn publish(&mut self, tick: u64) -> Result<(), TransportError> {
        let msg = self.message(tick, self.sequence);
        self.sequence += 1;
        self.state_out.send(msg)?;
        if tick.is_multiple_of(self.record_every) {
            self.publish_record(tick)?;
        }
        Ok(())
    }

    /// The state at the start of record tick `tick`, on the records stream.
    fn publish_record(&mut self, tick: u64) -> Result<(), TransportError> {
        let record = self.message(tick, self.record_sequence);
        self.record_sequence += 1;
        self.record_out.send(record)
    }

    /// Apply the waiting SetBlocked commands and return at the first command that changes the
    /// flow (Start, Tick, Stop), leaving later ones queued for the next call.
    fn poll_commands(&mut self) -> Result<Pending, TransportError> {
        loop {
            let sample =
                self.commands_in.subscriber.receive().map_err(|source| {
                    Iceoryx2Error::Receive { source }.on(&self.commands_in.name)
                })?;
            let Some(sample) = sample else {
                return Ok(Pending::Nothing);
            };
            let command = *sample.payload();
            self.last_command_ns = rt::monotonic_ns();
            match command.kind {
                // Only a sign of life (above).
                CommandKind::Wait => {}
                CommandKind::SetBlocked => self.blocked = command.agent_flag(self.index),
                CommandKind::Stop => return Ok(Pending::Stop),
                CommandKind::Start => return Ok(Pending::Start(command)),
                CommandKind::Tick => return Ok(Pending::Tick(command.tick)),
                // Repeated until the coordinator sees the rejoined state; only the first
                // one addressed to a waiting agent counts.
                CommandKind::Rejoin => {
                    if self.rejoining && command.agent_flag(self.index) {
                        return Ok(Pending::Rejoin(command));
                    }
                }
            }
        }
    }

    /// Give up when the coordinator is gone or has been silent too long (outside the realtime
    /// loop, where the vehicle is not flying: nothing to hold).
    fn check_coordinator(&self) -> Result<(), LoopError> {
        if rt::coordinator_lost() {
            return Err(LoopError::CoordinatorLost(0.0));
        }
        let silent_ns = rt::monotonic_ns().saturating_sub(self.last_command_ns);
        if silent_ns > self.coordinator_timeout_ns {
            return Err(LoopError::CoordinatorSilent(silent_ns as f64 * 1e-9));
        }
        Ok(())
    }

    /// Take the newest reference, link mask and neighbour states, checking each neighbour
    /// message (a bad one is counted and ignored: that link counts as faulty this tick).
    /// With `until_tick`, neighbour states of later ticks are kept for later.
    fn refresh_inputs(
        &mut self,
        now_ns: u64,
        until_tick: Option<u64>,
    ) -> Result<(), TransportError> {
        if let Some(reference_in) = &self.reference_in {
            if let (Some(reference), _) =
                transport::latest(&reference_in.subscriber, &reference_in.name)?
            {
                self.reference = reference.values;
                self.reference_tick = Some(reference.tick);
            }
        }
        // The mask is 8 KiB: read this agent's bits in place rather than through a copy.
        loop {
            let sample = self
                .links_in
                .subscriber
                .receive()
                .map_err(|source| Iceoryx2Error::Receive { source }.on(&self.links_in.name))?;
            let Some(sample) = sample else { break };
            let mask = sample.payload();
            self.links_tick = mask.tick;
            for neighbour in &mut self.neighbours {
                neighbour.link_up = neighbour.link.is_none_or(|link| mask.is_up(link));
            }
        }
        for neighbour in &mut self.neighbours {
            if let Some(ahead) = neighbour
                .ahead
                .take_if(|a| until_tick.is_none_or(|k| a.tick <= k))
            {
                neighbour.accept(ahead, now_ns, &mut self.timings);
            }
            loop {
                let sample = neighbour
                    .subscriber
                    .receive()
                    .map_err(|source| Iceoryx2Error::Receive { source }.on(&neighbour.service))?;
                let Some(sample) = sample else { break };
                let msg = *sample.payload();
                let newest_seen = neighbour.ahead.or(neighbour.last);
                let valid = runtime::transport::plausible_state(
                    &msg,
                    neighbour.index + 1,
                    newest_seen.map(|last| last.sequence),
                );
                if !valid {
                    self.timings.count(|c| c.rejected_messages += 1);
                } else if until_tick.is_some_and(|k| msg.tick > k) {
                    neighbour.ahead = Some(msg);
                } else {
                    neighbour.accept(msg, now_ns, &mut self.timings);
                }
            }
        }
        Ok(())
    }

    /// Control tick `tick` from the current inputs, through the emulated network.
    /// `in_time(received, sent_tick)` says whether the transport delivered a neighbour's
    /// state in time to be used; one that was not counts as a lost link.
    fn step(&mut self, tick: u64, now_ns: u64, in_time: impl Fn(u64, u64) -> bool) {
        self.step_down_for_successor(tick);
        let index = self.index;
        let mut stale = 0;
        let timings = &mut self.timings;
        self.history.record(tick, &self.state.plant);
        let history = &self.history;
        let convention = self.convention;
        let graph = self.graphs.at(tick);
        let formation = &self.formation;
        // A leader this agent took over from is gone: its term with it.
        let gone = self
            .took_over_at
            .and(self.failover)
            .map(|(leader, _)| leader);
        let terms = self.neighbours.iter_mut().filter_map(|n| {
            if !graph.hears(index).contains(&n.index) || gone == Some(n.index) {
                return None;
            }
            if n.last.is_none() {
                stale += 1;
                return None;
            }
            if !n.link_up {
                return None;
            }
            // Missing by the emulated network's rules: not the transport's fault.
            let received = n.inbox.take(tick)?;
            let send_time_ns = *received.meta;
            if !in_time(send_time_ns, received.sent_tick) {
                stale += 1;
                return None;
            }
            timings.record(Figure::DataAge, now_ns.saturating_sub(send_time_ns));
            let offset_m = formation.offset_at(n.index, tick);
            convention
                .term(history, received.sent_tick, received.plant)
                .map(|term| term.with_offset(offset_m))
        });
        let leads = (graph.leader() == index && self.stepped_down_at.is_none())
            || self.took_over_at.is_some();
        let offset_m = self.formation.offset_at(index, tick);
        if self.graphs.takes_over_at(index, tick) || self.took_over_at == Some(tick) {
            take_over(&self.config, &mut self.state, &self.reference, &offset_m);
        }
        let mut input = TickInput::new(leads.then_some(&self.reference), self.blocked);
        input.offset_m = offset_m;
        let report = step_agent(&self.config, &mut self.state, terms, input);
        self.timings.count(|c| c.stale_neighbour_uses += stale);
        self.totals.add(&report, self.config.dt_s);
        self.timings.count(|c| c.ticks += 1);
    }

    /// A realtime step of `tick`: a neighbour's state that reached this agent more than
    /// `stale_after_ns` later than the emulated network delayed it counts as a lost link.
    fn step_realtime(&mut self, tick: u64, wake_ns: u64, stale_after_ns: u64, period_ns: u64) {
        self.watch_leader(tick, wake_ns, period_ns);
        self.step(tick, wake_ns, |send_time_ns, sent_tick| {
            let emulated_ns = tick.saturating_sub(sent_tick) * period_ns;
            wake_ns
                .saturating_sub(send_time_ns)
                .saturating_sub(emulated_ns)
                <= stale_after_ns
        });
    }

    /// The `[failover]` successor: once the leader has sent nothing for its silence ticks, take
    /// over at `tick` (the leader's process died or hangs).
    fn watch_leader(&mut self, tick: u64, wake_ns: u64, period_ns: u64) {
        let Some((leader, silence_ticks)) = self.failover else {
            return;
        };
        if self.took_over_at.is_some() {
            return;
        }
        let silent = self.last_state_of(leader).is_some_and(|last| {
            wake_ns.saturating_sub(last.send_time_ns) > silence_ticks * period_ns
        });
        if silent {
            self.took_over_at = Some(tick);
        }
    }

    /// Lockstep: whether every input of tick `tick` is in (each heard neighbour's state, the
    /// link mask, and the reference when this agent reads it).
    fn inputs_are_of(&self, tick: u64) -> bool {
        let reference_in = self.reference_in.is_none() || self.reference_tick == Some(tick);
        reference_in
            && self.links_tick == tick
            && self
                .neighbours
                .iter()
                .all(|n| n.last.is_some_and(|last| last.tick == tick))
    }

    /// Ticks advance only when the coordinator grants them, after every agent published the
    /// previous one: the schedule `coordinator simulate` follows in one process.
    fn run_lockstep(&mut self) -> Result<AgentExit, LoopError> {
        let mut tick = 0u64;
        loop {
            let mut idle_polls = 0u32;
            let granted = loop {
                if rt::termination_requested() {
                    return Ok(AgentExit::Terminated);
                }
                match self.poll_commands()? {
                    Pending::Stop => return Ok(AgentExit::Stopped),
                    Pending::Tick(k) if k == tick => break k,
                    _ => {}
                }
                self.check_coordinator()?;
                idle_polls += 1;
                if idle_polls > 64 {
                    std::thread::yield_now();
                }
            };
            let wake_ns = rt::monotonic_ns();
            // A neighbour's send reaches its subscribers one after the other: the coordinator
            // may have seen its state of this tick (and granted the tick) before this agent's
            // copy is in the queue. Across hosts the services cross on links of their own, so
            // the grant may also come before the tick's mask and reference. Wait for every
            // heard neighbour's state, the mask and the reference of this tick.
            let mut waits = 0u32;
            loop {
                self.refresh_inputs(wake_ns, Some(granted))?;
                if self.inputs_are_of(granted) {
                    break;
                }
                if rt::termination_requested() {
                    return Ok(AgentExit::Terminated);
                }
                waits += 1;
                if waits.is_multiple_of(1024) {
                    self.check_coordinator()?;
                }
                std::thread::yield_now();
            }
            // Every tick's state of every neighbour is here: the network alone decides.
            self.step(granted, wake_ns, |_, _| true);
            tick += 1;
            self.publish(tick)?;
            self.timings
                .record(Figure::Compute, rt::monotonic_ns().saturating_sub(wake_ns));
        }
    }
}
