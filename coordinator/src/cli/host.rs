//! `coordinator host`: fly the agents another host's coordinator places here.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;

use super::fleet_flags::{parse_core_list, CoreList};

/// `--max-rt-priority`: a priority, or none.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MaxPriority(pub Option<i32>);

impl std::fmt::Display for MaxPriority {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.0 {
            Some(priority) => write!(f, "{priority}"),
            None => write!(f, "none"),
        }
    }
}

fn parse_max_priority(text: &str) -> Result<MaxPriority, String> {
    if text == "none" {
        return Ok(MaxPriority(None));
    }
    match text.parse::<i32>() {
        Ok(priority) if (1..=99).contains(&priority) => Ok(MaxPriority(Some(priority))),
        _ => Err(format!(
            "`{text}`: give a SCHED_FIFO priority from 1 to 99, or none"
        )),
    }
}

fn parse_max_agents(text: &str) -> Result<usize, String> {
    match text.parse::<usize>() {
        Ok(count) if (1..=ipc_types::MAX_AGENTS).contains(&count) => Ok(count),
        _ => Err(format!(
            "`{text}`: give a number of agents from 1 to {}",
            ipc_types::MAX_AGENTS
        )),
    }
}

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
    /// The cores this host lets agents be pinned to, e.g. 0,1 or 2-3 [default: every online
    /// core]: a launch asking for another is refused.
    #[arg(long, value_parser = parse_core_list)]
    pub cores: Option<CoreList>,
    /// The highest SCHED_FIFO priority an agent may run at here (1 to 99), or `none` for no
    /// real-time priority at all.
    #[arg(long, value_name = "PRIORITY|none", default_value_t = MaxPriority(Some(hosts::DEFAULT_MAX_FIFO_PRIORITY)), value_parser = parse_max_priority)]
    pub max_rt_priority: MaxPriority,
    /// Do not let agents lock their memory (a launch asking for it is refused).
    #[arg(long)]
    pub no_lock_memory: bool,
    /// The most agents this host flies at once.
    #[arg(long, default_value_t = hosts::DEFAULT_MAX_AGENTS, value_parser = parse_max_agents)]
    pub max_agents: usize,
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
            eprintln!("{}", hosts::INSECURE_WARNING);
        }
        let options = hosts::serve::HostOptions {
            name: args.name,
            listen: args.listen,
            keys: args.keys,
            limits: hosts::limits::HostLimits {
                cores: args.cores.map(|cores| cores.0),
                max_fifo_priority: args.max_rt_priority.0,
                lock_memory: !args.no_lock_memory,
                max_agents: args.max_agents,
            },
            agent_binary: anyhow::Context::context(
                launch::agent_binary(),
                "locating the agent binary beside the coordinator",
            )?,
            work_dir,
        };
        hosts::serve::serve(&options)?;
        Ok(ExitCode::SUCCESS)
    }
    #[cfg(not(feature = "cross-host"))]
    {
        let _ = args;
        anyhow::bail!("{}", hosts::NOT_BUILT)
    }
}
