//! One quadrotor agent in its own process: its command line ([`cli`]), what it is told
//! ([`options`]), the process ([`process`]) and its loop ([`agent_loop`]), which steps the paper's control (the `control` crate) from its neighbours'
//! states received over iceoryx2 (the `runtime` crate).

pub mod agent_loop;
pub mod cli;
pub mod options;
pub mod process;

use std::process::ExitCode;

use clap::Parser;
use cli::{AgentCli, RunAgent};

/// The agent's command line, with `laws` flown beside the built-in ones: the `main` of an
/// agent program of a researcher's own (`docs/laws.md`), started by the coordinator of the
/// same build.
pub fn main_with_laws(laws: &[scenario::laws::LawEntry]) -> ExitCode {
    if let Err(error) = scenario::laws::register_all(laws) {
        eprintln!("error: {error}");
        return ExitCode::from(2);
    }
    AgentCli::parse().run()
}

// The messages carry one value per channel of the control: the two counts are one contract.
const _: () = assert!(ipc_types::CHANNELS == control::vehicle::CHANNELS);
const _: () = assert!(ipc_types::PLANT_STATES == control::plant::PLANT_STATES);
