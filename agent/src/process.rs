//! The agent process: one quadrotor in its own OS process, exchanging its state with its
//! neighbours over iceoryx2 and stepping with the same [`step_agent`] as the simulator.
//!
//! Everything the loop touches is created before it starts; inside the loop there is no
//! allocation, no lock and no I/O other than iceoryx2's shared-memory ports.

use std::path::PathBuf;
use std::time::Duration;

use ipc_types::{
    names, AgentStateMsg, CommandKind, CommandMsg, LinkMaskMsg, ReferenceMsg, RunMode,
};

use control::plant::PlantState;
use control::vehicle::{step_agent, AgentConfig, AgentState, TickTotals};
use iceoryx2::port::update_connections::UpdateConnections;
use runtime::rt;
use runtime::schedule::LoopSchedule;
use runtime::timing::{spawn_interval_reporter, AgentTimings};
use runtime::transport::{self, FleetServices, FleetSizing, Pub, Sub, TransportError};
use scenario::{Scenario, ScenarioError};

/// How an agent process is started.
#[derive(Debug, Clone)]
pub struct AgentOptions {
    pub fleet: String,
    /// From 1, as in the scenario.
    pub agent_id: usize,
    pub scenario: PathBuf,
    pub core: Option<usize>,
    /// SCHED_FIFO priority, mlockall and /dev/cpu_dma_latency.
    pub realtime_priority: Option<i32>,
    /// Where to leave the timing histograms at the end.
    pub timing_file: Option<PathBuf>,
    /// Give up when the coordinator says nothing for this long.
    pub coordinator_timeout: Duration,
    /// Append every interval's histograms here (HdrHistogram interval log), realtime.
    pub interval_log: Option<PathBuf>,
    pub report_interval: Duration,
    /// A restarted agent: wait for the coordinator's Rejoin and resume from the state it
    /// carries, instead of starting the fleet from the scenario's initial state.
    pub rejoin: bool,
    /// Watch the coordinator's iceoryx2 node from a thread (for agents started by hand; a
    /// child of the coordinator learns of its death from the parent-death signal, and 64
    /// watchers scanning the node list would cost a tenth of a core).
    pub watch_coordinator: bool,
}

/// Why an agent stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error("agent {agent_id} is not in the scenario, which has agents 1 to {agent_count}")]
    UnknownAgent { agent_id: usize, agent_count: usize },
    #[error("invalid fleet name `{0}`: use 1 to 64 letters, digits, `_` or `-`")]
    FleetName(String),
    #[error("agent {agent_id}: {source}")]
    Transport {
        agent_id: usize,
        source: TransportError,
    },
    #[error("agent {agent_id}: no word from the coordinator for {seconds:.1} s; giving up")]
    CoordinatorSilent { agent_id: usize, seconds: f64 },
    #[error(
        "agent {agent_id}: the coordinator is gone; held the vehicle for {held_s:.1} s and exited"
    )]
    CoordinatorLost { agent_id: usize, held_s: f64 },
    #[error("agent {agent_id}: {source}")]
    Timing {
        agent_id: usize,
        source: runtime::timing::TimingFileError,
    },
}

/// How a run ended for this agent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AgentExit {
    /// The coordinator said stop.
    Stopped,
    /// SIGINT or SIGTERM.
    Terminated,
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
    plant: PlantState,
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
            timings.record(1, now_ns.saturating_sub(msg.send_time_ns));
        }
        self.plant = PlantState { values: msg.plant };
        self.last = Some(msg);
    }
}

/// Everything the loop uses, created before it starts.
struct AgentLoop {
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
    state_pub: Pub<AgentStateMsg>,
    state_name: String,
    record_pub: Pub<AgentStateMsg>,
    record_name: String,
    neighbours: Vec<NeighbourPort>,
    /// Only the leader hears the reference (Q = diag(1, 0, ..., 0)).
    reference_sub: Option<Sub<ReferenceMsg>>,
    reference_name: String,
    links_sub: Sub<LinkMaskMsg>,
    links_name: String,
    command_sub: Sub<CommandMsg>,
    command_name: String,
    reference: [f64; 4],
    links: Box<LinkMaskMsg>,
    blocked: bool,
    timings: AgentTimings,
    last_command_ns: u64,
    interval_log: Option<PathBuf>,
    report_interval_ns: u64,
    coordinator_timeout_ns: u64,
    /// Waiting for a Rejoin (a restarted agent).
    rejoining: bool,
}

/// What the coordinator asked since the last look.
enum Pending {
    Nothing,
    Tick(u64),
    Start(CommandMsg),
    Rejoin(CommandMsg),
    Stop,
}

/// Run agent `options.agent_id` of fleet `options.fleet` until the coordinator stops it.
/// Settings that could not be applied are returned in the report lines (printed by the
/// binary before the loop starts).
pub fn run_agent(
    options: &AgentOptions,
    mut report: impl FnMut(&str),
) -> Result<AgentExit, AgentError> {
    if !names::is_valid_fleet_name(&options.fleet) {
        return Err(AgentError::FleetName(options.fleet.clone()));
    }
    let scenario = Scenario::load(&options.scenario)?;
    let agent_id = options.agent_id;
    if agent_id == 0 || agent_id > scenario.agent_count() {
        return Err(AgentError::UnknownAgent {
            agent_id,
            agent_count: scenario.agent_count(),
        });
    }
    rt::install_termination_handler();
    if let Err(e) = rt::minimise_timer_slack() {
        report(&format!("agent {agent_id}: NOT applied: {e}"));
    }
    if let Some(core) = options.core {
        if let Err(e) = rt::pin_to_core(core) {
            report(&format!("agent {agent_id}: NOT applied: {e}"));
        }
    }
    let _realtime = options.realtime_priority.map(|priority| {
        let guard = rt::apply_realtime(priority);
        for line in &guard.report {
            report(&format!("agent {agent_id}: {line}"));
        }
        guard
    });

    let transport_error = |source| AgentError::Transport { agent_id, source };
    let node = transport::create_node(&names::agent_node(&options.fleet, agent_id))
        .map_err(transport_error)?;
    if options.watch_coordinator {
        watch_coordinator(names::coordinator_node(&options.fleet));
    }
    let mut agent = AgentLoop::new(&scenario, options, &node).map_err(transport_error)?;
    let exit = agent.run().map_err(|e| match e {
        LoopError::Transport(source) => AgentError::Transport { agent_id, source },
        LoopError::CoordinatorSilent(seconds) => {
            AgentError::CoordinatorSilent { agent_id, seconds }
        }
        LoopError::CoordinatorLost(held_s) => AgentError::CoordinatorLost { agent_id, held_s },
    });
    // The figures so far are worth keeping however the run ended.
    if let Some(path) = &options.timing_file {
        let written = agent.timings.total.write_to(path);
        let exit = exit?;
        written.map_err(|source| AgentError::Timing { agent_id, source })?;
        return Ok(exit);
    }
    exit
}

/// How often the watchdog looks for the coordinator's iceoryx2 node (a scan costs well under
/// a millisecond, off the loop).
const COORDINATOR_WATCH_PERIOD: Duration = Duration::from_millis(200);
/// How long an agent holds its vehicle once the coordinator is gone, before it exits.
const COORDINATOR_LOST_HOLD_NS: u64 = 1_000_000_000;

/// A thread that marks the coordinator lost once its node, seen alive, is alive no more: the
/// way an agent started by hand (without a parent-death signal) notices a crashed coordinator.
fn watch_coordinator(coordinator_node: String) {
    let spawned = std::thread::Builder::new()
        .name("coordinator-watch".to_string())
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

enum LoopError {
    Transport(TransportError),
    CoordinatorSilent(f64),
    /// The coordinator died; the vehicle was held this many seconds.
    CoordinatorLost(f64),
}

impl From<TransportError> for LoopError {
    fn from(e: TransportError) -> Self {
        LoopError::Transport(e)
    }
}

impl AgentLoop {
    fn new(
        scenario: &Scenario,
        options: &AgentOptions,
        node: &iceoryx2::prelude::Node<transport::Ipc>,
    ) -> Result<Self, TransportError> {
        let agent_id = options.agent_id;
        let index = agent_id - 1;
        let fleet = options.fleet.as_str();
        let services = FleetServices {
            node,
            fleet,
            sizing: FleetSizing::from_scenario(scenario),
        };
        let state_name = names::agent_state(fleet, agent_id);
        let state_pub = transport::publisher(&services.agent_state(agent_id)?, &state_name)?;
        let record_name = names::records(fleet);
        let record_pub = transport::publisher(&services.records()?, &record_name)?;
        let mut neighbours = Vec::new();
        for &j in scenario.topology.hears(index) {
            let service = names::agent_state(fleet, j + 1);
            // Room for one state ahead in lockstep, and some slack.
            let subscriber = transport::subscriber(&services.agent_state(j + 1)?, &service, 4)?;
            neighbours.push(NeighbourPort {
                index: j,
                subscriber,
                service,
                last: None,
                ahead: None,
                plant: PlantState::default(),
            });
        }
        let reference_name = names::reference(fleet);
        let config = scenario.agent_config(index);
        let reference_sub = if config.is_leader {
            Some(transport::subscriber(
                &services.reference()?,
                &reference_name,
                1,
            )?)
        } else {
            None
        };
        let links_name = names::links(fleet);
        let links_sub = transport::subscriber(&services.links()?, &links_name, 1)?;
        let command_name = names::commands(fleet);
        let command_sub = transport::subscriber(&services.commands()?, &command_name, 64)?;
        Ok(Self {
            agent_id,
            index,
            config,
            scenario_ticks: scenario.tick_count(),
            record_every: scenario.record_every_ticks(),
            agent_count: scenario.agent_count(),
            state: AgentState {
                plant: scenario.initial_states[index],
                integral: [0.0; 4],
            },
            totals: TickTotals::default(),
            sequence: 0,
            record_sequence: 0,
            state_pub,
            state_name,
            record_pub,
            record_name,
            neighbours,
            reference_sub,
            reference_name,
            links_sub,
            links_name,
            command_sub,
            command_name,
            reference: [0.0; 4],
            links: Box::new(LinkMaskMsg::all_up(0)),
            blocked: false,
            timings: AgentTimings::new(),
            last_command_ns: rt::monotonic_ns(),
            interval_log: options.interval_log.clone(),
            report_interval_ns: options.report_interval.as_nanos().max(1) as u64,
            coordinator_timeout_ns: options.coordinator_timeout.as_nanos() as u64,
            rejoining: options.rejoin,
        })
    }

    fn message(&self, tick: u64, sequence: u64) -> AgentStateMsg {
        AgentStateMsg {
            agent_id: self.agent_id as u32,
            flags: 0,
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
        transport::send(&self.state_pub, msg, &self.state_name)?;
        if tick.is_multiple_of(self.record_every) {
            let record = AgentStateMsg {
                sequence: self.record_sequence,
                ..msg
            };
            self.record_sequence += 1;
            transport::send(&self.record_pub, record, &self.record_name)?;
        }
        Ok(())
    }

    /// Apply the waiting SetBlocked commands and return at the first command that changes the
    /// flow (Start, Tick, Stop), leaving later ones queued for the next call.
    fn poll_commands(&mut self) -> Result<Pending, TransportError> {
        loop {
            let sample = self
                .command_sub
                .receive()
                .map_err(|e| TransportError::Receive {
                    service: self.command_name.clone(),
                    message: e.to_string(),
                })?;
            let Some(sample) = sample else {
                return Ok(Pending::Nothing);
            };
            let command = *sample.payload();
            self.last_command_ns = rt::monotonic_ns();
            match command.kind {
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

    fn run(&mut self) -> Result<AgentExit, LoopError> {
        if self.rejoining {
            return self.rejoin();
        }
        // Tick 0's state tells the coordinator this agent is up; once the first state of every
        // neighbour is here it says so again, flagged ready, and the coordinator starts the
        // fleet when every agent is ready.
        self.publish(0)?;
        let mut announced_ready = false;
        let start = loop {
            if rt::termination_requested() {
                return Ok(AgentExit::Terminated);
            }
            match self.poll_commands()? {
                Pending::Start(command) => break command,
                Pending::Stop => return Ok(AgentExit::Stopped),
                _ => {}
            }
            self.check_coordinator()?;
            // Late subscribers receive the history (this tick-0 state) on the next update.
            self.state_pub
                .update_connections()
                .map_err(|e| TransportError::Send {
                    service: self.state_name.clone(),
                    message: format!("{e:?}"),
                })?;
            self.refresh_inputs(rt::monotonic_ns(), Some(0))?;
            if !announced_ready && self.neighbours.iter().all(|n| n.last.is_some()) {
                let mut ready = self.message(0, self.sequence);
                ready.flags |= AgentStateMsg::FLAG_READY;
                self.sequence += 1;
                transport::send(&self.state_pub, ready, &self.state_name)?;
                announced_ready = true;
            }
            std::thread::sleep(Duration::from_micros(200));
        };
        match start.mode {
            RunMode::Lockstep => self.run_lockstep(),
            RunMode::Realtime => self.run_realtime(&start, 0),
        }
    }

    /// A restarted agent: wait for the coordinator's Rejoin, take the predecessor's last
    /// state from it, and join the running fleet's clock at the next tick.
    fn rejoin(&mut self) -> Result<AgentExit, LoopError> {
        let command = loop {
            if rt::termination_requested() {
                return Ok(AgentExit::Terminated);
            }
            match self.poll_commands()? {
                Pending::Rejoin(command) => break command,
                Pending::Stop => return Ok(AgentExit::Stopped),
                _ => {}
            }
            self.check_coordinator()?;
            std::thread::sleep(Duration::from_micros(200));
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
        self.publish(first_tick)?;
        self.run_realtime(&command, first_tick)
    }

    fn schedule(&self, start: &CommandMsg) -> LoopSchedule {
        LoopSchedule::new(
            start.start_time_ns,
            self.config.dt_s,
            start.time_scale,
            start.stagger_phases != 0,
            self.index,
            self.agent_count,
        )
    }

    /// Take the newest reference, link mask and neighbour states, checking each neighbour
    /// message (a bad one is counted and ignored: that link counts as faulty this tick).
    /// With `until_tick`, neighbour states of later ticks are kept for later.
    fn refresh_inputs(
        &mut self,
        now_ns: u64,
        until_tick: Option<u64>,
    ) -> Result<(), TransportError> {
        if let Some(reference_sub) = &self.reference_sub {
            if let (Some(reference), _) = transport::latest(reference_sub, &self.reference_name)? {
                self.reference = reference.values;
            }
        }
        // The mask is large: read it in place rather than through `latest`'s copy.
        loop {
            let sample = self
                .links_sub
                .receive()
                .map_err(|e| TransportError::Receive {
                    service: self.links_name.clone(),
                    message: e.to_string(),
                })?;
            match sample {
                Some(sample) => *self.links = *sample.payload(),
                None => break,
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
                let sample =
                    neighbour
                        .subscriber
                        .receive()
                        .map_err(|e| TransportError::Receive {
                            service: neighbour.service.clone(),
                            message: e.to_string(),
                        })?;
                let Some(sample) = sample else { break };
                let msg = *sample.payload();
                let newest_seen = neighbour.ahead.or(neighbour.last);
                let valid = msg.agent_id as usize == neighbour.index + 1
                    && msg.agent_id as usize <= self.agent_count
                    && msg.plant.iter().chain(&msg.integral).all(|v| v.is_finite())
                    && newest_seen.is_none_or(|last| msg.sequence > last.sequence);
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

    /// One control tick from the current inputs. `tick_filter` says whether a neighbour's
    /// last state may still be used; one that may not counts as a lost link.
    fn step(&mut self, now_ns: u64, tick_filter: impl Fn(&AgentStateMsg) -> bool) {
        let index = self.index;
        let links = &self.links;
        let mut stale = 0;
        let timings = &mut self.timings;
        let usable = self.neighbours.iter().filter(|n| {
            let Some(last) = &n.last else {
                stale += 1;
                return false;
            };
            if !links.is_up(index, n.index) {
                return false;
            }
            if !tick_filter(last) {
                stale += 1;
                return false;
            }
            timings.record(2, now_ns.saturating_sub(last.send_time_ns));
            true
        });
        let report = step_agent(
            &self.config,
            &mut self.state,
            usable.map(|n| &n.plant),
            &self.reference,
            self.blocked,
        );
        self.timings.count(|c| c.stale_neighbour_uses += stale);
        self.totals.add(&report, self.config.dt_s);
        self.timings.count(|c| c.ticks += 1);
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
            // copy is in the queue. Wait for every heard neighbour's state of this tick.
            let mut waits = 0u32;
            loop {
                self.refresh_inputs(wake_ns, Some(granted))?;
                if self
                    .neighbours
                    .iter()
                    .all(|n| n.last.is_some_and(|last| last.tick == granted))
                {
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
            self.step(wake_ns, |last| last.tick == granted);
            tick += 1;
            self.publish(tick)?;
            self.timings
                .record(3, rt::monotonic_ns().saturating_sub(wake_ns));
        }
    }

    /// The agent's own clock drives the loop, on absolute deadlines.
    fn run_realtime(
        &mut self,
        start: &CommandMsg,
        first_tick: u64,
    ) -> Result<AgentExit, LoopError> {
        let schedule = self.schedule(start);
        let (period_ns, stale_after_ns) = (schedule.period_ns, schedule.stale_after_ns());
        // Interval reports: a reporter thread writes each interval off the loop.
        let reporter = match &self.interval_log {
            Some(path) => match spawn_interval_reporter(path, start.start_time_ns) {
                Ok((handoff, handle)) => {
                    self.timings.interval = Some(handoff);
                    Some(handle)
                }
                Err(_) => None,
            },
            None => None,
        };
        // Interval boundaries are multiples of the interval from the fleet's start, also for
        // an agent that rejoins later.
        let since_start_ns = rt::monotonic_ns().saturating_sub(start.start_time_ns);
        let mut next_report_ns = start.start_time_ns
            + (since_start_ns / self.report_interval_ns + 1) * self.report_interval_ns;
        let mut holding_since_ns = None;
        for tick in first_tick..self.scenario_ticks {
            let deadline_ns = schedule.deadline_ns(tick);
            rt::sleep_until_ns(deadline_ns);
            let wake_ns = rt::monotonic_ns();
            self.timings.record(0, wake_ns.saturating_sub(deadline_ns));
            if rt::termination_requested() {
                return Ok(AgentExit::Terminated);
            }
            // Without a coordinator there is no reference and no range emulation: hold the
            // vehicle where it is for a while, then give up.
            if rt::coordinator_lost() {
                let since_ns = *holding_since_ns.get_or_insert(wake_ns);
                self.blocked = true;
                let held_ns = wake_ns - since_ns;
                if held_ns >= COORDINATOR_LOST_HOLD_NS {
                    return Err(LoopError::CoordinatorLost(held_ns as f64 * 1e-9));
                }
            }
            if let Pending::Stop = self.poll_commands()? {
                return Ok(AgentExit::Stopped);
            }
            self.refresh_inputs(wake_ns, None)?;
            self.step(wake_ns, |last| {
                wake_ns.saturating_sub(last.send_time_ns) <= stale_after_ns
            });
            self.publish(tick + 1)?;
            let done_ns = rt::monotonic_ns();
            self.timings.record(3, done_ns.saturating_sub(wake_ns));
            if done_ns > deadline_ns + period_ns {
                self.timings.count(|c| c.deadline_overruns += 1);
            }
            if done_ns >= next_report_ns {
                if let Some(interval) = &mut self.timings.interval {
                    interval.rotate(done_ns);
                }
                next_report_ns += self.report_interval_ns;
            }
        }
        // The last, partial interval; then the reporter ends once the handoff is gone.
        if let Some(interval) = self.timings.interval.take() {
            interval.finish(rt::monotonic_ns());
        }
        if let Some(handle) = reporter {
            let _ = handle.join();
        }
        // The run is over: stay until the coordinator has what it needs and says stop.
        self.last_command_ns = rt::monotonic_ns();
        loop {
            if rt::termination_requested() {
                return Ok(AgentExit::Terminated);
            }
            if let Pending::Stop = self.poll_commands()? {
                return Ok(AgentExit::Stopped);
            }
            self.check_coordinator()?;
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}
