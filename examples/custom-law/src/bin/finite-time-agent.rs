//! The agent, with the finite-time law besides the built-in ones.

use std::process::ExitCode;

fn main() -> ExitCode {
    agent::main_with_laws(&[custom_law::LAW])
}
