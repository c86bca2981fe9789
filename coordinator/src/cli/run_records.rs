//! `coordinator report`, `plot` and `compare`: reading finished runs.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};

use records::reader::RunDir;
use records::summary::Summary;

use super::output::{flat_text, parse_json_target, parse_new_file, JsonTarget};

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

/// `coordinator report`.
pub fn report(args: ReportArgs) -> Result<ExitCode> {
    let run = RunDir::open(&args.run)?;
    if let Some(target) = &args.json {
        #[derive(serde::Serialize)]
        struct Report<'a> {
            summary: &'a Summary,
            #[serde(skip_serializing_if = "Option::is_none")]
            soak: Option<&'a records::soak_report::SoakReport>,
        }
        let report = Report {
            summary: &run.summary,
            soak: run.soak.as_ref(),
        };
        target.write(&report)?;
    }
    if !JsonTarget::is_stdout(&args.json) {
        print!("{}", records::report::report_text(&run));
    }
    Ok(ExitCode::SUCCESS)
}

/// `coordinator plot`'s flags.
#[derive(clap::Args)]
pub struct PlotArgs {
    /// A run directory.
    pub run: PathBuf,
}

/// `coordinator plot`.
pub fn plot(args: PlotArgs) -> Result<ExitCode> {
    let run = RunDir::open(&args.run)?;
    let scenario = run.scenario()?;
    let plots = plots::draw_run_plots(&args.run, &scenario)
        .with_context(|| format!("drawing the plots of {}", args.run.display()))?;
    for file in &plots.files {
        println!("{}", file.display());
    }
    if !plots.flat_channels.is_empty() {
        println!("{}", flat_text(&plots));
    }
    Ok(ExitCode::SUCCESS)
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

/// `coordinator compare`.
pub fn compare(args: CompareArgs) -> Result<ExitCode> {
    use records::report::{compare_text, comparison};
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
        plots::draw_compare_plot(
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
