//! `--live`: the Foxglove live view. A real Foxglove client (`@foxglove/ws-protocol`'s
//! `FoxgloveClient` under Node.js, `tests/live_client`) watches a simulation and a fleet of
//! agent processes; a viewer that never reads changes no record and is told what it missed;
//! a port already taken stops a run before anything flies.
//!
//! The Foxglove client needs Node.js and `npm ci --prefix tests/live_client` (`.ci/run` does
//! both); without them its tests say SKIPPED and pass without watching.

mod common;

use std::io::Write;
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use common::*;

/// A free port on 127.0.0.1 (free when asked; the tests each ask for their own).
fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

fn client_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/live_client")
}

/// Start the Foxglove client on `port`, writing what it receives into `out`; `None` (and
/// SKIPPED said) where Node.js or the client's packages are missing.
fn foxglove_client(port: u16, out: &Path) -> Option<Child> {
    if !client_dir()
        .join("node_modules/@foxglove/ws-protocol")
        .is_dir()
    {
        eprintln!(
            "SKIPPED: the Foxglove client is not installed (npm ci --prefix tests/live_client)"
        );
        return None;
    }
    let child = Command::new("node")
        .current_dir(client_dir())
        .arg("client.mjs")
        .arg(format!("ws://127.0.0.1:{port}"))
        .arg(out)
        .stdout(Stdio::null())
        .spawn();
    match child {
        Ok(child) => Some(child),
        Err(error) => {
            eprintln!("SKIPPED: cannot start node: {error}");
            None
        }
    }
}

/// What the Foxglove client wrote: the channels it was offered and each message it got.
struct Received {
    channels: Vec<serde_json::Value>,
    messages: Vec<serde_json::Value>,
}

fn received(path: &Path) -> Received {
    let text = std::fs::read_to_string(path).expect("the client's output");
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|line| serde_json::from_str(line).expect("a JSON line"))
        .collect();
    let channels = lines
        .iter()
        .find_map(|l| l["channels"].as_array().cloned())
        .expect("channels advertised");
    let messages = lines
        .into_iter()
        .filter(|l| l["topic"].is_string())
        .collect();
    Received { channels, messages }
}

/// Foxglove's published schema `name` (`coordinator/records/foxglove-schemas`).
fn published(name: &str) -> serde_json::Value {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("coordinator/records/foxglove-schemas")
        .join(name);
    serde_json::from_str(&std::fs::read_to_string(path).expect("schema")).expect("JSON")
}

/// Every message on `topic` valid against `schema`, and at least one of them; how many.
fn all_valid(received: &Received, topic: &str, schema: &serde_json::Value) -> usize {
    let validator = jsonschema::validator_for(schema).expect("a valid JSON schema");
    let mut count = 0;
    for message in received.messages.iter().filter(|m| m["topic"] == topic) {
        if let Some(error) = validator.iter_errors(&message["data"]).next() {
            panic!("{topic}: {error} in {}", message["data"]);
        }
        count += 1;
    }
    assert!(count > 0, "no message on {topic}");
    count
}

/// The schema a channel was advertised with, as JSON.
fn advertised_schema(received: &Received, topic: &str) -> serde_json::Value {
    let channel = received
        .channels
        .iter()
        .find(|c| c["topic"] == topic)
        .unwrap_or_else(|| panic!("{topic} not advertised"));
    assert_eq!(channel["encoding"], "json");
    assert_eq!(channel["schemaEncoding"], "jsonschema");
    serde_json::from_str(channel["schema"].as_str().expect("schema text")).expect("JSON")
}

/// `simulate --live`, watched by Foxglove's own client: the scene channels carry Foxglove's
/// published schemas and every message on them validates against them; every other channel's
/// messages validate against the schema it was advertised with; agent 5 is seen stopping at
/// the obstacle (the non-cooperative Case 2's lost chain is the links going red).
#[test]
fn foxglove_s_client_watches_a_simulation_in_foxglove_s_schemas() {
    let dir = temp_dir();
    let port = free_port();
    let watched = dir.path().join("received.jsonl");
    let scenario = scenario("paper-case2-noncooperative.toml");
    let mut simulation = coordinator()
        .arg("simulate")
        .arg(&scenario)
        .arg("--out")
        .arg(dir.path().join("run"))
        .args(["--no-plots", "--quiet", "--time-scale", "40"])
        .arg("--live")
        .arg(format!("127.0.0.1:{port}"))
        .spawn()
        .expect("simulate");
    let Some(mut client) = foxglove_client(port, &watched) else {
        let _ = simulation.wait();
        return;
    };
    assert!(simulation.wait().expect("simulate").success());
    assert!(
        client.wait().expect("client").success(),
        "the client failed"
    );
    let received = received(&watched);
    for (topic, schema) in [
        ("/tf", "FrameTransforms.json"),
        ("/scene", "SceneUpdate.json"),
    ] {
        assert_eq!(
            advertised_schema(&received, topic),
            published(schema),
            "{topic} carries Foxglove's schema unchanged"
        );
        all_valid(&received, topic, &published(schema));
    }
    for topic in ["/agent_5/state", "/reference", "/links"] {
        all_valid(&received, topic, &advertised_schema(&received, topic));
    }
    // The non-cooperative chain parts around 80 s: a red link (the second line entity) with
    // points in it is drawn after that.
    let red_after_loss = received.messages.iter().any(|m| {
        m["topic"] == "/scene"
            && m["data"]["entities"]
                .as_array()
                .and_then(|e| e.last())
                .is_some_and(|links| {
                    links["lines"][1]["points"]
                        .as_array()
                        .is_some_and(|p| !p.is_empty())
                })
    });
    assert!(red_after_loss, "no lost link was drawn red");
    let summary = summary(&dir.path().join("run"));
    let live = &summary["live"];
    assert_eq!(live["address"], format!("127.0.0.1:{port}"));
    let client = &live["clients"][0];
    assert_eq!(
        client["dropped"], 0,
        "a reading client missed nothing: {live}"
    );
    assert_eq!(
        client["sent"].as_u64(),
        Some(received.messages.len() as u64)
    );
}

/// A masked WebSocket text frame from a client (RFC 6455 5.3: a client masks what it sends).
fn client_text_frame(text: &str) -> Vec<u8> {
    let mask = [0x11, 0x22, 0x33, 0x44];
    let payload = text.as_bytes();
    let mut frame = vec![0x81];
    match payload.len() {
        n if n < 126 => frame.push(0x80 | n as u8),
        n => {
            frame.push(0x80 | 126);
            frame.extend_from_slice(&(n as u16).to_be_bytes());
        }
    }
    frame.extend_from_slice(&mask);
    frame.extend(payload.iter().enumerate().map(|(i, b)| b ^ mask[i % 4]));
    frame
}

/// A viewer that subscribes to every channel, then never reads: its receive buffer is made
/// small so that the server sees it as slow at once.
fn stalled_viewer(port: u16, channels: usize) -> TcpStream {
    use std::os::fd::AsRawFd;
    let socket = (0..100)
        .find_map(|_| {
            TcpStream::connect(("127.0.0.1", port))
                .inspect_err(|_| std::thread::sleep(Duration::from_millis(50)))
                .ok()
        })
        .expect("the live view listens");
    let bytes: libc::c_int = 4096;
    // SAFETY: a valid socket and an int option of the size given.
    unsafe {
        libc::setsockopt(
            socket.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_RCVBUF,
            (&bytes as *const libc::c_int).cast(),
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        );
    }
    let mut socket = socket;
    let request = format!(
        "GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\
         Sec-WebSocket-Protocol: foxglove.websocket.v1\r\n\r\n"
    );
    socket.write_all(request.as_bytes()).expect("handshake");
    // A client speaks once the server has switched protocols (tungstenite refuses bytes
    // after the request before it answered): read the answer's head, then nothing more.
    let mut head = Vec::new();
    let mut byte = [0u8; 1];
    while !head.ends_with(b"\r\n\r\n") {
        std::io::Read::read_exact(&mut socket, &mut byte).expect("the handshake's answer");
        head.push(byte[0]);
    }
    assert!(
        head.starts_with(b"HTTP/1.1 101"),
        "{}",
        String::from_utf8_lossy(&head)
    );
    let subscriptions: Vec<String> = (1..=channels)
        .map(|id| format!(r#"{{"id":{id},"channelId":{id}}}"#))
        .collect();
    let subscribe = format!(
        r#"{{"op":"subscribe","subscriptions":[{}]}}"#,
        subscriptions.join(",")
    );
    socket
        .write_all(&client_text_frame(&subscribe))
        .expect("subscribe");
    socket
}

/// A viewer that stops reading cannot slow the run or change its records: the records are
/// byte-equal to a run without a viewer, and the summary says what that viewer missed.
#[test]
fn a_viewer_that_never_reads_changes_no_record_and_is_told_what_it_missed() {
    let dir = temp_dir();
    let scenario = scenario("paper-case2-cooperative.toml");
    let alone = dir.path().join("alone");
    simulate(&scenario, &alone);
    let port = free_port();
    let watched = dir.path().join("watched");
    let mut simulation = coordinator()
        .arg("simulate")
        .arg(&scenario)
        .arg("--out")
        .arg(&watched)
        .args(["--no-plots", "--quiet", "--time-scale", "40"])
        .arg("--live")
        .arg(format!("127.0.0.1:{port}"))
        .spawn()
        .expect("simulate");
    // Case 2's 5 agents: their states, then links, reference, timing, intervals, tf, scene.
    let viewer = stalled_viewer(port, 5 + 6);
    assert!(simulation.wait().expect("simulate").success());
    drop(viewer);
    for file in ["trajectory.csv", "links.csv"] {
        assert_eq!(
            std::fs::read(alone.join(file)).expect("alone"),
            std::fs::read(watched.join(file)).expect("watched"),
            "{file} differs with a viewer that never reads"
        );
    }
    let live = &summary(&watched)["live"];
    let viewer = &live["clients"][0];
    let dropped = viewer["dropped"].as_u64().expect("dropped");
    let sent = viewer["sent"].as_u64().expect("sent");
    let messages = live["messages"].as_u64().expect("messages");
    assert!(dropped > 0, "the stalled viewer missed nothing? {live}");
    assert!(
        sent + dropped <= messages && sent < messages / 2,
        "a viewer that never reads was sent {sent} of {messages}: {live}"
    );
}

/// `--live` on a port already taken exits 2 before anything flies, naming the port, and the
/// run already in `--out` is kept.
#[test]
fn a_live_port_already_taken_stops_the_run_before_anything_flies() {
    let dir = temp_dir();
    let out = dir.path().join("run");
    simulate(&scenario("paper-case2-cooperative.toml"), &out);
    let before = std::fs::read(out.join("trajectory.csv")).expect("trajectory");
    let taken = TcpListener::bind("127.0.0.1:0").expect("a port");
    let port = taken.local_addr().expect("address").port();
    let fleet = fleet_name("live-taken");
    let output = FleetRun::run(&scenario("paper-case2-cooperative.toml"), &fleet, &out)
        .arg("--live")
        .arg(format!("127.0.0.1:{port}"))
        .output();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(&format!("port {port} is taken")),
        "{stderr}"
    );
    assert_eq!(
        std::fs::read(out.join("trajectory.csv")).expect("trajectory"),
        before,
        "the earlier run's records were touched"
    );
    assert!(fleet_processes(&fleet).is_empty());
}

/// A fleet of agent processes in real time, watched: the scene, every agent's state and each
/// agent's timing per interval (lateness p99, overruns) as a series.
#[test]
fn foxglove_s_client_watches_a_fleet_with_its_timing_series() {
    let dir = temp_dir();
    let port = free_port();
    let watched = dir.path().join("received.jsonl");
    let fleet = fleet_name("live-fleet");
    let out = dir.path().join("run");
    let scenario = with_settings(
        "paper-case2-cooperative.toml",
        &[("loop_rate_hz", 200.0), ("duration_s", 40.0)],
        dir.path(),
    );
    let mut run = FleetRun::run(&scenario, &fleet, &out)
        .args(["--time-scale", "10", "--hang-timeout", "5s"])
        .args(["--report-interval", "500ms"])
        .arg("--live")
        .arg(format!("127.0.0.1:{port}"))
        .spawn();
    let Some(mut client) = foxglove_client(port, &watched) else {
        let _ = run.wait();
        return;
    };
    assert!(run.wait().expect("run").success());
    assert!(
        client.wait().expect("client").success(),
        "the client failed"
    );
    let received = received(&watched);
    all_valid(&received, "/scene", &published("SceneUpdate.json"));
    all_valid(&received, "/tf", &published("FrameTransforms.json"));
    let intervals = "/timing/intervals";
    all_valid(
        &received,
        intervals,
        &advertised_schema(&received, intervals),
    );
    for agent in 1..=5 {
        assert!(
            received
                .messages
                .iter()
                .any(|m| m["topic"] == intervals && m["data"]["agent"] == agent),
            "no timing interval of agent {agent}"
        );
    }
    assert!(fleet_processes(&fleet).is_empty());
}

/// `replay RUN_DIR --live`: a finished run served again, in the same schemas, its directory
/// left as it was.
#[test]
fn a_finished_run_is_replayed_to_foxglove_s_client() {
    let dir = temp_dir();
    let out = dir.path().join("run");
    simulate(&scenario("paper-case2-noncooperative.toml"), &out);
    let before = std::fs::read(out.join("trajectory.csv")).expect("trajectory");
    let port = free_port();
    let watched = dir.path().join("received.jsonl");
    let mut replay = coordinator()
        .arg("replay")
        .arg(&out)
        .args(["--quiet", "--time-scale", "80"])
        .arg("--live")
        .arg(format!("127.0.0.1:{port}"))
        .spawn()
        .expect("replay");
    let Some(mut client) = foxglove_client(port, &watched) else {
        let _ = replay.wait();
        return;
    };
    assert!(replay.wait().expect("replay").success());
    assert!(
        client.wait().expect("client").success(),
        "the client failed"
    );
    let received = received(&watched);
    all_valid(&received, "/scene", &published("SceneUpdate.json"));
    all_valid(&received, "/tf", &published("FrameTransforms.json"));
    // The chain parts in the records: the replay says so where the run did.
    all_valid(&received, "/links", &advertised_schema(&received, "/links"));
    let last = received
        .messages
        .iter()
        .rev()
        .find(|m| m["topic"] == "/agent_1/state")
        .expect("agent 1's states");
    assert_eq!(last["data"]["t_s"], 160.0, "replayed to the end");
    assert_eq!(
        std::fs::read(out.join("trajectory.csv")).expect("trajectory"),
        before
    );
    assert!(!out.join("run.mcap").exists(), "replay wrote into the run");
}
