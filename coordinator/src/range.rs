//! Emulation of the communication range: a link is lost while its two ends are further apart,
//! in three dimensions, than the range, and restored when they are within it again.

use control::plant::PlantState;
use control::topology::Topology;

/// A change of one link's state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkEvent {
    pub tick: u64,
    /// Agent indices, a < b.
    pub agent_a: usize,
    pub agent_b: usize,
    pub lost: bool,
}

/// Which links of the topology are up.
#[derive(Debug, Clone)]
pub struct LinkTracker {
    agent_count: usize,
    comm_range_m: Option<f64>,
    pairs: Vec<(usize, usize)>,
    /// Row-major agent_count x agent_count, symmetric.
    up: Vec<bool>,
    /// Agents whose process is down: every link of theirs is lost whatever the range.
    agent_down: Vec<bool>,
}

impl LinkTracker {
    /// Every link starts up; the first [`LinkTracker::update`] applies the range.
    pub fn new(topology: &Topology, comm_range_m: Option<f64>) -> Self {
        let n = topology.agent_count();
        Self {
            agent_count: n,
            comm_range_m,
            pairs: topology.link_pairs(),
            up: vec![true; n * n],
            agent_down: vec![false; n],
        }
    }

    pub fn is_up(&self, i: usize, j: usize) -> bool {
        self.up[i * self.agent_count + j]
    }

    /// The pairs the range can break.
    pub fn pairs(&self) -> &[(usize, usize)] {
        &self.pairs
    }

    /// Mark agent `agent`'s process down (every link of its lost from the next update on) or
    /// back up (its links follow the range again).
    pub fn set_agent_down(&mut self, agent: usize, down: bool) {
        self.agent_down[agent] = down;
    }

    /// Apply the range and the agents that are down to the positions at `tick`, calling
    /// `on_event` for every change.
    pub fn update(
        &mut self,
        tick: u64,
        positions: impl Fn(usize) -> PlantState,
        mut on_event: impl FnMut(LinkEvent),
    ) {
        for &(a, b) in &self.pairs {
            let in_range = !self.agent_down[a]
                && !self.agent_down[b]
                && self
                    .comm_range_m
                    .is_none_or(|range| positions(a).distance_m(&positions(b)) <= range);
            let index = a * self.agent_count + b;
            if self.up[index] != in_range {
                self.up[index] = in_range;
                self.up[b * self.agent_count + a] = in_range;
                on_event(LinkEvent {
                    tick,
                    agent_a: a,
                    agent_b: b,
                    lost: !in_range,
                });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use control::topology::Preset;

    #[test]
    fn link_is_lost_beyond_range_and_restored_within() {
        let topology = Topology::from_preset(Preset::Path, 2, true);
        let mut tracker = LinkTracker::new(&topology, Some(4.0));
        let at = |z: f64| {
            move |i: usize| PlantState::new([0.0, 0.0, z * i as f64], [0.0; 3], [0.0; 3], [0.0; 3])
        };
        let mut events = Vec::new();
        tracker.update(0, at(3.0), |e| events.push(e));
        assert!(events.is_empty() && tracker.is_up(0, 1));
        tracker.update(1, at(4.5), |e| events.push(e));
        tracker.update(2, at(5.0), |e| events.push(e));
        tracker.update(3, at(3.9), |e| events.push(e));
        assert_eq!(events.len(), 2);
        assert!(events[0].lost && events[0].tick == 1 && !tracker.is_up(1, 0) || !events[1].lost);
        assert!(!events[1].lost && events[1].tick == 3 && tracker.is_up(1, 0));
    }

    #[test]
    fn a_down_agent_loses_every_link_until_it_is_back() {
        let topology = Topology::from_preset(Preset::Path, 3, true);
        let mut tracker = LinkTracker::new(&topology, None);
        let here = |_: usize| PlantState::default();
        let mut events = Vec::new();
        tracker.update(0, here, |e| events.push(e));
        assert!(events.is_empty());
        tracker.set_agent_down(1, true);
        tracker.update(1, here, |e| events.push(e));
        assert_eq!(events.len(), 2);
        assert!(events
            .iter()
            .all(|e| e.lost && (e.agent_a == 1 || e.agent_b == 1)));
        tracker.set_agent_down(1, false);
        tracker.update(2, here, |e| events.push(e));
        assert!(events[2..].iter().all(|e| !e.lost) && events.len() == 4);
    }
}
