//! The coordinator, with the finite-time law besides the built-in ones. It starts
//! `finite-time-agent`, built beside it.

use std::process::ExitCode;

fn main() -> ExitCode {
    coordinator::main_with_laws(&[custom_law::LAW])
}
