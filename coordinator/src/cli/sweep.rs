//! `coordinator sweep`: one scenario key stepped over values, a case each.

use std::path::PathBuf;
use std::process::ExitCode;
use sweep::SweepMode;

use anyhow::Result;
use scenario::Scenario;

use super::fleet_flags::{fleet_options, refuse_fleet_flags_in_simulate, FleetArgs, RestartArg};
use super::output::{load_scenario, parse_json_target, JsonTarget};
use super::progress::Progress;

/// `coordinator sweep`'s flags.
#[derive(clap::Args)]
pub struct SweepArgs {
    /// Scenario file (TOML).
    pub scenario: PathBuf,
    /// The key and its values: KEY=START:STEP:END (END included) or KEY=V1,V2,...; KEY is
    /// dotted as in the file, e.g. network.delay_ms, network.loss.p, comm_range_m.
    #[arg(long = "set", value_parser = sweep::SweptKey::parse)]
    pub swept: sweep::SweptKey,
    /// Directory for the cases, the table and the plot.
    #[arg(long)]
    pub out: PathBuf,
    /// The figure plotted against the swept value.
    #[arg(long, value_enum, default_value = "final-spread")]
    pub figure: sweep::SweepFigure,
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

/// `coordinator sweep`.
pub fn sweep(args: SweepArgs) -> Result<ExitCode> {
    use sweep::{prepare_sweep_dir, sweep, SWEEP_CSV, SWEEP_PLOT};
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
            sweep::Flier::simulate()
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
pub fn fleet_flier<'a>(args: &'a SweepArgs, base: &Scenario) -> Result<sweep::Flier<'a>> {
    use sweep::{CaseFlight, Flier};
    let mode = match args.mode {
        SweepMode::Lockstep => ipc_types::RunMode::Lockstep,
        _ => ipc_types::RunMode::Realtime,
    };
    let quiet = JsonTarget::is_stdout(&args.json);
    let (options, cpu_dma_latency) = fleet_options(&args.fleet, base, mode, args.restart, quiet)?;
    Ok(Flier {
        mode: args.mode,
        fly: Box::new(move |scenario, dir| {
            // Held for the whole sweep.
            let _ = &cpu_dma_latency;
            let result = fleet::run_fleet(scenario, &options, dir, &mut ())?;
            Ok(CaseFlight::Flown(Box::new(result.summary)))
        }),
    })
}
