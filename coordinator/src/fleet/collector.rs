//! The record stream: every agent's row of every record tick, in order, into the run's files.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use control::plant::PlantState;
use control::vehicle::{AgentState, TickTotals};
use ipc_types::AgentStateMsg;
use runtime::transport::{self, Sub};
use scenario::Scenario;

use crate::records::writer::RunWriter;
use crate::records::RecordRow;

use super::*;

/// Collects record samples (which may arrive out of order between agents) into complete
/// record ticks, written in order. In realtime a tick still incomplete after `give_up_after`
/// (an agent is down) is written with the agents that sent it.
pub(super) struct RecordCollector {
    pub(super) agent_count: usize,
    pub(super) record_every: u64,
    pub(super) next_tick: u64,
    pub(super) pending: BTreeMap<u64, (Instant, Vec<Option<AgentStateMsg>>)>,
    pub(super) rows: Vec<RecordRow>,
    pub(super) give_up_after: Option<Duration>,
    /// Agent rows missing from the written record ticks.
    pub(super) missing_rows: u64,
}

impl RecordCollector {
    pub(super) fn new(scenario: &Scenario, give_up_after: Option<Duration>) -> Self {
        Self {
            agent_count: scenario.agent_count(),
            record_every: scenario.record_every_ticks(),
            next_tick: 0,
            pending: BTreeMap::new(),
            rows: Vec::with_capacity(scenario.agent_count()),
            give_up_after,
            missing_rows: 0,
        }
    }

    pub(super) fn drain(
        &mut self,
        subscriber: &Sub<AgentStateMsg>,
        writer: &mut RunWriter,
    ) -> Result<(), RunError> {
        let (agent_count, record_every, next_tick) =
            (self.agent_count, self.record_every, self.next_tick);
        let pending = &mut self.pending;
        transport::drain(subscriber, "records", |msg| {
            let index = msg.agent_id as usize;
            if index == 0
                || index > agent_count
                || msg.tick < next_tick
                || !msg.tick.is_multiple_of(record_every)
                || !msg.plant.iter().all(|v| v.is_finite())
            {
                return;
            }
            let (_, slots) = pending
                .entry(msg.tick)
                .or_insert_with(|| (Instant::now(), vec![None; agent_count]));
            slots[index - 1] = Some(msg);
        })?;
        while let Some(entry) = self.pending.first_entry() {
            let tick = *entry.key();
            let (first_seen, slots) = entry.get();
            let complete = tick == self.next_tick && slots.iter().all(Option::is_some);
            let overdue = self
                .give_up_after
                .is_some_and(|wait| first_seen.elapsed() >= wait);
            if !complete && !overdue {
                break;
            }
            let (_, slots) = entry.remove();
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
            writer.record_tick(&self.rows)?;
            self.next_tick = tick + self.record_every;
        }
        Ok(())
    }
}

pub(super) fn state_of(msg: &AgentStateMsg) -> AgentState {
    AgentState {
        plant: PlantState { values: msg.plant },
        integral: msg.integral,
    }
}
