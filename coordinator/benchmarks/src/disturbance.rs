//! `bench fleet --pause` and `--cpu-burst`: one disturbance in the middle of each case, and how
//! long the fleet then takes to be back within one period of every deadline.
//!
//! A pause stops every agent process (SIGSTOP), waits, and lets them go on (SIGCONT): the
//! whole fleet misses its deadlines at once, as after a hypervisor stall. A CPU burst spins a
//! thread on the fleet's first core, one SCHED_FIFO priority above the agents (a burst below
//! them could not delay them), as a higher-priority task on the vehicle's computer would.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use runtime::rt;
use serde::Serialize;

/// What to do to the fleet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DisturbanceKind {
    /// SIGSTOP every agent, SIGCONT after the length.
    Pause,
    /// A busy thread on the fleet's first core, above the agents' priority.
    CpuBurst,
}

/// One disturbance of a case: its kind and length, at the middle of the case.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Disturbance {
    pub kind: DisturbanceKind,
    pub length: Duration,
}

/// How the fleet came through the disturbance (`fleet.json`'s `disturbance`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Recovery {
    pub kind: DisturbanceKind,
    pub length_ns: u64,
    /// When it began, from the fleet's start.
    pub began_after_start_ns: u64,
    /// From the disturbance's end until every agent has sent a state within one period of its
    /// deadline again (`None`: one had not by the case's end).
    pub recovered_after_ns: Option<u64>,
    /// The latest state seen from its deadline, from the disturbance's start until then.
    pub worst_lateness_ns: u64,
    /// States seen later than one period past their deadline in that time.
    pub late_states: u64,
    /// What could not be applied (the burst's core or priority), or why it did not happen.
    pub not_applied: Vec<String>,
}

/// The disturbance as it runs beside a fleet: fed the agents' pids and every state's lateness
/// by the bench's observer.
pub struct DisturbanceRun {
    disturbance: Disturbance,
    period_ns: u64,
    /// Live agent processes by id (the thread signals them).
    pids: Arc<Mutex<BTreeMap<usize, u32>>>,
    began_ns: Arc<AtomicU64>,
    ended_ns: Arc<AtomicU64>,
    not_applied: Arc<Mutex<Vec<String>>>,
    thread: Option<JoinHandle<()>>,
    /// Per agent, the send time of its first state within one period of its deadline after
    /// the disturbance ended.
    back_ns: BTreeMap<usize, u64>,
    worst_lateness_ns: u64,
    late_states: u64,
}

impl DisturbanceRun {
    pub fn new(disturbance: Disturbance, period_ns: u64) -> Self {
        Self {
            disturbance,
            period_ns,
            pids: Arc::default(),
            began_ns: Arc::new(AtomicU64::new(0)),
            ended_ns: Arc::new(AtomicU64::new(0)),
            not_applied: Arc::default(),
            thread: None,
            back_ns: BTreeMap::new(),
            worst_lateness_ns: 0,
            late_states: 0,
        }
    }

    pub fn agent_started(&mut self, agent_id: usize, pid: u32) {
        if let Ok(mut pids) = self.pids.lock() {
            pids.insert(agent_id, pid);
        }
    }

    /// The fleet's clock started: strike at `start_ns + at`.
    pub fn fleet_started(
        &mut self,
        start_ns: u64,
        at: Duration,
        realtime_priority: Option<i32>,
        core: usize,
    ) {
        let strike_ns = start_ns + at.as_nanos() as u64;
        let disturbance = self.disturbance;
        let pids = self.pids.clone();
        let began = self.began_ns.clone();
        let ended = self.ended_ns.clone();
        let not_applied = self.not_applied.clone();
        let spawned = std::thread::Builder::new()
            .name("disturbance".to_string())
            .spawn(move || {
                rt::sleep_until_ns(strike_ns);
                let mut problems = Vec::new();
                match disturbance.kind {
                    DisturbanceKind::Pause => {
                        let pids: Vec<u32> = match pids.lock() {
                            Ok(pids) => pids.values().copied().collect(),
                            Err(_) => Vec::new(),
                        };
                        began.store(rt::monotonic_ns(), Ordering::Release);
                        signal_all(&pids, libc::SIGSTOP, &mut problems);
                        rt::sleep_until_ns(
                            rt::monotonic_ns() + disturbance.length.as_nanos() as u64,
                        );
                        signal_all(&pids, libc::SIGCONT, &mut problems);
                        ended.store(rt::monotonic_ns(), Ordering::Release);
                    }
                    DisturbanceKind::CpuBurst => {
                        // One above the agents, as the host probe.
                        let priority = runtime::probe::priority_beside(realtime_priority);
                        let not_set = rt::set_up_timed_thread(Some(core), priority);
                        problems.extend(not_set.iter().map(ToString::to_string));
                        let begin_ns = rt::monotonic_ns();
                        began.store(begin_ns, Ordering::Release);
                        let end_ns = begin_ns + disturbance.length.as_nanos() as u64;
                        while rt::monotonic_ns() < end_ns {
                            std::hint::spin_loop();
                        }
                        ended.store(rt::monotonic_ns(), Ordering::Release);
                    }
                }
                if let Ok(mut list) = not_applied.lock() {
                    list.extend(problems);
                }
            });
        match spawned {
            Ok(thread) => self.thread = Some(thread),
            Err(e) => {
                if let Ok(mut list) = self.not_applied.lock() {
                    list.push(format!("cannot start the disturbance thread: {e}"));
                }
            }
        }
    }

    /// One agent state seen by the coordinator: sent at `send_time_ns`, `late_ns` past its
    /// deadline.
    pub fn state_seen(&mut self, agent_id: usize, send_time_ns: u64, late_ns: u64) {
        let began = self.began_ns.load(Ordering::Acquire);
        if began == 0 || send_time_ns < began || self.back_ns.contains_key(&agent_id) {
            return;
        }
        self.worst_lateness_ns = self.worst_lateness_ns.max(late_ns);
        let on_time = late_ns <= self.period_ns;
        if !on_time {
            self.late_states += 1;
        }
        let ended = self.ended_ns.load(Ordering::Acquire);
        if on_time && ended != 0 && send_time_ns >= ended {
            self.back_ns.insert(agent_id, send_time_ns);
        }
    }

    /// The case is over: how the fleet came through (`start_ns` is the fleet's start).
    pub fn finish(mut self, start_ns: u64, agent_count: usize) -> Recovery {
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
        let mut not_applied = self
            .not_applied
            .lock()
            .map(|l| l.clone())
            .unwrap_or_default();
        let began = self.began_ns.load(Ordering::Acquire);
        let ended = self.ended_ns.load(Ordering::Acquire);
        if began == 0 {
            not_applied.push("the case ended before the disturbance was due".to_string());
        }
        let recovered_after_ns = (ended != 0 && self.back_ns.len() == agent_count).then(|| {
            let slowest_back = self.back_ns.values().copied().max().unwrap_or(ended);
            slowest_back.saturating_sub(ended)
        });
        Recovery {
            kind: self.disturbance.kind,
            length_ns: self.disturbance.length.as_nanos() as u64,
            began_after_start_ns: began.saturating_sub(start_ns),
            recovered_after_ns,
            worst_lateness_ns: self.worst_lateness_ns,
            late_states: self.late_states,
            not_applied,
        }
    }
}

fn signal_all(pids: &[u32], signal: libc::c_int, problems: &mut Vec<String>) {
    for &pid in pids {
        // SAFETY: kill takes a pid and a signal number; a gone process gives ESRCH.
        if unsafe { libc::kill(pid as libc::pid_t, signal) } != 0 {
            problems.push(format!(
                "signal {signal} to pid {pid}: {}",
                std::io::Error::last_os_error()
            ));
        }
    }
}
