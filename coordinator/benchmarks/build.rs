//! Records the versions of the crates a benchmark result depends on, from Cargo.lock, so that
//! results can be compared across machines and releases.

/// The workspace's lock file, from this crate's directory. The one path both read and watched:
/// a watched file that does not exist makes Cargo run this script and rebuild the crate and
/// every crate above it on every command.
const LOCK_FILE: &str = "../../Cargo.lock";

fn main() {
    let lock = std::fs::read_to_string(LOCK_FILE).unwrap_or_default();
    for name in ["iceoryx2", "hdrhistogram", "nalgebra", "crossbeam"] {
        let version = lock
            .split("[[package]]")
            .find(|block| block.contains(&format!("name = \"{name}\"\n")))
            .and_then(|block| block.lines().find(|l| l.starts_with("version = ")))
            .map(|l| {
                l.trim_start_matches("version = ")
                    .trim_matches('"')
                    .to_string()
            })
            .unwrap_or_else(|| "unknown".to_string());
        println!(
            "cargo:rustc-env=QF_VERSION_{}={version}",
            name.to_uppercase()
        );
    }
    println!("cargo:rerun-if-changed={LOCK_FILE}");
}
