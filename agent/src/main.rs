//! `agent`: one quadrotor of a fleet, in its own process, with the built-in laws. Normally
//! started by `coordinator run`; it can be started by hand for custom setups.

use std::process::ExitCode;

fn main() -> ExitCode {
    agent::main_with_laws(&[])
}
