//! quadfleet: the facade over the workspace's crates, so that the top-level `tests/`
//! and `benches/` can reach all of them.

pub use agent;
pub use comm_range;
pub use control;
pub use ipc_types;
pub use records;
pub use runtime;
pub use scenario;
pub use simulation;

/// Paths shared by the top-level tests and benches.
pub mod paths {
    use std::path::PathBuf;

    /// The workspace root.
    pub fn workspace_root() -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
    }

    /// A shipped scenario by file name.
    pub fn scenario(name: &str) -> PathBuf {
        workspace_root().join("scenarios").join(name)
    }

    /// A binary of the workspace built beside the running test executable
    /// (`target/<profile>/<name>`); `cargo build --workspace` puts it there.
    pub fn binary(name: &str) -> PathBuf {
        let exe = std::env::current_exe().unwrap_or_default();
        let mut dir = exe.parent().map(PathBuf::from).unwrap_or_default();
        if dir.ends_with("deps") {
            dir.pop();
        }
        dir.join(name)
    }
}
