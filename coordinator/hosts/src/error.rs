//! Why the other hosts of a fleet could not be reached, started or asked.

/// What a coordinator built without the feature says when asked to fly across hosts.
pub const NOT_BUILT: &str = "this coordinator was built without fleets across hosts: build it \
     with `cargo build --release --workspace --features cross-host`";

/// What `--insecure` gives away, said every time it is used.
pub const INSECURE_WARNING: &str = "warning: --insecure: this fleet's sessions are plain TCP \
     without keys: anyone who reaches a host's port can launch agents there, stop the fleet and \
     publish states into it";

/// Why the other hosts of a fleet could not be reached, started or asked.
#[derive(Debug, thiserror::Error)]
pub enum HostsError {
    #[error("host `{host}`{}: {message}", if endpoint.is_empty() { String::new() } else { format!(" ({endpoint})") })]
    Host {
        host: String,
        endpoint: String,
        message: String,
    },
    #[error("{NOT_BUILT}")]
    NotBuilt,
}
