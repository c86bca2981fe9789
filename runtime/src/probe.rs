//! The host's own limit, measured beside a fleet: periodic threads that do nothing but wake on
//! absolute deadlines with the fleet's period, priority and cores, one per core, and record how
//! late they woke. (One per agent, as `cyclictest -t N`, doubled the wake-ups of a 64-agent
//! fleet and was late for its own load: p99 77 ms where the fleet alone had 0.47 ms.) A fleet that is late when these
//! threads are late too is meeting the host's limit; a fleet late on its own is the runtime's
//! (or one agent's) doing.
//!
//! With SCHED_FIFO the probe runs one priority above the agents ([`priority_beside`]).
//!
//! Like the agents (and cyclictest), a probe thread that wakes after several deadlines counts
//! each of them, so one host stall weighs the same in the probe's figures as in the fleet's.
//!
//! Where the fleet's clock was placed ([`crate::host_pauses`]), each thread moves at the
//! fleet's start to the phase the placement gave it, beside the most exposed agent of its
//! core; otherwise it keeps the phase it started at.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use crossbeam::channel::{Receiver, Sender};
use hdrhistogram::serialization::{Deserializer, Serializer, V2Serializer};
use hdrhistogram::Histogram;

use crate::host_pauses::align_start;
use crate::rt;

/// How the probe runs: the fleet's settings.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProbeSettings {
    /// The fleet's wall period.
    pub period_ns: u64,
    /// How many threads (one per core of the fleet).
    pub threads: usize,
    /// Spread round robin over these cores, as the agents are (empty: not pinned).
    pub cores: Vec<usize>,
    /// SCHED_FIFO at this priority ([`priority_beside`] of the fleet's).
    pub realtime_priority: Option<i32>,
    /// Each thread hands over its histogram this often.
    pub report_interval: Duration,
}

impl ProbeSettings {
    /// The probe beside a fleet of wall period `period_ns` spread over `cores`, its agents at
    /// `fleet_priority`: one thread per core ([`priority_beside`] theirs), handing over its
    /// histograms every `report_interval`.
    pub fn beside_fleet(
        period_ns: u64,
        cores: &[usize],
        fleet_priority: Option<i32>,
        report_interval: Duration,
    ) -> Self {
        Self {
            period_ns,
            threads: cores.len().max(1),
            cores: cores.to_vec(),
            realtime_priority: priority_beside(fleet_priority),
            report_interval,
        }
    }
}

/// The probe's SCHED_FIFO priority beside a fleet at `fleet_priority`: one above, so that the
/// probe measures what the host does to a real-time thread (interrupts, the hypervisor,
/// tasks above the fleet) and not the fleet's own run queue. At the fleet's priority it waited
/// behind 64 agents (p99 13.6 ms where the agents had 0.45 ms), and behind an agent burning
/// its core it took the agent's fault for a stall of the host.
pub fn priority_beside(fleet_priority: Option<i32>) -> Option<i32> {
    fleet_priority.map(|priority| (priority + 1).min(99))
}

/// One probe thread's wake-up lateness over one report interval (ns).
pub struct ProbeInterval {
    /// The thread's index: its core is slot `thread` of the fleet's cores.
    pub thread: usize,
    pub lateness_ns: Histogram<u64>,
}

/// The running probe; dropping it stops and joins its threads.
pub struct Probe {
    stop: Arc<AtomicBool>,
    restart: Arc<AtomicBool>,
    restart_ns: Arc<AtomicU64>,
    /// Per thread, its phase from the restart (`NOT_PLACED`: where it is).
    restart_phases_ns: Arc<[AtomicU64]>,
    threads: Vec<JoinHandle<()>>,
    intervals: Receiver<ProbeInterval>,
    /// What could not be applied (a core, the priority), said once.
    pub not_applied: Vec<String>,
}

/// Why the probe could not start.
#[derive(Debug, thiserror::Error)]
pub enum ProbeError {
    #[error("cannot start a probe thread: {0}")]
    Spawn(#[source] std::io::Error),
    #[error("cannot size the probe's histogram: {0}")]
    Histogram(#[from] hdrhistogram::CreationError),
}

/// Start the probe's threads.
pub fn start(settings: &ProbeSettings) -> Result<Probe, ProbeError> {
    let stop = Arc::new(AtomicBool::new(false));
    let restart = Arc::new(AtomicBool::new(false));
    let restart_ns = Arc::new(AtomicU64::new(0));
    let thread_count = settings.threads.max(1);
    let restart_phases_ns: Arc<[AtomicU64]> = (0..thread_count)
        .map(|_| AtomicU64::new(NOT_PLACED))
        .collect();
    let (to_reader, intervals) = crossbeam::channel::unbounded();
    let (to_probe, not_applied_rx) = crossbeam::channel::unbounded::<String>();
    let mut threads = Vec::with_capacity(settings.threads);
    for index in 0..thread_count {
        let core = rt::core_slot(&settings.cores, index).map(|slot| settings.cores[slot]);
        let histogram = Histogram::new_with_bounds(1, 60_000_000_000, 3)?;
        let thread = ProbeThread {
            period_ns: settings.period_ns.max(1),
            report_ns: settings.report_interval.as_nanos().max(1) as u64,
            thread: index,
            core,
            realtime_priority: settings.realtime_priority,
            stop: stop.clone(),
            restart: restart.clone(),
            restart_ns: restart_ns.clone(),
            restart_phases_ns: restart_phases_ns.clone(),
            restarted: false,
            to_reader: to_reader.clone(),
            not_applied: to_probe.clone(),
            histogram,
        };
        let handle = std::thread::Builder::new()
            .name(format!("probe-{index}"))
            .spawn(move || thread.run())
            .map_err(ProbeError::Spawn)?;
        threads.push(handle);
    }
    drop(to_probe);
    // Each thread says at once what it could not apply.
    std::thread::sleep(Duration::from_millis(20));
    let mut not_applied: Vec<String> = not_applied_rx.try_iter().collect();
    not_applied.sort();
    not_applied.dedup();
    Ok(Probe {
        stop,
        restart,
        restart_ns,
        restart_phases_ns,
        threads,
        intervals,
        not_applied,
    })
}

/// A thread's restart phase when the fleet's clock was not placed.
const NOT_PLACED: u64 = u64::MAX;

impl Probe {
    /// Forget what was measured so far and count the report intervals from `start_ns`
    /// (CLOCK_MONOTONIC): each thread empties its histogram at its first wake-up after the call,
    /// so the probe's intervals line up with the fleet's (whose agents count theirs from the
    /// fleet's start). With `phases_ns` (the placement's `probe_phases_ns`, one per core slot),
    /// thread k then wakes `phases_ns[k]` after each of the fleet's ticks.
    pub fn restart(&self, start_ns: u64, phases_ns: Option<&[u64]>) {
        for (thread, phase) in self.restart_phases_ns.iter().enumerate() {
            let placed = phases_ns.and_then(|phases| phases.get(thread).copied());
            phase.store(placed.unwrap_or(NOT_PLACED), Ordering::Relaxed);
        }
        self.restart_ns.store(start_ns, Ordering::Relaxed);
        self.restart.store(true, Ordering::Release);
        let _ = self.take();
    }

    /// Every interval handed over since the last call, merged per thread (index = thread,
    /// None for a thread that handed nothing over). Kept apart because one core's stall hits
    /// only that core's agents: merged over two threads, a 100 ms stall of one core weighed
    /// half as much in the probe's p99 as in the p99 of an agent on that core (probe 98 us
    /// where the agent had 4.4 ms, and the soak blamed the fleet).
    pub fn take_per_thread(&self) -> Vec<Option<Histogram<u64>>> {
        let mut per_thread: Vec<Option<Histogram<u64>>> = Vec::new();
        per_thread.resize_with(self.threads.len(), || None);
        for interval in self.intervals.try_iter() {
            if interval.thread >= per_thread.len() {
                per_thread.resize_with(interval.thread + 1, || None);
            }
            merge_into(&mut per_thread[interval.thread], interval.lateness_ns);
        }
        per_thread
    }

    /// Every interval handed over since the last call, all threads merged.
    pub fn take(&self) -> Option<Histogram<u64>> {
        let mut merged = None;
        for histogram in self.take_per_thread().into_iter().flatten() {
            merge_into(&mut merged, histogram);
        }
        merged
    }
}

/// The probe's overruns in `lateness_ns`: wake-ups later than one period, the host's own
/// counterpart of the fleet's deadline overruns (each missed deadline counted, as the agents
/// count theirs), to the histogram's resolution (0.1 %).
pub fn overruns(lateness_ns: &Histogram<u64>, period_ns: u64) -> u64 {
    lateness_ns.count_between(period_ns.saturating_add(1), u64::MAX)
}

/// Why a probe's lateness file could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum ProbeFileError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: not a probe's lateness file: {message}", path.display())]
    Format { path: PathBuf, message: String },
}

/// The file's first bytes, before the histogram in HdrHistogram's V2 encoding.
const LATENESS_FILE_MAGIC: &[u8] = b"QFPROBE1";

/// Write a probe's wake-up lateness to `path`: how the probe beside another host's agents
/// comes home with their timing files.
pub fn write_lateness(path: &Path, lateness_ns: &Histogram<u64>) -> Result<(), ProbeFileError> {
    let mut bytes = LATENESS_FILE_MAGIC.to_vec();
    V2Serializer::new()
        .serialize(lateness_ns, &mut bytes)
        .map_err(|e| ProbeFileError::Format {
            path: path.to_path_buf(),
            message: format!("{e:?}"),
        })?;
    std::fs::write(path, bytes).map_err(|source| ProbeFileError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Read back what [`write_lateness`] wrote.
pub fn read_lateness(path: &Path) -> Result<Histogram<u64>, ProbeFileError> {
    let bytes = std::fs::read(path).map_err(|source| ProbeFileError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let format = |message: String| ProbeFileError::Format {
        path: path.to_path_buf(),
        message,
    };
    let encoded = bytes
        .strip_prefix(LATENESS_FILE_MAGIC)
        .ok_or_else(|| format("bad magic".to_string()))?;
    Deserializer::new()
        .deserialize(&mut &encoded[..])
        .map_err(|e| format(format!("{e:?}")))
}

/// The first deadline after `now_ns` that lies `phase_ns` after a tick of a clock that
/// started at `start_ns` with `period_ns`.
fn first_placed_deadline(now_ns: u64, start_ns: u64, phase_ns: u64, period_ns: u64) -> u64 {
    let phase_in_period_ns = (start_ns % period_ns + phase_ns % period_ns) % period_ns;
    align_start(now_ns + 1, period_ns, phase_in_period_ns)
}

fn merge_into(all: &mut Option<Histogram<u64>>, more: Histogram<u64>) {
    match all {
        // Same bounds on every thread: adding cannot fail.
        Some(all) => {
            let _ = all.add(&more);
        }
        None => *all = Some(more),
    }
}

impl Probe {
    /// Stop the threads and return everything not taken yet, merged.
    pub fn stop(mut self) -> Option<Histogram<u64>> {
        self.stop.store(true, Ordering::Relaxed);
        // The threads end within a period; their last intervals are then in the channel.
        for thread in self.threads.drain(..) {
            let _ = thread.join();
        }
        self.take()
    }
}

impl Drop for Probe {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for thread in self.threads.drain(..) {
            let _ = thread.join();
        }
    }
}

struct ProbeThread {
    thread: usize,
    period_ns: u64,
    report_ns: u64,
    core: Option<usize>,
    realtime_priority: Option<i32>,
    stop: Arc<AtomicBool>,
    restart: Arc<AtomicBool>,
    restart_ns: Arc<AtomicU64>,
    restart_phases_ns: Arc<[AtomicU64]>,
    /// This thread already emptied its histogram for the last restart.
    restarted: bool,
    to_reader: Sender<ProbeInterval>,
    not_applied: Sender<String>,
    histogram: Histogram<u64>,
}

impl ProbeThread {
    fn run(mut self) {
        for e in rt::set_up_timed_thread(self.core, self.realtime_priority) {
            let _ = self.not_applied.send(format!("probe: {e}"));
        }
        drop(self.not_applied);
        let start_ns = rt::monotonic_ns();
        let mut deadline_ns = start_ns + self.period_ns;
        let mut report_at_ns = start_ns + self.report_ns;
        while !self.stop.load(Ordering::Relaxed) {
            rt::sleep_until_ns(deadline_ns);
            let now_ns = rt::monotonic_ns();
            if !self.restarted && self.restart.load(Ordering::Acquire) {
                self.restarted = true;
                self.histogram.reset();
                let start_ns = self.restart_ns.load(Ordering::Relaxed);
                // The first boundary after now, counted from the fleet's start.
                let since_ns = now_ns.saturating_sub(start_ns);
                report_at_ns = start_ns + (since_ns / self.report_ns + 1) * self.report_ns;
                let phase_ns = self
                    .restart_phases_ns
                    .get(self.thread)
                    .map_or(NOT_PLACED, |phase| phase.load(Ordering::Relaxed));
                if phase_ns != NOT_PLACED {
                    // Sleep to the placed phase; nothing is measured until then.
                    deadline_ns = first_placed_deadline(now_ns, start_ns, phase_ns, self.period_ns);
                    continue;
                }
                deadline_ns = now_ns;
            }
            self.histogram
                .saturating_record(now_ns.saturating_sub(deadline_ns).max(1));
            deadline_ns += self.period_ns;
            if now_ns >= report_at_ns {
                let full = self.histogram.clone();
                self.histogram.reset();
                if self
                    .to_reader
                    .send(ProbeInterval {
                        thread: self.thread,
                        lateness_ns: full,
                    })
                    .is_err()
                {
                    return;
                }
                report_at_ns += self.report_ns;
            }
        }
        let _ = self.to_reader.send(ProbeInterval {
            thread: self.thread,
            lateness_ns: self.histogram,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_overrun_is_a_wake_up_later_than_one_period() {
        let mut lateness = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).expect("bounds");
        for late_ns in [10_000, 990_000, 1_010_000, 120_000_000] {
            lateness.record(late_ns).expect("within bounds");
        }
        // 0.99 ms late still met the next deadline; 1.01 ms and 120 ms did not.
        assert_eq!(overruns(&lateness, 1_000_000), 2);
        assert_eq!(overruns(&lateness, 200_000_000), 0);
    }

    #[test]
    fn a_lateness_file_reads_back_what_was_written_and_refuses_another_file() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("host-b.probe");
        let mut lateness = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).expect("bounds");
        for late_ns in [12_000, 15_000, 2_500_000] {
            lateness.record(late_ns).expect("within bounds");
        }
        write_lateness(&path, &lateness).expect("write");
        let read = read_lateness(&path).expect("read");
        assert_eq!(read, lateness);
        assert_eq!(overruns(&read, 1_000_000), 1);
        std::fs::write(&path, b"QFTIMING2 not a probe").expect("overwrite");
        let error = read_lateness(&path).expect_err("another file");
        assert!(error.to_string().contains("bad magic"), "{error}");
    }

    #[test]
    fn a_placed_thread_wakes_its_phase_after_every_tick_of_the_fleet() {
        let period_ns = 1_000_000;
        let start_ns = 5_000_123_456;
        for now_ns in [
            start_ns - 3,
            start_ns + 10,
            start_ns + 299_999,
            start_ns + 7_654_321,
        ] {
            let deadline_ns = first_placed_deadline(now_ns, start_ns, 300_000, period_ns);
            assert!(deadline_ns > now_ns && deadline_ns <= now_ns + period_ns);
            assert_eq!(
                (deadline_ns - start_ns + period_ns) % period_ns,
                300_000,
                "{now_ns}"
            );
        }
        // Exactly at a placed deadline: the next one.
        let at_ns = start_ns + 300_000;
        assert_eq!(
            first_placed_deadline(at_ns, start_ns, 300_000, period_ns),
            at_ns + period_ns
        );
    }
}
