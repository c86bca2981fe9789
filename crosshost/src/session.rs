//! The Zenoh session of a process of a fleet across hosts.

pub use zenoh::Session;
use zenoh::Wait;

/// Where a session listens and whom it connects to, as Zenoh endpoints (`tcp/10.0.0.2:7447`).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Endpoints {
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    /// Route for the peers connected to this session (the coordinator's, so that two hosts
    /// that only reach the coordinator still hear each other).
    pub router: bool,
}

/// Why a session could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error(
        "`{endpoint}` is not a Zenoh endpoint: write PROTOCOL/ADDRESS:PORT, e.g. tcp/10.0.0.2:7447"
    )]
    Endpoint { endpoint: String },
    #[error("Zenoh refused the setting `{key}`: {reason}")]
    Config { key: String, reason: String },
    #[error("cannot open the Zenoh session (listening on {listen}): {reason}")]
    Open { listen: String, reason: String },
}

fn set(config: &mut zenoh::Config, key: &str, value: &str) -> Result<(), SessionError> {
    config
        .insert_json5(key, value)
        .map_err(|error| SessionError::Config {
            key: key.to_string(),
            reason: error.to_string(),
        })
}

fn json_list(items: &[String]) -> String {
    serde_json::Value::from(items.to_vec()).to_string()
}

/// Open a peer session on `endpoints`, with scouting off (no multicast: only the endpoints
/// given are reached).
pub fn open(endpoints: &Endpoints) -> Result<Session, SessionError> {
    for endpoint in endpoints.listen.iter().chain(&endpoints.connect) {
        if !scenario::hosts::is_endpoint(endpoint) {
            return Err(SessionError::Endpoint {
                endpoint: endpoint.clone(),
            });
        }
    }
    let mut config = zenoh::Config::default();
    let mode = if endpoints.router {
        "\"router\""
    } else {
        "\"peer\""
    };
    set(&mut config, "mode", mode)?;
    set(&mut config, "scouting/multicast/enabled", "false")?;
    set(&mut config, "scouting/gossip/enabled", "false")?;
    set(
        &mut config,
        "listen/endpoints",
        &json_list(&endpoints.listen),
    )?;
    set(
        &mut config,
        "connect/endpoints",
        &json_list(&endpoints.connect),
    )?;
    // A host that is not up yet is retried, not fatal: the coordinator decides how long to wait.
    set(&mut config, "connect/timeout_ms", "-1")?;
    set(&mut config, "connect/exit_on_failure", "false")?;
    zenoh::open(config)
        .wait()
        .map_err(|error| SessionError::Open {
            listen: if endpoints.listen.is_empty() {
                "nothing".to_string()
            } else {
                endpoints.listen.join(", ")
            },
            reason: error.to_string(),
        })
}
