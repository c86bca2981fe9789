//! The fleet's services carried to the other hosts, on a thread of their own: the agents'
//! state streams by the state bridge ([`crate::states`], one Zenoh message a round with the
//! states this host's agents published; the other hosts' are published here by Zenoh's own
//! thread as they arrive), the rest by iceoryx2's link.
//!
//! The link (`iceoryx2-link`) finds the services of this iceoryx2 system and those the other
//! hosts offer, and moves their samples both ways through the tunnel backend over the Zenoh
//! carrier. It is driven here rather than by its CLI, which polls blindly: the thread wakes as
//! soon as the carrier has data from another host (off the clock, also when the bridge
//! published other hosts' states) and at least once a `period` to send what this host's
//! processes published, so that a sample waits at most that long before it crosses. In real
//! time it also wakes when a state of this host's agents is due out ([`crate::send_times`]),
//! so that a state does not wait for the period (the caller's period is then a wall tick; in
//! lockstep a quarter of one); off the clock it looks for this host's answer for a while
//! after states came in ([`crate::states::ANSWER_WINDOW_NS`]). Discovery runs every
//! [`DISCOVERY_PERIOD`] only: it lists every local service.

use std::os::fd::RawFd;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use iceoryx2::prelude::{FileDescriptorBased, ServiceName};
use iceoryx2_integrations_zenoh_link_carrier::ZenohCarrier;
use iceoryx2_link::Link;
use iceoryx2_link_tunnel::Tunnel;
use ipc_types::names;
use runtime::transport::{self, FleetSizing, Ipc};

use crate::states::{BridgeCounters, StateBridge, StateRoutes, WallTick};

/// How often the link looks for services that appeared or went. A discovery round lists every
/// service of the iceoryx2 system and took 2-10 ms here, during which nothing crosses: at every
/// 50 ms it set the cross-host one-hop latency's p99 at 5.5 ms. A fleet's services all exist
/// before its link starts (the coordinator and each host process create them), so discovery
/// after the first round only tidies up.
pub const DISCOVERY_PERIOD: Duration = Duration::from_secs(1);

/// Why the link could not start.
#[derive(Debug, thiserror::Error)]
pub enum LinkStartError {
    #[error("cannot create the link's iceoryx2 node: {0}")]
    Node(#[from] transport::TransportError),
    #[error("cannot put the Zenoh carrier on the session: {0}")]
    Carrier(String),
    #[error("cannot create the link's wake-up service: {0}")]
    Wake(String),
    #[error("the link's thread could not start: {0}")]
    Thread(std::io::Error),
    #[error("cannot open the state bridge: {0}")]
    Bridge(#[from] crate::states::BridgeOpenError),
    #[error("the link's thread ended before it reported")]
    Vanished,
}

/// What the link did so far (read at any time from another thread).
#[derive(Debug, Default)]
pub struct LinkCounters {
    /// Propagation rounds.
    pub rounds: AtomicU64,
    /// Rounds in which a bridge failed.
    pub failed_rounds: AtomicU64,
    /// Discovery rounds that failed.
    pub failed_discoveries: AtomicU64,
    /// Rounds woken by an arrival (the carrier's or the bridge's) rather than by the period.
    pub woken_by_carrier: AtomicU64,
    /// Rounds woken to look for this host's agents' states (the bridge): one due out in real
    /// time, or the answer to states that came in off the clock.
    pub timed_to_sends: AtomicU64,
    /// The state bridge's, which it counts itself.
    pub bridge: Arc<BridgeCounters>,
}

impl std::fmt::Display for LinkCounters {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let read = |counter: &AtomicU64| counter.load(Ordering::Relaxed);
        write!(
            f,
            "{} rounds, {} woken by arrivals from other hosts, {} to look for this host's states \
             (due out, or an answer); {} failed rounds, {} failed discoveries; state frames {} sent, {} \
             received ({} states; {} refused, {} not published here)",
            read(&self.rounds),
            read(&self.woken_by_carrier),
            read(&self.timed_to_sends),
            read(&self.failed_rounds),
            read(&self.failed_discoveries),
            read(&self.bridge.frames_sent),
            read(&self.bridge.frames_received),
            read(&self.bridge.states_received),
            read(&self.bridge.refused),
            read(&self.bridge.failed_publishes)
        )
    }
}

/// The fleet's link to the other hosts, running until dropped.
pub struct FleetLink {
    stop: Arc<AtomicBool>,
    counters: Arc<LinkCounters>,
    thread: Option<JoinHandle<()>>,
    /// Zenoh's threads raised to the link's priority, put back when the link ends.
    raised_engine_threads: Vec<i32>,
}

/// How Zenoh names the threads of its runtimes (`zenoh-runtime`: `{runtime}-{index}` for the
/// app, acceptor, tx, rx and net runtimes). A sample that crossed waits for them as much as for
/// the link's thread.
const ENGINE_THREAD_PREFIXES: [&str; 5] = ["app-", "acc-", "tx-", "rx-", "net-"];

/// The thread ids of this process's Zenoh runtime threads.
pub fn engine_threads() -> Vec<i32> {
    runtime::procfs::own_threads()
        .into_iter()
        .filter(|(_, name)| {
            ENGINE_THREAD_PREFIXES.iter().any(|prefix| {
                name.strip_prefix(prefix)
                    .is_some_and(|index| index.chars().all(|c| c.is_ascii_digit()))
            })
        })
        .map(|(tid, _)| tid)
        .collect()
}

/// Raise Zenoh's threads to SCHED_FIFO `priority`; those raised. On a loaded host, Zenoh's
/// threads on the normal scheduler starved beside SCHED_FIFO agents: its send queue then
/// drained at a fraction of the fleet's rate and the states crossing hosts aged to a second
/// (p50 334 ms at 2 kHz, two cores, a CPU hog beside; 0.5 ms once raised).
fn raise_engine_threads(priority: i32) -> Vec<i32> {
    engine_threads()
        .into_iter()
        .filter(|&tid| runtime::rt::set_thread_scheduling(tid, Some(priority)).is_ok())
        .collect()
}

/// Whether `service` is one of `fleet`'s: only those cross (issue 13's allow pattern
/// `quadfleet/<fleet>/*`).
pub fn is_fleet_service(fleet: &str, service: &str) -> bool {
    names::fleet_of(service) == Some(fleet)
}

/// How the agents' state streams cross.
pub enum StateCrossing {
    /// Through iceoryx2's link, each on its own Zenoh key, as every other service (what
    /// `bench transport`'s tunnel measures).
    ByLink,
    /// Through the state bridge on these routes; the link carries no state stream.
    Bridged {
        routes: StateRoutes,
        /// Whether this side needs the reference (the coordinator's sends it; a host's agents
        /// read it when one of them leads or may take the lead). Without, the link leaves it
        /// out: the coordinator sends it every one of its ticks, and each sample woke the
        /// link's thread and Zenoh's on a host where nobody read it.
        reference_heard: bool,
        /// The fleet's services' limits, which the bridge's ports must open them with.
        sizing: FleetSizing,
        /// The fleet's wall tick (sizes the bridge's inbox, times its sends).
        tick: WallTick,
    },
}

impl StateCrossing {
    /// Whether iceoryx2's link carries `service`, one of `fleet`'s.
    fn link_carries(&self, fleet: &str, service: &str) -> bool {
        match self {
            StateCrossing::ByLink => true,
            StateCrossing::Bridged {
                reference_heard, ..
            } => {
                names::state_agent(fleet, service).is_none()
                    && (*reference_heard || service != names::reference(fleet))
            }
        }
    }
}

impl FleetLink {
    /// Start the link of `fleet` on `session` in this process's iceoryx2 domain, the state
    /// streams crossing as `states` says, waking at least once a `period`, its thread at
    /// SCHED_FIFO `fifo_priority` when given and permitted. `host` names the link's node
    /// (`quadfleet/<fleet>/link/<host>`).
    pub fn start(
        session: zenoh::Session,
        fleet: &str,
        host: &str,
        states: StateCrossing,
        period: Duration,
        fifo_priority: Option<i32>,
    ) -> Result<FleetLink, LinkStartError> {
        let stop = Arc::new(AtomicBool::new(false));
        let counters = Arc::new(LinkCounters::default());
        let (report, started) = std::sync::mpsc::channel();
        let node_name = names::link_node(fleet, host);
        let fleet = fleet.to_string();
        let thread = std::thread::Builder::new()
            .name("fleet-link".to_string())
            .spawn({
                let stop = stop.clone();
                let counters = counters.clone();
                move || {
                    // Above the agents: a sample waits for this thread, and a busy core of
                    // agents must not hold it (lockstep across hosts ran 25 % faster so).
                    // Without permission it runs as it is.
                    if let Some(priority) = fifo_priority {
                        let _ = runtime::rt::set_fifo_priority(priority);
                    }
                    // The nodes, the link and the bridge live on this thread (an ipc node is
                    // not Send).
                    let bridge = match &states {
                        StateCrossing::ByLink => Ok(None),
                        StateCrossing::Bridged {
                            routes,
                            sizing,
                            tick,
                            ..
                        } => StateBridge::open(
                            &session,
                            &format!("{node_name}/states"),
                            *sizing,
                            &fleet,
                            routes,
                            *tick,
                            counters.bridge.clone(),
                        )
                        .map(Some)
                        .map_err(LinkStartError::from),
                    };
                    let opened = bridge.and_then(|bridge| {
                        let (link, listener) = open_link(session, &node_name, fleet, states)?;
                        Ok((link, listener, bridge))
                    });
                    let (mut link, listener, mut bridge) = match opened {
                        Ok(opened) => opened,
                        Err(error) => {
                            let _ = report.send(Err(error));
                            return;
                        }
                    };
                    // Report once the fleet's services are bridged: a sample published before
                    // its bridge exists (an agent's tick-0 record, which has no history) would
                    // never cross.
                    if link.discover().is_err() {
                        counters.failed_discoveries.fetch_add(1, Ordering::Relaxed);
                    }
                    let _ = report.send(Ok(()));
                    drive(
                        &mut link,
                        &listener,
                        bridge.as_mut(),
                        period,
                        &stop,
                        &counters,
                    );
                }
            })
            .map_err(LinkStartError::Thread)?;
        match started.recv() {
            Ok(Ok(())) => Ok(FleetLink {
                stop,
                counters,
                thread: Some(thread),
                raised_engine_threads: fifo_priority.map_or_else(Vec::new, raise_engine_threads),
            }),
            Ok(Err(error)) => {
                let _ = thread.join();
                Err(error)
            }
            Err(_) => Err(LinkStartError::Vanished),
        }
    }

    pub fn counters(&self) -> &LinkCounters {
        &self.counters
    }

    /// How many of Zenoh's threads run at the link's priority.
    pub fn engine_threads_raised(&self) -> usize {
        self.raised_engine_threads.len()
    }
}

impl Drop for FleetLink {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
        // The session outlives the link on a host process, which may fly a fleet without
        // real-time next.
        for &tid in &self.raised_engine_threads {
            let _ = runtime::rt::set_thread_scheduling(tid, None);
        }
    }
}

type FleetTunnel = Link<Ipc, Tunnel<ZenohCarrier>>;

fn open_link(
    session: zenoh::Session,
    node_name: &str,
    fleet: String,
    states: StateCrossing,
) -> Result<(FleetTunnel, impl WakeListener), LinkStartError> {
    let node = transport::create_node(node_name)?;
    let config = transport::fleet_config();
    let carrier =
        ZenohCarrier::open(session).map_err(|error| LinkStartError::Carrier(error.to_string()))?;
    let mut link =
        Link::new(node, Tunnel::new(carrier, &config)).with_filter(move |name: &ServiceName| {
            is_fleet_service(&fleet, name.as_str()) && states.link_carries(&fleet, name.as_str())
        });
    let listener = link
        .listener()
        .map_err(|error| LinkStartError::Wake(error.to_string()))?;
    Ok((link, listener))
}

/// The one thing the drive loop needs of the link's wake-up listener.
trait WakeListener {
    /// Wait for a wake-up of the listener, `also` becoming readable, or `timeout`.
    fn wait(&self, also: Option<RawFd>, timeout: Duration) -> Woken;
}

/// What ended a wait of the drive loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Woken {
    by_listener: bool,
    by_also: bool,
}

impl<S: iceoryx2::service::Service> WakeListener for iceoryx2::port::listener::Listener<S>
where
    iceoryx2::port::listener::Listener<S>: FileDescriptorBased,
{
    fn wait(&self, also: Option<RawFd>, timeout: Duration) -> Woken {
        // The listener's state first: a wake-up that came while the last was being taken leaves
        // the state "notified" with the descriptor already read empty, and from then on every
        // notifier sets the state only, never the descriptor (iceoryx2-cal 0.10,
        // `event::common`): a link that only polled the descriptor was woken by 110 of some
        // 4,000 arrivals a second, then by none. Taking the wake-ups resets the state.
        if self.try_wait(|_| {}).is_ok_and(|count| count > 0) {
            return Woken {
                by_listener: true,
                by_also: false,
            };
        }
        // Not the listener's own timed_wait: its timeout is a socket option (SO_RCVTIMEO),
        // which the kernel counts in whole jiffies plus one. A 1 ms wait took 8 ms here (HZ
        // 250), and a state crossing hosts waited that long at each end. ppoll's timeout is a
        // high-resolution timer.
        let ready = |fd: RawFd| libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: the descriptor belongs to the listener, alive for this call.
        let mut polls = [
            ready(unsafe { self.file_descriptor().native_handle() }),
            ready(-1),
        ];
        // A negative descriptor is ignored by ppoll.
        polls[1].fd = also.unwrap_or(-1);
        let timeout = libc::timespec {
            tv_sec: timeout.as_secs() as libc::time_t,
            tv_nsec: timeout.subsec_nanos() as libc::c_long,
        };
        // SAFETY: two valid pollfds, a valid timespec, no signal mask change.
        let ready = unsafe { libc::ppoll(polls.as_mut_ptr(), 2, &timeout, std::ptr::null()) };
        // Read the wake-ups, so that the next wait blocks again (the bridge reads its own).
        Woken {
            by_listener: ready > 0 && self.try_wait(|_| {}).is_ok_and(|count| count > 0),
            by_also: ready > 0 && polls[1].revents & libc::POLLIN != 0,
        }
    }
}

fn drive(
    link: &mut FleetTunnel,
    listener: &impl WakeListener,
    mut bridge: Option<&mut StateBridge>,
    period: Duration,
    stop: &AtomicBool,
    counters: &LinkCounters,
) {
    let mut last_discovery = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        if last_discovery.elapsed() >= DISCOVERY_PERIOD {
            if link.discover().is_err() {
                counters.failed_discoveries.fetch_add(1, Ordering::Relaxed);
            }
            last_discovery = Instant::now();
        }
        // The states first: a round timed to a state due out is woken for them, and the
        // other services' propagation need not stand before them.
        let mut failed = false;
        if let Some(bridge) = bridge.as_deref_mut() {
            bridge.take_in();
            failed |= bridge.send_out().is_err();
        }
        failed |= link.propagate().is_err();
        if failed {
            counters.failed_rounds.fetch_add(1, Ordering::Relaxed);
        }
        counters.rounds.fetch_add(1, Ordering::Relaxed);
        let also = bridge.as_deref().and_then(StateBridge::wake_descriptor);
        let now_ns = runtime::rt::monotonic_ns();
        let until_look_ns = bridge
            .as_deref()
            .and_then(|bridge| bridge.next_look_ns(now_ns))
            .map(|look_ns| look_ns.saturating_sub(now_ns))
            .filter(|&wait_ns| wait_ns < period.as_nanos() as u64);
        let woken = listener.wait(also, until_look_ns.map_or(period, Duration::from_nanos));
        if until_look_ns.is_some() && !woken.by_listener && !woken.by_also {
            counters.timed_to_sends.fetch_add(1, Ordering::Relaxed);
        }
        if woken.by_listener || woken.by_also {
            counters.woken_by_carrier.fetch_add(1, Ordering::Relaxed);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zenoh_threads_are_found_by_their_names() {
        let session = crate::session::open(&crate::session::Endpoints::default())
            .expect("a session with no endpoints");
        // A new thread carries its parent's name until it has named itself.
        let deadline = Instant::now() + Duration::from_secs(5);
        while engine_threads().is_empty() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(10));
        }
        assert!(
            !engine_threads().is_empty(),
            "no thread named {ENGINE_THREAD_PREFIXES:?}: {:?}",
            runtime::procfs::own_threads()
        );
        drop(session);
    }

    fn bridged(reference_heard: bool) -> StateCrossing {
        StateCrossing::Bridged {
            routes: StateRoutes {
                here: crate::states::Sender::Coordinator,
                outgoing: vec![3],
                incoming: Default::default(),
                heard_by: vec![vec![4]],
            },
            reference_heard,
            sizing: FleetSizing {
                agent_count: 5,
                max_listeners_per_agent: 2,
            },
            tick: WallTick {
                period_ns: 10_000_000,
                on_the_clock: true,
                phase_groups: None,
            },
        }
    }

    /// Beside the bridge the link carries every service but the states, and the reference
    /// only where it is heard.
    #[test]
    fn beside_the_bridge_the_link_carries_every_service_but_the_states() {
        for bridged in [bridged(true), bridged(false)] {
            assert!(!bridged.link_carries("c", &names::agent_state("c", 3)));
            assert!(bridged.link_carries("c", &names::records("c")));
            assert!(bridged.link_carries("c", &names::commands("c")));
            assert!(bridged.link_carries("c", &names::links("c")));
        }
        assert!(bridged(true).link_carries("c", &names::reference("c")));
        assert!(!bridged(false).link_carries("c", &names::reference("c")));
        assert!(StateCrossing::ByLink.link_carries("c", &names::agent_state("c", 2)));
        assert!(StateCrossing::ByLink.link_carries("c", &names::reference("c")));
    }

    #[test]
    fn only_the_fleets_own_services_cross() {
        assert!(is_fleet_service("case2", "quadfleet/case2/agent/3/state"));
        assert!(is_fleet_service("case2", "quadfleet/case2/commands"));
        assert!(!is_fleet_service("case2", "quadfleet/case2b/commands"));
        assert!(!is_fleet_service("case2", "link/wake/123"));
        assert!(!is_fleet_service("case2", "other/case2/commands"));
    }
}
