//! `coordinator bench transport`, `bench fleet` and `bench-peer`: latency benchmarks.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::Subcommand;
use control::topology::Preset;

use launch::supervise::parse_duration;

use super::fleet_flags::{parse_core_list, start_realtime, AgentProcessArgs, CoreList, HostsArgs};
use super::output::{parse_json_target, JsonTarget};
use super::progress::Progress;

/// `coordinator bench`'s flags.
#[derive(clap::Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub what: BenchCommand,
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

/// `coordinator bench-peer`'s flags.
#[derive(clap::Args)]
pub struct BenchPeerArgs {
    #[arg(value_enum)]
    pub method: benchmarks::transport::Method,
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
    pub methods: Vec<benchmarks::transport::Method>,
    /// Measuring and echoing cores, e.g. 0,1 or 0-1 (each must be online on this machine).
    #[arg(long, value_parser = parse_core_list, default_value = "0,1")]
    pub cores: CoreList,
    /// Do not hold /dev/cpu_dma_latency at 0 during the run.
    #[arg(long)]
    pub no_dma_latency: bool,
    /// iceoryx2-zenoh-tunnel and iceoryx2-zenoh-states: the link's round when nothing arrives
    /// from the other side, e.g. 1ms or 200us, at most 1s (a bare number is seconds). What a
    /// side publishes waits for the next round, as a lockstep fleet's states do (its link goes
    /// every quarter of its wall tick, 250us at 1 kHz, from 50us to 1ms); a fleet in real time
    /// sends its states when they are due out.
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
    /// Agents in the fleet, 1 to 1024.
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
    /// The law the agents fly (`[law] kind`, with its keys at their defaults): the paper's
    /// `consensus`, `li2013`, or one this program was built with (docs/laws.md).
    #[arg(long, default_value = control::law::PAPER_LAW)]
    pub law: String,
    #[command(flatten)]
    pub process: AgentProcessArgs,
    /// Do not run cyclictest after each case, even if it is installed (it doubles the wall
    /// time: it runs after the case, with the same settings, not beside it). It also measures
    /// the floor: the CPU of a bare wake-up at the fleet's thread count, rate and cores, against
    /// the agents' CPU per tick (the in-built probe's threads measure it where cyclictest is
    /// not installed); this flag skips that too.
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
    #[command(flatten)]
    pub hosts: HostsArgs,
    /// With --hosts: deal each case's agents evenly over this host and the hosts file's hosts,
    /// in blocks of consecutive ids (this host's first), instead of the file's `agents`: how a
    /// sweep of sizes flies over the same hosts.
    #[arg(long, requires = "hosts")]
    pub spread_over_hosts: bool,
}

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum TopologyArg {
    Path,
    Ring,
    Star,
    Complete,
}

impl TopologyArg {
    fn preset(self) -> Preset {
        match self {
            TopologyArg::Path => Preset::Path,
            TopologyArg::Ring => Preset::Ring,
            TopologyArg::Star => Preset::Star,
            TopologyArg::Complete => Preset::Complete,
        }
    }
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

pub fn parse_positive(text: &str) -> Result<f64, NumberError> {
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
pub fn parse_link_period(text: &str) -> Result<std::time::Duration, String> {
    let period = parse_duration(text).map_err(|error| error.to_string())?;
    if period.is_zero() || period > std::time::Duration::from_secs(1) {
        return Err(format!("must be above 0 and at most 1s, got {text}"));
    }
    Ok(period)
}

/// A count of at least one.
pub fn parse_count(text: &str) -> Result<u64, NumberError> {
    match text.trim().parse::<u64>() {
        Ok(0) => Err(NumberError::Zero),
        Ok(count) => Ok(count),
        Err(_) => Err(NumberError::NotANumber(text.to_string())),
    }
}

pub fn parse_agent_count(text: &str) -> Result<usize, NumberError> {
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

/// A disturbance's length: more than zero, at most 10 s (a longer stop outlasts the
/// coordinator's hang timeout).
pub fn parse_disturbance_length(text: &str) -> Result<std::time::Duration, String> {
    let length = parse_duration(text).map_err(|e| e.to_string())?;
    if length.is_zero() || length > std::time::Duration::from_secs(10) {
        return Err(format!("`{text}`: give a length above 0 and at most 10s"));
    }
    Ok(length)
}

/// `coordinator bench-peer` (hidden): the echoing side of `bench transport`.
pub fn bench_peer(args: BenchPeerArgs) -> Result<ExitCode> {
    benchmarks::transport::run_peer(&benchmarks::transport::PeerRequest {
        method: args.method,
        tag: args.tag,
        payload_bytes: args.payload_bytes,
        core: args.core,
        link_period: args.link_period,
    })?;
    Ok(ExitCode::SUCCESS)
}

/// `coordinator bench transport`.
pub fn bench_transport(args: BenchTransportArgs) -> Result<ExitCode> {
    use benchmarks::transport::{self as transport_bench, Method};
    let BenchTransportArgs {
        samples,
        warmup,
        payload_bytes,
        methods,
        cores,
        no_dma_latency,
        link_period,
        json,
        out,
    } = args;
    let [measure_core, echo_core] = cores.0[..] else {
        bail!("--cores takes two cores, the measuring and the echoing one, e.g. 0,1");
    };
    let bench = transport_bench::TransportBench {
        samples,
        warmup,
        payload_bytes,
        cores: (measure_core, echo_core),
        peer_binary: std::env::current_exe().context("locating the coordinator executable")?,
        tag: format!("t{}", std::process::id()),
        hold_dma_latency: !no_dma_latency,
        link_period,
    };
    let methods = if methods.is_empty() {
        Method::available()
    } else {
        methods
    };
    // Ctrl-C stops after the method being measured; what was measured is kept.
    runtime::rt::install_termination_handler();
    let results = transport_bench::run_transport_bench(&bench, &methods, |m| {
        eprintln!("measuring {} ({samples} round trips)", m.name());
    })?;
    if !JsonTarget::is_stdout(&json) {
        print!("{}", transport_bench::transport_table(&results));
    }
    let report = transport_bench::transport_json(&bench, &results);
    if let Some(target) = &json {
        target.write(&report)?;
    }
    if let Some(dir) = out {
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        for (method, histogram) in &results {
            let path = dir.join(format!("transport-{}.hgrm", method.name()));
            records::writer::write_hgrm(&path, histogram)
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
        let title = format!(
            "Round trip, {payload_bytes}-byte payload, cores {measure_core} and {echo_core}"
        );
        if let Err(e) = plots::draw_percentile_plot(&plot, &title, &series) {
            eprintln!("warning: plot not drawn: {e}");
        }
    }
    if results.len() < methods.len() {
        eprintln!(
            "interrupted: {} of {} methods measured (their figures are above and written); the \
             rest not measured",
            results.len(),
            methods.len()
        );
        return Ok(ExitCode::from(130));
    }
    Ok(ExitCode::SUCCESS)
}

/// `coordinator bench fleet`.
pub fn bench_fleet(args: BenchFleetArgs) -> Result<ExitCode> {
    let BenchFleetArgs {
        agents,
        topology,
        rate,
        duration,
        sweep,
        law,
        process,
        no_cyclictest,
        no_probe,
        pause,
        cpu_burst,
        json,
        out,
        hosts,
        spread_over_hosts,
    } = args;
    use benchmarks::fleet::{self as bench_fleet, FleetBench, FleetCase};
    let duration = duration.as_secs_f64();
    if duration <= 0.0 {
        bail!("--duration must be longer than zero");
    }
    let default = FleetCase {
        agents,
        rate_hz: rate,
    };
    let cases = match &sweep {
        Some(text) => bench_fleet::parse_sweep(text, default)?,
        None => vec![default],
    };
    check_law(&law)?;
    let plans = case_plans(&cases, &hosts, spread_over_hosts)?;
    let (realtime, _cpu_dma_latency) =
        start_realtime(&process, ipc_types::RunMode::Realtime, false)?;
    let floor = floor_measure(no_cyclictest);
    let bench = FleetBench {
        topology: topology.preset(),
        duration_s: duration,
        law,
        cores: process.cores.clone().unwrap_or_default().0,
        realtime,
        phase_groups: process.phase_groups_asked(),
        place_phase: !process.no_phase_placement,
        agent_binary: launch::agent_binary()
            .context("locating the agent binary beside the coordinator")?,
        out_dir: out.clone(),
        fleet_prefix: format!("bench{}", std::process::id()),
        floor,
        probe: !no_probe,
        disturbance: disturbance(pause, cpu_burst),
    };
    if let Some(d) = &bench.disturbance {
        if d.length.as_secs_f64() * 2.0 >= duration {
            bail!(
                "--pause / --cpu-burst of {:?} in the middle of a {duration} s case leaves no \
                 time to recover: make --duration longer than twice it",
                d.length
            );
        }
    }
    let mut results = Vec::with_capacity(cases.len());
    let mut progress = Progress::new("bench", cases.len() as f64, "cases", false);
    for (index, case) in cases.iter().enumerate() {
        progress.println(&format!(
            "[{}/{}] {} agents at {} Hz for {duration} s",
            index + 1,
            cases.len(),
            case.agents,
            case.rate_hz
        ));
        let period_ns = (1e9 / case.rate_hz).round() as u64;
        let phase_groups = process.phase_groups(period_ns, case.agents);
        let result =
            bench_fleet::run_case(*case, &bench, phase_groups, index, plans[index].clone())?;
        if let Some(placement) = &result.timing.phase_placement {
            progress.println(&placement.describe());
        }
        let interrupted = result.interrupted;
        results.push(result);
        if interrupted {
            break;
        }
        progress.set(
            (index + 1) as f64,
            &format!("{} of {} cases", index + 1, cases.len()),
        );
    }
    progress.finish();
    write_fleet_report(&bench, &results, &out, json.as_ref())?;
    Ok(said_if_interrupted(&results, cases.len(), duration))
}

/// `--law KIND`: a law this program knows.
fn check_law(law: &str) -> Result<()> {
    let known_laws = scenario::laws::known_kinds();
    if !known_laws.contains(&law) {
        bail!(
            "--law `{law}`: not a law this program knows; it knows {}",
            known_laws.join(", ")
        );
    }
    Ok(())
}

/// Where each case's agents fly (`--hosts`), every case's placement read before the first
/// flies: a file that does not fit one of them stops the bench before anything ran.
fn case_plans(
    cases: &[benchmarks::fleet::FleetCase],
    hosts: &HostsArgs,
    spread_over_hosts: bool,
) -> Result<Vec<Option<scenario::hosts::HostsPlan>>> {
    cases
        .iter()
        .map(|case| match spread_over_hosts {
            true => Ok(hosts
                .plan(ipc_types::MAX_AGENTS)?
                .map(|plan| plan.spread(case.agents))),
            false => hosts.plan(case.agents),
        })
        .collect()
}

/// What measures the host after each case, said once before the cases.
fn floor_measure(no_cyclictest: bool) -> benchmarks::fleet::FloorMeasure {
    use benchmarks::fleet::FloorMeasure;
    if no_cyclictest {
        return FloorMeasure::Skipped;
    }
    if benchmarks::fleet::cyclictest_available() {
        eprintln!(
            "cyclictest runs after each case with its threads, period, cores and priority (it \
             about doubles the wall time; --no-cyclictest skips it)"
        );
        FloorMeasure::Cyclictest
    } else {
        eprintln!(
            "cyclictest not found (Debian package rt-tests): the kernel's own figure is not \
             shown; the bare wake-up's CPU is measured with the in-built probe's threads after \
             each case instead (--no-cyclictest skips it)"
        );
        FloorMeasure::Probe
    }
}

/// Exit status 130 and a line when Ctrl-C cut a case short (the last of `results`).
fn said_if_interrupted(
    results: &[benchmarks::fleet::CaseResult],
    cases: usize,
    duration_s: f64,
) -> ExitCode {
    let Some(cut) = results.iter().find(|r| r.interrupted) else {
        return ExitCode::SUCCESS;
    };
    eprintln!(
        "interrupted: the case of {} agents at {} Hz flew {:.1} s of {duration_s} s (its \
         figures are of that part); {} of {cases} cases flown",
        cut.case.agents,
        cut.case.rate_hz,
        cut.timing.wall_s,
        results.len(),
    );
    ExitCode::from(130)
}

pub fn disturbance(
    pause: Option<std::time::Duration>,
    cpu_burst: Option<std::time::Duration>,
) -> Option<benchmarks::disturbance::Disturbance> {
    use benchmarks::disturbance::{Disturbance, DisturbanceKind};
    pause
        .map(|length| Disturbance {
            kind: DisturbanceKind::Pause,
            length,
        })
        .or(cpu_burst.map(|length| Disturbance {
            kind: DisturbanceKind::CpuBurst,
            length,
        }))
}

/// The fleet bench's table, `fleet.json`, `--json` and the sweep's plot.
fn write_fleet_report(
    bench: &benchmarks::fleet::FleetBench,
    results: &[benchmarks::fleet::CaseResult],
    out: &Path,
    json: Option<&JsonTarget>,
) -> Result<()> {
    use benchmarks::fleet as bench_fleet;
    if !matches!(json, Some(JsonTarget::Stdout)) {
        print!("{}", bench_fleet::fleet_table(results));
        print!("{}", bench_fleet::capacity_lines(results));
        if results.iter().any(|r| r.cpu_floor.is_some()) {
            print!("{}", bench_fleet::floor_table(results));
        }
        if bench.disturbance.is_some() {
            print!("{}", bench_fleet::recovery_table(results));
        }
        if results.iter().any(|r| !r.timing.hosts.is_empty()) {
            print!("{}", bench_fleet::hosts_table(results));
        }
    }
    let report = bench_fleet::fleet_report(bench, results);
    std::fs::write(
        out.join("fleet.json"),
        serde_json::to_string_pretty(&report)? + "\n",
    )
    .with_context(|| format!("writing {}", out.join("fleet.json").display()))?;
    if let Some(target) = json {
        target.write(&report)?;
    }
    if results.len() > 1 {
        if let Err(e) = bench_fleet::draw_sweep_plot(&out.join("sweep-lateness.png"), results) {
            eprintln!("warning: plot not drawn: {e}");
        }
    }
    Ok(())
}
