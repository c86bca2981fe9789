//! The command line's flags, as clap reads them; every subcommand's help text lives here.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use runtime::rt::RealtimeSettings;
use scenario::{Scenario, SoakThreshold};

use coordinator::supervise::{parse_duration, Injection};

/// Distributed consensus tracking of quadrotor fleets (Lazim et al., 2020).
#[derive(Parser)]
#[command(version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Print H = L + Q, its eigenvalues, the gains and every closed-loop pole (Proposition 1).
    ///
    /// Example: coordinator design scenarios/paper-case2-cooperative.toml --poles=-0.0785+0.3938i,-0.0785-0.3938i,-0.005
    Design(DesignArgs),
    /// Run the whole fleet in this process, deterministically, and write its records.
    ///
    /// Example: coordinator simulate scenarios/paper-case2-cooperative.toml --out runs/case2-cooperative
    Simulate(SimulateArgs),
    /// Step one scenario key over values, simulate each case, and tabulate and plot what the
    /// fleet did against the value (with design's prediction where it has one).
    ///
    /// Example: coordinator sweep scenarios/paper-case2-cooperative.toml --set network.delay_ms=0:10:300 --out runs/delay-sweep
    ///
    /// Writes DIR/case-NNN/ (each case's scenario and records), sweep.csv, sweep.json (one row
    /// per case: final and peak altitude spread, worst RMS tracking error, links lost, first
    /// loss) and sweep.png. Exit status: 0 when every case ran (a case whose state became
    /// non-finite is a row marked `diverged`), 2 for bad input, 130 after Ctrl-C.
    Sweep(SweepArgs),
    /// Answer a coordinator on another host: fly the agents a `run --hosts` places here
    /// (feature `cross-host`).
    ///
    /// Example: coordinator host --name b --listen tcp/10.77.0.2:7447
    ///
    /// Runs until Ctrl-C or SIGTERM, one fleet at a time: for each it creates the fleet's
    /// services in this host's iceoryx2 domain (QUADFLEET_DOMAIN, default the machine's),
    /// opens iceoryx2's link to the other hosts over Zenoh, starts the agents it was given and,
    /// when the coordinator stops them, sends their timing files back.
    Host(HostArgs),
    /// Run the fleet as one agent process per agent, over iceoryx2 shared memory.
    ///
    /// Example: coordinator run scenarios/paper-case2-cooperative.toml --out runs/rt --time-scale 2
    ///
    /// Exit status: 0 when the run completed with every agent flying, 1 when it completed but
    /// an agent failed on the way, 2 for bad input or a run that could not go on, 130 after
    /// Ctrl-C (what was recorded is kept).
    Run(RunArgs),
    /// Fly a fleet in real time for a long while, under load and faults if asked; print and
    /// record one line per interval; judge the run against thresholds at the end.
    ///
    /// Example: coordinator soak scenarios/paper-case2-cooperative.toml --duration 1h --cores 0,1 --out runs/soak
    ///
    /// Example: coordinator soak scenarios/paper-case2-cooperative.toml --duration 10m --cores 0,1 --load --inject kill-agent-every=30s --out runs/soak-faults
    ///
    /// Thresholds and the restart policy come from these flags, else from the scenario's [soak]
    /// table, else the defaults. Writes the run's records, soak-intervals.jsonl (one line per
    /// interval, as it goes), timing/*.hlog and soak-report.json. Exit status: 0 pass, 1 fail,
    /// 2 bad input or a soak that could not run, 130 after Ctrl-C.
    Soak(SoakArgs),
    /// Busy threads on the given cores (the in-built load of `soak --load`).
    #[command(hide = true)]
    Spin(SpinArgs),
    /// The fleets running on this machine (from iceoryx2's node listing): name, agents,
    /// uptime, coordinator pid.
    ///
    /// Example: coordinator list
    List(ListArgs),
    /// A live per-agent table of a running fleet, refreshed in place: altitude, attitude,
    /// links up, last sample age, period jitter (seen here) and lateness p99 (the agents' own
    /// interval logs). Ends when the fleet does, or with Ctrl-C.
    ///
    /// Example: coordinator status paper-case2-cooperative
    Status(StatusArgs),
    /// Stop a running fleet from another terminal (as Ctrl-C would: its records are kept).
    ///
    /// Example: coordinator stop paper-case2-cooperative
    Stop(StopArgs),
    /// Remove the iceoryx2 resources that crashed processes left behind.
    ///
    /// Example: coordinator clean
    Clean,
    /// Print a finished run's summary as tables: links, tracking, timing, faults, soak verdict.
    ///
    /// Example: coordinator report runs/case2-cooperative
    Report(ReportArgs),
    /// Draw every plot of a finished run again (from its records and its copy of the scenario).
    ///
    /// Example: coordinator plot runs/case2-cooperative
    Plot(PlotArgs),
    /// Two runs' figures side by side (B - A too), and both runs' altitudes on one plot.
    ///
    /// Example: coordinator compare runs/case2-cooperative runs/rt --plot runs/compare.png
    Compare(CompareArgs),
    /// Print a shell completion script for the coordinator.
    ///
    /// Example: coordinator completions bash > ~/.local/share/bash-completion/completions/coordinator
    Completions(CompletionsArgs),
    /// Latency benchmarks: `bench transport` (one message between two processes, iceoryx2
    /// against sockets and threads) and `bench fleet` (a real fleet at a given size and rate).
    ///
    /// Example: coordinator bench transport --samples 100000 --out runs/bench-transport
    Bench(BenchArgs),
    /// The echoing side of `bench transport` (started by it).
    #[command(hide = true)]
    BenchPeer(BenchPeerArgs),
}

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Round trips of one message between two processes pinned to two cores, over iceoryx2
    /// (polling, event, blackboard), a Unix socket, UDP, a crossbeam channel and a bare cache
    /// line, side by side in one run.
    ///
    /// Example: coordinator bench transport --samples 100000 --out runs/bench-transport
    Transport(BenchTransportArgs),
    /// A real fleet of agent processes at a given size, topology and rate, in real time:
    /// lateness, latency, data age, compute, overruns, CPU and memory; with cyclictest beside
    /// it when installed.
    ///
    /// Example: coordinator bench fleet --agents 5 --rate 1000 --duration 60 --rt --cores 0,1
    ///
    /// Example: coordinator bench fleet --sweep "agents=5,16,32,64 rate=250,500,1000,2000" --duration 10
    Fleet(BenchFleetArgs),
}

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
    /// (`None`: nothing to say). Lockstep keeps no clock, so it takes none.
    pub fn realtime(&self, mode: ipc_types::RunMode) -> Result<(RealtimeSettings, Option<String>)> {
        if mode == ipc_types::RunMode::Lockstep {
            if self.rt {
                bail!("--rt needs --mode realtime: a lockstep fleet keeps no clock");
            }
            return Ok((RealtimeSettings::default(), None));
        }
        if self.no_rt {
            return Ok((RealtimeSettings::default(), None));
        }
        let check = runtime::rt::realtime_permission(RealtimeSettings::all(self.rt_priority));
        if self.rt && !check.refused.is_empty() {
            bail!(
                "--rt: not permitted here: {} (drop --rt to fly with what is permitted)",
                check.refused.join("; ")
            );
        }
        let line = if check.refused.is_empty() {
            format!(
                "real-time settings: {} (--no-rt to fly without)",
                check.permitted.describe()
            )
        } else {
            format!(
                "real-time settings: {}; not permitted here: {}",
                check.permitted.describe(),
                check.refused.join("; ")
            )
        };
        Ok((check.permitted, Some(line)))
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
    pub fleet: Option<String>,
    /// Also write the run as run.mcap (Foxglove, ROS 2 tools).
    #[arg(long)]
    pub mcap: bool,
    /// Restarts allowed per agent with `--restart on-failure` [default: [soak] max_restarts,
    /// else 10].
    #[arg(long)]
    pub max_restarts: Option<u32>,
    /// Wait before the first restart, doubled after each (at most 10 s; a bare number is
    /// seconds) [default: [soak] restart_backoff_s, else 0.5s].
    #[arg(long, value_parser = parse_duration)]
    pub restart_backoff: Option<std::time::Duration>,
    /// An agent that publishes nothing this long is taken for hung and killed (realtime; a
    /// bare number is seconds).
    #[arg(long, value_parser = parse_duration, default_value = "500ms")]
    pub hang_timeout: std::time::Duration,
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

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RestartArg {
    Never,
    OnFailure,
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
fn parse_core_list(text: &str) -> Result<CoreList, CoreListError> {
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

/// Why a number flag was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NumberError {
    #[error("`{0}` is not a number")]
    NotANumber(String),
    #[error("must be a positive number, got {0}")]
    NotPositive(f64),
    #[error("must be at least 1")]
    Zero,
    #[error("must be 1 to {max}, got {given}")]
    OutOfRange { given: usize, max: usize },
}

fn parse_positive(text: &str) -> Result<f64, NumberError> {
    let value: f64 = text
        .trim()
        .parse()
        .map_err(|_| NumberError::NotANumber(text.to_string()))?;
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(NumberError::NotPositive(value))
    }
}

/// A link round: above zero, at most a second (the link must still notice a stop).
fn parse_link_period(text: &str) -> Result<std::time::Duration, String> {
    let period = parse_duration(text).map_err(|error| error.to_string())?;
    if period.is_zero() || period > std::time::Duration::from_secs(1) {
        return Err(format!("must be above 0 and at most 1s, got {text}"));
    }
    Ok(period)
}

/// A count of at least one.
fn parse_count(text: &str) -> Result<u64, NumberError> {
    match text.trim().parse::<u64>() {
        Ok(0) => Err(NumberError::Zero),
        Ok(count) => Ok(count),
        Err(_) => Err(NumberError::NotANumber(text.to_string())),
    }
}

fn parse_agent_count(text: &str) -> Result<usize, NumberError> {
    let given: usize = text
        .trim()
        .parse()
        .map_err(|_| NumberError::NotANumber(text.to_string()))?;
    if (1..=ipc_types::MAX_AGENTS).contains(&given) {
        Ok(given)
    } else {
        Err(NumberError::OutOfRange {
            given,
            max: ipc_types::MAX_AGENTS,
        })
    }
}

/// Why an `--agent-program` value could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AgentProgramError {
    #[error("`{0}`: use ID=PROGRAM, e.g. 3=target/debug/crash-agent")]
    NoEquals(String),
    #[error("`{0}` is not an agent number")]
    NotAnAgent(String),
}

fn parse_agent_program_arg(text: &str) -> Result<(usize, PathBuf), AgentProgramError> {
    let (id, program) = text
        .split_once('=')
        .ok_or_else(|| AgentProgramError::NoEquals(text.to_string()))?;
    let id = id
        .trim()
        .parse::<usize>()
        .map_err(|_| AgentProgramError::NotAnAgent(id.to_string()))?;
    Ok((id, PathBuf::from(program)))
}

impl FleetArgs {
    /// Run options from the flags, the scenario's [soak] table for what the flags leave open,
    /// then the defaults.
    pub fn options(
        &self,
        scenario: &Scenario,
        mode: ipc_types::RunMode,
        restart: RestartArg,
        realtime: RealtimeSettings,
    ) -> Result<coordinator::fleet::RunOptions> {
        use coordinator::supervise::RestartPolicy;
        if !(self.time_scale.is_finite() && self.time_scale > 0.0) {
            bail!(
                "--time-scale must be a positive number, got {}",
                self.time_scale
            );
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
        if let Some(fleet) = &self.fleet {
            if !ipc_types::names::is_valid_fleet_name(fleet) {
                bail!("--fleet `{fleet}`: use 1 to 64 letters, digits, `_` or `-`");
            }
        }
        let soak = &scenario.soak;
        let restart = match restart {
            RestartArg::Never => RestartPolicy::Never,
            RestartArg::OnFailure => RestartPolicy::OnFailure {
                max_restarts: self.max_restarts.or(soak.max_restarts).unwrap_or(10),
                backoff: self
                    .restart_backoff
                    .or(soak
                        .restart_backoff_s
                        .map(std::time::Duration::from_secs_f64))
                    .unwrap_or(std::time::Duration::from_millis(500)),
            },
        };
        Ok(coordinator::fleet::RunOptions {
            time_scale: self.time_scale,
            cores: self.process.cores.clone().unwrap_or_default().0,
            realtime,
            phase_groups: self.process.phase_groups(
                runtime::schedule::LoopSchedule::new(0, scenario.dt_s(), self.time_scale, 1, 0, 1)
                    .period_ns,
                scenario.agent_count(),
            ),
            place_phase: !self.process.no_phase_placement,
            restart,
            hang_timeout: self.hang_timeout,
            injections: self.inject.clone(),
            agent_programs: self.agent_program.iter().cloned().collect(),
            mcap: self.mcap,
            ..coordinator::fleet::RunOptions::new(
                &self
                    .fleet
                    .clone()
                    .unwrap_or_else(|| ipc_types::names::fleet_name_from(&scenario.name)),
                mode,
                coordinator::launch::agent_binary()
                    .context("locating the agent binary beside the coordinator")?,
            )
        })
    }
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

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum TopologyArg {
    Path,
    Ring,
    Star,
    Complete,
}

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum Mode {
    Realtime,
    Lockstep,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SweepMode {
    Simulate,
    Realtime,
    Lockstep,
}

/// `coordinator design`'s flags.
#[derive(clap::Args)]
pub struct DesignArgs {
    /// Scenario file (TOML).
    pub scenario: PathBuf,
    /// Design K and F from these poles at min Re(lambda(H)) instead of the scenario's
    /// gains: comma-separated, e.g. "-0.0785+0.3938i,-0.0785-0.3938i,-0.005".
    #[arg(long, allow_hyphen_values = true)]
    pub poles: Option<String>,
    /// Print the design as JSON instead of the text: on stdout (`--json`, `--json -`) or into
    /// FILE (`--json FILE`; put it after the positional arguments).
    #[arg(long, value_name = "FILE", num_args = 0..=1, default_missing_value = "-", value_parser = parse_json_target)]
    pub json: Option<JsonTarget>,
}

/// `coordinator sweep`'s flags.
#[derive(clap::Args)]
pub struct SweepArgs {
    /// Scenario file (TOML).
    pub scenario: PathBuf,
    /// The key and its values: KEY=START:STEP:END (END included) or KEY=V1,V2,...; KEY is
    /// dotted as in the file, e.g. network.delay_ms, network.loss.p, comm_range_m.
    #[arg(long = "set", value_parser = coordinator::sweep::SweptKey::parse)]
    pub swept: coordinator::sweep::SweptKey,
    /// Directory for the cases, the table and the plot.
    #[arg(long)]
    pub out: PathBuf,
    /// The figure plotted against the swept value.
    #[arg(long, value_enum, default_value = "final-spread")]
    pub figure: coordinator::sweep::SweepFigure,
    /// How each case flies: `simulate` (one process, fastest), `realtime` (a fleet of agent
    /// processes on their own clocks, as `run`) or `lockstep` (a fleet, byte-equal to
    /// simulate). The fleet flags below apply to realtime and lockstep only.
    #[arg(long, value_enum, default_value_t = SweepMode::Simulate)]
    pub mode: SweepMode,
    /// What happens to a failed agent process in a realtime case (as `run --restart`).
    #[arg(long, value_enum, default_value_t = RestartArg::Never)]
    pub restart: RestartArg,
    #[command(flatten)]
    pub fleet: FleetArgs,
    /// Print the table as JSON instead of the text: on stdout (`--json`, `--json -`) or into
    /// FILE (`--json FILE`).
    #[arg(long, value_name = "FILE", num_args = 0..=1, default_missing_value = "-", value_parser = parse_json_target)]
    pub json: Option<JsonTarget>,
    /// Take an --out directory that holds other files: remove its sweep files and case
    /// directories first (an earlier sweep's are always replaced).
    #[arg(long)]
    pub force: bool,
}

/// `coordinator simulate`'s flags.
#[derive(clap::Args)]
pub struct SimulateArgs {
    /// Scenario file (TOML).
    pub scenario: PathBuf,
    /// Directory for trajectory.csv, links.csv, summary.json and the plots.
    #[arg(long)]
    pub out: PathBuf,
    /// Skip the PNG plots.
    #[arg(long)]
    pub no_plots: bool,
    /// Also write the run as run.mcap (Foxglove, ROS 2 tools).
    #[arg(long)]
    pub mcap: bool,
    /// Print summary.json at the end instead of the text: on stdout (`--json`, `--json -`) or
    /// into FILE (`--json FILE`).
    #[arg(long, value_name = "FILE", num_args = 0..=1, default_missing_value = "-", value_parser = parse_json_target)]
    pub json: Option<JsonTarget>,
    /// No progress bar and no summary: a plain progress line now and then, and errors.
    #[arg(long)]
    pub quiet: bool,
    /// Take an --out directory that holds files but no finished run: remove the run files
    /// there first (a directory holding an earlier run is always emptied of its files).
    #[arg(long)]
    pub force: bool,
}

/// `coordinator run`'s flags.
#[derive(clap::Args)]
pub struct RunArgs {
    /// Scenario file (TOML).
    pub scenario: PathBuf,
    /// Directory for the records, summary.json (with `timing`), timing/*.hgrm and plots.
    #[arg(long)]
    pub out: PathBuf,
    /// `realtime`: the agents' clocks drive the loop; `lockstep`: ticks advance when every
    /// agent has produced the previous one (byte-identical to `simulate`).
    #[arg(long, value_enum, default_value_t = Mode::Realtime)]
    pub mode: Mode,
    #[command(flatten)]
    pub fleet: FleetArgs,
    /// Take an --out directory that holds files but no finished run: remove the run files
    /// there first (a directory holding an earlier run is always emptied of its files).
    #[arg(long)]
    pub force: bool,
    /// Length of one interval of the agents' timing/agent-<id>.hlog interval logs, e.g. 10s
    /// or 500ms (a bare number is seconds; at least 1ms).
    #[arg(long, alias = "report-interval-s", value_parser = parse_report_interval, default_value = "10s")]
    pub report_interval: std::time::Duration,
    /// What happens to a failed agent process (realtime): `never` flies on without it,
    /// `on-failure` restarts it (see --max-restarts, --restart-backoff).
    #[arg(long, value_enum, default_value_t = RestartArg::Never)]
    pub restart: RestartArg,
    /// Fly the agents a hosts file places on other hosts there (each runs `coordinator host`);
    /// the rest fly here (feature `cross-host`; see docs/hosts.md).
    #[arg(long, value_name = "HOSTS_FILE")]
    pub hosts: Option<PathBuf>,
    /// Skip the PNG plots.
    #[arg(long)]
    pub no_plots: bool,
    /// Print summary.json at the end instead of the text: on stdout (`--json`, `--json -`) or
    /// into FILE (`--json FILE`).
    #[arg(long, value_name = "FILE", num_args = 0..=1, default_missing_value = "-", value_parser = parse_json_target)]
    pub json: Option<JsonTarget>,
    /// No progress bar and no summary: a plain progress line now and then, and errors.
    #[arg(long)]
    pub quiet: bool,
}

/// `coordinator host`'s flags.
#[derive(clap::Args)]
pub struct HostArgs {
    /// This host's name, as the coordinator's hosts file gives it: 1 to 32 of a-z, 0-9, `_`
    /// or `-`.
    #[arg(long)]
    pub name: String,
    /// Where this host's Zenoh session listens, e.g. tcp/10.77.0.2:7447 (repeatable): the
    /// hosts file's `endpoint` for this host.
    #[arg(long, required = true)]
    pub listen: Vec<String>,
    /// Where each fleet's copy of its scenario and its agents' files are kept while it flies
    /// [default: the system's temporary directory, quadfleet-host-NAME].
    #[arg(long)]
    pub work_dir: Option<PathBuf>,
}

/// `coordinator spin`'s flags.
#[derive(clap::Args)]
pub struct SpinArgs {
    #[arg(long, value_delimiter = ',')]
    pub cores: Vec<usize>,
    /// How long to spin (a bare number is seconds).
    #[arg(long, alias = "seconds", value_parser = parse_duration)]
    pub duration: std::time::Duration,
}

/// `coordinator list`'s flags.
#[derive(clap::Args)]
pub struct ListArgs {
    /// Print JSON instead of the table: on stdout (`--json`, `--json -`) or into FILE (`--json
    /// FILE`).
    #[arg(long, value_name = "FILE", num_args = 0..=1, default_missing_value = "-", value_parser = parse_json_target)]
    pub json: Option<JsonTarget>,
}

/// `coordinator status`'s flags.
#[derive(clap::Args)]
pub struct StatusArgs {
    /// The fleet's name (see `coordinator list`).
    pub fleet: String,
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

/// `coordinator stop`'s flags.
#[derive(clap::Args)]
pub struct StopArgs {
    /// The fleet's name (see `coordinator list`).
    pub fleet: String,
}

/// `coordinator report`'s flags.
#[derive(clap::Args)]
pub struct ReportArgs {
    /// A run directory (written by simulate, run or soak with --out).
    pub run: PathBuf,
    /// Print summary.json (and the soak report, if any) as one JSON document: on stdout
    /// (`--json`, `--json -`) or into FILE (`--json FILE`).
    #[arg(long, value_name = "FILE", num_args = 0..=1, default_missing_value = "-", value_parser = parse_json_target)]
    pub json: Option<JsonTarget>,
}

/// `coordinator plot`'s flags.
#[derive(clap::Args)]
pub struct PlotArgs {
    /// A run directory.
    pub run: PathBuf,
}

/// `coordinator compare`'s flags.
#[derive(clap::Args)]
pub struct CompareArgs {
    /// Run A.
    pub run_a: PathBuf,
    /// Run B.
    pub run_b: PathBuf,
    /// Draw both runs' altitudes into this PNG (a new file: not one of a run's own).
    #[arg(long, value_parser = parse_new_file)]
    pub plot: Option<PathBuf>,
    /// Print JSON instead of the table: on stdout (`--json`, `--json -`) or into FILE (`--json
    /// FILE`).
    #[arg(long, value_name = "FILE", num_args = 0..=1, default_missing_value = "-", value_parser = parse_json_target)]
    pub json: Option<JsonTarget>,
}

/// `coordinator completions`'s flags.
#[derive(clap::Args)]
pub struct CompletionsArgs {
    /// bash, zsh, fish, elvish or powershell.
    pub shell: clap_complete::Shell,
}

/// `coordinator bench`'s flags.
#[derive(clap::Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub what: BenchCommand,
}

/// `coordinator bench-peer`'s flags.
#[derive(clap::Args)]
pub struct BenchPeerArgs {
    #[arg(value_enum)]
    pub method: coordinator::bench::transport::Method,
    #[arg(long)]
    pub tag: String,
    #[arg(long)]
    pub payload_bytes: usize,
    #[arg(long)]
    pub core: usize,
    #[arg(long, value_parser = parse_link_period, default_value = "250us")]
    pub link_period: std::time::Duration,
}

/// `coordinator bench transport`'s flags.
#[derive(clap::Args)]
pub struct BenchTransportArgs {
    /// Measured round trips per method (at least 1).
    #[arg(long, default_value_t = 100_000, value_parser = parse_count)]
    pub samples: u64,
    /// Round trips before measuring.
    #[arg(long, default_value_t = 10_000)]
    pub warmup: u64,
    /// Payload size: 64, 168 (one agent state), 1024 or 4096 bytes.
    #[arg(long, default_value_t = 168)]
    pub payload_bytes: usize,
    /// Methods to run (default: all).
    #[arg(long, value_enum, value_delimiter = ',')]
    pub methods: Vec<coordinator::bench::transport::Method>,
    /// Measuring and echoing cores, e.g. 0,1 or 0-1 (each must be online on this machine).
    #[arg(long, value_parser = parse_core_list, default_value = "0,1")]
    pub cores: CoreList,
    /// Do not hold /dev/cpu_dma_latency at 0 during the run.
    #[arg(long)]
    pub no_dma_latency: bool,
    /// iceoryx2-zenoh-tunnel: the link's round when nothing arrives from the other side, e.g.
    /// 1ms or 200us, at most 1s (a bare number is seconds). What a side publishes waits for the
    /// next round, as a fleet's states do; a fleet uses a quarter of its wall tick (250us at
    /// 1 kHz), from 50us to 1ms.
    #[arg(long, value_parser = parse_link_period, default_value = "250us")]
    pub link_period: std::time::Duration,
    /// Every figure as JSON, beside the table: on stdout instead of the table (`--json`,
    /// `--json -`) or into FILE (`--json FILE`).
    #[arg(long, value_name = "FILE", num_args = 0..=1, default_missing_value = "-", value_parser = parse_json_target)]
    pub json: Option<JsonTarget>,
    /// Directory for the .hgrm files and the percentile plot.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// `coordinator bench fleet`'s flags.
#[derive(clap::Args)]
pub struct BenchFleetArgs {
    /// Agents in the fleet, 1 to 256.
    #[arg(long, default_value_t = 5, value_parser = parse_agent_count)]
    pub agents: usize,
    #[arg(long, value_enum, default_value_t = TopologyArg::Path)]
    pub topology: TopologyArg,
    /// Loop rate in Hz (a positive number).
    #[arg(long, default_value_t = 1000.0, value_parser = parse_positive)]
    pub rate: f64,
    /// Length of each case, e.g. 10s or 2m (a bare number is seconds).
    #[arg(long, value_parser = parse_duration, default_value = "10s")]
    pub duration: std::time::Duration,
    /// Grid of cases, e.g. "agents=5,16,32,64 rate=250,500,1000,2000".
    #[arg(long)]
    pub sweep: Option<String>,
    #[command(flatten)]
    pub process: AgentProcessArgs,
    /// Do not run cyclictest after each case, even if it is installed (it doubles the wall
    /// time: it runs after the case, with the same settings, not beside it).
    #[arg(long)]
    pub no_cyclictest: bool,
    /// No host probe beside each case (threads with the fleet's period, priority and cores,
    /// one per core, measured in the same run).
    #[arg(long)]
    pub no_probe: bool,
    /// Stop every agent process (SIGSTOP) for this long in the middle of each case, e.g.
    /// 100ms, and report how long the fleet takes to be back within one period of every
    /// deadline after it goes on (SIGCONT).
    #[arg(long, value_parser = parse_disturbance_length, conflicts_with = "cpu_burst")]
    pub pause: Option<std::time::Duration>,
    /// Spin a thread on the fleet's first core, one SCHED_FIFO priority above the agents, for
    /// this long in the middle of each case, e.g. 100ms, and report the recovery as --pause.
    #[arg(long, value_parser = parse_disturbance_length)]
    pub cpu_burst: Option<std::time::Duration>,
    /// Every figure as JSON, beside the table: on stdout instead of the table (`--json`,
    /// `--json -`) or into FILE (`--json FILE`).
    #[arg(long, value_name = "FILE", num_args = 0..=1, default_missing_value = "-", value_parser = parse_json_target)]
    pub json: Option<JsonTarget>,
    /// Directory for each case's scenario, records and .hgrm files, and the plots.
    #[arg(long, default_value = "runs/bench-fleet")]
    pub out: PathBuf,
}

/// Where `--json` sends its document: standard output (`--json`, `--json -`) or a file
/// (`--json FILE`), the same for every command.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum JsonTarget {
    Stdout,
    File(PathBuf),
}

/// A file a command is to write beside the runs it reads: its folder must exist, and it must not
/// be one of a run's own files.
fn parse_new_file(text: &str) -> Result<PathBuf, String> {
    let path = PathBuf::from(text);
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        if !dir.is_dir() {
            return Err(format!("the folder {} does not exist", dir.display()));
        }
    }
    coordinator::records::refuse_run_file(&path).map_err(|e| e.to_string())?;
    Ok(path)
}

fn parse_json_target(text: &str) -> Result<JsonTarget, String> {
    Ok(match text {
        "-" => JsonTarget::Stdout,
        "" => return Err("give a file name, or - for stdout".to_string()),
        path => JsonTarget::File(parse_new_file(path)?),
    })
}

impl JsonTarget {
    /// Whether the document goes to stdout (the text output then stays off it).
    pub fn is_stdout(target: &Option<JsonTarget>) -> bool {
        matches!(target, Some(JsonTarget::Stdout))
    }

    /// Write `value` as one pretty-printed document.
    pub fn write(&self, value: &impl serde::Serialize) -> anyhow::Result<()> {
        use anyhow::Context;
        let text = serde_json::to_string_pretty(value)? + "\n";
        match self {
            JsonTarget::Stdout => {
                print!("{text}");
                Ok(())
            }
            JsonTarget::File(path) => std::fs::write(path, text)
                .with_context(|| format!("writing --json {}", path.display())),
        }
    }
}

/// An interval log's length: at least 1 ms (an agent cannot report more often than that).
fn parse_report_interval(text: &str) -> Result<std::time::Duration, String> {
    let length = parse_duration(text).map_err(|e| e.to_string())?;
    if length < std::time::Duration::from_millis(1) {
        return Err(format!("`{text}`: give an interval of at least 1ms"));
    }
    Ok(length)
}

/// A disturbance's length: more than zero, at most 10 s (a longer stop outlasts the
/// coordinator's hang timeout).
fn parse_disturbance_length(text: &str) -> Result<std::time::Duration, String> {
    let length = parse_duration(text).map_err(|e| e.to_string())?;
    if length.is_zero() || length > std::time::Duration::from_secs(10) {
        return Err(format!("`{text}`: give a length above 0 and at most 10s"));
    }
    Ok(length)
}

/// `coordinator soak`'s flags.
#[derive(clap::Args)]
pub struct SoakArgs {
    /// Scenario file (TOML).
    pub scenario: PathBuf,
    /// How long to fly, e.g. 90s, 10m, 1h (a bare number is seconds); the reference repeats (or holds, see the
    /// scenario's [soak] reference) past the scenario's own duration.
    #[arg(long, value_parser = parse_duration)]
    pub duration: std::time::Duration,
    /// Directory for the records, the interval lines and the report.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub fleet: FleetArgs,
    /// Take an --out directory that holds files but no finished run: remove the run files
    /// there first (a directory holding an earlier run is always emptied of its files).
    #[arg(long)]
    pub force: bool,
    /// Length of one interval (a bare number is seconds) [default: [soak] interval_s, else 10s].
    #[arg(long, value_parser = parse_duration)]
    pub interval: Option<std::time::Duration>,
    #[arg(long, allow_negative_numbers = true, help = SoakThreshold::LatenessP99Us.help())]
    pub max_lateness_p99_us: Option<f64>,
    #[arg(long, allow_negative_numbers = true, help = SoakThreshold::OverrunRate.help())]
    pub max_overrun_rate: Option<f64>,
    #[arg(long, allow_negative_numbers = true, help = SoakThreshold::RssGrowthKib.help())]
    pub max_rss_growth_kib: Option<f64>,
    /// What happens to a failed agent process [default: [soak] restart, else on-failure].
    #[arg(long, value_enum)]
    pub restart: Option<RestartArg>,
    #[arg(long, allow_negative_numbers = true, help = SoakThreshold::LatenessVsProbe.help())]
    pub max_lateness_vs_probe: Option<f64>,
    #[arg(long, allow_negative_numbers = true, help = SoakThreshold::OverrunVsProbe.help())]
    pub max_overrun_vs_probe: Option<f64>,
    /// No host probe beside the fleet (periodic threads with the fleet's period, priority and
    /// cores, one per core): the fleet is then judged by the absolute limits alone.
    #[arg(long)]
    pub no_probe: bool,
    /// Add a competing CPU load on the fleet's cores (stress-ng if installed, else an
    /// in-built spinner).
    #[arg(long)]
    pub load: bool,
    /// Print the report as JSON at the end instead of the verdict lines: on stdout (`--json`,
    /// `--json -`) or into FILE (`--json FILE`).
    #[arg(long, value_name = "FILE", num_args = 0..=1, default_missing_value = "-", value_parser = parse_json_target)]
    pub json: Option<JsonTarget>,
    /// No interval lines on the terminal (they are still recorded).
    #[arg(long)]
    pub quiet: bool,
}

impl SoakArgs {
    /// The value given on the command line for `threshold`, if any.
    pub fn threshold(&self, threshold: SoakThreshold) -> Option<f64> {
        match threshold {
            SoakThreshold::LatenessP99Us => self.max_lateness_p99_us,
            SoakThreshold::OverrunRate => self.max_overrun_rate,
            SoakThreshold::RssGrowthKib => self.max_rss_growth_kib,
            SoakThreshold::LatenessVsProbe => self.max_lateness_vs_probe,
            SoakThreshold::OverrunVsProbe => self.max_overrun_vs_probe,
        }
    }
}
