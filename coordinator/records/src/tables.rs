//! A run's timing as people read it: the timing table and the fell-behind warning.

use runtime::timing::Figure;
use scenario::Scenario;

use crate::summary::{
    HostTiming, LoopFigures, RunModeName, TimingReport, DEFAULT_MAX_OVERRUN_RATE,
};

/// The timing report of a run as a table, in microseconds.
pub fn timing_table(timing: &TimingReport) -> String {
    let mut out = String::new();
    let us =
        |ns: Option<u64>| ns.map_or("-".to_string(), |ns| format!("{:.1}", ns as f64 / 1000.0));
    let mode = match timing.mode {
        RunModeName::Lockstep => "lockstep",
        RunModeName::Realtime => "realtime",
    };
    if let Some(placement) = &timing.phase_placement {
        out.push_str(&format!("\n{}", placement.describe()));
    }
    out.push_str(&format!(
        "\ntiming ({mode} mode), microseconds: p50 / p99 / p99.9 / max\n{:<8}",
        "agent"
    ));
    // The cross-host figure only for a fleet across hosts.
    let shown: Vec<Figure> = Figure::ALL
        .into_iter()
        .filter(|&f| f != Figure::CrossHostOneHopLatency || timing.fleet.figure(f).count > 0)
        .collect();
    for &figure in &shown {
        out.push_str(&format!(" {:>30}", figure.key().trim_end_matches("_ns")));
    }
    out.push_str(&format!(
        " {:>9} {:>10} {:>7} {:>9}\n",
        "overruns", "caught up", "cpu %", "rss KiB"
    ));
    let mut rows: Vec<(String, &LoopFigures, Option<f64>, Option<u64>)> = timing
        .agents
        .iter()
        .map(|a| (a.id.to_string(), &a.figures, a.cpu_percent, a.peak_rss_kib))
        .collect();
    rows.push(("fleet".to_string(), &timing.fleet, None, None));
    for (name, figures, cpu_percent, peak_rss_kib) in rows {
        out.push_str(&format!("{name:<8}"));
        for &figure in &shown {
            let p = figures.figure(figure);
            let cell = format!("{}/{}/{}/{}", us(p.p50), us(p.p99), us(p.p99_9), us(p.max));
            out.push_str(&format!(" {cell:>30}"));
        }
        let cpu = cpu_percent.map_or("-".to_string(), |c| format!("{c:.1}"));
        let rss = peak_rss_kib.map_or("-".to_string(), |r| r.to_string());
        out.push_str(&format!(
            " {:>9} {:>10} {:>7} {:>9}\n",
            figures.deadline_overruns, figures.caught_up_ticks, cpu, rss
        ));
    }
    for host in &timing.hosts {
        out.push_str(&host_line(host));
        out.push('\n');
    }
    if let Some(capacity) = &timing.capacity {
        out.push_str(&capacity.describe());
        out.push('\n');
    }
    if let Some(ns) = timing.latest_state_past_deadline_ns {
        out.push_str(&format!(
            "latest state {:.2} ms past its deadline (as the coordinator saw the states: every \
             millisecond, or every tick of a fleet slower than 1 kHz)\n",
            ns as f64 / 1e6
        ));
    }
    out
}

/// One host of a fleet across hosts in a line: its agents' ticks, overruns and lateness, with
/// the host probe's beside them where one ran there.
pub fn host_line(host: &HostTiming) -> String {
    let rate = |rate: Option<f64>| rate.map_or("-".to_string(), |r| format!("{r:.5}"));
    let us =
        |ns: Option<u64>| ns.map_or("-".to_string(), |ns| format!("{:.1} us", ns as f64 / 1e3));
    let probe = match &host.probe {
        Some(probe) => format!(
            "host probe overruns {} of {} (rate {}), lateness p99 {}",
            probe.overruns,
            probe.wake_ups,
            rate(probe.overrun_rate()),
            us(probe.lateness_ns.p99)
        ),
        None => "no host probe".to_string(),
    };
    format!(
        "host `{}` (agents {}): overruns {} of {} ticks (rate {}), lateness p99 {} | {probe}",
        host.host,
        control::design::agent_ranges(&host.agents),
        host.figures.deadline_overruns,
        host.figures.ticks,
        rate(host.overrun_rate()),
        us(host.figures.wake_lateness_ns.p99),
    )
}

/// A warning when a realtime run did not keep its clock: more of its ticks overran their
/// deadline than a soak allows by default. The run's figures are still right for the fleet that
/// flew, but that fleet ran late, so its results are not those of the scenario's timing.
pub fn fell_behind_warning(timing: &TimingReport, scenario: &Scenario) -> Option<String> {
    if timing.mode != RunModeName::Realtime {
        return None;
    }
    let overrun_rate = timing.overrun_rate()?;
    if overrun_rate <= DEFAULT_MAX_OVERRUN_RATE {
        return None;
    }
    let time_scale = timing.time_scale;
    let period_us = runtime::schedule::wall_period_ns(scenario.dt_s(), time_scale) as f64 / 1e3;
    let loop_rate_hz = scenario.loop_rate_hz;
    let worst_ms = timing.fleet.wake_lateness_ns.max.unwrap_or(0) as f64 / 1e6;
    let advice = if time_scale > 1.0 {
        "a smaller --time-scale (or loop_rate_hz) gives each tick more time"
    } else {
        "a lower loop_rate_hz, more --cores or --rt give each tick more room"
    };
    Some(format!(
        "warning: the fleet did not keep its clock: {:.1} % of ticks overran their deadline \
         (worst wake-up {worst_ms:.1} ms late) at a wall period of {period_us:.0} us \
         ({loop_rate_hz} Hz x time scale {time_scale}); the results are those of a fleet running \
         late; {advice}.",
        overrun_rate * 100.0
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn timing(mode: RunModeName, overruns: u64) -> TimingReport {
        TimingReport {
            mode,
            time_scale: 10.0,
            fleet_name: "test".to_string(),
            interrupted: false,
            wall_s: 16.0,
            cores: Vec::new(),
            realtime_priority: None,
            memory_locked: false,
            cpu_dma_latency_held: false,
            stagger_phases: false,
            phase_groups: 1,
            agents_without_timing: Vec::new(),
            fleet: LoopFigures {
                ticks: 1000,
                deadline_overruns: overruns,
                wake_lateness_ns: crate::summary::Percentiles {
                    count: 1000,
                    max: Some(2_500_000),
                    ..Default::default()
                },
                ..Default::default()
            },
            agents: Vec::new(),
            rejected_states_at_coordinator: 0,
            latest_state_past_deadline_ns: None,
            missing_record_rows: 0,
            record_rows_from_hosts: 0,
            agents_down_at_end: Vec::new(),
            phase_placement: None,
            hosts: Vec::new(),
            capacity: None,
        }
    }

    #[test]
    fn a_realtime_run_that_overran_more_than_a_soak_allows_is_warned_about() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../scenarios/paper-case2-cooperative.toml");
        let scenario = Scenario::load(&path).expect("shipped scenario");
        let fell_behind_warning = |timing: &TimingReport| fell_behind_warning(timing, &scenario);
        let warning = fell_behind_warning(&timing(RunModeName::Realtime, 490)).expect("warned");
        assert!(warning.contains("49.0 % of ticks"), "{warning}");
        assert!(warning.contains("100 us"), "{warning}");
        assert!(warning.contains("2.5 ms late"), "{warning}");
        assert!(warning.contains("1000 Hz x time scale 10"), "{warning}");
        assert_eq!(
            fell_behind_warning(&timing(RunModeName::Realtime, 10)),
            None
        );
        // Lockstep has no deadlines to keep.
        assert_eq!(
            fell_behind_warning(&timing(RunModeName::Lockstep, 490)),
            None
        );
    }
}
