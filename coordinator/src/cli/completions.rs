//! `coordinator completions`: shell completions from the flags' definitions.

use std::process::ExitCode;

use anyhow::Result;

/// `coordinator completions`'s flags.
#[derive(clap::Args)]
pub struct CompletionsArgs {
    /// bash, zsh, fish, elvish or powershell.
    pub shell: clap_complete::Shell,
}

/// `coordinator completions`.
/// Completions for `command`, the whole command line's definition (the caller's, which holds
/// every subcommand).
pub fn completions(args: CompletionsArgs, mut command: clap::Command) -> Result<ExitCode> {
    clap_complete::generate(
        args.shell,
        &mut command,
        "coordinator",
        &mut std::io::stdout(),
    );
    Ok(ExitCode::SUCCESS)
}
