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

/// Pin the calling thread to `core`. The `CoreId` is built from the number because a child
/// of a pinned parent cannot list the other cores.
pub fn pin_to_core(core: usize) -> Result<(), SettingError> {
    if core_affinity::set_for_current(core_affinity::CoreId { id: core }) {
        Ok(())
    } else {
        Err(SettingError::Pin(core))
    }
}

/// Settings asked for with `--rt`, and what became of each.
pub struct RealtimeGuard {
    /// Held open: the request lasts as long as the file is open.
    _dma_latency: Option<File>,
    pub report: Vec<String>,
}

/// Ask for SCHED_FIFO at `priority`, lock all memory, and hold `/dev/cpu_dma_latency` at 0
/// (keeps idle cores out of deep sleep states, as cyclictest does).
pub fn apply_realtime(priority: i32) -> RealtimeGuard {
    let mut report = Vec::new();
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: valid sched_param for the calling process.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
        report.push(format!("SCHED_FIFO priority {priority}: applied"));
    } else {
        report.push(format!(
            "SCHED_FIFO priority {priority}: NOT applied ({})",
            std::io::Error::last_os_error()
        ));
    }
    // SAFETY: mlockall takes flags only.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
        report.push("mlockall: applied".to_string());
    } else {
        report.push(format!(
            "mlockall: NOT applied ({})",
            std::io::Error::last_os_error()
        ));
    }
    let dma_latency = match File::options().write(true).open("/dev/cpu_dma_latency") {
        Ok(mut file) => match file.write_all(&0i32.to_ne_bytes()) {
            Ok(()) => {
                report.push("/dev/cpu_dma_latency = 0: applied".to_string());
                Some(file)
            }
            Err(e) => {
                report.push(format!("/dev/cpu_dma_latency: NOT applied ({e})"));
                None
            }
        },
        Err(e) => {
            report.push(format!("/dev/cpu_dma_latency: NOT applied ({e})"));
            None
        }
    };
    RealtimeGuard {
        _dma_latency: dma_latency,
        report,
    }
}
