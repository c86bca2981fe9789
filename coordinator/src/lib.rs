//! `coordinator`: design, simulate and run fleets of quadrotors under consensus tracking.
//! [`main_with_laws`] parses the command line and hands each subcommand to its function, in the
//! subcommand's own file under `cli`, with its flags. It is a library so that a program of a
//! researcher's own can be this coordinator with laws of its own registered (`docs/laws.md`);
//! the `coordinator` binary is it with the built-in laws.
//!
//! The commands' bodies are libraries beside this binary (`coordinator/<name>/`), each one
//! concern and each using only those above it (cargo refuses a circle between crates;
//! `tests/module_layers.rs` refuses one between the modules of a crate):
//! - `comm_range`: emulation of the communication range (which links are up).
//! - `records`: a run directory: its typed files, their writers and readers, and tables.
//! - `plots`: a run directory's plots.
//! - `design`: what `coordinator design` reports.
//! - `simulation`: the whole fleet in one process.
//! - `launch`: what a fleet run is told, the restart policy, injected faults and the hang
//!   rule, and an agent process started from it.
//! - `hosts`: the other hosts of a fleet across hosts, and the host process.
//! - `fleet`: the fleet as agent processes over iceoryx2, and their supervision.
//! - `soak`, `benchmarks`: long runs judged against thresholds, and latency benchmarks.
//! - `sweep`: one scenario key stepped over values, one case each.
//! - `fleet_tools`: looking at running fleets (list, status, stop, clean).

use std::process::ExitCode;

use anyhow::Result;
use clap::Parser;
use scenario::laws::LawEntry;

mod cli;

use cli::bench::BenchCommand;
use cli::{Cli, Command};

/// The coordinator's command line, with `laws` flown beside the built-in ones (the agents it
/// starts must know them too: the agent program beside it of the same build, see
/// [`launch::agent_binary`]).
pub fn main_with_laws(laws: &[LawEntry]) -> ExitCode {
    if let Err(error) = scenario::laws::register_all(laws) {
        eprintln!("error: {error}");
        return ExitCode::from(2);
    }
    let cli = Cli::parse();
    // Commands that only print end quietly when their reader goes away (`coordinator list |
    // head`), as Unix tools do; commands that fly a fleet keep Rust's default, so that a
    // closed pipe cannot kill a coordinator in the middle of a run.
    let prints_only = matches!(
        cli.command,
        Command::Design(_)
            | Command::List(_)
            | Command::Status(_)
            | Command::Report(_)
            | Command::Compare(_)
            | Command::Completions(_)
    );
    if prints_only {
        // SAFETY: resetting a signal's disposition before any thread starts.
        unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    }
    // Before anything opens iceoryx2: a mistyped domain would put this process (and the agents
    // it starts) in the machine's default one.
    if let Err(error) = runtime::transport::check_domain() {
        eprintln!("error: {error}");
        return ExitCode::from(2);
    }
    runtime::transport_log::said_briefly(|| match dispatch(cli.command) {
        Ok(code) => code,
        Err(error) => {
            eprintln!("error: {}", cli::output::error_text(&error));
            ExitCode::from(2)
        }
    })
}

fn dispatch(command: Command) -> Result<ExitCode> {
    match command {
        Command::Design(args) => cli::design::design(args),
        Command::Simulate(args) => cli::simulate::simulate(args),
        Command::Sweep(args) => cli::sweep::sweep(args),
        Command::Host(args) => cli::host::host(args),
        Command::Keys(args) => cli::keys::keys(args),
        Command::Run(args) => cli::run::run(args),
        Command::Soak(args) => cli::soak::soak(args),
        Command::Spin(args) => cli::tools::spin(args),
        Command::List(args) => cli::tools::list(args),
        Command::Status(args) => cli::tools::status(args),
        Command::Stop(args) => cli::tools::stop(args),
        Command::Clean => cli::tools::clean(),
        Command::Report(args) => cli::run_records::report(args),
        Command::Replay(args) => cli::replay::replay(args),
        Command::Plot(args) => cli::run_records::plot(args),
        Command::Compare(args) => cli::run_records::compare(args),
        Command::Completions(args) => {
            cli::completions::completions(args, <Cli as clap::CommandFactory>::command())
        }
        Command::Bench(args) => match args.what {
            BenchCommand::Transport(args) => cli::bench::bench_transport(args),
            BenchCommand::Fleet(args) => cli::bench::bench_fleet(args),
        },
        Command::BenchPeer(args) => cli::bench::bench_peer(args),
    }
}
