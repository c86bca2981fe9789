//! `coordinator run`: one agent process per agent over iceoryx2, driven from here.
//!
//! The coordinator spawns the agents, waits until each has published its tick-0 state,
//! starts them, injects the reference, emulates the communication range from the states it
//! sees, applies the scenario's events, collects every record tick, and at the end stops and
//! reaps every child and gathers their timing histograms.

mod capacity;
mod children;
mod collector;
mod error;
mod mode_loop;
mod observer;
mod ports;
mod timing;
#[cfg(test)]
mod zero_alloc;

pub use error::RunError;
pub use observer::{FleetObserver, FleetStatus};

use std::path::Path;
use std::time::{Duration, Instant};

use ipc_types::{names, AgentStateMsg, CommandKind, RunMode};
use runtime::rt;
use runtime::transport::{self, FleetServices, FleetSizing};
use scenario::Scenario;

pub use launch::RunOptions;

use children::{spawn_agents, Children, Phase};
use collector::RecordCollector;
use mode_loop::{place_clock, ClockPlacement, LoopParts, ModeLoop};
use ports::{fleet_info, poll_states, Ports, ServiceNames};
use timing::{cpu_times, peak_rss_kib, timing_report};

use control::network::LinkCounts;
use launch::supervise::FaultEvent;
use records::sink::RecordSink;
use records::summary::{LinkNetworkSummary, Summary};
use records::timing_path;
use records::writer::{OutputError, RunWriter};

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
    /// What went wrong bringing the other hosts' agents home (their timing files lost, say).
    pub host_problems: Vec<String>,
}

/// How often the coordinator says it is alive while the fleet comes up.
const WAIT_WORD_INTERVAL: Duration = Duration::from_secs(1);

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
    check_launch(options)?;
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
    let mut ports = open_ports(&node, scenario, options, out_dir)?;
    let live = live::tap(options.live.as_ref(), fleet)?;
    let mut writer = RunWriter::create(out_dir, scenario)?;
    writer.enable_messages(options.mcap, live)?;
    // After the writer made the directory, so that its absolute path exists.
    ports.info_msg = fleet_info(scenario, options, out_dir);
    ports.publish_info(0)?;
    let timing_dir = records::RunFile::TimingDir.path(out_dir);
    std::fs::create_dir_all(&timing_dir).map_err(|source| OutputError::Io {
        path: timing_dir.clone(),
        source,
    })?;
    writer.follow_interval_logs(&timing_dir);
    let placement = place_clock(scenario, options);
    let mut hosts = hosts::Hosts::launch(scenario, options, &timing_dir)?;
    let mut children = spawn_agents(
        scenario,
        options,
        &timing_dir,
        |agent_id| hosts.host_of(agent_id).is_some(),
        observer,
    )?;
    let mut latest: Vec<Option<AgentStateMsg>> = vec![None; scenario.agent_count()];
    let Some(rejected_states) = wait_until_ready(&mut ports, &mut latest, &mut children, options)?
    else {
        children.reap(Duration::ZERO);
        writer.set_interrupted();
        return Ok(RunResult {
            summary: writer.finish(None)?,
            interrupted: true,
            faults: Vec::new(),
            agents_down_at_end: Vec::new(),
            host_problems: hosts.stop(&timing_dir),
        });
    };
    let mut flight = Flight {
        scenario,
        options,
        timing_dir: &timing_dir,
        ports: &mut ports,
        children: &mut children,
        hosts: &mut hosts,
        sink: RecordSink::start(writer, scenario.agent_count())?,
        collector: RecordCollector::new(
            scenario,
            (options.mode == RunMode::Realtime).then_some(RECORD_WAIT),
        ),
    };
    let flown = flight.fly(latest, rejected_states, placement, observer);
    flight.land(flown)
}

/// Refuse a run whose agent programs cannot fly, before anything starts.
fn check_launch(options: &RunOptions) -> Result<(), RunError> {
    for program in std::iter::once(&options.agent_binary).chain(options.agent_programs.values()) {
        if !program.is_file() {
            return Err(RunError::NoAgentBinary(program.clone()));
        }
    }
    Ok(())
}

/// The coordinator's ports on the fleet's services.
fn open_ports(
    node: &iceoryx2::node::Node<transport::Ipc>,
    scenario: &Scenario,
    options: &RunOptions,
    out_dir: &Path,
) -> Result<Ports, RunError> {
    let fleet = options.fleet.as_str();
    let services = FleetServices {
        node,
        fleet,
        sizing: FleetSizing::from_scenario(scenario),
    };
    Ok(Ports {
        states: services.state_subscribers(scenario.agent_count())?,
        records: transport::subscriber(
            &services.records()?,
            &names::records(fleet),
            transport::RECORD_BUFFER_PER_AGENT,
        )?,
        reference: transport::publisher(&services.reference()?, &names::reference(fleet))?,
        links: transport::publisher(&services.links()?, &names::links(fleet))?,
        commands: transport::publisher(&services.commands()?, &names::commands(fleet))?,
        info: transport::publisher(&services.info()?, &names::info(fleet))?,
        info_msg: fleet_info(scenario, options, out_dir),
        names: ServiceNames::of(fleet),
        command_sequence: 0,
        mode: options.mode,
    })
}

/// Wait until every agent is up (it published its tick-0 state) and ready (it holds its
/// neighbours'): the states refused meanwhile, or `None` when a termination signal came first.
fn wait_until_ready(
    ports: &mut Ports,
    latest: &mut [Option<AgentStateMsg>],
    children: &mut Children,
    options: &RunOptions,
) -> Result<Option<u64>, RunError> {
    let started = Instant::now();
    let is_ready = |s: &Option<AgentStateMsg>| {
        s.is_some_and(|s| s.tick == 0 && s.flags & AgentStateMsg::FLAG_READY != 0)
    };
    let mut rejected_states = 0;
    let mut last_word = Instant::now();
    loop {
        rejected_states += poll_states(ports, latest)?;
        if latest.iter().all(is_ready) {
            return Ok(Some(rejected_states));
        }
        // The first agents up wait for the last (256 take tens of seconds): tell them the
        // coordinator is alive, within their silence timeout.
        if last_word.elapsed() >= WAIT_WORD_INTERVAL {
            ports.command(CommandKind::Wait, 0, |_| {})?;
            last_word = Instant::now();
        }
        if let Some((agent_id, status)) = children.exited() {
            return Err(RunError::AgentDied { agent_id, status });
        }
        if started.elapsed() > options.startup_timeout {
            let missing = (0..latest.len())
                .filter(|&i| !is_ready(&latest[i]))
                .collect();
            return Err(RunError::StartupTimeout {
                missing,
                seconds: options.startup_timeout.as_secs_f64(),
            });
        }
        if rt::termination_requested() {
            return Ok(None);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// A fleet that is up: what its flight and its landing (stop, reap, records) work on.
struct Flight<'a> {
    scenario: &'a Scenario,
    options: &'a RunOptions,
    timing_dir: &'a Path,
    ports: &'a mut Ports,
    children: &'a mut Children,
    hosts: &'a mut hosts::Hosts,
    /// The run's records, written off the loop; the writer comes back when it lands.
    sink: RecordSink,
    collector: RecordCollector,
}

/// What a flight left for its landing.
struct Flown {
    /// Whether a termination signal cut it short, or why it could not go on.
    outcome: Result<bool, RunError>,
    faults: Vec<FaultEvent>,
    /// What the flight could not do as asked, for the summary's `warnings`.
    warnings: Vec<String>,
    handover: Option<records::summary::HandoverSummary>,
    placement: Option<records::summary::PhasePlacement>,
    rejected_states: u64,
    latest_state_past_deadline_ns: Option<u64>,
    wall_s: f64,
    cpu_before: Vec<(usize, Option<f64>)>,
    capacity: Option<records::summary::Capacity>,
}

impl Flight<'_> {
    /// Fly the scenario in the options' mode, from the agents' ready states `latest`.
    fn fly(
        &mut self,
        mut latest: Vec<Option<AgentStateMsg>>,
        rejected_states: u64,
        placement: Option<ClockPlacement>,
        observer: &mut dyn FleetObserver,
    ) -> Flown {
        let scenario = self.scenario;
        let cpu_before = cpu_times(&self.children.pids());
        let parts = LoopParts {
            scenario,
            options: self.options,
            timing_dir: self.timing_dir,
            latest: &mut latest,
            ports: self.ports,
            children: self.children,
            hosts: self.hosts,
            sink: &mut self.sink,
            collector: &mut self.collector,
            observer,
        };
        let mut run = ModeLoop::new(parts, rejected_states, placement);
        let outcome = match self.options.mode {
            RunMode::Lockstep => run.lockstep(),
            RunMode::Realtime => run.realtime(),
        };
        Flown {
            outcome,
            faults: std::mem::take(&mut run.faults),
            warnings: std::mem::take(&mut run.warnings),
            handover: run.handover.take(),
            placement: run.placement.take().map(|p| p.report),
            rejected_states: run.rejected_states,
            latest_state_past_deadline_ns: run.worst_lateness_ns,
            wall_s: run.run_started.elapsed().as_secs_f64(),
            cpu_before,
            capacity: run.capacity.as_ref().and_then(|watch| watch.measured()),
        }
    }

    /// Whatever happened in flight, stop the fleet and reap it, then keep what was recorded.
    fn land(mut self, flown: Flown) -> Result<RunResult, RunError> {
        let pids = self.children.pids();
        let cpu_after = cpu_times(&pids);
        let memory = peak_rss_kib(&pids);
        let agents_down_at_end: Vec<usize> = self
            .children
            .children
            .iter()
            .filter(|p| !matches!(p.phase, Phase::Up))
            .map(|p| p.agent_id)
            .collect();
        let incarnations: Vec<u32> = self
            .children
            .children
            .iter()
            .map(|p| p.incarnation)
            .collect();
        let _ = self.ports.command(CommandKind::Stop, 0, |_| {});
        self.children.reap(Duration::from_secs(5));
        let host_problems = self.hosts.stop(self.timing_dir);
        let _ = self
            .collector
            .drain(&self.ports.records, &mut self.sink, self.hosts);
        transport::clean_stale_resources();
        // Everything handed over is written (and flushed) before the writer comes back.
        let written = self.sink.finish();
        let interrupted = flown.outcome?;
        let mut writer = written?;
        writer.set_faults(&flown.faults);
        writer.set_run_warnings(&flown.warnings);
        writer.set_handover(flown.handover);
        if interrupted {
            writer.set_interrupted();
        }
        let (mut timing, hgrm_written) = timing_report(
            self.scenario,
            self.options,
            self.timing_dir,
            &incarnations,
            flown.wall_s,
            interrupted,
            &flown.cpu_before,
            &cpu_after,
            &memory,
        );
        timing.rejected_states_at_coordinator = flown.rejected_states;
        timing.latest_state_past_deadline_ns = flown.latest_state_past_deadline_ns;
        timing.missing_record_rows = self.collector.missing_rows;
        timing.record_rows_from_hosts = self.collector.rows_from_hosts;
        timing.phase_placement = flown.placement;
        timing.capacity = flown.capacity;
        timing.agents_down_at_end = agents_down_at_end.clone();
        if !self.scenario.network.model.is_ideal() {
            writer.set_network(network_counts(self.timing_dir, &incarnations));
        }
        let summary = writer.finish(Some(timing))?;
        hgrm_written?;
        Ok(RunResult {
            summary,
            interrupted,
            faults: flown.faults,
            agents_down_at_end,
            host_problems,
        })
    }
}

/// The network's counts per link, summed over every process each agent had, in the order
/// `simulate` writes them (by receiver, then sender). A process killed before it left took its
/// counts with it: its links count less than the run had.
fn network_counts(timing_dir: &Path, incarnations: &[u32]) -> Vec<LinkNetworkSummary> {
    let mut links: Vec<(usize, usize, LinkCounts)> = Vec::new();
    for (index, &last) in incarnations.iter().enumerate() {
        for incarnation in 0..=last {
            let path = timing_path(timing_dir, index + 1, incarnation, "network.csv");
            let Ok(rows) = runtime::link_counts::read_link_counts(&path) else {
                continue;
            };
            for (receiver, sender, counts) in rows {
                match links.iter_mut().find(|l| (l.0, l.1) == (receiver, sender)) {
                    Some(link) => link.2.add(&counts),
                    None => links.push((receiver, sender, counts)),
                }
            }
        }
    }
    links.sort_by_key(|l| (l.0, l.1));
    links
        .iter()
        .map(|(receiver, sender, counts)| {
            LinkNetworkSummary::from_counts(*receiver, *sender, counts)
        })
        .collect()
}
