//! The record stream: every agent's row of every record tick, in order, into the run's files.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use control::plant::PlantState;
use control::vehicle::{AgentState, TickTotals};
use ipc_types::AgentStateMsg;
use runtime::transport::{self, Sub};
use scenario::Scenario;

use hosts::Hosts;

use super::error::RunError;
use records::sink::RecordSink;
use records::RecordRow;

/// Collects record samples (which may arrive out of order between agents) into complete
/// record ticks, written in order. In realtime a tick still incomplete after `give_up_after`
/// (an agent is down) is written with the agents that sent it.
pub(super) struct RecordCollector {
    pub(super) agent_count: usize,
    pub(super) record_every: u64,
    pub(super) next_tick: u64,
    /// The record ticks begun and not written yet, by tick.
    pending: VecDeque<PendingTick>,
    /// Slot rows of written ticks, for the next ticks to take: the loop allocates nothing once
    /// the first record ticks have come.
    spare_slots: Vec<Vec<Option<AgentStateMsg>>>,
    pub(super) rows: Vec<RecordRow>,
    pub(super) give_up_after: Option<Duration>,
    /// Agent rows missing from the written record ticks.
    pub(super) missing_rows: u64,
    /// Agent rows the other hosts sent when asked that the link had not brought.
    pub(super) rows_from_hosts: u64,
    /// Record ticks up to this one were asked of the other hosts already.
    asked_through: Option<u64>,
    /// Since when a host has not answered (a cut network), and when to ask it again.
    unanswered_since: Option<Instant>,
    ask_again_at: Option<Instant>,
}

/// A record tick begun: when its first row came, and each agent's row so far.
struct PendingTick {
    tick: u64,
    first_seen: Instant,
    slots: Vec<Option<AgentStateMsg>>,
}

/// Record ticks the collector holds without growing (more, on a host cut from the network,
/// grow it once).
const PENDING_TICKS: usize = 64;

/// At most this many record ticks are asked of the other hosts in one question.
const ASK_TICKS_MAX: u64 = 1024;
/// A host that does not answer is asked again for this long (longer than TCP's backoff on a
/// network cut for a few seconds) before its missing rows count missing.
const ASK_AGAIN_FOR: Duration = Duration::from_secs(20);
/// How long to wait before asking again a host that did not answer.
const ASK_AGAIN_AFTER: Duration = Duration::from_millis(250);

impl RecordCollector {
    pub(super) fn new(scenario: &Scenario, give_up_after: Option<Duration>) -> Self {
        Self {
            agent_count: scenario.agent_count(),
            record_every: scenario.record_every_ticks(),
            next_tick: 0,
            pending: VecDeque::with_capacity(PENDING_TICKS),
            spare_slots: Vec::with_capacity(PENDING_TICKS),
            rows: Vec::with_capacity(scenario.agent_count()),
            give_up_after,
            missing_rows: 0,
            rows_from_hosts: 0,
            asked_through: None,
            unanswered_since: None,
            ask_again_at: None,
        }
    }

    /// Take the record samples waiting on `subscriber` (and the rows the other hosts sent when
    /// asked), and write every record tick that is complete, or overdue, in order. A realtime
    /// tick overdue for want of another host's agents' rows waits until that host was asked
    /// for them: the link loses rows on a cut network, the host keeps them.
    pub(super) fn drain(
        &mut self,
        subscriber: &Sub<AgentStateMsg>,
        sink: &mut RecordSink,
        hosts: &mut Hosts,
    ) -> Result<(), RunError> {
        transport::drain(subscriber, "records", |msg| {
            self.keep(msg);
        })?;
        if let Some(answer) = hosts.take_rows() {
            for msg in answer.states {
                if self.keep(msg) {
                    self.rows_from_hosts += 1;
                }
            }
            if answer.answered_all {
                self.unanswered_since = None;
            } else {
                let since = *self.unanswered_since.get_or_insert_with(Instant::now);
                if since.elapsed() < ASK_AGAIN_FOR {
                    // Ask again, a little later, for what is still missing.
                    self.asked_through = None;
                    self.ask_again_at = Some(Instant::now() + ASK_AGAIN_AFTER);
                }
            }
        }
        while let Some(PendingTick {
            tick,
            first_seen,
            slots,
        }) = self.pending.front()
        {
            let tick = *tick;
            let complete = tick == self.next_tick && slots.iter().all(Option::is_some);
            let overdue = self
                .give_up_after
                .is_some_and(|wait| first_seen.elapsed() >= wait);
            if !complete && !overdue {
                break;
            }
            if !complete {
                if hosts.rows_waiting() {
                    break;
                }
                let asked = self.asked_through.is_some_and(|through| tick <= through);
                let elsewhere_missing = slots
                    .iter()
                    .enumerate()
                    .any(|(index, slot)| slot.is_none() && hosts.host_present(index + 1));
                if !asked && elsewhere_missing {
                    if self.ask_again_at.is_some_and(|at| Instant::now() < at) {
                        break;
                    }
                    let newest = self.pending.back().map_or(tick, |p| p.tick);
                    let through = newest.min(tick + (ASK_TICKS_MAX - 1) * self.record_every);
                    hosts.ask_rows(tick, through);
                    self.asked_through = Some(through);
                    break;
                }
            }
            let Some(PendingTick { slots, .. }) = self.pending.pop_front() else {
                break;
            };
            // Record ticks nobody sent at all are skipped.
            let skipped = (tick - self.next_tick) / self.record_every;
            self.missing_rows += skipped * self.agent_count as u64;
            self.missing_rows += slots.iter().filter(|s| s.is_none()).count() as u64;
            self.rows.clear();
            self.rows
                .extend(slots.iter().flatten().map(|msg| RecordRow {
                    tick: msg.tick,
                    agent: msg.agent_id as usize - 1,
                    state: state_of(msg),
                    totals: TickTotals {
                        control_effort: msg.control_effort,
                        thrust_saturations: msg.thrust_saturations,
                    },
                }));
            self.spare_slots.push(slots);
            sink.record_tick(&self.rows)?;
            self.next_tick = tick + self.record_every;
        }
        Ok(())
    }
}

impl RecordCollector {
    /// Keep one record sample for its tick, unless it is not one (a tick already written, not
    /// a record tick, an agent that does not exist, a state not finite); whether it filled a
    /// slot that was empty.
    fn keep(&mut self, msg: AgentStateMsg) -> bool {
        let index = msg.agent_id as usize;
        if index == 0
            || index > self.agent_count
            || msg.tick < self.next_tick
            || !msg.tick.is_multiple_of(self.record_every)
            || !runtime::transport::plausible_state(&msg, index, None)
        {
            return false;
        }
        // Kept in tick order, each tick once.
        let at = self.pending.partition_point(|p| p.tick < msg.tick);
        if self.pending.get(at).is_none_or(|p| p.tick != msg.tick) {
            let mut slots = self
                .spare_slots
                .pop()
                .unwrap_or_else(|| vec![None; self.agent_count]);
            slots.fill(None);
            let begun = PendingTick {
                tick: msg.tick,
                first_seen: Instant::now(),
                slots,
            };
            self.pending.insert(at, begun);
        }
        self.pending[at].slots[index - 1].replace(msg).is_none()
    }
}

pub(super) fn state_of(msg: &AgentStateMsg) -> AgentState {
    AgentState {
        plant: PlantState { values: msg.plant },
        integral: msg.integral,
    }
}
