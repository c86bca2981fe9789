//! `coordinator`: design, simulate and run fleets of quadrotors under consensus tracking.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use nalgebra::Complex;
use scenario::Scenario;

/// Distributed consensus tracking of quadrotor fleets (Lazim et al., 2020).
#[derive(Parser)]
#[command(version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print H = L + Q, its eigenvalues, the gains and every closed-loop pole (Proposition 1).
    ///
    /// Example: coordinator design scenarios/paper-case2-cooperative.toml --poles=-0.0785+0.3938i,-0.0785-0.3938i,-0.005
    Design {
        /// Scenario file (TOML).
        scenario: PathBuf,
        /// Design K and F from these poles at min Re(lambda(H)) instead of the scenario's
        /// gains: comma-separated, e.g. "-0.0785+0.3938i,-0.0785-0.3938i,-0.005".
        #[arg(long, allow_hyphen_values = true)]
        poles: Option<String>,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Run the whole fleet in this process, deterministically, and write its records.
    ///
    /// Example: coordinator simulate scenarios/paper-case2-cooperative.toml --out runs/case2b
    Simulate {
        /// Scenario file (TOML).
        scenario: PathBuf,
        /// Directory for trajectory.csv, links.csv, summary.json and the plots.
        #[arg(long)]
        out: PathBuf,
        /// Skip the PNG plots.
        #[arg(long)]
        no_plots: bool,
        /// Also write the run as run.mcap (Foxglove, ROS 2 tools).
        #[arg(long)]
        mcap: bool,
        /// Print summary.json at the end instead of the text.
        #[arg(long)]
        json: bool,
        /// No progress bar and no summary: a plain progress line now and then, and errors.
        #[arg(long)]
        quiet: bool,
    },
    /// Run the fleet as one agent process per agent, over iceoryx2 shared memory.
    ///
    /// Example: coordinator run scenarios/paper-case2-cooperative.toml --out runs/rt --time-scale 2
    ///
    /// Exit status: 0 when the run completed with every agent flying, 1 when it completed but
    /// an agent failed on the way, 2 for bad input or a run that could not go on, 130 after
    /// Ctrl-C (what was recorded is kept).
    Run {
        /// Scenario file (TOML).
        scenario: PathBuf,
        /// Directory for the records, summary.json (with `timing`), timing/*.hgrm and plots.
        #[arg(long)]
        out: PathBuf,
        /// `realtime`: the agents' clocks drive the loop; `lockstep`: ticks advance when every
        /// agent has produced the previous one (byte-identical to `simulate`).
        #[arg(long, value_enum, default_value_t = Mode::Realtime)]
        mode: Mode,
        #[command(flatten)]
        fleet: FleetArgs,
        /// Seconds per interval of the agents' timing/agent-<id>.hlog interval logs.
        #[arg(long, default_value_t = 10.0)]
        report_interval_s: f64,
        /// What happens to a failed agent process (realtime): `never` flies on without it,
        /// `on-failure` restarts it (see --max-restarts, --restart-backoff).
        #[arg(long, value_enum, default_value_t = RestartArg::Never)]
        restart: RestartArg,
        /// Skip the PNG plots.
        #[arg(long)]
        no_plots: bool,
        /// Print summary.json at the end instead of the text.
        #[arg(long)]
        json: bool,
        /// No progress bar and no summary: a plain progress line now and then, and errors.
        #[arg(long)]
        quiet: bool,
    },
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
    Spin {
        #[arg(long, value_delimiter = ',')]
        cores: Vec<usize>,
        #[arg(long)]
        seconds: f64,
    },
    /// The fleets running on this machine (from iceoryx2's node listing): name, agents,
    /// uptime, coordinator pid.
    ///
    /// Example: coordinator list
    List {
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// A live per-agent table of a running fleet, refreshed in place: altitude, attitude,
    /// links up, last sample age, period jitter (seen here) and lateness p99 (the agents' own
    /// interval logs). Ends when the fleet does, or with Ctrl-C.
    ///
    /// Example: coordinator status paper-case2-cooperative
    Status {
        /// The fleet's name (see `coordinator list`).
        fleet: String,
        /// Print the table once and exit.
        #[arg(long)]
        once: bool,
        /// Print JSON (one document per refresh; with --once, one document).
        #[arg(long)]
        json: bool,
        /// Time between two refreshes.
        #[arg(long, value_parser = parse_duration_arg, default_value = "500ms")]
        refresh: std::time::Duration,
    },
    /// Stop a running fleet from another terminal (as Ctrl-C would: its records are kept).
    ///
    /// Example: coordinator stop paper-case2-cooperative
    Stop {
        /// The fleet's name (see `coordinator list`).
        fleet: String,
    },
    /// Remove the iceoryx2 resources that crashed processes left behind.
    ///
    /// Example: coordinator clean
    Clean,
    /// Print a finished run's summary as tables: links, tracking, timing, faults, soak verdict.
    ///
    /// Example: coordinator report runs/case2-cooperative
    Report {
        /// A run directory (written by simulate, run or soak with --out).
        run: PathBuf,
        /// Print summary.json (and the soak report, if any) as one JSON document.
        #[arg(long)]
        json: bool,
    },
    /// Draw every plot of a finished run again (from its records and its copy of the scenario).
    ///
    /// Example: coordinator plot runs/case2-cooperative
    Plot {
        /// A run directory.
        run: PathBuf,
    },
    /// Two runs' figures side by side (B - A too), and both runs' altitudes on one plot.
    ///
    /// Example: coordinator compare runs/case2-cooperative runs/case2-noncooperative --plot runs/compare.png
    Compare {
        /// Run A.
        run_a: PathBuf,
        /// Run B.
        run_b: PathBuf,
        /// Draw both runs' altitudes into this PNG.
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Print a shell completion script for the coordinator.
    ///
    /// Example: coordinator completions bash > ~/.local/share/bash-completion/completions/coordinator
    Completions {
        /// bash, zsh, fish, elvish or powershell.
        shell: clap_complete::Shell,
    },
    /// Latency benchmarks: `bench transport` (one message between two processes, iceoryx2
    /// against sockets and threads) and `bench fleet` (a real fleet at a given size and rate).
    ///
    /// Example: coordinator bench transport --samples 100000 --out runs/bench-transport
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
    /// The echoing side of `bench transport` (started by it).
    #[command(hide = true)]
    BenchPeer {
        #[arg(value_enum)]
        method: coordinator::bench_transport::Method,
        #[arg(long)]
        tag: String,
        #[arg(long)]
        payload_bytes: usize,
        #[arg(long)]
        core: usize,
    },
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Round trips of one message between two processes pinned to two cores, over iceoryx2
    /// (polling, event, blackboard), a Unix socket, UDP, a crossbeam channel and a bare cache
    /// line, side by side in one run.
    ///
    /// Example: coordinator bench transport --samples 100000 --out runs/bench-transport
    Transport {
        /// Measured round trips per method.
        #[arg(long, default_value_t = 100_000)]
        samples: u64,
        /// Round trips before measuring.
        #[arg(long, default_value_t = 10_000)]
        warmup: u64,
        /// Payload size: 64, 168 (one agent state), 1024 or 4096 bytes.
        #[arg(long, default_value_t = 168)]
        payload_bytes: usize,
        /// Methods to run (default: all).
        #[arg(long, value_enum, value_delimiter = ',')]
        methods: Vec<coordinator::bench_transport::Method>,
        /// Measuring and echoing cores.
        #[arg(long, value_delimiter = ',', default_values_t = [0, 1])]
        cores: Vec<usize>,
        /// Do not hold /dev/cpu_dma_latency at 0 during the run.
        #[arg(long)]
        no_dma_latency: bool,
        /// Write every figure as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Directory for the .hgrm files and the percentile plot.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// A real fleet of agent processes at a given size, topology and rate, in real time:
    /// lateness, latency, data age, compute, overruns, CPU and memory; with cyclictest beside
    /// it when installed.
    ///
    /// Example: coordinator bench fleet --agents 5 --rate 1000 --duration 60 --rt --cores 0,1
    ///
    /// Example: coordinator bench fleet --sweep "agents=5,16,32,64 rate=250,500,1000,2000" --duration 10
    Fleet {
        #[arg(long, default_value_t = 5)]
        agents: usize,
        #[arg(long, value_enum, default_value_t = TopologyArg::Path)]
        topology: TopologyArg,
        /// Loop rate in Hz.
        #[arg(long, default_value_t = 1000.0)]
        rate: f64,
        /// Seconds per case.
        #[arg(long, default_value_t = 10.0)]
        duration: f64,
        /// Grid of cases, e.g. "agents=5,16,32,64 rate=250,500,1000,2000".
        #[arg(long)]
        sweep: Option<String>,
        #[command(flatten)]
        process: AgentProcessArgs,
        /// Do not run cyclictest even if it is installed.
        #[arg(long)]
        no_cyclictest: bool,
        /// Write every figure as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Directory for each case's scenario, records and .hgrm files, and the plots.
        #[arg(long, default_value = "runs/bench-fleet")]
        out: PathBuf,
    },
}

/// Where and how the agent processes run: shared by `run`, `soak` and `bench fleet`.
#[derive(clap::Args)]
struct AgentProcessArgs {
    /// Spread the agents over these cores, e.g. 0,1.
    #[arg(long, value_delimiter = ',')]
    cores: Vec<usize>,
    /// Real-time settings for the agents: SCHED_FIFO, mlockall, /dev/cpu_dma_latency.
    #[arg(long)]
    rt: bool,
    /// SCHED_FIFO priority used with --rt.
    #[arg(long, default_value_t = 80)]
    rt_priority: i32,
    /// Spread the agents' loop phases over one period, so that neighbours' states are
    /// fresher when used (realtime).
    #[arg(long)]
    stagger: bool,
}

/// How the fleet's processes run: shared by `run` and `soak`.
#[derive(clap::Args)]
struct FleetArgs {
    /// Simulated seconds per wall second (realtime).
    #[arg(long, default_value_t = 1.0)]
    time_scale: f64,
    #[command(flatten)]
    process: AgentProcessArgs,
    /// Fleet name (namespaces the iceoryx2 services); default: the scenario's name.
    #[arg(long)]
    fleet: Option<String>,
    /// Also write the run as run.mcap (Foxglove, ROS 2 tools).
    #[arg(long)]
    mcap: bool,
    /// Restarts allowed per agent with `--restart on-failure` [default: [soak] max_restarts,
    /// else 10].
    #[arg(long)]
    max_restarts: Option<u32>,
    /// Wait before the first restart, doubled after each (at most 10 s) [default: [soak]
    /// restart_backoff_s, else 0.5s].
    #[arg(long, value_parser = parse_duration_arg)]
    restart_backoff: Option<std::time::Duration>,
    /// An agent that publishes nothing this long is taken for hung and killed (realtime).
    #[arg(long, value_parser = parse_duration_arg, default_value = "500ms")]
    hang_timeout: std::time::Duration,
    /// Cause faults during the run: kill-agent-every=30s, kill-agent-at=45s,
    /// hang-agent-every=1m, hang-agent-at=10s (repeatable; victims go round the followers).
    #[arg(long, value_parser = parse_injection_arg)]
    inject: Vec<coordinator::supervise::Injection>,
    /// Run agent ID with another program, e.g. 3=target/debug/crash-agent (the fault-test
    /// agents; repeatable).
    #[arg(long, value_parser = parse_agent_program_arg)]
    agent_program: Vec<(usize, PathBuf)>,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum RestartArg {
    Never,
    OnFailure,
}

fn parse_duration_arg(text: &str) -> Result<std::time::Duration, String> {
    coordinator::supervise::parse_duration(text).map_err(|e| e.to_string())
}

fn parse_injection_arg(text: &str) -> Result<coordinator::supervise::Injection, String> {
    coordinator::supervise::Injection::parse(text).map_err(|e| e.to_string())
}

fn parse_agent_program_arg(text: &str) -> Result<(usize, PathBuf), String> {
    let (id, program) = text
        .split_once('=')
        .ok_or_else(|| format!("`{text}`: use ID=PROGRAM, e.g. 3=target/debug/crash-agent"))?;
    let id = id
        .trim()
        .parse::<usize>()
        .map_err(|_| format!("`{id}` is not an agent number"))?;
    Ok((id, PathBuf::from(program)))
}

impl FleetArgs {
    /// Run options from the flags, the scenario's [soak] table for what the flags leave open,
    /// then the defaults.
    fn options(
        &self,
        scenario: &Scenario,
        mode: ipc_types::RunMode,
        restart: RestartArg,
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
            cores: self.process.cores.clone(),
            realtime_priority: self.process.rt.then_some(self.process.rt_priority),
            stagger_phases: self.process.stagger,
            restart,
            hang_timeout: self.hang_timeout,
            injections: self.inject.clone(),
            agent_programs: self.agent_program.iter().cloned().collect(),
            mcap: self.mcap,
            ..coordinator::fleet::RunOptions::new(
                self.fleet.as_deref().unwrap_or(&scenario.name),
                mode,
                agent_binary()?,
            )
        })
    }
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum TopologyArg {
    Path,
    Ring,
    Star,
    Complete,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum Mode {
    Realtime,
    Lockstep,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // Commands that only print end quietly when their reader goes away (`coordinator list |
    // head`), as Unix tools do; commands that fly a fleet keep Rust's default, so that a
    // closed pipe cannot kill a coordinator in the middle of a run.
    let prints_only = matches!(
        cli.command,
        Command::Design { .. }
            | Command::List { .. }
            | Command::Status { .. }
            | Command::Report { .. }
            | Command::Compare { .. }
            | Command::Completions { .. }
    );
    if prints_only {
        // SAFETY: resetting a signal's disposition before any thread starts.
        unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    }
    match execute(cli) {
        Ok(code) => code,
        Err(error) => {
            eprintln!("error: {}", error_text(&error));
            ExitCode::from(2)
        }
    }
}

/// The error and its causes on one line, leaving out a cause whose text an outer message
/// already carries (many of our errors name their source in their own message).
fn error_text(error: &anyhow::Error) -> String {
    let mut text = String::new();
    for cause in error.chain() {
        let cause = cause.to_string();
        if !text.contains(&cause) {
            if !text.is_empty() {
                text.push_str(": ");
            }
            text.push_str(&cause);
        }
    }
    text
}

fn execute(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Design {
            scenario,
            poles,
            json,
        } => {
            let mut scenario = Scenario::load(&scenario)?;
            if let Some(poles) = poles {
                let poles = parse_poles(&poles)?;
                scenario = scenario
                    .with_poles(&poles)
                    .with_context(|| format!("--poles {}", format_poles(&poles)))?;
            }
            if json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&coordinator::report::design_json(&scenario))?
                );
            } else {
                print!("{}", coordinator::report::design_text(&scenario));
            }
        }
        Command::Simulate {
            scenario,
            out,
            no_plots,
            mcap,
            json,
            quiet,
        } => {
            let quiet = quiet || json;
            let scenario = Scenario::load(&scenario)?;
            runtime::rt::install_termination_handler();
            let started = std::time::Instant::now();
            let mut progress =
                coordinator::progress::Progress::new("simulate", scenario.duration_s, "s", quiet);
            let summary = coordinator::simulate::simulate(&scenario, &out, mcap, |t_s| {
                progress.set(t_s, &format!("t = {t_s:.1} s"));
            });
            progress.finish();
            let summary =
                summary.with_context(|| format!("writing the run into {}", out.display()))?;
            let elapsed = started.elapsed().as_secs_f64();
            if !quiet {
                println!(
                    "simulated {} s of {} ({} agents) in {:.3} s ({:.0}x real time)",
                    scenario.duration_s,
                    scenario.name,
                    scenario.agent_count(),
                    elapsed,
                    scenario.duration_s / elapsed.max(1e-9)
                );
                print_summary_line(&summary);
            }
            finish_plots(&out, &scenario, no_plots, quiet);
            if !quiet {
                println!("records in {}", out.display());
            }
            if json {
                println!("{}", serde_json::to_string_pretty(&summary)?);
            }
            if summary.interrupted {
                println!(
                    "interrupted: {} record ticks kept in {}",
                    summary.record_ticks,
                    out.display()
                );
                return Ok(ExitCode::from(130));
            }
        }
        Command::Run {
            scenario,
            out,
            mode,
            fleet,
            report_interval_s,
            restart,
            no_plots,
            json,
            quiet,
        } => {
            let quiet = quiet || json;
            let scenario = Scenario::load(&scenario)?;
            let mode = match mode {
                Mode::Realtime => ipc_types::RunMode::Realtime,
                Mode::Lockstep => ipc_types::RunMode::Lockstep,
            };
            let mut options = fleet.options(&scenario, mode, restart)?;
            options.report_interval =
                std::time::Duration::from_secs_f64(report_interval_s.max(0.001));
            let mut progress =
                coordinator::progress::Progress::new("run", scenario.duration_s, "s", quiet);
            let result = coordinator::fleet::run_fleet(&scenario, &options, &out, &mut progress);
            progress.finish();
            let result = result.with_context(|| {
                format!(
                    "running fleet `{}` ({})",
                    options.fleet,
                    scenario.source.display()
                )
            })?;
            if !quiet {
                if result.interrupted {
                    println!(
                        "interrupted: {} record ticks kept in {}",
                        result.summary.record_ticks,
                        out.display()
                    );
                }
                print_summary_line(&result.summary);
                if let Some(timing) = &result.summary.timing {
                    print!("{}", coordinator::report::timing_table(timing));
                }
            }
            if !quiet {
                print_faults(&result.faults);
            }
            if let Some(warning) = result
                .summary
                .timing
                .as_ref()
                .and_then(|t| coordinator::report::fell_behind_warning(t, &scenario))
            {
                eprintln!("{warning}");
            }
            finish_plots(&out, &scenario, no_plots, quiet);
            if !quiet {
                println!("records in {}", out.display());
            }
            if json {
                println!("{}", serde_json::to_string_pretty(&result.summary)?);
            }
            if result.interrupted {
                return Ok(ExitCode::from(130));
            }
            if !result.agents_down_at_end.is_empty() || !result.faults.is_empty() {
                eprintln!(
                    "the run completed, but {} agent fault(s) happened (see `faults` in summary.json)",
                    result
                        .faults
                        .iter()
                        .filter(|f| f.kind == coordinator::supervise::FaultKind::Exited)
                        .count()
                );
                return Ok(ExitCode::from(1));
            }
        }
        Command::Soak(args) => return soak(args),
        Command::Spin { cores, seconds } => {
            runtime::rt::install_termination_handler();
            coordinator::soak::spin(&cores, seconds);
        }
        Command::List { json } => {
            let fleets = runtime::transport::live_fleets();
            if json {
                let list: Vec<serde_json::Value> = fleets
                    .iter()
                    .map(|f| {
                        serde_json::json!({
                            "fleet": f.name,
                            "agents": f.agents,
                            "coordinator_pid": f.coordinator_pid,
                            "uptime_s": f.coordinator_pid.and_then(process_uptime_s),
                        })
                    })
                    .collect();
                println!("{}", serde_json::to_string_pretty(&list)?);
            } else if fleets.is_empty() {
                println!("no fleet is running");
            } else {
                println!(
                    "{:<40} {:>7} {:>10} {:>16}",
                    "fleet", "agents", "uptime", "coordinator pid"
                );
                for f in &fleets {
                    let pid = f.coordinator_pid.map_or("-".to_string(), |p| p.to_string());
                    let uptime = f
                        .coordinator_pid
                        .and_then(process_uptime_s)
                        .map_or("-".to_string(), |s| format!("{s:.0} s"));
                    println!("{:<40} {:>7} {:>10} {:>16}", f.name, f.agents, uptime, pid);
                }
            }
        }
        Command::Stop { fleet } => stop_fleet(&fleet)?,
        Command::Status {
            fleet,
            once,
            json,
            refresh,
        } => status(&fleet, once, json, refresh)?,
        Command::Report { run, json } => {
            let run = coordinator::results::RunDir::open(&run)?;
            if json {
                let mut value = serde_json::json!({ "summary": run.summary });
                if let Some(soak) = &run.soak {
                    value["soak"] = soak.clone();
                }
                println!("{}", serde_json::to_string_pretty(&value)?);
            } else {
                print!("{}", coordinator::results::report_text(&run));
            }
        }
        Command::Plot { run } => {
            let dir = coordinator::results::RunDir::open(&run)?;
            let scenario = dir.scenario()?;
            let files = coordinator::plots::draw_run_plots(&run, &scenario)
                .with_context(|| format!("drawing the plots of {}", run.display()))?;
            for file in files {
                println!("{}", file.display());
            }
        }
        Command::Compare {
            run_a,
            run_b,
            plot,
            json,
        } => {
            let a = coordinator::results::RunDir::open(&run_a)?;
            let b = coordinator::results::RunDir::open(&run_b)?;
            if json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&coordinator::results::compare_json(&a, &b))?
                );
            } else {
                print!("{}", coordinator::results::compare_text(&a, &b));
            }
            if let Some(path) = plot {
                let (scenario_a, scenario_b) = (a.scenario()?, b.scenario()?);
                let (label_a, label_b) = (a.label(), b.label());
                coordinator::plots::draw_compare_plot(
                    &path,
                    [
                        (&a.dir, &label_a, &scenario_a),
                        (&b.dir, &label_b, &scenario_b),
                    ],
                )
                .with_context(|| format!("drawing {}", path.display()))?;
                if !json {
                    println!("plot: {}", path.display());
                }
            }
        }
        Command::Completions { shell } => {
            use clap::CommandFactory;
            clap_complete::generate(
                shell,
                &mut Cli::command(),
                "coordinator",
                &mut std::io::stdout(),
            );
        }
        Command::Clean => {
            let cleaned = runtime::transport::clean_stale_resources();
            println!("removed the resources of {cleaned} dead iceoryx2 node(s)");
        }
        Command::Bench { what } => return bench(what),
        Command::BenchPeer {
            method,
            tag,
            payload_bytes,
            core,
        } => coordinator::bench_transport::run_peer(method, &tag, payload_bytes, core)?,
    }
    Ok(ExitCode::SUCCESS)
}

fn bench(what: BenchCommand) -> Result<ExitCode> {
    use coordinator::bench_transport::{self as transport_bench, Method};
    match what {
        BenchCommand::Transport {
            samples,
            warmup,
            payload_bytes,
            methods,
            cores,
            no_dma_latency,
            json,
            out,
        } => {
            let [measure_core, echo_core] = cores[..] else {
                bail!("--cores takes two cores, the measuring and the echoing one, e.g. 0,1");
            };
            let bench = transport_bench::TransportBench {
                samples,
                warmup,
                payload_bytes,
                cores: (measure_core, echo_core),
                peer_binary: std::env::current_exe()
                    .context("locating the coordinator executable")?,
                tag: format!("t{}", std::process::id()),
                hold_dma_latency: !no_dma_latency,
            };
            let methods = if methods.is_empty() {
                Method::ALL.to_vec()
            } else {
                methods
            };
            let results = transport_bench::run_transport_bench(&bench, &methods, |m| {
                eprintln!("measuring {} ({samples} round trips)", m.name());
            })?;
            print!("{}", transport_bench::transport_table(&results));
            let report = transport_bench::transport_json(&bench, &results);
            if let Some(path) = json {
                std::fs::write(&path, serde_json::to_string_pretty(&report)? + "\n")
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            if let Some(dir) = out {
                std::fs::create_dir_all(&dir)
                    .with_context(|| format!("creating {}", dir.display()))?;
                for (method, histogram) in &results {
                    let path = dir.join(format!("transport-{}.hgrm", method.name()));
                    coordinator::report::write_hgrm(&path, histogram)
                        .with_context(|| format!("writing {}", path.display()))?;
                }
                std::fs::write(
                    dir.join("transport.json"),
                    serde_json::to_string_pretty(&report)? + "\n",
                )?;
                let series: Vec<(String, &hdrhistogram::Histogram<u64>)> = results
                    .iter()
                    .map(|(m, h)| (m.name().to_string(), h))
                    .collect();
                let plot = dir.join("transport-percentiles.png");
                let title = format!("Round trip, {payload_bytes}-byte payload, cores {measure_core} and {echo_core}");
                if let Err(e) = coordinator::plots::draw_percentile_plot(&plot, &title, &series) {
                    eprintln!("warning: plot not drawn: {e}");
                }
            }
        }
        BenchCommand::Fleet {
            agents,
            topology,
            rate,
            duration,
            sweep,
            process,
            no_cyclictest,
            json,
            out,
        } => {
            use coordinator::bench_fleet::{self, FleetBench, FleetCase};
            if !(duration.is_finite() && duration > 0.0) {
                bail!("--duration must be a positive number of seconds, got {duration}");
            }
            let default = FleetCase {
                agents,
                rate_hz: rate,
            };
            let cases = match &sweep {
                Some(text) => bench_fleet::parse_sweep(text, default)?,
                None => vec![default],
            };
            let cyclictest = !no_cyclictest && bench_fleet::cyclictest_available();
            if !no_cyclictest && !cyclictest {
                eprintln!("cyclictest not found (Debian package rt-tests): the kernel's own figure is not shown");
            }
            let bench = FleetBench {
                topology: match topology {
                    TopologyArg::Path => "path",
                    TopologyArg::Ring => "ring",
                    TopologyArg::Star => "star",
                    TopologyArg::Complete => "complete",
                }
                .to_string(),
                duration_s: duration,
                cores: process.cores,
                realtime_priority: process.rt.then_some(process.rt_priority),
                stagger_phases: process.stagger,
                agent_binary: agent_binary()?,
                out_dir: out.clone(),
                fleet_prefix: format!("bench{}", std::process::id()),
                cyclictest,
            };
            let mut results = Vec::with_capacity(cases.len());
            let mut progress =
                coordinator::progress::Progress::new("bench", cases.len() as f64, "cases", false);
            for (index, case) in cases.iter().enumerate() {
                progress.println(&format!(
                    "[{}/{}] {} agents at {} Hz for {duration} s",
                    index + 1,
                    cases.len(),
                    case.agents,
                    case.rate_hz
                ));
                results.push(bench_fleet::run_case(*case, &bench, index)?);
                progress.set(
                    (index + 1) as f64,
                    &format!("{} of {} cases", index + 1, cases.len()),
                );
            }
            progress.finish();
            print!("{}", bench_fleet::fleet_table(&results));
            let report = bench_fleet::fleet_json(&bench, &results);
            std::fs::write(
                out.join("fleet.json"),
                serde_json::to_string_pretty(&report)? + "\n",
            )
            .with_context(|| format!("writing {}", out.join("fleet.json").display()))?;
            if let Some(path) = json {
                std::fs::write(&path, serde_json::to_string_pretty(&report)? + "\n")
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            if results.len() > 1 {
                if let Err(e) =
                    bench_fleet::draw_sweep_plot(&out.join("sweep-lateness.png"), &results)
                {
                    eprintln!("warning: plot not drawn: {e}");
                }
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// `coordinator soak`'s flags.
#[derive(clap::Args)]
struct SoakArgs {
    /// Scenario file (TOML).
    scenario: PathBuf,
    /// How long to fly, e.g. 90s, 10m, 1h; the reference repeats (or holds, see the
    /// scenario's [soak] reference) past the scenario's own duration.
    #[arg(long, value_parser = parse_duration_arg)]
    duration: std::time::Duration,
    /// Directory for the records, the interval lines and the report.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    fleet: FleetArgs,
    /// Length of one interval [default: [soak] interval_s, else 10s].
    #[arg(long, value_parser = parse_duration_arg)]
    interval: Option<std::time::Duration>,
    /// Fail when an interval's wake-up lateness p99 exceeds this [default: [soak], else 1000].
    #[arg(long)]
    max_lateness_p99_us: Option<f64>,
    /// Fail when more than this fraction of ticks overrun their deadline [default: [soak], else 0.01].
    #[arg(long)]
    max_overrun_rate: Option<f64>,
    /// Fail when an agent process's resident memory grows more than this [default: [soak], else 1024].
    #[arg(long)]
    max_rss_growth_kib: Option<f64>,
    /// What happens to a failed agent process [default: [soak] restart, else on-failure].
    #[arg(long, value_enum)]
    restart: Option<RestartArg>,
    /// Add a competing CPU load on the fleet's cores (stress-ng if installed, else an
    /// in-built spinner).
    #[arg(long)]
    load: bool,
    /// Print the report as JSON at the end instead of the verdict lines.
    #[arg(long)]
    json: bool,
    /// No interval lines on the terminal (they are still recorded).
    #[arg(long)]
    quiet: bool,
}

fn soak(args: SoakArgs) -> Result<ExitCode> {
    use coordinator::soak::{SoakOptions, Thresholds};
    use scenario::{RestartKind, SignalsAfter};
    let scenario = Scenario::load(&args.scenario)?;
    if args.duration.is_zero() {
        bail!("--duration must be longer than zero");
    }
    let settings = scenario.soak.clone();
    let restart = args.restart.unwrap_or(match settings.restart {
        Some(RestartKind::Never) => RestartArg::Never,
        Some(RestartKind::OnFailure) | None => RestartArg::OnFailure,
    });
    let defaults = Thresholds::default();
    let thresholds = Thresholds {
        max_lateness_p99_us: args
            .max_lateness_p99_us
            .or(settings.max_lateness_p99_us)
            .unwrap_or(defaults.max_lateness_p99_us),
        max_overrun_rate: args
            .max_overrun_rate
            .or(settings.max_overrun_rate)
            .unwrap_or(defaults.max_overrun_rate),
        max_rss_growth_kib: args
            .max_rss_growth_kib
            .or(settings.max_rss_growth_kib)
            .unwrap_or(defaults.max_rss_growth_kib),
    };
    for (flag, value) in [
        ("--max-lateness-p99-us", thresholds.max_lateness_p99_us),
        ("--max-overrun-rate", thresholds.max_overrun_rate),
        ("--max-rss-growth-kib", thresholds.max_rss_growth_kib),
    ] {
        if !(value.is_finite() && value >= 0.0) {
            bail!("{flag} must be 0 or more, got {value}");
        }
    }
    let options = SoakOptions {
        run: args
            .fleet
            .options(&scenario, ipc_types::RunMode::Realtime, restart)?,
        duration: args.duration,
        interval: args
            .interval
            .or(settings.interval_s.map(std::time::Duration::from_secs_f64))
            .unwrap_or(std::time::Duration::from_secs(10)),
        thresholds,
        signals_after: settings.reference.unwrap_or(SignalsAfter::Repeat),
        load: args.load,
    };
    if options.interval < std::time::Duration::from_millis(100) {
        bail!("--interval must be at least 100ms");
    }
    if !args.quiet && !args.json {
        println!(
            "soak of `{}` for {:.0} s, fleet `{}`, {} agents, intervals of {:.0} s",
            scenario.name,
            options.duration.as_secs_f64(),
            options.run.fleet,
            scenario.agent_count(),
            options.interval.as_secs_f64()
        );
    }
    let progress = std::rc::Rc::new(std::cell::RefCell::new(
        coordinator::progress::Progress::new(
            "soak",
            options.duration.as_secs_f64() * options.run.time_scale,
            "s",
            args.quiet || args.json,
        ),
    ));
    let printer = (!args.quiet && !args.json).then(|| progress.borrow().printer());
    let hook = {
        let progress = progress.clone();
        Box::new(move |status: &coordinator::fleet::FleetStatus| {
            let line = coordinator::progress::status_line(status);
            progress.borrow_mut().set(status.sim_t_s, &line);
        })
    };
    let report = coordinator::soak::run_soak(&scenario, &options, &args.out, Some(hook), printer)
        .with_context(|| format!("soak of fleet `{}`", options.run.fleet))?;
    progress.borrow().finish();
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        if let Some(load) = &report.load {
            println!("load: {load}");
        }
        println!(
            "ticks {} | overruns {} (rate {:.5}) | worst interval lateness p99 {:.1} us, max {:.1} us | one-hop p99 {:.1} us | lost {} | rejected {} | rss growth {:.0} KiB | iceoryx2 shm files {} before, {} after",
            report.ticks,
            report.deadline_overruns,
            report.overrun_rate,
            report.worst_interval_lateness_p99_us,
            report.max_lateness_us,
            report.worst_interval_one_hop_p99_us,
            report.samples_lost,
            report.rejected_messages,
            report.rss_growth_kib,
            report.shm_files_before,
            report.shm_files_after,
        );
        print_faults(&report.faults);
        if report.pass {
            println!(
                "PASS: every threshold held ({})",
                args.out.join("soak-report.json").display()
            );
        } else {
            println!("FAIL:");
            for failure in &report.failures {
                println!("  - {failure}");
            }
        }
    }
    Ok(if report.interrupted {
        ExitCode::from(130)
    } else if report.pass {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn print_faults(faults: &[coordinator::supervise::FaultEvent]) {
    if faults.is_empty() {
        return;
    }
    println!("faults:");
    for f in faults {
        println!(
            "  {:>8.3} s (t = {:.3} s) agent {}: {:?}: {}",
            f.wall_s, f.sim_t_s, f.agent, f.kind, f.detail
        );
    }
}

fn status(fleet: &str, once: bool, json: bool, refresh: std::time::Duration) -> Result<()> {
    use std::io::IsTerminal;
    runtime::rt::install_termination_handler();
    let mut watcher = coordinator::status::StatusWatcher::attach(fleet)?;
    // A moment of states first, for the jitter figure.
    let settle = std::time::Instant::now() + refresh.min(std::time::Duration::from_millis(300));
    while std::time::Instant::now() < settle {
        watcher.poll()?;
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let in_place = std::io::stdout().is_terminal() && !json && !once;
    loop {
        watcher.poll()?;
        let table = watcher.table();
        if json {
            println!("{}", serde_json::to_string_pretty(&table)?);
        } else {
            if in_place {
                // Home and clear: the table is redrawn where it was.
                print!("\x1b[H\x1b[2J");
            }
            print!("{}", coordinator::status::table_text(&table));
        }
        if once {
            return Ok(());
        }
        let next = std::time::Instant::now() + refresh;
        while std::time::Instant::now() < next {
            if runtime::rt::termination_requested() {
                return Ok(());
            }
            watcher.poll()?;
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        if !watcher.fleet_running() {
            println!("fleet `{fleet}` has ended");
            return Ok(());
        }
    }
}

/// Seconds since process `pid` started, from /proc.
fn process_uptime_s(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    let start_ticks: f64 = fields.get(19)?.parse().ok()?;
    // SAFETY: sysconf has no preconditions.
    let ticks_per_s = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64;
    let uptime: f64 = std::fs::read_to_string("/proc/uptime")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()?;
    Some(uptime - start_ticks / ticks_per_s)
}

/// SIGINT to the fleet's coordinator, then wait until its node is gone.
fn stop_fleet(fleet: &str) -> Result<()> {
    let node = ipc_types::names::coordinator_node(fleet);
    let Some(pid) = runtime::transport::live_node_pid(&node) else {
        bail!("fleet `{fleet}` is not running (see `coordinator list`)");
    };
    // SAFETY: kill(2) with a pid iceoryx2 reported for a live node.
    if unsafe { libc::kill(pid as libc::pid_t, libc::SIGINT) } != 0 {
        bail!(
            "cannot signal coordinator pid {pid}: {}",
            std::io::Error::last_os_error()
        );
    }
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(15);
    while runtime::transport::live_node_pid(&node).is_some() {
        if std::time::Instant::now() > deadline {
            bail!("fleet `{fleet}` (coordinator pid {pid}) did not stop within 15 s");
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    println!("stopped fleet `{fleet}` (coordinator pid {pid})");
    Ok(())
}

/// The `agent` binary next to this executable.
fn agent_binary() -> Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the coordinator executable")?;
    let dir = exe
        .parent()
        .context("the coordinator executable has no directory")?;
    Ok(dir.join("agent"))
}

fn print_summary_line(summary: &coordinator::output::Summary) {
    match summary.first_link_loss_s {
        Some(t) => println!(
            "first link loss at t = {t} s; links lost: {}",
            summary
                .links_lost
                .iter()
                .map(|[a, b]| format!("{a}-{b}"))
                .collect::<Vec<_>>()
                .join(", ")
        ),
        None => println!("no link was lost"),
    }
    for agent in &summary.agents {
        println!(
            "  agent {}: final tracking error {:.4} m, rms {:.4} m",
            agent.id, agent.final_tracking_error_m, agent.rms_tracking_error_m
        );
    }
}

/// Plots are drawn after the records are safe on disk; failing to draw them is reported but
/// does not fail the run.
fn finish_plots(out: &Path, scenario: &Scenario, no_plots: bool, quiet: bool) {
    if no_plots {
        return;
    }
    match coordinator::plots::draw_run_plots(out, scenario) {
        Ok(files) if !quiet => println!("plots: {}", files.len()),
        Ok(_) => {}
        Err(e) => eprintln!("warning: plots not drawn: {e}"),
    }
}

/// "-0.0785+0.3938i,-0.0785-0.3938i,-0.005" → poles.
fn parse_poles(text: &str) -> Result<Vec<Complex<f64>>> {
    text.split(',').map(|p| parse_complex(p.trim())).collect()
}

fn parse_complex(text: &str) -> Result<Complex<f64>> {
    let bad = || anyhow::anyhow!("--poles: cannot read `{text}` as a number like -0.0785+0.3938i");
    let Some(body) = text.strip_suffix('i') else {
        return text
            .parse::<f64>()
            .map(|re| Complex::new(re, 0.0))
            .map_err(|_| bad());
    };
    // The sign that starts the imaginary part is the last + or - not at the start or after e.
    let bytes = body.as_bytes();
    let split = (1..bytes.len())
        .rev()
        .find(|&i| (bytes[i] == b'+' || bytes[i] == b'-') && !matches!(bytes[i - 1], b'e' | b'E'));
    match split {
        Some(i) => {
            let re = body[..i].parse::<f64>().map_err(|_| bad())?;
            let im_text = &body[i..];
            let im = match im_text {
                "+" => 1.0,
                "-" => -1.0,
                t => t.parse::<f64>().map_err(|_| bad())?,
            };
            Ok(Complex::new(re, im))
        }
        None => {
            if body.is_empty() {
                bail!(bad());
            }
            Ok(Complex::new(0.0, body.parse::<f64>().map_err(|_| bad())?))
        }
    }
}

fn format_poles(poles: &[Complex<f64>]) -> String {
    poles
        .iter()
        .map(control::design::complex_text)
        .collect::<Vec<_>>()
        .join(", ")
}
