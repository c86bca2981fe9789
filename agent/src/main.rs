//! `agent`: one quadrotor of a fleet, in its own process. Normally started by
//! `coordinator run`; it can be started by hand for custom setups.

use std::process::ExitCode;

use agent::cli::{AgentCli, RunAgent};
use clap::Parser;

fn main() -> ExitCode {
    AgentCli::parse().run()
}
