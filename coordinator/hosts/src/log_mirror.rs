//! The other hosts' agents' interval logs, copied into this run's timing directory while the
//! fleet flies: what follows those logs here (a soak's interval lines, the live view's timing
//! series) then sees every host's agents as it sees this host's. At the end the hosts send
//! their whole files ([`super::remote::RemoteFleet::stop`]), which replace these copies.

use std::collections::BTreeMap;
use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crosshost::control::{self, HostReply, HostRequest, LogPart};
use crosshost::session::Session;

/// How often every host is asked. The soak reads its interval lines 300 ms after each
/// interval's end: a line a host's agent wrote is here well before that.
const MIRROR_PERIOD: Duration = Duration::from_millis(100);
/// How long a host has to answer one question; a host that does not (gone, cut off) is asked
/// again next round, from where its copies stand.
const ANSWER_TIMEOUT: Duration = Duration::from_secs(1);

/// What the mirror asks the hosts with, and where it writes.
pub(crate) struct MirrorPlan {
    pub session: Session,
    pub hosts: Vec<String>,
    pub fleet: String,
    pub flight_key: String,
    pub timing_dir: PathBuf,
}

/// The thread that keeps the copies, until dropped.
pub(crate) struct LogMirror {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl LogMirror {
    pub(crate) fn start(plan: MirrorPlan) -> std::io::Result<LogMirror> {
        let stop = Arc::new(AtomicBool::new(false));
        let stop_seen = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("log-mirror".to_string())
            .spawn(move || mirror(&plan, &stop_seen))?;
        Ok(LogMirror {
            stop,
            thread: Some(thread),
        })
    }
}

impl Drop for LogMirror {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn mirror(plan: &MirrorPlan, stop: &AtomicBool) {
    // Per host, the length of each of its logs copied here so far.
    let mut held: Vec<BTreeMap<String, u64>> = vec![BTreeMap::new(); plan.hosts.len()];
    let mut next_round = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        next_round += MIRROR_PERIOD;
        // Every host asked at once, the answers read as they come.
        let asked: Vec<_> = plan
            .hosts
            .iter()
            .zip(&held)
            .enumerate()
            .filter_map(|(index, (host, copied))| {
                let request = HostRequest::IntervalLogs {
                    fleet: plan.fleet.clone(),
                    flight_key: plan.flight_key.clone(),
                    held: copied.iter().map(|(n, l)| (n.clone(), *l)).collect(),
                };
                control::ask_later(&plan.session, host, &request, ANSWER_TIMEOUT)
                    .ok()
                    .map(|pending| (index, pending))
            })
            .collect();
        for (index, pending) in asked {
            if let Ok(HostReply::IntervalLogs { parts }) = pending.wait() {
                for part in parts {
                    copy_part(&plan.timing_dir, &mut held[index], part);
                }
            }
        }
        std::thread::sleep(next_round.saturating_duration_since(Instant::now()));
    }
}

/// Write `part` into its file at its place, if it continues what is held of that log.
fn copy_part(timing_dir: &Path, held: &mut BTreeMap<String, u64>, part: LogPart) {
    // Only an agent's interval log, by the one rule that names them (no path, no other file).
    if records::parse_timing_file(&part.name, "hlog").is_none() {
        return;
    }
    let copied = held.get(&part.name).copied().unwrap_or(0);
    if part.from != copied {
        return;
    }
    let written = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(timing_dir.join(&part.name))
        .and_then(|mut file| {
            file.seek(SeekFrom::Start(part.from))?;
            file.write_all(part.text.as_bytes())
        });
    // A copy that could not be written is asked for again next round.
    if written.is_ok() {
        held.insert(part.name, copied + part.text.len() as u64);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn part(name: &str, from: u64, text: &str) -> LogPart {
        LogPart {
            name: name.to_string(),
            from,
            text: text.to_string(),
        }
    }

    /// Parts that continue the copy are appended; one from elsewhere in the file (an answer
    /// to an older question) and names that are not an agent's log are left out.
    #[test]
    fn a_log_is_copied_part_by_part_and_only_where_it_continues() {
        let dir = tempfile::tempdir().expect("temp dir");
        let mut held = BTreeMap::new();
        copy_part(dir.path(), &mut held, part("agent-4.hlog", 0, "#one\n"));
        copy_part(dir.path(), &mut held, part("agent-4.hlog", 0, "#one\n"));
        copy_part(dir.path(), &mut held, part("agent-4.hlog", 5, "#two\n#thr"));
        copy_part(dir.path(), &mut held, part("agent-4.hlog", 14, "ee\n"));
        copy_part(dir.path(), &mut held, part("../agent-5.hlog", 0, "x"));
        copy_part(dir.path(), &mut held, part("host-b.probe", 0, "x"));
        let copy = std::fs::read_to_string(dir.path().join("agent-4.hlog")).expect("copy");
        assert_eq!(copy, "#one\n#two\n#three\n");
        assert_eq!(held.get("agent-4.hlog"), Some(&17));
        assert_eq!(held.len(), 1);
        let files = std::fs::read_dir(dir.path()).expect("dir").count();
        assert_eq!(files, 1);
    }
}
