//! The live view of a run (`--live`): a Foxglove WebSocket server (`foxglove.websocket.v1`)
//! carrying the channels and schemas of `run.mcap`, which Foxglove's app shows as the run goes.
//!
//! It never holds a run up. The records' writer thread hands each message to [`LiveTap`],
//! which puts it on a bounded queue without waiting (full: dropped and counted); a thread of
//! its own frames it for each viewer subscribed to its channel and puts it on that viewer's
//! bounded queue (full: dropped and counted for that viewer); each viewer has a thread that
//! writes to its socket and reads its subscriptions. The counts go into summary.json's `live`.
//!
//! The stream is not authenticated: it listens on 127.0.0.1 unless told otherwise.

use std::collections::HashMap;
use std::io::ErrorKind;
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam::channel::{self, Receiver, Sender, TrySendError};
use records::mcap::{ChannelSpec, MessageTap};
use records::summary::{LiveClientSummary, LiveSummary};
use tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tungstenite::{Message, WebSocket};

pub mod protocol;
pub mod replay;

/// Where `--live` listens when given no address.
pub const DEFAULT_ADDRESS: &str = "127.0.0.1:8765";

/// Messages waiting for the fan-out thread (at Case 2's 10 Hz record rate, 8 a record tick:
/// 50 s of records).
const QUEUE_MESSAGES: usize = 4096;
/// Frames waiting for one viewer.
const CLIENT_FRAMES: usize = 1024;
/// The kernel's buffer of a viewer's socket: small, so that a viewer that stops reading is
/// seen as slow (its frames dropped) within a second, not after megabytes.
const CLIENT_SEND_BUFFER_BYTES: libc::c_int = 256 * 1024;
/// How long a viewer thread waits for its socket before it looks at the rest of its work.
const POLL: Duration = Duration::from_millis(10);
/// A viewer's handshake must be done by then.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(5);
/// Once the run is over, a viewer gets this long to take what is queued for it.
const DRAIN_TIMEOUT: Duration = Duration::from_secs(1);

/// The tap of the live view on `server` (none without `--live`), for the records' writer of
/// the run `name`.
pub fn tap(
    server: Option<&LiveServer>,
    name: &str,
) -> Result<Option<Box<dyn MessageTap>>, ServeError> {
    Ok(match server {
        Some(server) => Some(Box::new(server.serve(name)?)),
        None => None,
    })
}

/// A run kept to a pace for its viewers: `time_scale` simulated seconds per wall second from
/// when it was made.
#[derive(Debug, Clone, Copy)]
pub struct Pace {
    started: Instant,
    time_scale: f64,
}

impl Pace {
    pub fn new(time_scale: f64) -> Self {
        Self {
            started: Instant::now(),
            time_scale,
        }
    }

    /// Wait until simulated time `t_s` is due.
    pub fn wait_for(&self, t_s: f64) {
        let due = Duration::from_secs_f64((t_s / self.time_scale).max(0.0));
        if let Some(wait) = due.checked_sub(self.started.elapsed()) {
            std::thread::sleep(wait);
        }
    }
}

/// Why the live view could not listen.
#[derive(Debug, thiserror::Error)]
pub enum BindError {
    #[error("--live {address}: port {} is taken (another live view or program listens there; give another with --live ADDR:PORT)", address.port())]
    PortTaken { address: SocketAddr },
    #[error("--live {address}: cannot listen there: {source}")]
    Listen {
        address: SocketAddr,
        source: std::io::Error,
    },
}

/// Why the live view could not start its threads.
#[derive(Debug, thiserror::Error)]
#[error("cannot start the live view's threads: {0}")]
pub struct ServeError(std::io::Error);

/// A live view listening, not yet serving a run: bound before a run touches anything, so
/// that a port already taken stops it first. Clones share the one socket.
#[derive(Debug, Clone)]
pub struct LiveServer {
    listener: Arc<TcpListener>,
    address: SocketAddr,
}

impl LiveServer {
    /// Listen on `address` (`--live`), or say why not.
    pub fn bind(address: SocketAddr) -> Result<Self, BindError> {
        let listener = TcpListener::bind(address).map_err(|source| {
            if source.kind() == ErrorKind::AddrInUse {
                BindError::PortTaken { address }
            } else {
                BindError::Listen { address, source }
            }
        })?;
        // Port 0 asks for any: say the one given.
        let address = listener.local_addr().unwrap_or(address);
        Ok(Self {
            listener: Arc::new(listener),
            address,
        })
    }

    pub fn address(&self) -> SocketAddr {
        self.address
    }

    /// Serve the run `name` (its viewers see it as the server's name): the tap its records'
    /// writer hands every message to.
    pub fn serve(&self, name: &str) -> Result<LiveTap, ServeError> {
        let (queue, to_send) = channel::bounded(QUEUE_MESSAGES);
        let shared = Arc::new(Shared {
            name: name.to_string(),
            stop: AtomicBool::new(false),
            channels: OnceLock::new(),
            clients: Mutex::new(Vec::new()),
        });
        self.listener.set_nonblocking(true).map_err(ServeError)?;
        let accept = {
            let shared = Arc::clone(&shared);
            let listener = Arc::clone(&self.listener);
            std::thread::Builder::new()
                .name("live-accept".into())
                .spawn(move || accept_viewers(&listener, &shared))
                .map_err(ServeError)?
        };
        let fan_out = {
            let shared = Arc::clone(&shared);
            std::thread::Builder::new()
                .name("live-fan-out".into())
                .spawn(move || fan_out(&to_send, &shared))
                .map_err(ServeError)?
        };
        Ok(LiveTap {
            address: self.address,
            queue: Some(queue),
            messages: 0,
            dropped: 0,
            shared,
            threads: Some((accept, fan_out)),
        })
    }
}

/// What the server's threads share.
struct Shared {
    name: String,
    stop: AtomicBool,
    channels: OnceLock<Vec<ChannelSpec>>,
    /// Every viewer that connected (those gone too: their counts go into the summary).
    clients: Mutex<Vec<Arc<Viewer>>>,
}

impl Shared {
    fn viewers(&self) -> Vec<Arc<Viewer>> {
        self.clients
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }
}

/// One viewer: its subscriptions, its queue and its counts.
struct Viewer {
    address: SocketAddr,
    /// Channel index -> the viewer's subscription ids on it.
    subscriptions: Mutex<HashMap<usize, Vec<u32>>>,
    frames: Sender<Vec<u8>>,
    gone: AtomicBool,
    sent: AtomicU64,
    dropped: AtomicU64,
}

impl Viewer {
    fn subscriptions_of(&self, channel: usize) -> Vec<u32> {
        self.subscriptions
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .get(&channel)
            .cloned()
            .unwrap_or_default()
    }
}

/// One message for the fan-out thread.
struct Outgoing {
    channel: usize,
    time_ns: u64,
    payload: Arc<[u8]>,
}

/// The live view serving a run: hand it the run's messages ([`MessageTap`]).
pub struct LiveTap {
    address: SocketAddr,
    queue: Option<Sender<Outgoing>>,
    messages: u64,
    dropped: u64,
    shared: Arc<Shared>,
    /// The accepting thread and the fan-out thread, until [`MessageTap::finish`] joins them.
    threads: Option<(JoinHandle<()>, JoinHandle<()>)>,
}

impl MessageTap for LiveTap {
    fn start(&mut self, channels: &[ChannelSpec]) {
        let _ = self.shared.channels.set(channels.to_vec());
    }

    fn message(&mut self, channel: usize, time_ns: u64, json: &[u8]) {
        self.messages += 1;
        let Some(queue) = &self.queue else {
            return;
        };
        let outgoing = Outgoing {
            channel,
            time_ns,
            payload: Arc::from(json),
        };
        if let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) = queue.try_send(outgoing)
        {
            self.dropped += 1;
        }
    }

    fn finish(mut self: Box<Self>) -> LiveSummary {
        // The fan-out thread ends once it has handed on what is queued; then the viewers.
        self.queue = None;
        if let Some((accept, fan_out)) = self.threads.take() {
            let _ = fan_out.join();
            self.shared.stop.store(true, Ordering::Release);
            let _ = accept.join();
        }
        let clients = self
            .shared
            .viewers()
            .iter()
            .map(|viewer| LiveClientSummary {
                address: viewer.address.to_string(),
                sent: viewer.sent.load(Ordering::Acquire),
                dropped: viewer.dropped.load(Ordering::Acquire),
            })
            .collect();
        LiveSummary {
            address: self.address.to_string(),
            messages: self.messages,
            dropped: self.dropped,
            clients,
        }
    }
}

/// Take viewers until the run is over and each has drained; then wait for their threads.
fn accept_viewers(listener: &TcpListener, shared: &Arc<Shared>) {
    let mut viewer_threads = Vec::new();
    while !shared.stop.load(Ordering::Acquire) {
        match listener.accept() {
            Ok((stream, address)) => {
                let shared = Arc::clone(shared);
                let spawned = std::thread::Builder::new()
                    .name("live-viewer".into())
                    .spawn(move || serve_viewer(stream, address, &shared));
                viewer_threads.extend(spawned.ok());
            }
            // Nobody waiting (the listener does not block), or a failed accept: look again.
            Err(_) => std::thread::sleep(POLL * 5),
        }
    }
    for thread in viewer_threads {
        let _ = thread.join();
    }
}

/// Frame each message for every viewer subscribed to its channel.
fn fan_out(to_send: &Receiver<Outgoing>, shared: &Shared) {
    for outgoing in to_send {
        for viewer in shared.viewers() {
            if viewer.gone.load(Ordering::Acquire) {
                continue;
            }
            for subscription in viewer.subscriptions_of(outgoing.channel) {
                let frame =
                    protocol::message_frame(subscription, outgoing.time_ns, &outgoing.payload);
                if viewer.frames.try_send(frame).is_err() {
                    viewer.dropped.fetch_add(1, Ordering::AcqRel);
                }
            }
        }
    }
}

/// One viewer's connection: the handshake, the server's messages, then its frames and its
/// requests until it leaves or the run is over.
fn serve_viewer(stream: TcpStream, address: SocketAddr, shared: &Shared) {
    let Some(mut socket) = handshake(stream) else {
        return;
    };
    let Some(channels) = shared.channels.get() else {
        return;
    };
    let hello = [
        protocol::server_info(&shared.name),
        protocol::advertise(channels),
    ];
    if hello
        .into_iter()
        .any(|text| socket.send(Message::text(text)).is_err())
    {
        return;
    }
    let (frames, queued) = channel::bounded(CLIENT_FRAMES);
    let viewer = Arc::new(Viewer {
        address,
        subscriptions: Mutex::new(HashMap::new()),
        frames,
        gone: AtomicBool::new(false),
        sent: AtomicU64::new(0),
        dropped: AtomicU64::new(0),
    });
    shared
        .clients
        .lock()
        .unwrap_or_else(PoisonError::into_inner)
        .push(Arc::clone(&viewer));
    let _ = (socket.get_ref().set_read_timeout(Some(POLL)))
        .and(socket.get_ref().set_write_timeout(Some(POLL)));
    converse(&mut socket, &viewer, &queued, shared);
    viewer.gone.store(true, Ordering::Release);
    // What was queued and never sent was missed too.
    let unsent = queued.try_iter().count() as u64;
    viewer.dropped.fetch_add(unsent, Ordering::AcqRel);
    let _ = socket.close(None);
    let _ = socket.flush();
}

/// Accept the WebSocket of a viewer that offers [`protocol::SUBPROTOCOL`].
fn handshake(stream: TcpStream) -> Option<WebSocket<TcpStream>> {
    stream.set_nonblocking(false).ok()?;
    stream.set_read_timeout(Some(HANDSHAKE_TIMEOUT)).ok()?;
    stream.set_nodelay(true).ok()?;
    set_send_buffer(&stream);
    let choose = |request: &Request, mut response: Response| {
        let offered = request
            .headers()
            .get_all("Sec-WebSocket-Protocol")
            .iter()
            .filter_map(|v| v.to_str().ok())
            .flat_map(|v| v.split(','))
            .any(|p| p.trim() == protocol::SUBPROTOCOL);
        if !offered {
            let mut refusal = ErrorResponse::new(Some(format!(
                "offer the WebSocket subprotocol {}",
                protocol::SUBPROTOCOL
            )));
            *refusal.status_mut() = tungstenite::http::StatusCode::BAD_REQUEST;
            return Err(refusal);
        }
        response.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            tungstenite::http::HeaderValue::from_static(protocol::SUBPROTOCOL),
        );
        Ok(response)
    };
    tungstenite::accept_hdr(stream, choose).ok()
}

/// A small kernel buffer for a viewer's socket ([`CLIENT_SEND_BUFFER_BYTES`]).
fn set_send_buffer(stream: &TcpStream) {
    use std::os::fd::AsRawFd;
    let bytes = CLIENT_SEND_BUFFER_BYTES;
    // SAFETY: a valid socket descriptor and an int option of the size given.
    unsafe {
        libc::setsockopt(
            stream.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_SNDBUF,
            (&bytes as *const libc::c_int).cast(),
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        );
    }
}

/// Whether an I/O error only says that the socket was not ready within [`POLL`].
fn not_ready(error: &tungstenite::Error) -> bool {
    matches!(error, tungstenite::Error::Io(e)
        if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut))
}

/// Send the viewer its frames and take its requests, until it leaves, fails, or the run is
/// over and it has drained (or has had [`DRAIN_TIMEOUT`] to).
fn converse(
    socket: &mut WebSocket<TcpStream>,
    viewer: &Viewer,
    queued: &Receiver<Vec<u8>>,
    shared: &Shared,
) {
    let mut unflushed = false;
    let mut stopped_at = None;
    loop {
        // Frames first: as many as the socket takes now.
        while !unflushed {
            let Ok(frame) = queued.try_recv() else {
                break;
            };
            match socket
                .write(Message::binary(frame))
                .and_then(|()| socket.flush())
            {
                Ok(()) => {
                    viewer.sent.fetch_add(1, Ordering::AcqRel);
                }
                Err(e) if not_ready(&e) => {
                    viewer.sent.fetch_add(1, Ordering::AcqRel);
                    unflushed = true;
                }
                Err(_) => return,
            }
        }
        if unflushed {
            match socket.flush() {
                Ok(()) => unflushed = false,
                Err(e) if not_ready(&e) => {}
                Err(_) => return,
            }
        }
        match socket.read() {
            Ok(Message::Text(text)) => take_request(viewer, &text),
            Ok(Message::Close(_)) => return,
            Ok(_) => {}
            Err(e) if not_ready(&e) => {}
            Err(_) => return,
        }
        if shared.stop.load(Ordering::Acquire) {
            let since = *stopped_at.get_or_insert_with(Instant::now);
            if (queued.is_empty() && !unflushed) || since.elapsed() > DRAIN_TIMEOUT {
                return;
            }
        }
    }
}

/// A viewer's subscribe or unsubscribe.
fn take_request(viewer: &Viewer, text: &str) {
    let mut subscriptions = viewer
        .subscriptions
        .lock()
        .unwrap_or_else(PoisonError::into_inner);
    match protocol::parse_request(text) {
        Some(protocol::Request::Subscribe(pairs)) => {
            for (id, channel) in pairs {
                subscriptions.entry(channel).or_default().push(id);
            }
        }
        Some(protocol::Request::Unsubscribe(ids)) => {
            for ids_of_channel in subscriptions.values_mut() {
                ids_of_channel.retain(|id| !ids.contains(id));
            }
        }
        Some(protocol::Request::Other) | None => {}
    }
}
