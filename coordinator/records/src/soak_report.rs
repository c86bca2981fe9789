//! `soak-report.json` and `soak-intervals.jsonl`: a soak's verdict, its figures and one line
//! per interval, written by `coordinator soak` and read back by `report`. Their JSON Schemas,
//! generated from these types, are in `docs/schemas/`.

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use scenario::{SoakSettings, SoakThreshold, ThresholdValues};

use crate::summary::{FaultEvent, HostTiming, Summary};

/// What a soak must stay within.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Thresholds {
    /// Worst interval's wake-up lateness p99, over every agent (`--max-lateness-p99-us`).
    pub max_lateness_p99_ns: u64,
    /// Deadline overruns per tick over the whole soak.
    pub max_overrun_rate: f64,
    /// Growth of any agent process's resident memory from its first interval to its last.
    pub max_rss_growth_kib: f64,
    /// An interval fails when its worst agent's lateness p99 exceeds this many times the host
    /// probe's p99, plus one wall period: the fleet was late where the host was not.
    pub max_lateness_vs_probe: f64,
    /// When the probe missed `max_overrun_rate` too, the fleet's overrun rate within this many
    /// times the probe's is the host's limit, not the runtime's failure.
    #[serde(default = "default_overrun_vs_probe")]
    pub max_overrun_vs_probe: f64,
}

fn default_overrun_vs_probe() -> f64 {
    SoakThreshold::OverrunVsProbe.default_value()
}

impl Default for Thresholds {
    fn default() -> Self {
        Self::from_values(SoakThreshold::default_value)
    }
}

/// A threshold flag whose value breaks the threshold's rule.
#[derive(Debug, thiserror::Error)]
#[error("{flag} {message}")]
pub struct ThresholdError {
    pub flag: &'static str,
    pub message: String,
}

impl Thresholds {
    /// The thresholds a soak is judged by: each from its flag (`flags`), else the scenario's
    /// `[soak]`, else its default. A flag is checked by the same rule as the file's key (the
    /// file's were checked when it was read).
    pub fn resolve(
        flags: &ThresholdValues,
        settings: &SoakSettings,
    ) -> Result<Self, ThresholdError> {
        flags
            .check()
            .map_err(|(threshold, message)| ThresholdError {
                flag: threshold.flag(),
                message,
            })?;
        Ok(Self::from_values(|threshold| {
            flags
                .get(threshold)
                .or(settings.thresholds.get(threshold))
                .unwrap_or(threshold.default_value())
        }))
    }

    fn from_values(value: impl Fn(SoakThreshold) -> f64) -> Self {
        Self {
            // The flag and the [soak] key are in microseconds, the report in nanoseconds.
            max_lateness_p99_ns: (value(SoakThreshold::LatenessP99Us) * 1e3).round() as u64,
            max_overrun_rate: value(SoakThreshold::OverrunRate),
            max_rss_growth_kib: value(SoakThreshold::RssGrowthKib),
            max_lateness_vs_probe: value(SoakThreshold::LatenessVsProbe),
            max_overrun_vs_probe: value(SoakThreshold::OverrunVsProbe),
        }
    }
}

/// One soak interval, over the whole fleet.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct IntervalLine {
    /// Wall seconds from the start of the soak to the end of the interval.
    pub t_s: f64,
    /// The worst agent's wake-up lateness p99 in this interval, and the largest.
    pub lateness_p99_ns: u64,
    pub lateness_max_ns: u64,
    /// The process with that p99 ("agent-3", "agent-3.r1").
    #[serde(default)]
    pub worst_agent: Option<String>,
    /// The host probe's wake-up lateness in this interval: threads with the fleet's period,
    /// priority and cores that do nothing else, one per core (none when the probe is off).
    /// The p99 is the worst core's, the max the largest of any.
    #[serde(default)]
    pub probe_lateness_p99_ns: Option<u64>,
    #[serde(default)]
    pub probe_lateness_max_ns: Option<u64>,
    /// The probe's wake-ups in this interval (every thread's), and how many came later than
    /// one period: the host's own overruns, beside the fleet's `deadline_overruns` of `ticks`.
    #[serde(default)]
    pub probe_wake_ups: Option<u64>,
    #[serde(default)]
    pub probe_overruns: Option<u64>,
    /// The host itself stalled: the probe's p99 on some core broke the lateness limit too, so
    /// the absolute limit does not judge the fleet in this interval (the probe comparison
    /// still does).
    #[serde(default)]
    pub host_stall: bool,
    /// The same figures per core of the fleet: each core's agents beside the probe thread on
    /// that core, which is what the probe comparison judges (one entry when nothing is pinned).
    #[serde(default)]
    pub cores: Vec<CoreInterval>,
    pub ticks: u64,
    pub deadline_overruns: u64,
    /// The worst agent's one-hop latency p99.
    pub one_hop_p99_ns: u64,
    /// Neighbour samples replaced before they were read (sequence gaps).
    pub samples_lost: u64,
    /// Neighbour messages refused as invalid.
    pub rejected_messages: u64,
    /// Agents whose interval log had a new interval.
    pub agents_reporting: usize,
    /// Resident memory (KiB) and open file descriptors, per process ("coordinator",
    /// "agent-3", "agent-3.r1").
    pub rss_kib: BTreeMap<String, u64>,
    pub open_fds: BTreeMap<String, u64>,
    /// Files in /dev/shm that belong to iceoryx2.
    pub shm_files: usize,
    pub faults_so_far: usize,
    /// Across hosts, each other host's agents in this interval (their interval logs are copied
    /// here as they fly). The fields above are this host's agents' only, judged against this
    /// host's probe.
    #[serde(default)]
    pub other_hosts: Vec<HostInterval>,
}

/// Another host's agents' part of a soak interval.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct HostInterval {
    /// The host's name, as the hosts file gives it.
    pub host: String,
    /// Its agents whose interval log had a new interval.
    pub agents_reporting: usize,
    pub ticks: u64,
    pub deadline_overruns: u64,
    /// The worst of its agents' wake-up lateness p99, and which agent had it.
    pub lateness_p99_ns: u64,
    pub worst_agent: Option<String>,
    /// The worst of its agents' one-hop latency p99.
    pub one_hop_p99_ns: u64,
}

/// One core's part of a soak interval: the agents pinned to it and the probe thread beside
/// them.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CoreInterval {
    /// The CPU (none when the fleet is not pinned).
    pub core: Option<usize>,
    /// The worst wake-up lateness p99 of this core's agents, and which agent had it.
    pub lateness_p99_ns: u64,
    pub worst_agent: Option<String>,
    /// The probe thread on this core (none when the probe is off or handed nothing over).
    pub probe_lateness_p99_ns: Option<u64>,
    pub probe_lateness_max_ns: Option<u64>,
}

/// What a finished soak says of the runtime on this host.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SoakVerdict {
    /// Every threshold held.
    Pass,
    /// Every limit relative to the host probe held, but an absolute one was missed where the
    /// probe missed it too: the host could not keep it for a bare thread either.
    HostLimited,
    /// The runtime broke a limit the host kept, or a condition that is the runtime's alone
    /// (memory growth, agents down, an interrupted soak).
    Fail,
}

impl SoakVerdict {
    /// As the report's last line says it.
    pub fn word(self) -> &'static str {
        match self {
            SoakVerdict::Pass => "PASS",
            SoakVerdict::HostLimited => "HOST-LIMITED",
            SoakVerdict::Fail => "FAIL",
        }
    }

    /// `coordinator soak`'s exit status for it (docs/commands.md).
    pub fn exit_status(self) -> u8 {
        match self {
            SoakVerdict::Pass => 0,
            SoakVerdict::Fail => 1,
            SoakVerdict::HostLimited => 4,
        }
    }
}

/// A finished soak: its verdict and figures (`soak-report.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SoakReport {
    pub scenario: String,
    pub fleet: String,
    pub duration_s: f64,
    pub wall_s: f64,
    /// Whether the verdict is [`SoakVerdict::Pass`].
    pub pass: bool,
    /// Pass, host-limited or fail (absent in reports written before host-limited existed:
    /// `pass` says it there).
    #[serde(default)]
    pub verdict: Option<SoakVerdict>,
    /// Each threshold or condition that failed, in words: the runtime's failures.
    pub failures: Vec<String>,
    /// Each absolute limit missed where the host probe missed it too, in words.
    #[serde(default)]
    pub host_limits: Vec<String>,
    pub interrupted: bool,
    pub thresholds: Thresholds,
    pub load: Option<String>,
    pub ticks: u64,
    pub deadline_overruns: u64,
    pub overrun_rate: f64,
    /// The host probe's overruns per wake-up over the whole soak: the rate a thread that does
    /// nothing but wake got from this host beside the fleet (none without the probe).
    #[serde(default)]
    pub probe_overrun_rate: Option<f64>,
    pub worst_interval_lateness_p99_ns: u64,
    /// The host probe's worst interval p99 (none without the probe).
    #[serde(default)]
    pub probe_worst_interval_p99_ns: Option<u64>,
    /// When (`t_s` of the interval) the host itself stalled.
    #[serde(default)]
    pub host_stall_intervals_s: Vec<f64>,
    pub max_lateness_ns: u64,
    pub worst_interval_one_hop_p99_ns: u64,
    pub samples_lost: u64,
    pub rejected_messages: u64,
    /// The largest growth of an agent process's resident memory (what the threshold judges).
    pub rss_growth_kib: f64,
    pub rss_growth_process: Option<String>,
    /// The coordinator's, for information.
    pub coordinator_rss_growth_kib: f64,
    pub shm_files_before: usize,
    pub shm_files_after: usize,
    pub agents_down_at_end: Vec<usize>,
    /// A fleet across hosts: each host's agents and the host probe beside them there (the
    /// coordinator's own host with this soak's probe), as the verdict judged them. Empty on
    /// one host.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub hosts: Vec<HostTiming>,
    pub faults: Vec<FaultEvent>,
    pub intervals: Vec<IntervalLine>,
    /// The fleet run's own summary (timing, links, tracking).
    pub summary: Summary,
}

impl SoakReport {
    /// Why the verdict is what it is, a line each: the runtime's failures, then the limits the
    /// host could not keep either (`host:`).
    pub fn reason_lines(&self) -> impl Iterator<Item = String> + '_ {
        let failures = self.failures.iter().map(|f| format!("  - {f}"));
        failures.chain(self.host_limits.iter().map(|l| format!("  - host: {l}")))
    }

    /// The verdict, also for a report that predates host-limited.
    pub fn verdict(&self) -> SoakVerdict {
        self.verdict.unwrap_or(if self.pass {
            SoakVerdict::Pass
        } else {
            SoakVerdict::Fail
        })
    }
}
