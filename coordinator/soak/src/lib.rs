//! `coordinator soak`: a fleet flown in real time for a long while, under load and faults if
//! asked, watched interval by interval, and judged against thresholds at the end.
//!
//! The fleet run itself is [`run_fleet`]'s; this module adds the scenario stretched to the
//! soak's duration, a monitor thread that reads the agents' interval logs and the processes'
//! memory as the run goes (off the coordinator's loop), the competing load, and the report.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crossbeam::channel::{Receiver, RecvTimeoutError, Sender};
use hdrhistogram::Histogram;
use runtime::probe::{self, Probe, ProbeSettings};
use runtime::procfs;
use runtime::schedule::wall_period_ns;
use runtime::timing::{Figure, IntervalLogFollower, IntervalLogPart};
use scenario::{Scenario, ScenarioError, SignalsAfter};

use fleet::{run_fleet, FleetObserver, FleetStatus, RunError, RunOptions};
use records::soak_report::{
    CoreInterval, HostInterval, IntervalLine, SoakReport, SoakVerdict, Thresholds,
};
use records::summary::{Capacity, FaultEvent, FaultKind, HostTiming, Summary, TimingReport};
use records::{process_key, timing_path, RunFile};
use verdict::host_stall_p99_ns;

pub mod verdict;

/// How to soak.
#[derive(Debug, Clone)]
pub struct SoakOptions {
    pub run: RunOptions,
    pub duration: Duration,
    pub interval: Duration,
    pub thresholds: Thresholds,
    /// What the reference and events do past the scenario's own duration.
    pub signals_after: SignalsAfter,
    /// Competing CPU load on the fleet's cores.
    pub load: bool,
    /// Run the host probe beside the fleet and judge the fleet against it.
    pub probe: bool,
}

/// Where the soak's interval and fault lines go as it runs (stdout, or above a progress bar).
pub type Printer = Box<dyn Fn(&str) + Send>;

/// Why a soak could not run (a soak that ran and failed its thresholds is a report, not this).
#[derive(Debug, thiserror::Error)]
pub enum SoakError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: cannot encode the report: {source}", path.display())]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("{}: cannot rewrite the scenario with the soak's duration: {message}", path.display())]
    Derive { path: PathBuf, message: String },
    #[error("starting the competing load ({program}): {source}")]
    Load {
        program: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    Run(#[from] RunError),
    #[error("the host probe: {0}")]
    Probe(#[source] runtime::probe::ProbeError),
}

/// The scenario file a soak flies: the original with `duration_s` set to the soak's length and
/// `[signals_after]` saying how the reference and events go on past the original duration.
/// Written into the run directory (`scenario.toml`), which is also what the agents read.
pub fn derive_scenario(
    original: &Scenario,
    duration: Duration,
    signals_after: SignalsAfter,
    out_dir: &Path,
) -> Result<Scenario, SoakError> {
    let source = &original.source;
    let text = std::fs::read_to_string(source).map_err(|e| SoakError::Io {
        path: source.clone(),
        source: e,
    })?;
    let derive_error = |message: String| SoakError::Derive {
        path: source.clone(),
        message,
    };
    let mut table: toml::Table = text.parse().map_err(|e| derive_error(format!("{e}")))?;
    table.insert(
        "duration_s".to_string(),
        toml::Value::Float(duration.as_secs_f64()),
    );
    if !table.contains_key("signals_after") {
        let mut after = toml::Table::new();
        after.insert(
            "after_s".to_string(),
            toml::Value::Float(original.duration_s),
        );
        let mode = match signals_after {
            SignalsAfter::Repeat => "repeat",
            SignalsAfter::Hold => "hold",
        };
        after.insert("mode".to_string(), toml::Value::String(mode.to_string()));
        table.insert("signals_after".to_string(), toml::Value::Table(after));
    }
    let body = toml::to_string(&table).map_err(|e| derive_error(format!("{e}")))?;
    std::fs::create_dir_all(out_dir).map_err(|e| SoakError::Io {
        path: out_dir.to_path_buf(),
        source: e,
    })?;
    let path = RunFile::Scenario.path(out_dir);
    let header = format!(
        "# Written by `coordinator soak` from {}: duration_s set to the soak's length.\n",
        source.display()
    );
    std::fs::write(&path, header + &body).map_err(|e| SoakError::Io {
        path: path.clone(),
        source: e,
    })?;
    Ok(Scenario::load(&path)?)
}

/// Resident memory (KiB) and open file descriptors of process `pid`.
fn process_figures(pid: u32) -> Option<(u64, u64)> {
    let pid = procfs::Pid::Of(pid);
    Some((procfs::status_kib(pid, "VmRSS")?, procfs::open_fds(pid)?))
}

/// iceoryx2's files in /dev/shm (they start with `iox2_`).
pub fn iceoryx2_shm_files() -> usize {
    std::fs::read_dir("/dev/shm").map_or(0, |dir| {
        dir.flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with("iox2_"))
            .count()
    })
}

enum MonitorMsg {
    Started {
        agent_id: usize,
        incarnation: u32,
        pid: u32,
    },
    Fault(FaultEvent),
    /// The fleet's clock starts here: the probe's intervals are counted from it, and its
    /// threads move to these phases where the clock was placed.
    FleetStarted {
        start_ns: u64,
        probe_phases_ns: Option<Vec<u64>>,
    },
    /// Within a second of flying: whether the fleet fits its cores.
    Capacity(Capacity),
}

/// Hears the fleet's status about once a simulated second (a progress bar, say).
pub type ProgressHook = Box<dyn FnMut(&FleetStatus)>;

/// Hands what the fleet run reports to the monitor thread (never blocks the run).
struct MonitorLink {
    to_monitor: Sender<MonitorMsg>,
    progress: Option<ProgressHook>,
}

impl FleetObserver for MonitorLink {
    fn progress(&mut self, status: &FleetStatus) {
        if let Some(progress) = &mut self.progress {
            progress(status);
        }
    }

    fn agent_started(&mut self, agent_id: usize, incarnation: u32, pid: u32) {
        let _ = self.to_monitor.send(MonitorMsg::Started {
            agent_id,
            incarnation,
            pid,
        });
    }

    fn fault(&mut self, event: &FaultEvent) {
        let _ = self.to_monitor.send(MonitorMsg::Fault(event.clone()));
    }

    fn capacity(&mut self, capacity: &Capacity) {
        let _ = self.to_monitor.send(MonitorMsg::Capacity(*capacity));
    }

    fn started(&mut self, start_ns: u64, probe_phases_ns: Option<&[u64]>) {
        let _ = self.to_monitor.send(MonitorMsg::FleetStarted {
            start_ns,
            probe_phases_ns: probe_phases_ns.map(<[u64]>::to_vec),
        });
    }
}

/// The monitor's state: which processes exist and where their logs are read up to.
struct Monitor {
    timing_dir: PathBuf,
    interval: Duration,
    print: Option<Printer>,
    lines_path: PathBuf,
    processes: BTreeMap<String, u32>,
    /// Each process's agent and where its interval log is read up to.
    cursors: BTreeMap<String, (usize, IntervalLogFollower)>,
    /// Across hosts, the host each agent flies on that is not this one.
    agent_hosts: BTreeMap<usize, String>,
    /// The fleet's cores: agents and probe threads are spread over them alike.
    cores: Vec<usize>,
    faults: Vec<FaultEvent>,
    lines: Vec<IntervalLine>,
    started: Instant,
    /// How long the fleet flies: process figures are taken only within it.
    flight: Duration,
    /// The host's own lateness, beside the fleet.
    probe: Option<Probe>,
    /// Everything the probe measured since the fleet's start, all threads merged.
    probe_whole_run: Option<Histogram<u64>>,
    /// An interval whose probe p99 is over this is the host's stall.
    host_stall_p99_ns: u64,
    /// The fleet's wall period: a probe wake-up later than this is an overrun.
    period_ns: u64,
    /// When the next interval line is read.
    next_line: Instant,
}

/// Nanoseconds (the files' unit) as microseconds (the lines' and messages' unit).
fn us(ns: u64) -> f64 {
    ns as f64 / 1e3
}

/// How long after an interval's end its line is read: the agents' reporters have written it.
const LINE_OFFSET: Duration = Duration::from_millis(300);

impl Monitor {
    fn take(&mut self, msg: MonitorMsg) {
        match msg {
            MonitorMsg::Started {
                agent_id,
                incarnation,
                pid,
            } => {
                let key = process_key(agent_id, incarnation);
                self.processes.insert(key.clone(), pid);
                let log = timing_path(&self.timing_dir, agent_id, incarnation, "hlog");
                // Unless its log was found first (and is followed from where it was read).
                self.cursors
                    .entry(key)
                    .or_insert_with(|| (agent_id, IntervalLogFollower::new(log)));
            }
            MonitorMsg::FleetStarted {
                start_ns,
                probe_phases_ns,
            } => {
                if let Some(probe) = &self.probe {
                    probe.restart(start_ns, probe_phases_ns.as_deref());
                }
                // The agents count their intervals from the fleet's start: read each line a
                // little after those boundaries, as the probe now reports on them.
                let now_ns = runtime::rt::monotonic_ns();
                let fleet_start =
                    Instant::now() + Duration::from_nanos(start_ns.saturating_sub(now_ns));
                self.next_line = fleet_start + self.interval + LINE_OFFSET;
            }
            MonitorMsg::Capacity(capacity) => {
                if let (Some(print), true) = (&self.print, capacity.over_capacity) {
                    print(&capacity.describe());
                }
            }
            MonitorMsg::Fault(event) => {
                if let Some(print) = &self.print {
                    print(&format!(
                        "[{:>6.1} s] agent {}: {}: {}",
                        event.wall_s,
                        event.agent,
                        event.kind.key(),
                        event.detail
                    ));
                }
                self.faults.push(event);
            }
        }
    }

    fn run(mut self, from_run: Receiver<MonitorMsg>) -> Self {
        self.next_line = self.started + self.interval + LINE_OFFSET;
        loop {
            let wait = self.next_line.saturating_duration_since(Instant::now());
            match from_run.recv_timeout(wait) {
                Ok(msg) => self.take(msg),
                Err(RecvTimeoutError::Timeout) => {
                    self.interval_line(false);
                    self.next_line += self.interval;
                }
                Err(RecvTimeoutError::Disconnected) => {
                    // The run is over: its last, partial interval is in the logs now, unless
                    // the last look already had it.
                    self.interval_line(true);
                    return self;
                }
            }
        }
    }

    fn interval_line(&mut self, only_if_new: bool) {
        let mut line = IntervalLine {
            t_s: self.started.elapsed().as_secs_f64(),
            faults_so_far: self
                .faults
                .iter()
                .filter(|f| !matches!(f.kind, FaultKind::Restarted | FaultKind::Rejoined))
                .count(),
            shm_files: iceoryx2_shm_files(),
            ..IntervalLine::default()
        };
        let mut per_core: Vec<CoreInterval> = (0..self.cores.len().max(1))
            .map(|slot| CoreInterval {
                core: self.cores.get(slot).copied(),
                ..CoreInterval::default()
            })
            .collect();
        self.follow_copied_logs();
        let mut lateness_max_ns = 0u64;
        let mut one_hop_p99_ns = 0u64;
        for (key, (agent_id, cursor)) in &mut self.cursors {
            let part = cursor.read_new();
            if part.intervals == 0 {
                continue;
            }
            if let Some(host) = self.agent_hosts.get(agent_id) {
                add_to_host(&mut line.other_hosts, host, key, &part);
                continue;
            }
            line.agents_reporting += 1;
            let lateness = part.timings.histogram(Figure::WakeLateness);
            let one_hop = part.timings.histogram(Figure::OneHopLatency);
            let p99_ns = lateness.value_at_quantile(0.99);
            let slot = runtime::rt::core_slot(&self.cores, *agent_id - 1).unwrap_or(0);
            let core = &mut per_core[slot];
            if core.worst_agent.is_none() || p99_ns > core.lateness_p99_ns {
                core.worst_agent = Some(key.clone());
                core.lateness_p99_ns = p99_ns;
            }
            lateness_max_ns = lateness_max_ns.max(lateness.max());
            one_hop_p99_ns = one_hop_p99_ns.max(one_hop.value_at_quantile(0.99));
            let c = part.timings.counters;
            line.ticks += c.ticks;
            line.deadline_overruns += c.deadline_overruns;
            line.samples_lost += c.overwritten_samples;
            line.rejected_messages += c.rejected_messages;
        }
        if only_if_new && line.agents_reporting == 0 && line.other_hosts.is_empty() {
            return;
        }
        if let Some(worst) = per_core
            .iter()
            .filter(|c| c.worst_agent.is_some())
            .max_by_key(|c| c.lateness_p99_ns)
        {
            line.lateness_p99_ns = worst.lateness_p99_ns;
            line.worst_agent = worst.worst_agent.clone();
        }
        line.lateness_max_ns = lateness_max_ns;
        self.probe_figures(&mut line, &mut per_core);
        line.cores = per_core;
        line.one_hop_p99_ns = one_hop_p99_ns;
        self.memory_figures(&mut line, only_if_new);
        if let Some(print) = &self.print {
            print(&interval_text(&line));
        }
        self.append_line(&line);
        self.lines.push(line);
    }

    /// Follow the interval logs in the timing directory that no process here announced: the
    /// other hosts' agents', copied here as they fly.
    fn follow_copied_logs(&mut self) {
        let Ok(entries) = std::fs::read_dir(&self.timing_dir) else {
            return;
        };
        for entry in entries.flatten() {
            let name = entry.file_name();
            let Some((agent_id, incarnation)) =
                records::parse_timing_file(&name.to_string_lossy(), "hlog")
            else {
                continue;
            };
            self.cursors
                .entry(process_key(agent_id, incarnation))
                .or_insert_with(|| (agent_id, IntervalLogFollower::new(entry.path())));
        }
    }

    /// The host probe's wake-ups and lateness since the last line, per core and over all.
    fn probe_figures(&mut self, line: &mut IntervalLine, per_core: &mut [CoreInterval]) {
        let Some(probe) = &self.probe else {
            return;
        };
        for (slot, histogram) in probe.take_per_thread().into_iter().enumerate() {
            let Some(histogram) = histogram else { continue };
            *line.probe_wake_ups.get_or_insert(0) += histogram.len();
            *line.probe_overruns.get_or_insert(0) += probe::overruns(&histogram, self.period_ns);
            match &mut self.probe_whole_run {
                // One probe's threads share their bounds: adding cannot fail.
                Some(whole_run) => {
                    let _ = whole_run.add(&histogram);
                }
                None => self.probe_whole_run = Some(histogram.clone()),
            }
            if let Some(core) = per_core.get_mut(slot) {
                core.probe_lateness_p99_ns = Some(histogram.value_at_quantile(0.99));
                core.probe_lateness_max_ns = Some(histogram.max());
            }
        }
        line.probe_lateness_p99_ns = per_core
            .iter()
            .filter_map(|c| c.probe_lateness_p99_ns)
            .max();
        line.probe_lateness_max_ns = per_core
            .iter()
            .filter_map(|c| c.probe_lateness_max_ns)
            .max();
        line.host_stall = line
            .probe_lateness_p99_ns
            .is_some_and(|p99_ns| p99_ns > self.host_stall_p99_ns);
    }

    /// Each flying process's resident memory and open files.
    fn memory_figures(&self, line: &mut IntervalLine, only_if_new: bool) {
        // Once the flight is over the agents are leaving and the coordinator is merging their
        // figures and writing its report (5 MiB more resident memory in a 1 h soak): no process
        // figures then, so that the growth is the flight's.
        let own = ("coordinator".to_string(), std::process::id());
        let flying = !only_if_new && self.started.elapsed() < self.flight;
        let processes: Vec<(String, u32)> = if !flying {
            Vec::new()
        } else {
            self.processes
                .iter()
                .map(|(k, p)| (k.clone(), *p))
                .chain([own])
                .collect()
        };
        for (key, pid) in processes {
            if let Some((rss, fds)) = process_figures(pid) {
                line.rss_kib.insert(key.clone(), rss);
                line.open_fds.insert(key, fds);
            }
        }
    }

    /// Appends `line` to the intervals file.
    fn append_line(&self, line: &IntervalLine) {
        if let Ok(text) = serde_json::to_string(line) {
            // Appended and closed at once: a soak killed half-way keeps every line so far.
            let written = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&self.lines_path)
                .and_then(|mut file| writeln!(file, "{text}"));
            if let Err(e) = written {
                eprintln!("warning: {}: {e}", self.lines_path.display());
            }
        }
    }

    /// Growth of each process's resident memory from its first interval to its last.
    /// The coordinator's memory growth, and the largest of any agent process with its key.
    /// The threshold is for the flying processes: the coordinator keeps every interval line
    /// for the report, so its memory grows with the soak's length by design (~1 KiB a line).
    fn rss_growths(&self) -> (f64, f64, Option<String>) {
        let growth = self.rss_growth_kib();
        let coordinator = growth.get("coordinator").copied().unwrap_or(0.0);
        let (worst_kib, worst_process) = growth
            .iter()
            .filter(|(key, _)| key.as_str() != "coordinator")
            .fold((0.0, None), |worst, (key, kib)| {
                if *kib > worst.0 {
                    (*kib, Some(key.clone()))
                } else {
                    worst
                }
            });
        (coordinator, worst_kib, worst_process)
    }

    fn rss_growth_kib(&self) -> BTreeMap<String, f64> {
        let mut first_and_last: BTreeMap<&str, (u64, u64)> = BTreeMap::new();
        for line in &self.lines {
            for (key, &rss) in &line.rss_kib {
                first_and_last.entry(key).or_insert((rss, rss)).1 = rss;
            }
        }
        first_and_last
            .into_iter()
            .map(|(key, (first, last))| (key.to_string(), last as f64 - first as f64))
            .collect()
    }
}

/// Count process `key`'s interval `part` in its host's entry of `hosts`.
fn add_to_host(hosts: &mut Vec<HostInterval>, host: &str, key: &str, part: &IntervalLogPart) {
    let index = match hosts.iter().position(|h| h.host == host) {
        Some(index) => index,
        None => {
            hosts.push(HostInterval {
                host: host.to_string(),
                ..HostInterval::default()
            });
            hosts.len() - 1
        }
    };
    let entry = &mut hosts[index];
    let p99_ns = part
        .timings
        .histogram(Figure::WakeLateness)
        .value_at_quantile(0.99);
    if entry.worst_agent.is_none() || p99_ns > entry.lateness_p99_ns {
        entry.worst_agent = Some(key.to_string());
        entry.lateness_p99_ns = p99_ns;
    }
    let one_hop = part.timings.histogram(Figure::OneHopLatency);
    entry.one_hop_p99_ns = entry.one_hop_p99_ns.max(one_hop.value_at_quantile(0.99));
    entry.agents_reporting += 1;
    entry.ticks += part.timings.counters.ticks;
    entry.deadline_overruns += part.timings.counters.deadline_overruns;
}

/// One interval as a line for people.
pub fn interval_text(line: &IntervalLine) -> String {
    let range = |values: &BTreeMap<String, u64>| -> String {
        let min = values.values().min().copied().unwrap_or(0);
        let max = values.values().max().copied().unwrap_or(0);
        format!("{min}-{max}")
    };
    let rss_mib = |values: &BTreeMap<String, u64>| -> String {
        let min = values.values().min().copied().unwrap_or(0) as f64 / 1024.0;
        let max = values.values().max().copied().unwrap_or(0) as f64 / 1024.0;
        format!("{min:.1}-{max:.1}")
    };
    let probe = match (line.probe_lateness_p99_ns, line.probe_lateness_max_ns) {
        (Some(p99), Some(max)) => format!(
            " | host probe p99 {:>7.1} us max {:>8.1} us{}",
            us(p99),
            us(max),
            if line.host_stall { " HOST STALL" } else { "" }
        ),
        _ => String::new(),
    };
    let probe_overruns = match (line.probe_overruns, line.probe_wake_ups) {
        (Some(overruns), Some(wake_ups)) => format!(" (probe {overruns} of {wake_ups})"),
        _ => String::new(),
    };
    let other_hosts: String = line
        .other_hosts
        .iter()
        .map(|host| {
            format!(
                " | host {}: lateness p99 {:.1} us, overruns {} of {}, one-hop p99 {:.1} us",
                host.host,
                us(host.lateness_p99_ns),
                host.deadline_overruns,
                host.ticks,
                us(host.one_hop_p99_ns)
            )
        })
        .collect();
    format!(
        "[{:>6.1} s] lateness p99 {:>7.1} us max {:>8.1} us{probe} | overruns {:>5} of {:>7}{probe_overruns} | one-hop p99 {:>7.1} us | lost {} rejected {} | rss {} MiB fds {} | shm files {} | faults {}{other_hosts}",
        line.t_s,
        us(line.lateness_p99_ns),
        us(line.lateness_max_ns),
        line.deadline_overruns,
        line.ticks,
        us(line.one_hop_p99_ns),
        line.samples_lost,
        line.rejected_messages,
        rss_mib(&line.rss_kib),
        range(&line.open_fds),
        line.shm_files,
        line.faults_so_far,
    )
}

/// The competing load: stress-ng where installed, else spinning threads in a child process.
struct Load {
    child: Child,
    pub what: String,
}

impl Load {
    fn start(cores: &[usize], duration: Duration) -> Result<Load, SoakError> {
        let cores: Vec<usize> = if cores.is_empty() {
            (0..std::thread::available_parallelism().map_or(1, |n| n.get())).collect()
        } else {
            cores.to_vec()
        };
        let list = cores
            .iter()
            .map(|c| c.to_string())
            .collect::<Vec<_>>()
            .join(",");
        let timeout_s = (duration.as_secs_f64() + 30.0).ceil() as u64;
        let stress_ng = Command::new("stress-ng")
            .arg("--version")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        let (mut command, what) = if stress_ng {
            let mut command = Command::new("stress-ng");
            command
                .args(["--cpu", &cores.len().to_string(), "--taskset", &list])
                .args(["--timeout", &format!("{timeout_s}s"), "--quiet"]);
            (
                command,
                format!("stress-ng --cpu {} --taskset {list}", cores.len()),
            )
        } else {
            let program = std::env::current_exe().map_err(|source| SoakError::Load {
                program: "coordinator spin".to_string(),
                source,
            })?;
            let mut command = Command::new(program);
            command.args([
                "spin",
                "--cores",
                &list,
                "--duration",
                &timeout_s.to_string(),
            ]);
            (command, format!("in-built spinner on cores {list}"))
        };
        let child = command
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()
            .map_err(|source| SoakError::Load {
                program: what.clone(),
                source,
            })?;
        Ok(Load { child, what })
    }
}

impl Drop for Load {
    fn drop(&mut self) {
        // SAFETY: kill(2) on our own child; stress-ng forwards SIGTERM to its workers.
        unsafe { libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM) };
        let deadline = Instant::now() + Duration::from_secs(3);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Busy threads, one per core, for `seconds` (the in-built load, `coordinator spin`).
pub fn spin(cores: &[usize], seconds: f64) {
    let until = Instant::now() + Duration::from_secs_f64(seconds.max(0.0));
    let threads: Vec<_> = cores
        .iter()
        .map(|&core| {
            std::thread::spawn(move || {
                let _ = runtime::rt::pin_to_core(core);
                let mut x = 0u64;
                while Instant::now() < until && !runtime::rt::termination_requested() {
                    for _ in 0..10_000 {
                        x = std::hint::black_box(
                            x.wrapping_mul(6364136223846793005).wrapping_add(1),
                        );
                    }
                }
            })
        })
        .collect();
    for thread in threads {
        let _ = thread.join();
    }
}

/// The agents a soak across hosts flies on other hosts, each with its host's name.
fn agents_elsewhere(scenario: &Scenario, options: &SoakOptions) -> BTreeMap<usize, String> {
    let Some(plan) = &options.run.hosts else {
        return BTreeMap::new();
    };
    (1..=scenario.agent_count())
        .filter_map(|agent| plan.host_of(agent).map(|host| (agent, host.name.clone())))
        .collect()
}

/// Fly the soak and judge it. `progress` hears the fleet's status about once a second.
pub fn run_soak(
    scenario: &Scenario,
    options: &SoakOptions,
    out_dir: &Path,
    progress: Option<ProgressHook>,
    printer: Option<Printer>,
) -> Result<SoakReport, SoakError> {
    let derived = derive_scenario(scenario, options.duration, options.signals_after, out_dir)?;
    let shm_files_before = iceoryx2_shm_files();
    let timing_dir = RunFile::TimingDir.path(out_dir);
    let lines_path = RunFile::SoakIntervals.path(out_dir);
    let _ = std::fs::remove_file(&lines_path);
    let load = if options.load {
        Some(Load::start(&options.run.cores, options.duration)?)
    } else {
        None
    };
    let period_ns = wall_period_ns(derived.dt_s(), options.run.time_scale);
    let probe = start_probe(options, period_ns, printer.as_ref())?;
    let (to_monitor, from_run) = crossbeam::channel::unbounded();
    let monitor = Monitor {
        timing_dir,
        interval: options.interval,
        print: printer,
        lines_path,
        processes: BTreeMap::new(),
        cursors: BTreeMap::new(),
        agent_hosts: agents_elsewhere(&derived, options),
        faults: Vec::new(),
        lines: Vec::new(),
        started: Instant::now(),
        flight: options.duration,
        cores: options.run.cores.clone(),
        probe,
        probe_whole_run: None,
        host_stall_p99_ns: host_stall_p99_ns(&options.thresholds),
        period_ns,
        next_line: Instant::now(),
    };
    let monitor = std::thread::Builder::new()
        .name("soak-monitor".to_string())
        .spawn(move || monitor.run(from_run))
        .map_err(|source| SoakError::Io {
            path: out_dir.to_path_buf(),
            source,
        })?;
    let mut link = MonitorLink {
        to_monitor,
        progress,
    };
    let mut run_options = options.run.clone();
    run_options.report_interval = options.interval;
    // Across hosts, every host runs its own probe beside its agents.
    run_options.host_probes = options.probe;
    let started = Instant::now();
    let result = run_fleet(&derived, &run_options, out_dir, &mut link);
    drop(link);
    let monitor = monitor.join();
    let load_what = load.as_ref().map(|l| l.what.clone());
    drop(load);
    let result = result?;
    let Ok(monitor) = monitor else {
        return Err(SoakError::Io {
            path: out_dir.to_path_buf(),
            source: std::io::Error::other("the soak monitor thread panicked"),
        });
    };

    let wall_s = started.elapsed().as_secs_f64();
    let report = soak_report(
        scenario,
        options,
        &result,
        &monitor,
        Context {
            wall_s,
            shm_files_before,
            load: load_what,
            period_ns,
        },
    );
    let path = RunFile::SoakReport.path(out_dir);
    let text = serde_json::to_string_pretty(&report).map_err(|source| SoakError::Json {
        path: path.clone(),
        source,
    })?;
    std::fs::write(&path, text + "\n").map_err(|source| SoakError::Io { path, source })?;
    Ok(report)
}

/// The host probe beside the fleet (none with `--no-probe`); what it could not apply is said.
fn start_probe(
    options: &SoakOptions,
    period_ns: u64,
    printer: Option<&Printer>,
) -> Result<Option<Probe>, SoakError> {
    if !options.probe {
        return Ok(None);
    }
    let probe = probe::start(&ProbeSettings::beside_fleet(
        period_ns,
        &options.run.cores,
        options.run.realtime.fifo_priority,
        options.interval,
    ))
    .map_err(SoakError::Probe)?;
    if let (Some(print), false) = (printer, probe.not_applied.is_empty()) {
        print(&format!(
            "probe: NOT applied: {}",
            probe.not_applied.join("; ")
        ));
    }
    Ok(Some(probe))
}

/// What a soak's report takes from beside the fleet run.
struct Context {
    wall_s: f64,
    shm_files_before: usize,
    load: Option<String>,
    period_ns: u64,
}

/// A fleet across hosts: the run's hosts (`timing.hosts`), the coordinator's own with this
/// soak's probe beside its agents (the other hosts' probes came home with their files).
fn hosts_with_this_probe(summary: &Summary, monitor: &Monitor, period_ns: u64) -> Vec<HostTiming> {
    let mut hosts = summary
        .timing
        .as_ref()
        .map(|timing| timing.hosts.clone())
        .unwrap_or_default();
    if let Some(lateness) = &monitor.probe_whole_run {
        HostTiming::set_probe_here(&mut hosts, lateness, period_ns);
    }
    hosts
}

/// The finished soak's figures and verdict.
fn soak_report(
    scenario: &Scenario,
    options: &SoakOptions,
    result: &fleet::RunResult,
    monitor: &Monitor,
    context: Context,
) -> SoakReport {
    let summary = result.summary.clone();
    let fleet = summary
        .timing
        .as_ref()
        .map(|timing| timing.fleet)
        .unwrap_or_default();
    let ticks = fleet.ticks;
    let deadline_overruns = fleet.deadline_overruns;
    let overrun_rate = summary
        .timing
        .as_ref()
        .and_then(TimingReport::overrun_rate)
        .unwrap_or(0.0);
    let worst = |f: fn(&IntervalLine) -> u64| monitor.lines.iter().map(f).max().unwrap_or(0);
    let whole_run_lateness_p99_ns = fleet.wake_lateness_ns.p99.unwrap_or(0);
    let worst_interval_lateness_p99_ns =
        verdict::worst_interval_p99_ns(&monitor.lines, whole_run_lateness_p99_ns, |_| true);
    let probe_worst_interval_p99_ns = monitor
        .lines
        .iter()
        .filter_map(|l| l.probe_lateness_p99_ns)
        .max();
    // None without the probe, and none when it measured no interval: a rate of no wake-ups
    // is not a rate of zero.
    let sum =
        |f: fn(&IntervalLine) -> Option<u64>| -> u64 { monitor.lines.iter().filter_map(f).sum() };
    let probe_wake_ups = sum(|l| l.probe_wake_ups);
    let probe_overrun_rate = (options.probe && probe_wake_ups > 0)
        .then(|| sum(|l| l.probe_overruns) as f64 / probe_wake_ups as f64);
    let host_stall_intervals_s: Vec<f64> = monitor
        .lines
        .iter()
        .filter(|l| l.host_stall)
        .map(|l| l.t_s)
        .collect();
    let max_lateness_ns = fleet.wake_lateness_ns.max.unwrap_or(0);
    let (coordinator_rss_growth_kib, rss_growth_kib, rss_growth_process) = monitor.rss_growths();
    let hosts = hosts_with_this_probe(&summary, monitor, context.period_ns);
    let thresholds = options.thresholds;
    let judgement = verdict::judge(&verdict::SoakFigures {
        thresholds: &thresholds,
        interrupted: result.interrupted,
        intervals: &monitor.lines,
        whole_run_lateness_p99_ns,
        ticks,
        deadline_overruns,
        overrun_rate,
        probe_overrun_rate,
        period_ns: context.period_ns,
        rss_growth_kib,
        rss_growth_process: rss_growth_process.as_deref(),
        agents_down_at_end: &result.agents_down_at_end,
        hosts: &hosts,
        capacity: summary.timing.as_ref().and_then(|t| t.capacity),
    });
    let shm_files_after = iceoryx2_shm_files();
    let report = SoakReport {
        scenario: scenario.name.clone(),
        fleet: options.run.fleet.to_string(),
        duration_s: options.duration.as_secs_f64(),
        wall_s: context.wall_s,
        pass: judgement.verdict == SoakVerdict::Pass,
        verdict: Some(judgement.verdict),
        failures: judgement.failures,
        host_limits: judgement.host_limits,
        interrupted: result.interrupted,
        thresholds,
        load: context.load,
        ticks,
        deadline_overruns,
        overrun_rate,
        probe_overrun_rate,
        worst_interval_lateness_p99_ns,
        probe_worst_interval_p99_ns,
        host_stall_intervals_s,
        max_lateness_ns,
        worst_interval_one_hop_p99_ns: worst(|l| l.one_hop_p99_ns),
        samples_lost: monitor.lines.iter().map(|l| l.samples_lost).sum(),
        rejected_messages: fleet.rejected_messages,
        rss_growth_kib,
        rss_growth_process,
        coordinator_rss_growth_kib,
        shm_files_before: context.shm_files_before,
        shm_files_after,
        agents_down_at_end: result.agents_down_at_end.clone(),
        hosts,
        faults: result.faults.clone(),
        intervals: monitor.lines.clone(),
        summary,
    };
    report
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fs::File;

    #[test]
    fn an_interval_line_puts_the_probes_overruns_beside_the_fleets() {
        let mut line = IntervalLine {
            ticks: 50_005,
            deadline_overruns: 41,
            ..IntervalLine::default()
        };
        assert!(
            !interval_text(&line).contains("probe"),
            "no probe, no figure"
        );
        line.probe_lateness_p99_ns = Some(109_500);
        line.probe_lateness_max_ns = Some(1_995_800);
        line.probe_wake_ups = Some(20_201);
        line.probe_overruns = Some(17);
        let text = interval_text(&line);
        assert!(
            text.contains("overruns    41 of   50005 (probe 17 of 20201)"),
            "{text}"
        );
    }

    #[test]
    fn counters_and_histograms_are_read_from_new_log_lines() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("agent-1.hlog");
        let mut timings = runtime::timing::LoopTimings::new();
        timings.record(Figure::WakeLateness, 40_000);
        timings.record(Figure::WakeLateness, 2_000_000);
        let mut file = File::create(&path).expect("create");
        let mut serializer = hdrhistogram::serialization::V2DeflateSerializer::new();
        let mut log = hdrhistogram::serialization::interval_log::IntervalLogWriterBuilder::new()
            .begin_log_with(&mut file, &mut serializer)
            .expect("log");
        let tag = hdrhistogram::serialization::interval_log::Tag::new(Figure::WakeLateness.key());
        log.write_histogram(
            timings.histogram(Figure::WakeLateness),
            Duration::ZERO,
            Duration::from_secs(1),
            tag,
        )
        .expect("write");
        log.write_comment("counters start_s=0.000 ticks=2 deadline_overruns=1 overwritten_samples=3 stale_neighbour_uses=0 rejected_messages=4")
            .expect("comment");
        drop(log);
        let mut follower = IntervalLogFollower::new(path);
        let part = follower.read_new();
        assert_eq!(part.intervals, 1);
        assert_eq!(part.timings.counters.deadline_overruns, 1);
        assert_eq!(part.timings.counters.rejected_messages, 4);
        assert!(part.timings.histogram(Figure::WakeLateness).max() >= 1_990_000);
        // Nothing new: nothing read twice.
        assert_eq!(follower.read_new().intervals, 0);
    }
}
