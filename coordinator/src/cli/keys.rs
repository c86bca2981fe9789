//! `coordinator keys`: make a fleet's CA and its members' certificates and keys, and say how a
//! fleet across hosts uses them.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;

/// `coordinator keys`'s flags.
#[derive(clap::Args)]
pub struct KeysArgs {
    /// The directory to write the keys into (created; nothing in it is ever overwritten).
    pub dir: PathBuf,
    /// A host of the fleet, by its `coordinator host --name` (repeatable): it gets a
    /// certificate and key of its own. The coordinator always gets one.
    #[arg(long = "host", value_name = "NAME", required = true)]
    pub hosts: Vec<String>,
    /// How long the certificates are valid, in days from now.
    #[arg(long, default_value_t = 365, value_parser = clap::value_parser!(u32).range(1..=36500))]
    pub days: u32,
}

/// `coordinator keys`.
pub fn keys(args: KeysArgs) -> Result<ExitCode> {
    #[cfg(feature = "cross-host")]
    {
        use crosshost::keys::{make_fleet_keys, Member, CA_CERTIFICATE};
        let made = make_fleet_keys(&args.dir, &args.hosts, args.days)?;
        let dir = args.dir.display();
        println!("wrote the fleet's keys ({} days):", args.days);
        for file in &made.files {
            println!("  {}", file.display());
        }
        println!();
        println!("Keep {dir}/ca.key off the hosts: it makes new members. On the coordinator's");
        println!("machine, beside {dir}, a hosts file (fill in the addresses and the agents):");
        println!();
        println!("  listen = [\"quic/COORDINATOR_ADDRESS:7447\"]");
        println!("  keys = \"{dir}\"");
        for name in &args.hosts {
            println!();
            println!("  [[host]]");
            println!("  name = \"{name}\"");
            println!(
                "  endpoint = \"quic/ADDRESS_OF_{}:7447\"",
                name.to_uppercase()
            );
            println!("  agents = [AGENTS_ON_{}]", name.to_uppercase());
        }
        println!();
        println!(
            "On each host, a directory holding {CA_CERTIFICATE} and that host's two files, then:"
        );
        for name in &args.hosts {
            let stem = Member::Host(name.clone()).file_stem();
            println!(
                "  host {name} ({CA_CERTIFICATE}, {stem}.pem, {stem}.key): coordinator host --name {name} --listen quic/ADDRESS_OF_{}:7447 --keys DIR",
                name.to_uppercase()
            );
        }
        Ok(ExitCode::SUCCESS)
    }
    #[cfg(not(feature = "cross-host"))]
    {
        let _ = args;
        anyhow::bail!("{}", hosts::NOT_BUILT)
    }
}
