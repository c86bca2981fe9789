//! A finished soak's verdict: pass, host-limited, or fail. The fleet is judged against the
//! host probe beside it (threads with its period, priority and cores that do nothing else), so
//! that a limit the host itself could not keep for a bare thread is the host's, not the
//! runtime's.

use records::soak_report::{IntervalLine, SoakVerdict, Thresholds};
use records::summary::{Capacity, HostTiming};

/// What the verdict is drawn from: the soak's figures, with the probe's beside them.
#[derive(Debug, Clone)]
pub struct SoakFigures<'a> {
    pub thresholds: &'a Thresholds,
    pub interrupted: bool,
    /// The fleet's interval lines (each with its probe's figures, when the probe ran).
    pub intervals: &'a [IntervalLine],
    /// The whole run's lateness p99, which judges a soak shorter than one interval.
    pub whole_run_lateness_p99_ns: u64,
    pub ticks: u64,
    pub deadline_overruns: u64,
    pub overrun_rate: f64,
    /// None without the probe.
    pub probe_overrun_rate: Option<f64>,
    pub period_ns: u64,
    pub rss_growth_kib: f64,
    pub rss_growth_process: Option<&'a str>,
    /// Agents (1-based) down at the end.
    pub agents_down_at_end: &'a [usize],
    /// A fleet across hosts: each host's agents with the probe beside them there (the
    /// coordinator's own host with this soak's probe). Empty on one host.
    pub hosts: &'a [HostTiming],
    /// Whether the fleet fitted its cores, measured in its first second of flight.
    pub capacity: Option<Capacity>,
}

/// The verdict and the reasons for it, each in words.
#[derive(Debug, Clone, PartialEq)]
pub struct Judgement {
    pub verdict: SoakVerdict,
    /// Limits the runtime broke.
    pub failures: Vec<String>,
    /// Absolute limits missed where the host probe missed them too.
    pub host_limits: Vec<String>,
}

/// Judge a finished soak.
pub fn judge(figures: &SoakFigures) -> Judgement {
    let mut failures = Vec::new();
    let mut host_limits = Vec::new();
    if figures.interrupted {
        failures.push("interrupted before the end".to_string());
    }
    judge_lateness(figures, &mut failures, &mut host_limits);
    failures.extend(probe_comparison_failures(
        figures.intervals,
        figures.thresholds,
        figures.period_ns as f64 / 1e3,
    ));
    judge_overruns(figures, &mut failures, &mut host_limits);
    let thresholds = figures.thresholds;
    if figures.rss_growth_kib > thresholds.max_rss_growth_kib {
        failures.push(format!(
            "resident memory of {} grew {:.0} KiB (limit {:.0} KiB)",
            figures.rss_growth_process.unwrap_or("a process"),
            figures.rss_growth_kib,
            thresholds.max_rss_growth_kib
        ));
    }
    if !figures.agents_down_at_end.is_empty() {
        let zero_based: Vec<usize> = figures.agents_down_at_end.iter().map(|a| a - 1).collect();
        failures.push(format!(
            "agent(s) {} down at the end",
            control::design::agent_list(&zero_based)
        ));
    }
    judge_capacity(figures, &mut failures, &mut host_limits);
    let verdict = if !failures.is_empty() {
        SoakVerdict::Fail
    } else if !host_limits.is_empty() {
        SoakVerdict::HostLimited
    } else {
        SoakVerdict::Pass
    };
    Judgement {
        verdict,
        failures,
        host_limits,
    }
}

/// A soak that broke a limit while its fleet needed more than its cores gave says so: the
/// fleet's own size when it needs more than all of its cores (a failure: fewer agents, a lower
/// rate or more cores), the host's when only the host's share of them left too little.
fn judge_capacity(
    figures: &SoakFigures,
    failures: &mut Vec<String>,
    host_limits: &mut Vec<String>,
) {
    let Some(capacity) = figures.capacity.filter(|c| c.over_capacity) else {
        return;
    };
    if failures.is_empty() && host_limits.is_empty() {
        return;
    }
    if capacity.needed_cores > capacity.cores as f64 {
        failures.push(capacity.describe());
    } else {
        host_limits.push(capacity.describe());
    }
}

/// The probe p99 above which an interval is the host's stall: the limit over
/// `max_lateness_vs_probe`, where a fleet as late as the probe comparison allows would break
/// the absolute limit by the host's doing (a 50 ms stall with the probe at 49.6 ms and the
/// fleet at 57.7 ms failed the suite's soak when only a probe over the limit itself counted).
pub fn host_stall_p99_ns(thresholds: &Thresholds) -> u64 {
    (thresholds.max_lateness_p99_ns as f64 / thresholds.max_lateness_vs_probe.max(1.0)) as u64
}

/// The worst lateness p99 of the `counted` intervals; a soak shorter than one interval has no
/// interval line, and the whole run's p99 stands for it.
pub fn worst_interval_p99_ns(
    intervals: &[IntervalLine],
    whole_run_p99_ns: u64,
    counted: fn(&IntervalLine) -> bool,
) -> u64 {
    if intervals.iter().any(|l| l.ticks > 0) {
        let lines = intervals.iter().filter(|l| counted(l));
        lines.map(|l| l.lateness_p99_ns).max().unwrap_or(0)
    } else {
        whole_run_p99_ns
    }
}

/// The absolute lateness limit judges the intervals in which the host kept it for a bare
/// thread; one broken only in the host's stalls is the host's limit.
fn judge_lateness(
    figures: &SoakFigures,
    failures: &mut Vec<String>,
    host_limits: &mut Vec<String>,
) {
    let limit_ns = figures.thresholds.max_lateness_p99_ns;
    let has_intervals = figures.intervals.iter().any(|l| l.ticks > 0);
    let worst_p99_ns = |counted: fn(&IntervalLine) -> bool| {
        worst_interval_p99_ns(
            figures.intervals,
            figures.whole_run_lateness_p99_ns,
            counted,
        )
    };
    let judged_ns = worst_p99_ns(|l| !l.host_stall);
    let in_stalls_ns = worst_p99_ns(|l| l.host_stall);
    let probe_ran = figures.probe_overrun_rate.is_some();
    if judged_ns > limit_ns {
        failures.push(format!(
            "wake-up lateness p99 reached {:.1} us in an interval (limit {:.1} us){}",
            us(judged_ns),
            us(limit_ns),
            if probe_ran {
                ", where the host probe stayed within the limit"
            } else {
                ""
            }
        ));
    }
    if has_intervals && in_stalls_ns > limit_ns {
        let stalls = figures.intervals.iter().filter(|l| l.host_stall);
        let probe_ns = stalls.filter_map(|l| l.probe_lateness_p99_ns).max();
        host_limits.push(format!(
            "wake-up lateness p99 reached {:.1} us (limit {:.1} us) only in intervals where the \
             host probe itself woke {:.1} us late (p99)",
            us(in_stalls_ns),
            us(limit_ns),
            us(probe_ns.unwrap_or(0)),
        ));
    }
}

/// The absolute overrun limit, with the probe's rate beside it: the host explains overruns up
/// to `max_overrun_vs_probe` times its own rate, so a fleet within that of the probe that
/// misses the limit is host-limited, whether the probe itself crossed the limit or stopped just
/// short of it (a host overrunning 4.6 % beside a limit of 5 % is a host at the limit). A fleet
/// across hosts is judged host by host, each host's agents against the probe on that host.
fn judge_overruns(
    figures: &SoakFigures,
    failures: &mut Vec<String>,
    host_limits: &mut Vec<String>,
) {
    if figures.hosts.is_empty() {
        let fleet = OverrunFigures {
            subject: String::new(),
            overruns: figures.deadline_overruns,
            ticks: figures.ticks,
            rate: figures.overrun_rate,
            probe_rate: figures.probe_overrun_rate,
        };
        fleet.judge(figures.thresholds, failures, host_limits);
        return;
    }
    for host in figures.hosts {
        let on_host = OverrunFigures {
            subject: format!(
                "host `{}` (agents {}): ",
                host.host,
                control::design::agent_ranges(&host.agents)
            ),
            overruns: host.figures.deadline_overruns,
            ticks: host.figures.ticks,
            rate: host.overrun_rate().unwrap_or(0.0),
            probe_rate: host.probe.and_then(|p| p.overrun_rate()),
        };
        on_host.judge(figures.thresholds, failures, host_limits);
    }
}

/// The overruns of some agents (the fleet's, or one host's) and of the probe beside them.
struct OverrunFigures {
    /// Whose they are, as the verdict's lines begin (empty: the fleet's).
    subject: String,
    overruns: u64,
    ticks: u64,
    rate: f64,
    /// None without a probe beside them.
    probe_rate: Option<f64>,
}

impl OverrunFigures {
    fn judge(
        &self,
        thresholds: &Thresholds,
        failures: &mut Vec<String>,
        host_limits: &mut Vec<String>,
    ) {
        let rate = self.rate;
        if rate <= thresholds.max_overrun_rate {
            return;
        }
        let stated = format!(
            "{}{} deadline overruns in {} ticks: rate {rate:.5} (limit {})",
            self.subject, self.overruns, self.ticks, thresholds.max_overrun_rate
        );
        let Some(probe) = self.probe_rate else {
            failures.push(stated);
            return;
        };
        let ratio = thresholds.max_overrun_vs_probe;
        if rate <= ratio * probe {
            host_limits.push(format!(
                "{stated}; the host probe beside it overran at rate {probe:.5}, and the fleet \
                 stayed within {ratio} x that"
            ));
        } else {
            failures.push(format!(
                "{stated}; the host probe beside it: rate {probe:.5}, and the fleet overran more \
                 than {ratio} x that"
            ));
        }
    }
}

/// Each interval's agents against the probe thread on their own core: a stall of one core
/// weighs the same in both, and an agent late where its core's probe was not is the fleet's
/// fault.
fn probe_comparison_failures(
    lines: &[IntervalLine],
    thresholds: &Thresholds,
    period_us: f64,
) -> Vec<String> {
    let mut failures = Vec::new();
    for line in lines {
        for core in &line.cores {
            let (Some(agent), Some(probe_p99_ns)) = (&core.worst_agent, core.probe_lateness_p99_ns)
            else {
                continue;
            };
            let probe_p99_us = us(probe_p99_ns);
            let allowed_us = thresholds.max_lateness_vs_probe * probe_p99_us + period_us;
            if us(core.lateness_p99_ns) > allowed_us {
                let on_core = core
                    .core
                    .map(|c| format!(" on core {c}"))
                    .unwrap_or_default();
                failures.push(format!(
                    "interval ending at {:.1} s: {agent}{on_core} woke {:.1} us late (p99), more \
                     than {} x the host probe's {probe_p99_us:.1} us there + one period \
                     ({period_us:.0} us): the fleet fell behind where the host did not",
                    line.t_s,
                    us(core.lateness_p99_ns),
                    thresholds.max_lateness_vs_probe,
                ));
            }
        }
    }
    failures
}

/// Nanoseconds (the files' unit) as microseconds (the messages' unit).
fn us(ns: u64) -> f64 {
    ns as f64 / 1e3
}

#[cfg(test)]
mod tests {
    use super::*;
    use records::soak_report::CoreInterval;

    fn figures<'a>(thresholds: &'a Thresholds, intervals: &'a [IntervalLine]) -> SoakFigures<'a> {
        SoakFigures {
            thresholds,
            interrupted: false,
            intervals,
            whole_run_lateness_p99_ns: 0,
            ticks: 100_000,
            deadline_overruns: 0,
            overrun_rate: 0.0,
            probe_overrun_rate: Some(0.0),
            period_ns: 1_000_000,
            rss_growth_kib: 0.0,
            rss_growth_process: None,
            agents_down_at_end: &[],
            hosts: &[],
            capacity: None,
        }
    }

    fn overrunning(rate: f64, probe: f64, thresholds: &Thresholds) -> Judgement {
        let mut soak = figures(thresholds, &[]);
        soak.overrun_rate = rate;
        soak.deadline_overruns = (rate * soak.ticks as f64) as u64;
        soak.probe_overrun_rate = Some(probe);
        judge(&soak)
    }

    #[test]
    fn overruns_the_probe_shares_are_the_hosts_and_more_than_it_are_the_runtimes() {
        let thresholds = Thresholds {
            max_overrun_rate: 0.05,
            ..Thresholds::default()
        };
        // The suite's soak on a stalling host: the fleet at 1.04 times its probe.
        let host = overrunning(0.11667, 0.11256, &thresholds);
        assert_eq!(host.verdict, SoakVerdict::HostLimited, "{host:?}");
        assert!(host.failures.is_empty());
        // The same host, a fleet overrunning twice as often as the probe.
        let runtime = overrunning(0.23, 0.11256, &thresholds);
        assert_eq!(runtime.verdict, SoakVerdict::Fail, "{runtime:?}");
        // The probe stopped just short of the limit (the suite's soak in a stalling hour: the
        // fleet 0.05109, the probe 0.04598): the host's, as the fleet stayed within 1.5 x it.
        let edge = overrunning(0.05109, 0.04598, &thresholds);
        assert_eq!(edge.verdict, SoakVerdict::HostLimited, "{edge:?}");
        // A probe well inside the limit: the fleet's miss is its own.
        let own = overrunning(0.06, 0.02, &thresholds);
        assert_eq!(own.verdict, SoakVerdict::Fail, "{own:?}");
        assert_eq!(
            overrunning(0.04, 0.0, &thresholds).verdict,
            SoakVerdict::Pass
        );
    }

    #[test]
    fn across_hosts_each_hosts_agents_are_judged_against_the_probe_on_that_host() {
        use records::summary::{HostTiming, LoopFigures, ProbeFigures, COORDINATOR_HOST};
        let thresholds = Thresholds {
            max_overrun_rate: 0.05,
            ..Thresholds::default()
        };
        let host = |name: &str, agents: Vec<usize>, overruns: u64, probe_overruns: Option<u64>| {
            HostTiming {
                host: name.to_string(),
                agents,
                figures: LoopFigures {
                    ticks: 100_000,
                    deadline_overruns: overruns,
                    ..LoopFigures::default()
                },
                probe: probe_overruns.map(|overruns| ProbeFigures {
                    wake_ups: 100_000,
                    overruns,
                    ..ProbeFigures::default()
                }),
            }
        };
        let judged = |hosts: &[HostTiming]| {
            let mut soak = figures(&thresholds, &[]);
            // The whole fleet's rate, which on one host would be judged alone.
            soak.overrun_rate = 0.2;
            soak.probe_overrun_rate = Some(0.0);
            soak.hosts = hosts;
            judge(&soak)
        };
        // Host b stalled (its probe overran as often as its agents); the coordinator's host
        // kept its clock: host-limited, whatever the fleet's rate against this host's probe.
        let stalled_b = [
            host(COORDINATOR_HOST, vec![1, 2, 3], 10, Some(0)),
            host("b", vec![4, 5], 30_000, Some(28_000)),
        ];
        let verdict = judged(&stalled_b);
        assert_eq!(verdict.verdict, SoakVerdict::HostLimited, "{verdict:?}");
        assert!(
            verdict.host_limits[0].starts_with("host `b` (agents 4-5): 30000 deadline overruns"),
            "{verdict:?}"
        );
        // Host b's agents overran where its probe did not: the runtime's, named by host.
        let behind_b = [
            host(COORDINATOR_HOST, vec![1, 2, 3], 10, Some(0)),
            host("b", vec![4, 5], 30_000, Some(100)),
        ];
        let verdict = judged(&behind_b);
        assert_eq!(verdict.verdict, SoakVerdict::Fail, "{verdict:?}");
        assert!(verdict.failures[0].starts_with("host `b`"), "{verdict:?}");
        // A host whose probe did not come home is held to the absolute limit.
        let verdict = judged(&[host("b", vec![4, 5], 30_000, None)]);
        assert_eq!(verdict.verdict, SoakVerdict::Fail, "{verdict:?}");
        assert_eq!(
            judged(&[host("b", vec![4, 5], 30, None)]).verdict,
            SoakVerdict::Pass
        );
    }

    #[test]
    fn a_soak_that_broke_a_limit_over_capacity_says_whose_the_shortfall_was() {
        let thresholds = Thresholds {
            max_overrun_rate: 0.05,
            ..Thresholds::default()
        };
        let over = |needed_cores: f64, host_share_cores: f64| Capacity {
            agents: 64,
            rate_hz: 1000.0,
            window_s: 0.8,
            cpu_per_tick_us: needed_cores / 64e3 * 1e6,
            needed_cores,
            cores: 2,
            host_share_cores,
            over_capacity: needed_cores > 2.0 - host_share_cores,
        };
        let judged = |rate: f64, probe: f64, capacity: Capacity| {
            let mut soak = figures(&thresholds, &[]);
            soak.overrun_rate = rate;
            soak.probe_overrun_rate = Some(probe);
            soak.capacity = Some(capacity);
            judge(&soak)
        };
        // More than both cores: the fleet's size, a failure, said with the figures.
        let too_big = judged(0.2, 0.01, over(2.4, 0.1));
        assert_eq!(too_big.verdict, SoakVerdict::Fail);
        assert!(
            too_big
                .failures
                .iter()
                .any(|f| f.starts_with("OVER CAPACITY: the fleet needs 2.40 cores")),
            "{too_big:?}"
        );
        // Within the cores but not beside the host's share, with the probe as late: the host's.
        let crowded = judged(0.2, 0.18, over(1.8, 0.5));
        assert_eq!(crowded.verdict, SoakVerdict::HostLimited, "{crowded:?}");
        assert_eq!(crowded.host_limits.len(), 2, "{crowded:?}");
        // A soak that kept every limit passes whatever the measure said.
        assert_eq!(judged(0.01, 0.0, over(2.4, 0.1)).verdict, SoakVerdict::Pass);
    }

    #[test]
    fn without_the_probe_every_absolute_limit_is_the_runtimes() {
        let thresholds = Thresholds::default();
        let mut soak = figures(&thresholds, &[]);
        soak.overrun_rate = 0.5;
        soak.probe_overrun_rate = None;
        assert_eq!(judge(&soak).verdict, SoakVerdict::Fail);
    }

    #[test]
    fn lateness_over_the_limit_only_in_the_hosts_stalls_is_host_limited() {
        let thresholds = Thresholds::default();
        let interval = |t_s: f64, p99_ns: u64, probe_ns: u64, host_stall: bool| IntervalLine {
            t_s,
            ticks: 10_000,
            lateness_p99_ns: p99_ns,
            probe_lateness_p99_ns: Some(probe_ns),
            host_stall,
            cores: vec![CoreInterval {
                core: Some(0),
                lateness_p99_ns: p99_ns,
                worst_agent: Some("agent-1".to_string()),
                probe_lateness_p99_ns: Some(probe_ns),
                probe_lateness_max_ns: None,
            }],
            ..IntervalLine::default()
        };
        let stalled = [
            interval(10.0, 50_000, 40_000, false),
            interval(20.0, 9_000_000, 8_000_000, true),
        ];
        let judged = judge(&figures(&thresholds, &stalled));
        assert_eq!(judged.verdict, SoakVerdict::HostLimited, "{judged:?}");
        // Late where the probe on its core was not: the fleet's own.
        let behind = [interval(10.0, 9_000_000, 40_000, false)];
        let judged = judge(&figures(&thresholds, &behind));
        assert_eq!(judged.verdict, SoakVerdict::Fail, "{judged:?}");
        assert_eq!(judged.failures.len(), 2, "{judged:?}");
    }

    #[test]
    fn the_runtimes_own_conditions_fail_whatever_the_host_did() {
        let thresholds = Thresholds::default();
        let mut soak = figures(&thresholds, &[]);
        soak.agents_down_at_end = &[3];
        assert_eq!(judge(&soak).verdict, SoakVerdict::Fail);
        let mut soak = figures(&thresholds, &[]);
        soak.rss_growth_kib = 4096.0;
        assert_eq!(judge(&soak).verdict, SoakVerdict::Fail);
        let mut soak = figures(&thresholds, &[]);
        soak.interrupted = true;
        assert_eq!(judge(&soak).verdict, SoakVerdict::Fail);
    }

    #[test]
    fn an_agent_is_judged_against_the_probe_on_its_own_core() {
        let core = |core, agent: &str, agent_us: u64, probe_us: u64| CoreInterval {
            core: Some(core),
            lateness_p99_ns: agent_us * 1000,
            worst_agent: Some(agent.to_string()),
            probe_lateness_p99_ns: Some(probe_us * 1000),
            probe_lateness_max_ns: Some(probe_us * 1000),
        };
        // Core 0 stalled for its agent and its probe alike (the CI run where the probes merged
        // over both cores read 98 us): not the fleet's fault.
        let stalled_core = IntervalLine {
            t_s: 30.5,
            cores: vec![core(0, "agent-5", 4407, 4100), core(1, "agent-4", 60, 55)],
            ..IntervalLine::default()
        };
        let thresholds = Thresholds::default();
        assert!(probe_comparison_failures(&[stalled_core], &thresholds, 1000.0).is_empty());
        // The same lateness on the core whose probe kept its deadlines is the fleet's.
        let late_alone = IntervalLine {
            t_s: 40.5,
            cores: vec![core(0, "agent-5", 70, 4100), core(1, "agent-4", 4407, 55)],
            ..IntervalLine::default()
        };
        let failures = probe_comparison_failures(&[late_alone], &thresholds, 1000.0);
        assert_eq!(failures.len(), 1, "{failures:?}");
        assert!(
            failures[0].starts_with("interval ending at 40.5 s: agent-4 on core 1 woke 4407.0 us"),
            "{failures:?}"
        );
    }

    #[test]
    fn a_probe_that_used_up_the_limit_over_the_ratio_marks_the_hosts_stall() {
        let defaults = Thresholds::default();
        assert_eq!(host_stall_p99_ns(&defaults), 666_666);
        // The suite's soak: a 50 ms limit; the probe at 49.6 ms is the host's stall.
        let suite = Thresholds {
            max_lateness_p99_ns: 50_000_000,
            ..defaults
        };
        assert!(host_stall_p99_ns(&suite) < 49_600_000);
        assert!(host_stall_p99_ns(&suite) > 30_000_000);
    }
}
