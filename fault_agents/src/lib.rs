//! Agents that fail on purpose, one fault each, for the fault tests and for trying the
//! coordinator's supervision by hand (`coordinator run --agent-program 3=target/debug/crash-agent`).
//!
//! Each is the real agent with one fault added, which strikes once: in the first incarnation
//! only (a restarted agent, started with `--rejoin`, behaves), `QUADFLEET_FAULT_AFTER_S`
//! seconds after the process started (default 2).

use std::time::Duration;

/// The environment variable that sets when the fault strikes.
pub const FAULT_AFTER_ENV: &str = "QUADFLEET_FAULT_AFTER_S";

/// Seconds from the process's start to the fault.
pub fn fault_after() -> Duration {
    std::env::var(FAULT_AFTER_ENV)
        .ok()
        .and_then(|v| v.parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s >= 0.0)
        .map_or(Duration::from_secs(2), Duration::from_secs_f64)
}

/// Run `fault` on a thread of its own after [`fault_after`], unless this is a restarted agent.
pub fn strike_once(cli: &agent::cli::AgentCli, fault: impl FnOnce() + Send + 'static) {
    if cli.rejoin {
        return;
    }
    let after = fault_after();
    let spawned = std::thread::Builder::new()
        .name("fault".to_string())
        .spawn(move || {
            std::thread::sleep(after);
            fault();
        });
    if let Err(e) = spawned {
        eprintln!("fault agent: cannot start the fault thread: {e}");
    }
}

/// Send `signal` to this whole process.
pub fn raise(signal: libc::c_int) {
    // SAFETY: kill(2) on our own pid.
    unsafe { libc::kill(libc::getpid(), signal) };
}
