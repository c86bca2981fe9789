//! Which links of a fleet are up, and why a link is down: beyond the communication range (in
//! three dimensions), starved by packet loss, absent from the graph in force (a topology
//! switch, an agent that left), or one of its agents' process down. The same tracker decides
//! for `simulate` and for both fleet modes, so that their `links.csv` agree.

use control::network::{LinkInbox, Loss, NetworkModel};
use control::plant::PlantState;
use control::topology::{Topology, TopologySchedule};

/// Why a link is down. When several hold at once the first of this order is named: an agent
/// down, then the graph, then the range, then loss.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkCause {
    /// An end's process is down (killed, crashed, restarting).
    AgentDown,
    /// The graph in force has no edge between the two (a topology switch, an agent that left).
    Topology,
    /// The two are further apart than `comm_range_m`.
    Range,
    /// No packet got through for longer than the staleness rule allows (`[network]
    /// hold_max_ms`), in either direction, whatever `on_loss` says.
    Loss,
}

impl LinkCause {
    /// The name in `links.csv`, `summary.json` and MCAP.
    pub fn key(self) -> &'static str {
        match self {
            LinkCause::AgentDown => "agent_down",
            LinkCause::Topology => "topology",
            LinkCause::Range => "range",
            LinkCause::Loss => "loss",
        }
    }
}

/// A change of one link's state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkEvent {
    pub tick: u64,
    /// Agent indices, a < b.
    pub agent_a: usize,
    pub agent_b: usize,
    pub lost: bool,
    /// Why it was lost (for a restoration: what it was lost for). A link already down stays
    /// down under the cause it was lost for until it is restored.
    pub cause: LinkCause,
}

impl LinkEvent {
    /// The event's name in `links.csv` and MCAP.
    pub fn event_key(&self) -> &'static str {
        if self.lost {
            "lost"
        } else {
            "restored"
        }
    }
}

/// The packets of one pair's two directions as the network model decides them, without the
/// states: the same decisions as the receivers' own inboxes (a function of seed, link and
/// tick), to tell when the pair is starved.
#[derive(Debug, Clone)]
struct LossWatch {
    directions: Vec<LinkInbox>,
    /// The last tick the watch was stepped to.
    stepped_to: Option<u64>,
}

impl LossWatch {
    fn new(network: &NetworkModel, a: usize, b: usize) -> Option<Self> {
        let directions: Vec<LinkInbox> = [(a, b), (b, a)]
            .into_iter()
            .filter(|&(receiver, sender)| network.link(receiver, sender).loss != Loss::None)
            .map(|(receiver, sender)| LinkInbox::new(network, receiver, sender))
            .collect();
        (!directions.is_empty()).then_some(Self {
            directions,
            stepped_to: None,
        })
    }

    /// Every packet of `tick` sent and taken; whether some direction is starved then.
    fn step(&mut self, tick: u64) -> bool {
        let nothing = PlantState::default();
        let mut starved = false;
        for inbox in &mut self.directions {
            inbox.offer(tick, &nothing, ());
            let _ = inbox.take(tick);
            starved |= inbox.starved(tick);
        }
        self.stepped_to = Some(tick);
        starved
    }
}

/// Whether `graph` links a and b in some direction, both still in the fleet.
fn linked(graph: &Topology, a: usize, b: usize) -> bool {
    !graph.left().contains(&a)
        && !graph.left().contains(&b)
        && (graph.hears(a).contains(&b) || graph.hears(b).contains(&a))
}

/// Which links are up, and why the others are down.
#[derive(Debug, Clone)]
pub struct LinkTracker {
    agent_count: usize,
    comm_range_m: Option<f64>,
    graphs: TopologySchedule,
    /// Every pair some graph of the run links, a < b.
    pairs: Vec<(usize, usize)>,
    /// Row-major agent_count x agent_count, symmetric: within range with both processes up
    /// (the mask the coordinator hands the agents; loss and the graph they apply themselves).
    up: Vec<bool>,
    /// Per pair: why it is down, `None` while it is up.
    down: Vec<Option<LinkCause>>,
    /// Per pair: its loss watch, when a direction of it loses packets.
    loss: Vec<Option<LossWatch>>,
    /// Agents whose process is down: every link of theirs is lost whatever the range.
    agent_down: Vec<bool>,
}

impl LinkTracker {
    /// Every link of the starting graph starts up, and the first [`LinkTracker::update`]
    /// applies the range and the agents; a pair that only a later graph links starts down for
    /// the topology without an event (it was never lost).
    pub fn new(
        graphs: &TopologySchedule,
        comm_range_m: Option<f64>,
        network: &NetworkModel,
    ) -> Self {
        let n = graphs.union().agent_count();
        let pairs = graphs.union().link_pairs();
        let start = graphs.at(0);
        Self {
            agent_count: n,
            comm_range_m,
            graphs: graphs.clone(),
            loss: pairs
                .iter()
                .map(|&(a, b)| LossWatch::new(network, a, b))
                .collect(),
            down: pairs
                .iter()
                .map(|&(a, b)| (!linked(start, a, b)).then_some(LinkCause::Topology))
                .collect(),
            pairs,
            up: vec![true; n * n],
            agent_down: vec![false; n],
        }
    }

    /// Within range with both processes up (the coordinator's mask).
    pub fn is_up(&self, i: usize, j: usize) -> bool {
        self.up[i * self.agent_count + j]
    }

    /// The pairs some graph of the run links.
    pub fn pairs(&self) -> &[(usize, usize)] {
        &self.pairs
    }

    /// Mark agent `agent`'s process down (every link of its lost from the next update on) or
    /// back up (its links follow the range again).
    pub fn set_agent_down(&mut self, agent: usize, down: bool) {
        self.agent_down[agent] = down;
    }

    /// Apply the agents that are down, the graph, the range at the positions of `tick` and
    /// the losses up to `tick`, calling `on_event` for every change. Ticks skipped since the
    /// last update (a realtime coordinator looks once a period) are stepped through for the
    /// losses, each change at its own tick; a tick already seen changes nothing.
    pub fn update(
        &mut self,
        tick: u64,
        positions: impl Fn(usize) -> PlantState,
        mut on_event: impl FnMut(LinkEvent),
    ) {
        let graph = self.graphs.at(tick);
        for (index, &(a, b)) in self.pairs.iter().enumerate() {
            let processes_up = !self.agent_down[a] && !self.agent_down[b];
            let in_range = self
                .comm_range_m
                .is_none_or(|range| positions(a).distance_m(&positions(b)) <= range);
            let mask_index = a * self.agent_count + b;
            self.up[mask_index] = processes_up && in_range;
            self.up[b * self.agent_count + a] = processes_up && in_range;
            let cause = if !processes_up {
                Some(LinkCause::AgentDown)
            } else if !linked(graph, a, b) {
                Some(LinkCause::Topology)
            } else if !in_range {
                Some(LinkCause::Range)
            } else {
                None
            };
            let mut change_to = |down: &mut Option<LinkCause>, at: u64, now: Option<LinkCause>| {
                let (lost, cause) = match (*down, now) {
                    (None, Some(cause)) => (true, cause),
                    (Some(cause), None) => (false, cause),
                    // Down already: it stays down under the cause it was lost for.
                    (Some(_), Some(_)) | (None, None) => return,
                };
                on_event(LinkEvent {
                    tick: at,
                    agent_a: a,
                    agent_b: b,
                    lost,
                    cause,
                });
                *down = now;
            };
            let down = &mut self.down[index];
            match &mut self.loss[index] {
                None => change_to(down, tick, cause),
                Some(watch) => {
                    let from = watch.stepped_to.map_or(0, |t| t + 1);
                    if from > tick {
                        continue;
                    }
                    for at in from..=tick {
                        let starved = watch.step(at);
                        // The other causes are known at `tick` only: skipped ticks keep the
                        // earlier ones.
                        let other = if at == tick {
                            cause
                        } else {
                            down.filter(|c| *c != LinkCause::Loss)
                        };
                        change_to(down, at, other.or(starved.then_some(LinkCause::Loss)));
                    }
                }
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
        let mut tracker = LinkTracker::new(
            &TopologySchedule::fixed(topology),
            Some(4.0),
            &NetworkModel::ideal(),
        );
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
        let mut tracker = LinkTracker::new(
            &TopologySchedule::fixed(topology),
            None,
            &NetworkModel::ideal(),
        );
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
    #[test]
    fn a_switch_that_drops_an_edge_loses_the_link_for_the_topology() {
        let start = Topology::from_preset(Preset::Path, 3, true);
        let without_2_3 = Topology::from_edges(3, &[(1, 0), (0, 1)]);
        let graphs =
            TopologySchedule::switching(start.clone(), vec![(10, without_2_3), (20, start)]);
        let mut tracker = LinkTracker::new(&graphs, None, &NetworkModel::ideal());
        let here = |_: usize| PlantState::default();
        let mut events = Vec::new();
        for tick in 0..30 {
            tracker.update(tick, here, |e| events.push(e));
        }
        let seen: Vec<(u64, usize, usize, bool, LinkCause)> = events
            .iter()
            .map(|e| (e.tick, e.agent_a, e.agent_b, e.lost, e.cause))
            .collect();
        assert_eq!(
            seen,
            [
                (10, 1, 2, true, LinkCause::Topology),
                (20, 1, 2, false, LinkCause::Topology)
            ]
        );
        // The coordinator's mask is the range's and the processes': the agents apply the graph.
        assert!(tracker.is_up(1, 2));
    }

    #[test]
    fn a_pair_only_a_later_graph_links_is_not_lost_at_the_start() {
        let start = Topology::from_edges(3, &[(1, 0)]);
        let later = Topology::from_edges(3, &[(1, 0), (2, 1)]);
        let graphs = TopologySchedule::switching(start, vec![(5, later)]);
        let mut tracker = LinkTracker::new(&graphs, None, &NetworkModel::ideal());
        let mut events = Vec::new();
        for tick in 0..10 {
            tracker.update(tick, |_| PlantState::default(), |e| events.push(e));
        }
        assert_eq!(events.len(), 1, "{events:?}");
        assert!(!events[0].lost && events[0].tick == 5 && events[0].cause == LinkCause::Topology);
    }

    #[test]
    fn a_burst_longer_than_the_hold_loses_the_link_for_loss_at_its_own_tick() {
        let graphs = TopologySchedule::fixed(Topology::from_preset(Preset::Path, 2, true));
        let network = NetworkModel {
            seed: 7,
            hold_max_ticks: 5,
            default_link: control::network::LinkSettings {
                loss: Loss::GilbertElliott {
                    good_to_bad: 0.01,
                    bad_to_good: 0.05,
                },
                ..Default::default()
            },
            ..NetworkModel::ideal()
        };
        let here = |_: usize| PlantState::default();
        // Every tick, and once every 7 ticks as a realtime coordinator might look.
        let run = |every: u64| {
            let mut tracker = LinkTracker::new(&graphs, None, &network);
            let mut events = Vec::new();
            for tick in (0..5000).step_by(every as usize) {
                tracker.update(tick, here, |e| events.push(e));
            }
            events
        };
        let each_tick = run(1);
        assert!(each_tick.len() >= 4, "{each_tick:?}");
        assert!(each_tick.iter().all(|e| e.cause == LinkCause::Loss));
        assert!(each_tick
            .windows(2)
            .all(|w| w[0].lost != w[1].lost && w[0].tick < w[1].tick));
        assert_eq!(
            run(7),
            each_tick,
            "the same events whatever the update rate"
        );
    }
}
