//! The Zenoh session of a process of a fleet across hosts.

pub use zenoh::Session;
use zenoh::Wait;

use crate::keys::MemberKeys;

/// Where a session listens and whom it connects to, as Zenoh endpoints (`quic/10.0.0.2:7447`),
/// and how it keeps strangers out.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Endpoints {
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    /// Route for the peers connected to this session (the coordinator's, so that two hosts
    /// that only reach the coordinator still hear each other).
    pub router: bool,
    pub security: Security,
}

/// How a session keeps strangers out.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub enum Security {
    /// No endpoint at all (a session that only this process uses).
    #[default]
    Local,
    /// Mutual TLS (QUIC) with the fleet's keys: only `quic/` endpoints, and only peers holding a
    /// certificate of the fleet's CA get through the handshake; `access` (Zenoh's access
    /// control, as JSON) then says what each of them may do, by its certificate's name.
    MutualTls {
        keys: MemberKeys,
        access: serde_json::Value,
    },
    /// Plain TCP: anyone who reaches a port is in (`--insecure`).
    Insecure,
}

/// Why a session could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error(
        "`{endpoint}` is not a Zenoh endpoint: write PROTOCOL/ADDRESS:PORT, e.g. tcp/10.0.0.2:7447"
    )]
    Endpoint { endpoint: String },
    #[error("`{endpoint}` is not a quic/ endpoint: a fleet with keys talks mutual TLS only")]
    NotTls { endpoint: String },
    #[error("`{endpoint}` needs the fleet's keys: quic/ endpoints are mutual TLS")]
    TlsWithoutKeys { endpoint: String },
    #[error("endpoints given without a way to keep strangers out (internal: Security::Local)")]
    LocalWithEndpoints,
    #[error("Zenoh refused the setting `{key}`: {reason}")]
    Config { key: String, reason: String },
    #[error("cannot open the Zenoh session (listening on {listen}): {reason}")]
    Open { listen: String, reason: String },
}

/// Zenoh's runtimes, five thread pools by default (app, acceptor, tx, rx with two workers,
/// net), handed over to one worker thread, unless `ZENOH_RUNTIME` says otherwise. A state that
/// crosses goes from one of them to the next (a put, the send queue, QUIC's driver, the
/// socket), each hop a thread's wake-up: on one thread most hops are a task switch. Measured
/// on host b's process (Case 2 at 1 kHz, agents 4 and 5 there; 32 agents of 64 over two
/// hosts): 12.6-13.5 instead of 18.6-20.1 % of a core, 43-46 instead of 54-76 %, the same
/// latencies (docs/hosts.md). Zenoh reads
/// the variable when it first starts a runtime: call this before the process's first session,
/// while it has no other thread (the variable is the process's).
pub fn engine_on_one_thread() {
    const VARIABLE: &str = "ZENOH_RUNTIME";
    if std::env::var_os(VARIABLE).is_none() {
        std::env::set_var(
            VARIABLE,
            "(app: (worker_threads: 1), acc: (handover: app), tx: (handover: app), \
             rx: (handover: app), net: (handover: app))",
        );
    }
}

fn set(config: &mut zenoh::Config, key: &str, value: &str) -> Result<(), SessionError> {
    config
        .insert_json5(key, value)
        .map_err(|error| SessionError::Config {
            key: key.to_string(),
            reason: error.to_string(),
        })
}

/// Mutual TLS on every link, over QUIC only, and the access control rules. Not Zenoh's `tls/`
/// links: they read and write one rustls stream from two threads at once (eclipse-zenoh/zenoh
/// #2557), which broke a fleet's link within a second at 2,000 states a second ("TX task
/// failed: handshake not complete"). QUIC (quinn) keeps its send and receive sides apart and
/// reads the same keys (`transport/link/tls/...`).
fn set_mutual_tls(
    config: &mut zenoh::Config,
    keys: &MemberKeys,
    access: &serde_json::Value,
) -> Result<(), SessionError> {
    let path = |p: &std::path::Path| serde_json::Value::from(p.to_string_lossy()).to_string();
    set(config, "transport/link/protocols", "[\"quic\"]")?;
    set(
        config,
        "transport/link/tls/root_ca_certificate",
        &path(&keys.ca_certificate),
    )?;
    for side in ["listen", "connect"] {
        set(
            config,
            &format!("transport/link/tls/{side}_certificate"),
            &path(&keys.certificate),
        )?;
        set(
            config,
            &format!("transport/link/tls/{side}_private_key"),
            &path(&keys.key),
        )?;
    }
    set(config, "transport/link/tls/enable_mtls", "true")?;
    // Who a peer is comes from its certificate's name in the access rules, not from the
    // address it was reached at (hosts are often reached by IP).
    set(config, "transport/link/tls/verify_name_on_connect", "false")?;
    set(config, "access_control", &access.to_string())
}

fn json_list(items: &[String]) -> String {
    serde_json::Value::from(items.to_vec()).to_string()
}

/// Open a peer session on `endpoints`, with scouting off (no multicast: only the endpoints
/// given are reached).
pub fn open(endpoints: &Endpoints) -> Result<Session, SessionError> {
    let all = || endpoints.listen.iter().chain(&endpoints.connect);
    for endpoint in all() {
        if !scenario::hosts::is_endpoint(endpoint) {
            return Err(SessionError::Endpoint {
                endpoint: endpoint.clone(),
            });
        }
        let quic = endpoint.starts_with("quic/");
        match &endpoints.security {
            Security::MutualTls { .. } if !quic => {
                return Err(SessionError::NotTls {
                    endpoint: endpoint.clone(),
                })
            }
            Security::Insecure if quic => {
                return Err(SessionError::TlsWithoutKeys {
                    endpoint: endpoint.clone(),
                })
            }
            Security::Local => return Err(SessionError::LocalWithEndpoints),
            _ => {}
        }
    }
    zenoh::try_init_log_from_env();
    let mut config = zenoh::Config::default();
    if let Security::MutualTls { keys, access } = &endpoints.security {
        set_mutual_tls(&mut config, keys, access)?;
    }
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
