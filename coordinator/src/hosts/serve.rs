//! `coordinator host`: the process on every host but the coordinator's. It answers the
//! coordinator's requests, and for the fleet it is asked to fly it creates the fleet's services
//! in this host's iceoryx2 domain, opens the link, starts the agents it was given, and at the
//! end stops and reaps them and sends their timing files back.
//!
//! One fleet at a time. The agents' own silence timeout ends them if the coordinator vanishes;
//! the host then forgets the fleet and waits for the next.

use std::path::{Path, PathBuf};
use std::process::Child;
use std::time::{Duration, Instant};

use crosshost::control::{self, HostFile, HostReply, HostRequest, HostServer, LaunchRequest};
use crosshost::link::FleetLink;
use crosshost::session::{self, Endpoints};
use ipc_types::{names, AgentStateMsg, CommandMsg, FleetInfoMsg, LinkMaskMsg, ReferenceMsg};
use runtime::rt;
use runtime::transport::{self, FleetServices, FleetSizing, Ipc, Service};
use scenario::Scenario;

use crate::fleet::{spawn_agent, RunOptions};

/// How `coordinator host` runs.
#[derive(Debug, Clone)]
pub struct HostOptions {
    pub name: String,
    pub listen: Vec<String>,
    pub agent_binary: PathBuf,
    /// Where each fleet's copy of its scenario and its agents' files go.
    pub work_dir: PathBuf,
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
}

/// The fleet's services, held open here so that they exist with the fleet's own limits before
/// the link could mirror them with iceoryx2's defaults (too small for a fleet).
struct HeldServices {
    _states: Vec<Service<AgentStateMsg>>,
    _records: Service<AgentStateMsg>,
    _reference: Service<ReferenceMsg>,
    _links: Service<LinkMaskMsg>,
    _commands: Service<CommandMsg>,
    _info: Service<FleetInfoMsg>,
}

/// The fleet this host flies now.
struct Flight {
    fleet: String,
    timing_dir: PathBuf,
    agents: Vec<(usize, Option<Child>)>,
    exits: Vec<(usize, String)>,
    // Dropped in this order: the link before the services it bridges, the node last.
    link: Option<FleetLink>,
    services: Option<HeldServices>,
    _node: iceoryx2::node::Node<Ipc>,
}

/// Serve until SIGINT or SIGTERM.
pub fn serve(options: &HostOptions) -> Result<(), HostError> {
    if !options.agent_binary.is_file() {
        return Err(HostError::NoAgentBinary(options.agent_binary.clone()));
    }
    rt::install_termination_handler();
    transport::clean_stale_resources();
    let session = session::open(&Endpoints {
        listen: options.listen.clone(),
        connect: Vec::new(),
        router: false,
    })?;
    let server = HostServer::declare(&session, &options.name)?;
    eprintln!(
        "host `{}`: listening on {} (iceoryx2 domain {})",
        options.name,
        options.listen.join(", "),
        transport::domain().unwrap_or_else(|| "default".to_string())
    );
    let mut flight: Option<Flight> = None;
    while !rt::termination_requested() {
        if let Some(current) = &mut flight {
            reap_exited(current);
            if current.agents.iter().all(|(_, child)| child.is_none()) && current.link.is_some() {
                eprintln!(
                    "host `{}`: every agent of fleet `{}` ended without a stop; forgetting it",
                    options.name, current.fleet
                );
                flight = None;
                transport::clean_stale_resources();
            }
        }
        let Some((query, request)) = server.next(Duration::from_millis(100)) else {
            continue;
        };
        let reply = match request {
            HostRequest::Hello => HostReply::Here {
                domain: transport::domain(),
                busy_with: flight.as_ref().map(|f| f.fleet.clone()),
            },
            HostRequest::Launch(launch) => match &flight {
                Some(current) => HostReply::Refused {
                    reason: format!("already flying fleet `{}`", current.fleet),
                },
                None => match launch_fleet(&session, options, &launch) {
                    Ok(started) => {
                        let pids = started
                            .agents
                            .iter()
                            .filter_map(|(id, child)| Some((*id, child.as_ref()?.id())))
                            .collect();
                        eprintln!(
                            "host `{}`: flying agents {:?} of fleet `{}`",
                            options.name, launch.agents, launch.fleet
                        );
                        flight = Some(started);
                        HostReply::Launched { pids }
                    }
                    Err(reason) => HostReply::Refused { reason },
                },
            },
            HostRequest::Stop { fleet } => match flight.take() {
                Some(current) if current.fleet == fleet => {
                    let reply = land(current);
                    transport::clean_stale_resources();
                    eprintln!("host `{}`: fleet `{fleet}` stopped", options.name);
                    reply
                }
                other => {
                    flight = other;
                    HostReply::Stopped {
                        exits: Vec::new(),
                        files: Vec::new(),
                    }
                }
            },
        };
        control::answer(&query, &reply);
    }
    if let Some(current) = flight.take() {
        land(current);
    }
    transport::clean_stale_resources();
    Ok(())
}

fn launch_fleet(
    session: &session::Session,
    options: &HostOptions,
    launch: &LaunchRequest,
) -> Result<Flight, String> {
    if !names::is_valid_fleet_name(&launch.fleet) {
        return Err(format!("`{}` is not a valid fleet name", launch.fleet));
    }
    let file_name = Path::new(&launch.scenario_file_name)
        .file_name()
        .ok_or_else(|| format!("`{}` is not a file name", launch.scenario_file_name))?;
    let fleet_dir = options.work_dir.join(&launch.fleet);
    let timing_dir = fleet_dir.join("timing");
    // A fleet of the same name flown before left its files: they are not this run's.
    let _ = std::fs::remove_dir_all(&fleet_dir);
    std::fs::create_dir_all(&timing_dir)
        .map_err(|e| format!("cannot create {}: {e}", timing_dir.display()))?;
    let scenario_path = fleet_dir.join(file_name);
    std::fs::write(&scenario_path, &launch.scenario_toml)
        .map_err(|e| format!("cannot write {}: {e}", scenario_path.display()))?;
    let scenario = Scenario::from_toml(&scenario_path, &launch.scenario_toml)
        .map_err(|e| format!("this host's build refuses the scenario: {e}"))?;
    for &agent in &launch.agents {
        if agent < 1 || agent > scenario.agent_count() {
            return Err(format!(
                "agent {agent} is not in the fleet (agents 1 to {})",
                scenario.agent_count()
            ));
        }
    }
    let node = transport::create_node(&names::host_node(&launch.fleet, &options.name))
        .map_err(|e| e.to_string())?;
    let services = hold_services(&node, &launch.fleet, &scenario).map_err(|e| e.to_string())?;
    let link = FleetLink::start(
        session.clone(),
        &launch.fleet,
        &options.name,
        super::link_period(&scenario, launch.time_scale),
        super::link_priority(launch.fifo_priority),
    )
    .map_err(|e| e.to_string())?;
    let mut run = RunOptions::new(
        &launch.fleet,
        ipc_types::RunMode::Realtime,
        options.agent_binary.clone(),
    );
    run.cores = launch.cores.clone();
    run.agents_elsewhere = launch.agents_elsewhere.clone();
    run.realtime.fifo_priority = launch.fifo_priority;
    run.realtime.lock_memory = launch.lock_memory;
    run.report_interval = Duration::from_secs_f64(launch.report_interval_s.max(1e-3));
    let mut flight = Flight {
        fleet: launch.fleet.clone(),
        timing_dir: timing_dir.clone(),
        agents: Vec::new(),
        exits: Vec::new(),
        link: Some(link),
        services: Some(services),
        _node: node,
    };
    for &agent in &launch.agents {
        match spawn_agent(&scenario, &run, &timing_dir, agent, 0) {
            Ok(child) => flight.agents.push((agent, Some(child))),
            Err(error) => {
                land(flight);
                return Err(format!("cannot start agent {agent}: {error}"));
            }
        }
    }
    Ok(flight)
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
        _states: states,
        _records: services.records()?,
        _reference: services.reference()?,
        _links: services.links()?,
        _commands: services.commands()?,
        _info: services.info()?,
    })
}

fn reap_exited(flight: &mut Flight) {
    for (agent, slot) in &mut flight.agents {
        if let Some(child) = slot {
            if let Ok(Some(status)) = child.try_wait() {
                flight.exits.push((*agent, status.to_string()));
                *slot = None;
            }
        }
    }
}

/// Stop the flight: give the agents (told to stop by the coordinator) a moment to exit, end
/// the rest, reap all, and gather their files.
fn land(mut flight: Flight) -> HostReply {
    let deadline = Instant::now() + Duration::from_secs(5);
    while Instant::now() < deadline && flight.agents.iter().any(|(_, c)| c.is_some()) {
        reap_exited(&mut flight);
        std::thread::sleep(Duration::from_millis(10));
    }
    for (agent, slot) in &mut flight.agents {
        if let Some(mut child) = slot.take() {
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
            let status = child
                .wait()
                .map_or_else(|e| e.to_string(), |s| s.to_string());
            flight
                .exits
                .push((*agent, format!("{status} (ended by the host)")));
        }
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
