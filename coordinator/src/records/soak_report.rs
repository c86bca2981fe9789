//! `soak-report.json` and `soak-intervals.jsonl`: a soak's verdict, its figures and one line
//! per interval, written by `coordinator soak` and read back by `report`. Their JSON Schemas,
//! generated from these types, are in `docs/schemas/`.

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::records::summary::{FaultEvent, Summary, DEFAULT_MAX_OVERRUN_RATE};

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
}

impl Default for Thresholds {
    fn default() -> Self {
        Self {
            // One period at 1 kHz.
            max_lateness_p99_ns: 1_000_000,
            max_overrun_rate: DEFAULT_MAX_OVERRUN_RATE,
            max_rss_growth_kib: 1024.0,
            max_lateness_vs_probe: 1.5,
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

/// A finished soak: its verdict and figures (`soak-report.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SoakReport {
    pub scenario: String,
    pub fleet: String,
    pub duration_s: f64,
    pub wall_s: f64,
    pub pass: bool,
    /// Each threshold or condition that failed, in words.
    pub failures: Vec<String>,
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
    pub faults: Vec<FaultEvent>,
    pub intervals: Vec<IntervalLine>,
    /// The fleet run's own summary (timing, links, tracking).
    pub summary: Summary,
}
