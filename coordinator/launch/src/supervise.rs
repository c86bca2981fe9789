//! What the coordinator does when an agent process fails: the restart policy, the faults it
//! injects on purpose (`--inject`), and the record of what happened.

use std::time::Duration;

pub use records::summary::{FaultEvent, FaultKind};

/// Whether and how often a failed agent process is started again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RestartPolicy {
    /// A failed agent stays down; the rest of the fleet flies on without it.
    Never,
    /// Restart up to `max_restarts` times per agent, waiting `backoff`, doubled after each
    /// restart (at most [`MAX_BACKOFF`]).
    OnFailure {
        max_restarts: u32,
        backoff: Duration,
    },
}

/// The longest wait before a restart.
pub const MAX_BACKOFF: Duration = Duration::from_secs(10);

/// The hang rule, the same for the coordinator's own agents and for a host's: an agent whose
/// newest state is of tick `last_tick`, before the run's last tick `ticks`, and that has been
/// silent for `silent` longer than `timeout` is hung. What to say of it, if it is.
pub fn hung(silent: Duration, last_tick: u64, ticks: u64, timeout: Duration) -> Option<String> {
    (last_tick < ticks && silent > timeout).then(|| {
        format!(
            "no state for {:.0} ms (last of tick {last_tick})",
            silent.as_secs_f64() * 1e3
        )
    })
}

impl RestartPolicy {
    /// The wait before restart number `restarts_so_far + 1`, or `None` when no more are allowed.
    pub fn next_restart_after(&self, restarts_so_far: u32) -> Option<Duration> {
        match *self {
            RestartPolicy::Never => None,
            RestartPolicy::OnFailure {
                max_restarts,
                backoff,
            } => (restarts_so_far < max_restarts).then(|| {
                backoff
                    .saturating_mul(1 << restarts_so_far.min(16))
                    .min(MAX_BACKOFF)
            }),
        }
    }
}

/// A fault the coordinator causes during a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Injection {
    pub kind: InjectionKind,
    /// Wall time from the fleet's start to the first fault.
    pub first_after: Duration,
    /// Then again every this long.
    pub every: Option<Duration>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InjectionKind {
    /// SIGKILL an agent.
    KillAgent,
    /// SIGSTOP an agent: it stops publishing without dying.
    HangAgent,
    /// SIGKILL the leader (a `[failover]` successor takes over).
    KillLeader,
}

/// Why an `--inject` or a duration could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ParseError {
    #[error("`{text}` is not a duration: use a number with a unit, e.g. 500ms, 30s, 10m, 1h (a bare number is seconds)")]
    Duration { text: String },
    #[error("`{text}` is not a fault to inject: use kill-agent-every=DURATION, kill-agent-at=DURATION, hang-agent-every=DURATION, hang-agent-at=DURATION or kill-leader-at=DURATION")]
    Injection { text: String },
}

/// Every duration flag's syntax: a number with a unit as humantime reads it ("500ms", "30s",
/// "1.5m", "1h 30m"), or a bare number, which is seconds everywhere.
pub fn parse_duration(text: &str) -> Result<Duration, ParseError> {
    let bad = || ParseError::Duration {
        text: text.to_string(),
    };
    let trimmed = text.trim();
    if let Ok(seconds) = trimmed.parse::<f64>() {
        return Duration::try_from_secs_f64(seconds).map_err(|_| bad());
    }
    humantime::parse_duration(trimmed).map_err(|_| bad())
}

impl Injection {
    /// "kill-agent-every=30s", "kill-agent-at=45s", "hang-agent-every=1m", "hang-agent-at=10s",
    /// "kill-leader-at=20s".
    pub fn parse(text: &str) -> Result<Injection, ParseError> {
        let bad = || ParseError::Injection {
            text: text.to_string(),
        };
        let (what, when) = text.split_once('=').ok_or_else(bad)?;
        let (kind, repeat) = match what.trim() {
            "kill-agent-every" => (InjectionKind::KillAgent, true),
            "kill-agent-at" => (InjectionKind::KillAgent, false),
            "hang-agent-every" => (InjectionKind::HangAgent, true),
            "hang-agent-at" => (InjectionKind::HangAgent, false),
            "kill-leader-at" => (InjectionKind::KillLeader, false),
            _ => return Err(bad()),
        };
        let after = parse_duration(when)?;
        if after.is_zero() {
            return Err(bad());
        }
        Ok(Injection {
            kind,
            first_after: after,
            every: repeat.then_some(after),
        })
    }
}

/// The injections of a run, in the order they fall due.
#[derive(Debug, Clone, Default)]
pub struct InjectionSchedule {
    pending: Vec<(Duration, Injection)>,
    /// Victims go round the followers (agent 2, 3, ..., then 2 again); the leader when alone.
    next_victim: usize,
}

impl InjectionSchedule {
    pub fn new(injections: &[Injection]) -> Self {
        Self {
            pending: injections.iter().map(|i| (i.first_after, *i)).collect(),
            next_victim: 0,
        }
    }

    /// The injections due at `elapsed` since the start (each re-armed if it repeats).
    pub fn due(&mut self, elapsed: Duration) -> Vec<InjectionKind> {
        let mut due = Vec::new();
        for (at, injection) in &mut self.pending {
            if *at <= elapsed {
                due.push(injection.kind);
                match injection.every {
                    Some(every) => *at += every,
                    None => *at = Duration::MAX,
                }
            }
        }
        due
    }

    /// The next victim among `agent_count` agents (numbered from 1) for which `eligible` holds.
    pub fn victim(
        &mut self,
        agent_count: usize,
        eligible: impl Fn(usize) -> bool,
    ) -> Option<usize> {
        let candidates: Vec<usize> = if agent_count > 1 {
            (2..=agent_count).collect()
        } else {
            vec![1]
        };
        for _ in 0..candidates.len() {
            let agent = candidates[self.next_victim % candidates.len()];
            self.next_victim += 1;
            if eligible(agent) {
                return Some(agent);
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hung_is_silent_past_the_timeout_before_the_last_tick() {
        let timeout = Duration::from_millis(500);
        let long = Duration::from_millis(1200);
        assert_eq!(
            hung(long, 40, 100, timeout).as_deref(),
            Some("no state for 1200 ms (last of tick 40)")
        );
        // At the timeout, not past it; or done flying.
        assert_eq!(hung(timeout, 40, 100, timeout), None);
        assert_eq!(hung(long, 100, 100, timeout), None);
    }

    #[test]
    fn durations_read_with_units() {
        assert_eq!(parse_duration("500ms"), Ok(Duration::from_millis(500)));
        assert_eq!(parse_duration("30s"), Ok(Duration::from_secs(30)));
        assert_eq!(parse_duration("1.5m"), Ok(Duration::from_secs(90)));
        assert_eq!(parse_duration("1h"), Ok(Duration::from_secs(3600)));
        assert_eq!(parse_duration("12"), Ok(Duration::from_secs(12)));
        assert!(parse_duration("10 parsecs").is_err());
        assert!(parse_duration("-3s").is_err());
        assert!(parse_duration("-3").is_err());
        assert_eq!(parse_duration("1h 30m"), Ok(Duration::from_secs(5400)));
        assert_eq!(parse_duration("0.25"), Ok(Duration::from_millis(250)));
    }

    #[test]
    fn injections_parse_and_repeat() {
        let kill = Injection::parse("kill-agent-every=30s").expect("valid");
        assert_eq!(kill.kind, InjectionKind::KillAgent);
        let once = Injection::parse("hang-agent-at=10s").expect("valid");
        assert_eq!(once.every, None);
        let leader = Injection::parse("kill-leader-at=20s").expect("valid");
        assert_eq!(
            (leader.kind, leader.every),
            (InjectionKind::KillLeader, None)
        );
        assert!(Injection::parse("explode=1s").is_err());
        assert!(Injection::parse("kill-agent-every=0s").is_err());
        let mut schedule = InjectionSchedule::new(&[kill, once]);
        assert!(schedule.due(Duration::from_secs(5)).is_empty());
        assert_eq!(
            schedule.due(Duration::from_secs(10)),
            [InjectionKind::HangAgent]
        );
        assert_eq!(
            schedule.due(Duration::from_secs(31)),
            [InjectionKind::KillAgent]
        );
        assert!(schedule.due(Duration::from_secs(59)).is_empty());
        assert_eq!(
            schedule.due(Duration::from_secs(61)),
            [InjectionKind::KillAgent]
        );
    }

    #[test]
    fn victims_go_round_the_followers() {
        let mut schedule = InjectionSchedule::new(&[]);
        let picks: Vec<_> = (0..4).map(|_| schedule.victim(3, |_| true)).collect();
        assert_eq!(picks, [Some(2), Some(3), Some(2), Some(3)]);
        assert_eq!(schedule.victim(3, |a| a == 3), Some(3));
        assert_eq!(schedule.victim(3, |_| false), None);
        assert_eq!(schedule.victim(1, |_| true), Some(1));
    }

    #[test]
    fn backoff_doubles_up_to_the_limit() {
        let policy = RestartPolicy::OnFailure {
            max_restarts: 3,
            backoff: Duration::from_millis(500),
        };
        assert_eq!(
            policy.next_restart_after(0),
            Some(Duration::from_millis(500))
        );
        assert_eq!(policy.next_restart_after(2), Some(Duration::from_secs(2)));
        assert_eq!(policy.next_restart_after(3), None);
        assert_eq!(RestartPolicy::Never.next_restart_after(0), None);
    }
}
