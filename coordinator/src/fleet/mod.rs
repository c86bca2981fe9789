//! `coordinator run`: one agent process per agent over iceoryx2, driven from here.
//!
//! The coordinator spawns the agents, waits until each has published its tick-0 state,
//! starts them, injects the reference, emulates the communication range from the states it
//! sees, applies the scenario's events, collects every record tick, and at the end stops and
//! reaps every child and gathers their timing histograms.

pub mod supervise;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use control::plant::PlantState;
use control::vehicle::{AgentState, TickTotals};
use iceoryx2::port::update_connections::UpdateConnections;
use ipc_types::{
    names, AgentStateMsg, CommandKind, CommandMsg, FleetInfoMsg, LinkMaskMsg, ReferenceMsg, RunMode,
};
use runtime::rt;
use runtime::schedule::LoopSchedule;
use runtime::timing::LoopTimings;
use runtime::transport::{
    self, FleetServices, FleetSizing, Iceoryx2Error, Pub, StateSubscribers, Sub, TransportError,
};
use scenario::Scenario;

use crate::fleet::supervise::{
    FaultEvent, FaultKind, Injection, InjectionKind, InjectionSchedule, RestartPolicy,
};
use crate::range::LinkTracker;
use crate::records::summary::{AgentTiming, LoopFigures, Summary, TimingReport};
use crate::records::timing_path;
use crate::records::writer::write_hgrm;
use crate::records::writer::{OutputError, RunWriter};
use crate::records::RecordRow;

/// How to run a fleet.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub fleet: String,
    pub mode: RunMode,
    /// Simulated seconds per wall second (realtime).
    pub time_scale: f64,
    /// Agents are spread over these cores, round robin.
    pub cores: Vec<usize>,
    /// Real-time settings for the agents: SCHED_FIFO at this priority, mlockall,
    /// /dev/cpu_dma_latency.
    pub realtime_priority: Option<i32>,
    pub agent_binary: PathBuf,
    /// How long to wait for every agent to come up.
    pub startup_timeout: Duration,
    /// Spread the agents' loop phases over one period (realtime).
    pub stagger_phases: bool,
    /// Each agent appends its timing histograms every this long to
    /// `timing/agent-<id>.hlog` (realtime).
    pub report_interval: Duration,
    /// What happens to an agent process that fails during a realtime run.
    pub restart: RestartPolicy,
    /// An agent that publishes nothing for this long (wall time) is taken for hung, killed,
    /// and handled by the restart policy (realtime).
    pub hang_timeout: Duration,
    /// Faults to cause during the run (realtime).
    pub injections: Vec<Injection>,
    /// Agents run by another program than `agent_binary` (the fault-test agents), by id.
    pub agent_programs: BTreeMap<usize, PathBuf>,
    /// Also write the run as `run.mcap`.
    pub mcap: bool,
}

impl RunOptions {
    /// Options with the defaults for everything but the fleet name, mode and agent binary.
    pub fn new(fleet: &str, mode: RunMode, agent_binary: PathBuf) -> Self {
        Self {
            fleet: fleet.to_string(),
            mode,
            time_scale: 1.0,
            cores: Vec::new(),
            realtime_priority: None,
            agent_binary,
            startup_timeout: Duration::from_secs(30),
            stagger_phases: false,
            report_interval: Duration::from_secs(10),
            restart: RestartPolicy::Never,
            hang_timeout: Duration::from_millis(500),
            injections: Vec::new(),
            agent_programs: BTreeMap::new(),
            mcap: false,
        }
    }
}

/// What a caller of [`run_fleet`] hears while the fleet flies (progress bars, soak monitors).
pub trait FleetObserver {
    /// About once per simulated second.
    fn progress(&mut self, _status: &FleetStatus) {}
    /// An agent process was started (`incarnation` 0 at the start, then one per restart).
    fn agent_started(&mut self, _agent_id: usize, _incarnation: u32, _pid: u32) {}
    fn fault(&mut self, _event: &FaultEvent) {}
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
    pub faults: usize,
    /// Realtime: the latest any agent published a state past its tick's deadline so far
    /// (wake-up lateness plus compute).
    pub worst_lateness_ms: Option<f64>,
}

/// Why a fleet run failed.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("invalid fleet name `{0}`: use 1 to 64 letters, digits, `_` or `-`")]
    FleetName(String),
    #[error("fleet `{fleet}` is already running (coordinator pid {pid}); pick another --fleet or stop it")]
    FleetRunning { fleet: String, pid: u32 },
    #[error("the agent binary {} does not exist (build the workspace: cargo build --release --workspace)", .0.display())]
    NoAgentBinary(PathBuf),
    #[error("starting agent {agent_id}: {source}")]
    Spawn {
        agent_id: usize,
        source: std::io::Error,
    },
    #[error("agent {agent_id} exited before the end of the run ({status})")]
    AgentDied { agent_id: usize, status: String },
    #[error("restarting agent {agent_id}: {source}")]
    Restart {
        agent_id: usize,
        source: std::io::Error,
    },
    #[error("agents {} did not come up within {seconds:.0} s", control::design::agent_list(.missing))]
    StartupTimeout { missing: Vec<usize>, seconds: f64 },
    #[error("the fleet fell behind: the last record tick had not arrived {seconds:.1} s after the scenario's end")]
    FellBehind { seconds: f64 },
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error(transparent)]
    Output(#[from] OutputError),
}

/// What a run left.
#[derive(Debug)]
pub struct RunResult {
    pub summary: Summary,
    /// True when SIGINT/SIGTERM cut the run short; the records up to then are kept.
    pub interrupted: bool,
    /// Agent failures, restarts and injected faults, in order.
    pub faults: Vec<FaultEvent>,
    /// Agents whose process was down when the run ended.
    pub agents_down_at_end: Vec<usize>,
}

/// Where an agent's process stands.
#[derive(Debug, Clone, Copy)]
enum Phase {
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
struct AgentProcess {
    agent_id: usize,
    child: Option<Child>,
    incarnation: u32,
    restarts: u32,
    phase: Phase,
    /// When the coordinator SIGKILLed or SIGSTOPped it, to measure how fast that is noticed.
    faulted_at: Option<Instant>,
    /// Killed as hung; its exit is on the way.
    kill_sent: bool,
}

/// The agent children; killed and reaped whatever way the run ends.
struct Children {
    children: Vec<AgentProcess>,
}

impl Children {
    /// An agent whose current process has exited (and is reaped), with its status.
    fn exited(&mut self) -> Option<(usize, String)> {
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

    fn pids(&self) -> Vec<(usize, u32)> {
        self.children
            .iter()
            .filter_map(|p| Some((p.agent_id, p.child.as_ref()?.id())))
            .collect()
    }

    fn get(&mut self, agent_id: usize) -> &mut AgentProcess {
        &mut self.children[agent_id - 1]
    }

    /// Send `signal` to agent `agent_id`'s current process.
    fn signal(&mut self, agent_id: usize, signal: libc::c_int) -> bool {
        match &self.children[agent_id - 1].child {
            Some(child) => {
                // SAFETY: plain kill(2) on our own, not yet reaped, child's pid.
                unsafe { libc::kill(child.id() as libc::pid_t, signal) == 0 }
            }
            None => false,
        }
    }

    /// Wait up to `grace` for every child to exit, then kill the rest; reap all.
    fn reap(&mut self, grace: Duration) {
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

/// Collects record samples (which may arrive out of order between agents) into complete
/// record ticks, written in order. In realtime a tick still incomplete after `give_up_after`
/// (an agent is down) is written with the agents that sent it.
struct RecordCollector {
    agent_count: usize,
    record_every: u64,
    next_tick: u64,
    pending: BTreeMap<u64, (Instant, Vec<Option<AgentStateMsg>>)>,
    rows: Vec<RecordRow>,
    give_up_after: Option<Duration>,
    /// Agent rows missing from the written record ticks.
    missing_rows: u64,
}

impl RecordCollector {
    fn new(scenario: &Scenario, give_up_after: Option<Duration>) -> Self {
        Self {
            agent_count: scenario.agent_count(),
            record_every: scenario.record_every_ticks(),
            next_tick: 0,
            pending: BTreeMap::new(),
            rows: Vec::with_capacity(scenario.agent_count()),
            give_up_after,
            missing_rows: 0,
        }
    }

    fn drain(
        &mut self,
        subscriber: &Sub<AgentStateMsg>,
        writer: &mut RunWriter,
    ) -> Result<(), RunError> {
        let (agent_count, record_every, next_tick) =
            (self.agent_count, self.record_every, self.next_tick);
        let pending = &mut self.pending;
        transport::drain(subscriber, "records", |msg| {
            let index = msg.agent_id as usize;
            if index == 0
                || index > agent_count
                || msg.tick < next_tick
                || !msg.tick.is_multiple_of(record_every)
                || !msg.plant.iter().all(|v| v.is_finite())
            {
                return;
            }
            let (_, slots) = pending
                .entry(msg.tick)
                .or_insert_with(|| (Instant::now(), vec![None; agent_count]));
            slots[index - 1] = Some(msg);
        })?;
        while let Some(entry) = self.pending.first_entry() {
            let tick = *entry.key();
            let (first_seen, slots) = entry.get();
            let complete = tick == self.next_tick && slots.iter().all(Option::is_some);
            let overdue = self
                .give_up_after
                .is_some_and(|wait| first_seen.elapsed() >= wait);
            if !complete && !overdue {
                break;
            }
            let (_, slots) = entry.remove();
            // Record ticks nobody sent at all are skipped.
            let skipped = (tick - self.next_tick) / self.record_every;
            self.missing_rows += skipped * self.agent_count as u64;
            self.missing_rows += slots.iter().filter(|s| s.is_none()).count() as u64;
            self.rows.clear();
            self.rows
                .extend(slots.iter().flatten().map(|msg| RecordRow {
                    tick: msg.tick,
                    agent: msg.agent_id as usize - 1,
                    state: state_of(msg),
                    totals: TickTotals {
                        control_effort: msg.control_effort,
                        thrust_saturations: msg.thrust_saturations,
                    },
                }));
            writer.record_tick(&self.rows)?;
            self.next_tick = tick + self.record_every;
        }
        Ok(())
    }
}

fn state_of(msg: &AgentStateMsg) -> AgentState {
    AgentState {
        plant: PlantState { values: msg.plant },
        integral: msg.integral,
    }
}

/// The coordinator's ports.
struct Ports {
    states: StateSubscribers,
    records: Sub<AgentStateMsg>,
    reference: Pub<ReferenceMsg>,
    links: Pub<LinkMaskMsg>,
    commands: Pub<CommandMsg>,
    info: Pub<FleetInfoMsg>,
    info_msg: FleetInfoMsg,
    fleet: String,
    command_sequence: u64,
    mode: RunMode,
}

impl Ports {
    fn command(
        &mut self,
        kind: CommandKind,
        tick: u64,
        fill: impl FnOnce(&mut CommandMsg),
    ) -> Result<(), TransportError> {
        let mut command = CommandMsg::new(kind, self.mode, self.command_sequence, tick);
        fill(&mut command);
        self.command_sequence += 1;
        transport::send(&self.commands, command, &names::commands(&self.fleet))
    }

    /// Hand the fleet's description to tools that attached since the last call (a publisher
    /// delivers its history to a new subscriber only when it sends or updates connections).
    fn serve_info(&self) -> Result<(), TransportError> {
        self.info
            .update_connections()
            .map_err(|source| Iceoryx2Error::Connect { source }.on(&names::info(&self.fleet)))
    }

    /// Say what this fleet is (again, with the start time once it is known).
    fn publish_info(&mut self, start_time_ns: u64) -> Result<(), TransportError> {
        self.info_msg.start_time_ns = start_time_ns;
        transport::send(&self.info, self.info_msg, &names::info(&self.fleet))
    }

    fn publish_links(&self, mask: &LinkMaskMsg) -> Result<(), TransportError> {
        let name = names::links(&self.fleet);
        let sample = self
            .links
            .loan_uninit()
            .map_err(|source| Iceoryx2Error::Loan { source }.on(&name))?;
        sample
            .write_payload(*mask)
            .send()
            .map(|_| ())
            .map_err(|source| Iceoryx2Error::Send { source }.on(&name))
    }
}

/// The fleet's description for tools (`coordinator status`); paths too long to fit are left
/// empty.
fn fleet_info(scenario: &Scenario, options: &RunOptions, out_dir: &Path) -> FleetInfoMsg {
    let absolute = |path: &Path| {
        std::fs::canonicalize(path)
            .ok()
            .and_then(|p| FleetInfoMsg::path_field(&p.to_string_lossy()))
            .unwrap_or([0; ipc_types::PATH_BYTES])
    };
    FleetInfoMsg {
        coordinator_pid: std::process::id(),
        agent_count: scenario.agent_count() as u32,
        loop_rate_hz: scenario.loop_rate_hz,
        duration_s: scenario.duration_s,
        time_scale: options.time_scale,
        start_time_ns: 0,
        scenario_path: absolute(&scenario.source),
        out_dir: absolute(out_dir),
    }
}

/// How long a realtime record tick waits for a missing agent before it is written without it.
const RECORD_WAIT: Duration = Duration::from_secs(2);

/// Run `scenario` as a fleet of processes, writing its records into `out_dir`.
pub fn run_fleet(
    scenario: &Scenario,
    options: &RunOptions,
    out_dir: &Path,
    observer: &mut dyn FleetObserver,
) -> Result<RunResult, RunError> {
    let fleet = options.fleet.as_str();
    if !names::is_valid_fleet_name(fleet) {
        return Err(RunError::FleetName(fleet.to_string()));
    }
    for program in std::iter::once(&options.agent_binary).chain(options.agent_programs.values()) {
        if !program.is_file() {
            return Err(RunError::NoAgentBinary(program.clone()));
        }
    }
    rt::install_termination_handler();
    transport::clean_stale_resources();
    let coordinator_node = names::coordinator_node(fleet);
    if let Some(pid) = transport::live_node_pid(&coordinator_node) {
        return Err(RunError::FleetRunning {
            fleet: fleet.to_string(),
            pid,
        });
    }
    let node = transport::create_node(&coordinator_node)?;
    let n = scenario.agent_count();
    let services = FleetServices {
        node: &node,
        fleet,
        sizing: FleetSizing::from_scenario(scenario),
    };
    let mut ports = {
        Ports {
            states: services.state_subscribers(n)?,
            records: transport::subscriber(&services.records()?, &names::records(fleet), n * 256)?,
            reference: transport::publisher(&services.reference()?, &names::reference(fleet))?,
            links: transport::publisher(&services.links()?, &names::links(fleet))?,
            commands: transport::publisher(&services.commands()?, &names::commands(fleet))?,
            info: transport::publisher(&services.info()?, &names::info(fleet))?,
            info_msg: fleet_info(scenario, options, out_dir),
            fleet: fleet.to_string(),
            command_sequence: 0,
            mode: options.mode,
        }
    };

    let mut writer = RunWriter::create(out_dir, scenario)?;
    if options.mcap {
        writer.enable_mcap()?;
    }
    // After the writer made the directory, so that its absolute path exists.
    ports.info_msg = fleet_info(scenario, options, out_dir);
    ports.publish_info(0)?;
    let timing_dir = out_dir.join("timing");
    std::fs::create_dir_all(&timing_dir).map_err(|source| OutputError::Io {
        path: timing_dir.clone(),
        source,
    })?;
    let mut children = spawn_agents(scenario, options, &timing_dir, observer)?;

    // Up: every agent has published its tick-0 state and holds its neighbours' (ready).
    let mut latest: Vec<Option<AgentStateMsg>> = vec![None; n];
    let started = Instant::now();
    let is_ready = |s: &Option<AgentStateMsg>| {
        s.is_some_and(|s| s.tick == 0 && s.flags & AgentStateMsg::FLAG_READY != 0)
    };
    let mut rejected_states = 0;
    loop {
        rejected_states += poll_states(&ports, &mut latest)?;
        if latest.iter().all(is_ready) {
            break;
        }
        if let Some((agent_id, status)) = children.exited() {
            return Err(RunError::AgentDied { agent_id, status });
        }
        if started.elapsed() > options.startup_timeout {
            let missing = (0..n).filter(|&i| !is_ready(&latest[i])).collect();
            return Err(RunError::StartupTimeout {
                missing,
                seconds: options.startup_timeout.as_secs_f64(),
            });
        }
        if rt::termination_requested() {
            children.reap(Duration::ZERO);
            return Ok(RunResult {
                summary: {
                    writer.set_interrupted();
                    writer.finish(None)?
                },
                interrupted: true,
                faults: Vec::new(),
                agents_down_at_end: Vec::new(),
            });
        }
        std::thread::sleep(Duration::from_millis(1));
    }

    let run_started = Instant::now();
    let cpu_before = cpu_times(&children.pids());
    let mut collector = RecordCollector::new(
        scenario,
        (options.mode == RunMode::Realtime).then_some(RECORD_WAIT),
    );
    let mut links = LinkTracker::new(&scenario.topology, scenario.comm_range_m);
    let mut mask = Box::new(LinkMaskMsg::all_up(0));
    let mut blocked = vec![false; n];
    let mut run = ModeLoop {
        scenario,
        options,
        timing_dir: &timing_dir,
        latest: &mut latest,
        ports: &mut ports,
        children: &mut children,
        writer: &mut writer,
        collector: &mut collector,
        links: &mut links,
        mask: &mut mask,
        blocked: &mut blocked,
        observer,
        faults: Vec::new(),
        run_started,
        rejected_states,
        injections: InjectionSchedule::new(&options.injections),
        worst_lateness_ns: None,
        lateness_seen: vec![u64::MAX; n],
    };
    let outcome = match options.mode {
        RunMode::Lockstep => run.lockstep(),
        RunMode::Realtime => run.realtime(),
    };
    let faults = std::mem::take(&mut run.faults);
    let rejected_states = run.rejected_states;
    let wall_s = run_started.elapsed().as_secs_f64();
    let cpu_after = cpu_times(&children.pids());
    let memory = peak_rss_kib(&children.pids());
    let agents_down_at_end: Vec<usize> = children
        .children
        .iter()
        .filter(|p| !matches!(p.phase, Phase::Up))
        .map(|p| p.agent_id)
        .collect();
    let incarnations: Vec<u32> = children.children.iter().map(|p| p.incarnation).collect();
    // Whatever happened, stop the fleet and reap it, then keep what was recorded.
    let _ = ports.command(CommandKind::Stop, 0, |_| {});
    children.reap(Duration::from_secs(5));
    let _ = collector.drain(&ports.records, &mut writer);
    transport::clean_stale_resources();
    writer.set_faults(&faults);
    let interrupted = match outcome {
        Ok(interrupted) => {
            if interrupted {
                writer.set_interrupted();
            }
            interrupted
        }
        Err(error) => {
            let _ = writer.flush();
            return Err(error);
        }
    };
    let (mut timing, hgrm_written) = timing_report(
        scenario,
        options,
        &timing_dir,
        &incarnations,
        wall_s,
        interrupted,
        &cpu_before,
        &cpu_after,
        &memory,
    );
    timing.rejected_states_at_coordinator = rejected_states;
    timing.missing_record_rows = collector.missing_rows;
    timing.agents_down_at_end = agents_down_at_end.clone();
    let summary = writer.finish(Some(timing))?;
    hgrm_written?;
    Ok(RunResult {
        summary,
        interrupted,
        faults,
        agents_down_at_end,
    })
}

fn spawn_agents(
    scenario: &Scenario,
    options: &RunOptions,
    timing_dir: &Path,
    observer: &mut dyn FleetObserver,
) -> Result<Children, RunError> {
    let mut children = Children {
        children: Vec::new(),
    };
    for agent_id in 1..=scenario.agent_count() {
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

/// Start process number `incarnation` of agent `agent_id` (from 1 on, it rejoins).
fn spawn_agent(
    scenario: &Scenario,
    options: &RunOptions,
    timing_dir: &Path,
    agent_id: usize,
    incarnation: u32,
) -> std::io::Result<Child> {
    let program = options
        .agent_programs
        .get(&agent_id)
        .unwrap_or(&options.agent_binary);
    let mut command = Command::new(program);
    command
        .arg("--fleet")
        .arg(&options.fleet)
        .arg("--id")
        .arg(agent_id.to_string())
        .arg("--scenario")
        .arg(&scenario.source)
        .arg("--timing-file")
        .arg(timing_path(timing_dir, agent_id, incarnation, "timing"))
        .arg("--interval-log")
        .arg(timing_path(timing_dir, agent_id, incarnation, "hlog"))
        .arg("--report-interval-s")
        .arg(options.report_interval.as_secs_f64().to_string())
        .arg("--exit-with-parent")
        .stdin(Stdio::null());
    if incarnation > 0 {
        command.arg("--rejoin");
    }
    if !options.cores.is_empty() {
        command
            .arg("--core")
            .arg(options.cores[(agent_id - 1) % options.cores.len()].to_string());
    }
    if let Some(priority) = options.realtime_priority {
        command.arg("--rt-priority").arg(priority.to_string());
    }
    command.spawn()
}

/// Take every agent's newest valid state. A state with non-finite values, another agent's id
/// or a sequence number that does not move forward is refused; returns how many were.
fn poll_states(ports: &Ports, latest: &mut [Option<AgentStateMsg>]) -> Result<u64, TransportError> {
    let mut rejected = 0;
    ports.states.drain(|i, msg| {
        let valid = msg.agent_id as usize == i + 1
            && msg.plant.iter().chain(&msg.integral).all(|v| v.is_finite())
            && latest[i].is_none_or(|last| msg.sequence > last.sequence);
        if valid {
            latest[i] = Some(msg);
        } else {
            rejected += 1;
        }
    })?;
    Ok(rejected)
}

/// Send SetBlocked when the set of blocked agents at `tick` changed.
fn apply_events(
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

fn update_links(
    links: &mut LinkTracker,
    mask: &mut LinkMaskMsg,
    tick: u64,
    plants: &[PlantState],
    writer: &mut RunWriter,
) -> Result<bool, RunError> {
    let mut events = Vec::new();
    links.update(tick, |i| plants[i], |e| events.push(e));
    for event in &events {
        mask.set(event.agent_a, event.agent_b, !event.lost);
        writer.link_event(*event)?;
    }
    mask.tick = tick;
    Ok(!events.is_empty())
}

/// The coordinator's own period in realtime mode (wall clock).
const COORDINATOR_PERIOD_NS: u64 = 1_000_000;
/// Coordinator periods between two looks for exited children (one waitpid per child each):
/// a dead agent is noticed within this many milliseconds.
const EXIT_CHECK_PERIODS: u64 = 16;
/// Coordinator periods between two Rejoin commands to an agent that has not rejoined yet.
const REJOIN_RESEND_PERIODS: u64 = 10;
/// Coordinator periods between two hand-outs of the fleet's description to new tools.
const INFO_PERIODS: u64 = 100;
/// A restarted agent that has not rejoined within this long has failed again.
const REJOIN_TIMEOUT: Duration = Duration::from_secs(10);

/// What both mode loops work on.
struct ModeLoop<'a> {
    scenario: &'a Scenario,
    options: &'a RunOptions,
    timing_dir: &'a Path,
    latest: &'a mut [Option<AgentStateMsg>],
    ports: &'a mut Ports,
    children: &'a mut Children,
    writer: &'a mut RunWriter,
    collector: &'a mut RecordCollector,
    links: &'a mut LinkTracker,
    mask: &'a mut LinkMaskMsg,
    blocked: &'a mut [bool],
    observer: &'a mut dyn FleetObserver,
    faults: Vec<FaultEvent>,
    run_started: Instant,
    rejected_states: u64,
    injections: InjectionSchedule,
    worst_lateness_ns: Option<u64>,
    /// The sequence of each agent's state last looked at for lateness.
    lateness_seen: Vec<u64>,
}

/// The realtime clock every agent follows.
#[derive(Debug, Clone, Copy)]
struct FleetClock {
    start_ns: u64,
    time_scale: f64,
    stagger_phases: bool,
}

impl ModeLoop<'_> {
    fn poll_states(&mut self) -> Result<(), TransportError> {
        self.rejected_states += poll_states(self.ports, self.latest)?;
        Ok(())
    }

    fn plants(&self) -> Vec<PlantState> {
        self.latest
            .iter()
            .enumerate()
            .map(|(i, s)| {
                s.map_or(self.scenario.initial_states[i], |m| PlantState {
                    values: m.plant,
                })
            })
            .collect()
    }

    fn status(&self, sim_t_s: f64) -> FleetStatus {
        let pairs = self.links.pairs();
        FleetStatus {
            sim_t_s,
            duration_s: self.scenario.duration_s,
            wall_s: self.run_started.elapsed().as_secs_f64(),
            links_up: pairs
                .iter()
                .filter(|(a, b)| self.links.is_up(*a, *b))
                .count(),
            links_total: pairs.len(),
            agents_up: self
                .children
                .children
                .iter()
                .filter(|p| matches!(p.phase, Phase::Up))
                .count(),
            agent_count: self.scenario.agent_count(),
            faults: self
                .faults
                .iter()
                .filter(|f| !matches!(f.kind, FaultKind::Restarted | FaultKind::Rejoined))
                .count(),
            worst_lateness_ms: self.worst_lateness_ns.map(|ns| ns as f64 / 1e6),
        }
    }

    /// Returns whether a termination signal cut the run short.
    fn lockstep(&mut self) -> Result<bool, RunError> {
        let scenario = self.scenario;
        let ticks = scenario.tick_count();
        let mut plants = self.plants();
        self.ports.publish_info(rt::monotonic_ns())?;
        self.ports.command(CommandKind::Start, 0, |_| {})?;
        let progress_every = (scenario.loop_rate_hz as u64).max(1);
        for tick in 0..=ticks {
            // Wait for every agent's state of this tick.
            let mut polls = 0u64;
            loop {
                self.poll_states()?;
                if self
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
                    // Lockstep cannot go on without every agent.
                    if let Some((agent_id, status)) = self.children.exited() {
                        return Err(RunError::AgentDied { agent_id, status });
                    }
                }
                if polls > 64 {
                    std::thread::yield_now();
                }
            }
            for (plant, msg) in plants.iter_mut().zip(self.latest.iter()) {
                if let Some(msg) = msg {
                    plant.values = msg.plant;
                }
            }
            update_links(self.links, self.mask, tick, &plants, self.writer)?;
            self.collector.drain(&self.ports.records, self.writer)?;
            if tick == ticks {
                break;
            }
            if tick.is_multiple_of(progress_every) {
                self.ports.serve_info()?;
                let status = self.status(scenario.tick_time_s(tick));
                self.observer.progress(&status);
            }
            apply_events(scenario, self.ports, self.blocked, tick)?;
            let reference = ReferenceMsg {
                tick,
                values: scenario.reference_at(scenario.tick_time_s(tick)),
            };
            transport::send(
                &self.ports.reference,
                reference,
                &names::reference(&self.ports.fleet),
            )?;
            self.ports.publish_links(self.mask)?;
            self.ports.command(CommandKind::Tick, tick, |_| {})?;
        }
        // The last record tick may still be on its way.
        let deadline = Instant::now() + Duration::from_secs(5);
        while self.collector.next_tick <= ticks && Instant::now() < deadline {
            self.collector.drain(&self.ports.records, self.writer)?;
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(false)
    }

    /// Returns whether a termination signal cut the run short.
    fn realtime(&mut self) -> Result<bool, RunError> {
        let scenario = self.scenario;
        let options = self.options;
        let ticks = scenario.tick_count();
        let clock = FleetClock {
            // Give every agent time to see Start before tick 0.
            start_ns: rt::monotonic_ns() + 100_000_000,
            time_scale: options.time_scale,
            stagger_phases: options.stagger_phases,
        };
        // Publish r(0) and the initial mask before anyone starts.
        self.poll_states()?;
        let mut plants = self.plants();
        update_links(self.links, self.mask, 0, &plants, self.writer)?;
        self.ports.publish_links(self.mask)?;
        apply_events(scenario, self.ports, self.blocked, 0)?;
        transport::send(
            &self.ports.reference,
            ReferenceMsg {
                tick: 0,
                values: scenario.reference_at(0.0),
            },
            &names::reference(&self.ports.fleet),
        )?;
        self.ports.publish_info(clock.start_ns)?;
        self.ports.command(CommandKind::Start, 0, |c| {
            c.start_time_ns = clock.start_ns;
            c.time_scale = clock.time_scale;
            c.stagger_phases = u32::from(clock.stagger_phases);
        })?;
        let end_wall_ns = clock.start_ns + (scenario.duration_s / clock.time_scale * 1e9) as u64;
        let give_up_ns = end_wall_ns + 10_000_000_000;
        let mut iteration = 0u64;
        let mut last_progress_s = -1.0;
        while self.collector.next_tick <= ticks {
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
            self.poll_states()?;
            self.track_lateness(&clock);
            if iteration.is_multiple_of(EXIT_CHECK_PERIODS) {
                self.supervise(tick, &clock, now_ns)?;
            }
            if iteration.is_multiple_of(REJOIN_RESEND_PERIODS) {
                self.rejoin_restarted(&clock, tick)?;
            }
            if iteration.is_multiple_of(INFO_PERIODS) {
                self.ports.serve_info()?;
            }
            let since_start = Duration::from_nanos(now_ns.saturating_sub(clock.start_ns));
            // Faults are for the flight, not for the wait for the last records.
            if tick < ticks {
                for kind in self.injections.due(since_start) {
                    self.inject(kind, tick);
                }
            }
            for (plant, msg) in plants.iter_mut().zip(self.latest.iter()) {
                if let Some(msg) = msg {
                    plant.values = msg.plant;
                }
            }
            let state_tick = self
                .latest
                .iter()
                .flatten()
                .map(|m| m.tick)
                .max()
                .unwrap_or(0);
            if update_links(self.links, self.mask, state_tick, &plants, self.writer)? {
                self.ports.publish_links(self.mask)?;
            }
            apply_events(scenario, self.ports, self.blocked, tick)?;
            transport::send(
                &self.ports.reference,
                ReferenceMsg {
                    tick,
                    values: scenario.reference_at(scenario.tick_time_s(tick)),
                },
                &names::reference(&self.ports.fleet),
            )?;
            self.collector.drain(&self.ports.records, self.writer)?;
            if sim_t_s - last_progress_s >= 1.0 {
                last_progress_s = sim_t_s;
                let status = self.status(sim_t_s.min(scenario.duration_s));
                self.observer.progress(&status);
                self.writer.flush()?;
            }
        }
        Ok(false)
    }

    /// An agent publishes its state of tick k once it has computed tick k-1: how far past
    /// tick k-1's deadline that was.
    fn track_lateness(&mut self, clock: &FleetClock) {
        let n = self.scenario.agent_count();
        for (i, state) in self.latest.iter().enumerate() {
            let Some(state) = state else { continue };
            if state.tick == 0 || self.lateness_seen[i] == state.sequence {
                continue;
            }
            self.lateness_seen[i] = state.sequence;
            let schedule = LoopSchedule::new(
                clock.start_ns,
                self.scenario.dt_s(),
                clock.time_scale,
                clock.stagger_phases,
                i,
                n,
            );
            let late_ns = state
                .send_time_ns
                .saturating_sub(schedule.deadline_ns(state.tick - 1));
            self.worst_lateness_ns =
                Some(self.worst_lateness_ns.map_or(late_ns, |w| w.max(late_ns)));
        }
    }

    fn fault(&mut self, agent_id: usize, tick: u64, kind: FaultKind, detail: String) {
        let event = FaultEvent {
            wall_s: self.run_started.elapsed().as_secs_f64(),
            sim_t_s: self.scenario.tick_time_s(tick),
            agent: agent_id,
            kind,
            detail,
        };
        self.observer.fault(&event);
        self.faults.push(event);
    }

    /// Notice agents that exited or hung, and restart those whose time has come.
    fn supervise(&mut self, tick: u64, clock: &FleetClock, now_ns: u64) -> Result<(), RunError> {
        let ticks = self.scenario.tick_count();
        // Hung: up, not finished, and silent for longer than the timeout.
        let hang_ns = self.options.hang_timeout.as_nanos() as u64;
        for index in 0..self.scenario.agent_count() {
            let agent_id = index + 1;
            let process = self.children.get(agent_id);
            if !matches!(process.phase, Phase::Up) || process.child.is_none() || process.kill_sent {
                continue;
            }
            let Some(last) = self.latest[index] else {
                continue;
            };
            let silent_ns = now_ns.saturating_sub(last.send_time_ns.max(clock.start_ns));
            if last.tick < ticks && silent_ns > hang_ns {
                self.children.signal(agent_id, libc::SIGKILL);
                self.children.get(agent_id).kill_sent = true;
                self.fault(
                    agent_id,
                    tick,
                    FaultKind::Hung,
                    format!(
                        "no state for {:.0} ms (last of tick {}); killed",
                        silent_ns as f64 * 1e-6,
                        last.tick
                    ),
                );
                // Its exit is handled below, now or at the next look.
            }
        }
        while let Some((agent_id, status)) = self.children.exited() {
            let process = self.children.get(agent_id);
            if matches!(process.phase, Phase::Down { .. }) {
                continue;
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
            let restart_in = self.options.restart.next_restart_after(restarts);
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
                    let detail = match self.options.restart {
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
        // Restarts that are due.
        for index in 0..self.scenario.agent_count() {
            let agent_id = index + 1;
            let process = self.children.get(agent_id);
            let Phase::Down {
                restart_at: Some(at),
            } = process.phase
            else {
                continue;
            };
            if Instant::now() < at {
                continue;
            }
            let Some(resume) = self.latest[index] else {
                continue;
            };
            let incarnation = process.incarnation + 1;
            let child = spawn_agent(
                self.scenario,
                self.options,
                self.timing_dir,
                agent_id,
                incarnation,
            )
            .map_err(|source| RunError::Restart { agent_id, source })?;
            let pid = child.id();
            let process = self.children.get(agent_id);
            process.child = Some(child);
            process.kill_sent = false;
            process.incarnation = incarnation;
            process.restarts += 1;
            process.phase = Phase::Rejoining {
                since: Instant::now(),
                resume,
            };
            self.observer.agent_started(agent_id, incarnation, pid);
        }
        Ok(())
    }

    /// Tell restarted agents to rejoin, until their state shows they have.
    fn rejoin_restarted(&mut self, clock: &FleetClock, tick: u64) -> Result<(), RunError> {
        for index in 0..self.scenario.agent_count() {
            let agent_id = index + 1;
            let Phase::Rejoining { since, resume } = self.children.get(agent_id).phase else {
                continue;
            };
            let rejoined = self.latest[index].is_some_and(|s| s.sequence > resume.sequence);
            if rejoined {
                self.children.get(agent_id).phase = Phase::Up;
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
                self.children.get(agent_id).phase = Phase::Up;
                self.children.get(agent_id).kill_sent = true;
                self.children.signal(agent_id, libc::SIGKILL);
                let detail = format!("not back within {} s; killed", REJOIN_TIMEOUT.as_secs());
                self.fault(agent_id, tick, FaultKind::Hung, detail);
                continue;
            }
            self.ports.command(CommandKind::Rejoin, tick, |c| {
                c.set_agent_flag(index);
                c.start_time_ns = clock.start_ns;
                c.time_scale = clock.time_scale;
                c.stagger_phases = u32::from(clock.stagger_phases);
                c.resume = resume;
            })?;
        }
        Ok(())
    }

    fn inject(&mut self, kind: InjectionKind, tick: u64) {
        let children = &self.children.children;
        let eligible = |agent_id: usize| {
            let process = &children[agent_id - 1];
            matches!(process.phase, Phase::Up) && process.child.is_some()
        };
        let Some(agent_id) = self
            .injections
            .victim(self.scenario.agent_count(), eligible)
        else {
            return;
        };
        let (signal, fault, what) = match kind {
            InjectionKind::KillAgent => (libc::SIGKILL, FaultKind::InjectedKill, "SIGKILL"),
            InjectionKind::HangAgent => (libc::SIGSTOP, FaultKind::InjectedHang, "SIGSTOP"),
        };
        if self.children.signal(agent_id, signal) {
            self.children.get(agent_id).faulted_at = Some(Instant::now());
            self.fault(agent_id, tick, fault, format!("{what} by --inject"));
        }
    }
}

/// utime + stime of each process, in seconds, from /proc/<pid>/stat.
fn cpu_times(pids: &[(usize, u32)]) -> Vec<(usize, Option<f64>)> {
    // SAFETY: sysconf has no preconditions.
    let ticks_per_s = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64;
    pids.iter()
        .map(|&(id, pid)| {
            let cpu = std::fs::read_to_string(format!("/proc/{pid}/stat"))
                .ok()
                .and_then(|text| {
                    // Fields after the command name, which is in parentheses and may hold spaces.
                    let rest = text.rsplit_once(')')?.1;
                    let fields: Vec<&str> = rest.split_whitespace().collect();
                    let utime: f64 = fields.get(11)?.parse().ok()?;
                    let stime: f64 = fields.get(12)?.parse().ok()?;
                    Some((utime + stime) / ticks_per_s)
                });
            (id, cpu)
        })
        .collect()
}

/// Peak resident memory (VmHWM) of each process, in KiB.
fn peak_rss_kib(pids: &[(usize, u32)]) -> Vec<(usize, Option<u64>)> {
    pids.iter()
        .map(|&(id, pid)| {
            let kib = std::fs::read_to_string(format!("/proc/{pid}/status"))
                .ok()
                .and_then(|text| {
                    let line = text.lines().find(|l| l.starts_with("VmHWM:"))?;
                    line.split_whitespace().nth(1)?.parse().ok()
                });
            (id, kib)
        })
        .collect()
}

#[allow(clippy::too_many_arguments)]
fn timing_report(
    scenario: &Scenario,
    options: &RunOptions,
    timing_dir: &Path,
    incarnations: &[u32],
    wall_s: f64,
    interrupted: bool,
    cpu_before: &[(usize, Option<f64>)],
    cpu_after: &[(usize, Option<f64>)],
    memory: &[(usize, Option<u64>)],
) -> (TimingReport, Result<(), OutputError>) {
    // The `.hgrm` files are written here; a failure is reported once the summary is safe.
    let mut hgrm_written = Ok(());
    let mut fleet = LoopTimings::new();
    let mut agents = Vec::new();
    let mut missing = Vec::new();
    for agent_id in 1..=scenario.agent_count() {
        // Every process the agent had, merged.
        let last_incarnation = incarnations.get(agent_id - 1).copied().unwrap_or(0);
        let mut timings = LoopTimings::new();
        let mut found = 0;
        for incarnation in 0..=last_incarnation {
            let path = timing_path(timing_dir, agent_id, incarnation, "timing");
            if let Ok(part) = LoopTimings::read_from(&path) {
                timings.merge(&part);
                found += 1;
                continue;
            }
            // A killed process wrote no timing file: its interval log has what it measured
            // up to its last full interval.
            let log = timing_path(timing_dir, agent_id, incarnation, "hlog");
            if let Ok(bytes) = std::fs::read(&log) {
                let part = runtime::timing::parse_interval_log(&bytes);
                if part.intervals > 0 {
                    timings.merge(&part.timings);
                    found += 1;
                }
            }
        }
        if found == 0 {
            missing.push(agent_id);
            continue;
        }
        fleet.merge(&timings);
        for (figure, histogram) in timings.figures() {
            let path = timing_dir.join(format!("agent-{agent_id}-{}.hgrm", figure.key()));
            if let Err(source) = write_hgrm(&path, histogram) {
                hgrm_written = hgrm_written.and(Err(OutputError::Io { path, source }));
            }
        }
        // A restarted agent's process is new: its whole CPU time counts.
        let before = if last_incarnation == 0 {
            cpu_before
                .iter()
                .find(|b| b.0 == agent_id)
                .and_then(|b| b.1)
        } else {
            Some(0.0)
        };
        let after = cpu_after.iter().find(|a| a.0 == agent_id).and_then(|a| a.1);
        let cpu = before.zip(after).map(|(b, a)| a - b);
        agents.push(AgentTiming {
            id: agent_id,
            figures: LoopFigures::of(&timings),
            processes: last_incarnation + 1,
            cpu_s: cpu,
            cpu_percent: cpu.map(|c| 100.0 * c / wall_s.max(1e-9)),
            peak_rss_kib: memory.iter().find(|m| m.0 == agent_id).and_then(|m| m.1),
        });
    }
    for (figure, histogram) in fleet.figures() {
        let path = timing_dir.join(format!("fleet-{}.hgrm", figure.key()));
        if let Err(source) = write_hgrm(&path, histogram) {
            hgrm_written = hgrm_written.and(Err(OutputError::Io { path, source }));
        }
    }
    let report = TimingReport {
        mode: options.mode.into(),
        time_scale: options.time_scale,
        fleet_name: options.fleet.clone(),
        interrupted,
        wall_s,
        cores: options.cores.clone(),
        realtime_priority: options.realtime_priority,
        stagger_phases: options.stagger_phases,
        agents_without_timing: missing,
        fleet: LoopFigures::of(&fleet),
        agents,
        rejected_states_at_coordinator: 0,
        missing_record_rows: 0,
        agents_down_at_end: Vec::new(),
    };
    (report, hgrm_written)
}
