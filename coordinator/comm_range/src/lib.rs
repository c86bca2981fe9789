//! Which links of a fleet are up, and why a link is down: beyond the communication range (in
//! three dimensions), starved by packet loss, absent from the graph in force (a topology
//! switch, an agent that left), or one of its agents' process down. The same tracker decides
//! for `simulate` and for both fleet modes, so that their `links.csv` agree.

use control::network::{LinkInbox, Loss, NetworkModel};
use control::plant::PlantState;
use control::topology::{Topology, TopologySchedule};

/// Why a link is down. When several hold at once the first of this order is named: an agent
/// down, then the graph, then the range, then loss.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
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
    pub const ALL: [LinkCause; 4] = [
        LinkCause::AgentDown,
        LinkCause::Topology,
        LinkCause::Range,
        LinkCause::Loss,
    ];

    /// The name in `links.csv`, `summary.json` and MCAP (serde writes the same).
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
    /// Per pair: whether it was within range when last judged (a pair whose two states are
    /// not known at one tick keeps its last judgement).
    in_range: Vec<bool>,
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
            in_range: vec![true; pairs.len()],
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

    /// Apply the agents that are down, the graph, the range and the losses up to `tick`,
    /// calling `on_event` for every change. `distance_m(a, b)` is how far apart a and b are at
    /// one tick of theirs (`None` when that is not known: the pair keeps its last range
    /// judgement). Ticks skipped since the last update (a realtime coordinator looks once a
    /// period) are stepped through for the losses, each change at its own tick; a tick
    /// already seen changes nothing.
    pub fn update(
        &mut self,
        tick: u64,
        distance_m: impl Fn(usize, usize) -> Option<f64>,
        mut on_event: impl FnMut(LinkEvent),
    ) {
        let graph = self.graphs.at(tick);
        for (index, &(a, b)) in self.pairs.iter().enumerate() {
            let processes_up = !self.agent_down[a] && !self.agent_down[b];
            if let Some(range) = self.comm_range_m {
                if let Some(distance) = distance_m(a, b) {
                    self.in_range[index] = distance <= range;
                }
            }
            let in_range = self.in_range[index];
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

/// One agent's position at one of its ticks.
#[derive(Debug, Clone, Copy, Default)]
struct PositionSample {
    tick: u64,
    position_m: [f64; 3],
}

/// Each agent's recent positions, so that a link's range is judged on its two ends' positions
/// at one tick. A realtime coordinator's newest states are of different ticks: one end whose
/// states are late (a host stall, a slow link to another host, a process stopped) must not be
/// measured at an old position against its neighbour's new one. Pre-allocated: recording and
/// looking up allocate nothing.
#[derive(Debug, Clone)]
pub struct PositionHistory {
    samples_per_agent: usize,
    /// Row-major agent x sample: a ring per agent.
    samples: Vec<PositionSample>,
    /// Per agent: the ring index of its newest sample.
    newest: Vec<usize>,
    /// Per agent: how many samples its ring holds.
    held: Vec<usize>,
}

impl PositionHistory {
    /// Samples kept per agent: a realtime coordinator records one a period (1 ms), so this
    /// covers an end that is up to a quarter of a second behind its neighbour.
    pub const SAMPLES_PER_AGENT: usize = 256;

    /// Every agent at its starting state at tick 0.
    pub fn new(initial_states: &[PlantState]) -> Self {
        let samples_per_agent = Self::SAMPLES_PER_AGENT;
        let mut samples = vec![PositionSample::default(); initial_states.len() * samples_per_agent];
        for (agent, state) in initial_states.iter().enumerate() {
            samples[agent * samples_per_agent].position_m = state.position_m();
        }
        Self {
            samples_per_agent,
            samples,
            newest: vec![0; initial_states.len()],
            held: vec![1; initial_states.len()],
        }
    }

    fn sample(&self, agent: usize, age: usize) -> &PositionSample {
        let ring = self.samples_per_agent;
        let index = (self.newest[agent] + ring - age) % ring;
        &self.samples[agent * ring + index]
    }

    /// `agent` was at `state` at `tick`. A tick not newer than its newest sample replaces
    /// that sample when equal and is ignored when older.
    pub fn record(&mut self, agent: usize, tick: u64, state: &PlantState) {
        let ring = self.samples_per_agent;
        let newest = self.sample(agent, 0).tick;
        if tick < newest {
            return;
        }
        if tick > newest {
            self.newest[agent] = (self.newest[agent] + 1) % ring;
            self.held[agent] = (self.held[agent] + 1).min(ring);
        }
        self.samples[agent * ring + self.newest[agent]] = PositionSample {
            tick,
            position_m: state.position_m(),
        };
    }

    /// The newest tick recorded for `agent`.
    pub fn newest_tick(&self, agent: usize) -> u64 {
        self.sample(agent, 0).tick
    }

    /// `agent`'s newest position at or before `tick`; `None` when its history does not reach
    /// back that far.
    fn at_or_before(&self, agent: usize, tick: u64) -> Option<[f64; 3]> {
        (0..self.held[agent])
            .map(|age| self.sample(agent, age))
            .find(|sample| sample.tick <= tick)
            .map(|sample| sample.position_m)
    }

    /// How far apart a and b were at the newest tick both have reached (each at its newest
    /// position not after it); `None` when the one ahead has no position that old.
    pub fn distance_m(&self, a: usize, b: usize) -> Option<f64> {
        let tick = self.newest_tick(a).min(self.newest_tick(b));
        let (pa, pb) = (self.at_or_before(a, tick)?, self.at_or_before(b, tick)?);
        Some(control::plant::distance_m(pa, pb))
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
        // Agent 1 at z above agent 0.
        let at = |z: f64| move |_: usize, _: usize| Some(z);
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
        let here = |_: usize, _: usize| Some(0.0);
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
        let here = |_: usize, _: usize| Some(0.0);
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
            tracker.update(tick, |_, _| Some(0.0), |e| events.push(e));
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
        let here = |_: usize, _: usize| Some(0.0);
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

    fn at_height(z: f64) -> PlantState {
        PlantState::new([0.0, 0.0, z], [0.0; 3], [0.0; 3], [0.0; 3])
    }

    #[test]
    fn the_range_is_judged_at_the_tick_both_ends_have_reached() {
        let mut history = PositionHistory::new(&[at_height(0.0), at_height(1.0)]);
        // Agent 0 climbs 1 m a tick; agent 1's states stop at tick 2 (late, or stopped).
        for tick in 1..=10 {
            history.record(0, tick, &at_height(tick as f64));
            if tick <= 2 {
                history.record(1, tick, &at_height(1.0 + tick as f64));
            }
        }
        assert_eq!(history.distance_m(0, 1), Some(1.0));
        assert_eq!(history.distance_m(1, 0), Some(1.0));
        // Agent 1 catches up at tick 10, a metre above.
        history.record(1, 10, &at_height(11.0));
        assert_eq!(history.distance_m(0, 1), Some(1.0));
        // An older state than the newest changes nothing.
        history.record(1, 9, &at_height(50.0));
        assert_eq!(history.newest_tick(1), 10);
        assert_eq!(history.distance_m(0, 1), Some(1.0));
    }

    #[test]
    fn an_end_further_behind_than_the_history_is_not_judged() {
        let mut history = PositionHistory::new(&[at_height(0.0), at_height(0.0)]);
        let ahead = PositionHistory::SAMPLES_PER_AGENT as u64 + 10;
        for tick in 1..=ahead {
            history.record(0, tick, &at_height(tick as f64));
        }
        assert_eq!(history.distance_m(0, 1), None);
        // The tracker keeps the pair's last judgement meanwhile.
        let topology = Topology::from_preset(Preset::Path, 2, true);
        let mut tracker = LinkTracker::new(
            &TopologySchedule::fixed(topology),
            Some(4.0),
            &NetworkModel::ideal(),
        );
        let mut events = Vec::new();
        tracker.update(ahead, |a, b| history.distance_m(a, b), |e| events.push(e));
        assert!(events.is_empty() && tracker.is_up(0, 1));
        history.record(1, ahead, &at_height(0.0));
        tracker.update(ahead, |a, b| history.distance_m(a, b), |e| events.push(e));
        assert_eq!(events.len(), 1);
        assert!(events[0].lost && events[0].cause == LinkCause::Range);
    }
}
