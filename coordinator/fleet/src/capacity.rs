//! Whether a realtime fleet fits its cores, said within a second of flying: this host's agents'
//! CPU per wake-up times the agents times the rate, against the cores less what else ran on
//! them, the cores' idle time and the agents' own time being what they could have had
//! ([`Capacity`]). The measure runs on a thread of its own so that the coordinator's loop
//! reads nothing of /proc: the loop only leaves its agents' wake-up count (the sum of their
//! states' sequence numbers, one per published state) where the thread reads it.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use crossbeam::channel::{Receiver, TryRecvError};
use ipc_types::AgentStateMsg;
use records::summary::Capacity;
use runtime::{procfs, rt};

/// The measure starts this long after the fleet's start (the agents' first ticks fault pages
/// in and fill caches) ...
const SETTLE: Duration = Duration::from_millis(200);
/// ... and lasts this long: the line comes within a second of flying, later where this
/// thread waits for a core.
const WINDOW: Duration = Duration::from_millis(800);

/// The measure of one run, from the fleet's start until it is taken.
pub(super) struct CapacityWatch {
    /// Which agents (by index) fly on this host: only their CPU can be read here.
    here: Vec<bool>,
    wake_ups: Arc<AtomicU64>,
    result: Receiver<Capacity>,
    measured: Option<Capacity>,
}

impl CapacityWatch {
    /// Start measuring the agents `pids` (this host's, `here` by index) on `cores` (every
    /// online core when empty) at `rate_hz` wall ticks a second, from the fleet's start at
    /// `start_ns`, the measuring thread at SCHED_FIFO `fifo_priority` where given and
    /// permitted. `None` when the thread cannot start: the run flies without the measure.
    pub(super) fn start(
        start_ns: u64,
        pids: Vec<u32>,
        here: Vec<bool>,
        cores: Vec<usize>,
        rate_hz: f64,
        fifo_priority: Option<i32>,
    ) -> Option<Self> {
        let wake_ups = Arc::new(AtomicU64::new(0));
        let (to_loop, result) = crossbeam::channel::bounded(1);
        let counted = wake_ups.clone();
        let spawned = std::thread::Builder::new()
            .name("capacity".to_string())
            .spawn(move || {
                // Above the agents, as the probe: a fleet over its cores would otherwise keep
                // this thread from the reads that say so (without permission it runs as it is).
                if let Some(priority) = fifo_priority {
                    let _ = rt::set_fifo_priority(priority);
                }
                let at = |offset: Duration| start_ns + offset.as_nanos() as u64;
                rt::sleep_until_ns(at(SETTLE));
                let Some(before) = Sample::take(&pids, &cores, &counted) else {
                    return;
                };
                // A whole window from the first read, not to a fixed instant: on a loaded host
                // this thread, at normal priority below the agents, woke 0.7-0.8 s late, and a
                // window cut to 0.0-0.1 s said 16 agents needed 1.9 us a tick.
                rt::sleep_until_ns(before.at_ns + WINDOW.as_nanos() as u64);
                let after = Sample::take(&pids, &cores, &counted);
                if let Some(capacity) = after.and_then(|after| after.since(&before, rate_hz)) {
                    let _ = to_loop.try_send(capacity);
                }
            });
        if let Err(error) = spawned {
            eprintln!("warning: the fleet's capacity is not measured: {error}");
            return None;
        }
        Some(Self {
            here,
            wake_ups,
            result,
            measured: None,
        })
    }

    /// The loop's part, once an iteration: this host's agents' wake-ups so far.
    pub(super) fn count(&self, latest: &[Option<AgentStateMsg>]) {
        let wake_ups = latest
            .iter()
            .zip(&self.here)
            .filter(|(_, here)| **here)
            .filter_map(|(state, _)| state.as_ref())
            .map(|state| state.sequence)
            .sum();
        self.wake_ups.store(wake_ups, Ordering::Relaxed);
    }

    /// The measure, the first time it is asked for once it came.
    pub(super) fn take_new(&mut self) -> Option<Capacity> {
        if self.measured.is_some() {
            return None;
        }
        match self.result.try_recv() {
            Ok(capacity) => {
                self.measured = Some(capacity);
                Some(capacity)
            }
            Err(TryRecvError::Empty | TryRecvError::Disconnected) => None,
        }
    }

    /// The measure, if it came.
    pub(super) fn measured(&self) -> Option<Capacity> {
        self.measured
    }
}

/// What the measure reads at one instant.
struct Sample {
    at_ns: u64,
    agents_cpu_s: f64,
    agents: usize,
    wake_ups: u64,
    cores_idle_s: f64,
    cores: usize,
}

impl Sample {
    fn take(pids: &[u32], cores: &[usize], wake_ups: &AtomicU64) -> Option<Sample> {
        let (cores_idle_s, core_count) = procfs::cores_idle_seconds(cores)?;
        let cpu: Vec<f64> = pids
            .iter()
            .filter_map(|&pid| procfs::on_cpu_seconds(procfs::Pid::Of(pid)))
            .collect();
        Some(Sample {
            at_ns: rt::monotonic_ns(),
            agents_cpu_s: cpu.iter().sum(),
            agents: cpu.len(),
            wake_ups: wake_ups.load(Ordering::Relaxed),
            cores_idle_s,
            cores: core_count,
        })
    }

    /// The capacity measured between `before` and this sample.
    fn since(&self, before: &Sample, rate_hz: f64) -> Option<Capacity> {
        // An agent that ended or restarted between the two reads is not measured alike.
        if self.agents != before.agents {
            return None;
        }
        Capacity::measured(
            self.agents,
            rate_hz,
            self.at_ns.saturating_sub(before.at_ns) as f64 * 1e-9,
            self.agents_cpu_s - before.agents_cpu_s,
            self.wake_ups.saturating_sub(before.wake_ups),
            self.cores,
            self.cores_idle_s - before.cores_idle_s,
        )
    }
}
