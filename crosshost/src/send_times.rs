//! When this host's agents publish their states, learned from the states themselves, so that
//! the link sends a state soon after it is out instead of at the link's next round.
//!
//! In real time an agent publishes tick k's state at its deadline (the fleet's tick 0, the
//! agent's phase, k wall periods) plus how late it woke and how long it computed: its send
//! time less k wall periods stays the same from tick to tick but for that jitter. Its running
//! 80th percentile is when the agent's next state is expected.
//!
//! The states expected within [`GROUP_NS`] of the first go in one frame: the link looks when
//! the last of them is expected (the agents of one phase group publish within tens of
//! microseconds; the groups are at least 150 us apart, `runtime::schedule`). A state not out by
//! then is looked for again every [`LATE_LOOK_NS`] for [`LATE_WINDOW_NS`]; a later one goes with
//! the next frame or the link's own period. So a host sends about one frame per phase group and
//! tick, whatever its number of agents. Only the send times of this host's agents are read, on
//! this host's clock: no clock of another host is needed.

/// States expected this close after the first go together.
pub const GROUP_NS: u64 = 100_000;
/// How often a state that is late is looked for again.
pub const LATE_LOOK_NS: u64 = 10_000;
/// How long after its expected time a late state is looked for at [`LATE_LOOK_NS`].
pub const LATE_WINDOW_NS: u64 = 20_000;
/// After the expected send time, for the publish that follows the time stamp.
const SEND_MARGIN_NS: u64 = 3_000;
/// A running quantile: up by this much when a state came later than the estimate, ...
const STEP_LATER_NS: u64 = 4_000;
/// ... down by this much when it came earlier, which settles where 4 in 5 came earlier.
const STEP_EARLIER_NS: u64 = 1_000;

/// The expected send times of the states this host sends, one slot per agent.
#[derive(Debug, Clone)]
pub struct SendTimes {
    period_ns: u64,
    agents: Vec<AgentSends>,
}

#[derive(Debug, Clone, Copy, Default)]
struct AgentSends {
    /// The running 80th percentile of send time less tick times the period; `None` before the
    /// first state after tick 0.
    offset_ns: Option<u64>,
    /// The tick of the last state seen.
    last_tick: u64,
}

impl SendTimes {
    /// For `agents` agents ticking every `period_ns` of wall time.
    pub fn new(period_ns: u64, agents: usize) -> Self {
        SendTimes {
            period_ns: period_ns.max(1),
            agents: vec![AgentSends::default(); agents],
        }
    }

    /// Agent slot `slot` sent its state of `tick` at `send_time_ns` (CLOCK_MONOTONIC).
    pub fn saw(&mut self, slot: usize, tick: u64, send_time_ns: u64) {
        let Some(agent) = self.agents.get_mut(slot) else {
            return;
        };
        // Tick 0's state is sent while the fleet starts up, not at a deadline.
        if tick == 0 {
            return;
        }
        let offset_ns = send_time_ns.saturating_sub(tick.saturating_mul(self.period_ns));
        agent.offset_ns = Some(match agent.offset_ns {
            None => offset_ns,
            Some(estimate) if offset_ns > estimate => estimate + STEP_LATER_NS,
            Some(estimate) => estimate.saturating_sub(STEP_EARLIER_NS),
        });
        agent.last_tick = agent.last_tick.max(tick);
    }

    /// When to look next for states, at `now_ns`: soon if a state is late (within
    /// [`LATE_WINDOW_NS`] of its expected time), else when the last of the next group of states
    /// is expected; `None` while no state is expected.
    pub fn next_look_ns(&self, now_ns: u64) -> Option<u64> {
        let due = || {
            self.agents.iter().filter_map(|agent| {
                Some(agent.offset_ns? + (agent.last_tick + 1) * self.period_ns + SEND_MARGIN_NS)
            })
        };
        if due().any(|due_ns| due_ns <= now_ns && now_ns - due_ns < LATE_WINDOW_NS) {
            return Some(now_ns + LATE_LOOK_NS);
        }
        let first_ns = due().filter(|&due_ns| due_ns > now_ns).min()?;
        due()
            .filter(|&due_ns| (first_ns..=first_ns + GROUP_NS).contains(&due_ns))
            .max()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PERIOD_NS: u64 = 1_000_000;
    const START_NS: u64 = 5_000_000_000;

    /// Agent slot 0's states of ticks 1..=ticks, each `late_ns(tick)` after its deadline.
    fn fed(ticks: u64, late_ns: impl Fn(u64) -> u64) -> SendTimes {
        let mut times = SendTimes::new(PERIOD_NS, 1);
        for tick in 1..=ticks {
            times.saw(0, tick, START_NS + tick * PERIOD_NS + late_ns(tick));
        }
        times
    }

    #[test]
    fn the_next_look_comes_after_four_in_five_of_an_agents_sends() {
        // Late by 30, 40, ... 70 us in turn: the 80th percentile is between 60 and 70 us.
        let times = fed(2_000, |tick| 30_000 + (tick % 5) * 10_000);
        let now_ns = START_NS + 2_000 * PERIOD_NS + 100_000;
        let look = times.next_look_ns(now_ns).expect("a state is expected");
        let late_ns = look - (START_NS + 2_001 * PERIOD_NS);
        assert!((55_000..=80_000).contains(&late_ns), "{late_ns} ns");
    }

    #[test]
    fn a_late_state_is_looked_for_again_soon_and_a_stopped_agent_not_for_ever() {
        let times = fed(100, |_| 50_000);
        let due_ns = times
            .next_look_ns(START_NS + 100 * PERIOD_NS + 60_000)
            .expect("due");
        let now_ns = due_ns + LATE_WINDOW_NS / 2;
        assert_eq!(times.next_look_ns(now_ns), Some(now_ns + LATE_LOOK_NS));
        // Past the window a state that never came is not looked for (the link's period is).
        assert_eq!(times.next_look_ns(due_ns + 2 * LATE_WINDOW_NS), None);
    }

    #[test]
    fn states_expected_together_go_in_one_look_and_a_group_apart_in_another() {
        let mut times = SendTimes::new(PERIOD_NS, 3);
        // Slots 0 and 1 in one phase group (20 us apart), slot 2 a group later (167 us).
        for (slot, phase_ns) in [(0, 10_000), (1, 30_000), (2, 177_000)] {
            times.saw(slot, 1, START_NS + PERIOD_NS + phase_ns);
        }
        let tick2_ns = START_NS + 2 * PERIOD_NS;
        let first = times.next_look_ns(tick2_ns).expect("due");
        assert_eq!(first - tick2_ns, 30_000 + SEND_MARGIN_NS);
        times.saw(0, 2, tick2_ns + 10_000);
        times.saw(1, 2, tick2_ns + 30_000);
        let second = times.next_look_ns(first + 1).expect("due");
        assert_eq!(second - tick2_ns, 177_000 + SEND_MARGIN_NS);
    }

    #[test]
    fn nothing_is_expected_before_the_first_state_after_tick_0() {
        let mut times = SendTimes::new(PERIOD_NS, 2);
        assert_eq!(times.next_look_ns(START_NS), None);
        times.saw(1, 0, START_NS);
        assert_eq!(times.next_look_ns(START_NS), None);
        times.saw(1, 1, START_NS + PERIOD_NS + 10_000);
        assert!(times.next_look_ns(START_NS + PERIOD_NS + 20_000).is_some());
    }
}
