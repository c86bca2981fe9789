//! The whole fleet in one process, deterministically: every agent steps from the states of
//! the same tick (the same schedule `run --mode lockstep` enforces across processes).

use std::path::Path;

use control::network::{LinkInbox, StateHistory};
use control::vehicle::{step_agent, take_over, AgentConfig, AgentState, TickInput, TickTotals};
use scenario::Scenario;

use comm_range::LinkTracker;

/// Why a simulation stopped early with an error.
#[derive(Debug, thiserror::Error)]
pub enum SimulateError {
    #[error(transparent)]
    Live(#[from] live::ServeError),
    #[error(transparent)]
    Output(#[from] OutputError),
    /// The records up to the tick before are on disk.
    #[error(
        "agent {agent}'s state {reason} at tick {tick} (t = {t_s} s): {state}; the records up \
         to then are kept"
    )]
    Diverged {
        agent: usize,
        tick: u64,
        t_s: f64,
        /// "became non-finite", or left the physical envelope.
        reason: String,
        state: String,
    },
}
use records::summary::{LinkNetworkSummary, Summary};
use records::writer::{OutputError, RunWriter};
use records::RecordRow;

/// What a simulation writes besides its records, and how fast it goes.
#[derive(Debug, Clone, Default)]
pub struct SimulateOutputs {
    /// Also write the run as `run.mcap`.
    pub mcap: bool,
    /// Serve the run live to Foxglove (`--live`).
    pub live: Option<live::LiveServer>,
    /// Simulated seconds per wall second to keep to (a live view's pace); `None`: as fast as
    /// the machine goes.
    pub pace: Option<f64>,
}

/// Run `scenario` to its end, writing its records into `out_dir`. `on_progress` is called
/// with the simulated time now and then.
pub fn simulate(
    scenario: &Scenario,
    out_dir: &Path,
    outputs: &SimulateOutputs,
    mut on_progress: impl FnMut(f64),
) -> Result<Summary, SimulateError> {
    let n = scenario.agent_count();
    let mut fleet = SimulatedFleet::new(scenario);
    let mut links = LinkTracker::new(
        &scenario.graphs,
        scenario.comm_range_m,
        &scenario.network.model,
    );
    let live = live::tap(outputs.live.as_ref(), &scenario.name)?;
    let mut writer = RunWriter::create(out_dir, scenario)?;
    writer.enable_messages(outputs.mcap, live)?;
    let pace = outputs.pace.map(live::Pace::new);
    let mut rows = Vec::with_capacity(n);
    let record_every = scenario.record_every_ticks();
    let progress_every = (scenario.loop_rate_hz as u64).max(1);
    let mut link_events = Vec::new();

    let ticks = scenario.tick_count();
    for tick in 0..=ticks {
        let states = &fleet.states;
        links.update(
            tick,
            |a, b| Some(states[a].plant.distance_m(&states[b].plant)),
            |e| link_events.push(e),
        );
        for event in link_events.drain(..) {
            writer.link_event(event)?;
        }
        if tick.is_multiple_of(record_every) {
            rows.clear();
            rows.extend((0..n).map(|agent| RecordRow {
                tick,
                agent,
                state: fleet.states[agent],
                totals: fleet.totals[agent],
            }));
            writer.record_tick(&rows)?;
            if let Some(pace) = &pace {
                pace.wait_for(scenario.tick_time_s(tick));
            }
        }
        if tick == ticks {
            break;
        }
        if tick.is_multiple_of(progress_every) {
            on_progress(scenario.tick_time_s(tick));
            // Ctrl-C (when the caller routes it to the flag): keep what was simulated.
            if runtime::rt::termination_requested() {
                writer.set_interrupted();
                break;
            }
        }
        if let Err(error) = fleet.step(scenario, tick, &links) {
            // What was recorded stays readable: summary.json says how it ended.
            writer.set_diverged(error.to_string());
            writer.finish(None)?;
            return Err(error);
        }
    }
    if !scenario.network.model.is_ideal() {
        writer.set_network(network_counts(&fleet.inboxes));
    }
    Ok(writer.finish(None)?)
}

/// Every agent of the fleet, each with what it hears through the emulated network.
struct SimulatedFleet {
    configs: Vec<AgentConfig>,
    states: Vec<AgentState>,
    /// The states of the next tick, filled while every agent steps from `states`.
    next_states: Vec<AgentState>,
    totals: Vec<TickTotals>,
    /// What each agent hears from each of its neighbours.
    inboxes: Vec<Vec<LinkInbox>>,
    histories: Vec<StateHistory>,
}

impl SimulatedFleet {
    fn new(scenario: &Scenario) -> Self {
        let n = scenario.agent_count();
        let network = &scenario.network.model;
        let states: Vec<AgentState> = scenario
            .initial_states
            .iter()
            .map(|&plant| AgentState::at(plant))
            .collect();
        SimulatedFleet {
            configs: (0..n).map(|i| scenario.agent_config(i)).collect(),
            next_states: states.clone(),
            states,
            totals: vec![TickTotals::default(); n],
            inboxes: (0..n)
                .map(|i| {
                    let hears = scenario.graphs.union().hears(i);
                    hears
                        .iter()
                        .map(|&j| LinkInbox::new(network, i, j))
                        .collect()
                })
                .collect(),
            histories: vec![StateHistory::new(network.history_ticks()); n],
        }
    }

    /// Every agent steps from the states of `tick` to those of the next; an agent whose state
    /// diverges stops the run.
    fn step(
        &mut self,
        scenario: &Scenario,
        tick: u64,
        links: &LinkTracker,
    ) -> Result<(), SimulateError> {
        let network = &scenario.network.model;
        let t_s = scenario.tick_time_s(tick);
        let reference = scenario.reference_for_tick(tick);
        let graph = scenario.graphs.at(tick);
        for i in 0..self.states.len() {
            self.histories[i].record(tick, &self.states[i].plant);
            for inbox in &mut self.inboxes[i] {
                inbox.offer(tick, &self.states[inbox.sender()].plant, ());
            }
            let history = &self.histories[i];
            let terms = self.inboxes[i]
                .iter_mut()
                .filter(|inbox| graph.hears(i).contains(&inbox.sender()))
                .filter(|inbox| links.is_up(i, inbox.sender()))
                .filter_map(|inbox| {
                    let offset_m = scenario.formation_offset(inbox.sender(), tick);
                    let received = inbox.take(tick)?;
                    network
                        .convention
                        .term(history, received.sent_tick, received.plant)
                        .map(|term| term.with_offset(offset_m))
                });
            let config = &self.configs[i];
            let mut state = self.states[i];
            let offset_m = scenario.formation_offset(i, tick);
            if scenario.graphs.takes_over_at(i, tick) {
                take_over(config, &mut state, &reference, &offset_m);
            }
            let leads = graph.leader() == i;
            let mut input =
                TickInput::new(leads.then_some(&reference), scenario.is_blocked(i, t_s));
            input.offset_m = offset_m;
            let report = step_agent(config, &mut state, terms, input);
            self.totals[i].add(&report, config.dt_s);
            if let Some(error) = divergence(scenario, i, tick + 1, &state) {
                return Err(error);
            }
            self.next_states[i] = state;
        }
        std::mem::swap(&mut self.states, &mut self.next_states);
        Ok(())
    }
}

/// Why agent `agent`'s state at `tick` stops the run, if it does: non-finite, or outside what a
/// quadrotor can reach.
fn divergence(
    scenario: &Scenario,
    agent: usize,
    tick: u64,
    state: &AgentState,
) -> Option<SimulateError> {
    let finite = state.plant.is_finite() && state.integral.iter().all(|v| v.is_finite());
    if finite && state.plant.within_envelope() {
        return None;
    }
    Some(SimulateError::Diverged {
        agent: agent + 1,
        tick,
        t_s: scenario.tick_time_s(tick),
        reason: if finite {
            format!(
                "diverged: it left what a quadrotor can reach ({})",
                control::plant::envelope_text()
            )
        } else {
            "became non-finite".to_string()
        },
        state: format!(
            "position {:?} m, attitude {:?} rad, xi {:?}",
            state.plant.position_m(),
            state.plant.attitude_rad(),
            state.integral
        ),
    })
}

/// Each link's counts, for summary.json.
fn network_counts(inboxes: &[Vec<LinkInbox>]) -> Vec<LinkNetworkSummary> {
    let mut links = Vec::new();
    for (receiver, of_receiver) in inboxes.iter().enumerate() {
        for inbox in of_receiver {
            links.push(LinkNetworkSummary::from_counts(
                receiver,
                inbox.sender(),
                &inbox.counts(),
            ));
        }
    }
    links
}

#[cfg(test)]
mod tests {
    use super::*;
    use control::channel::ConsensusGains;
    use nalgebra::RowVector2;

    #[test]
    fn a_diverging_state_stops_the_run_naming_agent_and_tick_and_keeps_the_records() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../scenarios/paper-case2-cooperative.toml");
        let mut scenario = Scenario::load(&path).expect("shipped scenario");
        scenario.duration_s = 5.0;
        // Gains no scenario file may hold any more: the sampled loop grows from tick to tick.
        scenario.gains = ConsensusGains {
            k: RowVector2::new(1e7, 1e7),
            f: 0.01,
            g: 1e7,
        };
        let dir = tempfile::tempdir().expect("temp dir");
        let error =
            simulate(&scenario, dir.path(), &Default::default(), |_| {}).expect_err("diverges");
        let SimulateError::Diverged { agent, tick, .. } = &error else {
            panic!("{error}");
        };
        assert!((1..=5).contains(agent) && *tick > 0, "{error}");
        let text = error.to_string();
        // Caught where it leaves the physical envelope, before it overflows.
        assert!(
            text.contains("diverged") && text.contains("at tick"),
            "{text}"
        );
        let rows = std::fs::read_to_string(dir.path().join("trajectory.csv")).expect("kept");
        assert!(rows.lines().count() > 1, "the rows before are on disk");
        let summary = std::fs::read_to_string(dir.path().join("summary.json")).expect("summary");
        assert!(summary.contains("\"outcome\": \"diverged\""), "{summary}");
    }

    #[test]
    fn the_summary_counts_what_the_network_did_on_each_link() {
        let shipped = |name: &str| {
            let path = Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../../scenarios")
                .join(name);
            let mut scenario = Scenario::load(&path).expect("shipped scenario");
            scenario.duration_s = 20.0;
            scenario
        };
        let dir = tempfile::tempdir().expect("temp dir");
        let ideal = simulate(
            &shipped("paper-case2-cooperative.toml"),
            dir.path(),
            &Default::default(),
            |_| {},
        )
        .expect("runs");
        assert!(ideal.network.is_empty(), "an ideal network reports nothing");

        let dir = tempfile::tempdir().expect("temp dir");
        let scenario = shipped("paper-case2-cooperative-bursts.toml");
        let summary = simulate(&scenario, dir.path(), &Default::default(), |_| {}).expect("runs");
        assert_eq!(summary.network.len(), 8, "two directions of four links");
        let ticks = scenario.tick_count() as f64;
        let loss_rate = scenario.network.model.default_link.loss.loss_rate();
        for link in &summary.network {
            let rate = link.lost_packets as f64 / ticks;
            // 20 s of bursts 20 ticks long: a loose bound around the long-run rate.
            assert!((rate - loss_rate).abs() < 0.05, "{link:?}");
            assert!(link.held_ticks > 0 && link.used_ticks > 0, "{link:?}");
            // 20-30 ms of delay, plus the held states.
            assert!((20.0..40.0).contains(&link.mean_age_ticks), "{link:?}");
        }
    }
}
