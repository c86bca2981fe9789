//! The `coordinator` command line: its flags ([`args`]), one function per subcommand
//! ([`commands`]) and the progress display of long work ([`progress`]).

pub mod args;
pub mod commands;
pub mod progress;
