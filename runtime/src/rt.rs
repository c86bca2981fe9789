//! The clock, the sleep on absolute deadlines, termination signals and the optional real-time
//! settings of a process. Each setting that cannot be applied is reported, not skipped.

use std::fs::File;
use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};

/// CLOCK_MONOTONIC now, in nanoseconds.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleep until the CLOCK_MONOTONIC instant `deadline_ns` (`clock_nanosleep` with
/// `TIMER_ABSTIME`, so lateness does not accumulate). Returns early on a signal.
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: plain syscall with a valid timespec; no remaining-time output for ABSTIME.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        )
    };
}

static TERMINATION_REQUESTED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_termination_signal(_: libc::c_int) {
    TERMINATION_REQUESTED.store(true, Ordering::SeqCst);
}

/// Route SIGINT and SIGTERM to a flag the loops poll ([`termination_requested`]).
pub fn install_termination_handler() {
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        let handler = on_termination_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
        libc::signal(libc::SIGINT, handler);
        libc::signal(libc::SIGTERM, handler);
    }
}

/// Give SIGINT and SIGTERM back their default action (end the process), for work after a run
/// whose records are on disk that polls no flag, such as drawing plots: Ctrl-C stops it.
pub fn restore_default_termination() {
    // SAFETY: resetting a signal's disposition to its default.
    unsafe {
        libc::signal(libc::SIGINT, libc::SIG_DFL);
        libc::signal(libc::SIGTERM, libc::SIG_DFL);
    }
}

pub fn termination_requested() -> bool {
    TERMINATION_REQUESTED.load(Ordering::SeqCst)
}

static COORDINATOR_LOST: AtomicBool = AtomicBool::new(false);

extern "C" fn on_parent_death(_: libc::c_int) {
    COORDINATOR_LOST.store(true, Ordering::SeqCst);
}

/// Say that the coordinator is gone (its process died, or its iceoryx2 node did).
pub fn note_coordinator_lost() {
    COORDINATOR_LOST.store(true, Ordering::SeqCst);
}

/// Whether the coordinator is known to be gone: the loops then hold the vehicle and exit.
pub fn coordinator_lost() -> bool {
    COORDINATOR_LOST.load(Ordering::Relaxed)
}

/// A process setting that could not be applied.
#[derive(Debug, thiserror::Error)]
pub enum SettingError {
    #[error("parent-death signal: {0}")]
    ParentDeathSignal(#[source] std::io::Error),
    #[error("parent-death signal: the parent is already gone")]
    ParentGone,
    #[error("timer slack: {0}")]
    TimerSlack(#[source] std::io::Error),
    #[error("pinning to core {0} failed")]
    Pin(usize),
    #[error("SCHED_OTHER: {0}")]
    Other(#[source] std::io::Error),
    #[error("SCHED_FIFO priority {priority}: {source}")]
    Fifo {
        priority: i32,
        source: std::io::Error,
    },
}

/// SCHED_FIFO at `priority` for the calling thread.
pub fn set_fifo_priority(priority: i32) -> Result<(), SettingError> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: valid sched_param; pthread_self is the calling thread.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(SettingError::Fifo {
            priority,
            source: std::io::Error::from_raw_os_error(rc),
        })
    }
}

/// SCHED_FIFO at `priority` (`Some`) or back to SCHED_OTHER (`None`) for thread `tid` of this
/// process: for threads a library started, which cannot be asked to set their own.
pub fn set_thread_scheduling(tid: i32, fifo_priority: Option<i32>) -> Result<(), SettingError> {
    let (policy, priority) = match fifo_priority {
        Some(priority) => (libc::SCHED_FIFO, priority),
        None => (libc::SCHED_OTHER, 0),
    };
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: valid sched_param; a tid that is gone only makes the call fail.
    let rc = unsafe { libc::sched_setscheduler(tid, policy, &param) };
    if rc == 0 {
        return Ok(());
    }
    let source = std::io::Error::last_os_error();
    Err(match fifo_priority {
        Some(priority) => SettingError::Fifo { priority, source },
        None => SettingError::Other(source),
    })
}

/// Put the calling thread back on the normal scheduler (SCHED_OTHER): for the helper threads
/// of a SCHED_FIFO loop (compression, file writes), which must never take a core from a loop.
pub fn leave_realtime() -> Result<(), SettingError> {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: valid sched_param; pthread_self is the calling thread.
    let rc =
        unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_OTHER, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(SettingError::Other(std::io::Error::from_raw_os_error(rc)))
    }
}

/// Ask the kernel for a signal (SIGUSR1) when the parent dies, which marks the coordinator
/// lost ([`coordinator_lost`]): no agent outlives a crashed coordinator, and each first holds
/// its vehicle instead of vanishing mid-air.
pub fn exit_with_parent() -> Result<(), SettingError> {
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        let handler = on_parent_death as extern "C" fn(libc::c_int) as libc::sighandler_t;
        libc::signal(libc::SIGUSR1, handler);
    }
    // SAFETY: prctl with PR_SET_PDEATHSIG takes a signal number.
    let rc = unsafe {
        libc::prctl(
            libc::PR_SET_PDEATHSIG,
            libc::SIGUSR1 as libc::c_ulong,
            0,
            0,
            0,
        )
    };
    if rc != 0 {
        return Err(SettingError::ParentDeathSignal(
            std::io::Error::last_os_error(),
        ));
    }
    // The parent may have died before the request took effect.
    // SAFETY: getppid has no preconditions.
    if unsafe { libc::getppid() } == 1 {
        note_coordinator_lost();
        return Err(SettingError::ParentGone);
    }
    Ok(())
}

/// Set the timer slack to its minimum (1 ns) so that `clock_nanosleep` wakes on time instead
/// of up to 50 us late.
pub fn minimise_timer_slack() -> Result<(), SettingError> {
    // SAFETY: prctl with PR_SET_TIMERSLACK takes a plain integer.
    let rc = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
    if rc == 0 {
        Ok(())
    } else {
        Err(SettingError::TimerSlack(std::io::Error::last_os_error()))
    }
}

/// The slot of `cores` that the `index`-th agent or probe thread runs on: they are spread
/// round robin, so the probe thread of slot k shares its core with the agents of slot k.
/// None when nothing is pinned.
pub fn core_slot(cores: &[usize], index: usize) -> Option<usize> {
    (!cores.is_empty()).then(|| index % cores.len())
}

/// Pin the calling thread to `core`. The `CoreId` is built from the number because a child
/// of a pinned parent cannot list the other cores.
pub fn pin_to_core(core: usize) -> Result<(), SettingError> {
    if core_affinity::set_for_current(core_affinity::CoreId { id: core }) {
        Ok(())
    } else {
        Err(SettingError::Pin(core))
    }
}

/// Set up the calling thread to wake on time: timer slack 1 ns, pinned to `core` and at
/// SCHED_FIFO `fifo_priority` where given. The one setup of every thread that measures or
/// keeps a clock (an agent's loop, the host probe, the phase survey, a bench's CPU burst).
/// Every setting is tried whatever the others did; the ones that failed are returned in that
/// order, for the caller to report or to give up on.
pub fn set_up_timed_thread(core: Option<usize>, fifo_priority: Option<i32>) -> Vec<SettingError> {
    let settings = [
        Some(minimise_timer_slack()),
        core.map(pin_to_core),
        fifo_priority.map(set_fifo_priority),
    ];
    settings
        .into_iter()
        .flatten()
        .filter_map(Result::err)
        .collect()
}

/// The real-time settings of a fleet's processes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RealtimeSettings {
    /// SCHED_FIFO at this priority for the control loop.
    pub fifo_priority: Option<i32>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)` ([`lock_memory`]): a page once
    /// touched stays, so the loop takes no page fault after its first ticks.
    pub lock_memory: bool,
    /// Hold `/dev/cpu_dma_latency` at 0, which keeps idle cores out of deep sleep states (as
    /// cyclictest does). A request for the whole machine: one holder is enough.
    pub hold_cpu_dma_latency: bool,
}

impl RealtimeSettings {
    /// Every setting, SCHED_FIFO at `priority`.
    pub fn all(priority: i32) -> Self {
        Self {
            fifo_priority: Some(priority),
            lock_memory: true,
            hold_cpu_dma_latency: true,
        }
    }

    pub fn is_none(&self) -> bool {
        *self == Self::default()
    }

    /// The settings as one phrase: "SCHED_FIFO 80, mlockall, cpu_dma_latency 0" or "none".
    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        if let Some(priority) = self.fifo_priority {
            parts.push(format!("SCHED_FIFO {priority}"));
        }
        if self.lock_memory {
            parts.push("mlockall".to_string());
        }
        if self.hold_cpu_dma_latency {
            parts.push("cpu_dma_latency 0".to_string());
        }
        if parts.is_empty() {
            "none".to_string()
        } else {
            parts.join(", ")
        }
    }
}

/// Which of the settings this process may apply, found out without keeping any of them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RealtimePermission {
    /// What may be applied.
    pub permitted: RealtimeSettings,
    /// What may not, each with the reason ("SCHED_FIFO 80: Operation not permitted (needs
    /// root, CAP_SYS_NICE or an RLIMIT_RTPRIO of 80)").
    pub refused: Vec<String>,
}

/// Find out which of `wanted` this process (and the children it starts, which inherit its
/// credentials and limits) may apply: SCHED_FIFO is tried on a short-lived thread (so that
/// cgroup real-time budgets count as well as capabilities and RLIMIT_RTPRIO), memory locking
/// needs CAP_IPC_LOCK or an unlimited RLIMIT_MEMLOCK (under a finite limit `mlockall` of
/// future pages makes later allocations fail), and `/dev/cpu_dma_latency` must open for
/// writing.
pub fn realtime_permission(wanted: RealtimeSettings) -> RealtimePermission {
    let mut permitted = RealtimeSettings::default();
    let mut refused = Vec::new();
    if let Some(priority) = wanted.fifo_priority {
        let trial = std::thread::spawn(move || set_fifo_priority(priority));
        match trial.join() {
            Ok(Ok(())) => permitted.fifo_priority = Some(priority),
            Ok(Err(e)) => refused.push(format!(
                "{e} (needs root, CAP_SYS_NICE or an RLIMIT_RTPRIO of {priority})"
            )),
            Err(_) => refused.push(format!("SCHED_FIFO {priority}: the trial thread failed")),
        }
    }
    if wanted.lock_memory {
        match memory_lock_limit() {
            MemoryLock::Unlimited => permitted.lock_memory = true,
            MemoryLock::Limited(bytes) => refused.push(format!(
                "mlockall: RLIMIT_MEMLOCK is {} KiB and CAP_IPC_LOCK is missing (ulimit -l \
                 unlimited, or run as root)",
                bytes / 1024
            )),
        }
    }
    if wanted.hold_cpu_dma_latency {
        match File::options().write(true).open(CPU_DMA_LATENCY) {
            Ok(_) => permitted.hold_cpu_dma_latency = true,
            Err(e) => refused.push(format!("{CPU_DMA_LATENCY}: {e}")),
        }
    }
    RealtimePermission { permitted, refused }
}

const CPU_DMA_LATENCY: &str = "/dev/cpu_dma_latency";

enum MemoryLock {
    Unlimited,
    Limited(u64),
}

/// Whether this process may lock all its memory: CAP_IPC_LOCK (bit 14 of the effective
/// set), or no RLIMIT_MEMLOCK.
fn memory_lock_limit() -> MemoryLock {
    const CAP_IPC_LOCK: u32 = 14;
    let capable = crate::procfs::status_field(crate::procfs::Pid::This, "CapEff")
        .and_then(|bits| u64::from_str_radix(&bits, 16).ok())
        .is_some_and(|bits| bits & (1 << CAP_IPC_LOCK) != 0);
    let mut limit = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes into a valid rlimit.
    let ok = unsafe { libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut limit) } == 0;
    if capable || (ok && limit.rlim_cur == libc::RLIM_INFINITY) {
        MemoryLock::Unlimited
    } else {
        MemoryLock::Limited(limit.rlim_cur)
    }
}

/// The settings applied by [`apply_realtime`]; the `/dev/cpu_dma_latency` request lasts as
/// long as this lives.
pub struct RealtimeGuard {
    _cpu_dma_latency: Option<File>,
    /// Each setting that was asked for and could not be applied, with the reason.
    pub not_applied: Vec<String>,
}

/// Lock the pages the process touches in memory, now and from now on.
///
/// `MCL_ONFAULT` locks a page when it is first touched instead of faulting in every page
/// mapped: an agent's binary, libc and the shared segments it maps are mostly code and slots it
/// never touches. Locking them all made an agent 14.1 MiB resident at 64 agents on a ring, 7.6
/// MiB so (release build). What the loop touches is touched by its first ticks, or written
/// before them (the timing chunks, `timing::ValueChunk`), and stays: the loop's thread took no
/// page fault in 5 s of that fleet. Kernels before 4.4 have no `MCL_ONFAULT`: there every
/// mapped page is locked.
fn lock_memory() -> std::io::Result<()> {
    let lock = |flags| {
        // SAFETY: mlockall takes flags only.
        if unsafe { libc::mlockall(flags) } == 0 {
            Ok(())
        } else {
            Err(std::io::Error::last_os_error())
        }
    };
    match lock(libc::MCL_CURRENT | libc::MCL_FUTURE | libc::MCL_ONFAULT) {
        Err(error) if error.raw_os_error() == Some(libc::EINVAL) => {
            lock(libc::MCL_CURRENT | libc::MCL_FUTURE)
        }
        result => result,
    }
}

/// Apply `settings` to the calling process (SCHED_FIFO for the whole process, so call it
/// before starting threads that should not inherit it).
pub fn apply_realtime(settings: RealtimeSettings) -> RealtimeGuard {
    let mut not_applied = Vec::new();
    // Memory first, at the caller's old policy rather than at the fleet's SCHED_FIFO priority.
    if settings.lock_memory {
        if let Err(error) = lock_memory() {
            not_applied.push(format!("mlockall: {error}"));
        }
    }
    if let Some(priority) = settings.fifo_priority {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: valid sched_param for the calling process.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
            not_applied.push(format!(
                "SCHED_FIFO priority {priority}: {}",
                std::io::Error::last_os_error()
            ));
        }
    }
    let cpu_dma_latency = if settings.hold_cpu_dma_latency {
        match hold_cpu_dma_latency() {
            Ok(file) => Some(file),
            Err(e) => {
                not_applied.push(format!("{CPU_DMA_LATENCY}: {e}"));
                None
            }
        }
    } else {
        None
    };
    RealtimeGuard {
        _cpu_dma_latency: cpu_dma_latency,
        not_applied,
    }
}

fn hold_cpu_dma_latency() -> std::io::Result<File> {
    let mut file = File::options().write(true).open(CPU_DMA_LATENCY)?;
    file.write_all(&0i32.to_ne_bytes())?;
    Ok(file)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn permission_never_grants_what_was_not_asked_for() {
        let check = realtime_permission(RealtimeSettings::default());
        assert!(check.permitted.is_none());
        assert!(check.refused.is_empty());
    }

    #[test]
    fn every_wanted_setting_is_either_permitted_or_refused_with_a_reason() {
        let check = realtime_permission(RealtimeSettings::all(10));
        let granted = usize::from(check.permitted.fifo_priority.is_some())
            + usize::from(check.permitted.lock_memory)
            + usize::from(check.permitted.hold_cpu_dma_latency);
        assert_eq!(granted + check.refused.len(), 3, "{check:?}");
        assert!(check.refused.iter().all(|reason| reason.contains(':')));
    }

    #[test]
    fn a_timed_thread_tries_every_setting_and_returns_each_failure_in_order() {
        // Neither a core nor a priority that exists (a core past CPU_SETSIZE would panic in
        // libc): both fail, the timer slack does not.
        let failed = std::thread::spawn(|| set_up_timed_thread(Some(1_000), Some(1_000)))
            .join()
            .expect("the setup thread panicked");
        assert!(
            matches!(
                failed.as_slice(),
                [
                    SettingError::Pin(1_000),
                    SettingError::Fifo {
                        priority: 1_000,
                        ..
                    }
                ]
            ),
            "{failed:?}"
        );
        let nothing_asked = std::thread::spawn(|| set_up_timed_thread(None, None))
            .join()
            .expect("the setup thread panicked");
        assert!(nothing_asked.is_empty(), "{nothing_asked:?}");
    }

    #[test]
    fn settings_describe_themselves() {
        assert_eq!(RealtimeSettings::default().describe(), "none");
        assert_eq!(
            RealtimeSettings::all(80).describe(),
            "SCHED_FIFO 80, mlockall, cpu_dma_latency 0"
        );
    }
}
