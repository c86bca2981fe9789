//! `coordinator replay RUN_DIR --live`: a finished run served to the live view again, at the
//! pace it flew (or `--time-scale`), from its records.

use std::path::Path;

use records::mcap::{McapError, RunMessages};
use records::reader::{RunDir, RunDirError};
use records::replay::{read_records, ReplayError};
use records::summary::LiveSummary;

use crate::{LiveServer, ServeError};

/// Why a run could not be replayed.
#[derive(Debug, thiserror::Error)]
pub enum ReplayRunError {
    #[error(transparent)]
    RunDir(#[from] RunDirError),
    #[error(transparent)]
    Records(#[from] ReplayError),
    #[error(transparent)]
    Serve(#[from] ServeError),
    #[error(transparent)]
    Messages(#[from] McapError),
}

/// Serve the run in `dir` on `server`, `time_scale` simulated seconds per wall second, its
/// link events at their ticks; `on_progress` hears the simulated time at each record tick,
/// and `stop` ends the replay early when it says so. Nothing in `dir` is written.
pub fn replay(
    dir: &Path,
    server: &LiveServer,
    time_scale: f64,
    mut on_progress: impl FnMut(f64),
    stop: impl Fn() -> bool,
) -> Result<LiveSummary, ReplayRunError> {
    let run = RunDir::open(dir)?;
    let scenario = run.scenario()?;
    let records = read_records(dir, &scenario)?;
    let tap = server.serve(&scenario.name)?;
    let mut messages = RunMessages::create(dir, &scenario, false, Some(Box::new(tap)))?;
    let pace = crate::Pace::new(time_scale);
    let mut events = records.link_events.iter().peekable();
    let mut end_t_s = 0.0;
    for rows in &records.ticks {
        let Some(tick) = rows.first().map(|r| r.tick) else {
            continue;
        };
        let t_s = scenario.tick_time_s(tick);
        pace.wait_for(t_s);
        while let Some(event) = events.next_if(|e| e.tick <= tick) {
            messages.link(scenario.tick_time_s(event.tick), event)?;
        }
        messages.record(t_s, rows, scenario.reference_at(t_s))?;
        on_progress(t_s);
        end_t_s = t_s;
        if stop() {
            break;
        }
    }
    let live = messages.finish(end_t_s, run.summary.timing.as_ref())?;
    // A tap always reports; `None` would mean the tap was not handed over.
    Ok(live.unwrap_or(LiveSummary {
        address: server.address().to_string(),
        messages: 0,
        dropped: 0,
        clients: Vec::new(),
    }))
}
