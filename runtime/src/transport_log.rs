//! iceoryx2's own log (the transport's), said briefly: its first warning or error in a line
//! of words (without the `Debug` dump of the object it came from, which iceoryx2's console
//! logger prints and which ran to thousands of characters), the rest counted, and [`summary`]
//! says how many. `QUADFLEET_ICEORYX2_LOG=all` prints every one, origin included.

use std::fmt::Arguments;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use iceoryx2_log::{Log, LogLevel};

/// The environment variable that asks for every message.
pub const ALL_VARIABLE: &str = "QUADFLEET_ICEORYX2_LOG";

/// Warnings and errors iceoryx2 logged in this process.
static SAID: AtomicU64 = AtomicU64::new(0);

/// A line of the first message is at most this long.
const LINE_CHARS: usize = 300;

/// Every message shown (`QUADFLEET_ICEORYX2_LOG=all`), read once by [`install`].
static SHOW_ALL: AtomicBool = AtomicBool::new(false);

struct Summarised;

impl Log for Summarised {
    fn log(&self, level: LogLevel, origin: Arguments, message: Arguments) {
        if level < LogLevel::Warn {
            return;
        }
        let seen = SAID.fetch_add(1, Ordering::Relaxed);
        if SHOW_ALL.load(Ordering::Relaxed) {
            eprintln!("iceoryx2 {}: {origin}: {message}", word(level));
        } else if seen == 0 {
            // The first only: formatting it allocates, which a loop may not do every tick.
            eprintln!(
                "iceoryx2 {}: {}",
                word(level),
                first_line(&message.to_string())
            );
        }
    }
}

fn word(level: LogLevel) -> &'static str {
    match level {
        LogLevel::Trace | LogLevel::Debug | LogLevel::Info => "note",
        LogLevel::Warn => "warning",
        LogLevel::Error | LogLevel::Fatal => "error",
    }
}

/// The message's first line, cut at [`LINE_CHARS`].
fn first_line(message: &str) -> String {
    let line = message.lines().next().unwrap_or_default();
    match line.char_indices().nth(LINE_CHARS) {
        Some((at, _)) => format!("{} ...", &line[..at]),
        None => line.to_string(),
    }
}

/// Take iceoryx2's log over, before anything of iceoryx2 logs (once per process; later calls
/// change nothing).
pub fn install() {
    let all = std::env::var(ALL_VARIABLE).is_ok_and(|v| v == "all");
    if iceoryx2_log::set_logger(&Summarised) {
        SHOW_ALL.store(all, Ordering::Relaxed);
    }
}

/// Run a process's `body` with iceoryx2's log taken over, then say how many of its messages
/// were not shown: the frame of the coordinator's and the agent's `main`.
pub fn said_briefly<T>(body: impl FnOnce() -> T) -> T {
    install();
    let result = body();
    if let Some(line) = summary() {
        eprintln!("{line}");
    }
    result
}

/// How many of iceoryx2's warnings and errors were counted and not shown, in a line; `None`
/// when every one was shown.
pub fn summary() -> Option<String> {
    let said = SAID.load(Ordering::Relaxed);
    (said > 1 && !SHOW_ALL.load(Ordering::Relaxed)).then(|| {
        format!(
            "iceoryx2 logged {} more warnings or errors after the first (not shown; \
             {ALL_VARIABLE}=all shows them)",
            said - 1
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_line_is_cut_and_keeps_its_words() {
        assert_eq!(first_line("short\nsecond"), "short");
        let long = "x".repeat(LINE_CHARS + 50);
        let cut = first_line(&long);
        assert!(cut.ends_with(" ..."));
        assert_eq!(cut.chars().count(), LINE_CHARS + 4);
    }

    /// Through iceoryx2's own macros: notes are let go, warnings and errors counted, and the
    /// summary says how many were not shown.
    #[test]
    fn iceoryx2_warnings_are_counted_after_the_first() {
        #[derive(Debug)]
        struct Origin {
            _dump: [u64; 64],
        }
        // After the one change of the log level a process makes (in its first node), so that
        // no test beside this one filters these messages out meanwhile.
        crate::transport::quiet_global_config();
        install();
        let before = SAID.load(Ordering::Relaxed);
        iceoryx2_log::info!("a note");
        assert_eq!(SAID.load(Ordering::Relaxed), before);
        for _ in 0..3 {
            iceoryx2_log::warn!(from Origin { _dump: [7; 64] }, "a warning");
        }
        iceoryx2_log::error!("an error");
        assert_eq!(SAID.load(Ordering::Relaxed), before + 4);
        let summary = summary().expect("more than one");
        assert!(
            summary.starts_with(&format!("iceoryx2 logged {} more", before + 3)),
            "{summary}"
        );
    }
}
