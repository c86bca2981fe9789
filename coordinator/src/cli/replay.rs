//! `coordinator replay`: a finished run served to Foxglove's live view again.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};

use super::live::LiveArgs;
use super::progress::Progress;

/// `coordinator replay`'s flags.
#[derive(clap::Args)]
pub struct ReplayArgs {
    /// A run directory (`simulate`, `run` or `soak` --out).
    pub run_dir: PathBuf,
    #[command(flatten)]
    pub live: LiveArgs,
    /// Simulated seconds per wall second.
    #[arg(long, default_value_t = 1.0, value_parser = super::simulate::parse_time_scale)]
    pub time_scale: f64,
    /// No progress bar: a plain progress line now and then, and errors.
    #[arg(long)]
    pub quiet: bool,
}

/// `coordinator replay`.
pub fn replay(args: ReplayArgs) -> Result<ExitCode> {
    let run = records::reader::RunDir::open(&args.run_dir)?;
    // Replaying is serving: without an address, the default one.
    let mut live = args.live.clone();
    live.live = live.live.or(live::DEFAULT_ADDRESS.parse().ok());
    let Some(server) = live.bind(args.quiet)? else {
        anyhow::bail!("--live: no address to serve on");
    };
    runtime::rt::install_termination_handler();
    let mut progress = Progress::new("replay", run.summary.duration_s, "s", args.quiet);
    let summary = live::replay::replay(
        &args.run_dir,
        &server,
        args.time_scale,
        |t_s| progress.set(t_s, &format!("t = {t_s:.1} s")),
        runtime::rt::termination_requested,
    );
    progress.finish();
    let summary = summary.with_context(|| format!("replaying {}", args.run_dir.display()))?;
    if !args.quiet {
        let viewers = summary.clients.len();
        let missed: u64 = summary.clients.iter().map(|c| c.dropped).sum();
        println!(
            "replayed {} messages of {} to {viewers} viewer(s) ({missed} missed by slow viewers)",
            summary.messages,
            args.run_dir.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}
