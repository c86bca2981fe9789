//! `coordinator status FLEET`: a live per-agent table of a running fleet, read from the fleet's
//! own iceoryx2 services (as one more subscriber) and from its agents' interval logs.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use control::plant::idx;
use control::topology::link_number;
use ipc_types::{names, AgentStateMsg, FleetInfoMsg, LinkMaskMsg};
use runtime::rt;
use runtime::transport::{self, FleetServices, FleetSizing, StateSubscribers, Sub, TransportError};
use scenario::{Scenario, ScenarioError};
use serde::Serialize;

use runtime::schedule::LoopSchedule;
use runtime::timing::IntervalLogFollower;

use records::timing_path;

/// Why a fleet's status could not be read.
#[derive(Debug, thiserror::Error)]
pub enum StatusError {
    #[error("fleet `{0}` is not running (see `coordinator list`)")]
    NotRunning(String),
    #[error("fleet `{fleet}` flies some agents here, this machine being its host `{host}`; its coordinator runs elsewhere: ask there")]
    CoordinatorElsewhere { fleet: String, host: String },
    #[error("fleet `{0}` says nothing about itself (its coordinator is older than this tool, or still starting)")]
    NoInfo(String),
    #[error("the scenario of fleet `{fleet}`: {source}")]
    Scenario {
        fleet: String,
        source: ScenarioError,
    },
    #[error("the hosts file of fleet `{fleet}`: {source}")]
    Hosts {
        fleet: String,
        source: ScenarioError,
    },
    #[error(transparent)]
    Transport(#[from] TransportError),
}

/// One agent's line of the table.
#[derive(Debug, Clone, Serialize)]
pub struct AgentStatus {
    pub id: usize,
    /// The host it flies on, as the fleet's hosts file names it; `None`: the coordinator's own.
    pub host: Option<String>,
    /// The tick of the newest state seen.
    pub tick: Option<u64>,
    pub position_m: Option<[f64; 3]>,
    pub attitude_deg: Option<[f64; 3]>,
    /// Links of this agent up / in the topology.
    pub links_up: usize,
    pub links_total: usize,
    /// The newest state's age (now - its send time).
    pub last_sample_age_ns: Option<u64>,
    /// p99 of |time between two states - the loop period| over the last seconds seen here.
    pub period_jitter_p99_ns: Option<u64>,
    /// Wake-up lateness p99 of the agent's newest interval (from its interval log).
    pub lateness_p99_ns: Option<u64>,
}

/// The whole table.
#[derive(Debug, Clone, Serialize)]
pub struct FleetStatusTable {
    pub fleet: String,
    pub coordinator_pid: u32,
    pub scenario: String,
    pub run_dir: String,
    /// The hosts file of a fleet across hosts (`run --hosts`); `None`: every agent flies on the
    /// coordinator's host.
    pub hosts_file: Option<String>,
    /// Simulated time since tick 0 (None while starting).
    pub sim_t_s: Option<f64>,
    pub duration_s: f64,
    pub agents: Vec<AgentStatus>,
}

/// How many state intervals per agent the jitter figure looks at.
const JITTER_WINDOW: usize = 2000;

/// A live view of one fleet.
pub struct StatusWatcher {
    fleet: String,
    info: FleetInfoMsg,
    scenario: Scenario,
    /// Agent 1's schedule (the period and the staleness rule are every agent's).
    schedule: LoopSchedule,
    states: StateSubscribers,
    links: Sub<LinkMaskMsg>,
    /// Each agent's host (`None`: the coordinator's).
    placement: Vec<Option<String>>,
    latest: Vec<Option<AgentStateMsg>>,
    intervals_ns: Vec<VecDeque<f64>>,
    mask: Box<LinkMaskMsg>,
    /// The pairs the mask's bits stand for.
    pairs: Vec<(usize, usize)>,
    logs: Vec<IntervalLogFollower>,
    /// Which process of each agent `logs` follows (0, then one per restart).
    incarnations: Vec<u32>,
    timing_dir: PathBuf,
    lateness_p99_ns: Vec<Option<u64>>,
    // Kept alive: the ports belong to it.
    _node: iceoryx2::prelude::Node<transport::Ipc>,
}

impl StatusWatcher {
    /// Attach to running fleet `fleet`.
    pub fn attach(fleet: &str) -> Result<StatusWatcher, StatusError> {
        if transport::live_node_pid(&names::coordinator_node(fleet)).is_none() {
            let served_here = transport::live_fleets()
                .into_iter()
                .find(|live| live.name == fleet)
                .and_then(|live| live.host);
            return Err(match served_here {
                Some(host) => StatusError::CoordinatorElsewhere {
                    fleet: fleet.to_string(),
                    host,
                },
                None => StatusError::NotRunning(fleet.to_string()),
            });
        }
        let node = transport::create_node(&names::status_node(fleet, std::process::id()))?;
        let info = read_info(&node, fleet)?;
        let scenario_path = FleetInfoMsg::path_text(&info.scenario_path).unwrap_or_default();
        let scenario = Scenario::load(&PathBuf::from(scenario_path)).map_err(|source| {
            StatusError::Scenario {
                fleet: fleet.to_string(),
                source,
            }
        })?;
        let services = FleetServices {
            node: &node,
            fleet,
            sizing: FleetSizing::from_scenario(&scenario),
        };
        let n = scenario.agent_count();
        let placement = placement(fleet, &info, n)?;
        let states = services.state_subscribers(n)?;
        let links = transport::subscriber(&services.links()?, &names::links(fleet), 1)?;
        let run_dir = PathBuf::from(FleetInfoMsg::path_text(&info.out_dir).unwrap_or_default());
        let logs = (1..=n)
            .map(|id| {
                IntervalLogFollower::new(timing_path(
                    &records::RunFile::TimingDir.path(&run_dir),
                    id,
                    0,
                    "hlog",
                ))
            })
            .collect();
        Ok(StatusWatcher {
            fleet: fleet.to_string(),
            schedule: LoopSchedule::new(
                info.start_time_ns,
                scenario.dt_s(),
                info.time_scale.max(1e-9),
                1,
                0,
                n,
            ),
            info,
            pairs: scenario.graphs.union().link_pairs(),
            scenario,
            states,
            links,
            placement,
            latest: vec![None; n],
            intervals_ns: vec![VecDeque::with_capacity(JITTER_WINDOW); n],
            mask: Box::new(LinkMaskMsg::all_up(0)),
            logs,
            incarnations: vec![0; n],
            timing_dir: records::RunFile::TimingDir.path(&run_dir),
            lateness_p99_ns: vec![None; n],
            _node: node,
        })
    }

    /// Whether the fleet's coordinator is still alive.
    pub fn fleet_running(&self) -> bool {
        transport::live_node_pid(&names::coordinator_node(&self.fleet)).is_some()
    }

    /// Take what arrived since the last look.
    pub fn poll(&mut self) -> Result<(), TransportError> {
        let (latest, intervals_ns) = (&mut self.latest, &mut self.intervals_ns);
        self.states.drain(|i, msg| {
            if msg.agent_id as usize != i + 1 {
                return;
            }
            if let Some(last) = latest[i] {
                if msg.sequence == last.sequence + 1 && msg.tick == last.tick + 1 {
                    let window = &mut intervals_ns[i];
                    if window.len() == JITTER_WINDOW {
                        window.pop_front();
                    }
                    window.push_back(msg.send_time_ns as f64 - last.send_time_ns as f64);
                }
            }
            latest[i] = Some(msg);
        })?;
        let mask = &mut self.mask;
        transport::drain(&self.links, &names::links(&self.fleet), |m| **mask = m)?;
        // A restarted agent writes a new log (agent-3.r1.hlog): follow the newest process's.
        for (i, log) in self.logs.iter_mut().enumerate() {
            let next = timing_path(&self.timing_dir, i + 1, self.incarnations[i] + 1, "hlog");
            if next.is_file() {
                self.incarnations[i] += 1;
                *log = IntervalLogFollower::new(next);
            }
            let part = log.read_new();
            if part.intervals > 0 {
                let p99 = part
                    .timings
                    .histogram(runtime::timing::Figure::WakeLateness)
                    .value_at_quantile(0.99);
                self.lateness_p99_ns[i] = Some(p99);
            }
        }
        Ok(())
    }

    pub fn table(&self) -> FleetStatusTable {
        let now_ns = rt::monotonic_ns();
        let n = self.scenario.agent_count();
        let agents = (0..n)
            .map(|i| {
                let latest = self.latest[i];
                let neighbours = self.scenario.graphs.union().hears(i);
                // Up as the agents see it: in the mask and fresh by their staleness rule.
                let stale_ns = self.schedule.stale_after_ns();
                let links_up = neighbours
                    .iter()
                    .filter(|&&j| {
                        link_number(&self.pairs, i, j).is_none_or(|link| self.mask.is_up(link))
                            && self.latest[j]
                                .is_some_and(|s| now_ns.saturating_sub(s.send_time_ns) <= stale_ns)
                    })
                    .count();
                let mut jitter: Vec<f64> = self.intervals_ns[i]
                    .iter()
                    .map(|d| (d - self.schedule.period_ns as f64).abs())
                    .collect();
                jitter.sort_by(f64::total_cmp);
                let p99 = (!jitter.is_empty()).then(|| {
                    jitter[((jitter.len() as f64 * 0.99) as usize).min(jitter.len() - 1)].round()
                        as u64
                });
                AgentStatus {
                    id: i + 1,
                    host: self.placement[i].clone(),
                    tick: latest.map(|s| s.tick),
                    position_m: latest.map(|s| [s.plant[idx::X], s.plant[idx::Y], s.plant[idx::Z]]),
                    attitude_deg: latest.map(|s| {
                        [s.plant[idx::PHI], s.plant[idx::THETA], s.plant[idx::PSI]]
                            .map(f64::to_degrees)
                    }),
                    links_up,
                    links_total: neighbours.len(),
                    last_sample_age_ns: latest.map(|s| now_ns.saturating_sub(s.send_time_ns)),
                    period_jitter_p99_ns: p99,
                    lateness_p99_ns: self.lateness_p99_ns[i],
                }
            })
            .collect();
        let sim_t_s = (self.info.start_time_ns > 0).then(|| {
            now_ns.saturating_sub(self.info.start_time_ns) as f64 * 1e-9 * self.info.time_scale
        });
        FleetStatusTable {
            fleet: self.fleet.clone(),
            coordinator_pid: self.info.coordinator_pid,
            scenario: self.scenario.name.clone(),
            run_dir: FleetInfoMsg::path_text(&self.info.out_dir)
                .unwrap_or_default()
                .to_string(),
            hosts_file: hosts_file(&self.info).map(str::to_string),
            sim_t_s: sim_t_s.map(|t| t.min(self.info.duration_s)),
            duration_s: self.info.duration_s,
            agents,
        }
    }
}

/// Read fleet `fleet`'s description (its coordinator publishes it, latest value kept), waiting
/// up to 2 s for it.
pub fn read_info(
    node: &iceoryx2::prelude::Node<transport::Ipc>,
    fleet: &str,
) -> Result<FleetInfoMsg, StatusError> {
    let unsized_services = FleetServices {
        node,
        fleet,
        sizing: FleetSizing {
            agent_count: 0,
            max_listeners_per_agent: 0,
        },
    };
    let info_name = names::info(fleet);
    let info_sub = transport::subscriber(&unsized_services.info()?, &info_name, 1)?;
    let deadline = Instant::now() + Duration::from_secs(2);
    loop {
        if let (Some(info), _) = transport::latest(&info_sub, &info_name)? {
            return Ok(info);
        }
        if Instant::now() > deadline {
            return Err(StatusError::NoInfo(fleet.to_string()));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The hosts file a fleet's description names, if it flies across hosts.
fn hosts_file(info: &FleetInfoMsg) -> Option<&str> {
    FleetInfoMsg::path_text(&info.hosts_path).filter(|path| !path.is_empty())
}

/// Each of the `agent_count` agents' host, from the hosts file the description names (`None`:
/// the coordinator's host).
pub fn placement(
    fleet: &str,
    info: &FleetInfoMsg,
    agent_count: usize,
) -> Result<Vec<Option<String>>, StatusError> {
    let Some(path) = hosts_file(info) else {
        return Ok(vec![None; agent_count]);
    };
    let plan = scenario::hosts::HostsPlan::load(std::path::Path::new(path), agent_count).map_err(
        |source| StatusError::Hosts {
            fleet: fleet.to_string(),
            source,
        },
    )?;
    Ok((1..=agent_count)
        .map(|id| plan.host_of(id).map(|host| host.name.clone()))
        .collect())
}

/// A host's name for people: the coordinator's own has none in the hosts file.
pub fn host_label(host: Option<&str>) -> &str {
    host.unwrap_or("(coordinator)")
}

/// The table for people.
pub fn table_text(table: &FleetStatusTable) -> String {
    let opt =
        |v: Option<f64>, digits: usize| v.map_or("-".to_string(), |v| format!("{v:.digits$}"));
    let mut out = format!(
        "fleet `{}` (coordinator pid {}): scenario `{}`, t = {} / {} s, records in {}\n",
        table.fleet,
        table.coordinator_pid,
        table.scenario,
        opt(table.sim_t_s, 1),
        table.duration_s,
        table.run_dir
    );
    // The host column only for a fleet across hosts.
    let across_hosts = table.hosts_file.is_some();
    let host_cell = |host: Option<&str>| {
        if across_hosts {
            format!(" {:<14}", host_label(host))
        } else {
            String::new()
        }
    };
    if let Some(hosts_file) = &table.hosts_file {
        out.push_str(&format!("hosts from {hosts_file}\n"));
    }
    out.push_str(&format!(
        "{:<6}{} {:>9} {:>22} {:>24} {:>7} {:>13} {:>17} {:>16}\n",
        "agent",
        if across_hosts {
            format!(" {:<14}", "host")
        } else {
            String::new()
        },
        "tick",
        "x/y/z m",
        "roll/pitch/yaw deg",
        "links",
        "sample age ms",
        "jitter p99 us",
        "lateness p99 us"
    ));
    for a in &table.agents {
        let attitude = a
            .attitude_deg
            .map_or("-".to_string(), |[r, p, y]| format!("{r:.2}/{p:.2}/{y:.2}"));
        let position = a
            .position_m
            .map_or("-".to_string(), |[x, y, z]| format!("{x:.2}/{y:.2}/{z:.2}"));
        out.push_str(&format!(
            "{:<6}{} {:>9} {:>22} {:>24} {:>7} {:>13} {:>17} {:>16}\n",
            a.id,
            host_cell(a.host.as_deref()),
            a.tick.map_or("-".to_string(), |t| t.to_string()),
            position,
            attitude,
            format!("{}/{}", a.links_up, a.links_total),
            opt(a.last_sample_age_ns.map(|ns| ns as f64 / 1e6), 1),
            opt(a.period_jitter_p99_ns.map(|ns| ns as f64 / 1e3), 1),
            opt(a.lateness_p99_ns.map(|ns| ns as f64 / 1e3), 1),
        ));
    }
    out
}
