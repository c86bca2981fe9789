//! `coordinator`: design, simulate and run fleets of quadrotors under consensus tracking.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use agent::scenario::Scenario;
use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use nalgebra::Complex;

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
        /// Print only errors.
        #[arg(long)]
        quiet: bool,
    },
    /// Run the fleet as one agent process per agent, over iceoryx2 shared memory.
    ///
    /// Example: coordinator run scenarios/paper-case2-cooperative.toml --out runs/rt --time-scale 10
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
        /// Simulated seconds per wall second (realtime).
        #[arg(long, default_value_t = 1.0)]
        time_scale: f64,
        /// Spread the agents over these cores, e.g. 0,1.
        #[arg(long, value_delimiter = ',')]
        cores: Vec<usize>,
        /// Real-time settings for the agents: SCHED_FIFO, mlockall, /dev/cpu_dma_latency.
        #[arg(long)]
        rt: bool,
        /// SCHED_FIFO priority used with --rt.
        #[arg(long, default_value_t = 80)]
        rt_priority: i32,
        /// Fleet name (namespaces the iceoryx2 services); default: the scenario's name.
        #[arg(long)]
        fleet: Option<String>,
        /// Spread the agents' loop phases over one period, so that neighbours' states are
        /// fresher when used (realtime).
        #[arg(long)]
        stagger: bool,
        /// Seconds per interval of the agents' timing/agent-<id>.hlog interval logs.
        #[arg(long, default_value_t = 10.0)]
        report_interval_s: f64,
        /// Skip the PNG plots.
        #[arg(long)]
        no_plots: bool,
        /// Print only errors.
        #[arg(long)]
        quiet: bool,
    },
    /// The fleets running on this machine (from iceoryx2's node listing).
    ///
    /// Example: coordinator list
    List {
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Stop a running fleet from another terminal (as Ctrl-C would: its records are kept).
    ///
    /// Example: coordinator stop paper-case2-cooperative
    Stop {
        /// The fleet's name (see `coordinator list`).
        fleet: String,
    },
    /// Remove the iceoryx2 resources that crashed processes left behind.
    Clean,
    /// Latency benchmarks.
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
        /// Spread the agents over these cores.
        #[arg(long, value_delimiter = ',')]
        cores: Vec<usize>,
        /// Real-time settings: SCHED_FIFO, mlockall, /dev/cpu_dma_latency.
        #[arg(long)]
        rt: bool,
        #[arg(long, default_value_t = 80)]
        rt_priority: i32,
        /// Spread the agents' loop phases over one period.
        #[arg(long)]
        stagger: bool,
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
            quiet,
        } => {
            let scenario = Scenario::load(&scenario)?;
            let started = std::time::Instant::now();
            let summary = coordinator::simulate::simulate(&scenario, &out, |_| {})
                .with_context(|| format!("writing the run into {}", out.display()))?;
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
        }
        Command::Run {
            scenario,
            out,
            mode,
            time_scale,
            cores,
            rt,
            rt_priority,
            fleet,
            stagger,
            report_interval_s,
            no_plots,
            quiet,
        } => {
            let scenario = Scenario::load(&scenario)?;
            if !(time_scale.is_finite() && time_scale > 0.0) {
                bail!("--time-scale must be a positive number, got {time_scale}");
            }
            let options = coordinator::fleet::RunOptions {
                fleet: fleet.unwrap_or_else(|| scenario.name.clone()),
                mode: match mode {
                    Mode::Realtime => ipc_types::RunMode::Realtime,
                    Mode::Lockstep => ipc_types::RunMode::Lockstep,
                },
                time_scale,
                cores,
                realtime_priority: rt.then_some(rt_priority),
                agent_binary: agent_binary()?,
                startup_timeout: std::time::Duration::from_secs(30),
                stagger_phases: stagger,
                report_interval: std::time::Duration::from_secs_f64(report_interval_s.max(0.001)),
            };
            let result = coordinator::fleet::run_fleet(&scenario, &options, &out, |_| {})
                .with_context(|| {
                    format!(
                        "running fleet `{}` ({})",
                        options.fleet,
                        scenario.source.display()
                    )
                })?;
            if !quiet {
                if result.interrupted {
                    println!("interrupted: the records up to now are kept");
                }
                print_summary_line(&result.summary);
                if let Some(timing) = &result.summary.timing {
                    print!("{}", coordinator::report::timing_table(timing));
                }
            }
            finish_plots(&out, &scenario, no_plots, quiet);
            if !quiet {
                println!("records in {}", out.display());
            }
            if result.interrupted {
                return Ok(ExitCode::from(130));
            }
        }
        Command::List { json } => {
            let fleets = agent::transport::live_fleets();
            if json {
                let list: Vec<serde_json::Value> = fleets
                    .iter()
                    .map(|f| serde_json::json!({ "fleet": f.name, "agents": f.agents, "coordinator_pid": f.coordinator_pid }))
                    .collect();
                println!("{}", serde_json::to_string_pretty(&list)?);
            } else if fleets.is_empty() {
                println!("no fleet is running");
            } else {
                println!("{:<40} {:>7} {:>16}", "fleet", "agents", "coordinator pid");
                for f in &fleets {
                    let pid = f.coordinator_pid.map_or("-".to_string(), |p| p.to_string());
                    println!("{:<40} {:>7} {:>16}", f.name, f.agents, pid);
                }
            }
        }
        Command::Stop { fleet } => stop_fleet(&fleet)?,
        Command::Clean => {
            let cleaned = agent::transport::clean_stale_resources();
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
            cores,
            rt,
            rt_priority,
            stagger,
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
                cores,
                realtime_priority: rt.then_some(rt_priority),
                stagger_phases: stagger,
                agent_binary: agent_binary()?,
                out_dir: out.clone(),
                fleet_prefix: format!("bench{}", std::process::id()),
                cyclictest,
            };
            let mut results = Vec::with_capacity(cases.len());
            for (index, case) in cases.iter().enumerate() {
                eprintln!(
                    "[{}/{}] {} agents at {} Hz for {duration} s",
                    index + 1,
                    cases.len(),
                    case.agents,
                    case.rate_hz
                );
                results.push(bench_fleet::run_case(*case, &bench, index)?);
            }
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

/// SIGINT to the fleet's coordinator, then wait until its node is gone.
fn stop_fleet(fleet: &str) -> Result<()> {
    let node = ipc_types::names::coordinator_node(fleet);
    let Some(pid) = agent::transport::live_node_pid(&node) else {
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
    while agent::transport::live_node_pid(&node).is_some() {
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
        .map(agent::design::complex_text)
        .collect::<Vec<_>>()
        .join(", ")
}
