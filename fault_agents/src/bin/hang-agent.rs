//! The real agent, which hangs once: SIGSTOP, so it stops publishing without dying.

use std::process::ExitCode;

use agent::cli::{AgentCli, RunAgent};
use clap::Parser;

fn main() -> ExitCode {
    let cli = AgentCli::parse();
    fault_agents::strike_once(&cli, || fault_agents::raise(libc::SIGSTOP));
    cli.run()
}
