//! The real agent, killed by SIGKILL once: as a crash, an OOM kill or `kill -9` would.

use std::process::ExitCode;

use agent::cli::{AgentCli, RunAgent};
use clap::Parser;

fn main() -> ExitCode {
    let cli = AgentCli::parse();
    fault_agents::strike_once(&cli, || fault_agents::raise(libc::SIGKILL));
    cli.run()
}
