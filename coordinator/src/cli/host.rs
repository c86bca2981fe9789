//! `coordinator host`: fly the agents another host's coordinator places here.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;

/// `coordinator host`'s flags.
#[derive(clap::Args)]
pub struct HostArgs {
    /// This host's name, as the coordinator's hosts file gives it: 1 to 32 of a-z, 0-9, `_`
    /// or `-`.
    #[arg(long)]
    pub name: String,
    /// Where this host's Zenoh session listens, e.g. quic/10.77.0.2:7447 (repeatable): the
    /// hosts file's `endpoint` for this host.
    #[arg(long, required = true)]
    pub listen: Vec<String>,
    /// The directory holding the fleet's CA certificate and this host's certificate and key
    /// (`coordinator keys`): every link is mutual TLS, and only the fleet's coordinator may
    /// ask anything of this host.
    #[arg(long, value_name = "DIR", required_unless_present = "insecure")]
    pub keys: Option<PathBuf>,
    /// Listen on plain TCP without keys: anyone who reaches the port can launch agents here,
    /// stop them and publish into the fleet. For a network of your own only.
    #[arg(long, conflicts_with = "keys")]
    pub insecure: bool,
    /// Where each fleet's copy of its scenario and its agents' files are kept while it flies
    /// [default: the system's temporary directory, quadfleet-host-NAME].
    #[arg(long)]
    pub work_dir: Option<PathBuf>,
}

/// `coordinator host`.
pub fn host(args: HostArgs) -> Result<ExitCode> {
    #[cfg(feature = "cross-host")]
    {
        let work_dir = args
            .work_dir
            .unwrap_or_else(|| std::env::temp_dir().join(format!("quadfleet-host-{}", args.name)));
        if args.insecure {
            eprintln!("{}", coordinator::hosts::INSECURE_WARNING);
        }
        let options = coordinator::hosts::serve::HostOptions {
            name: args.name,
            listen: args.listen,
            keys: args.keys,
            agent_binary: anyhow::Context::context(
                coordinator::launch::agent_binary(),
                "locating the agent binary beside the coordinator",
            )?,
            work_dir,
        };
        coordinator::hosts::serve::serve(&options)?;
        Ok(ExitCode::SUCCESS)
    }
    #[cfg(not(feature = "cross-host"))]
    {
        let _ = args;
        anyhow::bail!("{}", coordinator::hosts::NOT_BUILT)
    }
}
