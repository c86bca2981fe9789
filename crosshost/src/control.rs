//! The host control words: what the coordinator asks of a `coordinator host` process, and how
//! it learns that the host process is there.
//!
//! Requests are Zenoh queries on `quadfleet-host/<host>/request` carrying JSON, answered by one
//! reply; the host process holds a liveliness token `quadfleet-host/<host>/alive` for as long as
//! it lives, so that the coordinator sees a host process that died, and tells of each of its
//! agents that ended on its own on `quadfleet-host/<host>/exits`. These keys are not iceoryx2
//! services: the link never carries them, and they exist before any fleet does.

use std::time::Duration;

use ipc_types::AgentStateMsg;
use serde::{Deserialize, Serialize};
use zenoh::handlers::FifoChannelHandler;
use zenoh::liveliness::LivelinessToken;
use zenoh::query::{Query, Queryable};
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

fn request_key(host: &str) -> String {
    format!("quadfleet-host/{host}/request")
}

fn alive_key(host: &str) -> String {
    format!("quadfleet-host/{host}/alive")
}

fn exits_key(host: &str) -> String {
    format!("quadfleet-host/{host}/exits")
}

fn coordinator_key(fleet: &str) -> String {
    format!("quadfleet-fleet/{fleet}/coordinator")
}

/// Held by the coordinator of `fleet` for as long as it flies it: how a host tells a fleet
/// whose coordinator went from one whose agents wait for their restart.
pub struct CoordinatorToken {
    _token: LivelinessToken,
}

/// Why this process could not declare itself the coordinator of a fleet.
#[derive(Debug, thiserror::Error)]
#[error("cannot declare this process the coordinator of fleet `{fleet}` over Zenoh: {reason}")]
pub struct DeclareCoordinatorError {
    fleet: String,
    reason: String,
}

/// Declare this process the coordinator of `fleet`.
pub fn declare_coordinator(
    session: &Session,
    fleet: &str,
) -> Result<CoordinatorToken, DeclareCoordinatorError> {
    session
        .liveliness()
        .declare_token(coordinator_key(fleet))
        .wait()
        .map(|token| CoordinatorToken { _token: token })
        .map_err(|e| DeclareCoordinatorError {
            fleet: fleet.to_string(),
            reason: e.to_string(),
        })
}

/// Whether the coordinator of `fleet` is there, waiting up to `timeout` to hear.
pub fn coordinator_alive(session: &Session, fleet: &str, timeout: Duration) -> bool {
    let Ok(replies) = session
        .liveliness()
        .get(coordinator_key(fleet))
        .timeout(timeout)
        .wait()
    else {
        return false;
    };
    matches!(replies.recv_timeout(timeout), Ok(Some(reply)) if reply.result().is_ok())
}

/// Start these agents of a fleet on the host.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LaunchRequest {
    pub fleet: String,
    /// The scenario's file name, for the host's copy of it.
    pub scenario_file_name: String,
    /// The scenario file's text: the host flies the very file the coordinator read.
    pub scenario_toml: String,
    /// The agents to start there (ids from 1).
    pub agents: Vec<usize>,
    /// The fleet's agents that fly on other hosts than this one.
    pub agents_elsewhere: Vec<usize>,
    /// The host process each of those agents flies on, by its name; an agent elsewhere that
    /// is not here flies beside the coordinator. Only that host's state frames may carry the
    /// agent's states ([`crate::states`]).
    #[serde(default)]
    pub agent_hosts: std::collections::BTreeMap<usize, String>,
    /// How the coordinator starts its own agents: interval log period, cores (round robin by
    /// agent id, the host's own cores), real-time settings.
    pub report_interval_s: f64,
    /// Simulated seconds per wall second: the link's period follows the wall tick.
    pub time_scale: f64,
    /// The fleet's phase groups, as its Start command gives them to the agents: the host's
    /// state bridge knows from them when the agents elsewhere read its agents' states
    /// (`crate::states`). `None` from a coordinator that does not say.
    #[serde(default)]
    pub phase_groups: Option<u32>,
    pub cores: Vec<usize>,
    pub fifo_priority: Option<i32>,
    pub lock_memory: bool,
    /// The agents' process number: 0 at the fleet's start; from 1 on they are restarts that
    /// rejoin the flying fleet (a host already flying the fleet starts them beside the others,
    /// ending an older process of the same agent first).
    #[serde(default)]
    pub incarnation: u32,
    /// In realtime, how long an agent may go without publishing its state before the host
    /// takes it for hung and kills it (the host watches its own agents: a cut network silences
    /// them only to the coordinator). `None`: no watch (lockstep).
    #[serde(default)]
    pub hang_timeout_s: Option<f64>,
    /// A secret of this flight, made by its coordinator ([`new_flight_key`]): a host takes a
    /// restart, a stop or a question for rows of the fleet only with it, so that another
    /// process holding the fleet's keys cannot stop or steer a fleet it did not launch.
    pub flight_key: String,
    /// Run the host probe beside the agents (one thread per core of theirs, one priority above
    /// them, at the fleet's period) and send its lateness home with their timing files.
    #[serde(default)]
    pub probe: bool,
}

impl LaunchRequest {
    /// Whether the fleet flies in real time: only a realtime fleet's agents are watched for
    /// hanging.
    pub fn realtime(&self) -> bool {
        self.hang_timeout_s.is_some()
    }

    /// A launch every check takes: agents 4 and 5 of a five-agent Case 2 on one core, at
    /// SCHED_FIFO 80 with locked memory. For the tests of what reads a launch, which change
    /// the one field they are about.
    pub fn example() -> LaunchRequest {
        LaunchRequest {
            fleet: "case2".to_string(),
            scenario_file_name: "case2.toml".to_string(),
            scenario_toml: "name = \"case2\"".to_string(),
            agents: vec![4, 5],
            agents_elsewhere: vec![1, 2, 3],
            agent_hosts: std::collections::BTreeMap::from([(3, "c".to_string())]),
            report_interval_s: 10.0,
            time_scale: 1.0,
            phase_groups: Some(6),
            cores: vec![0],
            fifo_priority: Some(80),
            lock_memory: true,
            incarnation: 0,
            hang_timeout_s: Some(0.5),
            flight_key: "0123456789abcdef0123456789abcdef".to_string(),
            probe: false,
        }
    }
}

/// A new flight key: 128 random bits, in hex.
pub fn new_flight_key() -> std::io::Result<String> {
    use std::io::Read;
    let mut bytes = [0u8; 16];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut bytes)?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// An agent of the host's fleet that ended without being asked to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AgentExit {
    pub fleet: String,
    pub agent: usize,
    /// Which process of the agent it was (see [`LaunchRequest::incarnation`]).
    pub incarnation: u32,
    /// How it ended, as the host's `wait` saw it ("signal: 9 (SIGKILL)", say).
    pub status: String,
    /// Why the host killed it when it did: it was hung ("no state for 1200 ms ...").
    #[serde(default)]
    pub hung: Option<String>,
}

/// What the coordinator asks of a host.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum HostRequest {
    /// Are you there, and are you free?
    Hello,
    Launch(LaunchRequest),
    /// Stop the fleet's agents, reap them and send back their timing files.
    Stop {
        fleet: String,
        flight_key: String,
    },
    /// Send process `incarnation` of agent `agent` a signal: a fault the coordinator injects
    /// on purpose (`--inject`), which only the agent's own host can cause.
    Signal {
        fleet: String,
        flight_key: String,
        agent: usize,
        incarnation: u32,
        signal: InjectedSignal,
    },
    /// The record rows of ticks `from_tick..=to_tick` that this host's agents published, as the
    /// host kept them: what the link lost on the way (a cut network overflows its inbox).
    Rows {
        fleet: String,
        flight_key: String,
        from_tick: u64,
        to_tick: u64,
    },
    /// What this host's agents' interval logs gained since the coordinator last heard: of each
    /// log (`agent-4.hlog`, a restart's `agent-4.r1.hlog`), the bytes past the length `held`
    /// says the coordinator has (none held: from the start), at most [`INTERVAL_LOG_PART`].
    IntervalLogs {
        fleet: String,
        flight_key: String,
        held: Vec<(String, u64)>,
    },
}

/// The most of one interval log a host sends in one answer: about 55 of an agent's report
/// intervals (each about 4.6 KB: five tagged histograms), so that an answer after a cut
/// catches up in a few rounds without one Zenoh reply of many megabytes.
pub const INTERVAL_LOG_PART: u64 = 256 * 1024;

/// Part of an interval log (text: tagged histograms in base64 and `#` comments), from byte
/// `from` of the host's file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogPart {
    pub name: String,
    pub from: u64,
    pub text: String,
}

/// The signals a coordinator may ask a host to send its agents: the injected faults.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum InjectedSignal {
    /// SIGKILL: the process dies.
    Kill,
    /// SIGSTOP: the process hangs without dying.
    Stop,
}

impl InjectedSignal {
    /// The signal's number.
    pub const fn number(self) -> i32 {
        match self {
            InjectedSignal::Kill => libc::SIGKILL,
            InjectedSignal::Stop => libc::SIGSTOP,
        }
    }

    /// Its name, as the faults spell it.
    pub const fn name(self) -> &'static str {
        match self {
            InjectedSignal::Kill => "SIGKILL",
            InjectedSignal::Stop => "SIGSTOP",
        }
    }
}

/// A file an agent wrote on the host (its timing histograms, interval log, link counts).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HostFile {
    pub name: String,
    pub bytes: Vec<u8>,
}

/// A host's answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum HostReply {
    /// Hello: the host's iceoryx2 domain and the fleet it flies now, if any.
    Here {
        domain: Option<String>,
        busy_with: Option<String>,
    },
    /// The agents were started, with their process ids.
    Launched { pids: Vec<(usize, u32)> },
    /// The agents were stopped and reaped: how each ended, and the files they left.
    Stopped {
        exits: Vec<(usize, String)>,
        files: Vec<HostFile>,
    },
    /// Rows: the rows kept, as [`encode_states`] wrote them.
    Rows { states: String },
    /// IntervalLogs: the new part of each log that grew.
    IntervalLogs { parts: Vec<LogPart> },
    /// The signal was sent.
    Signalled,
    /// The host would not or could not do it.
    Refused { reason: String },
}

/// Record rows for a [`HostReply::Rows`]: each state's bytes as they are in shared memory, in
/// hex. Bytes, not fields, so that every f64 comes back bit for bit; both ends run one build.
pub fn encode_states(states: &[AgentStateMsg]) -> String {
    let mut text = String::with_capacity(size_of_val(states) * 2);
    for state in states {
        // SAFETY: AgentStateMsg is #[repr(C)] plain data (integers and f64 only, no padding
        // between its 8-byte-aligned fields after the two u32), so its bytes are initialised.
        let bytes = unsafe {
            std::slice::from_raw_parts(
                (state as *const AgentStateMsg).cast::<u8>(),
                size_of::<AgentStateMsg>(),
            )
        };
        for byte in bytes {
            text.push(char::from(HEX[usize::from(byte >> 4)]));
            text.push(char::from(HEX[usize::from(byte & 0xf)]));
        }
    }
    text
}

const HEX: &[u8; 16] = b"0123456789abcdef";

// No padding anywhere in AgentStateMsg: every one of its bytes is a field's (see the SAFETY
// notes above).
const _: () = assert!(
    size_of::<AgentStateMsg>()
        == 2 * 4 + 3 * 8 + 8 * (ipc_types::PLANT_STATES + ipc_types::CHANNELS) + 2 * 8
);

/// The states [`encode_states`] wrote; `None` when `text` is not such a list.
pub fn decode_states(text: &str) -> Option<Vec<AgentStateMsg>> {
    let digits = text.as_bytes();
    let state_digits = size_of::<AgentStateMsg>() * 2;
    if !digits.len().is_multiple_of(state_digits) {
        return None;
    }
    let nibble = |digit: u8| HEX.iter().position(|h| *h == digit).map(|v| v as u8);
    let mut states = Vec::with_capacity(digits.len() / state_digits);
    let mut bytes = vec![0u8; size_of::<AgentStateMsg>()];
    for chunk in digits.chunks_exact(state_digits) {
        for (byte, pair) in bytes.iter_mut().zip(chunk.chunks_exact(2)) {
            *byte = (nibble(pair[0])? << 4) | nibble(pair[1])?;
        }
        // SAFETY: the buffer holds size_of::<AgentStateMsg>() bytes, and every bit pattern is a
        // valid AgentStateMsg (integers and f64 only); read_unaligned asks no alignment.
        states.push(unsafe { std::ptr::read_unaligned(bytes.as_ptr().cast::<AgentStateMsg>()) });
    }
    Some(states)
}

/// Why the coordinator got no usable answer from a host.
#[derive(Debug, thiserror::Error)]
pub enum AskError {
    #[error("host `{host}` did not answer within {seconds:.0} s (is `coordinator host --name {host}` running there, and can this machine reach its endpoint?)")]
    NoAnswer { host: String, seconds: f64 },
    #[error("host `{host}`: Zenoh: {reason}")]
    Zenoh { host: String, reason: String },
    #[error("host `{host}` answered something this build cannot read ({reason}): is it the same version?")]
    Decode { host: String, reason: String },
}

/// Ask `host` one thing and wait up to `timeout` for its answer.
pub fn ask(
    session: &Session,
    host: &str,
    request: &HostRequest,
    timeout: Duration,
) -> Result<HostReply, AskError> {
    ask_later(session, host, request, timeout)?.wait()
}

/// A question sent to a host whose answer is read later, without waiting for it: how a
/// coordinator that flies a fleet asks a host to restart an agent.
pub struct PendingAnswer {
    host: String,
    timeout: Duration,
    replies: FifoChannelHandler<zenoh::query::Reply>,
}

/// Send `host` one request; its answer, within `timeout`, is [`PendingAnswer::poll`]ed.
pub fn ask_later(
    session: &Session,
    host: &str,
    request: &HostRequest,
    timeout: Duration,
) -> Result<PendingAnswer, AskError> {
    let zenoh_error = |reason: String| AskError::Zenoh {
        host: host.to_string(),
        reason,
    };
    let payload = serde_json::to_vec(request).map_err(|e| zenoh_error(e.to_string()))?;
    // Dropped, not waited on, when the way to the host is full: a request's default (block)
    // held a flying coordinator's loop for Zenoh's 5 s `wait_before_close` when a host died
    // without closing its session. A dropped request is answered by the timeout.
    let replies = session
        .get(request_key(host))
        .payload(payload)
        .timeout(timeout)
        .congestion_control(zenoh::qos::CongestionControl::Drop)
        .wait()
        .map_err(|e| zenoh_error(e.to_string()))?;
    Ok(PendingAnswer {
        host: host.to_string(),
        timeout,
        replies,
    })
}

impl PendingAnswer {
    /// Wait for the host's answer, up to the question's timeout.
    pub fn wait(self) -> Result<HostReply, AskError> {
        let reply = self.replies.recv_timeout(self.timeout);
        self.read(reply.ok().flatten())
    }

    /// The host's answer once it is here, or the error once it cannot come; `None` meanwhile.
    pub fn poll(&self) -> Option<Result<HostReply, AskError>> {
        match self.replies.try_recv() {
            Ok(Some(reply)) => Some(self.read(Some(reply))),
            Ok(None) => None,
            // The reply channel closes empty when the query timed out.
            Err(_) => Some(self.read(None)),
        }
    }

    fn read(&self, reply: Option<zenoh::query::Reply>) -> Result<HostReply, AskError> {
        let Some(reply) = reply else {
            return Err(AskError::NoAnswer {
                host: self.host.clone(),
                seconds: self.timeout.as_secs_f64(),
            });
        };
        match reply.into_result() {
            Ok(sample) => {
                serde_json::from_slice(&sample.payload().to_bytes()).map_err(|e| AskError::Decode {
                    host: self.host.clone(),
                    reason: e.to_string(),
                })
            }
            Err(error) => Err(AskError::Zenoh {
                host: self.host.clone(),
                reason: String::from_utf8_lossy(&error.payload().to_bytes()).into_owned(),
            }),
        }
    }
}

/// Why a host process could not take its place.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("`{0}` cannot name a host: use 1 to 32 of a-z, 0-9, `_` or `-`")]
    HostName(String),
    #[error("a host called `{0}` already answers on this network")]
    Taken(String),
    #[error("Zenoh: {0}")]
    Zenoh(String),
}

/// A host process's side: its request queue, its liveliness token and its word on agents
/// that ended.
pub struct HostServer {
    queryable: Queryable<FifoChannelHandler<Query>>,
    exits: zenoh::pubsub::Publisher<'static>,
    _alive: LivelinessToken,
}

impl HostServer {
    /// Answer as `host` on `session`.
    pub fn declare(session: &Session, host: &str) -> Result<HostServer, ServeError> {
        if !scenario::hosts::is_host_name(host) {
            return Err(ServeError::HostName(host.to_string()));
        }
        let zenoh = |e: zenoh::Error| ServeError::Zenoh(e.to_string());
        let others = session
            .liveliness()
            .get(alive_key(host))
            .timeout(Duration::from_millis(500))
            .wait()
            .map_err(zenoh)?;
        if let Ok(Some(reply)) = others.recv_timeout(Duration::from_millis(500)) {
            if reply.result().is_ok() {
                return Err(ServeError::Taken(host.to_string()));
            }
        }
        let queryable = session
            .declare_queryable(request_key(host))
            .wait()
            .map_err(zenoh)?;
        let exits = session
            .declare_publisher(exits_key(host))
            .wait()
            .map_err(zenoh)?;
        let alive = session
            .liveliness()
            .declare_token(alive_key(host))
            .wait()
            .map_err(zenoh)?;
        Ok(HostServer {
            queryable,
            exits,
            _alive: alive,
        })
    }

    /// Tell the coordinator that an agent ended on its own (a word lost on the way shows
    /// there as an agent that fell silent).
    pub fn report_exit(&self, exit: &AgentExit) {
        if let Ok(bytes) = serde_json::to_vec(exit) {
            let _ = self.exits.put(bytes).wait();
        }
    }

    /// The next request, waiting up to `timeout`; a request that cannot be read is answered
    /// with a refusal here.
    pub fn next(&self, timeout: Duration) -> Option<(Query, HostRequest)> {
        let query = self.queryable.recv_timeout(timeout).ok()??;
        let bytes = query.payload().map(|p| p.to_bytes().into_owned());
        match bytes.as_deref().map(serde_json::from_slice::<HostRequest>) {
            Some(Ok(request)) => Some((query, request)),
            Some(Err(error)) => {
                answer(
                    &query,
                    &HostReply::Refused {
                        reason: format!("cannot read the request: {error}"),
                    },
                );
                None
            }
            None => {
                answer(
                    &query,
                    &HostReply::Refused {
                        reason: "an empty request".to_string(),
                    },
                );
                None
            }
        }
    }
}

/// Answer `query` (a failure to answer shows at the asker as no answer).
pub fn answer(query: &Query, reply: &HostReply) {
    if let Ok(bytes) = serde_json::to_vec(reply) {
        let _ = query.reply(query.key_expr().clone(), bytes).wait();
    }
}

/// The coordinator's watch on the hosts' liveliness tokens and on their agents' exits.
pub struct HostWatch {
    subscriber: zenoh::pubsub::Subscriber<FifoChannelHandler<zenoh::sample::Sample>>,
    exits: zenoh::pubsub::Subscriber<FifoChannelHandler<zenoh::sample::Sample>>,
}

/// A host process that appeared or went, or an agent of a host that ended.
#[derive(Debug, Clone, PartialEq)]
pub enum HostChange {
    Up(String),
    Gone(String),
    AgentExited { host: String, exit: AgentExit },
}

/// Why the coordinator could not watch the host processes (their tokens and their agents'
/// exits).
#[derive(Debug, thiserror::Error)]
#[error("cannot watch the host processes over Zenoh: {0}")]
pub struct WatchError(String);

impl HostWatch {
    pub fn declare(session: &Session) -> Result<HostWatch, WatchError> {
        let zenoh = |e: zenoh::Error| WatchError(e.to_string());
        let subscriber = session
            .liveliness()
            .declare_subscriber("quadfleet-host/*/alive")
            .wait()
            .map_err(zenoh)?;
        let exits = session
            .declare_subscriber(exits_key("*"))
            .wait()
            .map_err(zenoh)?;
        Ok(HostWatch { subscriber, exits })
    }

    /// The changes since the last call.
    pub fn changes(&self) -> Vec<HostChange> {
        let mut changes = Vec::new();
        while let Ok(Some(sample)) = self.subscriber.try_recv() {
            let key = sample.key_expr().as_str();
            let Some(host) = key
                .strip_prefix("quadfleet-host/")
                .and_then(|rest| rest.strip_suffix("/alive"))
            else {
                continue;
            };
            changes.push(match sample.kind() {
                SampleKind::Put => HostChange::Up(host.to_string()),
                SampleKind::Delete => HostChange::Gone(host.to_string()),
            });
        }
        while let Ok(Some(sample)) = self.exits.try_recv() {
            let key = sample.key_expr().as_str();
            let host = key
                .strip_prefix("quadfleet-host/")
                .and_then(|rest| rest.strip_suffix("/exits"));
            let exit = serde_json::from_slice::<AgentExit>(&sample.payload().to_bytes());
            if let (Some(host), Ok(exit)) = (host, exit) {
                changes.push(HostChange::AgentExited {
                    host: host.to_string(),
                    exit,
                });
            }
        }
        changes
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_and_replies_read_back() {
        let request = HostRequest::Launch(LaunchRequest {
            incarnation: 2,
            ..LaunchRequest::example()
        });
        let bytes = serde_json::to_vec(&request).expect("serialises");
        assert_eq!(
            serde_json::from_slice::<HostRequest>(&bytes).expect("reads back"),
            request
        );
    }

    #[test]
    fn states_read_back_bit_for_bit() {
        let mut state = AgentStateMsg::zeroed();
        state.agent_id = 5;
        state.tick = 1234;
        state.plant[2] = 0.1 + 0.2;
        state.integral[3] = -f64::MIN_POSITIVE;
        let mut other = state;
        other.agent_id = 4;
        other.control_effort = f64::MAX;
        let text = encode_states(&[state, other]);
        let back = decode_states(&text).expect("reads back");
        assert_eq!(back.len(), 2);
        assert_eq!((back[0].agent_id, back[0].tick), (5, 1234));
        assert_eq!(back[0].plant[2].to_bits(), state.plant[2].to_bits());
        assert_eq!(back[0].integral[3].to_bits(), state.integral[3].to_bits());
        assert_eq!(back[1].control_effort, f64::MAX);
        assert!(decode_states(&text[1..]).is_none());
        assert!(decode_states(&"zz".repeat(size_of::<AgentStateMsg>())).is_none());
    }
}
