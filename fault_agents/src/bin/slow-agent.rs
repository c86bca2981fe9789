//! The real agent, which turns slow once: from the fault on, every realtime tick is followed
//! by `QUADFLEET_BURN_US` microseconds (default 3000) of busy work on the agent's own thread, as
//! a tick whose computation outgrew its period would. A soak must blame this agent, not the
//! host.

use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use agent::cli::{AgentCli, RunAgent};
use clap::Parser;

/// The environment variable that sets how long each tick burns once the fault struck.
const BURN_ENV: &str = "QUADFLEET_BURN_US";

static SLOW: AtomicBool = AtomicBool::new(false);

fn main() -> ExitCode {
    let cli = AgentCli::parse();
    let burn = std::env::var(BURN_ENV)
        .ok()
        .and_then(|v| v.parse::<u64>().ok())
        .map_or(Duration::from_micros(3000), Duration::from_micros);
    fault_agents::strike_once(&cli, || SLOW.store(true, Ordering::Relaxed));
    cli.run_with(move |_tick| {
        if SLOW.load(Ordering::Relaxed) {
            let until = Instant::now() + burn;
            while Instant::now() < until {
                std::hint::spin_loop();
            }
        }
    })
}
