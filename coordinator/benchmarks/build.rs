//! Records the versions of the crates a benchmark result depends on, from Cargo.lock, so that
//! results can be compared across machines and releases.

fn main() {
    let lock = std::fs::read_to_string("../../Cargo.lock").unwrap_or_default();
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
    println!("cargo:rerun-if-changed=../Cargo.lock");
}
