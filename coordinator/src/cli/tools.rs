//! `coordinator list`, `status`, `stop`, `clean` and `spin`: looking at and tidying up after fleets.

use ipc_types::names::FleetName;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, Result};

use launch::supervise::parse_duration;

use super::output::{parse_json_target, JsonTarget};

/// `coordinator spin`'s flags.
#[derive(clap::Args)]
pub struct SpinArgs {
    #[arg(long, value_delimiter = ',')]
    pub cores: Vec<usize>,
    /// How long to spin (a bare number is seconds).
    #[arg(long, alias = "seconds", value_parser = parse_duration)]
    pub duration: std::time::Duration,
}

/// `coordinator spin` (hidden): the in-built competing load of `soak --load`.
pub fn spin(args: SpinArgs) -> Result<ExitCode> {
    runtime::rt::install_termination_handler();
    soak::spin(&args.cores, args.duration.as_secs_f64());
    Ok(ExitCode::SUCCESS)
}

/// `coordinator list`'s flags.
#[derive(clap::Args)]
pub struct ListArgs {
    /// Print JSON instead of the table: on stdout (`--json`, `--json -`) or into FILE (`--json
    /// FILE`).
    #[arg(long, value_name = "FILE", num_args = 0..=1, default_missing_value = "-", value_parser = parse_json_target)]
    pub json: Option<JsonTarget>,
}

/// `coordinator list`.
pub fn list(args: ListArgs) -> Result<ExitCode> {
    let fleets = fleet_tools::live_fleets();
    if let Some(target) = &args.json {
        target.write(&fleets)?;
        if target == &JsonTarget::Stdout {
            return Ok(ExitCode::SUCCESS);
        }
    }
    if fleets.is_empty() {
        println!("no fleet is running");
    } else {
        use control::design::agent_ranges;
        use fleet_tools::status::host_label;
        println!(
            "{:<40} {:>7} {:>10} {:>16}  hosts",
            "fleet", "agents", "uptime", "coordinator pid"
        );
        for f in &fleets {
            let pid = f.coordinator_pid.map_or("-".to_string(), |p| p.to_string());
            let uptime = f.uptime_s.map_or("-".to_string(), |s| format!("{s:.0} s"));
            // Where the agents fly: each host's agents, or which host this machine is.
            let hosts = match &f.this_host {
                Some(host) => format!("this is host {host}, its coordinator is elsewhere"),
                None if f.hosts.is_empty() => "-".to_string(),
                None => f
                    .hosts
                    .iter()
                    .map(|h| {
                        format!(
                            "{} {}",
                            host_label(h.host.as_deref()),
                            agent_ranges(&h.agents)
                        )
                    })
                    .collect::<Vec<_>>()
                    .join("; "),
            };
            println!(
                "{:<40} {:>7} {:>10} {:>16}  {hosts}",
                f.fleet, f.agents, uptime, pid
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// `coordinator status`'s flags.
#[derive(clap::Args)]
pub struct StatusArgs {
    /// The fleet's name (see `coordinator list`).
    pub fleet: FleetName,
    /// Print the table once and exit.
    #[arg(long)]
    pub once: bool,
    /// Stream the table as JSON Lines, one line per refresh (with --once, one line): on stdout
    /// (`--json`, `--json -`) or into FILE (`--json FILE`).
    #[arg(long, value_name = "FILE", num_args = 0..=1, default_missing_value = "-", value_parser = parse_json_target)]
    pub json: Option<JsonTarget>,
    /// Time between two refreshes (a bare number is seconds).
    #[arg(long, value_parser = parse_duration, default_value = "500ms")]
    pub refresh: std::time::Duration,
}

/// `coordinator status`.
pub fn status(args: StatusArgs) -> Result<ExitCode> {
    use std::io::IsTerminal;
    let refresh = args.refresh;
    runtime::rt::install_termination_handler();
    let mut watcher = fleet_tools::status::StatusWatcher::attach(&args.fleet)?;
    // A moment of states first, for the jitter figure.
    let settle = std::time::Instant::now() + refresh.min(Duration::from_millis(300));
    while std::time::Instant::now() < settle {
        watcher.poll()?;
        std::thread::sleep(Duration::from_millis(5));
    }
    let in_place = std::io::stdout().is_terminal() && args.json.is_none() && !args.once;
    // JSON Lines: one compact document per refresh, into a file opened once.
    let mut lines = match &args.json {
        Some(JsonTarget::File(path)) => Some(
            std::fs::File::create(path)
                .with_context(|| format!("creating --json {}", path.display()))?,
        ),
        _ => None,
    };
    loop {
        watcher.poll()?;
        let table = watcher.table();
        if let Some(target) = &args.json {
            let line = serde_json::to_string(&table)?;
            match (&mut lines, target) {
                (Some(file), JsonTarget::File(path)) => {
                    use std::io::Write;
                    writeln!(file, "{line}")
                        .and_then(|()| file.flush())
                        .with_context(|| format!("writing --json {}", path.display()))?;
                }
                _ => println!("{line}"),
            }
        } else {
            if in_place {
                // Home and clear: the table is redrawn where it was.
                print!("\x1b[H\x1b[2J");
            }
            print!("{}", fleet_tools::status::table_text(&table));
        }
        if args.once {
            return Ok(ExitCode::SUCCESS);
        }
        let next = std::time::Instant::now() + refresh;
        while std::time::Instant::now() < next {
            if runtime::rt::termination_requested() {
                return Ok(ExitCode::SUCCESS);
            }
            watcher.poll()?;
            std::thread::sleep(Duration::from_millis(5));
        }
        if !watcher.fleet_running() {
            println!("fleet `{}` has ended", args.fleet);
            return Ok(ExitCode::SUCCESS);
        }
    }
}

/// `coordinator stop`'s flags.
#[derive(clap::Args)]
pub struct StopArgs {
    /// The fleet's name (see `coordinator list`).
    pub fleet: FleetName,
}

/// `coordinator stop`.
pub fn stop(args: StopArgs) -> Result<ExitCode> {
    let pid = fleet_tools::stop_fleet(&args.fleet, Duration::from_secs(15))?;
    println!("stopped fleet `{}` (coordinator pid {pid})", args.fleet);
    Ok(ExitCode::SUCCESS)
}

/// `coordinator clean`.
pub fn clean() -> Result<ExitCode> {
    let cleaned = runtime::transport::clean_stale_resources();
    println!("removed the resources of {cleaned} dead iceoryx2 node(s)");
    Ok(ExitCode::SUCCESS)
}
