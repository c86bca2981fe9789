//! When this host's agents publish their states, learned from the states themselves, so that
//! the link sends a state soon after it is out instead of at the link's next round.
//!
//! In real time an agent publishes tick k's state at its deadline (the fleet's tick 0, the
//! agent's phase, k wall periods) plus how late it woke and how long it computed: its send
//! time less k wall periods stays the same from tick to tick but for that jitter. Its running
//! 80th percentile is when the agent's next state is expected.
//!
//! A state may wait for later ones to share its frame, as long as it still reaches its first
//! reader on another host before that reader ticks: its hold ([`Reach::hold_ns`]) is the time
//! from its agent's tick to that reader's next tick ([`slack_ns`], from the agents' phases,
//! `runtime::schedule::phase_ns`) less [`CROSSING_NS`] for the way there. A frame goes when
//! its most urgent state's hold is up or when no other state is expected before then; the
//! link looks when the last of those is expected. A state not out by then is looked for again
//! every [`LATE_LOOK_NS`], until its reader ticks (at most [`CHASE_NS`]) when it cannot wait,
//! else for [`LATE_WINDOW_NS`]; a later one goes with the next frame. So a
//! host sends one frame for the states whose readers elsewhere tick after the same instant:
//! host b flying Case 2's agents 4 and 5 sends one a tick instead of one per phase group
//! (4's reader elsewhere, agent 3, ticks 833 us after it, 5's is the coordinator). Without the
//! phases the states expected within [`GROUP_NS`] of the first go together. Only the send times
//! of this host's agents are read, on this host's clock: no clock of another host is needed.

/// How long a state may wait for others when its readers' ticks are not known: about one
/// phase group (the agents of one publish within tens of microseconds; the groups are at least
/// 150 us apart, `runtime::schedule`).
pub const GROUP_NS: u64 = 100_000;
/// What a state's way to a reader on another host is given, from its agent's send to the
/// reader's tick: the link's look, Zenoh's one-way time (70 us p50, 100 us p99 between two
/// network namespaces here, docs/hosts.md) and the far side's publish, with room.
pub const CROSSING_NS: u64 = 300_000;
/// How often a state that is late is looked for again.
pub const LATE_LOOK_NS: u64 = 10_000;
/// How long after its expected time a late state is looked for at [`LATE_LOOK_NS`] when its
/// readers' ticks are not known, and at least.
pub const LATE_WINDOW_NS: u64 = 20_000;
/// How long after its expected time a late state is looked for at most. An agent that woke
/// late publishes tens of microseconds after its usual time (its wake lateness' p99 here): a
/// state looked for 20 us only then waited for the link's next round, and its reader 167 us
/// later on another host read the one before (a third of agent 4's misses in Case 2).
pub const CHASE_NS: u64 = 150_000;
/// After the expected send time, for the publish that follows the time stamp.
const SEND_MARGIN_NS: u64 = 3_000;
/// A running quantile: up by this much when a state came later than the estimate, ...
const STEP_LATER_NS: u64 = 4_000;
/// ... down by this much when it came earlier, which settles where 4 in 5 came earlier.
const STEP_EARLIER_NS: u64 = 1_000;

/// The time from a writer's tick at `writer_phase_ns` to the next tick of a reader at
/// `reader_phase_ns` (both within a wall period of `period_ns`): a reader of the same phase
/// reads the state a period later.
pub fn slack_ns(period_ns: u64, writer_phase_ns: u64, reader_phase_ns: u64) -> u64 {
    let period_ns = period_ns.max(1);
    match (reader_phase_ns % period_ns + period_ns - writer_phase_ns % period_ns) % period_ns {
        0 => period_ns,
        gap_ns => gap_ns,
    }
}

/// How long one agent's state may wait for others to share its frame, and how long it is
/// looked for when it is late, from when its readers elsewhere tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Reach {
    pub hold_ns: u64,
    pub late_window_ns: u64,
}

impl Reach {
    /// Of a state whose first reader elsewhere ticks `slack_ns` after its agent: it may wait
    /// until [`CROSSING_NS`] before then. One that cannot wait at all is looked for, when late,
    /// until its reader ticks (past it the reader has read the one before), from
    /// [`LATE_WINDOW_NS`] to [`CHASE_NS`]; one that may wait for [`LATE_WINDOW_NS`], and a
    /// later one goes with the next frame, still in time. Chasing those too doubled the link's
    /// looks at 64 agents over two hosts (12 k to 27 k in 10 s on host b).
    pub fn to_reader(slack_ns: u64) -> Reach {
        let hold_ns = slack_ns.saturating_sub(CROSSING_NS);
        Reach {
            hold_ns,
            late_window_ns: if hold_ns == 0 {
                slack_ns.clamp(LATE_WINDOW_NS, CHASE_NS)
            } else {
                LATE_WINDOW_NS
            },
        }
    }

    /// When the readers' ticks are not known: a state waits about a phase group.
    pub const UNKNOWN: Reach = Reach {
        hold_ns: GROUP_NS,
        late_window_ns: LATE_WINDOW_NS,
    };
}

/// The expected send times of the states this host sends, one slot per agent, and when the
/// frame of those already taken must go.
#[derive(Debug, Clone)]
pub struct SendTimes {
    period_ns: u64,
    agents: Vec<AgentSends>,
    /// The earliest send time plus hold of the states taken since the last frame went;
    /// `None` when none waits.
    frame_due_ns: Option<u64>,
}

#[derive(Debug, Clone, Copy)]
struct AgentSends {
    /// The running 80th percentile of send time less tick times the period; `None` before the
    /// first state after tick 0.
    offset_ns: Option<u64>,
    /// The tick of the last state seen.
    last_tick: u64,
    /// How long its state may wait for others, and a late one is looked for.
    reach: Reach,
}

impl SendTimes {
    /// For agents ticking every `period_ns` of wall time whose states each reach their
    /// readers as `reaches` says, one per slot.
    pub fn new(period_ns: u64, reaches: &[Reach]) -> Self {
        SendTimes {
            period_ns: period_ns.max(1),
            agents: reaches
                .iter()
                .map(|&reach| AgentSends {
                    offset_ns: None,
                    last_tick: 0,
                    reach,
                })
                .collect(),
            frame_due_ns: None,
        }
    }

    /// Agent slot `slot` sent its state of `tick` at `send_time_ns` (CLOCK_MONOTONIC), and the
    /// state was taken into the frame.
    pub fn saw(&mut self, slot: usize, tick: u64, send_time_ns: u64) {
        let Some(agent) = self.agents.get_mut(slot) else {
            return;
        };
        let must_go_ns = send_time_ns.saturating_add(agent.reach.hold_ns);
        self.frame_due_ns = Some(
            self.frame_due_ns
                .map_or(must_go_ns, |due| due.min(must_go_ns)),
        );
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

    /// The frame went.
    pub fn sent(&mut self) {
        self.frame_due_ns = None;
    }

    /// Whether, at `now_ns`, the frame of the states taken must go: its most urgent state's
    /// hold is up, or no other state is expected before that.
    pub fn send_now(&self, now_ns: u64) -> bool {
        self.frame_due_ns.is_some_and(|due_ns| {
            now_ns >= due_ns
                || !self
                    .expected(now_ns)
                    .any(|(expected_ns, _)| expected_ns <= due_ns)
        })
    }

    /// The next state expected of each agent, when it is expected and how long it may wait,
    /// while it is not past its late window at `now_ns`.
    fn expected(&self, now_ns: u64) -> impl Iterator<Item = (u64, u64)> + '_ {
        self.agents.iter().filter_map(move |agent| {
            let due_ns = agent.offset_ns? + (agent.last_tick + 1) * self.period_ns + SEND_MARGIN_NS;
            (now_ns < due_ns + agent.reach.late_window_ns).then_some((due_ns, agent.reach.hold_ns))
        })
    }

    /// When to look next for states, at `now_ns`: soon if an expected state is late (within
    /// its late window), else when the last of those the frame waits for is
    /// expected (the frame taken so far, or the next one); `None` while no state is expected.
    pub fn next_look_ns(&self, now_ns: u64) -> Option<u64> {
        let frame_due_ns = self.frame_due_ns.or_else(|| {
            self.expected(now_ns)
                .map(|(due_ns, hold_ns)| due_ns + hold_ns)
                .min()
        })?;
        let waited_for = || {
            self.expected(now_ns)
                .map(|(due_ns, _)| due_ns)
                .filter(move |&due_ns| due_ns <= frame_due_ns)
        };
        let look_ns = if waited_for().any(|due_ns| due_ns <= now_ns) {
            now_ns + LATE_LOOK_NS
        } else {
            waited_for().max().unwrap_or(now_ns)
        };
        // A late state whose hold is already up is still looked for at the late pace.
        Some(if frame_due_ns > now_ns {
            look_ns.min(frame_due_ns)
        } else {
            look_ns
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PERIOD_NS: u64 = 1_000_000;
    const START_NS: u64 = 5_000_000_000;

    /// Agent slot 0's states of ticks 1..=ticks, each `late_ns(tick)` after its deadline,
    /// each sent at once.
    fn fed(ticks: u64, late_ns: impl Fn(u64) -> u64) -> SendTimes {
        let mut times = SendTimes::new(PERIOD_NS, &[Reach::UNKNOWN]);
        for tick in 1..=ticks {
            times.saw(0, tick, START_NS + tick * PERIOD_NS + late_ns(tick));
            times.sent();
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
    fn a_late_state_is_looked_for_until_its_reader_ticks() {
        let mut times = SendTimes::new(PERIOD_NS, &[Reach::to_reader(167_000)]);
        for tick in 1..=100 {
            times.saw(0, tick, START_NS + tick * PERIOD_NS + 30_000);
            times.sent();
        }
        let due_ns = START_NS + 101 * PERIOD_NS + 30_000;
        let now_ns = due_ns + 100_000;
        assert_eq!(times.next_look_ns(now_ns), Some(now_ns + LATE_LOOK_NS));
        assert_eq!(times.next_look_ns(due_ns + CHASE_NS + 10_000), None);
    }

    #[test]
    fn states_expected_together_go_in_one_look_and_a_group_apart_in_another() {
        let mut times = SendTimes::new(PERIOD_NS, &[Reach::UNKNOWN; 3]);
        // Slots 0 and 1 in one phase group (20 us apart), slot 2 a group later (167 us).
        for (slot, phase_ns) in [(0, 10_000), (1, 30_000), (2, 177_000)] {
            times.saw(slot, 1, START_NS + PERIOD_NS + phase_ns);
        }
        times.sent();
        let tick2_ns = START_NS + 2 * PERIOD_NS;
        let first = times.next_look_ns(tick2_ns).expect("due");
        assert_eq!(first - tick2_ns, 30_000 + SEND_MARGIN_NS);
        times.saw(0, 2, tick2_ns + 10_000);
        assert!(!times.send_now(first), "slot 1 is expected with slot 0");
        times.saw(1, 2, tick2_ns + 30_000);
        assert!(times.send_now(first), "slot 2 is a group later");
        times.sent();
        let second = times.next_look_ns(first + 1).expect("due");
        assert_eq!(second - tick2_ns, 177_000 + SEND_MARGIN_NS);
    }

    #[test]
    fn nothing_is_expected_before_the_first_state_after_tick_0() {
        let mut times = SendTimes::new(PERIOD_NS, &[Reach::UNKNOWN; 2]);
        assert_eq!(times.next_look_ns(START_NS), None);
        times.saw(1, 0, START_NS);
        assert!(times.send_now(START_NS), "nothing else is expected");
        times.sent();
        assert_eq!(times.next_look_ns(START_NS), None);
        times.saw(1, 1, START_NS + PERIOD_NS + 10_000);
        times.sent();
        assert!(times.next_look_ns(START_NS + PERIOD_NS + 20_000).is_some());
    }

    #[test]
    fn the_slack_runs_to_the_readers_next_tick() {
        assert_eq!(
            slack_ns(PERIOD_NS, 500_000, 333_000),
            833_000,
            "4 to 3 in Case 2"
        );
        assert_eq!(slack_ns(PERIOD_NS, 333_000, 500_000), 167_000, "3 to 4");
        assert_eq!(
            slack_ns(PERIOD_NS, 500_000, 500_000),
            PERIOD_NS,
            "one phase"
        );
        let (far, near) = (Reach::to_reader(833_000), Reach::to_reader(167_000));
        assert_eq!(far.hold_ns, 833_000 - CROSSING_NS);
        assert_eq!(near.hold_ns, 0, "too close to wait at all");
        assert_eq!(near.late_window_ns, CHASE_NS, "a late one is chased");
        assert_eq!(
            far.late_window_ns, LATE_WINDOW_NS,
            "one that may wait is not"
        );
        assert_eq!(Reach::to_reader(15_000).late_window_ns, LATE_WINDOW_NS);
    }

    /// Frames the link sends over `ticks` ticks of agents publishing `late_ns` after their
    /// `phases_ns` with `reaches`, looking when [`SendTimes`] says and at least every period;
    /// and the latest any state after tick 1 went after its send time plus hold.
    fn flown(phases_ns: &[u64], reaches: &[Reach], ticks: u64) -> (u64, i64) {
        let late_ns = 20_000;
        let sent_at =
            |slot: usize, tick: u64| START_NS + tick * PERIOD_NS + phases_ns[slot] + late_ns;
        let mut times = SendTimes::new(PERIOD_NS, reaches);
        let mut next_tick = vec![1; phases_ns.len()];
        let mut waiting = Vec::new();
        let (mut frames, mut worst_ns) = (0, i64::MIN);
        let mut now_ns = START_NS;
        while now_ns < START_NS + ticks * PERIOD_NS {
            for slot in 0..phases_ns.len() {
                while sent_at(slot, next_tick[slot]) <= now_ns {
                    times.saw(slot, next_tick[slot], sent_at(slot, next_tick[slot]));
                    // Tick 1's states teach the send times: they go at the link's period.
                    if next_tick[slot] > 1 {
                        waiting.push(sent_at(slot, next_tick[slot]) + reaches[slot].hold_ns);
                    }
                    next_tick[slot] += 1;
                }
            }
            if times.send_now(now_ns) {
                times.sent();
                frames += 1;
                for must_go_ns in waiting.drain(..) {
                    worst_ns = worst_ns.max(now_ns as i64 - must_go_ns as i64);
                }
            }
            let look_ns = times.next_look_ns(now_ns).unwrap_or(u64::MAX);
            now_ns = look_ns.clamp(now_ns + 1, now_ns + PERIOD_NS);
        }
        (frames, worst_ns)
    }

    #[test]
    fn states_whose_readers_tick_later_share_a_frame_and_still_go_in_time() {
        // Case 2's host b: agent 4 at 500 us (read elsewhere by agent 3, 833 us later, and
        // the coordinator), agent 5 at 667 us (by the coordinator only, a period later).
        let phases_ns = [500_000, 667_000];
        let reaches = [Reach::to_reader(833_000), Reach::to_reader(PERIOD_NS)];
        let (frames, worst_ns) = flown(&phases_ns, &reaches, 1_000);
        assert!(
            (990..=1_001).contains(&frames),
            "{frames} frames in 1,000 ticks"
        );
        assert!(worst_ns <= 0, "a state went {worst_ns} ns after its hold");
        // Without holds each goes alone, a frame per state, at the look after its expected
        // time (which the running quantile keeps within a few microseconds of it).
        let at_once = Reach {
            hold_ns: 0,
            late_window_ns: LATE_WINDOW_NS,
        };
        let (frames, worst_ns) = flown(&phases_ns, &[at_once; 2], 1_000);
        assert!(
            (1_990..=2_001).contains(&frames),
            "{frames} frames without holds"
        );
        let look_after_ns = (SEND_MARGIN_NS + STEP_LATER_NS) as i64;
        assert!(
            worst_ns <= look_after_ns,
            "a state went {worst_ns} ns after its send"
        );
    }
}
