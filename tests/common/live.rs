//! The Foxglove client of the live-view tests (`tests/live_client`: Foxglove's own
//! `FoxgloveClient` under Node.js) and what it received.

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

/// A free port on 127.0.0.1 (free when asked; the tests each ask for their own).
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

pub fn client_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/live_client")
}

/// Where the Foxglove client cannot run: a failure where `QUADFLEET_REQUIRE_LIVE_CLIENT` is
/// set (as `.ci/run` sets it), so that CI never passes these tests without watching; SKIPPED
/// elsewhere.
pub fn client_missing(why: &str) -> Option<Child> {
    if std::env::var_os("QUADFLEET_REQUIRE_LIVE_CLIENT").is_some() {
        panic!("the Foxglove client is required and {why}");
    }
    eprintln!("SKIPPED: {why}");
    None
}

/// Start the Foxglove client on 127.0.0.1:`port`, writing what it receives into `out`; `None`
/// where Node.js or the client's packages are missing (see [`client_missing`]).
pub fn foxglove_client(port: u16, out: &Path) -> Option<Child> {
    foxglove_client_at(Command::new("node"), &format!("ws://127.0.0.1:{port}"), out)
}

/// Start the Foxglove client with `node` (a command that runs Node.js: `node` itself, or
/// `ip netns exec NS node`), watching `url`, writing what it receives into `out`.
pub fn foxglove_client_at(mut node: Command, url: &str, out: &Path) -> Option<Child> {
    if !client_dir()
        .join("node_modules/@foxglove/ws-protocol")
        .is_dir()
    {
        return client_missing(
            "the Foxglove client is not installed (npm ci --prefix tests/live_client)",
        );
    }
    let child = node
        .current_dir(client_dir())
        .arg("client.mjs")
        .arg(url)
        .arg(out)
        .stdout(Stdio::null())
        .spawn();
    match child {
        Ok(child) => Some(child),
        Err(error) => client_missing(&format!("node cannot start: {error}")),
    }
}

/// What the Foxglove client wrote: the channels it was offered and each message it got.
pub struct Received {
    pub channels: Vec<serde_json::Value>,
    pub messages: Vec<serde_json::Value>,
}

pub fn received(path: &Path) -> Received {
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
pub fn published(name: &str) -> serde_json::Value {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("coordinator/records/foxglove-schemas")
        .join(name);
    serde_json::from_str(&std::fs::read_to_string(path).expect("schema")).expect("JSON")
}

/// Every message on `topic` valid against `schema`, and at least one of them; how many.
pub fn all_valid(received: &Received, topic: &str, schema: &serde_json::Value) -> usize {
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
pub fn advertised_schema(received: &Received, topic: &str) -> serde_json::Value {
    let channel = received
        .channels
        .iter()
        .find(|c| c["topic"] == topic)
        .unwrap_or_else(|| panic!("{topic} not advertised"));
    assert_eq!(channel["encoding"], "json");
    assert_eq!(channel["schemaEncoding"], "jsonschema");
    serde_json::from_str(channel["schema"].as_str().expect("schema text")).expect("JSON")
}
