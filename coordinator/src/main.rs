//! `coordinator`: design, simulate and run fleets of quadrotors under consensus tracking, with
//! the built-in laws (the command line and its commands are the `coordinator` library).

use std::process::ExitCode;

fn main() -> ExitCode {
    coordinator::main_with_laws(&[])
}
