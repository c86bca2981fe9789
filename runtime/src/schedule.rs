//! The fleet clock: when one agent's realtime ticks fall due, and when a neighbour's state is
//! too old to use. One home for the agent's loop and for the coordinator and tools that judge
//! its states.

/// How long a neighbour's state may be before it counts as a lost link, in loop periods.
const STALE_AFTER_PERIODS: u64 = 50;
/// ... and never less than this (wall time), so one scheduler hiccup does not cut links.
const STALE_AFTER_MIN_NS: u64 = 50_000_000;

/// Agents in one phase group wake together, on one timer interrupt per core; the groups'
/// wake-ups are spread over the period. One group per agent (fully staggered) gives every
/// agent fresher neighbour states but a timer interrupt and a switch from idle of its own;
/// one group for the fleet queues every agent of a core behind the others. Groups at least
/// this far apart were best here (2-vCPU VM, 1 kHz, ring, SCHED_FIFO; wake lateness p99):
/// 64 agents 458 us in 1 group, 137-143 us in 4, 117 us in 6, 192 us in 8, 536 us in 16 and a
/// collapse in 64 (109k overruns of 960k); 32 agents 80 us in 6 groups against 151 us in 32.
const MIN_GROUP_SPACING_NS: u64 = 150_000;

/// The default number of phase groups at a wall period of `period_ns`: as many as keep the groups [`MIN_GROUP_SPACING_NS`] apart (6 at 1 kHz, 13 at
/// 500 Hz). A fleet of fewer agents leaves the last groups empty: five agents at 1 kHz wake
/// 167 us apart and leave a third of the period free, where the host's pauses can fall
/// (`host_pauses`; at 200 us apart, one agent was always inside a 260 us pause).
pub fn default_phase_groups(period_ns: u64) -> u32 {
    (period_ns / MIN_GROUP_SPACING_NS).clamp(1, u64::from(u32::MAX)) as u32
}

/// When one agent's realtime ticks fall due: the fleet clock's rules in one place, for the
/// agent's loop and for the coordinator and tools that judge its states.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoopSchedule {
    /// CLOCK_MONOTONIC instant of the fleet's tick 0.
    pub start_ns: u64,
    pub period_ns: u64,
    /// Agent i of N in G phase groups wakes floor(i G / N) / G of a period after agent 1
    /// (consecutive agents share a group, so each group spans the cores they are spread
    /// over round robin); with fewer agents than groups, agent i wakes i / G of a period
    /// after agent 1 and the last groups stay empty.
    pub phase_ns: u64,
}

/// The fleet's wall period: a tick of `dt_s` simulated seconds at `time_scale` simulated
/// seconds per wall second, in nanoseconds (at least 1).
pub fn wall_period_ns(dt_s: f64, time_scale: f64) -> u64 {
    ((dt_s / time_scale) * 1e9).round().max(1.0) as u64
}

/// When the agent at `index` (from 0) of `agent_count` in `phase_groups` groups ticks within a
/// wall period of `period_ns`, after the fleet's tick ([`LoopSchedule::phase_ns`] says the
/// rule).
pub fn phase_ns(period_ns: u64, phase_groups: u32, index: usize, agent_count: usize) -> u64 {
    let agents = agent_count.max(1) as u64;
    let groups = u64::from(phase_groups).max(1);
    let group = if agents >= groups {
        index as u64 * groups / agents
    } else {
        index as u64
    };
    group * period_ns / groups
}

impl LoopSchedule {
    pub fn new(
        start_ns: u64,
        dt_s: f64,
        time_scale: f64,
        phase_groups: u32,
        index: usize,
        agent_count: usize,
    ) -> Self {
        let period_ns = wall_period_ns(dt_s, time_scale);
        Self {
            start_ns,
            period_ns,
            phase_ns: phase_ns(period_ns, phase_groups, index, agent_count),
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
    fn phase_groups_keep_their_spacing() {
        assert_eq!(default_phase_groups(1_000_000), 6);
        assert_eq!(default_phase_groups(2_000_000), 13);
        assert_eq!(
            default_phase_groups(100_000),
            1,
            "a short period: one group"
        );
    }

    #[test]
    fn phase_groups_spread_consecutive_agents_over_the_period() {
        let phase = |groups, index| LoopSchedule::new(0, 0.001, 1.0, groups, index, 8).phase_ns;
        assert_eq!(
            (0..8).map(|i| phase(1, i)).max(),
            Some(0),
            "one group: all at once"
        );
        assert_eq!(
            (0..8).map(|i| phase(2, i)).collect::<Vec<_>>(),
            [0, 0, 0, 0, 500_000, 500_000, 500_000, 500_000]
        );
        assert_eq!(phase(8, 3), 375_000, "one per agent: i/N of a period");
        assert_eq!(
            (0..8).map(|i| phase(10, i)).collect::<Vec<_>>(),
            [0, 100_000, 200_000, 300_000, 400_000, 500_000, 600_000, 700_000],
            "more groups than agents: one each, the last groups empty"
        );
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
