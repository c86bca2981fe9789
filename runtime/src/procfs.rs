//! What the coordinator and the agents read of processes from Linux's /proc: one reader, so
//! that its fields are parsed by one rule (the command name in `stat` may hold spaces and
//! parentheses).

/// Which process: this one, or another by its pid.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pid {
    This,
    Of(u32),
}

impl Pid {
    fn file(self, name: &str) -> String {
        match self {
            Pid::This => format!("/proc/self/{name}"),
            Pid::Of(pid) => format!("/proc/{pid}/{name}"),
        }
    }
}

/// This process's threads: each one's thread id and name (`/proc/self/task/<tid>/comm`).
pub fn own_threads() -> Vec<(i32, String)> {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return Vec::new();
    };
    tasks
        .flatten()
        .filter_map(|task| {
            let tid = task.file_name().to_str()?.parse().ok()?;
            let name = std::fs::read_to_string(task.path().join("comm")).ok()?;
            Some((tid, name.trim_end().to_string()))
        })
        .collect()
}

/// The kernel's clock ticks per second (the unit of `stat`'s times).
pub fn clock_ticks_per_s() -> f64 {
    // SAFETY: sysconf has no preconditions.
    unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64
}

/// The fields of `/proc/<pid>/stat` after the command name, from field 3 (`state`) on: index
/// 0 here is the state, 11 utime, 12 stime, 19 the start time (proc(5) numbers them 3, 14, 15
/// and 22).
fn stat_fields(pid: Pid) -> Option<Vec<String>> {
    let text = std::fs::read_to_string(pid.file("stat")).ok()?;
    parse_stat_fields(&text)
}

fn parse_stat_fields(text: &str) -> Option<Vec<String>> {
    // The command name is in parentheses and may hold either: the last `)` ends it.
    let rest = text.rsplit_once(')')?.1;
    Some(rest.split_whitespace().map(str::to_string).collect())
}

/// The process's CPU time (user + system), in seconds.
pub fn cpu_seconds(pid: Pid) -> Option<f64> {
    let fields = stat_fields(pid)?;
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) / clock_ticks_per_s())
}

/// Seconds since the process started, to the clock tick.
pub fn process_age_s(pid: Pid) -> Option<f64> {
    let start_ticks: f64 = stat_fields(pid)?.get(19)?.parse().ok()?;
    let uptime: f64 = std::fs::read_to_string("/proc/uptime")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()?;
    Some(uptime - start_ticks / clock_ticks_per_s())
}

/// The value of `key` in `/proc/<pid>/status` (`VmRSS`, `CapEff`, ...), without the unit's
/// spacing: `"1234 kB"` for `VmRSS`.
pub fn status_field(pid: Pid, key: &str) -> Option<String> {
    let text = std::fs::read_to_string(pid.file("status")).ok()?;
    parse_status_field(&text, key)
}

fn parse_status_field(text: &str, key: &str) -> Option<String> {
    text.lines().find_map(|line| {
        let (name, value) = line.split_once(':')?;
        (name == key).then(|| value.trim().to_string())
    })
}

/// A memory figure of `/proc/<pid>/status` in KiB (`VmRSS`, `VmHWM`).
pub fn status_kib(pid: Pid, key: &str) -> Option<u64> {
    status_field(pid, key)?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// How many file descriptors the process holds open.
pub fn open_fds(pid: Pid) -> Option<u64> {
    Some(std::fs::read_dir(pid.file("fd")).ok()?.count() as u64)
}

/// The time every thread of process `pid` has spent on a CPU, in seconds, to the nanosecond
/// (`/proc/<pid>/task/*/schedstat`; `stat`'s times count whole clock ticks, 10 ms here, which
/// over a second of 64 agents is as large as what they used).
pub fn on_cpu_seconds(pid: Pid) -> Option<f64> {
    let tasks = std::fs::read_dir(pid.file("task")).ok()?;
    let mut on_cpu_ns = 0u64;
    for task in tasks.flatten() {
        let Ok(text) = std::fs::read_to_string(task.path().join("schedstat")) else {
            continue;
        };
        on_cpu_ns += text.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(on_cpu_ns as f64 * 1e-9)
}

/// The time `cores` (every core when empty) spent idle since boot, in seconds (`/proc/stat`:
/// idle and iowait, which the kernel keeps to the microsecond on a tickless core, where its
/// busy times are sampled at its ticks and miss a core's short wake-ups), and how many cores
/// that was.
pub fn cores_idle_seconds(cores: &[usize]) -> Option<(f64, usize)> {
    let text = std::fs::read_to_string("/proc/stat").ok()?;
    parse_cores_idle(&text, cores).map(|(ticks, count)| (ticks / clock_ticks_per_s(), count))
}

fn parse_cores_idle(text: &str, cores: &[usize]) -> Option<(f64, usize)> {
    let mut idle = 0.0;
    let mut counted = 0;
    for line in text.lines() {
        let mut fields = line.split_whitespace();
        let Some(core) = fields.next().and_then(|name| name.strip_prefix("cpu")) else {
            continue;
        };
        // `cpu` alone is the sum of them all.
        let Ok(core) = core.parse::<usize>() else {
            continue;
        };
        if !cores.is_empty() && !cores.contains(&core) {
            continue;
        }
        let times: Vec<f64> = fields.filter_map(|f| f.parse().ok()).collect();
        // user nice system idle iowait ...
        idle += times.get(3).copied().unwrap_or(0.0) + times.get(4).copied().unwrap_or(0.0);
        counted += 1;
    }
    (counted > 0).then_some((idle, counted))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn idle_time_counts_the_named_cores_idle_and_waiting() {
        let text = "cpu  300 0 100 900 9 0 0 10 0 0\n\
                    cpu0 100 0 50 400 9 0 0 5 0 0\n\
                    cpu1 200 0 50 500 0 1 2 5 0 0\n\
                    intr 12345\n";
        assert_eq!(parse_cores_idle(text, &[0]), Some((409.0, 1)));
        assert_eq!(parse_cores_idle(text, &[]), Some((909.0, 2)));
        assert_eq!(parse_cores_idle(text, &[7]), None);
        assert!(cores_idle_seconds(&[]).is_some_and(|(_, cores)| cores > 0));
    }

    #[test]
    fn a_command_name_with_spaces_and_parentheses_does_not_shift_the_fields() {
        let text = "42 (my (odd) name) S 1 42 42 0 -1 4194304 100 0 0 0 250 50 0 0 20 0 1 0 \
                    12345 1000 100";
        let fields = parse_stat_fields(text).expect("fields");
        assert_eq!(fields[0], "S");
        assert_eq!(fields[11], "250");
        assert_eq!(fields[12], "50");
        assert_eq!(fields[19], "12345");
    }

    #[test]
    fn status_fields_are_found_by_their_whole_key() {
        let text =
            "Name:\tagent\nVmHWM:\t   2048 kB\nVmRSS:\t   1024 kB\nCapEff:\t0000000000004000\n";
        assert_eq!(
            parse_status_field(text, "VmRSS").as_deref(),
            Some("1024 kB")
        );
        assert_eq!(
            parse_status_field(text, "CapEff").as_deref(),
            Some("0000000000004000")
        );
        assert_eq!(parse_status_field(text, "Vm"), None);
    }

    #[test]
    fn this_process_reads_itself() {
        assert!(status_kib(Pid::This, "VmRSS").is_some_and(|kib| kib > 0));
        assert!(open_fds(Pid::This).is_some_and(|fds| fds > 0));
        assert!(cpu_seconds(Pid::This).is_some());
        assert!(on_cpu_seconds(Pid::This).is_some_and(|s| s > 0.0));
        assert!(process_age_s(Pid::This).is_some_and(|s| s >= 0.0));
    }
}
