//! `coordinator soak`: a long flight judged against thresholds and the host probe.

use launch::policy::{DEFAULT_SOAK_INTERVAL, DEFAULT_SOAK_RESTART};
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use scenario::{SoakThreshold, ThresholdValues};

use launch::supervise::parse_duration;

use super::fleet_flags::{check_injections, start_realtime, FleetArgs, HostsArgs, RestartArg};
use super::output::{load_scenario, parse_json_target, print_faults, JsonTarget};
use super::progress::{status_line, Progress};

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
    // With --hosts, the interval lines, the memory watch and --load are this host's; every
    // host runs a probe beside its agents (docs/hosts.md).
    #[command(flatten)]
    pub hosts: HostsArgs,
    /// Take an --out directory that holds files but no finished run: remove the run files
    /// there first (a directory holding an earlier run is always emptied of its files).
    #[arg(long)]
    pub force: bool,
    #[arg(long, value_parser = parse_duration, help = format!(
        "Length of one interval (a bare number is seconds) [default: [soak] interval_s, else {}]",
        humantime::format_duration(DEFAULT_SOAK_INTERVAL)
    ))]
    pub interval: Option<std::time::Duration>,
    #[arg(long, value_enum, help = format!(
        "What happens to a failed agent process [default: [soak] restart, else {}]",
        RestartArg::from(DEFAULT_SOAK_RESTART).name()
    ))]
    pub restart: Option<RestartArg>,
    #[command(flatten)]
    pub thresholds: ThresholdFlags,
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

/// The threshold flags (`--max-overrun-rate`, ...), one per [`SoakThreshold`], which gives
/// each its name and its help: the flags cannot drift from the `[soak]` keys they override.
#[derive(Debug, Clone, Default)]
pub struct ThresholdFlags(pub ThresholdValues);

impl clap::FromArgMatches for ThresholdFlags {
    fn from_arg_matches(matches: &clap::ArgMatches) -> Result<Self, clap::Error> {
        Ok(Self(ThresholdValues::from_fn(|threshold| {
            matches.get_one::<f64>(threshold.key()).copied()
        })))
    }

    fn update_from_arg_matches(&mut self, matches: &clap::ArgMatches) -> Result<(), clap::Error> {
        *self = Self::from_arg_matches(matches)?;
        Ok(())
    }
}

impl clap::Args for ThresholdFlags {
    fn augment_args(command: clap::Command) -> clap::Command {
        SoakThreshold::ALL
            .into_iter()
            .fold(command, |command, threshold| {
                command.arg(
                    clap::Arg::new(threshold.key())
                        .long(threshold.flag().trim_start_matches("--"))
                        .value_name(threshold.value_name())
                        .value_parser(clap::value_parser!(f64))
                        .allow_negative_numbers(true)
                        .help(threshold.help()),
                )
            })
    }

    fn augment_args_for_update(command: clap::Command) -> clap::Command {
        Self::augment_args(command)
    }
}

/// `coordinator soak`.
pub fn soak(args: SoakArgs) -> Result<ExitCode> {
    use records::soak_report::Thresholds;
    use scenario::SignalsAfter;
    use soak::SoakOptions;
    let scenario = load_scenario(&args.scenario)?;
    if args.duration.is_zero() {
        bail!("--duration must be longer than zero");
    }
    let settings = scenario.soak.clone();
    let restart = RestartArg::from(launch::policy::soak_restart(
        args.restart.map(Into::into),
        &settings,
    ));
    let thresholds = Thresholds::resolve(&args.thresholds.0, &settings)?;
    check_injections(&args.fleet.inject, args.duration, "--duration")?;
    let mut options = SoakOptions {
        run: args
            .fleet
            .options(&scenario, ipc_types::RunMode::Realtime, restart)?,
        duration: args.duration,
        interval: launch::policy::soak_interval(args.interval, &settings),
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
    args.hosts.place(&args.fleet, &scenario, &mut options.run)?;
    // Every flag checked before the real-time settings are taken and said.
    let (realtime, _cpu_dma_latency) = start_realtime(
        &args.fleet.process,
        ipc_types::RunMode::Realtime,
        args.quiet || JsonTarget::is_stdout(&args.json),
    )?;
    options.run.realtime = realtime;
    options.run.live = (args.fleet.live).bind(args.quiet || JsonTarget::is_stdout(&args.json))?;
    records::prepare_run_dir(&args.out, &scenario.source, args.force)?;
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
        Box::new(move |status: &fleet::FleetStatus| {
            let line = status_line(status);
            progress.borrow_mut().set(status.sim_t_s, &line);
        })
    };
    let report = soak::run_soak(&scenario, &options, &args.out, Some(hook), printer)
        .with_context(|| format!("soak of fleet `{}`", options.run.fleet))?;
    progress.borrow().finish();
    if let Some(target) = &args.json {
        target.write(&report)?;
    } else {
        print_figures(&report);
        print_faults(&report.faults);
        if options.run.live.is_some() {
            print_live(&args.out);
        }
        print_verdict(&report, &args.out);
    }
    Ok(if report.interrupted {
        ExitCode::from(130)
    } else {
        ExitCode::from(report.verdict().exit_status())
    })
}

/// What the soak's live view delivered, from its summary.json (the soak report does not
/// carry it).
fn print_live(out: &std::path::Path) {
    match records::reader::RunDir::open(out) {
        Ok(run) => {
            if let Some(live) = &run.summary.live {
                println!("{}", records::report::live_text(live));
            }
        }
        Err(e) => eprintln!("warning: the live view's figures not read: {e}"),
    }
}

/// A finished soak's figures, the host probe's beside them.
fn print_figures(report: &records::soak_report::SoakReport) {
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
    for host in &report.hosts {
        println!("{}", records::tables::host_line(host));
    }
}

/// A soak's last lines: its verdict, and why.
pub fn print_verdict(report: &records::soak_report::SoakReport, out: &std::path::Path) {
    use records::soak_report::SoakVerdict;
    let file = records::RunFile::SoakReport.path(out);
    match report.verdict() {
        SoakVerdict::Pass => println!("PASS: every threshold held ({})", file.display()),
        SoakVerdict::HostLimited => println!(
            "HOST-LIMITED: the fleet kept every limit relative to the host probe beside it, and \
             missed an absolute one the probe missed too ({}):",
            file.display()
        ),
        SoakVerdict::Fail => println!("FAIL:"),
    }
    for line in report.reason_lines() {
        println!("{line}");
    }
}
