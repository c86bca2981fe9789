//! What a benchmark result was measured on: recorded with the figures so that a result can be
//! compared with another machine's.

use serde_json::{json, Value};

fn read_trimmed(path: &str) -> Option<String> {
    std::fs::read_to_string(path)
        .ok()
        .map(|s| s.trim().to_string())
}

/// Cores, CPU model, kernel, clock source, crate versions.
pub fn machine_info() -> Value {
    let cpu_model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|text| {
            text.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        });
    json!({
        // Online cores of the machine, not the ones this (possibly pinned) process may use.
        // SAFETY: sysconf has no preconditions.
        "cores": unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) },
        "cpu_model": cpu_model,
        "kernel": read_trimmed("/proc/sys/kernel/osrelease"),
        "clock_source": read_trimmed("/sys/devices/system/clocksource/clocksource0/current_clocksource"),
        "preempt_rt": read_trimmed("/sys/kernel/realtime").is_some_and(|v| v == "1"),
        "versions": {
            "quadfleet": env!("CARGO_PKG_VERSION"),
            "iceoryx2": env!("QF_VERSION_ICEORYX2"),
            "hdrhistogram": env!("QF_VERSION_HDRHISTOGRAM"),
            "nalgebra": env!("QF_VERSION_NALGEBRA"),
            "crossbeam": env!("QF_VERSION_CROSSBEAM"),
        },
    })
}
