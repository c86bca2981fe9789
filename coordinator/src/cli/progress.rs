//! Progress of long work on the terminal: a bar with elapsed and remaining time and a live
//! line (simulated time, links up, agents up, latest state past its deadline, failures) when stdout is a
//! terminal; otherwise, or with --quiet, a plain line every tenth of the way.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};

use fleet::{FleetObserver, FleetStatus};
use records::summary::{Capacity, FaultEvent};

/// Steps of the bar per unit of work (simulated seconds, cases).
const STEPS_PER_UNIT: f64 = 10.0;

pub struct Progress {
    label: String,
    total: f64,
    unit: &'static str,
    bar: Option<ProgressBar>,
    started: Instant,
    /// Plain lines: the next tenth to report.
    next_tenth: u32,
}

impl Progress {
    /// Progress over `total` `unit`s (e.g. 160 "s" simulated, 16 "cases").
    pub fn new(label: &str, total: f64, unit: &'static str, quiet: bool) -> Progress {
        let bar = (!quiet && std::io::stdout().is_terminal()).then(|| {
            let bar = ProgressBar::new((total.max(0.0) * STEPS_PER_UNIT) as u64);
            let template = "{prefix} [{elapsed_precise}] {wide_bar} {percent:>3}% eta {eta}  {msg}";
            if let Ok(style) = ProgressStyle::with_template(template) {
                bar.set_style(style);
            }
            bar.set_prefix(label.to_string());
            bar.enable_steady_tick(Duration::from_millis(200));
            bar
        });
        Progress {
            label: label.to_string(),
            total: total.max(1e-9),
            unit,
            bar,
            started: Instant::now(),
            next_tenth: 1,
        }
    }

    /// `done` units so far, with a live line.
    pub fn set(&mut self, done: f64, line: &str) {
        match &self.bar {
            Some(bar) => {
                bar.set_position((done * STEPS_PER_UNIT) as u64);
                bar.set_message(line.to_string());
            }
            None => {
                // Quick work needs no progress lines.
                if self.started.elapsed() < Duration::from_secs(1) {
                    return;
                }
                let tenth = (done / self.total * 10.0).floor() as u32;
                if tenth >= self.next_tenth {
                    self.next_tenth = tenth + 1;
                    eprintln!(
                        "[{}] {:.0} % ({done:.1}/{:.1} {}) after {:.1} s: {line}",
                        self.label,
                        (done / self.total * 100.0).min(100.0),
                        self.total,
                        self.unit,
                        self.started.elapsed().as_secs_f64()
                    );
                }
            }
        }
    }

    /// A line above the bar (or on its own without one).
    pub fn println(&self, line: &str) {
        match &self.bar {
            Some(bar) => bar.println(line),
            None => eprintln!("[{}] {line}", self.label),
        }
    }

    /// Something that prints lines above the bar from any thread (plain stdout without one).
    pub fn printer(&self) -> Box<dyn Fn(&str) + Send> {
        match &self.bar {
            Some(bar) => {
                let bar = bar.clone();
                Box::new(move |line| bar.println(line))
            }
            None => Box::new(|line| println!("{line}")),
        }
    }

    pub fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.finish();
    }
}

/// The live line of a fleet.
pub fn status_line(status: &FleetStatus) -> String {
    let lateness = status.worst_lateness_ms.map_or(String::new(), |ms| {
        format!(", latest state {ms:.2} ms past its deadline")
    });
    format!(
        "t = {:.1} s, links up {}/{}, agents up {}/{}{lateness}, failures {}",
        status.sim_t_s,
        status.links_up,
        status.links_total,
        status.agents_up,
        status.agent_count,
        status.failures
    )
}

impl FleetObserver for Progress {
    fn progress(&mut self, status: &FleetStatus) {
        let line = status_line(status);
        self.set(status.sim_t_s, &line);
    }

    fn fault(&mut self, event: &FaultEvent) {
        self.println(&format!(
            "agent {}: {}: {}",
            event.agent,
            event.kind.key(),
            event.detail
        ));
    }

    fn capacity(&mut self, capacity: &Capacity) {
        if capacity.over_capacity {
            self.println(&capacity.describe());
        }
    }
}
