//! The agents' state streams between hosts: one Zenoh message per round of the link with
//! every state this host's agents published since the last, instead of one per agent.
//!
//! iceoryx2's link carries each service on a Zenoh key of its own. For state streams that cost
//! every crossing state a Zenoh put, a QUIC packet and the wake-ups of both hosts' Zenoh
//! threads: 64 agents split over two hosts at 1 kHz sent 34 streams across, and the host
//! process spent half a core on it, most of it in the kernel (docs/hosts.md). The states of
//! one host's agents are published within microseconds of each other at each tick, so one
//! frame per round carries them all.
//!
//! A frame is [`FRAME_HEADER`] bytes of header (magic, the state's size, the count) and the
//! states' bytes as `ipc_types` lays them out. Both ends are this crate, on hosts of one
//! byte order (Zenoh and iceoryx2's link assume it too). On arrival each state is published
//! into this host's service of its agent, so its readers here cannot tell it from a local one,
//! on the Zenoh thread that delivers the frame ([`Incoming`]).
//!
//! Frames travel on `quadfleet-states/<fleet>/<sender>` ([`frame_key`]); the coordinator's access
//! control lets each host put only on its own key, and [`StateBridge`] takes from a key only the
//! states of the agents that host flies.

use std::collections::{BTreeMap, BTreeSet};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use ipc_types::{names, AgentStateMsg};
use runtime::transport::{self, FleetServices, FleetSizing, SharedPub, Sub, TransportError};
use scenario::Scenario;
use zenoh::Wait;

use crate::send_times::{self, Reach, SendTimes};

/// A frame's first four bytes ("QFS1"): a frame of another layout is refused, not misread.
const FRAME_MAGIC: u32 = u32::from_le_bytes(*b"QFS1");
/// Magic, the size of one state, the number of states, a spare word (keeps the states 8-byte
/// aligned in the frame).
pub const FRAME_HEADER: usize = 16;
const STATE_BYTES: usize = std::mem::size_of::<AgentStateMsg>();

/// Who sends a frame: the coordinator's process, or a host process by its name.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub enum Sender {
    Coordinator,
    Host(String),
}

impl Sender {
    /// The last part of the sender's frame key. A host is `host-<name>`, so that a host named
    /// `coordinator` cannot send as the coordinator.
    fn key_part(&self) -> String {
        match self {
            Sender::Coordinator => "coordinator".to_string(),
            Sender::Host(name) => format!("host-{name}"),
        }
    }
}

/// The Zenoh key `sender`'s frames of `fleet` travel on.
pub fn frame_key(fleet: &str, sender: &Sender) -> String {
    format!("quadfleet-states/{fleet}/{}", sender.key_part())
}

/// What every frame of `fleet` travels under.
pub fn every_frame_key(fleet: &str) -> String {
    format!("quadfleet-states/{fleet}/*")
}

/// The state streams that must cross for the agents flown here (`here`, ids from 1): the
/// states of agents elsewhere that someone here hears, and the states of agents here that
/// someone elsewhere hears. Who hears whom is [`Scenario::listened_agents`]; the coordinator
/// hears every agent (`coordinator_here`: this is its host).
///
/// A ring of 64 agents split over the coordinator's host and host b has 34 streams across
/// (b's 32, two of the coordinator's host's), not 64.
pub fn crossing_states(
    scenario: &Scenario,
    here: &BTreeSet<usize>,
    coordinator_here: bool,
) -> BTreeSet<usize> {
    let agents = 1..=scenario.agent_count();
    // What the coordinator hears: every agent on the other side of this link from it.
    let mut crossing: BTreeSet<usize> = agents
        .clone()
        .filter(|agent| here.contains(agent) != coordinator_here)
        .collect();
    // What the agents hear: each agent heard by one on the other side.
    for listener in agents {
        for heard in scenario.listened_agents(listener - 1) {
            let heard = heard + 1;
            if here.contains(&listener) != here.contains(&heard) {
                crossing.insert(heard);
            }
        }
    }
    crossing
}

/// Who sends this host which agents' states, and which of its own it sends.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StateRoutes {
    /// This process, as its frames name it.
    pub here: Sender,
    /// Agents flown here whose states someone elsewhere hears (ids from 1).
    pub outgoing: Vec<usize>,
    /// Agents flown elsewhere whose states someone here hears, each with the one sender whose
    /// frames may carry it.
    pub incoming: BTreeMap<usize, Sender>,
    /// For each of `outgoing`, the agents elsewhere that hear it (ids from 1), besides the
    /// coordinator when it is elsewhere.
    pub heard_by: Vec<Vec<usize>>,
}

impl StateRoutes {
    /// The routes of `here`, which flies the agents `flown_here` of `scenario`: the state
    /// streams that cross between it and the others ([`crossing_states`]), `sender_of` naming
    /// the sender of each other agent.
    pub fn new(
        here: Sender,
        scenario: &Scenario,
        flown_here: &BTreeSet<usize>,
        sender_of: impl Fn(usize) -> Sender,
    ) -> Self {
        let crossing = crossing_states(scenario, flown_here, here == Sender::Coordinator);
        let outgoing: Vec<usize> = crossing.intersection(flown_here).copied().collect();
        // Who elsewhere hears whom, each listener's list read once (in listener order).
        let mut listeners_of: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
        for listener in (1..=scenario.agent_count()).filter(|l| !flown_here.contains(l)) {
            for heard in scenario.listened_agents(listener - 1) {
                listeners_of.entry(heard + 1).or_default().push(listener);
            }
        }
        let heard_by = outgoing
            .iter()
            .map(|heard| listeners_of.remove(heard).unwrap_or_default())
            .collect();
        StateRoutes {
            here,
            outgoing,
            incoming: crossing
                .difference(flown_here)
                .map(|&agent| (agent, sender_of(agent)))
                .collect(),
            heard_by,
        }
    }

    /// How each state of `outgoing` reaches its readers elsewhere ([`Reach::to_reader`]): by
    /// when its first reader elsewhere ticks, when the fleet's phase groups are known (the
    /// coordinator reads every state within a period); else [`Reach::UNKNOWN`].
    fn reaches(&self, tick: WallTick, agent_count: usize) -> Vec<Reach> {
        let Some(phase_groups) = tick.phase_groups else {
            return vec![Reach::UNKNOWN; self.outgoing.len()];
        };
        let phase_of = |agent: usize| {
            runtime::schedule::phase_ns(tick.period_ns, phase_groups, agent - 1, agent_count)
        };
        let coordinator_elsewhere = self.here != Sender::Coordinator;
        self.outgoing
            .iter()
            .zip(&self.heard_by)
            .map(|(&agent, readers)| {
                let to_agents = readers.iter().map(|&reader| {
                    send_times::slack_ns(tick.period_ns, phase_of(agent), phase_of(reader))
                });
                let to_coordinator = coordinator_elsewhere.then_some(tick.period_ns);
                Reach::to_reader(
                    to_agents
                        .chain(to_coordinator)
                        .min()
                        .unwrap_or(tick.period_ns),
                )
            })
            .collect()
    }
}

/// The fleet's wall tick, as the bridge needs it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WallTick {
    /// The fleet's wall period (`runtime::schedule::wall_period_ns`).
    pub period_ns: u64,
    /// The agents tick on the wall clock (real time), so that when they publish can be learned
    /// and each state sent as soon as it is out ([`SendTimes`]); in lockstep they publish when
    /// a tick is granted.
    pub on_the_clock: bool,
    /// The fleet's phase groups (`runtime::schedule::phase_ns`), from which a state's readers'
    /// ticks are known; `None` when not known (a state then waits about a phase group).
    pub phase_groups: Option<u32>,
}

/// What the bridge did so far, read at any time from another thread.
#[derive(Debug, Default)]
pub struct BridgeCounters {
    /// Frames sent to the other hosts.
    pub frames_sent: AtomicU64,
    /// Frames taken in from the senders of agents heard here.
    pub frames_received: AtomicU64,
    /// States published here from them.
    pub states_received: AtomicU64,
    /// Frames or states refused: a foreign layout or a frame cut short, a state of an agent
    /// that another host flies.
    pub refused: AtomicU64,
    /// States that could not be published here (iceoryx2 refused the send).
    pub failed_publishes: AtomicU64,
}

impl BridgeCounters {
    fn add(counter: &AtomicU64, value: u64) {
        counter.fetch_add(value, Ordering::Relaxed);
    }
}

/// Why the bridge could not open.
#[derive(Debug, thiserror::Error)]
pub enum BridgeOpenError {
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error("cannot declare the states' Zenoh {what}: {message}")]
    Zenoh { what: &'static str, message: String },
    #[error("cannot make the bridge's wake-up descriptor: {0}")]
    Wake(std::io::Error),
}

/// The other hosts' agents' states, published here as their frames arrive, on the Zenoh
/// thread that delivers them (the subscriber's callback). Handing each frame to the link's
/// thread first put a wake-up of that thread on every state's way to its reader (in Case 2,
/// agent 3's state took 43-49 us, p50, from the coordinator's put to its publish on host b).
struct Incoming {
    /// By agent: its one sender's frame key, its service's name, the publisher here.
    publishers: BTreeMap<usize, (String, String, SharedPub<AgentStateMsg>)>,
    /// The frame keys of the senders of `publishers`.
    senders: BTreeSet<String>,
    /// Written after states were published, off the clock only, so that the link looks for
    /// this host's answer; in real time nothing waits for the arrivals.
    wake: Option<OwnedFd>,
    counters: Arc<BridgeCounters>,
    /// Last: dropped after the ports it holds.
    _node: iceoryx2::node::Node<transport::SharedIpc>,
}

impl Incoming {
    /// The publishers of `routes.incoming`'s states on a node named `node_name`, and off the
    /// clock (not `on_the_clock`) the descriptor that wakes the link.
    fn open(
        node_name: &str,
        sizing: FleetSizing,
        fleet: &str,
        routes: &StateRoutes,
        on_the_clock: bool,
        counters: Arc<BridgeCounters>,
    ) -> Result<Incoming, BridgeOpenError> {
        let node = transport::create_shared_node(node_name)?;
        let services = FleetServices {
            node: &node,
            fleet,
            sizing,
        };
        let mut publishers = BTreeMap::new();
        for (&agent, sender) in &routes.incoming {
            let name = names::agent_state(fleet, agent);
            let publisher = transport::publisher(&services.agent_state(agent)?, &name)?;
            publishers.insert(agent, (frame_key(fleet, sender), name, publisher));
        }
        let wake = if on_the_clock {
            None
        } else {
            // SAFETY: eventfd(2) with valid flags; the descriptor is owned from here on.
            let wake = unsafe { libc::eventfd(0, libc::EFD_NONBLOCK | libc::EFD_CLOEXEC) };
            if wake < 0 {
                return Err(BridgeOpenError::Wake(std::io::Error::last_os_error()));
            }
            // SAFETY: a fresh descriptor of ours, owned once.
            Some(unsafe { OwnedFd::from_raw_fd(wake) })
        };
        Ok(Incoming {
            senders: publishers.values().map(|(key, _, _)| key.clone()).collect(),
            publishers,
            wake,
            counters,
            _node: node,
        })
    }

    /// Publish here every state of `frame` that its sender may send and someone here hears.
    fn take(&self, frame: zenoh::sample::Sample) {
        let sender = frame.key_expr().as_str();
        // Every process hears every frame of the fleet (one subscription, which the
        // coordinator's access control allows); those of senders whose agents nobody here
        // hears are passed over unread.
        if !self.senders.contains(sender) {
            return;
        }
        let bytes = frame.payload().to_bytes();
        BridgeCounters::add(&self.counters.frames_received, 1);
        let Some(states) = frame_states(&bytes) else {
            self.refuse(&format!(
                "a frame on `{sender}` that is not of this build's layout"
            ));
            return;
        };
        let mut delivered = false;
        for state in states {
            let agent = state.agent_id as usize;
            match self.publishers.get(&agent) {
                Some((from, name, publisher)) if from == sender => {
                    match transport::send(publisher, state, name) {
                        Ok(()) => {
                            BridgeCounters::add(&self.counters.states_received, 1);
                            delivered = true;
                        }
                        Err(error) => {
                            count_and_say_first(&self.counters.failed_publishes, "failures", error)
                        }
                    }
                }
                // Only an agent's own host sends its states: the coordinator lets each host
                // put on its own key only, and here a state of an agent that host does not
                // fly is refused.
                Some((from, _, _)) => self.refuse(&format!(
                    "a state of agent {agent} in a frame on `{sender}`: its states come on \
                     `{from}` only"
                )),
                // A state the sender sends for another host's agents.
                None => {}
            }
        }
        if let (true, Some(wake)) = (delivered, &self.wake) {
            let one: u64 = 1;
            // SAFETY: an eventfd takes an 8-byte write from a valid buffer; a full counter
            // (2^64 - 2 wake-ups not yet read) fails the write, which loses nothing.
            unsafe {
                libc::write(
                    wake.as_raw_fd(),
                    (&one as *const u64).cast(),
                    std::mem::size_of::<u64>(),
                )
            };
        }
    }

    /// Count a refusal, saying the first with `why`.
    fn refuse(&self, why: &str) {
        count_and_say_first(
            &self.counters.refused,
            "refusals",
            format_args!("refused {why}"),
        );
    }
}

/// Count one more of `counter`'s events (`what`, in the plural); the first is said with
/// `message`, the rest are counted in the link's line at the fleet's end.
fn count_and_say_first(counter: &AtomicU64, what: &str, message: impl std::fmt::Display) {
    if counter.fetch_add(1, Ordering::Relaxed) == 0 {
        eprintln!("state bridge: {message} (further {what} are only counted)");
    }
}

/// Off the clock (lockstep, `bench transport`'s round trip) a host answers states that came in
/// with its own as soon as its agents have them (a lockstep agent steps once its inputs are
/// in): for this long after an arrival the link looks for them every [`ANSWER_LOOK_NS`]
/// instead of waiting for its period, until a frame has gone.
pub const ANSWER_WINDOW_NS: u64 = 200_000;
/// How often the link looks for the answer within [`ANSWER_WINDOW_NS`].
pub const ANSWER_LOOK_NS: u64 = 20_000;

/// When the link looks for this host's states, besides its period.
enum Looks {
    /// In real time: when each is due out, learned from their send times.
    Due(SendTimes),
    /// Off the clock: until when (CLOCK_MONOTONIC) this host's answer to states that came in
    /// is looked for ([`ANSWER_WINDOW_NS`]); 0 when it is not.
    Answer { until_ns: u64 },
}

/// One side of the state streams between hosts; its sending side lives on the link's thread
/// (its iceoryx2 ports are not `Send`), its receiving side on Zenoh's ([`Incoming`]).
pub struct StateBridge {
    /// This host's agents' states, to send.
    outgoing: Vec<(usize, String, Sub<AgentStateMsg>)>,
    publisher: zenoh::pubsub::Publisher<'static>,
    /// Before `incoming`: no frame is taken once it is gone.
    _subscriber: zenoh::pubsub::Subscriber<()>,
    incoming: Arc<Incoming>,
    /// The frame being filled, reused: its header's room, then the states that wait in it
    /// until it is time for it to go.
    frame: Vec<u8>,
    /// When the link looks for `outgoing`'s next states.
    looks: Looks,
    counters: Arc<BridgeCounters>,
    /// Last: dropped after the ports it holds.
    _node: iceoryx2::node::Node<transport::Ipc>,
}

impl StateBridge {
    /// Open the bridge of `fleet` (its services sized by `sizing`) on `session`,
    /// its ports on this host's state services held by a node named `node_name`;
    /// the fleet's wall tick `tick` sizes the inbox and times the sends.
    pub fn open(
        session: &zenoh::Session,
        node_name: &str,
        sizing: FleetSizing,
        fleet: &str,
        routes: &StateRoutes,
        tick: WallTick,
        counters: Arc<BridgeCounters>,
    ) -> Result<StateBridge, BridgeOpenError> {
        let node = transport::create_node(node_name)?;
        let services = FleetServices {
            node: &node,
            fleet,
            sizing,
        };
        let mut outgoing = Vec::with_capacity(routes.outgoing.len());
        for &agent in &routes.outgoing {
            let name = names::agent_state(fleet, agent);
            // A buffer of a tick's worth and more: the link's thread drains it several times
            // a tick, and what it misses shows as the readers' overwritten samples.
            let subscriber = transport::subscriber(&services.agent_state(agent)?, &name, 4)?;
            outgoing.push((agent, name, subscriber));
        }
        let incoming = Arc::new(Incoming::open(
            &format!("{node_name}/in"),
            sizing,
            fleet,
            routes,
            tick.on_the_clock,
            counters.clone(),
        )?);
        let zenoh_error = |what| {
            move |error: zenoh::Error| BridgeOpenError::Zenoh {
                what,
                message: error.to_string(),
            }
        };
        // At the carrier's priority and batching, so that a frame and the link's other
        // samples of the moment share a packet (express or data_high made no difference to the
        // one-hop latency here, see docs/hosts.md). Blocking when Zenoh's queue is full rather
        // than dropping (its default): a lockstep fleet waits for every state of a tick, so one
        // dropped frame would stop it; in real time the queue fills only while the network is
        // cut.
        let publisher = session
            .declare_publisher(frame_key(fleet, &routes.here))
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .reliability(zenoh::qos::Reliability::Reliable)
            .allowed_destination(zenoh::sample::Locality::Remote)
            .wait()
            .map_err(zenoh_error("publisher"))?;
        let subscriber = session
            .declare_subscriber(every_frame_key(fleet))
            .allowed_origin(zenoh::sample::Locality::Remote)
            .callback({
                let incoming = incoming.clone();
                move |frame| incoming.take(frame)
            })
            .wait()
            .map_err(zenoh_error("subscriber"))?;
        Ok(StateBridge {
            outgoing,
            publisher,
            _subscriber: subscriber,
            incoming,
            frame: {
                let mut frame = Vec::with_capacity(FRAME_HEADER + 64 * STATE_BYTES);
                frame.resize(FRAME_HEADER, 0);
                frame
            },
            looks: if tick.on_the_clock {
                Looks::Due(SendTimes::new(
                    tick.period_ns,
                    &routes.reaches(tick, sizing.agent_count),
                ))
            } else {
                Looks::Answer { until_ns: 0 }
            },
            counters,
            _node: node,
        })
    }

    /// Off the clock, the descriptor that becomes readable when states from other hosts were
    /// published here ([`StateBridge::take_in`] reads it empty); `None` in real time, where
    /// the link need not wake for them.
    pub fn wake_descriptor(&self) -> Option<RawFd> {
        self.incoming.wake.as_ref().map(|wake| wake.as_raw_fd())
    }

    /// Take what came in since the last call: off the clock, states from other hosts (which
    /// Zenoh's thread published here) start the look for this host's answer.
    pub fn take_in(&mut self) {
        let Some(wake) = &self.incoming.wake else {
            return;
        };
        let mut count: u64 = 0;
        // SAFETY: an 8-byte read into a valid buffer from our non-blocking eventfd; an empty
        // one fails with EAGAIN and leaves `count` 0.
        unsafe {
            libc::read(
                wake.as_raw_fd(),
                (&mut count as *mut u64).cast(),
                std::mem::size_of::<u64>(),
            )
        };
        if let (Looks::Answer { until_ns }, true) = (&mut self.looks, count > 0) {
            *until_ns = runtime::rt::monotonic_ns() + ANSWER_WINDOW_NS;
        }
    }

    /// When, at `now_ns` (CLOCK_MONOTONIC), a state of this host's agents is next expected out:
    /// in real time when it is due ([`SendTimes::next_look_ns`]); off the clock every
    /// [`ANSWER_LOOK_NS`] for a while after states came in, for the answer to them; `None`
    /// while none is expected.
    pub fn next_look_ns(&self, now_ns: u64) -> Option<u64> {
        match &self.looks {
            Looks::Due(times) => times.next_look_ns(now_ns),
            Looks::Answer { until_ns } => (now_ns < *until_ns).then_some(now_ns + ANSWER_LOOK_NS),
        }
    }

    /// Take into the frame every state this host's agents published since the last call, and
    /// send the other hosts the frame when it is time: in real time when its most urgent state
    /// may wait no longer or no other is expected before then ([`SendTimes::send_now`]), off
    /// the clock at once; nothing when no state waits.
    pub fn send_out(&mut self) -> Result<(), BridgeSendError> {
        for (slot, (_, name, subscriber)) in self.outgoing.iter().enumerate() {
            transport::drain(subscriber, name, |state| {
                self.frame.extend_from_slice(state_bytes(&state));
                if let Looks::Due(times) = &mut self.looks {
                    times.saw(slot, state.tick, state.send_time_ns);
                }
            })?;
        }
        let time_to_go = match &self.looks {
            Looks::Due(times) => times.send_now(runtime::rt::monotonic_ns()),
            Looks::Answer { .. } => true,
        };
        let states = (self.frame.len() - FRAME_HEADER) / STATE_BYTES;
        if states == 0 || !time_to_go {
            return Ok(());
        }
        write_header(&mut self.frame, states as u32);
        let put = self.publisher.put(self.frame.as_slice()).wait();
        // A frame that could not go is not kept: the next carries newer states.
        self.frame.truncate(FRAME_HEADER);
        match &mut self.looks {
            Looks::Due(times) => times.sent(),
            // The answer went: the next waits for the period or the next arrival.
            Looks::Answer { until_ns } => *until_ns = 0,
        }
        put.map_err(|error| BridgeSendError::Put(error.to_string()))?;
        BridgeCounters::add(&self.counters.frames_sent, 1);
        Ok(())
    }
}

/// Why a round of the bridge failed.
#[derive(Debug, thiserror::Error)]
pub enum BridgeSendError {
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error("cannot put the states' frame: {0}")]
    Put(String),
}

/// A frame's header, into its first [`FRAME_HEADER`] bytes, for `count` states.
fn write_header(frame: &mut [u8], count: u32) {
    frame[..4].copy_from_slice(&FRAME_MAGIC.to_le_bytes());
    frame[4..8].copy_from_slice(&(STATE_BYTES as u32).to_le_bytes());
    frame[8..12].copy_from_slice(&count.to_le_bytes());
}

/// A state's bytes as `ipc_types` lays them out.
fn state_bytes(state: &AgentStateMsg) -> &[u8] {
    // SAFETY: AgentStateMsg is `#[repr(C)]` plain numbers with no padding (its size is the sum
    // of its fields', pinned by ipc_types' layout test), so every byte is initialised.
    unsafe { std::slice::from_raw_parts((state as *const AgentStateMsg).cast(), STATE_BYTES) }
}

/// The states of a frame, or `None` when it is not one of this layout.
fn frame_states(bytes: &[u8]) -> Option<impl Iterator<Item = AgentStateMsg> + '_> {
    let word = |at: usize| -> Option<u32> {
        Some(u32::from_le_bytes(bytes.get(at..at + 4)?.try_into().ok()?))
    };
    let count = word(8)? as usize;
    if word(0)? != FRAME_MAGIC
        || word(4)? as usize != STATE_BYTES
        || bytes.len() != FRAME_HEADER + count * STATE_BYTES
    {
        return None;
    }
    Some(
        bytes[FRAME_HEADER..]
            .chunks_exact(STATE_BYTES)
            .map(|chunk| {
                let mut state = AgentStateMsg::zeroed();
                // SAFETY: `chunk` holds STATE_BYTES bytes, the size of the plain-number struct, for
                // which every bit pattern is a value; the copy does not care for alignment.
                unsafe {
                    std::ptr::copy_nonoverlapping(
                        chunk.as_ptr(),
                        (&mut state as *mut AgentStateMsg).cast::<u8>(),
                        STATE_BYTES,
                    )
                };
                state
            }),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(agent_id: u32, tick: u64) -> AgentStateMsg {
        let mut state = AgentStateMsg::zeroed();
        state.agent_id = agent_id;
        state.tick = tick;
        state.sequence = tick;
        state.plant[2] = -1.25 * tick as f64;
        state.integral[3] = f64::MIN_POSITIVE;
        state
    }

    fn frame_of(states: &[AgentStateMsg]) -> Vec<u8> {
        let mut frame = vec![0; FRAME_HEADER];
        write_header(&mut frame, states.len() as u32);
        for s in states {
            frame.extend_from_slice(state_bytes(s));
        }
        frame
    }

    #[test]
    fn a_frame_gives_back_its_states_byte_for_byte() {
        let sent = [state(4, 7), state(5, 7), state(4, 8)];
        let frame = frame_of(&sent);
        let got: Vec<AgentStateMsg> = frame_states(&frame).expect("a frame").collect();
        assert_eq!(got.len(), 3);
        for (a, b) in sent.iter().zip(&got) {
            assert_eq!(state_bytes(a), state_bytes(b));
        }
    }

    #[test]
    fn a_frame_of_another_layout_or_cut_short_is_refused() {
        let frame = frame_of(&[state(4, 1), state(5, 1)]);
        assert!(frame_states(&frame[..frame.len() - 1]).is_none());
        assert!(frame_states(&frame[..10]).is_none());
        let mut other_size = frame.clone();
        other_size[4] ^= 8;
        assert!(frame_states(&other_size).is_none());
        let mut other_magic = frame;
        other_magic[0] ^= 1;
        assert!(frame_states(&other_magic).is_none());
    }

    fn case2() -> Scenario {
        Scenario::load(
            &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../scenarios/paper-case2-cooperative.toml"),
        )
        .expect("Case 2")
    }

    fn set(agents: &[usize]) -> BTreeSet<usize> {
        agents.iter().copied().collect()
    }

    /// Case 2's path 1-2-3-4-5, its leader (agent 1) hearing agent 2 too.
    #[test]
    fn a_state_stream_crosses_only_where_an_agent_on_the_other_side_hears_it() {
        let case2 = case2();
        // Host b flies 4 and 5: it sends both (the coordinator hears every agent) and takes 3's.
        assert_eq!(
            crossing_states(&case2, &set(&[4, 5]), false),
            set(&[3, 4, 5])
        );
        // The coordinator's host flies 1-3: 4 and 5 come, 3 goes (4 hears it), 1 and 2 stay.
        assert_eq!(
            crossing_states(&case2, &set(&[1, 2, 3]), true),
            set(&[3, 4, 5])
        );
        // Agent 2 alone elsewhere hears 1 and 3.
        assert_eq!(crossing_states(&case2, &set(&[2]), false), set(&[1, 2, 3]));
        assert_eq!(
            crossing_states(&case2, &set(&[1, 3, 4, 5]), true),
            set(&[1, 2, 3])
        );
    }

    #[test]
    fn routes_send_what_is_heard_elsewhere_and_take_the_rest_from_its_host() {
        let routes = StateRoutes::new(Sender::Coordinator, &case2(), &set(&[1, 2, 3]), |agent| {
            Sender::Host(format!("h{agent}"))
        });
        assert_eq!(routes.outgoing, vec![3]);
        assert_eq!(
            routes.incoming,
            BTreeMap::from([
                (4, Sender::Host("h4".to_string())),
                (5, Sender::Host("h5".to_string()))
            ])
        );
        let at = |period_ns| WallTick {
            period_ns,
            on_the_clock: true,
            phase_groups: None,
        };
        // Host b flying 4 and 5 sends both and takes 3's from the coordinator.
        let host_b = StateRoutes::new(
            Sender::Host("b".to_string()),
            &case2(),
            &set(&[4, 5]),
            |_| Sender::Coordinator,
        );
        assert_eq!(host_b.outgoing, vec![4, 5]);
        assert_eq!(host_b.incoming, BTreeMap::from([(3, Sender::Coordinator)]));
        assert_eq!(host_b.heard_by, vec![vec![3], vec![]]);
        assert_eq!(routes.heard_by, vec![vec![4]]);
        // Five agents at 1 kHz in six groups tick 167 us apart: agent 4's state may wait until
        // the crossing before agent 3's tick 833 us later, 5's (heard by the coordinator only)
        // until the crossing before a period; agent 3's goes at once (4 ticks 167 us after).
        let grouped = WallTick {
            phase_groups: Some(6),
            ..at(1_000_000)
        };
        let held: Vec<u64> = host_b
            .reaches(grouped, 5)
            .iter()
            .map(|r| r.hold_ns)
            .collect();
        let crossing = send_times::CROSSING_NS;
        assert_eq!(held, vec![833_333 - crossing, 1_000_000 - crossing]);
        assert_eq!(routes.reaches(grouped, 5), vec![Reach::to_reader(166_667)]);
        assert_eq!(routes.reaches(grouped, 5)[0].hold_ns, 0);
        assert_eq!(host_b.reaches(at(1_000_000), 5), vec![Reach::UNKNOWN; 2]);
        // A host named `coordinator` does not send as the coordinator.
        assert_ne!(
            frame_key("f", &Sender::Coordinator),
            frame_key("f", &Sender::Host("coordinator".to_string()))
        );
    }
}
