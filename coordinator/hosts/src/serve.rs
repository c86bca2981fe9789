//! `coordinator host`: the process on every host but the coordinator's. It answers the
//! coordinator's requests, and for the fleet it is asked to fly it creates the fleet's services
//! in this host's iceoryx2 domain, opens the link, starts the agents it was given, and at the
//! end stops and reaps them and sends their timing files back (with the host probe's, when the
//! coordinator asked for one beside them).
//!
//! One fleet at a time. An agent that ends on its own is reported to the coordinator, which
//! applies its restart policy and asks this host to start its next process (a launch with a
//! higher incarnation); one it hears no more in realtime it kills as hung, since only it can
//! tell a hung agent from a cut network. It keeps the record rows its agents publish, for the
//! coordinator to ask for those the link lost. The agents' own silence timeout ends them if the
//! coordinator vanishes; the host then, seeing no coordinator, forgets the fleet and waits for
//! the next.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::Child;
use std::time::{Duration, Instant};

use crosshost::control::{
    self, AgentExit, HostFile, HostReply, HostRequest, HostServer, InjectedSignal, LaunchRequest,
    LogPart,
};
use crosshost::keys::{KeysError, Member, MemberKeys};
use crosshost::link::FleetLink;
use crosshost::session::{self, Endpoints, Security};
use crosshost::states::{Sender, StateRoutes};
use ipc_types::names::FleetName;
use ipc_types::{names, AgentStateMsg, CommandMsg, FleetInfoMsg, LinkMaskMsg, ReferenceMsg};
use runtime::probe::{self, Probe, ProbeSettings};
use runtime::rt;
use runtime::schedule::wall_period_ns;
use runtime::transport::{self, FleetServices, FleetSizing, Ipc, Service};
use scenario::Scenario;

use launch::supervise;
use launch::{spawn_agent, RunOptions};

use super::limits::{check_launch, HostLimits};
use super::link_timing::{bridged, link_period, link_priority};

/// How `coordinator host` runs.
#[derive(Debug, Clone)]
pub struct HostOptions {
    pub name: String,
    pub listen: Vec<String>,
    pub agent_binary: PathBuf,
    /// Where each fleet's copy of its scenario and its agents' files go.
    pub work_dir: PathBuf,
    /// The fleet's keys directory (mutual TLS); `None`: plain TCP, anyone who reaches the
    /// port is in.
    pub keys: Option<PathBuf>,
    /// What this host lets a coordinator ask for.
    pub limits: HostLimits,
}

/// Why the host process could not take its place or go on.
#[derive(Debug, thiserror::Error)]
pub enum HostError {
    #[error("the agent binary {} does not exist (build the workspace: cargo build --release --workspace --features cross-host)", .0.display())]
    NoAgentBinary(PathBuf),
    #[error(transparent)]
    Session(#[from] session::SessionError),
    #[error(transparent)]
    Serve(#[from] control::ServeError),
    #[error("this host's keys: {0}")]
    Keys(#[from] KeysError),
}

/// The fleet's services, held open here so that they exist with the fleet's own limits before
/// the link could mirror them with iceoryx2's defaults (too small for a fleet).
struct HeldServices {
    states: Vec<Service<AgentStateMsg>>,
    records: Service<AgentStateMsg>,
    _reference: Service<ReferenceMsg>,
    _links: Service<LinkMaskMsg>,
    _commands: Service<CommandMsg>,
    _info: Service<FleetInfoMsg>,
}

/// One process of one of the host's agents.
struct HostAgent {
    agent_id: usize,
    incarnation: u32,
    /// `None` once it ended and was reaped.
    child: Option<Child>,
    watch: HangWatch,
}

/// What the host hears of one agent's process on its state stream, to tell a hung one: the
/// same rule as the coordinator's on one host (silent longer than the hang timeout before its
/// last tick), watched here because a cut network silences an agent only to the coordinator.
struct HangWatch {
    subscriber: transport::Sub<AgentStateMsg>,
    name: String,
    /// When this process last published, and that state's tick; from its first state past
    /// tick 0 (before it the agent waits for the fleet's start or its rejoin).
    heard: Option<(Instant, u64)>,
    /// Why the host killed it, once it did.
    hung: Option<String>,
}

impl HangWatch {
    fn new(states: &Service<AgentStateMsg>, name: String) -> Result<Self, String> {
        let subscriber = transport::subscriber(states, &name, 1).map_err(|e| e.to_string())?;
        // What the history holds now is an earlier process's state: not this one's.
        transport::latest(&subscriber, &name).map_err(|e| e.to_string())?;
        Ok(Self {
            subscriber,
            name,
            heard: None,
            hung: None,
        })
    }

    /// Whether the process went silent for longer than `timeout` before tick `ticks`; why.
    fn silent_for_too_long(&mut self, timeout: Duration, ticks: u64) -> Option<String> {
        if let Ok((Some(state), _)) = transport::latest(&self.subscriber, &self.name) {
            if state.tick > 0 {
                self.heard = Some((Instant::now(), state.tick));
            }
        }
        let (at, tick) = self.heard?;
        supervise::hung(at.elapsed(), tick, ticks, timeout)
            .map(|why| format!("{why}; killed by its host"))
    }
}

/// Kill every agent of `flight` that its host hears no more (see [`HangWatch`]).
fn kill_hung(flight: &mut Flight) {
    let Some(timeout) = flight.hang_timeout else {
        return;
    };
    let ticks = flight.scenario.tick_count();
    for agent in &mut flight.agents {
        let Some(child) = &agent.child else {
            continue;
        };
        if agent.watch.hung.is_some() {
            continue;
        }
        if let Some(why) = agent.watch.silent_for_too_long(timeout, ticks) {
            // SAFETY: kill(2) on our own child, not yet reaped.
            unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGKILL) };
            agent.watch.hung = Some(why);
        }
    }
}

/// The fleet this host flies now.
struct Flight {
    fleet: String,
    /// The flight's secret, from its launch: what a restart, a stop or a question for rows must
    /// carry (see `LaunchRequest::flight_key`).
    flight_key: String,
    timing_dir: PathBuf,
    /// The scenario and run settings its agents were started with, for their restarts.
    scenario: Scenario,
    run: RunOptions,
    agents: Vec<HostAgent>,
    exits: Vec<(usize, String)>,
    /// In realtime, how long an agent may be silent before the host kills it as hung.
    hang_timeout: Option<Duration>,
    /// When the host last looked for the fleet's coordinator, with every agent ended.
    coordinator_checked: Option<Instant>,
    kept: KeptRecords,
    probe: Option<HostProbe>,
    // Dropped in this order: the link before the services it bridges, the node last.
    link: Option<FleetLink>,
    services: Option<HeldServices>,
    _node: iceoryx2::node::Node<Ipc>,
}

/// The host probe beside this host's agents (`LaunchRequest::probe`): threads with the fleet's
/// period, priority and this host's cores that do nothing else, so that the coordinator can
/// judge the agents here against what this host gives a bare thread.
struct HostProbe {
    probe: Probe,
    /// Where its lateness goes at the end, among the agents' timing files.
    file: PathBuf,
    /// Counted from the first tick that every agent here flew: what came before is their
    /// start-up, not the flight.
    counting: bool,
}

impl HostProbe {
    fn start(launch: &LaunchRequest, scenario: &Scenario, file: PathBuf) -> Result<Self, String> {
        let period_ns = wall_period_ns(scenario.dt_s(), launch.time_scale);
        let probe = probe::start(&ProbeSettings::beside_fleet(
            period_ns,
            &launch.cores,
            launch.fifo_priority,
            Duration::from_secs_f64(launch.report_interval_s.max(1e-3)),
        ))
        .map_err(|e| format!("the host probe: {e}"))?;
        if !probe.not_applied.is_empty() {
            eprintln!("probe: NOT applied: {}", probe.not_applied.join("; "));
        }
        Ok(Self {
            probe,
            file,
            counting: false,
        })
    }

    /// Start counting once every agent of `agents` has flown a tick.
    fn count_from_the_flight(&mut self, agents: &[HostAgent]) {
        if !self.counting && agents.iter().all(|a| a.watch.heard.is_some()) {
            self.probe.restart(rt::monotonic_ns(), None);
            self.counting = true;
        }
    }

    /// Stop the threads and leave what they measured in their file.
    fn finish(self) {
        let Some(lateness) = self.probe.stop() else {
            return;
        };
        if let Err(error) = probe::write_lateness(&self.file, &lateness) {
            eprintln!("warning: the host probe's figures are lost: {error}");
        }
    }
}

/// At most this many record rows are kept (176 bytes each, 46 MB): a fleet's last rows, for the
/// coordinator to ask for those the link lost.
const KEPT_ROWS_MAX: usize = 262_144;

/// The record rows this host's agents published, by tick and agent, kept so that the
/// coordinator can ask for the rows the link lost (a cut network overflows its inbox).
struct KeptRecords {
    subscriber: transport::Sub<AgentStateMsg>,
    name: String,
    rows: BTreeMap<(u64, u32), AgentStateMsg>,
}

impl KeptRecords {
    fn new(services: &HeldServices, fleet: &str) -> Result<Self, transport::TransportError> {
        let name = names::records(fleet);
        let subscriber =
            transport::subscriber(&services.records, &name, transport::RECORD_BUFFER_PER_AGENT)?;
        Ok(Self {
            subscriber,
            name,
            rows: BTreeMap::new(),
        })
    }

    /// Keep what this host's agents (`agents`) published since the last call.
    fn take_new(&mut self, agents: &[HostAgent]) {
        let rows = &mut self.rows;
        let drained = transport::drain(&self.subscriber, &self.name, |msg| {
            // The link also brings the other hosts' rows here: not ours to keep.
            if agents.iter().any(|a| a.agent_id == msg.agent_id as usize) {
                rows.insert((msg.tick, msg.agent_id), msg);
            }
        });
        if let Err(error) = drained {
            eprintln!(
                "warning: cannot keep the record rows of {}: {error}",
                self.name
            );
        }
        while self.rows.len() > KEPT_ROWS_MAX {
            self.rows.pop_first();
        }
    }

    /// The rows kept of ticks `from_tick..=to_tick`, in tick order.
    fn between(&self, from_tick: u64, to_tick: u64) -> Vec<AgentStateMsg> {
        if from_tick > to_tick {
            return Vec::new();
        }
        self.rows
            .range((from_tick, 0)..=(to_tick, u32::MAX))
            .map(|(_, msg)| *msg)
            .collect()
    }
}

/// Say on stderr which agents this host started, and which restart that was when it was one.
fn report_started(host: &str, launch: &LaunchRequest) {
    let restart = match launch.incarnation {
        0 => String::new(),
        n => format!(" (restart {n})"),
    };
    eprintln!(
        "host `{host}`: flying agents {:?} of fleet `{}`{restart}",
        launch.agents, launch.fleet
    );
}

/// Serve until SIGINT or SIGTERM.
pub fn serve(options: &HostOptions) -> Result<(), HostError> {
    if !options.agent_binary.is_file() {
        return Err(HostError::NoAgentBinary(options.agent_binary.clone()));
    }
    rt::install_termination_handler();
    // First: no thread of the process's exists yet.
    session::engine_on_one_thread();
    transport::clean_stale_resources();
    let session = open_session(options)?;
    let server = HostServer::declare(&session, &options.name)?;
    eprintln!(
        "host `{}`: listening on {} (iceoryx2 domain {})",
        options.name,
        options.listen.join(", "),
        transport::domain().unwrap_or_else(|| "default".to_string())
    );
    let mut flight: Option<Flight> = None;
    let mut landed: Option<Landed> = None;
    while !rt::termination_requested() {
        look_after(options, &server, &session, &mut flight);
        let Some((query, request)) = server.next(Duration::from_millis(100)) else {
            continue;
        };
        let reply = match landed_again(&landed, &flight, &request) {
            Some(reply) => reply,
            None => {
                let stopping = stop_of_flight(&flight, &request);
                let reply = answer(options, &session, &mut flight, request);
                if let Some((fleet, flight_key)) = stopping {
                    landed = Some(Landed {
                        fleet,
                        flight_key,
                        reply: reply.clone(),
                    });
                }
                reply
            }
        };
        control::answer(&query, &reply);
    }
    if let Some(current) = flight.take() {
        land(current);
    }
    transport::clean_stale_resources();
    Ok(())
}

/// The answer to the last flight's Stop, kept for the same Stop asked again: an answer lost on
/// the way (a session reconnecting after a cut) would otherwise take the agents' timing files
/// with it, the flight being gone when the coordinator asks again.
struct Landed {
    fleet: String,
    flight_key: String,
    reply: HostReply,
}

/// The fleet and flight key of `request` when it is a Stop of the flight flying now.
fn stop_of_flight(flight: &Option<Flight>, request: &HostRequest) -> Option<(String, String)> {
    match (flight, request) {
        (Some(current), HostRequest::Stop { fleet, flight_key })
            if current.fleet == *fleet && current.flight_key == *flight_key =>
        {
            Some((fleet.clone(), flight_key.clone()))
        }
        _ => None,
    }
}

/// The kept answer, when `request` is the landed flight's Stop again and nothing flies now.
fn landed_again(
    landed: &Option<Landed>,
    flight: &Option<Flight>,
    request: &HostRequest,
) -> Option<HostReply> {
    let (Some(landed), None, HostRequest::Stop { fleet, flight_key }) = (landed, flight, request)
    else {
        return None;
    };
    (landed.fleet == *fleet && landed.flight_key == *flight_key).then(|| landed.reply.clone())
}

/// The host's session: mutual TLS with its keys, letting in the fleet's coordinator only.
fn open_session(options: &HostOptions) -> Result<session::Session, HostError> {
    let security = match &options.keys {
        Some(dir) => Security::MutualTls {
            keys: MemberKeys::find(dir, Member::Host(options.name.clone()))?,
            access: crosshost::access::host_rules(),
        },
        None => Security::Insecure,
    };
    Ok(session::open(&Endpoints {
        listen: options.listen.clone(),
        connect: Vec::new(),
        // A router, as the coordinator's session is: Zenoh routes between routers (the
        // coordinator's in the middle), so that one host's agents hear another's. As a peer a
        // host took the others for peers it reaches itself, and nothing of theirs came.
        router: true,
        security,
    })?)
}

/// The flight's agents looked after: hung ones killed, ended ones reaped and told to the
/// coordinator, and the flight forgotten once its agents and its coordinator are all gone.
fn look_after(
    options: &HostOptions,
    server: &HostServer,
    session: &session::Session,
    flight: &mut Option<Flight>,
) {
    let Some(current) = flight else {
        return;
    };
    current.kept.take_new(&current.agents);
    kill_hung(current);
    if let Some(probe) = &mut current.probe {
        probe.count_from_the_flight(&current.agents);
    }
    for exit in reap_exited(current) {
        eprintln!(
            "host `{}`: agent {} of fleet `{}` ended: {}",
            options.name, exit.agent, exit.fleet, exit.status
        );
        server.report_exit(&exit);
    }
    if coordinator_gone(session, current) {
        eprintln!(
            "host `{}`: every agent of fleet `{}` ended and its coordinator is gone; forgetting it",
            options.name, current.fleet
        );
        *flight = None;
        transport::clean_stale_resources();
    }
}

/// The reply to one of the coordinator's requests.
fn answer(
    options: &HostOptions,
    session: &session::Session,
    flight: &mut Option<Flight>,
    request: HostRequest,
) -> HostReply {
    match request {
        HostRequest::Hello => HostReply::Here {
            domain: transport::domain(),
            busy_with: flight.as_ref().map(|f| f.fleet.clone()),
        },
        HostRequest::Launch(launch) => {
            match check_launch(&options.limits, &launch, flying_for(flight, &launch.fleet)) {
                Err(reason) => {
                    eprintln!(
                        "host `{}`: refused a launch of fleet `{}`: {reason}",
                        options.name, launch.fleet
                    );
                    HostReply::Refused { reason }
                }
                Ok(fleet) => launch_or_restart(session, options, flight, &launch, fleet),
            }
        }
        HostRequest::Rows {
            fleet,
            flight_key,
            from_tick,
            to_tick,
        } => match the_flight(
            &options.name,
            flight,
            &fleet,
            &flight_key,
            "a question for rows",
        ) {
            Ok(current) => {
                current.kept.take_new(&current.agents);
                HostReply::Rows {
                    states: control::encode_states(&current.kept.between(from_tick, to_tick)),
                }
            }
            Err(refused) => refused,
        },
        HostRequest::IntervalLogs {
            fleet,
            flight_key,
            held,
        } => match the_flight(
            &options.name,
            flight,
            &fleet,
            &flight_key,
            "a question for logs",
        ) {
            Ok(current) => HostReply::IntervalLogs {
                parts: interval_log_parts(&current.timing_dir, &held),
            },
            Err(refused) => refused,
        },
        HostRequest::Signal {
            fleet,
            flight_key,
            agent,
            incarnation,
            signal,
        } => match the_flight(&options.name, flight, &fleet, &flight_key, "a signal") {
            Ok(current) => signal_agent(&options.name, current, agent, incarnation, signal),
            Err(refused) => refused,
        },
        HostRequest::Stop { fleet, flight_key } => match flight.take() {
            Some(current) if current.fleet == fleet && current.flight_key != flight_key => {
                *flight = Some(current);
                not_the_flights(&options.name, "a stop", &fleet)
            }
            Some(current) if current.fleet == fleet => {
                if let Some(link) = &current.link {
                    eprintln!(
                        "host `{}`: link of `{fleet}`: {}",
                        options.name,
                        link.counters()
                    );
                }
                let reply = land(current);
                transport::clean_stale_resources();
                eprintln!("host `{}`: fleet `{fleet}` stopped", options.name);
                reply
            }
            other => {
                *flight = other;
                HostReply::Stopped {
                    exits: Vec::new(),
                    files: Vec::new(),
                }
            }
        },
    }
}

/// The flight of `fleet`, when this host flies it and `flight_key` is its key; otherwise the
/// refusal of `what` to answer with.
fn the_flight<'a>(
    host: &str,
    flight: &'a mut Option<Flight>,
    fleet: &str,
    flight_key: &str,
    what: &str,
) -> Result<&'a mut Flight, HostReply> {
    match flight {
        Some(current) if current.fleet == fleet && current.flight_key != flight_key => {
            Err(not_the_flights(host, what, fleet))
        }
        Some(current) if current.fleet == fleet => Ok(current),
        _ => Err(HostReply::Refused {
            reason: format!("not flying fleet `{fleet}`"),
        }),
    }
}

/// Of each interval log in `timing_dir`, what lies past the length the coordinator holds
/// (`held`, by file name), up to [`control::INTERVAL_LOG_PART`]. Only this directory's own
/// agents' logs are read (`records::parse_timing_file`): a name in `held` is looked up, never
/// opened.
fn interval_log_parts(timing_dir: &std::path::Path, held: &[(String, u64)]) -> Vec<LogPart> {
    use std::io::{Read, Seek, SeekFrom};
    let Ok(entries) = std::fs::read_dir(timing_dir) else {
        return Vec::new();
    };
    let mut parts = Vec::new();
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if records::parse_timing_file(&name, "hlog").is_none() {
            continue;
        }
        let from = held.iter().find(|h| h.0 == name).map_or(0, |h| h.1);
        // Asked ten times a second: a log that did not grow is not opened.
        if entry.metadata().map_or(true, |m| m.len() <= from) {
            continue;
        }
        let Ok(mut file) = std::fs::File::open(entry.path()) else {
            continue;
        };
        let mut bytes = Vec::new();
        let read = file.seek(SeekFrom::Start(from)).and_then(|_| {
            (&mut file)
                .take(control::INTERVAL_LOG_PART)
                .read_to_end(&mut bytes)
        });
        // An interval log is ASCII; anything else is not one to send.
        if let (Ok(1..), Ok(text)) = (read, String::from_utf8(bytes)) {
            parts.push(LogPart { name, from, text });
        }
    }
    parts
}

/// Start a fleet's agents (a fleet this host does not fly yet) or an agent's next process
/// (the fleet it flies): the launch's fields were checked, its fleet's name parsed (`fleet`).
fn launch_or_restart(
    session: &session::Session,
    options: &HostOptions,
    flight: &mut Option<Flight>,
    launch: &LaunchRequest,
    fleet: FleetName,
) -> HostReply {
    match flight {
        Some(current) if current.fleet != launch.fleet => HostReply::Refused {
            reason: format!("already flying fleet `{}`", current.fleet),
        },
        Some(current) if current.flight_key != launch.flight_key => {
            not_the_flights(&options.name, "a restart", &current.fleet)
        }
        Some(current) => match start_agents(current, &launch.agents, launch.incarnation) {
            Ok(pids) => {
                report_started(&options.name, launch);
                HostReply::Launched { pids }
            }
            Err(reason) => HostReply::Refused { reason },
        },
        None => match launch_fleet(session, options, launch, fleet) {
            Ok(started) => {
                let pids = started
                    .agents
                    .iter()
                    .filter_map(|a| Some((a.agent_id, a.child.as_ref()?.id())))
                    .collect();
                report_started(&options.name, launch);
                *flight = Some(started);
                HostReply::Launched { pids }
            }
            Err(reason) => HostReply::Refused { reason },
        },
    }
}

/// Send process `incarnation` of agent `agent_id` of `flight` the injected `signal`, if it
/// runs here.
fn signal_agent(
    host: &str,
    flight: &Flight,
    agent_id: usize,
    incarnation: u32,
    signal: InjectedSignal,
) -> HostReply {
    let running = flight
        .agents
        .iter()
        .filter(|a| a.agent_id == agent_id && a.incarnation == incarnation)
        .find_map(|a| a.child.as_ref());
    let Some(child) = running else {
        return HostReply::Refused {
            reason: format!(
                "process {incarnation} of agent {agent_id} of fleet `{}` does not run here",
                flight.fleet
            ),
        };
    };
    // SAFETY: kill(2) on our own child, not yet reaped.
    unsafe { libc::kill(child.id() as libc::pid_t, signal.number()) };
    eprintln!(
        "host `{host}`: sent agent {agent_id} of fleet `{}` {}, as its coordinator asked (--inject)",
        flight.fleet,
        signal.name()
    );
    HostReply::Signalled
}

/// How many agents this host flies for `fleet` now.
fn flying_for(flight: &Option<Flight>, fleet: &str) -> usize {
    flight
        .as_ref()
        .filter(|f| f.fleet == fleet)
        .map_or(0, |f| f.agents.len())
}

/// Refuse a request for the fleet this host flies that does not carry its flight key: it came
/// from a process that holds the fleet's keys but did not launch this flight (a second
/// coordinator). Said in the host's output too.
fn not_the_flights(host: &str, what: &str, fleet: &str) -> HostReply {
    let reason = format!(
        "{what} for fleet `{fleet}` without its flight key: only the coordinator that launched it may ask"
    );
    eprintln!("host `{host}`: refused {reason}");
    HostReply::Refused { reason }
}

fn launch_fleet(
    session: &session::Session,
    options: &HostOptions,
    launch: &LaunchRequest,
    fleet: FleetName,
) -> Result<Flight, String> {
    // Every field was checked by `check_launch`: the fleet and file names are plain names.
    let file_name = &launch.scenario_file_name;
    let fleet_dir = options.work_dir.join(&launch.fleet);
    let timing_dir = records::RunFile::TimingDir.path(&fleet_dir);
    // A fleet of the same name flown before left its files: they are not this run's. A restart
    // (this host process itself restarted mid-run) keeps what the earlier processes left.
    if launch.incarnation == 0 {
        let _ = std::fs::remove_dir_all(&fleet_dir);
    }
    std::fs::create_dir_all(&timing_dir)
        .map_err(|e| format!("cannot create {}: {e}", timing_dir.display()))?;
    let scenario_path = fleet_dir.join(file_name);
    std::fs::write(&scenario_path, &launch.scenario_toml)
        .map_err(|e| format!("cannot write {}: {e}", scenario_path.display()))?;
    let scenario = Scenario::from_toml(&scenario_path, &launch.scenario_toml)
        .map_err(|e| format!("this host's build refuses the scenario: {e}"))?;
    let node = transport::create_node(&names::host_node(&launch.fleet, &options.name))
        .map_err(|e| e.to_string())?;
    let services = hold_services(&node, &launch.fleet, &scenario).map_err(|e| e.to_string())?;
    let link = start_link(session, options, launch, &scenario)?;
    let mut run = RunOptions::new(
        fleet,
        ipc_types::RunMode::Realtime,
        options.agent_binary.clone(),
    );
    run.cores = launch.cores.clone();
    run.agents_elsewhere = launch.agents_elsewhere.clone();
    run.realtime.fifo_priority = launch.fifo_priority;
    run.realtime.lock_memory = launch.lock_memory;
    run.report_interval = Duration::from_secs_f64(launch.report_interval_s.max(1e-3));
    let kept = KeptRecords::new(&services, &launch.fleet).map_err(|e| e.to_string())?;
    let probe = if launch.probe {
        let file = records::host_probe_path(&timing_dir, &options.name);
        Some(HostProbe::start(launch, &scenario, file)?)
    } else {
        None
    };
    let mut flight = Flight {
        kept,
        probe,
        fleet: launch.fleet.clone(),
        flight_key: launch.flight_key.clone(),
        timing_dir,
        scenario,
        run,
        agents: Vec::new(),
        exits: Vec::new(),
        coordinator_checked: None,
        hang_timeout: launch
            .hang_timeout_s
            .filter(|s| s.is_finite() && *s > 0.0)
            .map(Duration::from_secs_f64),
        link: Some(link),
        services: Some(services),
        _node: node,
    };
    if let Err(reason) = start_agents(&mut flight, &launch.agents, launch.incarnation) {
        land(flight);
        return Err(reason);
    }
    Ok(flight)
}

/// The fleet's link from this host: the states of the agents it flies go through the state
/// bridge, the reference comes only if one of them reads it.
fn start_link(
    session: &session::Session,
    options: &HostOptions,
    launch: &LaunchRequest,
    scenario: &Scenario,
) -> Result<FleetLink, String> {
    // Every agent this host flies for the fleet, not only this launch's: a restart that finds
    // no flight here (this host process started again) starts one agent, and the others
    // follow one launch each.
    let here = (1..=scenario.agent_count())
        .filter(|agent| !launch.agents_elsewhere.contains(agent))
        .collect();
    let routes = StateRoutes::new(
        Sender::Host(options.name.clone()),
        scenario,
        &here,
        |agent| {
            launch
                .agent_hosts
                .get(&agent)
                .map_or(Sender::Coordinator, |host| Sender::Host(host.clone()))
        },
    );
    let heard = here
        .iter()
        .any(|&agent| scenario.hears_reference(agent - 1));
    let (time_scale, realtime) = (launch.time_scale, launch.realtime());
    FleetLink::start(
        session.clone(),
        &launch.fleet,
        &options.name,
        bridged(
            routes,
            scenario,
            time_scale,
            launch.phase_groups,
            realtime,
            heard,
        ),
        link_period(scenario, time_scale, realtime),
        link_priority(launch.fifo_priority),
    )
    .map_err(|e| e.to_string())
}

/// Start process `incarnation` of each of `agents` in `flight`, ending an older process of the
/// same agent first (one the coordinator gave up waiting for); their process ids.
fn start_agents(
    flight: &mut Flight,
    agents: &[usize],
    incarnation: u32,
) -> Result<Vec<(usize, u32)>, String> {
    let mut pids = Vec::new();
    for &agent_id in agents {
        if agent_id < 1 || agent_id > flight.scenario.agent_count() {
            return Err(format!(
                "agent {agent_id} is not in the fleet (agents 1 to {})",
                flight.scenario.agent_count()
            ));
        }
        let mut older_processes = false;
        for older in flight.agents.iter_mut().filter(|a| a.agent_id == agent_id) {
            older_processes = true;
            if let Some(child) = older.child.take() {
                let status = end_child(child);
                flight
                    .exits
                    .push((agent_id, format!("{status} (superseded by its restart)")));
            }
        }
        flight.agents.retain(|a| a.agent_id != agent_id);
        if older_processes {
            // Their nodes and ports are stale now (agents do not clean them): remove them
            // before the successor opens its own.
            transport::clean_stale_resources();
        }
        let services = flight
            .services
            .as_ref()
            .ok_or_else(|| "the fleet's services are closed".to_string())?;
        let watch = HangWatch::new(
            &services.states[agent_id - 1],
            names::agent_state(&flight.fleet, agent_id),
        )?;
        let child = spawn_agent(
            &flight.scenario,
            &flight.run,
            &flight.timing_dir,
            agent_id,
            incarnation,
        )
        .map_err(|error| format!("cannot start agent {agent_id}: {error}"))?;
        pids.push((agent_id, child.id()));
        flight.agents.push(HostAgent {
            agent_id,
            incarnation,
            child: Some(child),
            watch,
        });
    }
    Ok(pids)
}

/// Whether every agent of `flight` ended and its coordinator is gone too (looked for at most
/// once a second: the look waits for an answer).
fn coordinator_gone(session: &session::Session, flight: &mut Flight) -> bool {
    if flight.agents.iter().any(|a| a.child.is_some()) {
        flight.coordinator_checked = None;
        return false;
    }
    if flight
        .coordinator_checked
        .is_some_and(|at| at.elapsed() < Duration::from_secs(1))
    {
        return false;
    }
    flight.coordinator_checked = Some(Instant::now());
    !control::coordinator_alive(session, &flight.fleet, Duration::from_millis(500))
}

fn hold_services(
    node: &iceoryx2::node::Node<Ipc>,
    fleet: &str,
    scenario: &Scenario,
) -> Result<HeldServices, transport::TransportError> {
    let services = FleetServices {
        node,
        fleet,
        sizing: FleetSizing::from_scenario(scenario),
    };
    let states = (1..=scenario.agent_count())
        .map(|id| services.agent_state(id))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(HeldServices {
        states,
        records: services.records()?,
        _reference: services.reference()?,
        _links: services.links()?,
        _commands: services.commands()?,
        _info: services.info()?,
    })
}

/// Reap the agents that ended; each of them, for the coordinator.
fn reap_exited(flight: &mut Flight) -> Vec<AgentExit> {
    let mut ended = Vec::new();
    for agent in &mut flight.agents {
        if let Some(child) = &mut agent.child {
            if let Ok(Some(status)) = child.try_wait() {
                flight.exits.push((agent.agent_id, status.to_string()));
                ended.push(AgentExit {
                    fleet: flight.fleet.clone(),
                    agent: agent.agent_id,
                    incarnation: agent.incarnation,
                    status: status.to_string(),
                    hung: agent.watch.hung.clone(),
                });
                agent.child = None;
            }
        }
    }
    ended
}

/// End `child` (SIGTERM, and SIGKILL after 2 s) and reap it; how it ended.
fn end_child(mut child: Child) -> String {
    // SAFETY: kill(2) on our own child, not yet reaped. SIGCONT wakes a stopped one.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
        libc::kill(child.id() as libc::pid_t, libc::SIGCONT);
    }
    let grace = Instant::now() + Duration::from_secs(2);
    while Instant::now() < grace && matches!(child.try_wait(), Ok(None)) {
        std::thread::sleep(Duration::from_millis(10));
    }
    let _ = child.kill();
    child
        .wait()
        .map_or_else(|e| e.to_string(), |s| s.to_string())
}

/// Stop the flight: give the agents (told to stop by the coordinator) a moment to exit, end
/// the rest, reap all, and gather their files.
fn land(mut flight: Flight) -> HostReply {
    let deadline = Instant::now() + Duration::from_secs(5);
    while Instant::now() < deadline && flight.agents.iter().any(|a| a.child.is_some()) {
        reap_exited(&mut flight);
        std::thread::sleep(Duration::from_millis(10));
    }
    for agent in &mut flight.agents {
        if let Some(child) = agent.child.take() {
            let status = end_child(child);
            flight
                .exits
                .push((agent.agent_id, format!("{status} (ended by the host)")));
        }
    }
    if let Some(probe) = flight.probe.take() {
        probe.finish();
    }
    // The agents' last records cross before the link goes.
    std::thread::sleep(Duration::from_millis(200));
    flight.link.take();
    flight.services.take();
    let files = std::fs::read_dir(&flight.timing_dir)
        .map(|entries| {
            entries
                .filter_map(Result::ok)
                .filter_map(|entry| {
                    let name = entry.file_name().to_string_lossy().into_owned();
                    let bytes = std::fs::read(entry.path()).ok()?;
                    Some(HostFile { name, bytes })
                })
                .collect()
        })
        .unwrap_or_default();
    HostReply::Stopped {
        exits: std::mem::take(&mut flight.exits),
        files,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_landed_flights_stop_asked_again_gets_the_same_answer() {
        let reply = HostReply::Stopped {
            exits: vec![(4, "exit status: 0".to_string())],
            files: vec![HostFile {
                name: "agent-4.timing".to_string(),
                bytes: vec![1, 2, 3],
            }],
        };
        let landed = Some(Landed {
            fleet: "case2".to_string(),
            flight_key: "key-1".to_string(),
            reply: reply.clone(),
        });
        let stop = |fleet: &str, flight_key: &str| HostRequest::Stop {
            fleet: fleet.to_string(),
            flight_key: flight_key.to_string(),
        };
        assert_eq!(
            landed_again(&landed, &None, &stop("case2", "key-1")),
            Some(reply)
        );
        // Another flight's key, another fleet, another request: not this answer.
        assert_eq!(landed_again(&landed, &None, &stop("case2", "key-2")), None);
        assert_eq!(landed_again(&landed, &None, &stop("other", "key-1")), None);
        assert_eq!(landed_again(&landed, &None, &HostRequest::Hello), None);
        assert_eq!(landed_again(&None, &None, &stop("case2", "key-1")), None);
    }
}
