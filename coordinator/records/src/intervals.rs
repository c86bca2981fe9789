//! The agents' interval logs (`timing/agent-<id>.hlog`) followed as a run goes, for the run's
//! timing series (`/timing/intervals` in `run.mcap` and the live view).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use runtime::timing::{Figure, IntervalLogFollower};

use crate::summary::TimingInterval;
use crate::timing_path;

/// Interval logs are read at most this often (an agent writes one line a second by default).
const READ_EVERY: Duration = Duration::from_secs(1);

/// Every agent's interval log, followed from its newest process's file.
pub struct IntervalSeries {
    timing_dir: PathBuf,
    /// Per agent: its process's number (0, then one per restart) and the log being followed.
    logs: Vec<(u32, IntervalLogFollower)>,
    last_read: Option<Instant>,
}

impl IntervalSeries {
    pub fn new(timing_dir: &Path, agent_count: usize) -> Self {
        let logs = (1..=agent_count)
            .map(|id| (0, IntervalLogFollower::new(hlog(timing_dir, id, 0))))
            .collect();
        Self {
            timing_dir: timing_dir.to_path_buf(),
            logs,
            last_read: None,
        }
    }

    /// What the logs gained since the last read, one entry per agent that logged an interval,
    /// stamped `t_s`; nothing when the last read was less than [`READ_EVERY`] ago.
    pub fn read_new(&mut self, t_s: f64) -> Vec<TimingInterval> {
        if self.last_read.is_some_and(|at| at.elapsed() < READ_EVERY) {
            return Vec::new();
        }
        self.last_read = Some(Instant::now());
        let mut found = Vec::new();
        for (index, (incarnation, log)) in self.logs.iter_mut().enumerate() {
            let agent = index + 1;
            // A restarted agent logs to a file of its own: follow the newest.
            let next = hlog(&self.timing_dir, agent, *incarnation + 1);
            if next.is_file() {
                *incarnation += 1;
                *log = IntervalLogFollower::new(next);
            }
            let part = log.read_new();
            if part.intervals == 0 {
                continue;
            }
            let lateness = part.timings.histogram(Figure::WakeLateness);
            found.push(TimingInterval {
                t_s,
                agent,
                ticks: part.timings.counters.ticks,
                wake_lateness_p99_us: lateness.value_at_quantile(0.99) as f64 / 1e3,
                overruns: part.timings.counters.deadline_overruns,
            });
        }
        found
    }
}

fn hlog(timing_dir: &Path, agent: usize, incarnation: u32) -> PathBuf {
    timing_path(timing_dir, agent, incarnation, "hlog")
}
