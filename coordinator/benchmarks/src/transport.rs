//! `coordinator bench transport`: round trips of one message between two processes pinned to
//! two cores, over iceoryx2 and its peers, measured side by side in one invocation.
//!
//! The measuring side sends a ping carrying a sequence number and spins (or blocks, for the
//! event variant) until the pong with that number comes back; the round trip goes into an
//! hdrhistogram. The echoing side is this same executable started as `coordinator bench-peer`.
//!
//! The Zenoh tunnel (with the feature `cross-host`) is the way a fleet's states go from one host
//! to another: the echoing process runs in an iceoryx2 domain of its own, as a second host's
//! processes would, and each side drives iceoryx2's link over a Zenoh session on loopback, as
//! `coordinator run --hosts` and `coordinator host` do.

use std::net::UdpSocket;
use std::os::unix::net::UnixDatagram;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use iceoryx2::port::listener::ListenerWaitError;
use iceoryx2::prelude::*;
use runtime::rt;
use runtime::transport::{self, Ipc};

/// The ways a message can go from one side to the other and back.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Method {
    /// iceoryx2 publish-subscribe, both sides spinning on receive.
    Iceoryx2Polling,
    /// iceoryx2 publish-subscribe with an iceoryx2 event: each side blocks until notified.
    Iceoryx2Event,
    /// iceoryx2 blackboard (latest-value key/value store), both sides spinning.
    Iceoryx2Blackboard,
    /// Unix datagram socket, non-blocking, spinning.
    UnixSocket,
    /// UDP on loopback, non-blocking, spinning.
    Udp,
    /// crossbeam channel between two threads of one process, spinning.
    CrossbeamThreads,
    /// One cache line bounced between two pinned threads: the floor.
    CacheLine,
    /// iceoryx2 publish-subscribe between two iceoryx2 systems (two hosts' worth of processes)
    /// joined by iceoryx2's link over Zenoh on loopback, driven as a fleet across hosts drives
    /// it (needs the feature `cross-host`).
    Iceoryx2ZenohTunnel,
    /// Agent states between two iceoryx2 systems through the state bridge over Zenoh on
    /// loopback, as a fleet across hosts carries its state streams (one agent a side; the
    /// payload is a state message, whatever `--payload` says; needs the feature `cross-host`).
    Iceoryx2ZenohStates,
    /// Zenoh publish-subscribe itself between two processes, with the link's session settings
    /// on loopback, published express at data_high, reliable (Zenoh at its fastest): the engine
    /// under the tunnel, to judge the link against (needs the feature `cross-host`).
    Zenoh,
}

impl Method {
    pub const ALL: [Method; 10] = [
        Method::Iceoryx2Polling,
        Method::Iceoryx2Event,
        Method::Iceoryx2Blackboard,
        Method::UnixSocket,
        Method::Udp,
        Method::CrossbeamThreads,
        Method::CacheLine,
        Method::Iceoryx2ZenohTunnel,
        Method::Iceoryx2ZenohStates,
        Method::Zenoh,
    ];

    /// The methods this build can measure: Zenoh's only with the feature `cross-host`.
    pub fn available() -> Vec<Method> {
        Method::ALL
            .into_iter()
            .filter(|&method| !method.needs_zenoh() || cfg!(feature = "cross-host"))
            .collect()
    }

    fn needs_zenoh(self) -> bool {
        matches!(
            self,
            Method::Iceoryx2ZenohTunnel | Method::Iceoryx2ZenohStates | Method::Zenoh
        )
    }

    pub fn name(self) -> &'static str {
        match self {
            Method::Iceoryx2Polling => "iceoryx2-polling",
            Method::Iceoryx2Event => "iceoryx2-event",
            Method::Iceoryx2Blackboard => "iceoryx2-blackboard",
            Method::UnixSocket => "unix-socket",
            Method::Udp => "udp",
            Method::CrossbeamThreads => "crossbeam-threads",
            Method::CacheLine => "cache-line",
            Method::Iceoryx2ZenohTunnel => "iceoryx2-zenoh-tunnel",
            Method::Iceoryx2ZenohStates => "iceoryx2-zenoh-states",
            Method::Zenoh => "zenoh",
        }
    }

    /// Whether the echo side is an iceoryx2 system of its own (another host's worth of
    /// processes), joined to the measuring side's over Zenoh.
    fn in_two_domains(self) -> bool {
        matches!(
            self,
            Method::Iceoryx2ZenohTunnel | Method::Iceoryx2ZenohStates
        )
    }

    fn crosses_processes(self) -> bool {
        !matches!(self, Method::CrossbeamThreads | Method::CacheLine)
    }
}

/// Payload sizes offered, in bytes (multiples of 8; 168 is one agent-state message).
pub const PAYLOAD_SIZES: [usize; 4] = [64, 168, 1024, 4096];

/// A payload of `W` 64-bit words; word 0 carries the sequence number.
#[derive(Debug, Clone, Copy)]
#[repr(C)]
pub struct Payload<const W: usize>([u64; W]);

// SAFETY: a plain array of integers, no pointers, `repr(C)`.
unsafe impl<const W: usize> ZeroCopySend for Payload<W> {}

impl<const W: usize> Default for Payload<W> {
    fn default() -> Self {
        Payload([0; W])
    }
}

/// Why a transport bench could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error("{method}: {message}")]
    Method {
        method: &'static str,
        message: String,
    },
    #[error("payload of {0} bytes is not offered; choose one of 64, 168, 1024, 4096")]
    PayloadSize(usize),
    #[error("starting the echo process: {0}")]
    Spawn(std::io::Error),
}

/// Why one endpoint of a transport could not go on.
#[derive(Debug, thiserror::Error)]
pub enum EndpointError {
    #[error("the other side never answered")]
    NeverAnswered,
    #[error("the other side went silent")]
    Silent,
    /// A signal (Ctrl-C) cut a wait short: the caller stops measuring.
    #[error("interrupted")]
    Interrupted,
    #[error("{address}: {source}")]
    Bind {
        address: String,
        source: std::io::Error,
    },
    #[error("connect {0}: the other side never bound it")]
    NeverBound(String),
    #[error("runs within one process")]
    InProcess,
    #[error("payload of {0} bytes is not offered")]
    PayloadSize(usize),
    #[error("{}", hosts::NOT_BUILT)]
    NotBuilt,
    /// What the transport itself refused (iceoryx2, the socket, the channel).
    #[error(transparent)]
    Backend(Box<dyn std::error::Error + Send + Sync>),
}

impl EndpointError {
    fn backend(error: impl std::error::Error + Send + Sync + 'static) -> Self {
        EndpointError::Backend(Box::new(error))
    }
}

fn fail(method: Method, message: impl std::fmt::Display) -> BenchError {
    BenchError::Method {
        method: method.name(),
        message: message.to_string(),
    }
}

/// Settings of one transport bench.
#[derive(Debug, Clone)]
pub struct TransportBench {
    pub samples: u64,
    pub warmup: u64,
    pub payload_bytes: usize,
    /// Measuring side's core and echoing side's core.
    pub cores: (usize, usize),
    /// `coordinator` executable, started again as the echo peer.
    pub peer_binary: PathBuf,
    /// Unique tag for service names and socket paths.
    pub tag: String,
    /// Hold /dev/cpu_dma_latency at 0 during the bench.
    pub hold_dma_latency: bool,
    /// The Zenoh tunnel's link round when nothing arrives from the other side: what a side
    /// publishes waits for the next round (a fleet at 1 kHz uses 250 us).
    pub link_period: Duration,
}

/// Which side a process plays.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    Measure,
    Echo,
}

fn ping_pong_names(tag: &str) -> (String, String) {
    (
        format!("{}bench-{tag}/ping", ipc_types::names::PREFIX),
        format!("{}bench-{tag}/pong", ipc_types::names::PREFIX),
    )
}

fn socket_paths(tag: &str) -> (PathBuf, PathBuf) {
    let dir = std::env::temp_dir();
    (
        dir.join(format!("quadfleet-bench-{tag}-measure.sock")),
        dir.join(format!("quadfleet-bench-{tag}-echo.sock")),
    )
}

/// The end of a run: the echo side stops when it sees this sequence number.
const STOP: u64 = u64::MAX;
/// How long either side waits for the other before giving up.
const PEER_TIMEOUT: Duration = Duration::from_secs(20);

/// One message exchange endpoint, whatever the transport.
trait Endpoint {
    fn send(&mut self, sequence: u64) -> Result<(), EndpointError>;
    /// Wait for a message; returns its sequence number.
    fn receive(&mut self) -> Result<u64, EndpointError>;
    /// A message if one is waiting.
    fn try_receive(&mut self) -> Result<Option<u64>, EndpointError>;
}

/// The handshake's sequence number (a blackboard's initial 0 would not count as news).
const HELLO: u64 = u64::MAX - 1;

/// Until the other side answers: datagrams sent before it was bound are lost, so ping again
/// every 10 ms.
fn handshake(endpoint: &mut dyn Endpoint) -> Result<(), EndpointError> {
    let deadline = Instant::now() + PEER_TIMEOUT;
    while Instant::now() < deadline {
        endpoint.send(HELLO)?;
        let resend = Instant::now() + Duration::from_millis(10);
        while Instant::now() < resend {
            if endpoint.try_receive()? == Some(HELLO) {
                return Ok(());
            }
        }
    }
    Err(EndpointError::NeverAnswered)
}

struct Iceoryx2Endpoint<const W: usize> {
    _node: Node<Ipc>,
    publisher: transport::Pub<Payload<W>>,
    subscriber: transport::Sub<Payload<W>>,
    /// Blocking variant: notify after send, wait before receive.
    event: Option<(
        iceoryx2::port::notifier::Notifier<Ipc>,
        iceoryx2::port::listener::Listener<Ipc>,
    )>,
    /// Sleep this long between two looks instead of spinning.
    nap: Option<Duration>,
    deadline: Instant,
}

impl<const W: usize> Iceoryx2Endpoint<W> {
    /// `link_ports`: each service also takes a publisher and a subscriber of the link to
    /// another iceoryx2 system.
    fn new(tag: &str, side: Side, blocking: bool, link_ports: bool) -> Result<Self, EndpointError> {
        let (ping, pong) = ping_pong_names(tag);
        let (out_name, in_name) = match side {
            Side::Measure => (ping, pong),
            Side::Echo => (pong, ping),
        };
        let node =
            transport::create_node(&format!("{out_name}-node")).map_err(EndpointError::backend)?;
        let open = |name: &str| -> Result<transport::Service<Payload<W>>, EndpointError> {
            let service_name = ServiceName::new(name).map_err(EndpointError::backend)?;
            node.service_builder(&service_name)
                .publish_subscribe::<Payload<W>>()
                .max_publishers(1 + usize::from(link_ports))
                .max_subscribers(1 + usize::from(link_ports))
                .subscriber_max_buffer_size(1)
                .history_size(0)
                .enable_safe_overflow(true)
                .open_or_create()
                .map_err(EndpointError::backend)
        };
        let out_service = open(&out_name)?;
        let in_service = open(&in_name)?;
        let publisher =
            transport::publisher(&out_service, &out_name).map_err(EndpointError::backend)?;
        let subscriber =
            transport::subscriber(&in_service, &in_name, 1).map_err(EndpointError::backend)?;
        let event = if blocking {
            let event = |name: &str| -> Result<_, EndpointError> {
                let service_name =
                    ServiceName::new(&format!("{name}-event")).map_err(EndpointError::backend)?;
                node.service_builder(&service_name)
                    .event()
                    .open_or_create()
                    .map_err(EndpointError::backend)
            };
            let notifier = event(&out_name)?
                .notifier_builder()
                .create()
                .map_err(EndpointError::backend)?;
            let listener = event(&in_name)?
                .listener_builder()
                .create()
                .map_err(EndpointError::backend)?;
            Some((notifier, listener))
        } else {
            None
        };
        Ok(Self {
            _node: node,
            publisher,
            subscriber,
            event,
            nap: None,
            deadline: Instant::now() + PEER_TIMEOUT,
        })
    }
}

impl<const W: usize> Endpoint for Iceoryx2Endpoint<W> {
    fn send(&mut self, sequence: u64) -> Result<(), EndpointError> {
        let mut payload = Payload::<W>::default();
        payload.0[0] = sequence;
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(EndpointError::backend)?;
        sample
            .write_payload(payload)
            .send()
            .map_err(EndpointError::backend)?;
        if let Some((notifier, _)) = &self.event {
            notifier.notify().map_err(EndpointError::backend)?;
        }
        Ok(())
    }

    fn receive(&mut self) -> Result<u64, EndpointError> {
        let mut spins = 0u64;
        loop {
            if let Some(sample) = self.subscriber.receive().map_err(EndpointError::backend)? {
                self.deadline = Instant::now() + PEER_TIMEOUT;
                return Ok(sample.payload().0[0]);
            }
            if let Some((_, listener)) = &self.event {
                match listener.timed_wait(|_| {}, Duration::from_millis(100)) {
                    Ok(_) => {}
                    Err(ListenerWaitError::InterruptSignal) => {
                        return Err(EndpointError::Interrupted)
                    }
                    Err(error) => return Err(EndpointError::backend(error)),
                }
            }
            if let Some(nap) = self.nap {
                std::thread::sleep(nap);
            }
            spins += 1;
            if spins.is_multiple_of(1 << 16) && Instant::now() > self.deadline {
                return Err(EndpointError::Silent);
            }
        }
    }

    fn try_receive(&mut self) -> Result<Option<u64>, EndpointError> {
        next_sequence(&self.subscriber, |payload| payload.0[0])
    }
}

/// The sequence number of the next sample waiting on `subscriber`, read by `sequence_of`.
fn next_sequence<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend>(
    subscriber: &transport::Sub<T>,
    sequence_of: impl Fn(&T) -> u64,
) -> Result<Option<u64>, EndpointError> {
    Ok(subscriber
        .receive()
        .map_err(EndpointError::backend)?
        .map(|sample| sequence_of(sample.payload())))
}

/// The blackboard has one entry per direction; a new value is seen by its changed sequence.
struct BlackboardEndpoint<const W: usize> {
    _node: Node<Ipc>,
    _services: (
        iceoryx2::service::port_factory::blackboard::PortFactory<Ipc, u64>,
        iceoryx2::service::port_factory::blackboard::PortFactory<Ipc, u64>,
    ),
    writer: iceoryx2::port::writer::EntryHandleMut<Ipc, u64, Payload<W>>,
    reader: iceoryx2::port::reader::EntryHandle<Ipc, u64, Payload<W>>,
    last_seen: u64,
    deadline: Instant,
}

impl<const W: usize> BlackboardEndpoint<W> {
    fn new(tag: &str, side: Side) -> Result<Self, EndpointError> {
        // A blackboard has one writer: each side writes its own board and reads the other's.
        let (ping, pong) = ping_pong_names(tag);
        let (own_name, other_name) = match side {
            Side::Measure => (format!("{ping}-blackboard"), format!("{pong}-blackboard")),
            Side::Echo => (format!("{pong}-blackboard"), format!("{ping}-blackboard")),
        };
        let node =
            transport::create_node(&format!("{own_name}-node")).map_err(EndpointError::backend)?;
        let name = |n: &str| ServiceName::new(n).map_err(EndpointError::backend);
        let own = node
            .service_builder(&name(&own_name)?)
            .blackboard_creator::<u64>()
            .add::<Payload<W>>(0, Payload::default())
            .create()
            .map_err(EndpointError::backend)?;
        let deadline = Instant::now() + PEER_TIMEOUT;
        let other = loop {
            match node
                .service_builder(&name(&other_name)?)
                .blackboard_opener::<u64>()
                .open()
            {
                Ok(service) => break service,
                Err(e) if Instant::now() > deadline => return Err(EndpointError::backend(e)),
                Err(_) => std::thread::sleep(Duration::from_millis(5)),
            }
        };
        let writer = own
            .writer_builder()
            .create()
            .map_err(EndpointError::backend)?;
        let reader = other
            .reader_builder()
            .create()
            .map_err(EndpointError::backend)?;
        let writer = writer
            .entry::<Payload<W>>(&0)
            .map_err(EndpointError::backend)?;
        let reader = reader
            .entry::<Payload<W>>(&0)
            .map_err(EndpointError::backend)?;
        Ok(Self {
            _node: node,
            _services: (own, other),
            writer,
            reader,
            last_seen: 0,
            deadline: Instant::now() + PEER_TIMEOUT,
        })
    }
}

impl<const W: usize> Endpoint for BlackboardEndpoint<W> {
    fn send(&mut self, sequence: u64) -> Result<(), EndpointError> {
        let mut payload = Payload::<W>::default();
        payload.0[0] = sequence;
        self.writer.update_with_copy(payload);
        Ok(())
    }

    fn receive(&mut self) -> Result<u64, EndpointError> {
        let mut spins = 0u64;
        loop {
            let sequence = self.reader.get().0[0];
            if sequence != self.last_seen {
                self.last_seen = sequence;
                self.deadline = Instant::now() + PEER_TIMEOUT;
                return Ok(sequence);
            }
            spins += 1;
            if spins.is_multiple_of(1 << 16) && Instant::now() > self.deadline {
                return Err(EndpointError::Silent);
            }
            std::hint::spin_loop();
        }
    }

    fn try_receive(&mut self) -> Result<Option<u64>, EndpointError> {
        let sequence = self.reader.get().0[0];
        if sequence != self.last_seen {
            self.last_seen = sequence;
            return Ok(Some(sequence));
        }
        Ok(None)
    }
}

/// A non-blocking datagram socket of either family.
enum Datagram {
    Unix(UnixDatagram),
    Udp(UdpSocket),
}

struct SocketEndpoint {
    socket: Datagram,
    buffer: Vec<u8>,
    deadline: Instant,
}

impl SocketEndpoint {
    fn unix(tag: &str, side: Side) -> Result<Self, EndpointError> {
        let (measure_path, echo_path) = socket_paths(tag);
        let (own, peer) = match side {
            Side::Measure => (&measure_path, &echo_path),
            Side::Echo => (&echo_path, &measure_path),
        };
        let _ = std::fs::remove_file(own);
        let socket = UnixDatagram::bind(own).map_err(|source| EndpointError::Bind {
            address: own.display().to_string(),
            source,
        })?;
        let deadline = Instant::now() + PEER_TIMEOUT;
        while socket.connect(peer).is_err() {
            if Instant::now() > deadline {
                return Err(EndpointError::NeverBound(peer.display().to_string()));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        socket
            .set_nonblocking(true)
            .map_err(EndpointError::backend)?;
        Ok(Self {
            socket: Datagram::Unix(socket),
            buffer: Vec::new(),
            deadline: Instant::now() + PEER_TIMEOUT,
        })
    }

    /// The measuring side binds `port_base`, the echo side `port_base + 1`, on 127.0.0.1.
    fn udp(port_base: u16, side: Side) -> Result<Self, EndpointError> {
        let (own, peer) = match side {
            Side::Measure => (port_base, port_base + 1),
            Side::Echo => (port_base + 1, port_base),
        };
        let socket = UdpSocket::bind(("127.0.0.1", own)).map_err(|source| EndpointError::Bind {
            address: format!("127.0.0.1:{own}"),
            source,
        })?;
        socket
            .connect(("127.0.0.1", peer))
            .map_err(EndpointError::backend)?;
        socket
            .set_nonblocking(true)
            .map_err(EndpointError::backend)?;
        Ok(Self {
            socket: Datagram::Udp(socket),
            buffer: Vec::new(),
            deadline: Instant::now() + PEER_TIMEOUT,
        })
    }

    fn with_payload(mut self, payload_bytes: usize) -> Self {
        self.buffer = vec![0u8; payload_bytes];
        self
    }
}

impl Endpoint for SocketEndpoint {
    fn send(&mut self, sequence: u64) -> Result<(), EndpointError> {
        self.buffer[..8].copy_from_slice(&sequence.to_le_bytes());
        loop {
            let sent = match &self.socket {
                Datagram::Unix(s) => s.send(&self.buffer),
                Datagram::Udp(s) => s.send(&self.buffer),
            };
            match sent {
                Ok(_) => return Ok(()),
                // The peer is not bound yet (connection refused) or its queue is full.
                Err(_) if Instant::now() < self.deadline => std::hint::spin_loop(),
                Err(e) => return Err(EndpointError::backend(e)),
            }
        }
    }

    fn receive(&mut self) -> Result<u64, EndpointError> {
        let mut spins = 0u64;
        loop {
            let received = match &self.socket {
                Datagram::Unix(s) => s.recv(&mut self.buffer),
                Datagram::Udp(s) => s.recv(&mut self.buffer),
            };
            match received {
                Ok(n) if n >= 8 => {
                    self.deadline = Instant::now() + PEER_TIMEOUT;
                    let mut word = [0u8; 8];
                    word.copy_from_slice(&self.buffer[..8]);
                    return Ok(u64::from_le_bytes(word));
                }
                Ok(_) => {}
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => {}
                Err(e) => return Err(EndpointError::backend(e)),
            }
            spins += 1;
            if spins.is_multiple_of(1 << 14) && Instant::now() > self.deadline {
                return Err(EndpointError::Silent);
            }
        }
    }

    fn try_receive(&mut self) -> Result<Option<u64>, EndpointError> {
        let received = match &self.socket {
            Datagram::Unix(s) => s.recv(&mut self.buffer),
            Datagram::Udp(s) => s.recv(&mut self.buffer),
        };
        match received {
            Ok(n) if n >= 8 => {
                let mut word = [0u8; 8];
                word.copy_from_slice(&self.buffer[..8]);
                Ok(Some(u64::from_le_bytes(word)))
            }
            Ok(_) => Ok(None),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::ConnectionRefused
                ) =>
            {
                Ok(None)
            }
            Err(e) => Err(EndpointError::backend(e)),
        }
    }
}

fn port_base(tag: &str) -> u16 {
    // A port pair derived from the tag (which holds our pid), in the dynamic range: 8000
    // pairs from 49152 up, the last ending at 65151 (16000 pairs overflowed a u16).
    let hash = tag
        .bytes()
        .fold(0u32, |h, b| h.wrapping_mul(31).wrapping_add(b as u32));
    49152 + (hash % 8000) as u16 * 2
}

fn endpoint<const W: usize>(
    method: Method,
    tag: &str,
    side: Side,
    link_period: Duration,
) -> Result<Box<dyn Endpoint>, EndpointError> {
    let bytes = W * 8;
    Ok(match method {
        Method::Iceoryx2Polling => Box::new(Iceoryx2Endpoint::<W>::new(tag, side, false, false)?),
        Method::Iceoryx2Event => Box::new(Iceoryx2Endpoint::<W>::new(tag, side, true, false)?),
        Method::Iceoryx2Blackboard => Box::new(BlackboardEndpoint::<W>::new(tag, side)?),
        Method::UnixSocket => Box::new(SocketEndpoint::unix(tag, side)?.with_payload(bytes)),
        Method::Udp => Box::new(SocketEndpoint::udp(port_base(tag), side)?.with_payload(bytes)),
        Method::CrossbeamThreads | Method::CacheLine => return Err(EndpointError::InProcess),
        #[cfg(feature = "cross-host")]
        Method::Iceoryx2ZenohTunnel => {
            Box::new(tunnel::TunnelEndpoint::<W>::new(tag, side, link_period)?)
        }
        #[cfg(feature = "cross-host")]
        Method::Iceoryx2ZenohStates => {
            Box::new(tunnel::StatesEndpoint::new(tag, side, link_period)?)
        }
        #[cfg(feature = "cross-host")]
        Method::Zenoh => Box::new(tunnel::ZenohEndpoint::new(tag, side, bytes)?),
        #[cfg(not(feature = "cross-host"))]
        Method::Iceoryx2ZenohTunnel | Method::Iceoryx2ZenohStates | Method::Zenoh => {
            let _ = link_period;
            return Err(EndpointError::NotBuilt);
        }
    })
}

fn endpoint_sized(
    method: Method,
    tag: &str,
    side: Side,
    payload_bytes: usize,
    link_period: Duration,
) -> Result<Box<dyn Endpoint>, EndpointError> {
    match payload_bytes {
        64 => endpoint::<8>(method, tag, side, link_period),
        168 => endpoint::<21>(method, tag, side, link_period),
        1024 => endpoint::<128>(method, tag, side, link_period),
        4096 => endpoint::<512>(method, tag, side, link_period),
        other => Err(EndpointError::PayloadSize(other)),
    }
}

/// The iceoryx2 domain of the echo side across the Zenoh tunnel: a second host's, made for
/// this bench.
fn echo_domain(tag: &str) -> String {
    format!("{tag}-echo")
}

/// What the echo process is asked to do (`coordinator bench-peer`'s flags).
#[derive(Debug, Clone)]
pub struct PeerRequest {
    pub method: Method,
    pub tag: String,
    pub payload_bytes: usize,
    pub core: usize,
    pub link_period: Duration,
}

/// The echo side, run as `coordinator bench-peer`: return every ping until STOP.
pub fn run_peer(request: &PeerRequest) -> Result<(), BenchError> {
    let method = request.method;
    let _ = rt::pin_to_core(request.core);
    let mut endpoint = endpoint_sized(
        method,
        &request.tag,
        Side::Echo,
        request.payload_bytes,
        request.link_period,
    )
    .map_err(|e| fail(method, e))?;
    loop {
        let sequence = match endpoint.receive() {
            Ok(sequence) => sequence,
            // Ctrl-C reaches the echo too: it ends as the measuring side does.
            Err(EndpointError::Interrupted) => return Ok(()),
            Err(e) => return Err(fail(method, e)),
        };
        if sequence == STOP {
            return Ok(());
        }
        endpoint.send(sequence).map_err(|e| fail(method, e))?;
    }
}

fn new_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("constant bounds are valid")
}

/// Measure round trips between this process and a spawned echo process.
fn measure_across_processes(
    method: Method,
    bench: &TransportBench,
) -> Result<Histogram<u64>, BenchError> {
    let mut command = Command::new(&bench.peer_binary);
    command
        .args(["bench-peer", method.name(), "--tag", &bench.tag])
        .args(["--payload-bytes", &bench.payload_bytes.to_string()])
        .args(["--core", &bench.cores.1.to_string()])
        .arg(format!("--link-period={}ns", bench.link_period.as_nanos()))
        .stdin(Stdio::null());
    if method.in_two_domains() {
        command.env(transport::DOMAIN_VARIABLE, echo_domain(&bench.tag));
    }
    let mut peer: Child = command.spawn().map_err(BenchError::Spawn)?;
    let result = (|| {
        let mut endpoint = endpoint_sized(
            method,
            &bench.tag,
            Side::Measure,
            bench.payload_bytes,
            bench.link_period,
        )
        .map_err(|e| fail(method, e))?;
        handshake(endpoint.as_mut()).map_err(|e| fail(method, e))?;
        let mut histogram = new_histogram();
        'measure: for sequence in 1..=bench.warmup + bench.samples {
            // Ctrl-C: the method is not measured to its end (the caller drops it).
            if sequence % 1024 == 0 && rt::termination_requested() {
                break;
            }
            let sent_ns = rt::monotonic_ns();
            endpoint.send(sequence).map_err(|e| fail(method, e))?;
            loop {
                match endpoint.receive() {
                    Ok(got) if got == sequence => break,
                    Ok(_) => {}
                    Err(EndpointError::Interrupted) => break 'measure,
                    Err(e) => return Err(fail(method, e)),
                }
            }
            if sequence > bench.warmup {
                histogram.saturating_record((rt::monotonic_ns() - sent_ns).max(1));
            }
        }
        let _ = endpoint.send(STOP);
        Ok(histogram)
    })();
    let deadline = Instant::now() + Duration::from_secs(2);
    while Instant::now() < deadline {
        if let Ok(Some(_)) = peer.try_wait() {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let _ = peer.kill();
    let _ = peer.wait();
    if method == Method::UnixSocket {
        let (a, b) = socket_paths(&bench.tag);
        let _ = std::fs::remove_file(a);
        let _ = std::fs::remove_file(b);
    }
    if method.in_two_domains() {
        transport::remove_ended_domain(&echo_domain(&bench.tag));
    }
    result
}

/// Two pinned threads of this process.
fn measure_threads(method: Method, bench: &TransportBench) -> Result<Histogram<u64>, BenchError> {
    let total = bench.warmup + bench.samples;
    let echo_core = bench.cores.1;
    let mut histogram = new_histogram();
    match method {
        Method::CacheLine => {
            // Even values from the measuring side, odd from the echo side.
            let line = Arc::new(AtomicU64::new(0));
            let echo_line = Arc::clone(&line);
            let echo = std::thread::spawn(move || {
                let _ = rt::pin_to_core(echo_core);
                for i in 0..total {
                    while echo_line.load(Ordering::Acquire) != 2 * i + 1 {
                        std::hint::spin_loop();
                    }
                    echo_line.store(2 * i + 2, Ordering::Release);
                }
            });
            for i in 0..total {
                let sent_ns = rt::monotonic_ns();
                line.store(2 * i + 1, Ordering::Release);
                while line.load(Ordering::Acquire) != 2 * i + 2 {
                    std::hint::spin_loop();
                }
                if i >= bench.warmup {
                    histogram.saturating_record((rt::monotonic_ns() - sent_ns).max(1));
                }
            }
            let _ = echo.join();
        }
        Method::CrossbeamThreads => {
            let words = bench.payload_bytes / 8;
            let (ping_tx, ping_rx) = crossbeam::channel::bounded::<Vec<u64>>(1);
            let (pong_tx, pong_rx) = crossbeam::channel::bounded::<Vec<u64>>(1);
            let echo = std::thread::spawn(move || {
                let _ = rt::pin_to_core(echo_core);
                for _ in 0..total {
                    let message = loop {
                        if let Ok(m) = ping_rx.try_recv() {
                            break m;
                        }
                        std::hint::spin_loop();
                    };
                    if pong_tx.send(message).is_err() {
                        return;
                    }
                }
            });
            // One buffer goes back and forth: the payload is moved, not reallocated.
            let mut buffer = vec![0u64; words.max(1)];
            for i in 0..total {
                buffer[0] = i;
                let sent_ns = rt::monotonic_ns();
                ping_tx.send(buffer).map_err(|e| fail(method, e))?;
                buffer = loop {
                    if let Ok(m) = pong_rx.try_recv() {
                        break m;
                    }
                    std::hint::spin_loop();
                };
                if i >= bench.warmup {
                    histogram.saturating_record((rt::monotonic_ns() - sent_ns).max(1));
                }
            }
            let _ = echo.join();
        }
        _ => return Err(fail(method, "crosses processes")),
    }
    Ok(histogram)
}

/// Measure `methods` one after the other in this invocation.
pub fn run_transport_bench(
    bench: &TransportBench,
    methods: &[Method],
    mut on_method: impl FnMut(Method),
) -> Result<Vec<(Method, Histogram<u64>)>, BenchError> {
    if !PAYLOAD_SIZES.contains(&bench.payload_bytes) {
        return Err(BenchError::PayloadSize(bench.payload_bytes));
    }
    // Before any echo process starts for it: a method this build cannot measure.
    if let Some(&method) = methods.iter().find(|m| !Method::available().contains(m)) {
        return Err(fail(method, EndpointError::NotBuilt));
    }
    let _ = rt::pin_to_core(bench.cores.0);
    let _dma = bench.hold_dma_latency.then(hold_dma_latency);
    let mut results = Vec::with_capacity(methods.len());
    for &method in methods {
        // Ctrl-C (when the caller routes it to the flag): keep the methods measured so far.
        if rt::termination_requested() {
            break;
        }
        on_method(method);
        let histogram = if method.crosses_processes() {
            measure_across_processes(method, bench)?
        } else {
            measure_threads(method, bench)?
        };
        // A method cut short by Ctrl-C is not reported as measured.
        if rt::termination_requested() {
            break;
        }
        results.push((method, histogram));
    }
    transport::clean_stale_resources();
    Ok(results)
}

/// The Zenoh tunnel's endpoint: iceoryx2 ports in this process's domain and the link that
/// carries their services to the other side's domain.
#[cfg(feature = "cross-host")]
mod tunnel {
    use super::*;
    use crosshost::link::{FleetLink, StateCrossing};
    use crosshost::session::{self, Endpoints, Security};
    use crosshost::states::{Sender, StateRoutes, WallTick};
    use ipc_types::AgentStateMsg;
    use runtime::transport::{FleetServices, FleetSizing};

    /// How long each side sleeps between two looks for the other's message.
    pub(super) const TUNNEL_NAP: Duration = Duration::from_micros(20);

    /// The bench's services are `quadfleet/bench-<tag>/...`: the fleet the link carries.
    fn bench_fleet(tag: &str) -> String {
        format!("bench-{tag}")
    }

    pub(super) struct TunnelEndpoint<const W: usize> {
        // Declared first, dropped first: the link stops before the ports it bridges go.
        _link: FleetLink,
        ports: Iceoryx2Endpoint<W>,
    }

    impl<const W: usize> TunnelEndpoint<W> {
        /// The measuring side listens on a loopback port derived from the tag, the echo side
        /// connects to it.
        pub(super) fn new(
            tag: &str,
            side: Side,
            link_period: Duration,
        ) -> Result<Self, EndpointError> {
            // Both sides create both services, with the same limits, before their links start:
            // a service the link finds only on the other side is mirrored with iceoryx2's
            // default limits.
            let mut ports = Iceoryx2Endpoint::<W>::new(tag, side, false, true)?;
            // The link's and Zenoh's threads share the two cores with these sides: a side that
            // spun would starve its own link (a round trip took 16 ms so). Agents sleep
            // between ticks likewise.
            ports.nap = Some(TUNNEL_NAP);
            let host = match side {
                Side::Measure => "measure",
                Side::Echo => "echo",
            };
            let endpoints = loopback(tag, side, 0);
            let session = session::open(&endpoints).map_err(EndpointError::backend)?;
            let link = FleetLink::start(
                session,
                &bench_fleet(tag),
                host,
                StateCrossing::ByLink,
                link_period,
                None,
            )
            .map_err(EndpointError::backend)?;
            Ok(Self { _link: link, ports })
        }
    }

    /// Agent states through the state bridge: the measuring side flies agent 1 of fleet
    /// `bench-<tag>` as the coordinator would, the echo side agent 2 as host `echo`.
    pub(super) struct StatesEndpoint {
        // Declared first, dropped first: the link stops before the ports it bridges go.
        _link: FleetLink,
        publisher: transport::Pub<AgentStateMsg>,
        subscriber: transport::Sub<AgentStateMsg>,
        agent_id: u32,
        deadline: Instant,
        _node: Node<Ipc>,
    }

    impl StatesEndpoint {
        pub(super) fn new(
            tag: &str,
            side: Side,
            link_period: Duration,
        ) -> Result<Self, EndpointError> {
            let fleet = bench_fleet(tag);
            let echo = Sender::Host("echo".to_string());
            let (host, here, own, other, other_sender) = match side {
                Side::Measure => ("measure", Sender::Coordinator, 1, 2, echo),
                Side::Echo => ("echo", echo, 2, 1, Sender::Coordinator),
            };
            let sizing = FleetSizing {
                agent_count: 2,
                max_listeners_per_agent: 1,
            };
            let node = transport::create_node(&format!("{}-states", ping_pong_names(tag).0))
                .map_err(EndpointError::backend)?;
            let services = FleetServices {
                node: &node,
                fleet: &fleet,
                sizing,
            };
            let name = |agent| ipc_types::names::agent_state(&fleet, agent);
            // Both services exist before the link starts, as a fleet's do.
            let out_service = services.agent_state(own).map_err(EndpointError::backend)?;
            let in_service = services
                .agent_state(other)
                .map_err(EndpointError::backend)?;
            let publisher =
                transport::publisher(&out_service, &name(own)).map_err(EndpointError::backend)?;
            let subscriber = transport::subscriber(&in_service, &name(other), 1)
                .map_err(EndpointError::backend)?;
            let routes = StateRoutes {
                here,
                outgoing: vec![own],
                incoming: std::collections::BTreeMap::from([(other, other_sender)]),
                heard_by: vec![vec![other]],
            };
            let session = session::open(&loopback(tag, side, 2)).map_err(EndpointError::backend)?;
            let crossing = StateCrossing::Bridged {
                routes,
                // The bench sends no reference.
                reference_heard: false,
                sizing,
                // A round trip is not a tick: each side's state goes when the other's comes,
                // not on a clock whose send times could be learned.
                tick: WallTick {
                    period_ns: 4 * link_period.as_nanos() as u64,
                    on_the_clock: false,
                    phase_groups: None,
                },
            };
            let link = FleetLink::start(session, &fleet, host, crossing, link_period, None)
                .map_err(EndpointError::backend)?;
            Ok(Self {
                _link: link,
                publisher,
                subscriber,
                agent_id: own as u32,
                deadline: Instant::now() + PEER_TIMEOUT,
                _node: node,
            })
        }
    }

    impl Endpoint for StatesEndpoint {
        fn send(&mut self, sequence: u64) -> Result<(), EndpointError> {
            let mut state = AgentStateMsg::zeroed();
            state.agent_id = self.agent_id;
            state.sequence = sequence;
            self.publisher
                .send_copy(state)
                .map(|_| ())
                .map_err(EndpointError::backend)
        }

        fn receive(&mut self) -> Result<u64, EndpointError> {
            loop {
                if let Some(sequence) = self.try_receive()? {
                    self.deadline = Instant::now() + PEER_TIMEOUT;
                    return Ok(sequence);
                }
                // As the tunnel's sides: a side that spun would starve its own link.
                std::thread::sleep(TUNNEL_NAP);
                if Instant::now() > self.deadline {
                    return Err(EndpointError::Silent);
                }
            }
        }

        fn try_receive(&mut self) -> Result<Option<u64>, EndpointError> {
            next_sequence(&self.subscriber, |state| state.sequence)
        }
    }

    /// Loopback endpoints as the tunnel's sessions have them (plain TCP: both sides are this
    /// bench's): the measuring side listens, the echo side connects. `offset` keeps two
    /// methods' ports apart.
    fn loopback(tag: &str, side: Side, offset: u16) -> Endpoints {
        let address = format!("tcp/127.0.0.1:{}", port_base(tag) + offset);
        let (listen, connect) = match side {
            Side::Measure => (vec![address], Vec::new()),
            Side::Echo => (Vec::new(), vec![address]),
        };
        Endpoints {
            listen,
            connect,
            security: Security::Insecure,
            ..Endpoints::default()
        }
    }

    /// Zenoh itself: a publisher and a subscriber of this process's session, the payload's
    /// bytes with the sequence number in the first eight.
    pub(super) struct ZenohEndpoint {
        publisher: crosshost::zenoh::pubsub::Publisher<'static>,
        subscriber: crosshost::zenoh::pubsub::Subscriber<
            crosshost::zenoh::handlers::FifoChannelHandler<crosshost::zenoh::sample::Sample>,
        >,
        payload: Vec<u8>,
        _session: session::Session,
    }

    impl ZenohEndpoint {
        pub(super) fn new(
            tag: &str,
            side: Side,
            payload_bytes: usize,
        ) -> Result<Self, EndpointError> {
            use crosshost::zenoh::Wait;
            let session = session::open(&loopback(tag, side, 1)).map_err(EndpointError::backend)?;
            let (out, back) = match side {
                Side::Measure => ("ping", "pong"),
                Side::Echo => ("pong", "ping"),
            };
            let key = |leg: &str| format!("quadfleet-bench/{tag}/{leg}");
            let publisher = session
                .declare_publisher(key(out))
                .express(true)
                .priority(crosshost::zenoh::qos::Priority::DataHigh)
                .reliability(crosshost::zenoh::qos::Reliability::Reliable)
                .wait()
                .map_err(EndpointError::Backend)?;
            let subscriber = session
                .declare_subscriber(key(back))
                .wait()
                .map_err(EndpointError::Backend)?;
            Ok(Self {
                publisher,
                subscriber,
                payload: vec![0; payload_bytes.max(8)],
                _session: session,
            })
        }

        fn sequence_of(sample: &crosshost::zenoh::sample::Sample) -> Option<u64> {
            let bytes = sample.payload().to_bytes();
            Some(u64::from_le_bytes(bytes.get(..8)?.try_into().ok()?))
        }
    }

    impl Endpoint for ZenohEndpoint {
        fn send(&mut self, sequence: u64) -> Result<(), EndpointError> {
            use crosshost::zenoh::Wait;
            self.payload[..8].copy_from_slice(&sequence.to_le_bytes());
            self.publisher
                .put(self.payload.clone())
                .wait()
                .map_err(EndpointError::Backend)
        }

        fn receive(&mut self) -> Result<u64, EndpointError> {
            loop {
                match self.subscriber.recv_timeout(PEER_TIMEOUT) {
                    Ok(Some(sample)) => {
                        if let Some(sequence) = Self::sequence_of(&sample) {
                            return Ok(sequence);
                        }
                    }
                    _ => return Err(EndpointError::Silent),
                }
            }
        }

        fn try_receive(&mut self) -> Result<Option<u64>, EndpointError> {
            Ok(self
                .subscriber
                .try_recv()
                .ok()
                .flatten()
                .and_then(|sample| Self::sequence_of(&sample)))
        }
    }

    impl<const W: usize> Endpoint for TunnelEndpoint<W> {
        fn send(&mut self, sequence: u64) -> Result<(), EndpointError> {
            self.ports.send(sequence)
        }

        fn receive(&mut self) -> Result<u64, EndpointError> {
            self.ports.receive()
        }

        fn try_receive(&mut self) -> Result<Option<u64>, EndpointError> {
            self.ports.try_receive()
        }
    }
}

/// Hold /dev/cpu_dma_latency at 0 while the returned file is open (None if refused).
pub fn hold_dma_latency() -> Option<std::fs::File> {
    use std::io::Write;
    let mut file = std::fs::File::options()
        .write(true)
        .open("/dev/cpu_dma_latency")
        .ok()?;
    file.write_all(&0i32.to_ne_bytes()).ok()?;
    Some(file)
}

/// The results as JSON: settings, machine, and per method the percentiles (ns) and the ratio
/// of each to iceoryx2 polling's.
pub fn transport_json(
    bench: &TransportBench,
    results: &[(Method, Histogram<u64>)],
) -> serde_json::Value {
    use serde_json::json;
    let baseline = results
        .iter()
        .find(|(m, _)| *m == Method::Iceoryx2Polling)
        .map(|(_, h)| h.clone());
    let methods: Vec<serde_json::Value> = results
        .iter()
        .map(|(method, histogram)| {
            let mut value = json!(records::summary::Percentiles::of(histogram));
            value["method"] = json!(method.name());
            if let Some(base) = &baseline {
                let ratio = |q: f64| {
                    histogram.value_at_quantile(q) as f64 / base.value_at_quantile(q).max(1) as f64
                };
                value["ratio_to_iceoryx2_polling"] = json!({
                    "p50": ratio(0.5), "p99": ratio(0.99), "p99_9": ratio(0.999),
                    "max": histogram.max() as f64 / base.max().max(1) as f64,
                });
            }
            value
        })
        .collect();
    json!({
        "bench": "transport",
        "unit": "ns",
        "what": "round trip of one message between two pinned processes (threads for crossbeam and cache-line)",
        "settings": {
            "samples": bench.samples,
            "warmup": bench.warmup,
            "payload_bytes": bench.payload_bytes,
            "cores": [bench.cores.0, bench.cores.1],
            "cpu_dma_latency_held": bench.hold_dma_latency,
            "link_period_ns": bench.link_period.as_nanos() as u64,
        },
        "machine": crate::machine::machine_info(),
        "methods": methods,
    })
}

/// A table of the results in microseconds.
pub fn transport_table(results: &[(Method, Histogram<u64>)]) -> String {
    let baseline = results
        .iter()
        .find(|(m, _)| *m == Method::Iceoryx2Polling)
        .map(|(_, h)| h);
    let mut out = format!(
        "{:<20} {:>9} {:>9} {:>9} {:>10}   {:>22}\n",
        "round trip (us)", "p50", "p99", "p99.9", "max", "x iceoryx2 (p50 / p99)"
    );
    for (method, h) in results {
        let us = |v: u64| v as f64 / 1000.0;
        let ratio = baseline.map_or(String::from("-"), |b| {
            format!(
                "{:.2} / {:.2}",
                h.value_at_quantile(0.5) as f64 / b.value_at_quantile(0.5).max(1) as f64,
                h.value_at_quantile(0.99) as f64 / b.value_at_quantile(0.99).max(1) as f64
            )
        });
        out.push_str(&format!(
            "{:<20} {:>9.2} {:>9.2} {:>9.2} {:>10.1}   {:>22}\n",
            method.name(),
            us(h.value_at_quantile(0.5)),
            us(h.value_at_quantile(0.99)),
            us(h.value_at_quantile(0.999)),
            us(h.max()),
            ratio
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::port_base;

    #[test]
    fn every_tag_gets_a_port_pair_in_the_dynamic_range() {
        for pid in (0..200_000u32).step_by(7) {
            let base = port_base(&format!("t{pid}"));
            assert!(
                base >= 49152 && base.checked_add(1).is_some(),
                "t{pid}: {base}"
            );
        }
    }
}
