//! One agent, one tick: the single function both the in-process simulator and the agent
//! process call (read inputs, control, plant).

use nalgebra::{RowVector2, Vector2};

use crate::channel::{ChannelState, ConsensusGains, ConsensusLaw, Li2013Gains};
use crate::linearization::feedback_linearize;
use crate::plant::{hold_blocked, idx, rk4_step, Actuation, PlantState, VehicleParams};

/// Number of controlled channels: altitude, roll, pitch, yaw.
pub const CHANNELS: usize = 4;
/// Channel names as used in files.
pub const CHANNEL_NAMES: [&str; CHANNELS] = ["z", "phi", "theta", "psi"];

/// Plant state indices of each channel's (value, rate).
const CHANNEL_STATE_IDX: [(usize, usize); CHANNELS] = [
    (idx::Z, idx::VZ),
    (idx::PHI, idx::PHI_RATE),
    (idx::THETA, idx::THETA_RATE),
    (idx::PSI, idx::PSI_RATE),
];

/// The channel state x_i = [value, rate] of channel `channel` (eq. 29-32).
pub fn channel_state(plant: &PlantState, channel: usize) -> ChannelState<2> {
    let (value, rate) = CHANNEL_STATE_IDX[channel];
    Vector2::new(plant.values[value], plant.values[rate])
}

/// Which law an agent flies with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AgentLaw {
    /// The paper's consensus tracking with a cooperative leader (eq. 20-21), per channel.
    Consensus([ConsensusLaw<2>; CHANNELS]),
    /// A follower under the Li et al. 2013 benchmark law, per channel.
    Li2013([Li2013Gains<2>; CHANNELS]),
}

/// Everything fixed about one agent during a run (whether it leads may change: the reference
/// is handed to [`step_agent`] tick by tick).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentConfig {
    pub vehicle: VehicleParams,
    pub law: AgentLaw,
    pub dt_s: f64,
    /// The ground plane the vehicle rests on instead of sinking through (`None`: no ground).
    pub ground_z_m: Option<f64>,
}

impl AgentConfig {
    /// An agent flying the paper's law (eq. 20-21) with `gains` on all four channels, each
    /// with output y = C x = value (C = [1 0], eq. 29-32).
    pub fn consensus(vehicle: VehicleParams, gains: ConsensusGains<2>, dt_s: f64) -> Self {
        let law = ConsensusLaw {
            gains,
            c: RowVector2::new(1.0, 0.0),
        };
        Self {
            vehicle,
            law: AgentLaw::Consensus([law; CHANNELS]),
            dt_s,
            ground_z_m: None,
        }
    }
}

/// What changes from tick to tick: the plant and the controller's integral states xi.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AgentState {
    pub plant: PlantState,
    /// xi_i of eq. 21, per channel.
    pub integral: [f64; CHANNELS],
}

/// What one tick computed, for metrics.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TickReport {
    /// v of eq. 12-15 per channel.
    pub virtual_input: [f64; CHANNELS],
    pub actuation: Actuation,
    pub thrust_saturated: bool,
}

/// Running totals an agent keeps for its metrics.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TickTotals {
    /// Integral of the squared virtual inputs, sum over channels of v^2 dt.
    pub control_effort: f64,
    /// Ticks on which the thrust law was saturated near the singular attitude.
    pub thrust_saturations: u64,
}

impl TickTotals {
    pub fn add(&mut self, report: &TickReport, dt_s: f64) {
        self.control_effort += dt_s * report.virtual_input.iter().map(|v| v * v).sum::<f64>();
        self.thrust_saturations += u64::from(report.thrust_saturated);
    }
}

/// One neighbour's term x_i - x_j of the disagreement sum_j a_ij (x_i - x_j) (eq. 20-21).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Term<'a> {
    /// x_j as received.
    pub neighbour: &'a PlantState,
    /// x_i as the term compares it: `None` for the own state now; `Some` for the own state when
    /// the neighbour's was sent (a delayed relative measurement, see
    /// [`crate::network::DelayConvention`]).
    pub own_then: Option<&'a PlantState>,
}

impl<'a> Term<'a> {
    /// x_i(t) - x_j as received: the paper's term, and the neighbour-delayed convention.
    pub fn now(neighbour: &'a PlantState) -> Self {
        Self {
            neighbour,
            own_then: None,
        }
    }
}

/// Advance one agent by one tick of `config.dt_s`.
///
/// `terms` are the states of the agents this agent hears over links that are up (a_ij = 1),
/// each with the own state it is compared with; `reference` is r(t) per channel at this tick
/// when the reference reaches this agent (the leader, q_i = 1), `None` otherwise; `blocked`
/// applies the virtual obstacle. The control is computed
/// from the states at the start of the tick and held over it (RK4 for the plant, forward Euler
/// for xi).
pub fn step_agent<'a>(
    config: &AgentConfig,
    state: &mut AgentState,
    terms: impl IntoIterator<Item = Term<'a>>,
    reference: Option<&[f64; CHANNELS]>,
    blocked: bool,
) -> TickReport {
    let own: [ChannelState<2>; CHANNELS] = std::array::from_fn(|c| channel_state(&state.plant, c));
    let mut disagreement = [ChannelState::<2>::zeros(); CHANNELS];
    for term in terms {
        for (c, sum) in disagreement.iter_mut().enumerate() {
            let own_then = term.own_then.map_or(own[c], |then| channel_state(then, c));
            *sum += own_then - channel_state(term.neighbour, c);
        }
    }

    let mut virtual_input = [0.0; CHANNELS];
    let mut integral_rate = [0.0; CHANNELS];
    for c in 0..CHANNELS {
        let leader_reference = reference.map(|r| r[c]);
        match &config.law {
            AgentLaw::Consensus(laws) => {
                let law = &laws[c];
                virtual_input[c] = law.input(
                    &own[c],
                    &disagreement[c],
                    state.integral[c],
                    leader_reference,
                );
                integral_rate[c] = law.integral_rate(&own[c], &disagreement[c], leader_reference);
            }
            AgentLaw::Li2013(gains) => virtual_input[c] = gains[c].input(&disagreement[c]),
        }
    }

    let linearized = feedback_linearize(&config.vehicle, &state.plant, &virtual_input);
    state.plant = if blocked {
        hold_blocked(&state.plant)
    } else {
        rk4_step(
            &config.vehicle,
            &state.plant,
            &linearized.actuation,
            config.dt_s,
        )
    };
    if let Some(ground_z_m) = config.ground_z_m {
        state.plant.rest_on_ground(ground_z_m);
    }
    for (xi, rate) in state.integral.iter_mut().zip(integral_rate) {
        *xi += config.dt_s * rate;
    }

    TickReport {
        virtual_input,
        actuation: linearized.actuation,
        thrust_saturated: linearized.thrust_saturated,
    }
}

/// A follower becomes the leader (a change of leader, the paper's section 6): the reference
/// terms G r - K x_i of eq. 20 start to act on it. Its integral state absorbs them, so that its
/// input does not jump: F xi_i drops by exactly what they add (bumpless transfer; the graph's own
/// change, a neighbour term lost with a leader that left, is not compensated). The integral
/// then follows eq. 21 with the leader's term from the next tick.
pub fn take_over(config: &AgentConfig, state: &mut AgentState, reference: &[f64; CHANNELS]) {
    transfer_leader_terms(config, state, reference, -1.0);
}

/// The leader steps down to a follower (a deposed leader that came back after its successor
/// took over): the reference terms G r - K x_i of eq. 20 stop acting on it, and its integral
/// state takes over what they gave, xi_i += (G r - K x_i) / F, so that its input does not jump
/// ([`take_over`] in reverse).
pub fn step_down(config: &AgentConfig, state: &mut AgentState, reference: &[f64; CHANNELS]) {
    transfer_leader_terms(config, state, reference, 1.0);
}

/// Move the leader's terms of eq. 20 into (`sign` = 1) or out of (-1) F xi_i, per channel.
fn transfer_leader_terms(
    config: &AgentConfig,
    state: &mut AgentState,
    reference: &[f64; CHANNELS],
    sign: f64,
) {
    let AgentLaw::Consensus(laws) = &config.law else {
        return;
    };
    for (c, law) in laws.iter().enumerate() {
        let own = channel_state(&state.plant, c);
        let zero = ChannelState::<2>::zeros();
        let leader_terms =
            law.input(&own, &zero, 0.0, Some(reference[c])) - law.input(&own, &zero, 0.0, None);
        if law.gains.f != 0.0 {
            state.integral[c] += sign * leader_terms / law.gains.f;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_config() -> AgentConfig {
        let gains = ConsensusGains {
            k: RowVector2::new(2.0, 2.0),
            f: 0.01,
            g: 2.0,
        };
        AgentConfig::consensus(VehicleParams::default(), gains, 0.001)
    }

    #[test]
    fn lone_leader_settles_on_a_step_reference() {
        let config = paper_config();
        let mut state = AgentState::default();
        for _ in 0..200_000 {
            step_agent(&config, &mut state, [], Some(&[1.0, 0.1, -0.1, 0.2]), false);
        }
        let s = &state.plant.values;
        assert!((s[idx::Z] - 1.0).abs() < 0.05, "z = {}", s[idx::Z]);
        assert!((s[idx::PSI] - 0.2).abs() < 0.01, "psi = {}", s[idx::PSI]);
    }

    #[test]
    fn follower_moves_toward_its_neighbour() {
        let config = paper_config();
        let neighbour = PlantState::new([0.0, 0.0, 2.0], [0.0; 3], [0.0; 3], [0.0; 3]);
        let mut state = AgentState::default();
        let report = step_agent(&config, &mut state, [Term::now(&neighbour)], None, false);
        assert!(report.virtual_input[0] > 0.0);
        assert!(state.plant.values[idx::VZ] > 0.0);
        assert!(state.integral[0] > 0.0);
    }

    /// A follower at 1.5 m climbing behind its neighbour at 2 m, with some integral state,
    /// and the reference it would lead with.
    fn handover_case() -> (PlantState, AgentState, [f64; CHANNELS]) {
        let neighbour = PlantState::new([0.0, 0.0, 2.0], [0.0, 0.0, 0.4], [0.0; 3], [0.0; 3]);
        let state = AgentState {
            plant: PlantState::new([0.0, 0.0, 1.5], [0.0, 0.0, 0.3], [0.0; 3], [0.0; 3]),
            integral: [3.0, 0.0, 0.0, 0.0],
        };
        (neighbour, state, [4.0, 0.0, 0.0, 0.0])
    }

    /// The altitude input of the next tick from `state`, leading with `reference` or not.
    fn altitude_input(
        config: &AgentConfig,
        state: &AgentState,
        neighbour: &PlantState,
        reference: Option<&[f64; CHANNELS]>,
    ) -> f64 {
        let terms = [Term::now(neighbour)];
        step_agent(config, &mut state.clone(), terms, reference, false).virtual_input[0]
    }

    #[test]
    fn a_follower_taking_over_keeps_its_input_and_then_tracks() {
        let config = paper_config();
        let (neighbour, mut state, reference) = handover_case();
        let before = altitude_input(&config, &state, &neighbour, None);
        take_over(&config, &mut state, &reference);
        let after = altitude_input(&config, &state, &neighbour, Some(&reference));
        let jump = (after - before).abs();
        assert!(jump < 1e-9, "input jumps by {jump}");
        // Without the transfer it would have jumped by G r - K x = 8 - 3.6.
        assert!(
            (state.integral[0] - (3.0 - 4.4 / 0.01)).abs() < 1e-9,
            "{:?}",
            state.integral
        );
    }

    #[test]
    fn a_leader_stepping_down_keeps_its_input() {
        let config = paper_config();
        let (neighbour, mut state, reference) = handover_case();
        let as_leader = altitude_input(&config, &state, &neighbour, Some(&reference));
        step_down(&config, &mut state, &reference);
        let as_follower = altitude_input(&config, &state, &neighbour, None);
        let jump = (as_follower - as_leader).abs();
        assert!(jump < 1e-9, "input jumps by {jump}");
        // Taking over again undoes it.
        take_over(&config, &mut state, &reference);
        assert!(
            (state.integral[0] - 3.0).abs() < 1e-9,
            "{:?}",
            state.integral
        );
    }

    #[test]
    fn blocked_agent_does_not_move() {
        let config = paper_config();
        let mut state = AgentState {
            plant: PlantState::new([0.0, 0.0, 5.0], [0.0, 0.0, 1.0], [0.0; 3], [0.0; 3]),
            integral: [0.0; 4],
        };
        step_agent(&config, &mut state, [], Some(&[10.0, 0.0, 0.0, 0.0]), true);
        assert_eq!(state.plant.values[idx::Z], 5.0);
        assert_eq!(state.plant.values[idx::VZ], 0.0);
    }
}
