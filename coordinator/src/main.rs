//! `coordinator`: design, simulate and run fleets of quadrotors under consensus tracking.
//! This file parses the command line and hands each subcommand to its function in
//! [`cli::commands`].

use std::process::ExitCode;

use anyhow::Result;
use clap::Parser;

mod cli;

use cli::args::{BenchCommand, Cli, Command};
use cli::commands;

fn main() -> ExitCode {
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
    match dispatch(cli.command) {
        Ok(code) => code,
        Err(error) => {
            eprintln!("error: {}", commands::error_text(&error));
            ExitCode::from(2)
        }
    }
}

fn dispatch(command: Command) -> Result<ExitCode> {
    match command {
        Command::Design(args) => commands::design(args),
        Command::Simulate(args) => commands::simulate(args),
        Command::Sweep(args) => commands::sweep(args),
        Command::Host(args) => commands::host(args),
        Command::Run(args) => commands::run(args),
        Command::Soak(args) => commands::soak(args),
        Command::Spin(args) => commands::spin(args),
        Command::List(args) => commands::list(args),
        Command::Status(args) => commands::status(args),
        Command::Stop(args) => commands::stop(args),
        Command::Clean => commands::clean(),
        Command::Report(args) => commands::report(args),
        Command::Plot(args) => commands::plot(args),
        Command::Compare(args) => commands::compare(args),
        Command::Completions(args) => commands::completions(args),
        Command::Bench(args) => match args.what {
            BenchCommand::Transport(args) => commands::bench_transport(args),
            BenchCommand::Fleet(args) => commands::bench_fleet(args),
        },
        Command::BenchPeer(args) => commands::bench_peer(args),
    }
}
