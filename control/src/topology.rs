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

/// The directed interaction graph: `hears[i]` lists the agents whose state agent i receives
/// (a_ij = 1).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topology {
    hears: Vec<Vec<usize>>,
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
        if !cooperative_leader {
            hears[LEADER].clear();
        }
        for list in &mut hears {
            list.sort_unstable();
        }
        Self { hears }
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
        Self { hears }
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
        !self.hears[LEADER].is_empty()
    }

    /// Unordered pairs (a < b) joined by a link in at least one direction: the links the
    /// communication range can break.
    pub fn link_pairs(&self) -> Vec<(usize, usize)> {
        let mut pairs = Vec::new();
        for (i, heard) in self.hears.iter().enumerate() {
            for &j in heard {
                let pair = (i.min(j), i.max(j));
                if !pairs.contains(&pair) {
                    pairs.push(pair);
                }
            }
        }
        pairs.sort_unstable();
        pairs
    }

    /// Lemma 2's condition: the agents that no directed path from the reference (through the
    /// leader) reaches. Empty when the graph has a spanning tree rooted at the reference.
    pub fn unreachable_from_reference(&self) -> Vec<usize> {
        let n = self.agent_count();
        let mut reached = vec![false; n];
        if n == 0 {
            return Vec::new();
        }
        reached[LEADER] = true;
        let mut frontier = vec![LEADER];
        while let Some(j) = frontier.pop() {
            for (i, heard) in self.hears.iter().enumerate() {
                if !reached[i] && heard.contains(&j) {
                    reached[i] = true;
                    frontier.push(i);
                }
            }
        }
        (0..n).filter(|&i| !reached[i]).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
