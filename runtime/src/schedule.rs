//! The fleet clock: when one agent's realtime ticks fall due, and when a neighbour's state is
//! too old to use. One home for the agent's loop and for the coordinator and tools that judge
//! its states.

/// How long a neighbour's state may be before it counts as a lost link, in loop periods.
const STALE_AFTER_PERIODS: u64 = 50;
/// ... and never less than this (wall time), so one scheduler hiccup does not cut links.
const STALE_AFTER_MIN_NS: u64 = 50_000_000;

/// Staggered phases give each agent's wake-up a timer interrupt of its own. That pays while
/// consecutive wake-ups on one core stay at least this far apart; closer, the interrupts and
/// switches cost more than the fresher states gain. Measured on a 2-vCPU VM at 1 kHz, ring,
/// SCHED_FIFO: 16 and 32 agents (125 and 62.5 us apart) woke with p99 90 and 151 us staggered
/// against 210 and 345 us not, while 64 agents (31 us apart) collapsed staggered (109k
/// overruns of 960k, 157 % CPU) where they kept 99 % of their deadlines not.
const MIN_STAGGERED_SPACING_NS: u64 = 50_000;

/// Whether staggering the phases of `agent_count` agents spread over `cores` cores at a wall
/// period of `period_ns` helps: the default of `--stagger` (see [`MIN_STAGGERED_SPACING_NS`]).
pub fn stagger_helps(period_ns: u64, agent_count: usize, cores: usize) -> bool {
    let per_core = agent_count.div_ceil(cores.max(1)) as u64;
    per_core <= 1 || period_ns / per_core >= MIN_STAGGERED_SPACING_NS
}

/// When one agent's realtime ticks fall due: the fleet clock's rules in one place, for the
/// agent's loop and for the coordinator and tools that judge its states.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoopSchedule {
    /// CLOCK_MONOTONIC instant of the fleet's tick 0.
    pub start_ns: u64,
    pub period_ns: u64,
    /// With staggered phases agent i wakes i/N of a period after agent 1.
    pub phase_ns: u64,
}

impl LoopSchedule {
    pub fn new(
        start_ns: u64,
        dt_s: f64,
        time_scale: f64,
        stagger_phases: bool,
        index: usize,
        agent_count: usize,
    ) -> Self {
        let period_ns = ((dt_s / time_scale) * 1e9).round().max(1.0) as u64;
        let phase_ns = if stagger_phases {
            index as u64 * period_ns / agent_count.max(1) as u64
        } else {
            0
        };
        Self {
            start_ns,
            period_ns,
            phase_ns,
        }
    }

    /// The deadline of `tick`.
    pub fn deadline_ns(&self, tick: u64) -> u64 {
        self.start_ns + self.phase_ns + tick * self.period_ns
    }

    /// How many ticks after `tick` were already due at `now_ns`: a loop that wakes that late
    /// catches up on them (see `AgentLoop::catch_up`) instead of running each one.
    pub fn ticks_overdue(&self, tick: u64, now_ns: u64) -> u64 {
        now_ns.saturating_sub(self.deadline_ns(tick)) / self.period_ns
    }

    /// A neighbour's state older than this counts as a lost link.
    pub fn stale_after_ns(&self) -> u64 {
        (STALE_AFTER_PERIODS * self.period_ns).max(STALE_AFTER_MIN_NS)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stagger_helps_while_wake_ups_on_a_core_stay_apart() {
        assert!(stagger_helps(1_000_000, 5, 2));
        assert!(stagger_helps(1_000_000, 32, 2), "62.5 us apart");
        assert!(!stagger_helps(1_000_000, 64, 2), "31 us apart");
        assert!(stagger_helps(2_000_000, 64, 2), "62.5 us apart at 500 Hz");
        assert!(stagger_helps(10_000, 2, 2), "one agent per core");
        assert!(!stagger_helps(1_000_000, 64, 0), "no cores counts as one");
    }

    #[test]
    fn ticks_overdue_counts_the_deadlines_passed_after_this_one() {
        let schedule = LoopSchedule {
            start_ns: 1_000,
            period_ns: 100,
            phase_ns: 0,
        };
        assert_eq!(schedule.ticks_overdue(5, 1_500), 0, "on time");
        assert_eq!(
            schedule.ticks_overdue(5, 1_599),
            0,
            "late, but before the next deadline"
        );
        assert_eq!(schedule.ticks_overdue(5, 1_600), 1);
        assert_eq!(schedule.ticks_overdue(5, 2_050), 5);
        assert_eq!(schedule.ticks_overdue(5, 900), 0, "before the deadline");
    }
}
