//! The run's timing report: every agent process's histograms merged, with CPU and memory.

use std::path::Path;

use runtime::procfs;
use runtime::timing::LoopTimings;
use scenario::Scenario;

use records::summary::{
    AgentTiming, HostTiming, LoopFigures, ProbeFigures, TimingReport, COORDINATOR_HOST,
};
use records::timing_path;
use records::writer::write_hgrm;
use records::writer::OutputError;

use launch::RunOptions;

/// utime + stime of each process, in seconds.
pub(super) fn cpu_times(pids: &[(usize, u32)]) -> Vec<(usize, Option<f64>)> {
    pids.iter()
        .map(|&(id, pid)| (id, procfs::cpu_seconds(procfs::Pid::Of(pid))))
        .collect()
}

/// Peak resident memory (VmHWM) of each process, in KiB.
pub(super) fn peak_rss_kib(pids: &[(usize, u32)]) -> Vec<(usize, Option<u64>)> {
    pids.iter()
        .map(|&(id, pid)| (id, procfs::status_kib(procfs::Pid::Of(pid), "VmHWM")))
        .collect()
}

#[allow(clippy::too_many_arguments)]
pub(super) fn timing_report(
    scenario: &Scenario,
    options: &RunOptions,
    timing_dir: &Path,
    incarnations: &[u32],
    wall_s: f64,
    interrupted: bool,
    cpu_before: &[(usize, Option<f64>)],
    cpu_after: &[(usize, Option<f64>)],
    memory: &[(usize, Option<u64>)],
) -> (TimingReport, Result<(), OutputError>) {
    // The `.hgrm` files are written here; a failure is reported once the summary is safe.
    let mut hgrm_written = Ok(());
    let mut fleet = LoopTimings::new();
    let mut hosts = HostsTimings::new(options, scenario.agent_count());
    let mut agents = Vec::new();
    let mut missing = Vec::new();
    for agent_id in 1..=scenario.agent_count() {
        let last_incarnation = incarnations.get(agent_id - 1).copied().unwrap_or(0);
        let Some(timings) = agent_timings(timing_dir, agent_id, last_incarnation) else {
            missing.push(agent_id);
            continue;
        };
        fleet.merge(&timings);
        hosts.merge(agent_id, &timings);
        for (figure, histogram) in timings.figures() {
            let path = records::histogram_path(timing_dir, agent_id, figure.key());
            if let Err(source) = write_hgrm(&path, histogram) {
                hgrm_written = hgrm_written.and(Err(OutputError::Io { path, source }));
            }
        }
        // A restarted agent's process is new: its whole CPU time counts.
        let before = if last_incarnation == 0 {
            cpu_before
                .iter()
                .find(|b| b.0 == agent_id)
                .and_then(|b| b.1)
        } else {
            Some(0.0)
        };
        let after = cpu_after.iter().find(|a| a.0 == agent_id).and_then(|a| a.1);
        let cpu = before.zip(after).map(|(b, a)| a - b);
        agents.push(AgentTiming {
            id: agent_id,
            figures: LoopFigures::of(&timings),
            processes: last_incarnation + 1,
            cpu_s: cpu,
            cpu_percent: cpu.map(|c| 100.0 * c / wall_s.max(1e-9)),
            peak_rss_kib: memory.iter().find(|m| m.0 == agent_id).and_then(|m| m.1),
        });
    }
    for (figure, histogram) in fleet.figures() {
        let path = timing_dir.join(format!("fleet-{}.hgrm", figure.key()));
        if let Err(source) = write_hgrm(&path, histogram) {
            hgrm_written = hgrm_written.and(Err(OutputError::Io { path, source }));
        }
    }
    let report = TimingReport {
        mode: options.mode.into(),
        time_scale: options.time_scale,
        fleet_name: options.fleet.to_string(),
        interrupted,
        wall_s,
        cores: options.cores.clone(),
        realtime_priority: options.realtime.fifo_priority,
        memory_locked: options.realtime.lock_memory,
        cpu_dma_latency_held: options.realtime.hold_cpu_dma_latency,
        stagger_phases: options.phase_groups > 1,
        phase_groups: options.phase_groups,
        agents_without_timing: missing,
        fleet: LoopFigures::of(&fleet),
        agents,
        rejected_states_at_coordinator: 0,
        latest_state_past_deadline_ns: None,
        missing_record_rows: 0,
        record_rows_from_hosts: 0,
        agents_down_at_end: Vec::new(),
        phase_placement: None,
        hosts: hosts.report(timing_dir, scenario, options),
        capacity: None,
    };
    (report, hgrm_written)
}

/// Every process agent `agent_id` had (`0..=last_incarnation`), its figures merged: a killed
/// process wrote no timing file, and its interval log has what it measured up to its last
/// full interval. `None` when no process left either.
fn agent_timings(timing_dir: &Path, agent_id: usize, last_incarnation: u32) -> Option<LoopTimings> {
    let mut timings = LoopTimings::new();
    let mut found = 0;
    for incarnation in 0..=last_incarnation {
        let path = timing_path(timing_dir, agent_id, incarnation, "timing");
        if let Ok(part) = LoopTimings::read_from(&path) {
            timings.merge(&part);
            found += 1;
            continue;
        }
        let log = timing_path(timing_dir, agent_id, incarnation, "hlog");
        if let Ok(bytes) = std::fs::read(&log) {
            let part = runtime::timing::parse_interval_log(&bytes);
            if part.intervals > 0 {
                timings.merge(&part.timings);
                found += 1;
            }
        }
    }
    (found > 0).then_some(timings)
}

/// A fleet across hosts: each host's agents' figures, merged as the agents' files are read.
struct HostsTimings {
    /// Per host, the coordinator's own first: its name, its agents, their figures so far.
    hosts: Vec<(String, Vec<usize>, LoopTimings)>,
}

impl HostsTimings {
    /// No host but the coordinator's without `--hosts`: nothing to report.
    fn new(options: &RunOptions, agent_count: usize) -> Self {
        let Some(plan) = &options.hosts else {
            return Self { hosts: Vec::new() };
        };
        let here: Vec<usize> = (1..=agent_count)
            .filter(|id| !plan.hosts.iter().any(|h| h.agents.contains(id)))
            .collect();
        let mut hosts = Vec::new();
        if !here.is_empty() {
            hosts.push((COORDINATOR_HOST.to_string(), here, LoopTimings::new()));
        }
        for host in &plan.hosts {
            hosts.push((host.name.clone(), host.agents.clone(), LoopTimings::new()));
        }
        Self { hosts }
    }

    fn merge(&mut self, agent_id: usize, timings: &LoopTimings) {
        if let Some(host) = self.hosts.iter_mut().find(|h| h.1.contains(&agent_id)) {
            host.2.merge(timings);
        }
    }

    /// Each host's entry, with the probe its host sent home (none for the coordinator's host:
    /// a soak puts its own probe there).
    fn report(
        self,
        timing_dir: &Path,
        scenario: &Scenario,
        options: &RunOptions,
    ) -> Vec<HostTiming> {
        let period_ns = runtime::schedule::wall_period_ns(scenario.dt_s(), options.time_scale);
        self.hosts
            .into_iter()
            .map(|(host, agents, timings)| {
                let probe =
                    runtime::probe::read_lateness(&records::host_probe_path(timing_dir, &host))
                        .ok()
                        .map(|lateness| ProbeFigures::of(&lateness, period_ns));
                HostTiming {
                    host,
                    agents,
                    figures: LoopFigures::of(&timings),
                    probe,
                }
            })
            .collect()
    }
}
