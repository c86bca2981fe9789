//! `--live`: the Foxglove live view. A real Foxglove client (`@foxglove/ws-protocol`'s
//! `FoxgloveClient` under Node.js, `tests/live_client`) watches a simulation and a fleet of
//! agent processes; a viewer that never reads changes no record and is told what it missed;
//! a port already taken stops a run before anything flies.
//!
//! The Foxglove client needs Node.js and `npm ci --prefix tests/live_client` (`.ci/run` does
//! both, and sets `QUADFLEET_REQUIRE_LIVE_CLIENT` so that a missing client fails there);
//! elsewhere, without them, its tests say SKIPPED and pass without watching.

use std::io::Write;
use std::net::{TcpListener, TcpStream};
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use crate::common::live::*;
use crate::common::*;

/// Run `command`, a command with `--live 127.0.0.1:PORT`, watched by Foxglove's client on
/// `port` until both end, each successfully: what the client received (`None` where the
/// client cannot run, see [`client_missing`]).
///
/// The client (Node.js) starts after the command and must connect while it lasts, a few
/// seconds: a test that watches flies alone ([`Flight::Alone`]). Beside three fault flights at
/// SCHED_FIFO, the client once connected after the fleet had flown and received no
/// `/timing/intervals` message.
fn watched(mut command: Command, port: u16, out: &Path) -> Option<Received> {
    let mut watched = command.spawn().expect("the watched command");
    let Some(mut client) = foxglove_client(port, out) else {
        let _ = watched.wait();
        return None;
    };
    assert!(watched.wait().expect("the watched command").success());
    assert!(
        client.wait().expect("client").success(),
        "the client failed"
    );
    Some(received(out))
}

/// One message path of the shipped layout (`docs/foxglove-layout.json`): the topic, the
/// `{field==value}` filter Foxglove applies to its messages, and the fields down to the value
/// it plots (none for a panel that shows whole messages).
struct LayoutPath {
    text: String,
    topic: String,
    filter: Option<(String, serde_json::Value)>,
    field: Vec<String>,
}

impl LayoutPath {
    fn parse(text: &str) -> Self {
        let topic_end = text.find(['{', '.']).unwrap_or(text.len());
        let (topic, mut rest) = text.split_at(topic_end);
        let mut filter = None;
        if let Some(inner) = rest.strip_prefix('{') {
            let (condition, after) = inner.split_once('}').expect("a closed filter");
            let (field, value) = condition.split_once("==").expect("a field==value filter");
            let value = serde_json::from_str(value).expect("a JSON filter value");
            filter = Some((field.to_string(), value));
            rest = after;
        }
        let field = rest
            .strip_prefix('.')
            .map(|path| path.split('.').map(str::to_string).collect())
            .unwrap_or_default();
        Self {
            text: text.to_string(),
            topic: topic.to_string(),
            filter,
            field,
        }
    }

    /// Whether some message received gives this path a number to plot.
    fn plots_from(&self, received: &Received) -> bool {
        received.messages.iter().any(|m| {
            m["topic"] == self.topic.as_str()
                && self
                    .filter
                    .as_ref()
                    .is_none_or(|(field, value)| &m["data"][field] == value)
                && self
                    .field
                    .iter()
                    .fold(&m["data"], |value, key| &value[key])
                    .is_number()
        })
    }
}

/// The shipped layout's panels that it lays out, each known to Foxglove by its config's key,
/// and every message path they read.
fn layout_paths() -> Vec<LayoutPath> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/foxglove-layout.json");
    let layout: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).expect("the layout")).expect("JSON");
    let configs = layout["configById"].as_object().expect("configById");
    let mut laid_out = Vec::new();
    let mut tree = vec![&layout["layout"]];
    while let Some(node) = tree.pop() {
        match node.as_str() {
            Some(panel) => laid_out.push(panel.to_string()),
            None => tree.extend([&node["first"], &node["second"]]),
        }
    }
    laid_out.sort();
    let mut configured: Vec<String> = configs.keys().cloned().collect();
    configured.sort();
    assert_eq!(laid_out, configured, "every configured panel is laid out");
    let mut paths = Vec::new();
    for (panel, config) in configs {
        match panel.split_once('!').map(|(kind, _)| kind) {
            Some("Plot") => paths.extend(
                config["paths"]
                    .as_array()
                    .expect("a plot's paths")
                    .iter()
                    .map(|p| LayoutPath::parse(p["value"].as_str().expect("a path"))),
            ),
            Some("Table") => paths.push(LayoutPath::parse(
                config["topicPath"].as_str().expect("a table's topic"),
            )),
            Some("3D") => paths.extend(
                config["topics"]
                    .as_object()
                    .expect("a 3D panel's topics")
                    .keys()
                    .map(|topic| LayoutPath::parse(topic)),
            ),
            _ => panic!("a panel the layout test does not know: {panel}"),
        }
    }
    paths
}

/// `simulate --live`, watched by Foxglove's own client: the scene channels carry Foxglove's
/// published schemas and every message on them validates against them; every other channel's
/// messages validate against the schema it was advertised with; agent 5 is seen stopping at
/// the obstacle, drawn while it holds it (the non-cooperative Case 2's lost chain is the links
/// going red), and the reference where it is.
#[test]
fn foxglove_s_client_watches_a_simulation_in_foxglove_s_schemas() {
    // Its client must connect while the run lasts: see [`watched`].
    let _turn = fly(Flight::Alone);
    let dir = temp_dir();
    let port = free_port();
    let received_path = dir.path().join("received.jsonl");
    let scenario = scenario("paper-case2-noncooperative.toml");
    let mut simulation = coordinator();
    simulation
        .arg("simulate")
        .arg(&scenario)
        .arg("--out")
        .arg(dir.path().join("run"))
        .args(["--no-plots", "--quiet", "--time-scale", "40"])
        .arg("--live")
        .arg(format!("127.0.0.1:{port}"));
    let Some(received) = watched(simulation, port, &received_path) else {
        return;
    };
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
    let scene_at = |t_s: f64| {
        let time_ns = format!("{}", (t_s * 1e9) as u64);
        received
            .messages
            .iter()
            .find(|m| m["topic"] == "/scene" && m["time_ns"] == time_ns.as_str())
            .unwrap_or_else(|| panic!("no scene at {t_s} s"))
    };
    let entity = |scene: &serde_json::Value, id: &str| {
        scene["data"]["entities"]
            .as_array()
            .and_then(|e| e.iter().find(|e| e["id"] == id).cloned())
            .unwrap_or_else(|| panic!("no entity {id} in the scene"))
    };
    let red_after_loss = received.messages.iter().any(|m| {
        m["topic"] == "/scene"
            && entity(m, "links")["lines"][1]["points"]
                .as_array()
                .is_some_and(|p| !p.is_empty())
    });
    assert!(red_after_loss, "no lost link was drawn red");
    // The obstacle holds agent 5 over 50-85 s: drawn over it then, not after; the reference
    // is drawn where /reference says it is.
    let cubes = |t_s| {
        entity(scene_at(t_s), "obstacle_5")["cubes"]
            .as_array()
            .map(Vec::len)
    };
    assert_eq!(
        cubes(60.0),
        Some(1),
        "the obstacle is drawn while it holds agent 5"
    );
    assert_eq!(
        cubes(100.0),
        Some(0),
        "the obstacle is gone once it lets go"
    );
    let reference_at_100 = received
        .messages
        .iter()
        .find(|m| m["topic"] == "/reference" && m["data"]["t_s"] == 100.0)
        .expect("the reference at 100 s");
    assert_eq!(
        entity(scene_at(100.0), "reference")["spheres"][0]["pose"]["position"]["z"],
        reference_at_100["data"]["z_m"]
    );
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
    let _turn = fly(Flight::OffClock);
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
/// agent's timing per interval (lateness p99, overruns) as a series; the shipped layout
/// (`docs/foxglove-layout.json`) finds every topic and value it shows.
#[test]
fn foxglove_s_client_watches_a_fleet_with_its_timing_series() {
    // Its client must connect while the run lasts: see [`watched`].
    let _turn = fly(Flight::Alone);
    let dir = temp_dir();
    let port = free_port();
    let received_path = dir.path().join("received.jsonl");
    let fleet = fleet_name("live-fleet");
    let out = dir.path().join("run");
    let scenario = with_settings(
        "paper-case2-cooperative.toml",
        &[("loop_rate_hz", 200.0), ("duration_s", 40.0)],
        dir.path(),
    );
    let run = FleetRun::run(&scenario, &fleet, &out)
        .args(["--time-scale", "10", "--hang-timeout", "5s"])
        .args(["--report-interval", "500ms"])
        .arg("--live")
        .arg(format!("127.0.0.1:{port}"))
        .command();
    let Some(received) = watched(run, port, &received_path) else {
        return;
    };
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
    // The shipped layout shows this run: each of its topics is advertised, each plotted path
    // has numbers behind it.
    for path in layout_paths() {
        assert!(
            received
                .channels
                .iter()
                .any(|c| c["topic"] == path.topic.as_str()),
            "the layout reads {}, which is not advertised",
            path.text
        );
        assert!(
            path.field.is_empty() || path.plots_from(&received),
            "the layout plots {}, which no message gives",
            path.text
        );
    }
    assert!(fleet_processes(&fleet).is_empty());
}

/// `replay RUN_DIR --live`: a finished run served again, in the same schemas, its directory
/// left as it was.
#[test]
fn a_finished_run_is_replayed_to_foxglove_s_client() {
    // Its client must connect while the run lasts: see [`watched`].
    let _turn = fly(Flight::Alone);
    let dir = temp_dir();
    let out = dir.path().join("run");
    simulate(&scenario("paper-case2-noncooperative.toml"), &out);
    let before = std::fs::read(out.join("trajectory.csv")).expect("trajectory");
    let port = free_port();
    let received_path = dir.path().join("received.jsonl");
    let mut replay = coordinator();
    replay
        .arg("replay")
        .arg(&out)
        .args(["--quiet", "--time-scale", "80"])
        .arg("--live")
        .arg(format!("127.0.0.1:{port}"));
    let Some(received) = watched(replay, port, &received_path) else {
        return;
    };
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
