//! The flags every command that flies a fleet shares: the agents' processes and real-time settings, the fleet's name, cores, restarts and injected faults, and their merge into run options.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use ipc_types::names::FleetName;
use runtime::rt::RealtimeSettings;
use scenario::hosts::HostsPlan;
use scenario::{RestartKind, Scenario};

use launch::policy::{RealtimeAsk, RealtimeError, DEFAULT_MAX_RESTARTS, DEFAULT_RESTART_BACKOFF};
use launch::supervise::{parse_duration, Injection, MAX_BACKOFF};

/// Where and how the agent processes run: shared by `run`, `soak` and `bench fleet`.
#[derive(clap::Args)]
pub struct AgentProcessArgs {
    /// Spread the agents over these cores, as taskset writes them: 0,1 or 0-3 or 0-1,3 (each
    /// must be online on this machine).
    #[arg(long, value_parser = parse_core_list)]
    pub cores: Option<CoreList>,
    /// Require the real-time settings (SCHED_FIFO for the agents, mlockall, /dev/cpu_dma_latency
    /// held at 0): refuse to start when one of them is not permitted. Without --rt or --no-rt
    /// a realtime fleet gets each setting this process may apply (root, or CAP_SYS_NICE,
    /// CAP_IPC_LOCK and the limits), and one line says which.
    #[arg(long, conflicts_with = "no_rt")]
    pub rt: bool,
    /// Fly without the real-time settings.
    #[arg(long)]
    pub no_rt: bool,
    /// The agents' SCHED_FIFO priority (1 to 98: the host probe runs one above).
    #[arg(long, default_value_t = 80, value_parser = clap::value_parser!(i32).range(1..=98))]
    pub rt_priority: i32,
    /// Give every agent its own loop phase, spread over one period (agent i wakes i/N of a
    /// period after agent 1), so that neighbours' states are fresher when used (realtime).
    /// Without --stagger, --no-stagger or --phase-groups the agents wake in phase groups 150 us
    /// apart or more (6 at 1 kHz: five agents each in their own, the sixth empty).
    #[arg(long, conflicts_with_all = ["no_stagger", "phase_groups"])]
    pub stagger: bool,
    /// Wake every agent at the same phase.
    #[arg(long, conflicts_with = "phase_groups")]
    pub no_stagger: bool,
    /// Spread the agents' wake-ups over this many phase groups (1: all at once).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub phase_groups: Option<u32>,
    /// Start the fleet's clock where it falls, without the survey of the host's pauses.
    /// By default (realtime) a thread on each of the fleet's cores wakes every 40 us for 200 ms
    /// before the start, and the clock starts where the late wake-ups it saw would delay the
    /// agents least (a VM here holds its timers up to 280 us every 10 ms at a fixed instant),
    /// and the host probe of a soak or bench case wakes beside the most exposed agent of each
    /// core. Without the survey the probe keeps the phase it started at.
    #[arg(long)]
    pub no_phase_placement: bool,
}

impl AgentProcessArgs {
    /// The phase groups the flags ask for (`None`: the default, which depends on the fleet).
    pub fn phase_groups_asked(&self) -> Option<u32> {
        if self.stagger {
            Some(u32::MAX)
        } else if self.no_stagger {
            Some(1)
        } else {
            self.phase_groups
        }
    }

    /// The phase groups of `agent_count` agents at a wall period of `period_ns`: as the flags
    /// say, else `runtime::schedule::default_phase_groups`.
    pub fn phase_groups(&self, period_ns: u64, agent_count: usize) -> u32 {
        match self.phase_groups_asked() {
            // --stagger: each agent its own group, i/N of a period after agent 1.
            Some(u32::MAX) => agent_count.max(1) as u32,
            Some(groups) => groups.max(1),
            None => runtime::schedule::default_phase_groups(period_ns),
        }
    }

    /// The real-time settings a fleet in `mode` flies with, and the one line that says so
    /// (`None`: nothing to say).
    pub fn realtime(
        &self,
        mode: ipc_types::RunMode,
    ) -> Result<(RealtimeSettings, Option<String>), RealtimeError> {
        let ask = if self.rt {
            RealtimeAsk::Require
        } else if self.no_rt {
            RealtimeAsk::Refuse
        } else {
            RealtimeAsk::Permitted
        };
        launch::policy::realtime_settings(ask, self.rt_priority, mode)
    }
}

/// Where the fleet's agents fly: shared by `run` and `soak`.
#[derive(clap::Args)]
pub struct HostsArgs {
    /// Fly the agents a hosts file places on other hosts there (each runs `coordinator host`);
    /// the rest fly here (feature `cross-host`; see docs/hosts.md).
    #[arg(long, value_name = "HOSTS_FILE")]
    pub hosts: Option<PathBuf>,
    /// Take a hosts file without `keys`: its sessions are plain TCP, which anyone who reaches a
    /// host's port can join. For a network of your own only.
    #[arg(long, requires = "hosts")]
    pub insecure: bool,
}

impl HostsArgs {
    /// The hosts file of `--hosts` read for a fleet of `agent_count` agents, checked against
    /// the build and its keys against `--insecure`; `None` without `--hosts`.
    pub fn plan(&self, agent_count: usize) -> Result<Option<HostsPlan>> {
        let Some(hosts_file) = &self.hosts else {
            return Ok(None);
        };
        let plan = HostsPlan::load(hosts_file, agent_count)?;
        if !cfg!(feature = "cross-host") {
            bail!("--hosts {}: {}", hosts_file.display(), hosts::NOT_BUILT);
        }
        match (&plan.keys, self.insecure) {
            (None, false) => bail!(
                "{}: names no `keys`, so its sessions would be plain TCP, which anyone who reaches a host's port can join: make the fleet's keys with `coordinator keys` and name them with `keys = \"DIR\"` (see docs/hosts.md), or pass --insecure",
                hosts_file.display()
            ),
            (Some(_), true) => bail!(
                "--insecure with {}, which names the fleet's keys: its sessions are mutual TLS (drop --insecure)",
                hosts_file.display()
            ),
            (None, true) => eprintln!("{}", hosts::INSECURE_WARNING),
            (Some(_), false) => {}
        }
        Ok(Some(plan))
    }

    /// Place the agents the hosts file of `--hosts` puts elsewhere on those hosts in `options`
    /// ([`HostsArgs::plan`]), `fleet`'s flags checked against what a host can do. Nothing to
    /// do without `--hosts`.
    pub fn place(
        &self,
        fleet: &FleetArgs,
        scenario: &Scenario,
        options: &mut fleet::RunOptions,
    ) -> Result<()> {
        let Some(plan) = self.plan(scenario.agent_count())? else {
            return Ok(());
        };
        if !fleet.agent_program.is_empty() {
            bail!("--hosts flies some agents elsewhere: --agent-program runs a program of this host's and is not taken with --hosts (a host starts only its own agent binary)");
        }
        options.fly_on_hosts(plan);
        Ok(())
    }
}

/// How the fleet's processes run: shared by `run` and `soak`.
#[derive(clap::Args)]
pub struct FleetArgs {
    /// Simulated seconds per wall second (realtime).
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    pub time_scale: f64,
    #[command(flatten)]
    pub process: AgentProcessArgs,
    /// Fleet name (namespaces the iceoryx2 services): 1 to 64 letters, digits, `_` or `-`;
    /// default: the scenario's name with every other character made `-`.
    #[arg(long)]
    pub fleet: Option<FleetName>,
    /// Also write the run as run.mcap (Foxglove, ROS 2 tools).
    #[arg(long)]
    pub mcap: bool,
    #[command(flatten)]
    pub live: super::live::LiveArgs,
    #[arg(long, help = format!(
        "Restarts allowed per agent with `--restart on-failure` [default: [soak] \
         max_restarts, else {DEFAULT_MAX_RESTARTS}]"
    ))]
    pub max_restarts: Option<u32>,
    #[arg(long, value_parser = parse_duration, help = format!(
        "Wait before the first restart, doubled after each (at most {}; a bare number is \
         seconds) [default: [soak] restart_backoff_s, else {}]",
        humantime::format_duration(MAX_BACKOFF),
        humantime::format_duration(DEFAULT_RESTART_BACKOFF)
    ))]
    pub restart_backoff: Option<std::time::Duration>,
    /// An agent that publishes nothing this long is taken for hung and killed (realtime; a
    /// bare number is seconds).
    #[arg(long, value_parser = parse_duration, default_value = "500ms")]
    pub hang_timeout: std::time::Duration,
    #[arg(long, value_parser = parse_duration, help = format!(
        "Refuse the run when an agent has not come up, or a host (--hosts) has not answered, \
         this long after the command (a bare number is seconds) [default: {}]",
        humantime::format_duration(launch::DEFAULT_STARTUP_TIMEOUT)
    ))]
    pub startup_timeout: Option<std::time::Duration>,
    /// Cause faults during the run, at wall times from the fleet's start (at --time-scale 2,
    /// kill-agent-at=10s strikes at t = 20 s of the scenario): kill-agent-every=30s, kill-agent-at=45s,
    /// hang-agent-every=1m, hang-agent-at=10s (repeatable; victims go round the followers),
    /// kill-leader-at=20s (the leader: a scenario's [failover] successor takes over).
    #[arg(long, value_parser = Injection::parse)]
    pub inject: Vec<Injection>,
    /// Run agent ID with another program, e.g. 3=target/debug/crash-agent (the fault-test
    /// agents; repeatable).
    #[arg(long, value_parser = parse_agent_program_arg)]
    pub agent_program: Vec<(usize, PathBuf)>,
}

impl FleetArgs {
    /// Run options from the flags, the scenario's [soak] table for what the flags leave open,
    /// then the defaults; without the real-time settings, which [`start_realtime`] takes once
    /// every flag has been checked.
    pub fn options(
        &self,
        scenario: &Scenario,
        mode: ipc_types::RunMode,
        restart: RestartArg,
    ) -> Result<fleet::RunOptions> {
        if !(self.time_scale.is_finite() && self.time_scale > 0.0) {
            bail!(
                "--time-scale must be a positive number, got {}",
                self.time_scale
            );
        }
        if self
            .startup_timeout
            .is_some_and(|timeout| timeout.is_zero())
        {
            bail!("--startup-timeout must be longer than 0 s");
        }
        for (id, _) in &self.agent_program {
            if *id == 0 || *id > scenario.agent_count() {
                bail!(
                    "--agent-program {id}=...: agent {id} is not in {} (agents 1 to {})",
                    scenario.source.display(),
                    scenario.agent_count()
                );
            }
        }
        if mode == ipc_types::RunMode::Lockstep
            && (!self.inject.is_empty() || restart == RestartArg::OnFailure)
        {
            bail!("--inject and --restart on-failure need --mode realtime: lockstep cannot go on without every agent");
        }
        if mode == ipc_types::RunMode::Realtime {
            launch::policy::check_realtime_period(scenario, self.time_scale)?;
        }
        let restart = launch::policy::restart_policy(
            restart.into(),
            self.max_restarts,
            self.restart_backoff,
            &scenario.soak,
        );
        Ok(fleet::RunOptions {
            time_scale: self.time_scale,
            cores: self.process.cores.clone().unwrap_or_default().0,
            phase_groups: self.process.phase_groups(
                runtime::schedule::wall_period_ns(scenario.dt_s(), self.time_scale),
                scenario.agent_count(),
            ),
            place_phase: !self.process.no_phase_placement,
            restart,
            hang_timeout: self.hang_timeout,
            startup_timeout: self
                .startup_timeout
                .unwrap_or(launch::DEFAULT_STARTUP_TIMEOUT),
            injections: self.inject.clone(),
            agent_programs: self.agent_program.iter().cloned().collect(),
            mcap: self.mcap,
            ..fleet::RunOptions::new(
                self.fleet
                    .clone()
                    .unwrap_or_else(|| FleetName::from_scenario_name(&scenario.name)),
                mode,
                launch::agent_binary()
                    .context("locating the agent binary beside the coordinator")?,
            )
        })
    }
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RestartArg {
    Never,
    OnFailure,
}

impl RestartArg {
    /// The value as the flag takes it (`on-failure`).
    pub fn name(self) -> String {
        clap::ValueEnum::to_possible_value(&self)
            .map(|value| value.get_name().to_string())
            .unwrap_or_default()
    }
}

impl From<RestartArg> for RestartKind {
    fn from(arg: RestartArg) -> RestartKind {
        match arg {
            RestartArg::Never => RestartKind::Never,
            RestartArg::OnFailure => RestartKind::OnFailure,
        }
    }
}

impl From<RestartKind> for RestartArg {
    fn from(kind: RestartKind) -> RestartArg {
        match kind {
            RestartKind::Never => RestartArg::Never,
            RestartKind::OnFailure => RestartArg::OnFailure,
        }
    }
}

/// Cores as `--cores` takes them.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CoreList(pub Vec<usize>);

/// Why a `--cores` value was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CoreListError {
    #[error("`{0}` is not a core or a range of cores: use e.g. 0,1 or 0-3")]
    Syntax(String),
    #[error("the range `{0}` is empty: write the lower core first, e.g. 0-3")]
    EmptyRange(String),
    #[error("core {core} is not online on this machine (it has cores 0 to {last})")]
    NotOnline { core: usize, last: usize },
}

/// "0,1", "0-3", "0-1,3" (as taskset writes them) into the cores, each online here.
pub fn parse_core_list(text: &str) -> Result<CoreList, CoreListError> {
    // SAFETY: sysconf has no preconditions.
    let online = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) }.max(1) as usize;
    let number = |part: &str| {
        part.trim()
            .parse::<usize>()
            .map_err(|_| CoreListError::Syntax(part.trim().to_string()))
    };
    let mut cores = Vec::new();
    for part in text.split(',').filter(|p| !p.trim().is_empty()) {
        let (first, last) = match part.split_once('-') {
            Some((a, b)) => (number(a)?, number(b)?),
            None => (number(part)?, number(part)?),
        };
        if last < first {
            return Err(CoreListError::EmptyRange(part.trim().to_string()));
        }
        for core in first..=last {
            if core >= online {
                return Err(CoreListError::NotOnline {
                    core,
                    last: online - 1,
                });
            }
            if !cores.contains(&core) {
                cores.push(core);
            }
        }
    }
    if cores.is_empty() {
        return Err(CoreListError::Syntax(text.to_string()));
    }
    Ok(CoreList(cores))
}

/// Why an `--agent-program` value could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AgentProgramError {
    #[error("`{0}`: use ID=PROGRAM, e.g. 3=target/debug/crash-agent")]
    NoEquals(String),
    #[error("`{0}` is not an agent number")]
    NotAnAgent(String),
}

pub fn parse_agent_program_arg(text: &str) -> Result<(usize, PathBuf), AgentProgramError> {
    let (id, program) = text
        .split_once('=')
        .ok_or_else(|| AgentProgramError::NoEquals(text.to_string()))?;
    let id = id
        .trim()
        .parse::<usize>()
        .map_err(|_| AgentProgramError::NotAnAgent(id.to_string()))?;
    Ok((id, PathBuf::from(program)))
}

/// Refuse an `--inject` whose first fault would fall after the run's end (`run_wall`, wall
/// time): it would never strike.
pub fn check_injections(
    injections: &[Injection],
    run_wall: std::time::Duration,
    what: &str,
) -> Result<()> {
    for injection in injections {
        if injection.first_after >= run_wall {
            bail!(
                "--inject: the fault due {:.3} s after the start falls after the run's end at \
                 {:.3} s of wall time ({what}); --inject times are wall time from the fleet's start",
                injection.first_after.as_secs_f64(),
                run_wall.as_secs_f64()
            );
        }
    }
    Ok(())
}

/// The fleet's real-time settings (`AgentProcessArgs::realtime`), said in one line unless
/// `quiet`, with `/dev/cpu_dma_latency` held here for the whole fleet while the guard lives.
pub fn start_realtime(
    process: &AgentProcessArgs,
    mode: ipc_types::RunMode,
    quiet: bool,
) -> Result<(runtime::rt::RealtimeSettings, runtime::rt::RealtimeGuard)> {
    let (mut settings, line) = process.realtime(mode)?;
    let guard = runtime::rt::apply_realtime(runtime::rt::RealtimeSettings {
        hold_cpu_dma_latency: settings.hold_cpu_dma_latency,
        ..Default::default()
    });
    if !guard.not_applied.is_empty() {
        settings.hold_cpu_dma_latency = false;
    }
    if let (Some(line), false) = (line, quiet) {
        eprintln!("{line}");
    }
    for line in &guard.not_applied {
        eprintln!("NOT applied: {line}");
    }
    Ok((settings, guard))
}

/// A fleet's run options from its flags, with the real-time settings taken (said in one line
/// unless `quiet`; the guard holds cpu_dma_latency) and the injections checked against the
/// scenario's wall duration: `run` and `sweep --mode realtime|lockstep`.
pub fn fleet_options(
    fleet: &FleetArgs,
    scenario: &Scenario,
    mode: ipc_types::RunMode,
    restart: RestartArg,
    quiet: bool,
) -> Result<(fleet::RunOptions, runtime::rt::RealtimeGuard)> {
    // Every flag checked before the real-time settings are taken and said.
    let mut options = fleet.options(scenario, mode, restart)?;
    check_injections(
        &options.injections,
        std::time::Duration::from_secs_f64(scenario.duration_s / options.time_scale),
        "the scenario's duration_s over --time-scale",
    )?;
    let (realtime, cpu_dma_latency) = start_realtime(&fleet.process, mode, quiet)?;
    options.realtime = realtime;
    options.live = fleet.live.bind(quiet)?;
    Ok((options, cpu_dma_latency))
}

/// `sweep --mode simulate` (the default) has no processes: a fleet flag is a mistake.
pub fn refuse_fleet_flags_in_simulate(fleet: &FleetArgs) -> Result<()> {
    let given = [
        ("--time-scale", fleet.time_scale != 1.0),
        ("--fleet", fleet.fleet.is_some()),
        ("--inject", !fleet.inject.is_empty()),
        ("--agent-program", !fleet.agent_program.is_empty()),
        ("--cores", fleet.process.cores.is_some()),
        ("--mcap", fleet.mcap),
        ("--live", fleet.live.live.is_some()),
    ];
    if let Some((flag, _)) = given.iter().find(|(_, given)| *given) {
        bail!("{flag} flies a fleet: add --mode realtime or --mode lockstep to `sweep`");
    }
    Ok(())
}
