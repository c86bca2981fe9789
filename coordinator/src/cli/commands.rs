//! One function per subcommand: each reads its flags, calls the library and prints; errors
//! go back to `main` with their context, once.

use std::path::Path;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use control::topology::Preset;
use nalgebra::Complex;
use scenario::Scenario;

use coordinator::records::reader::RunDir;
use coordinator::records::summary::{FaultEvent, Summary};

use super::args::{
    BenchFleetArgs, BenchPeerArgs, BenchTransportArgs, Cli, CompareArgs, CompletionsArgs,
    DesignArgs, JsonTarget, ListArgs, Mode, PlotArgs, ReportArgs, RestartArg, RunArgs,
    SimulateArgs, SoakArgs, SpinArgs, StatusArgs, StopArgs, SweepArgs, SweepMode, TopologyArg,
};
use super::progress::{status_line, Progress};

/// The error and its causes on one line, leaving out a cause whose text an outer message
/// already carries (many of our errors name their source in their own message).
pub fn error_text(error: &anyhow::Error) -> String {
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

/// `coordinator design`.
pub fn design(args: DesignArgs) -> Result<ExitCode> {
    // A refused design shows what was computed (H, eigenvalues, the poles with the failing
    // ones marked) before the error, which `main` prints with exit status 2.
    let show_refused = |refused: &control::design::RefusedDesign, message: &str| {
        if let Some(target) = &args.json {
            let value = coordinator::design::refused_json(&args.scenario, refused, message);
            if let Err(error) = target.write(&value) {
                eprintln!("error: {error:#}");
            }
        } else {
            print!(
                "{}",
                coordinator::design::refused_text(&args.scenario, refused)
            );
        }
    };
    let mut scenario = match Scenario::load(&args.scenario) {
        Ok(scenario) => {
            print_scenario_warnings(&scenario);
            scenario
        }
        Err(error) => {
            if let scenario::ScenarioError::Design { refused, .. } = &error {
                show_refused(refused, &error.to_string());
            }
            return Err(error.into());
        }
    };
    if let Some(poles) = args.poles {
        let poles = parse_poles(&poles)?;
        let context = format!("--poles {}", format_poles(&poles));
        scenario = match scenario.with_poles(&poles) {
            Ok(scenario) => scenario,
            Err(error) => {
                if let scenario::PolesError::Refused(refused) = &error {
                    show_refused(refused, &format!("{context}: {error}"));
                }
                return Err(anyhow::Error::new(error).context(context));
            }
        };
    }
    if let Some(target) = &args.json {
        target.write(&coordinator::design::design_json(&scenario))?;
    }
    if !JsonTarget::is_stdout(&args.json) {
        print!("{}", coordinator::design::design_text(&scenario));
    }
    Ok(ExitCode::SUCCESS)
}

/// `coordinator simulate`.
pub fn simulate(args: SimulateArgs) -> Result<ExitCode> {
    let quiet = args.quiet || JsonTarget::is_stdout(&args.json);
    let out = &args.out;
    let scenario = load_scenario(&args.scenario)?;
    coordinator::records::prepare_run_dir(out, &scenario.source, args.force)?;
    runtime::rt::install_termination_handler();
    let started = std::time::Instant::now();
    let mut progress = Progress::new("simulate", scenario.duration_s, "s", quiet);
    let summary = coordinator::simulate::simulate(&scenario, out, args.mcap, |t_s| {
        progress.set(t_s, &format!("t = {t_s:.1} s"));
    });
    progress.finish();
    let summary = summary.with_context(|| format!("writing the run into {}", out.display()))?;
    print_run_warnings(&summary);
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
    finish_plots(out, &scenario, args.no_plots, quiet);
    if !quiet {
        println!("records in {}", out.display());
    }
    if let Some(target) = &args.json {
        target.write(&summary)?;
    }
    if summary.interrupted {
        println!(
            "interrupted: {} record ticks kept in {}",
            summary.record_ticks,
            out.display()
        );
        return Ok(ExitCode::from(130));
    }
    Ok(ExitCode::SUCCESS)
}

/// `coordinator sweep`.
pub fn sweep(args: SweepArgs) -> Result<ExitCode> {
    use coordinator::sweep::{prepare_sweep_dir, sweep, SWEEP_CSV, SWEEP_PLOT};
    // Refused before the first case: a scenario that does not load as it is.
    let base = load_scenario(&args.scenario)?;
    prepare_sweep_dir(&args.out, args.force)?;
    runtime::rt::install_termination_handler();
    let count = args.swept.values.len();
    let mut progress = Progress::new(
        "sweep",
        count as f64,
        "cases",
        JsonTarget::is_stdout(&args.json),
    );
    let mut flier = match args.mode {
        SweepMode::Simulate => {
            refuse_fleet_flags_in_simulate(&args.fleet)?;
            coordinator::sweep::Flier::simulate()
        }
        SweepMode::Realtime | SweepMode::Lockstep => fleet_flier(&args, &base)?,
    };
    let table = sweep(
        &base,
        &args.swept,
        &args.out,
        args.figure,
        |i, value| {
            progress.set(i as f64, &format!("{} = {value}", args.swept.key));
        },
        &mut flier,
    );
    progress.finish();
    let table = table?;
    if let Some(target) = &args.json {
        target.write(&table)?;
    }
    if !JsonTarget::is_stdout(&args.json) {
        println!(
            "{:>12}  {:<10} {:>14} {:>14} {:>16} {:>10} {:>14}",
            table.key,
            "outcome",
            "final spread m",
            "peak spread m",
            "tracking rms m",
            "links lost",
            "first loss s"
        );
        for row in &table.rows {
            println!(
                "{:>12}  {:<10} {:>14.4} {:>14.4} {:>16.4} {:>10} {:>14}",
                row.value,
                row.outcome,
                row.final_spread_m,
                row.peak_spread_m,
                row.tracking_rms_m,
                row.links_lost,
                row.first_link_loss_s
                    .map(|t| format!("{t:.2}"))
                    .unwrap_or_else(|| "-".to_string())
            );
        }
        if let Some(limit) = table.predicted_limit {
            println!(
                "design predicts the sampled loop loses stability at {} = {limit:.2}",
                table.key
            );
        }
        println!(
            "table in {}, plot in {}",
            args.out.join(SWEEP_CSV).display(),
            args.out.join(SWEEP_PLOT).display()
        );
    }
    if table
        .rows
        .last()
        .is_some_and(|r| r.outcome == "interrupted")
    {
        return Ok(ExitCode::from(130));
    }
    Ok(ExitCode::SUCCESS)
}

/// A sweep that flies each case as a fleet (`--mode realtime` or `lockstep`): the fleet's
/// flags checked once against the base scenario before the first case.
fn fleet_flier<'a>(args: &'a SweepArgs, base: &Scenario) -> Result<coordinator::sweep::Flier<'a>> {
    use coordinator::sweep::{CaseFlight, Flier};
    let (mode, name) = match args.mode {
        SweepMode::Lockstep => (ipc_types::RunMode::Lockstep, "lockstep"),
        _ => (ipc_types::RunMode::Realtime, "realtime"),
    };
    let quiet = JsonTarget::is_stdout(&args.json);
    let (options, cpu_dma_latency) = fleet_options(&args.fleet, base, mode, args.restart, quiet)?;
    Ok(Flier {
        mode: name,
        fly: Box::new(move |scenario, dir| {
            // Held for the whole sweep.
            let _ = &cpu_dma_latency;
            let result = coordinator::fleet::run_fleet(scenario, &options, dir, &mut ())?;
            Ok(CaseFlight::Flown(Box::new(result.summary)))
        }),
    })
}

/// A fleet's run options from its flags, with the real-time settings taken (said in one line
/// unless `quiet`; the guard holds cpu_dma_latency) and the injections checked against the
/// scenario's wall duration: `run` and `sweep --mode realtime|lockstep`.
fn fleet_options(
    fleet: &super::args::FleetArgs,
    scenario: &Scenario,
    mode: ipc_types::RunMode,
    restart: RestartArg,
    quiet: bool,
) -> Result<(coordinator::fleet::RunOptions, runtime::rt::RealtimeGuard)> {
    let (realtime, cpu_dma_latency) = start_realtime(&fleet.process, mode, quiet)?;
    let options = fleet.options(scenario, mode, restart, realtime)?;
    super::args::check_injections(
        &options.injections,
        std::time::Duration::from_secs_f64(scenario.duration_s / options.time_scale),
        "the scenario's duration_s over --time-scale",
    )?;
    Ok((options, cpu_dma_latency))
}

/// `sweep --mode simulate` (the default) has no processes: a fleet flag is a mistake.
fn refuse_fleet_flags_in_simulate(fleet: &super::args::FleetArgs) -> Result<()> {
    let given = [
        ("--time-scale", fleet.time_scale != 1.0),
        ("--fleet", fleet.fleet.is_some()),
        ("--inject", !fleet.inject.is_empty()),
        ("--agent-program", !fleet.agent_program.is_empty()),
        ("--cores", fleet.process.cores.is_some()),
        ("--mcap", fleet.mcap),
    ];
    if let Some((flag, _)) = given.iter().find(|(_, given)| *given) {
        bail!("{flag} flies a fleet: add --mode realtime or --mode lockstep to `sweep`");
    }
    Ok(())
}

/// `coordinator run`.
pub fn run(args: RunArgs) -> Result<ExitCode> {
    let quiet = args.quiet || JsonTarget::is_stdout(&args.json);
    let out = &args.out;
    let scenario = load_scenario(&args.scenario)?;
    let mode = match args.mode {
        Mode::Realtime => ipc_types::RunMode::Realtime,
        Mode::Lockstep => ipc_types::RunMode::Lockstep,
    };
    let (mut options, _cpu_dma_latency) =
        fleet_options(&args.fleet, &scenario, mode, args.restart, quiet)?;
    if let Some(hosts) = &args.hosts {
        let plan = scenario::hosts::HostsPlan::load(hosts, scenario.agent_count())?;
        if !cfg!(feature = "cross-host") {
            bail!(
                "--hosts {}: {}",
                hosts.display(),
                coordinator::hosts::NOT_BUILT
            );
        }
        if !args.fleet.inject.is_empty() || !args.fleet.agent_program.is_empty() {
            bail!("--hosts flies some agents elsewhere: --inject and --agent-program act on this host's agents only and are not taken with --hosts yet");
        }
        options.agents_elsewhere = plan.hosts.iter().flat_map(|h| h.agents.clone()).collect();
        options.hosts = Some(plan);
    }
    coordinator::records::prepare_run_dir(out, &scenario.source, args.force)?;
    options.report_interval = args.report_interval;
    let mut progress = Progress::new("run", scenario.duration_s, "s", quiet);
    let result = coordinator::fleet::run_fleet(&scenario, &options, out, &mut progress);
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
            print!("{}", coordinator::records::tables::timing_table(timing));
        }
        print_faults(&result.faults);
    }
    for problem in &result.host_problems {
        eprintln!("warning: {problem}");
    }
    print_run_warnings(&result.summary);
    if let Some(warning) = result
        .summary
        .timing
        .as_ref()
        .and_then(|t| coordinator::records::tables::fell_behind_warning(t, &scenario))
    {
        eprintln!("{warning}");
    }
    finish_plots(out, &scenario, args.no_plots, quiet);
    if !quiet {
        println!("records in {}", out.display());
    }
    if let Some(target) = &args.json {
        target.write(&result.summary)?;
    }
    let outcome = result.summary.outcome;
    let failures = coordinator::records::summary::failure_count(&result.faults);
    use coordinator::records::summary::RunOutcome;
    match outcome {
        RunOutcome::Completed | RunOutcome::Interrupted | RunOutcome::Diverged => {}
        RunOutcome::RecoveredAsPlanned => eprintln!(
            "recovered as planned: {failures} injected agent failure(s), each recovered (see \
             `faults` in summary.json)"
        ),
        RunOutcome::Recovered => eprintln!(
            "the run completed and every agent recovered, but not every one of the {failures} \
             agent failure(s) was injected (see `faults` in summary.json); exit status 3"
        ),
        RunOutcome::Failed => eprintln!(
            "the run completed, but {failures} agent failure(s) happened and agent(s) {} were \
             down at the end (see `faults` in summary.json)",
            result
                .agents_down_at_end
                .iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
    Ok(ExitCode::from(outcome.exit_code()))
}

/// `coordinator host`.
pub fn host(args: super::args::HostArgs) -> Result<ExitCode> {
    #[cfg(feature = "cross-host")]
    {
        let work_dir = args
            .work_dir
            .unwrap_or_else(|| std::env::temp_dir().join(format!("quadfleet-host-{}", args.name)));
        let options = coordinator::hosts::serve::HostOptions {
            name: args.name,
            listen: args.listen,
            agent_binary: coordinator::launch::agent_binary()
                .context("locating the agent binary beside the coordinator")?,
            work_dir,
        };
        coordinator::hosts::serve::serve(&options)?;
        Ok(ExitCode::SUCCESS)
    }
    #[cfg(not(feature = "cross-host"))]
    {
        let _ = args;
        bail!("{}", coordinator::hosts::NOT_BUILT)
    }
}

/// `coordinator spin` (hidden): the in-built competing load of `soak --load`.
pub fn spin(args: SpinArgs) -> Result<ExitCode> {
    runtime::rt::install_termination_handler();
    coordinator::soak::spin(&args.cores, args.duration.as_secs_f64());
    Ok(ExitCode::SUCCESS)
}

/// `coordinator list`.
pub fn list(args: ListArgs) -> Result<ExitCode> {
    let fleets = coordinator::tools::live_fleets();
    if let Some(target) = &args.json {
        target.write(&fleets)?;
        if target == &JsonTarget::Stdout {
            return Ok(ExitCode::SUCCESS);
        }
    }
    if fleets.is_empty() {
        println!("no fleet is running");
    } else {
        use coordinator::tools::{agent_ranges, status::host_label};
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

/// `coordinator status`.
pub fn status(args: StatusArgs) -> Result<ExitCode> {
    use std::io::IsTerminal;
    let refresh = args.refresh;
    runtime::rt::install_termination_handler();
    let mut watcher = coordinator::tools::status::StatusWatcher::attach(&args.fleet)?;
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
            print!("{}", coordinator::tools::status::table_text(&table));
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

/// `coordinator stop`.
pub fn stop(args: StopArgs) -> Result<ExitCode> {
    let pid = coordinator::tools::stop_fleet(&args.fleet, Duration::from_secs(15))?;
    println!("stopped fleet `{}` (coordinator pid {pid})", args.fleet);
    Ok(ExitCode::SUCCESS)
}

/// `coordinator clean`.
pub fn clean() -> Result<ExitCode> {
    let cleaned = runtime::transport::clean_stale_resources();
    println!("removed the resources of {cleaned} dead iceoryx2 node(s)");
    Ok(ExitCode::SUCCESS)
}

/// `coordinator report`.
pub fn report(args: ReportArgs) -> Result<ExitCode> {
    let run = RunDir::open(&args.run)?;
    if let Some(target) = &args.json {
        #[derive(serde::Serialize)]
        struct Report<'a> {
            summary: &'a Summary,
            #[serde(skip_serializing_if = "Option::is_none")]
            soak: Option<&'a coordinator::records::soak_report::SoakReport>,
        }
        let report = Report {
            summary: &run.summary,
            soak: run.soak.as_ref(),
        };
        target.write(&report)?;
    }
    if !JsonTarget::is_stdout(&args.json) {
        print!("{}", coordinator::records::report::report_text(&run));
    }
    Ok(ExitCode::SUCCESS)
}

/// `coordinator plot`.
pub fn plot(args: PlotArgs) -> Result<ExitCode> {
    let run = RunDir::open(&args.run)?;
    let scenario = run.scenario()?;
    let plots = coordinator::records::plots::draw_run_plots(&args.run, &scenario)
        .with_context(|| format!("drawing the plots of {}", args.run.display()))?;
    for file in &plots.files {
        println!("{}", file.display());
    }
    if !plots.flat_channels.is_empty() {
        println!("{}", flat_text(&plots));
    }
    Ok(ExitCode::SUCCESS)
}

/// `coordinator compare`.
pub fn compare(args: CompareArgs) -> Result<ExitCode> {
    use coordinator::records::report::{compare_text, comparison};
    let a = RunDir::open(&args.run_a)?;
    let b = RunDir::open(&args.run_b)?;
    if let Some(target) = &args.json {
        target.write(&comparison(&a, &b))?;
    }
    if !JsonTarget::is_stdout(&args.json) {
        print!("{}", compare_text(&a, &b));
    }
    if let Some(path) = args.plot {
        let (scenario_a, scenario_b) = (a.scenario()?, b.scenario()?);
        let (label_a, label_b) = (a.label(), b.label());
        coordinator::records::plots::draw_compare_plot(
            &path,
            [
                (&a.dir, &label_a, &scenario_a),
                (&b.dir, &label_b, &scenario_b),
            ],
        )?;
        if !JsonTarget::is_stdout(&args.json) {
            println!("plot: {}", path.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// `coordinator completions`.
pub fn completions(args: CompletionsArgs) -> Result<ExitCode> {
    use clap::CommandFactory;
    clap_complete::generate(
        args.shell,
        &mut Cli::command(),
        "coordinator",
        &mut std::io::stdout(),
    );
    Ok(ExitCode::SUCCESS)
}

/// `coordinator bench-peer` (hidden): the echoing side of `bench transport`.
pub fn bench_peer(args: BenchPeerArgs) -> Result<ExitCode> {
    coordinator::bench::transport::run_peer(&coordinator::bench::transport::PeerRequest {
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
    use coordinator::bench::transport::{self as transport_bench, Method};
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
            coordinator::records::writer::write_hgrm(&path, histogram)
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
        if let Err(e) = coordinator::records::plots::draw_percentile_plot(&plot, &title, &series) {
            eprintln!("warning: plot not drawn: {e}");
        }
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
        process,
        no_cyclictest,
        no_probe,
        pause,
        cpu_burst,
        json,
        out,
    } = args;
    use coordinator::bench::fleet::{self as bench_fleet, FleetBench, FleetCase};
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
    let (realtime, _cpu_dma_latency) =
        start_realtime(&process, ipc_types::RunMode::Realtime, false)?;
    let cyclictest = !no_cyclictest && bench_fleet::cyclictest_available();
    if cyclictest {
        eprintln!(
            "cyclictest runs after each case with its threads, period, cores and priority (it \
             about doubles the wall time; --no-cyclictest skips it)"
        );
    } else if !no_cyclictest {
        eprintln!(
            "cyclictest not found (Debian package rt-tests): the kernel's own figure is not shown"
        );
    }
    let bench = FleetBench {
        topology: match topology {
            TopologyArg::Path => Preset::Path,
            TopologyArg::Ring => Preset::Ring,
            TopologyArg::Star => Preset::Star,
            TopologyArg::Complete => Preset::Complete,
        },
        duration_s: duration,
        cores: process.cores.clone().unwrap_or_default().0,
        realtime,
        phase_groups: process.phase_groups_asked(),
        place_phase: !process.no_phase_placement,
        agent_binary: coordinator::launch::agent_binary()
            .context("locating the agent binary beside the coordinator")?,
        out_dir: out.clone(),
        fleet_prefix: format!("bench{}", std::process::id()),
        cyclictest,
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
        let result = bench_fleet::run_case(*case, &bench, phase_groups, index)?;
        if let Some(placement) = &result.timing.phase_placement {
            progress.println(&placement.describe());
        }
        results.push(result);
        progress.set(
            (index + 1) as f64,
            &format!("{} of {} cases", index + 1, cases.len()),
        );
    }
    progress.finish();
    if !JsonTarget::is_stdout(&json) {
        print!("{}", bench_fleet::fleet_table(&results));
        if bench.disturbance.is_some() {
            print!("{}", bench_fleet::recovery_table(&results));
        }
    }
    let report = bench_fleet::fleet_report(&bench, &results);
    std::fs::write(
        out.join("fleet.json"),
        serde_json::to_string_pretty(&report)? + "\n",
    )
    .with_context(|| format!("writing {}", out.join("fleet.json").display()))?;
    if let Some(target) = &json {
        target.write(&report)?;
    }
    if results.len() > 1 {
        if let Err(e) = bench_fleet::draw_sweep_plot(&out.join("sweep-lateness.png"), &results) {
            eprintln!("warning: plot not drawn: {e}");
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn disturbance(
    pause: Option<std::time::Duration>,
    cpu_burst: Option<std::time::Duration>,
) -> Option<coordinator::bench::disturbance::Disturbance> {
    use coordinator::bench::disturbance::{Disturbance, DisturbanceKind};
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

/// `coordinator soak`.
pub fn soak(args: SoakArgs) -> Result<ExitCode> {
    use coordinator::records::soak_report::Thresholds;
    use coordinator::soak::SoakOptions;
    use scenario::{RestartKind, SignalsAfter};
    let scenario = load_scenario(&args.scenario)?;
    if args.duration.is_zero() {
        bail!("--duration must be longer than zero");
    }
    let settings = scenario.soak.clone();
    let restart = args.restart.unwrap_or(match settings.restart {
        Some(RestartKind::Never) => RestartArg::Never,
        Some(RestartKind::OnFailure) | None => RestartArg::OnFailure,
    });
    let thresholds = Thresholds::resolve(|threshold| args.threshold(threshold), &settings)?;
    super::args::check_injections(&args.fleet.inject, args.duration, "--duration")?;
    let (realtime, _cpu_dma_latency) = start_realtime(
        &args.fleet.process,
        ipc_types::RunMode::Realtime,
        args.quiet || JsonTarget::is_stdout(&args.json),
    )?;
    let options = SoakOptions {
        run: args
            .fleet
            .options(&scenario, ipc_types::RunMode::Realtime, restart, realtime)?,
        duration: args.duration,
        interval: args
            .interval
            .or(settings.interval_s.map(std::time::Duration::from_secs_f64))
            .unwrap_or(std::time::Duration::from_secs(10)),
        thresholds,
        signals_after: settings.reference.unwrap_or(SignalsAfter::Repeat),
        load: args.load,
        probe: !args.no_probe,
    };
    if options.interval < std::time::Duration::from_millis(100) {
        bail!("--interval must be at least 100ms");
    }
    // A verdict needs measured intervals: one longer than the soak would judge nothing.
    if options.interval > options.duration {
        bail!(
            "--interval {} is longer than --duration {}: the soak would end before its first \
             interval was measured; give an interval of at most the duration",
            humantime::format_duration(options.interval),
            humantime::format_duration(options.duration)
        );
    }
    coordinator::records::prepare_run_dir(&args.out, &scenario.source, args.force)?;
    if !args.quiet && !JsonTarget::is_stdout(&args.json) {
        println!(
            "soak of `{}` for {:.0} s, fleet `{}`, {} agents, intervals of {:.0} s",
            scenario.name,
            options.duration.as_secs_f64(),
            options.run.fleet,
            scenario.agent_count(),
            options.interval.as_secs_f64()
        );
    }
    let progress = std::rc::Rc::new(std::cell::RefCell::new(Progress::new(
        "soak",
        options.duration.as_secs_f64() * options.run.time_scale,
        "s",
        args.quiet || JsonTarget::is_stdout(&args.json),
    )));
    let printer =
        (!args.quiet && !JsonTarget::is_stdout(&args.json)).then(|| progress.borrow().printer());
    let hook = {
        let progress = progress.clone();
        Box::new(move |status: &coordinator::fleet::FleetStatus| {
            let line = status_line(status);
            progress.borrow_mut().set(status.sim_t_s, &line);
        })
    };
    let report = coordinator::soak::run_soak(&scenario, &options, &args.out, Some(hook), printer)
        .with_context(|| format!("soak of fleet `{}`", options.run.fleet))?;
    progress.borrow().finish();
    if let Some(target) = &args.json {
        target.write(&report)?;
    } else {
        if let Some(load) = &report.load {
            println!("load: {load}");
        }
        println!(
            "ticks {} | overruns {} (rate {:.5}) | worst interval lateness p99 {:.1} us, max {:.1} us | one-hop p99 {:.1} us | lost {} | rejected {} | rss growth {:.0} KiB | iceoryx2 shm files {} before, {} after",
            report.ticks,
            report.deadline_overruns,
            report.overrun_rate,
            report.worst_interval_lateness_p99_ns as f64 / 1e3,
            report.max_lateness_ns as f64 / 1e3,
            report.worst_interval_one_hop_p99_ns as f64 / 1e3,
            report.samples_lost,
            report.rejected_messages,
            report.rss_growth_kib,
            report.shm_files_before,
            report.shm_files_after,
        );
        if let Some(probe_p99_ns) = report.probe_worst_interval_p99_ns {
            let stalls = &report.host_stall_intervals_s;
            println!(
                "host probe: worst interval p99 {:.1} us; overrun rate {}; the host itself stalled in {} interval(s){}",
                probe_p99_ns as f64 / 1e3,
                report
                    .probe_overrun_rate
                    .map(|rate| format!("{rate:.5}"))
                    .unwrap_or_else(|| "-".to_string()),
                stalls.len(),
                if stalls.is_empty() {
                    String::new()
                } else {
                    let at: Vec<String> = stalls.iter().map(|t| format!("{t:.0} s")).collect();
                    format!(" (ending at {})", at.join(", "))
                }
            );
        }
        print_faults(&report.faults);
        print_verdict(&report, &args.out);
    }
    Ok(if report.interrupted {
        ExitCode::from(130)
    } else {
        ExitCode::from(report.verdict().exit_status())
    })
}

/// A soak's last lines: its verdict, and why.
fn print_verdict(report: &coordinator::records::soak_report::SoakReport, out: &std::path::Path) {
    use coordinator::records::soak_report::SoakVerdict;
    let file = coordinator::records::RunFile::SoakReport.path(out);
    match report.verdict() {
        SoakVerdict::Pass => println!("PASS: every threshold held ({})", file.display()),
        SoakVerdict::HostLimited => println!(
            "HOST-LIMITED: the fleet kept every limit relative to the host probe beside it, and              missed an absolute one the probe missed too ({}):",
            file.display()
        ),
        SoakVerdict::Fail => println!("FAIL:"),
    }
    for failure in &report.failures {
        println!("  - {failure}");
    }
    for limit in &report.host_limits {
        println!("  - host: {limit}");
    }
}

fn print_faults(faults: &[FaultEvent]) {
    if faults.is_empty() {
        return;
    }
    println!("faults:");
    for f in faults {
        println!(
            "  {:>8.3} s (t = {:.3} s) agent {}: {}: {}",
            f.wall_s,
            f.sim_t_s,
            f.agent,
            f.kind.key(),
            f.detail
        );
    }
}

/// The fleet's real-time settings (`AgentProcessArgs::realtime`), said in one line unless
/// `quiet`, with `/dev/cpu_dma_latency` held here for the whole fleet while the guard lives.
fn start_realtime(
    process: &super::args::AgentProcessArgs,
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

/// Load a scenario that a command is about to fly, saying its warnings (on stderr) first.
fn load_scenario(path: &Path) -> Result<Scenario> {
    let scenario = Scenario::load(path)?;
    print_scenario_warnings(&scenario);
    Ok(scenario)
}

fn print_scenario_warnings(scenario: &Scenario) {
    for warning in &scenario.warnings {
        eprintln!("warning: {warning}");
    }
}

/// The physics warnings of a finished run, on stderr whatever else is printed.
fn print_run_warnings(summary: &Summary) {
    for warning in &summary.warnings {
        eprintln!("warning: {warning}");
    }
}

fn print_summary_line(summary: &Summary) {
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
    // The records are on disk; Ctrl-C while drawing ends the command (`plot` redraws).
    runtime::rt::restore_default_termination();
    match coordinator::records::plots::draw_run_plots(out, scenario) {
        Ok(plots) if !quiet => println!("plots: {}", plots_text(&plots)),
        Ok(_) => {}
        Err(e) => eprintln!("warning: plots not drawn: {e}"),
    }
}

fn plots_text(plots: &coordinator::records::plots::RunPlots) -> String {
    if plots.flat_channels.is_empty() {
        plots.files.len().to_string()
    } else {
        format!("{} ({})", plots.files.len(), flat_text(plots))
    }
}

fn flat_text(plots: &coordinator::records::plots::RunPlots) -> String {
    format!(
        "{} stayed at 0 for every agent and the reference: not drawn",
        plots.flat_channels.join(", ")
    )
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
