//! `coordinator run`: one agent process per agent over iceoryx2, driven from here.
//!
//! The coordinator spawns the agents, waits until each has published its tick-0 state,
//! starts them, injects the reference, emulates the communication range from the states it
//! sees, applies the scenario's events, collects every record tick, and at the end stops and
//! reaps every child and gathers their timing histograms.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use agent::metrics::{LoopTimings, FIGURES};
use agent::plant::PlantState;
use agent::rt;
use agent::scenario::Scenario;
use agent::transport::{self, FleetServices, FleetSizing, Pub, Sub, TransportError};
use agent::vehicle::{AgentState, TickTotals};
use ipc_types::{
    names, AgentStateMsg, CommandKind, CommandMsg, LinkMaskMsg, ReferenceMsg, RunMode,
};
use serde_json::{json, Value};

use crate::links::LinkTracker;
use crate::output::{OutputError, RecordRow, RunWriter, Summary};
use crate::report::{percentiles, write_hgrm};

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
    #[error("agents {} did not come up within {seconds:.0} s", agent::design::agent_list(.missing))]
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
}

/// The agent children; killed and reaped whatever way the run ends.
struct Children {
    children: Vec<(usize, Child)>,
}

impl Children {
    /// An agent that has exited, with its status.
    fn exited(&mut self) -> Option<(usize, String)> {
        for (agent_id, child) in &mut self.children {
            if let Ok(Some(status)) = child.try_wait() {
                return Some((*agent_id, status.to_string()));
            }
        }
        None
    }

    fn pids(&self) -> Vec<(usize, u32)> {
        self.children.iter().map(|(id, c)| (*id, c.id())).collect()
    }

    /// Wait up to `grace` for every child to exit, then kill the rest; reap all.
    fn reap(&mut self, grace: Duration) {
        let deadline = Instant::now() + grace;
        for (_, child) in &mut self.children {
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
        }
        self.children.clear();
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        for (_, child) in &mut self.children {
            // SAFETY: plain kill(2) on our own child's pid.
            unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
        }
        self.reap(Duration::from_secs(2));
    }
}

/// Collects record samples (which may arrive out of order between agents) into complete
/// record ticks, written in order.
struct RecordCollector {
    agent_count: usize,
    record_every: u64,
    next_tick: u64,
    pending: BTreeMap<u64, Vec<Option<AgentStateMsg>>>,
    rows: Vec<RecordRow>,
}

impl RecordCollector {
    fn new(scenario: &Scenario) -> Self {
        Self {
            agent_count: scenario.agent_count(),
            record_every: scenario.record_every_ticks(),
            next_tick: 0,
            pending: BTreeMap::new(),
            rows: Vec::with_capacity(scenario.agent_count()),
        }
    }

    fn drain(
        &mut self,
        subscriber: &Sub<AgentStateMsg>,
        writer: &mut RunWriter,
    ) -> Result<(), RunError> {
        let name = "records";
        loop {
            let sample = subscriber.receive().map_err(|e| TransportError::Receive {
                service: name.to_string(),
                message: e.to_string(),
            })?;
            let Some(sample) = sample else { break };
            let msg = *sample.payload();
            let index = msg.agent_id as usize;
            if index == 0
                || index > self.agent_count
                || msg.tick < self.next_tick
                || !msg.tick.is_multiple_of(self.record_every)
            {
                continue;
            }
            let slots = self
                .pending
                .entry(msg.tick)
                .or_insert_with(|| vec![None; self.agent_count]);
            slots[index - 1] = Some(msg);
        }
        while let Some(slots) = self.pending.get(&self.next_tick) {
            if slots.iter().any(Option::is_none) {
                break;
            }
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
            self.pending.remove(&self.next_tick);
            self.next_tick += self.record_every;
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
    states: Vec<Sub<AgentStateMsg>>,
    state_names: Vec<String>,
    records: Sub<AgentStateMsg>,
    reference: Pub<ReferenceMsg>,
    links: Pub<LinkMaskMsg>,
    commands: Pub<CommandMsg>,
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

    fn publish_links(&self, mask: &LinkMaskMsg) -> Result<(), TransportError> {
        let name = names::links(&self.fleet);
        let sample = self.links.loan_uninit().map_err(|e| TransportError::Send {
            service: name.clone(),
            message: e.to_string(),
        })?;
        sample
            .write_payload(*mask)
            .send()
            .map(|_| ())
            .map_err(|e| TransportError::Send {
                service: name,
                message: e.to_string(),
            })
    }
}

/// Run `scenario` as a fleet of processes, writing its records into `out_dir`.
pub fn run_fleet(
    scenario: &Scenario,
    options: &RunOptions,
    out_dir: &Path,
    mut on_progress: impl FnMut(f64),
) -> Result<RunResult, RunError> {
    let fleet = options.fleet.as_str();
    if !names::is_valid_fleet_name(fleet) {
        return Err(RunError::FleetName(fleet.to_string()));
    }
    if !options.agent_binary.is_file() {
        return Err(RunError::NoAgentBinary(options.agent_binary.clone()));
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
        let mut states = Vec::with_capacity(n);
        let mut state_names = Vec::with_capacity(n);
        for id in 1..=n {
            let name = names::agent_state(fleet, id);
            states.push(transport::subscriber(&services.agent_state(id)?, &name, 4)?);
            state_names.push(name);
        }
        Ports {
            states,
            state_names,
            records: transport::subscriber(&services.records()?, &names::records(fleet), n * 256)?,
            reference: transport::publisher(&services.reference()?, &names::reference(fleet))?,
            links: transport::publisher(&services.links()?, &names::links(fleet))?,
            commands: transport::publisher(&services.commands()?, &names::commands(fleet))?,
            fleet: fleet.to_string(),
            command_sequence: 0,
            mode: options.mode,
        }
    };

    let mut writer = RunWriter::create(out_dir, scenario)?;
    let timing_dir = out_dir.join("timing");
    std::fs::create_dir_all(&timing_dir).map_err(|source| OutputError::Io {
        path: timing_dir.clone(),
        source,
    })?;
    let mut children = spawn_agents(scenario, options, &timing_dir)?;

    // Up: every agent has published its tick-0 state and holds its neighbours' (ready).
    let mut latest: Vec<Option<AgentStateMsg>> = vec![None; n];
    let started = Instant::now();
    let is_ready = |s: &Option<AgentStateMsg>| {
        s.is_some_and(|s| s.tick == 0 && s.flags & AgentStateMsg::FLAG_READY != 0)
    };
    loop {
        poll_states(&ports, &mut latest)?;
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
                summary: writer.finish(Some(json!({ "interrupted": true })))?,
                interrupted: true,
            });
        }
        std::thread::sleep(Duration::from_millis(1));
    }

    let run_started = Instant::now();
    let cpu_before = cpu_times(&children.pids());
    let mut collector = RecordCollector::new(scenario);
    let mut links = LinkTracker::new(&scenario.topology, scenario.comm_range_m);
    let mut mask = Box::new(LinkMaskMsg::all_up(0));
    let mut blocked = vec![false; n];
    let mut run = ModeLoop {
        scenario,
        latest: &mut latest,
        ports: &mut ports,
        children: &mut children,
        writer: &mut writer,
        collector: &mut collector,
        links: &mut links,
        mask: &mut mask,
        blocked: &mut blocked,
    };
    let outcome = match options.mode {
        RunMode::Lockstep => run.lockstep(&mut on_progress),
        RunMode::Realtime => run.realtime(options, &mut on_progress),
    };
    let wall_s = run_started.elapsed().as_secs_f64();
    let cpu_after = cpu_times(&children.pids());
    let memory = peak_rss_kib(&children.pids());
    // Whatever happened, stop the fleet and reap it, then keep what was recorded.
    let _ = ports.command(CommandKind::Stop, 0, |_| {});
    children.reap(Duration::from_secs(5));
    let _ = collector.drain(&ports.records, &mut writer);
    transport::clean_stale_resources();
    let interrupted = match outcome {
        Ok(interrupted) => interrupted,
        Err(error) => {
            let _ = writer.flush();
            return Err(error);
        }
    };
    let timing = timing_report(
        scenario,
        options,
        &timing_dir,
        wall_s,
        interrupted,
        &cpu_before,
        &cpu_after,
        &memory,
    );
    let summary = writer.finish(Some(timing))?;
    Ok(RunResult {
        summary,
        interrupted,
    })
}

fn spawn_agents(
    scenario: &Scenario,
    options: &RunOptions,
    timing_dir: &Path,
) -> Result<Children, RunError> {
    let mut children = Children {
        children: Vec::new(),
    };
    for agent_id in 1..=scenario.agent_count() {
        let mut command = Command::new(&options.agent_binary);
        command
            .arg("--fleet")
            .arg(&options.fleet)
            .arg("--id")
            .arg(agent_id.to_string())
            .arg("--scenario")
            .arg(&scenario.source)
            .arg("--timing-file")
            .arg(timing_dir.join(format!("agent-{agent_id}.timing")))
            .arg("--interval-log")
            .arg(timing_dir.join(format!("agent-{agent_id}.hlog")))
            .arg("--report-interval-s")
            .arg(options.report_interval.as_secs_f64().to_string())
            .arg("--exit-with-parent")
            .stdin(Stdio::null());
        if !options.cores.is_empty() {
            command
                .arg("--core")
                .arg(options.cores[(agent_id - 1) % options.cores.len()].to_string());
        }
        if let Some(priority) = options.realtime_priority {
            command.arg("--rt-priority").arg(priority.to_string());
        }
        let child = command
            .spawn()
            .map_err(|source| RunError::Spawn { agent_id, source })?;
        children.children.push((agent_id, child));
    }
    Ok(children)
}

fn poll_states(ports: &Ports, latest: &mut [Option<AgentStateMsg>]) -> Result<(), TransportError> {
    for (i, subscriber) in ports.states.iter().enumerate() {
        if let (Some(msg), _) = transport::latest(subscriber, &ports.state_names[i])? {
            if msg.agent_id as usize == i + 1 && msg.plant.iter().all(|v| v.is_finite()) {
                latest[i] = Some(msg);
            }
        }
    }
    Ok(())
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

/// What both mode loops work on.
struct ModeLoop<'a> {
    scenario: &'a Scenario,
    latest: &'a mut [Option<AgentStateMsg>],
    ports: &'a mut Ports,
    children: &'a mut Children,
    writer: &'a mut RunWriter,
    collector: &'a mut RecordCollector,
    links: &'a mut LinkTracker,
    mask: &'a mut LinkMaskMsg,
    blocked: &'a mut [bool],
}

impl ModeLoop<'_> {
    /// Returns whether a termination signal cut the run short.
    fn lockstep(&mut self, on_progress: &mut impl FnMut(f64)) -> Result<bool, RunError> {
        let Self {
            scenario,
            latest,
            ports,
            children,
            writer,
            collector,
            links,
            mask,
            blocked,
        } = self;
        let scenario = *scenario;
        let n = scenario.agent_count();
        let ticks = scenario.tick_count();
        let mut plants = vec![PlantState::default(); n];
        ports.command(CommandKind::Start, 0, |_| {})?;
        let progress_every = (scenario.loop_rate_hz as u64).max(1);
        for tick in 0..=ticks {
            // Wait for every agent's state of this tick.
            let mut polls = 0u64;
            loop {
                poll_states(ports, latest)?;
                if latest.iter().all(|s| s.is_some_and(|s| s.tick == tick)) {
                    break;
                }
                polls += 1;
                if polls.is_multiple_of(1024) {
                    if rt::termination_requested() {
                        return Ok(true);
                    }
                    if let Some((agent_id, status)) = children.exited() {
                        return Err(RunError::AgentDied { agent_id, status });
                    }
                }
                if polls > 64 {
                    std::thread::yield_now();
                }
            }
            for (plant, msg) in plants.iter_mut().zip(latest.iter()) {
                if let Some(msg) = msg {
                    plant.values = msg.plant;
                }
            }
            update_links(links, mask, tick, &plants, writer)?;
            collector.drain(&ports.records, writer)?;
            if tick == ticks {
                break;
            }
            if tick.is_multiple_of(progress_every) {
                on_progress(scenario.tick_time_s(tick));
            }
            apply_events(scenario, ports, blocked, tick)?;
            let reference = ReferenceMsg {
                tick,
                values: scenario.references.sample(scenario.tick_time_s(tick)),
            };
            transport::send(&ports.reference, reference, &names::reference(&ports.fleet))?;
            ports.publish_links(mask)?;
            ports.command(CommandKind::Tick, tick, |_| {})?;
        }
        // The last record tick may still be on its way.
        let deadline = Instant::now() + Duration::from_secs(5);
        while collector.next_tick <= ticks && Instant::now() < deadline {
            collector.drain(&ports.records, writer)?;
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(false)
    }

    /// Returns whether a termination signal cut the run short.
    fn realtime(
        &mut self,
        options: &RunOptions,
        on_progress: &mut impl FnMut(f64),
    ) -> Result<bool, RunError> {
        let Self {
            scenario,
            latest,
            ports,
            children,
            writer,
            collector,
            links,
            mask,
            blocked,
        } = self;
        let scenario = *scenario;
        let ticks = scenario.tick_count();
        let scale = options.time_scale;
        // Give every agent time to see Start before tick 0.
        let start_ns = rt::monotonic_ns() + 100_000_000;
        // Publish r(0) and the initial mask before anyone starts.
        poll_states(ports, latest)?;
        let mut plants: Vec<PlantState> = latest
            .iter()
            .enumerate()
            .map(|(i, s)| {
                s.map_or(scenario.initial_states[i], |m| PlantState {
                    values: m.plant,
                })
            })
            .collect();
        update_links(links, mask, 0, &plants, writer)?;
        ports.publish_links(mask)?;
        apply_events(scenario, ports, blocked, 0)?;
        transport::send(
            &ports.reference,
            ReferenceMsg {
                tick: 0,
                values: scenario.references.sample(0.0),
            },
            &names::reference(&ports.fleet),
        )?;
        ports.command(CommandKind::Start, 0, |c| {
            c.start_time_ns = start_ns;
            c.time_scale = scale;
            c.stagger_phases = u32::from(options.stagger_phases);
        })?;
        let end_wall_ns = start_ns + (scenario.duration_s / scale * 1e9) as u64;
        let give_up_ns = end_wall_ns + 10_000_000_000;
        let mut iteration = 0u64;
        let mut last_progress_s = -1.0;
        while collector.next_tick <= ticks {
            iteration += 1;
            rt::sleep_until_ns(
                start_ns.saturating_sub(100_000_000) + iteration * COORDINATOR_PERIOD_NS,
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
            // One waitpid per child: every 16 ms is often enough to notice a dead agent.
            if iteration.is_multiple_of(16) {
                if let Some((agent_id, status)) = children.exited() {
                    return Err(RunError::AgentDied { agent_id, status });
                }
            }
            let sim_t_s = (now_ns.saturating_sub(start_ns)) as f64 * 1e-9 * scale;
            let tick = ((sim_t_s * scenario.loop_rate_hz) as u64).min(ticks);
            poll_states(ports, latest)?;
            for (plant, msg) in plants.iter_mut().zip(latest.iter()) {
                if let Some(msg) = msg {
                    plant.values = msg.plant;
                }
            }
            let state_tick = latest.iter().flatten().map(|m| m.tick).max().unwrap_or(0);
            if update_links(links, mask, state_tick, &plants, writer)? {
                ports.publish_links(mask)?;
            }
            apply_events(scenario, ports, blocked, tick)?;
            transport::send(
                &ports.reference,
                ReferenceMsg {
                    tick,
                    values: scenario.references.sample(scenario.tick_time_s(tick)),
                },
                &names::reference(&ports.fleet),
            )?;
            collector.drain(&ports.records, writer)?;
            if sim_t_s - last_progress_s >= 1.0 {
                last_progress_s = sim_t_s;
                on_progress(sim_t_s.min(scenario.duration_s));
                writer.flush()?;
            }
        }
        Ok(false)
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

fn timings_json(timings: &LoopTimings) -> Value {
    let mut value = json!({
        "ticks": timings.counters.ticks,
        "deadline_overruns": timings.counters.deadline_overruns,
        "overwritten_samples": timings.counters.overwritten_samples,
        "stale_neighbour_uses": timings.counters.stale_neighbour_uses,
        "rejected_messages": timings.counters.rejected_messages,
    });
    for (figure, histogram) in FIGURES.iter().zip(&timings.histograms) {
        value[*figure] = percentiles(histogram);
    }
    value
}

#[allow(clippy::too_many_arguments)]
fn timing_report(
    scenario: &Scenario,
    options: &RunOptions,
    timing_dir: &Path,
    wall_s: f64,
    interrupted: bool,
    cpu_before: &[(usize, Option<f64>)],
    cpu_after: &[(usize, Option<f64>)],
    memory: &[(usize, Option<u64>)],
) -> Value {
    let mut fleet = LoopTimings::new();
    let mut agents = Vec::new();
    let mut missing = Vec::new();
    for agent_id in 1..=scenario.agent_count() {
        let path = timing_dir.join(format!("agent-{agent_id}.timing"));
        let Ok(timings) = LoopTimings::read_from(&path) else {
            missing.push(agent_id);
            continue;
        };
        fleet.merge(&timings);
        for (figure, histogram) in FIGURES.iter().zip(&timings.histograms) {
            let _ = write_hgrm(
                &timing_dir.join(format!("agent-{agent_id}-{figure}.hgrm")),
                histogram,
            );
        }
        let mut value = timings_json(&timings);
        value["id"] = json!(agent_id);
        let cpu = cpu_before
            .iter()
            .zip(cpu_after)
            .find(|(b, _)| b.0 == agent_id)
            .and_then(|(b, a)| Some(a.1? - b.1?));
        value["cpu_s"] = json!(cpu);
        value["cpu_percent"] = json!(cpu.map(|c| 100.0 * c / wall_s.max(1e-9)));
        value["peak_rss_kib"] = json!(memory.iter().find(|m| m.0 == agent_id).and_then(|m| m.1));
        agents.push(value);
    }
    for (figure, histogram) in FIGURES.iter().zip(&fleet.histograms) {
        let _ = write_hgrm(&timing_dir.join(format!("fleet-{figure}.hgrm")), histogram);
    }
    json!({
        "mode": match options.mode { RunMode::Lockstep => "lockstep", RunMode::Realtime => "realtime" },
        "time_scale": options.time_scale,
        "fleet_name": options.fleet,
        "interrupted": interrupted,
        "wall_s": wall_s,
        "cores": options.cores,
        "realtime_priority": options.realtime_priority,
        "stagger_phases": options.stagger_phases,
        "agents_without_timing": missing,
        "fleet": timings_json(&fleet),
        "agents": agents,
    })
}
