//! The coordinator's side of a fleet across hosts: reach every host, open the link, have each
//! host start its agents, hear of the agents and host processes that end, have a host start
//! an agent's next process (the restart policy is the coordinator's, as on one host), and at
//! the end stop them and bring their timing files home.

use ipc_types::names::FleetName;
use std::path::Path;
use std::time::{Duration, Instant};

use crosshost::control::{
    self, CoordinatorToken, HostChange, HostReply, HostRequest, HostWatch, InjectedSignal,
    LaunchRequest, PendingAnswer,
};
use crosshost::keys::{Member, MemberKeys};
use crosshost::link::FleetLink;
use crosshost::session::{self, Endpoints, Security};
use crosshost::states::{Sender, StateRoutes};
use launch::supervise::InjectionKind;
use scenario::hosts::{Host, HostsPlan};
use scenario::Scenario;

use super::error::HostsError;
use super::events::{HostEvent, RowsAnswer};
use super::link_timing::{bridged, link_period, link_priority};
use super::log_mirror::{LogMirror, MirrorPlan};
use launch::RunOptions;

/// How long a host has to answer a request once it is reached.
const ANSWER_TIMEOUT: Duration = Duration::from_secs(10);
/// How long a host has to send the record rows asked of it.
const ROWS_TIMEOUT: Duration = Duration::from_secs(2);
/// How long a host has to stop its agents and send their files.
const STOP_TIMEOUT: Duration = Duration::from_secs(15);

/// The hosts of a running fleet and the link to them.
pub struct RemoteFleet {
    session: session::Session,
    link: Option<FleetLink>,
    hosts: Vec<Host>,
    fleet: FleetName,
    /// This flight's secret, sent with every launch, stop and question for rows.
    flight_key: String,
    watch: HostWatch,
    /// Hosts whose process went during the run and is not back.
    gone: Vec<String>,
    /// Each host's launch, the template of its agents' restarts.
    launches: Vec<LaunchRequest>,
    /// Restarts asked of a host, not answered yet: agent, incarnation, answer.
    starting: Vec<((usize, u32), PendingAnswer)>,
    /// Injected faults asked of a host, not answered yet: agent, fault, answer.
    signalling: Vec<((usize, InjectionKind), PendingAnswer)>,
    /// Record rows asked of the hosts, not all answered yet, and what the answered ones sent.
    rows_asked: Vec<PendingAnswer>,
    rows_answer: RowsAnswer,
    /// The hosts' agents' interval logs copied here while they fly.
    log_mirror: Option<LogMirror>,
    _coordinator: CoordinatorToken,
}

fn host_error(host: &Host, message: impl Into<String>) -> HostsError {
    HostsError::Host {
        host: host.name.clone(),
        endpoint: host.endpoint.clone(),
        message: message.into(),
    }
}

impl RemoteFleet {
    /// Reach every host of `plan` within the start-up timeout (refusing to start, naming the
    /// host, when one does not answer or is busy), open the link, have each host start its
    /// agents, and copy their interval logs into `timing_dir` as they fly. The fleet's
    /// services must exist here already (the link exports what it finds).
    pub fn launch(
        plan: &HostsPlan,
        scenario: &Scenario,
        options: &RunOptions,
        timing_dir: &Path,
    ) -> Result<RemoteFleet, HostsError> {
        let security = security_of(plan, &options.fleet).map_err(this_host)?;
        let endpoints = Endpoints {
            listen: plan.listen.clone(),
            connect: plan.hosts.iter().map(|h| h.endpoint.clone()).collect(),
            router: true,
            security,
        };
        let session = session::open(&endpoints).map_err(|error| HostsError::Host {
            host: "this host".to_string(),
            endpoint: plan.listen.join(", "),
            message: error.to_string(),
        })?;
        let watch = HostWatch::declare(&session).map_err(|e| this_host(e.to_string()))?;
        let coordinator = control::declare_coordinator(&session, &options.fleet)
            .map_err(|e| this_host(e.to_string()))?;
        for host in &plan.hosts {
            reach(&session, host, options.startup_timeout)?;
        }
        let here = (1..=scenario.agent_count())
            .filter(|&agent| plan.host_of(agent).is_none())
            .collect();
        let routes = StateRoutes::new(Sender::Coordinator, scenario, &here, |agent| {
            plan.host_of(agent)
                .map_or(Sender::Coordinator, |host| Sender::Host(host.name.clone()))
        });
        let realtime = options.mode == ipc_types::RunMode::Realtime;
        let link = FleetLink::start(
            session.clone(),
            &options.fleet,
            "coordinator",
            bridged(
                routes,
                scenario,
                options.time_scale,
                Some(options.phase_groups),
                realtime,
                true,
            ),
            link_period(scenario, options.time_scale, realtime),
            link_priority(options.realtime.fifo_priority),
        )
        .map_err(|error| this_host(error.to_string()))?;
        let flight_key = control::new_flight_key().map_err(|error| {
            this_host(format!(
                "cannot make the flight's key from /dev/urandom: {error}"
            ))
        })?;
        let launches = launch_requests(plan, scenario, options, &flight_key)?;
        let mut remote = RemoteFleet {
            session,
            link: Some(link),
            hosts: plan.hosts.clone(),
            fleet: options.fleet.clone(),
            flight_key,
            watch,
            gone: Vec::new(),
            launches,
            starting: Vec::new(),
            signalling: Vec::new(),
            rows_asked: Vec::new(),
            rows_answer: RowsAnswer::empty(),
            log_mirror: None,
            _coordinator: coordinator,
        };
        if let Err(error) = remote.start_hosts() {
            remote.stop_quietly();
            return Err(error);
        }
        let plan = MirrorPlan {
            session: remote.session.clone(),
            hosts: remote.hosts.iter().map(|h| h.name.clone()).collect(),
            fleet: remote.fleet.to_string(),
            flight_key: remote.flight_key.clone(),
            timing_dir: timing_dir.to_path_buf(),
        };
        match LogMirror::start(plan) {
            Ok(mirror) => remote.log_mirror = Some(mirror),
            Err(error) => {
                remote.stop_quietly();
                return Err(this_host(format!(
                    "cannot start the thread that copies the hosts' interval logs: {error}"
                )));
            }
        }
        Ok(remote)
    }

    /// Has each host start its agents, in the order of the hosts file.
    fn start_hosts(&self) -> Result<(), HostsError> {
        for (host, launch) in self.hosts.iter().zip(&self.launches) {
            let request = HostRequest::Launch(launch.clone());
            match control::ask(&self.session, &host.name, &request, ANSWER_TIMEOUT) {
                Ok(HostReply::Launched { .. }) => {}
                Ok(HostReply::Refused { reason }) => {
                    return Err(host_error(
                        host,
                        format!("refused to start agents: {reason}"),
                    ));
                }
                Ok(other) => {
                    return Err(host_error(host, format!("answered {other:?} to a launch")));
                }
                Err(error) => return Err(host_error(host, error.to_string())),
            }
        }
        Ok(())
    }

    /// The host agent `agent_id` flies on (`None`: this one).
    pub fn host_of(&self, agent_id: usize) -> Option<&str> {
        self.hosts
            .iter()
            .find(|h| h.agents.contains(&agent_id))
            .map(|h| h.name.as_str())
    }

    /// Whether agent `agent_id`'s host process is there (not gone, or back).
    pub fn host_present(&self, agent_id: usize) -> bool {
        self.host_of(agent_id)
            .is_some_and(|host| !self.gone.iter().any(|g| g == host))
    }

    /// What the hosts said or did since the last call: host processes gone or back, agents
    /// that ended there, restarts started or refused.
    pub fn events(&mut self) -> Vec<HostEvent> {
        let mut events = Vec::new();
        for change in self.watch.changes() {
            match change {
                HostChange::Gone(name) => {
                    let Some(host) = self.hosts.iter().find(|h| h.name == name) else {
                        continue;
                    };
                    if !self.gone.contains(&name) {
                        self.gone.push(name.clone());
                        events.push(HostEvent::Gone {
                            agents: host.agents.clone(),
                            host: name,
                        });
                    }
                }
                HostChange::Up(name) => {
                    if self.gone.contains(&name) {
                        self.gone.retain(|g| *g != name);
                        events.push(HostEvent::Back { host: name });
                    }
                }
                HostChange::AgentExited { host, exit } => {
                    let ours =
                        exit.fleet == self.fleet && self.host_of(exit.agent) == Some(host.as_str());
                    if ours {
                        events.push(HostEvent::AgentExited {
                            agent_id: exit.agent,
                            incarnation: exit.incarnation,
                            status: format!("{} (on host `{host}`)", exit.status),
                            hung: exit.hung.map(|why| format!("{why} (on host `{host}`)")),
                        });
                    }
                }
            }
        }
        for ((agent_id, incarnation), answer) in answered(&mut self.starting) {
            events.push(match answer {
                Ok(HostReply::Launched { pids }) => HostEvent::Started {
                    agent_id,
                    incarnation,
                    pid: pids.iter().find(|(id, _)| *id == agent_id).map(|p| p.1),
                },
                Ok(HostReply::Refused { reason }) => HostEvent::StartFailed {
                    agent_id,
                    incarnation,
                    reason,
                },
                Ok(other) => HostEvent::StartFailed {
                    agent_id,
                    incarnation,
                    reason: format!("answered {other:?} to a launch"),
                },
                Err(error) => HostEvent::StartFailed {
                    agent_id,
                    incarnation,
                    reason: error.to_string(),
                },
            });
        }
        self.signal_answers(&mut events);
        events
    }

    /// The answers to the injected faults asked of the hosts, as they come.
    fn signal_answers(&mut self, events: &mut Vec<HostEvent>) {
        for ((agent_id, kind), answer) in answered(&mut self.signalling) {
            let host = self.host_of(agent_id).unwrap_or("?").to_string();
            events.push(match answer {
                Ok(HostReply::Signalled) => HostEvent::Signalled {
                    agent_id,
                    kind,
                    host,
                },
                Ok(HostReply::Refused { reason }) => HostEvent::SignalFailed {
                    agent_id,
                    kind,
                    reason: format!("host `{host}` refused: {reason}"),
                },
                Ok(other) => HostEvent::SignalFailed {
                    agent_id,
                    kind,
                    reason: format!("host `{host}` answered {other:?} to a signal"),
                },
                Err(error) => HostEvent::SignalFailed {
                    agent_id,
                    kind,
                    reason: error.to_string(),
                },
            });
        }
    }

    /// Ask agent `agent_id`'s host to cause fault `kind` to its process `incarnation`
    /// (`--inject`: SIGKILL or SIGSTOP); the answer comes with [`RemoteFleet::events`].
    pub fn inject(
        &mut self,
        agent_id: usize,
        incarnation: u32,
        kind: InjectionKind,
    ) -> Result<(), HostsError> {
        let signal = match kind {
            InjectionKind::KillAgent | InjectionKind::KillLeader => InjectedSignal::Kill,
            InjectionKind::HangAgent => InjectedSignal::Stop,
        };
        let host = &self.hosts[self.host_index(agent_id)?];
        let request = HostRequest::Signal {
            fleet: self.fleet.to_string(),
            flight_key: self.flight_key.clone(),
            agent: agent_id,
            incarnation,
            signal,
        };
        let answer = control::ask_later(&self.session, &host.name, &request, ANSWER_TIMEOUT)
            .map_err(|error| host_error(host, error.to_string()))?;
        self.signalling.push(((agent_id, kind), answer));
        Ok(())
    }

    /// Which of the hosts agent `agent_id` flies on, or the error that it flies on none.
    fn host_index(&self, agent_id: usize) -> Result<usize, HostsError> {
        self.hosts
            .iter()
            .position(|h| h.agents.contains(&agent_id))
            .ok_or_else(|| HostsError::Host {
                host: "?".to_string(),
                endpoint: String::new(),
                message: format!("agent {agent_id} flies on no host"),
            })
    }

    /// Ask agent `agent_id`'s host to start its process `incarnation` (a restart that rejoins);
    /// the answer comes with [`RemoteFleet::events`].
    pub fn start_agent(&mut self, agent_id: usize, incarnation: u32) -> Result<(), HostsError> {
        let index = self.host_index(agent_id)?;
        let request = HostRequest::Launch(LaunchRequest {
            agents: vec![agent_id],
            incarnation,
            ..self.launches[index].clone()
        });
        let host = &self.hosts[index];
        let answer = control::ask_later(&self.session, &host.name, &request, ANSWER_TIMEOUT)
            .map_err(|error| host_error(host, error.to_string()))?;
        self.starting.push(((agent_id, incarnation), answer));
        Ok(())
    }

    /// Ask every host that is there for the record rows its agents published for ticks
    /// `from_tick..=to_tick`; the answer is [`RemoteFleet::take_rows`]. Nothing is asked while
    /// an earlier question is out.
    pub fn ask_rows(&mut self, from_tick: u64, to_tick: u64) {
        if !self.rows_asked.is_empty() {
            return;
        }
        let request = HostRequest::Rows {
            fleet: self.fleet.to_string(),
            flight_key: self.flight_key.clone(),
            from_tick,
            to_tick,
        };
        self.rows_answer = RowsAnswer::empty();
        for host in self.hosts.iter().filter(|h| !self.gone.contains(&h.name)) {
            match control::ask_later(&self.session, &host.name, &request, ROWS_TIMEOUT) {
                Ok(pending) => self.rows_asked.push(pending),
                Err(_) => self.rows_answer.answered_all = false,
            }
        }
    }

    /// Whether a question for record rows is out.
    pub fn rows_waiting(&self) -> bool {
        !self.rows_asked.is_empty()
    }

    /// What the hosts answered to [`RemoteFleet::ask_rows`], once every one did or could not.
    pub fn take_rows(&mut self) -> Option<RowsAnswer> {
        if self.rows_asked.is_empty() {
            return None;
        }
        let answer = &mut self.rows_answer;
        self.rows_asked.retain(|pending| {
            let Some(reply) = pending.poll() else {
                return true;
            };
            match reply {
                Ok(HostReply::Rows { states }) => match control::decode_states(&states) {
                    Some(states) => answer.states.extend(states),
                    None => answer.answered_all = false,
                },
                // A host that flies nothing of the fleet (back after it died) kept nothing.
                Ok(HostReply::Refused { .. }) => {}
                Ok(_) | Err(_) => answer.answered_all = false,
            }
            false
        });
        if !self.rows_asked.is_empty() {
            return None;
        }
        Some(std::mem::replace(
            &mut self.rows_answer,
            RowsAnswer::empty(),
        ))
    }

    /// Stop every host's agents and write the files they left into `timing_dir`. Returns one
    /// line per host that could not do it (the run's records are kept either way).
    pub fn stop(mut self, timing_dir: &Path) -> Vec<String> {
        // Before the whole files come: nothing copies over them after.
        self.log_mirror.take();
        let mut problems: Vec<String> = self
            .gone
            .iter()
            .map(|host| {
                format!("host `{host}` was gone at the end: its agents' timing files are lost")
            })
            .collect();
        for (host, answer) in self.ask_stop(STOP_TIMEOUT) {
            // An answer lost on the way is asked for once more: the host keeps it.
            let answer = match answer {
                Err(control::AskError::NoAnswer { .. }) => self.ask_stop_again(&host),
                answer => answer,
            };
            match answer {
                Ok(HostReply::Stopped { files, .. }) => {
                    for file in files {
                        // A name with a path in it is not one of ours.
                        if file.name.contains('/') || file.name.starts_with('.') {
                            continue;
                        }
                        if let Err(error) = std::fs::write(timing_dir.join(&file.name), &file.bytes)
                        {
                            problems.push(format!(
                                "host `{host}`: cannot write {}: {error}",
                                file.name
                            ));
                        }
                    }
                }
                Ok(other) => problems.push(format!("host `{host}` answered {other:?} to stop")),
                Err(error) => problems.push(error.to_string()),
            }
        }
        // What the hosts' agents published last is on its way over the link.
        std::thread::sleep(Duration::from_millis(300));
        self.link.take();
        problems
    }

    /// Ask every host still there to stop the fleet, waiting up to `timeout` for each; each
    /// host's answer.
    fn ask_stop(&self, timeout: Duration) -> Vec<(String, Result<HostReply, control::AskError>)> {
        let request = self.stop_request();
        self.hosts
            .iter()
            .filter(|host| !self.gone.contains(&host.name))
            .map(|host| {
                let answer = control::ask(&self.session, &host.name, &request, timeout);
                (host.name.clone(), answer)
            })
            .collect()
    }

    /// Ask `host` once more for its answer to Stop.
    fn ask_stop_again(&self, host: &str) -> Result<HostReply, control::AskError> {
        control::ask(&self.session, host, &self.stop_request(), STOP_TIMEOUT)
    }

    /// Stop this fleet's flight.
    fn stop_request(&self) -> HostRequest {
        HostRequest::Stop {
            fleet: self.fleet.to_string(),
            flight_key: self.flight_key.clone(),
        }
    }

    /// Stop the hosts' agents of a run that failed on its way, answers unread.
    fn stop_quietly(&mut self) {
        self.log_mirror.take();
        self.ask_stop(Duration::from_secs(2));
        self.link.take();
    }
}

impl Drop for RemoteFleet {
    /// A run that failed on its way (an agent that never came up, say) still stops the other
    /// hosts' agents.
    fn drop(&mut self) {
        if self.link.is_some() {
            self.stop_quietly();
        }
    }
}

/// An error of this host, the coordinator's, rather than of one it asks.
/// The answers among `pending` that came, or can no longer come, each with what it was asked
/// for; taken out of `pending`, the rest left waiting.
fn answered<K>(
    pending: &mut Vec<(K, PendingAnswer)>,
) -> Vec<(K, Result<HostReply, control::AskError>)> {
    let mut answers = Vec::new();
    let mut index = 0;
    while index < pending.len() {
        match pending[index].1.poll() {
            Some(answer) => answers.push((pending.swap_remove(index).0, answer)),
            None => index += 1,
        }
    }
    answers
}

fn this_host(message: String) -> HostsError {
    HostsError::Host {
        host: "this host".to_string(),
        endpoint: String::new(),
        message,
    }
}

/// What each host of `plan` is asked to fly: its agents of `scenario`, under `options`.
fn launch_requests(
    plan: &HostsPlan,
    scenario: &Scenario,
    options: &RunOptions,
    flight_key: &str,
) -> Result<Vec<LaunchRequest>, HostsError> {
    let scenario_toml = std::fs::read_to_string(&scenario.source).map_err(|source| {
        this_host(format!(
            "cannot read {}: {source}",
            scenario.source.display()
        ))
    })?;
    let scenario_file_name = scenario
        .source
        .file_name()
        .map_or("scenario.toml".into(), |n| n.to_string_lossy().into_owned());
    let launches = plan
        .hosts
        .iter()
        .map(|host| LaunchRequest {
            fleet: options.fleet.to_string(),
            scenario_file_name: scenario_file_name.clone(),
            scenario_toml: scenario_toml.clone(),
            agents: host.agents.clone(),
            agents_elsewhere: (1..=scenario.agent_count())
                .filter(|id| !host.agents.contains(id))
                .collect(),
            agent_hosts: plan
                .hosts
                .iter()
                .filter(|other| other.name != host.name)
                .flat_map(|other| {
                    other
                        .agents
                        .iter()
                        .map(|&agent| (agent, other.name.clone()))
                })
                .collect(),
            report_interval_s: options.report_interval.as_secs_f64(),
            time_scale: options.time_scale,
            phase_groups: Some(options.phase_groups),
            cores: host.cores.clone(),
            fifo_priority: options.realtime.fifo_priority,
            lock_memory: options.realtime.lock_memory,
            incarnation: 0,
            hang_timeout_s: (options.mode == ipc_types::RunMode::Realtime)
                .then_some(options.hang_timeout.as_secs_f64()),
            flight_key: flight_key.to_string(),
            probe: options.host_probes,
        })
        .collect();
    Ok(launches)
}

/// Wait until `host` answers Hello, free.
/// How the coordinator's session keeps strangers out: with the hosts file's keys, mutual TLS
/// and the access rules that let each host in under its own name; without, plain TCP.
fn security_of(plan: &HostsPlan, fleet: &str) -> Result<Security, String> {
    let Some(dir) = &plan.keys else {
        return Ok(Security::Insecure);
    };
    let keys = MemberKeys::find(dir, Member::Coordinator)
        .map_err(|error| format!("{}: keys: {error}", plan.source.display()))?;
    let hosts: Vec<crosshost::access::HostAgents> = plan
        .hosts
        .iter()
        .map(|h| crosshost::access::HostAgents {
            name: h.name.clone(),
            agents: h.agents.clone(),
        })
        .collect();
    let access =
        crosshost::access::coordinator_rules(fleet, &hosts).map_err(|error| error.to_string())?;
    Ok(Security::MutualTls { keys, access })
}

fn reach(session: &session::Session, host: &Host, timeout: Duration) -> Result<(), HostsError> {
    let deadline = Instant::now() + timeout;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let ask = left
            .min(Duration::from_secs(1))
            .max(Duration::from_millis(100));
        match control::ask(session, &host.name, &HostRequest::Hello, ask) {
            Ok(HostReply::Here {
                busy_with: Some(fleet),
                ..
            }) => {
                return Err(host_error(
                    host,
                    format!(
                    "is flying fleet `{fleet}`: stop it first, or start another `coordinator host`"
                ),
                ))
            }
            Ok(HostReply::Here { .. }) => return Ok(()),
            Ok(other) => return Err(host_error(host, format!("answered {other:?} to hello"))),
            Err(_) if Instant::now() < deadline => {}
            Err(_) => {
                // Zenoh retries a refused handshake for ever and tells only its log
                // (eclipse-zenoh/zenoh#2720): say what a refusal looks like from here.
                let keys_hint = if host.endpoint.starts_with("quic/") {
                    format!(
                        " With the fleet's keys a host is answered only when its `--keys` directory holds this fleet's ca.pem and its own host-{}.pem and .key; a certificate of another CA or name is refused in the handshake, which only Zenoh's log shows (RUST_LOG=zenoh=debug).",
                        host.name
                    )
                } else {
                    String::new()
                };
                return Err(host_error(
                    host,
                    format!(
                        "did not answer within {:.0} s: is `coordinator host --name {} --listen {}` running there, and can this machine reach it?{keys_hint}",
                        timeout.as_secs_f64(),
                        host.name,
                        host.endpoint
                    ),
                ));
            }
        }
    }
}
