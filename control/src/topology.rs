//! Who hears whom. Agents are indexed from 0 in code and numbered from 1 in files and output
//! (as in the paper); agent 1 (index 0) is the leader, the only one the reference reaches
//! (Q = diag(1, 0, ..., 0), eq. 19).

/// Index of the leader, the agent that sees the reference.
pub const LEADER: usize = 0;

/// The shapes a scenario can name instead of listing edges.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preset {
    /// 1 - 2 - ... - N, undirected between followers (the paper's Figure 4).
    Path,
    /// The path closed from N back to 1: every agent hears its two ring neighbours.
    Ring,
    /// Every follower hears the leader.
    Star,
    /// Every agent hears every other.
    Complete,
}

impl Preset {
    /// The name a scenario file gives it.
    pub fn key(self) -> &'static str {
        match self {
            Preset::Path => "path",
            Preset::Ring => "ring",
            Preset::Star => "star",
            Preset::Complete => "complete",
        }
    }
}

/// The directed interaction graph: `hears[i]` lists the agents whose state agent i receives
/// (a_ij = 1), and the leader, the one agent the reference reaches (q_leader = 1).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topology {
    hears: Vec<Vec<usize>>,
    leader: usize,
    /// Agents that left the fleet (sorted): no links, not part of H.
    left: Vec<usize>,
}

impl Topology {
    /// A preset shape over `agent_count` agents. The leader hears its followers only when
    /// `cooperative_leader` is set (H_(b) rather than H_(a) in the paper).
    pub fn from_preset(preset: Preset, agent_count: usize, cooperative_leader: bool) -> Self {
        let n = agent_count;
        let mut hears: Vec<Vec<usize>> = vec![Vec::new(); n];
        let undirected = |hears: &mut Vec<Vec<usize>>, a: usize, b: usize| {
            if a != b && !hears[a].contains(&b) {
                hears[a].push(b);
            }
            if a != b && !hears[b].contains(&a) {
                hears[b].push(a);
            }
        };
        match preset {
            Preset::Path => (1..n).for_each(|i| undirected(&mut hears, i - 1, i)),
            Preset::Ring => (0..n).for_each(|i| undirected(&mut hears, i, (i + 1) % n)),
            Preset::Star => (1..n).for_each(|i| undirected(&mut hears, LEADER, i)),
            Preset::Complete => {
                for i in 0..n {
                    for j in i + 1..n {
                        undirected(&mut hears, i, j);
                    }
                }
            }
        }
        for list in &mut hears {
            list.sort_unstable();
        }
        let topology = Self {
            hears,
            leader: LEADER,
            left: Vec::new(),
        };
        if cooperative_leader {
            topology
        } else {
            topology.non_cooperative()
        }
    }

    /// An explicit list of (i, j) index pairs meaning "i hears j".
    pub fn from_edges(agent_count: usize, edges: &[(usize, usize)]) -> Self {
        let mut hears: Vec<Vec<usize>> = vec![Vec::new(); agent_count];
        for &(i, j) in edges {
            if i != j && !hears[i].contains(&j) {
                hears[i].push(j);
            }
        }
        for list in &mut hears {
            list.sort_unstable();
        }
        Self {
            hears,
            leader: LEADER,
            left: Vec::new(),
        }
    }

    /// The same graph with the reference reaching `leader` instead (Q moves to it).
    pub fn with_leader(mut self, leader: usize) -> Self {
        self.leader = leader;
        self
    }

    /// The same graph without `gone`'s links: nobody hears them and they hear nobody (agents
    /// that left the fleet).
    pub fn without(mut self, gone: &[usize]) -> Self {
        for (i, list) in self.hears.iter_mut().enumerate() {
            if gone.contains(&i) {
                list.clear();
            } else {
                list.retain(|j| !gone.contains(j));
            }
        }
        self.left
            .extend(gone.iter().copied().filter(|g| *g < self.hears.len()));
        self.left.sort_unstable();
        self.left.dedup();
        self
    }

    /// The agents still in the fleet, in order.
    pub fn present(&self) -> Vec<usize> {
        (0..self.hears.len())
            .filter(|i| !self.left.contains(i))
            .collect()
    }

    /// The agents that left the fleet.
    pub fn left(&self) -> &[usize] {
        &self.left
    }

    /// The same graph with the leader hearing nobody (a non-cooperative leader, H_(a)).
    pub fn non_cooperative(mut self) -> Self {
        self.hears[self.leader].clear();
        self
    }

    /// The agent the reference reaches.
    pub fn leader(&self) -> usize {
        self.leader
    }

    pub fn agent_count(&self) -> usize {
        self.hears.len()
    }

    /// The agents agent `i` hears, sorted.
    pub fn hears(&self, i: usize) -> &[usize] {
        &self.hears[i]
    }

    /// Whether the leader hears any follower (a cooperative leader).
    pub fn leader_is_cooperative(&self) -> bool {
        !self.hears[self.leader].is_empty()
    }

    /// Unordered pairs (a < b) joined by a link in at least one direction, sorted: the links
    /// the communication range can break. Link k of the link mask is the k-th of the union
    /// graph's pairs ([`link_number`]).
    pub fn link_pairs(&self) -> Vec<(usize, usize)> {
        let mut pairs: Vec<(usize, usize)> = self
            .hears
            .iter()
            .enumerate()
            .flat_map(|(i, heard)| heard.iter().map(move |&j| (i.min(j), i.max(j))))
            .collect();
        pairs.sort_unstable();
        pairs.dedup();
        pairs
    }

    /// Lemma 2's condition: the agents still in the fleet that no directed path from the
    /// reference (through the leader) reaches. Empty when the graph has a spanning tree rooted
    /// at the reference.
    pub fn unreachable_from_reference(&self) -> Vec<usize> {
        let n = self.agent_count();
        let mut reached = vec![false; n];
        if n == 0 {
            return Vec::new();
        }
        reached[self.leader] = true;
        let mut frontier = vec![self.leader];
        while let Some(j) = frontier.pop() {
            for (i, heard) in self.hears.iter().enumerate() {
                if !reached[i] && heard.contains(&j) {
                    reached[i] = true;
                    frontier.push(i);
                }
            }
        }
        (0..n)
            .filter(|&i| !reached[i] && !self.left.contains(&i))
            .collect()
    }
}

/// The number of the link between agents `a` and `b` among `pairs` (a graph's
/// [`Topology::link_pairs`]): its bit in the link mask; `None` if no graph links them.
pub fn link_number(pairs: &[(usize, usize)], a: usize, b: usize) -> Option<usize> {
    pairs.binary_search(&(a.min(b), a.max(b))).ok()
}

/// The interaction graph over a run, the paper's open issue of time-varying topology
/// (section 6): graphs that replace each other at given ticks. The one home of "does agent i
/// hear agent j at tick t".
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopologySchedule {
    /// (first tick, graph), sorted by tick, the first at tick 0.
    phases: Vec<(u64, Topology)>,
    /// Every edge of any phase: who may ever hear whom (subscriptions, range emulation).
    union: Topology,
}

impl TopologySchedule {
    /// One graph for the whole run.
    pub fn fixed(topology: Topology) -> Self {
        Self {
            union: topology.clone(),
            phases: vec![(0, topology)],
        }
    }

    /// `initial` from tick 0, then each (tick, graph) from its tick on. Switches must come in
    /// order of their ticks, each after tick 0, over the same agents.
    pub fn switching(initial: Topology, switches: Vec<(u64, Topology)>) -> Self {
        let n = initial.agent_count();
        let mut phases = vec![(0, initial)];
        phases.extend(switches);
        let mut edges = Vec::new();
        for (_, graph) in &phases {
            for i in 0..n.min(graph.agent_count()) {
                edges.extend(graph.hears(i).iter().map(|&j| (i, j)));
            }
        }
        Self {
            union: Topology::from_edges(n, &edges),
            phases,
        }
    }

    /// Every edge that any phase has.
    pub fn union(&self) -> &Topology {
        &self.union
    }

    /// The graphs and the ticks they start at.
    pub fn phases(&self) -> &[(u64, Topology)] {
        &self.phases
    }

    /// The graph in force at `tick`.
    pub fn at(&self, tick: u64) -> &Topology {
        let phase = self.phases.iter().rev().find(|(start, _)| *start <= tick);
        phase.map_or(&self.union, |(_, graph)| graph)
    }

    /// The agent the reference reaches at `tick`.
    pub fn leader_at(&self, tick: u64) -> usize {
        self.at(tick).leader()
    }

    /// Whether agent `agent` becomes the leader at `tick` (a change of leader).
    pub fn takes_over_at(&self, agent: usize, tick: u64) -> bool {
        tick > 0 && self.leader_at(tick) == agent && self.leader_at(tick - 1) != agent
    }

    /// Whether agent `agent` leads at any time of the run (it listens to the reference).
    pub fn ever_leads(&self, agent: usize) -> bool {
        self.phases.iter().any(|(_, graph)| graph.leader() == agent)
    }

    /// a_ij at `tick`: whether agent `i` hears agent `j` then.
    pub fn hears_at(&self, tick: u64, i: usize, j: usize) -> bool {
        self.at(tick).hears(i).contains(&j)
    }

    /// The shortest time a graph is in force, in ticks, over a run of `ticks` (`None` without
    /// switches).
    pub fn min_dwell_ticks(&self, ticks: u64) -> Option<u64> {
        if self.phases.len() < 2 {
            return None;
        }
        let ends = self.phases.iter().skip(1).map(|(start, _)| *start);
        let starts = self.phases.iter().map(|(start, _)| *start);
        let mut dwell: Vec<u64> = starts
            .zip(ends.chain(std::iter::once(
                ticks.max(self.phases[self.phases.len() - 1].0),
            )))
            .map(|(start, end)| end.saturating_sub(start))
            .collect();
        // The last graph's own stretch counts only if the run reaches it.
        if dwell.last() == Some(&0) {
            dwell.pop();
        }
        dwell.into_iter().min()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_schedule_answers_per_tick_and_keeps_every_edge_in_its_union() {
        let a = Topology::from_preset(Preset::Path, 3, false);
        let b = Topology::from_preset(Preset::Path, 3, true);
        let schedule = TopologySchedule::switching(a.clone(), vec![(100, b.clone()), (250, a)]);
        assert!(!schedule.hears_at(99, 0, 1));
        assert!(schedule.hears_at(100, 0, 1) && schedule.hears_at(249, 0, 1));
        assert!(!schedule.hears_at(250, 0, 1));
        assert!(schedule.hears_at(0, 1, 0) && schedule.hears_at(300, 2, 1));
        assert_eq!(schedule.union(), &b);
        assert_eq!(schedule.min_dwell_ticks(1000), Some(100));
        assert_eq!(schedule.min_dwell_ticks(260), Some(10));
        assert_eq!(TopologySchedule::fixed(b).min_dwell_ticks(1000), None);
    }

    #[test]
    fn paper_path_non_cooperative_and_cooperative() {
        let a = Topology::from_preset(Preset::Path, 5, false);
        assert_eq!(a.hears(0), &[] as &[usize]);
        assert_eq!(a.hears(1), &[0, 2]);
        assert_eq!(a.hears(4), &[3]);
        let b = Topology::from_preset(Preset::Path, 5, true);
        assert_eq!(b.hears(0), &[1]);
        assert_eq!(b.link_pairs(), vec![(0, 1), (1, 2), (2, 3), (3, 4)]);
    }

    #[test]
    fn unreachable_agents_are_named() {
        // 3 hears 2, 2 hears 3, nobody hears the leader: agents 2 and 3 (indices 1, 2) are cut off.
        let t = Topology::from_edges(3, &[(1, 2), (2, 1)]);
        assert_eq!(t.unreachable_from_reference(), vec![1, 2]);
        let ring = Topology::from_preset(Preset::Ring, 6, false);
        assert!(ring.unreachable_from_reference().is_empty());
    }
}
