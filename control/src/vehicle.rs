//! One agent, one tick: the single function both the in-process simulator and the agent
//! process call (read inputs, control, plant).

use std::sync::Arc;

use nalgebra::Vector2;

use crate::channel::{ChannelState, ConsensusGains};
use crate::law::{ChannelView, PaperLaw, TrackingLaw};
use crate::linearization::feedback_linearize;
use crate::plant::{hold_blocked, idx, rk4_step, Actuation, PlantState, VehicleParams};
use crate::position::{attitude_for_acceleration, PositionLoop};

pub use crate::channel::{channel_index, consensus_law, CHANNELS, CHANNEL_NAMES};

/// The channels the consensus law tracks in the paper: altitude and attitude (eq. 29-32).
pub const ATTITUDE_CONSENSUS: [usize; 4] = [
    channel_index::Z,
    channel_index::PHI,
    channel_index::THETA,
    channel_index::PSI,
];
/// ... and in formation flight: x, y and z, with yaw its own channel; roll and pitch follow the
/// angles the position loop asks for ([`PositionLoop`]).
pub const FORMATION_CONSENSUS: [usize; 4] = [
    channel_index::Z,
    channel_index::PSI,
    channel_index::X,
    channel_index::Y,
];

/// Number of virtual inputs v of eq. 12-15: the four double integrators of the linearization.
pub const INPUTS: usize = 4;

/// Plant state indices of each channel's (value, rate).
const CHANNEL_STATE_IDX: [(usize, usize); CHANNELS] = [
    (idx::Z, idx::VZ),
    (idx::PHI, idx::PHI_RATE),
    (idx::THETA, idx::THETA_RATE),
    (idx::PSI, idx::PSI_RATE),
    (idx::X, idx::VX),
    (idx::Y, idx::VY),
];

/// The channel state x_i = [value, rate] of channel `channel` (eq. 29-32).
pub fn channel_state(plant: &PlantState, channel: usize) -> ChannelState<2> {
    let (value, rate) = CHANNEL_STATE_IDX[channel];
    Vector2::new(plant.values[value], plant.values[rate])
}

/// The channel state an agent flying at formation offset `offset_m` = [dx, dy, dz] is tracked
/// by: its position less its offset, so that agents agreeing on it hold the shape and the
/// leader's tracks r(t) (offsets zero: [`channel_state`]).
pub fn formation_channel_state(
    plant: &PlantState,
    channel: usize,
    offset_m: &[f64; 3],
) -> ChannelState<2> {
    let shift = match channel {
        channel_index::X => offset_m[0],
        channel_index::Y => offset_m[1],
        channel_index::Z => offset_m[2],
        _ => 0.0,
    };
    channel_state(plant, channel) - Vector2::new(shift, 0.0)
}

/// Everything fixed about one agent during a run (whether it leads may change: the reference
/// is handed to [`step_agent`] tick by tick).
#[derive(Debug, Clone)]
pub struct AgentConfig {
    pub vehicle: VehicleParams,
    /// The law this agent flies (shared: a fleet in one process holds one per kind).
    pub law: Arc<dyn TrackingLaw>,
    pub dt_s: f64,
    /// The ground plane the vehicle rests on instead of sinking through (`None`: no ground).
    pub ground_z_m: Option<f64>,
    /// Formation flight: x and y are consensus channels reached through roll and pitch
    /// (`None`: the paper's altitude and attitude channels).
    pub position: Option<PositionLoop>,
}

impl AgentConfig {
    /// An agent flying the paper's law (eq. 20-21) with `gains` on every channel, each with
    /// output y = C x = value (C = [1 0], eq. 29-32).
    pub fn consensus(vehicle: VehicleParams, gains: ConsensusGains<2>, dt_s: f64) -> Self {
        Self {
            vehicle,
            law: Arc::new(PaperLaw::uniform(consensus_law(gains))),
            dt_s,
            ground_z_m: None,
            position: None,
        }
    }

    /// The channels the law tracks: [`ATTITUDE_CONSENSUS`] or, in formation flight,
    /// [`FORMATION_CONSENSUS`].
    pub fn consensus_channels(&self) -> [usize; 4] {
        match self.position {
            Some(_) => FORMATION_CONSENSUS,
            None => ATTITUDE_CONSENSUS,
        }
    }
}

/// What changes from tick to tick: the plant and the controller's integral states xi.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AgentState {
    pub plant: PlantState,
    /// xi_i of eq. 21, per channel (zero on a channel the law does not track).
    pub integral: [f64; CHANNELS],
}

impl AgentState {
    /// At rest in `plant`, no integral action yet.
    pub fn at(plant: PlantState) -> Self {
        Self {
            plant,
            integral: [0.0; CHANNELS],
        }
    }
}

/// What one tick computed, for metrics.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TickReport {
    /// v of eq. 12-15: altitude, roll, pitch, yaw.
    pub virtual_input: [f64; INPUTS],
    pub actuation: Actuation,
    pub thrust_saturated: bool,
    /// Formation flight: the position loop asked for more tilt than allowed.
    pub tilt_saturated: bool,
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
    /// The neighbour's formation offset [dx, dy, dz] (zero outside formation flight).
    pub neighbour_offset_m: [f64; 3],
}

impl<'a> Term<'a> {
    /// x_i(t) - x_j as received: the paper's term, and the neighbour-delayed convention.
    pub fn now(neighbour: &'a PlantState) -> Self {
        Self {
            neighbour,
            own_then: None,
            neighbour_offset_m: [0.0; 3],
        }
    }

    /// The same term with the neighbour flying at formation offset `offset_m`.
    pub fn with_offset(self, offset_m: [f64; 3]) -> Self {
        Self {
            neighbour_offset_m: offset_m,
            ..self
        }
    }
}

/// What one tick of one agent is given besides its neighbours' states.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TickInput<'r> {
    /// r(t) per channel when the reference reaches this agent (the leader, q_i = 1).
    pub reference: Option<&'r [f64; CHANNELS]>,
    /// Held by the virtual obstacle.
    pub blocked: bool,
    /// This agent's formation offset [dx, dy, dz] (zero outside formation flight).
    pub offset_m: [f64; 3],
}

impl<'r> TickInput<'r> {
    /// The paper's inputs: the reference if this agent leads, the obstacle, no formation.
    pub fn new(reference: Option<&'r [f64; CHANNELS]>, blocked: bool) -> Self {
        Self {
            reference,
            blocked,
            offset_m: [0.0; 3],
        }
    }
}

/// Advance one agent by one tick of `config.dt_s`.
///
/// `terms` are the states of the agents this agent hears over links that are up (a_ij = 1),
/// each with the own state it is compared with; `input` holds the reference when it reaches
/// this agent, the virtual obstacle and the formation offset. The control is computed from
/// the states at the start of the tick and held over it (RK4 for the plant, forward Euler for
/// xi). In formation flight the consensus law's inputs on x and y are the accelerations
/// asked of the position loop, which turns them into roll and pitch references
/// ([`PositionLoop`]); the inner loop's inputs drive roll and pitch. While the tilt limit caps
/// them, the x and y integrals hold (conditional integration, not in the paper's law).
pub fn step_agent<'a>(
    config: &AgentConfig,
    state: &mut AgentState,
    terms: impl IntoIterator<Item = Term<'a>>,
    input: TickInput,
) -> TickReport {
    let tracked = config.consensus_channels();
    let offset = &input.offset_m;
    let own: [ChannelState<2>; CHANNELS] =
        std::array::from_fn(|c| formation_channel_state(&state.plant, c, offset));
    let mut disagreement = [ChannelState::<2>::zeros(); CHANNELS];
    for term in terms {
        for &c in &tracked {
            let own_then = term
                .own_then
                .map_or(own[c], |then| formation_channel_state(then, c, offset));
            disagreement[c] +=
                own_then - formation_channel_state(term.neighbour, c, &term.neighbour_offset_m);
        }
    }

    let mut law_output = [0.0; CHANNELS];
    let mut integral_rate = [0.0; CHANNELS];
    for &c in &tracked {
        let command = config.law.command(&ChannelView {
            channel: c,
            own: &own[c],
            disagreement: &disagreement[c],
            integral: state.integral[c],
            leader_reference: input.reference.map(|r| r[c]),
        });
        law_output[c] = command.input;
        integral_rate[c] = command.integral_rate;
    }

    let mut virtual_input = [
        law_output[channel_index::Z],
        law_output[channel_index::PHI],
        law_output[channel_index::THETA],
        law_output[channel_index::PSI],
    ];
    let mut tilt_saturated = false;
    if let Some(position) = &config.position {
        let s = &state.plant.values;
        let command = attitude_for_acceleration(
            law_output[channel_index::X],
            law_output[channel_index::Y],
            s[idx::PSI],
            config.vehicle.gravity_m_s2 + law_output[channel_index::Z],
            position.max_tilt_rad,
        );
        tilt_saturated = command.saturated;
        // Conditional integration (anti-windup): while the tilt limit caps what x and y get,
        // their integrals hold, or they wind up and overshoot once the error turns.
        if tilt_saturated {
            integral_rate[channel_index::X] = 0.0;
            integral_rate[channel_index::Y] = 0.0;
        }
        virtual_input[1] = position
            .attitude
            .input(command.roll_rad, s[idx::PHI], s[idx::PHI_RATE]);
        virtual_input[2] =
            position
                .attitude
                .input(command.pitch_rad, s[idx::THETA], s[idx::THETA_RATE]);
    }

    let linearized = feedback_linearize(&config.vehicle, &state.plant, &virtual_input);
    state.plant = if input.blocked {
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
        tilt_saturated,
    }
}

/// A follower becomes the leader (a change of leader, the paper's section 6): the reference
/// terms G r - K x_i of eq. 20 start to act on it. Its integral state absorbs them, so that its
/// input does not jump: F xi_i drops by exactly what they add (bumpless transfer; the graph's own
/// change, a neighbour term lost with a leader that left, is not compensated). The integral
/// then follows eq. 21 with the leader's term from the next tick.
pub fn take_over(
    config: &AgentConfig,
    state: &mut AgentState,
    reference: &[f64; CHANNELS],
    offset_m: &[f64; 3],
) {
    transfer_leader_terms(config, state, reference, offset_m, -1.0);
}

/// The leader steps down to a follower (a deposed leader that came back after its successor
/// took over): the reference terms G r - K x_i of eq. 20 stop acting on it, and its integral
/// state takes over what they gave, xi_i += (G r - K x_i) / F, so that its input does not jump
/// ([`take_over`] in reverse).
pub fn step_down(
    config: &AgentConfig,
    state: &mut AgentState,
    reference: &[f64; CHANNELS],
    offset_m: &[f64; 3],
) {
    transfer_leader_terms(config, state, reference, offset_m, 1.0);
}

/// Move the leader's terms of eq. 20 into (`sign` = 1) or out of (-1) the law's own state,
/// per tracked channel. Written for a law affine in its own state, as the paper's is (its
/// input holds F xi_i): the leader's terms are what the reference adds to the input, F is what
/// a unit of state adds. A law whose input does not depend on its state (Li et al. 2013, most
/// nonlinear laws) has nothing to absorb them in, and its input jumps.
fn transfer_leader_terms(
    config: &AgentConfig,
    state: &mut AgentState,
    reference: &[f64; CHANNELS],
    offset_m: &[f64; 3],
    sign: f64,
) {
    let zero = ChannelState::<2>::zeros();
    for c in config.consensus_channels() {
        let own = formation_channel_state(&state.plant, c, offset_m);
        let input = |integral: f64, leader_reference: Option<f64>| {
            config
                .law
                .command(&ChannelView {
                    channel: c,
                    own: &own,
                    disagreement: &zero,
                    integral,
                    leader_reference,
                })
                .input
        };
        let without = input(0.0, None);
        let leader_terms = input(0.0, Some(reference[c])) - without;
        let per_unit_of_state = input(1.0, None) - without;
        if per_unit_of_state != 0.0 {
            state.integral[c] += sign * leader_terms / per_unit_of_state;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::RowVector2;

    /// z = 1 m, roll 0.1, pitch -0.1, yaw 0.2 rad.
    const ATTITUDE_STEP: [f64; CHANNELS] = [1.0, 0.1, -0.1, 0.2, 0.0, 0.0];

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
            step_agent(
                &config,
                &mut state,
                [],
                TickInput::new(Some(&ATTITUDE_STEP), false),
            );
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
        let report = step_agent(
            &config,
            &mut state,
            [Term::now(&neighbour)],
            TickInput::new(None, false),
        );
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
            integral: [3.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        };
        (neighbour, state, [4.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    }

    /// The altitude input of the next tick from `state`, leading with `reference` or not.
    fn altitude_input(
        config: &AgentConfig,
        state: &AgentState,
        neighbour: &PlantState,
        reference: Option<&[f64; CHANNELS]>,
    ) -> f64 {
        let terms = [Term::now(neighbour)];
        step_agent(
            config,
            &mut state.clone(),
            terms,
            TickInput::new(reference, false),
        )
        .virtual_input[0]
    }

    #[test]
    fn a_follower_taking_over_keeps_its_input_and_then_tracks() {
        let config = paper_config();
        let (neighbour, mut state, reference) = handover_case();
        let before = altitude_input(&config, &state, &neighbour, None);
        take_over(&config, &mut state, &reference, &[0.0; 3]);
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
        step_down(&config, &mut state, &reference, &[0.0; 3]);
        let as_follower = altitude_input(&config, &state, &neighbour, None);
        let jump = (as_follower - as_leader).abs();
        assert!(jump < 1e-9, "input jumps by {jump}");
        // Taking over again undoes it.
        take_over(&config, &mut state, &reference, &[0.0; 3]);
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
            integral: [0.0; CHANNELS],
        };
        let reference = [10.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        step_agent(
            &config,
            &mut state,
            [],
            TickInput::new(Some(&reference), true),
        );
        assert_eq!(state.plant.values[idx::Z], 5.0);
        assert_eq!(state.plant.values[idx::VZ], 0.0);
    }

    /// A lone leader (H = 1) in formation flight, its position gains placed at lambda = 1,
    /// its inner loop eight times faster; and the settling time the design predicts.
    fn formation_leader() -> (AgentConfig, f64) {
        use crate::design::{place_poles, survey, ChannelModel, Spectrum};
        use crate::position::{AttitudeTracking, PositionLoop};
        use crate::topology::{Preset, Topology};
        use nalgebra::Complex;
        let model = ChannelModel::double_integrator();
        // A dominant real pole well apart from the pair: 4 / 0.8 s is what it predicts.
        let poles = [
            Complex::new(-3.0, 2.0),
            Complex::new(-3.0, -2.0),
            Complex::new(-0.8, 0.0),
        ];
        let (k, f) = place_poles(&model, 1.0, &poles).expect("placed");
        let gains = ConsensusGains {
            k: RowVector2::new(k[0], k[1]),
            f,
            g: k[0],
        };
        let mut config = AgentConfig::consensus(VehicleParams::default(), gains, 0.001);
        config.position = Some(PositionLoop {
            attitude: AttitudeTracking::from_poles([
                Complex::new(-24.0, 16.0),
                Complex::new(-24.0, -16.0),
            ]),
            max_tilt_rad: 25f64.to_radians(),
        });
        let lone = Topology::from_preset(Preset::Path, 1, true);
        let predicted = survey(&Spectrum::of(&lone), &model, &k, f)
            .settling_time_s()
            .expect("stable");
        (config, predicted)
    }

    /// The tilt of the thrust from the vertical.
    fn tilt_rad(plant: &PlantState) -> f64 {
        let s = &plant.values;
        (s[idx::PHI].cos() * s[idx::THETA].cos()).acos()
    }

    #[test]
    fn a_formation_leader_holds_its_hover() {
        let (config, _) = formation_leader();
        let hover = PlantState::new([1.0, -1.0, 2.0], [0.0; 3], [0.0; 3], [0.0; 3]);
        let mut state = AgentState::at(hover);
        let reference = [2.0, 0.0, 0.0, 0.0, 1.0, -1.0];
        for _ in 0..5_000 {
            step_agent(
                &config,
                &mut state,
                [],
                TickInput::new(Some(&reference), false),
            );
        }
        let drift = state.plant.distance_m(&hover);
        assert!(drift < 1e-9, "drifted {drift} m: {:?}", state.plant);
        assert!(tilt_rad(&state.plant) < 1e-9);
    }

    #[test]
    fn a_step_in_x_settles_within_the_designs_predicted_time() {
        let (config, predicted_s) = formation_leader();
        let mut state = AgentState::default();
        // 0.25 m: the first acceleration asked, K_1 r = 4.45 m/s^2, is within the tilt.
        let step_m = 0.25;
        let reference = [0.0, 0.0, 0.0, 0.0, step_m, 0.0];
        let mut settled_at = None;
        let mut peak_tilt: f64 = 0.0;
        for tick in 1..=20_000u32 {
            step_agent(
                &config,
                &mut state,
                [],
                TickInput::new(Some(&reference), false),
            );
            let s = &state.plant.values;
            peak_tilt = peak_tilt.max(tilt_rad(&state.plant));
            let within = (s[idx::X] - step_m).abs() < 0.02 * step_m && s[idx::Y].abs() < 1e-6;
            match (within, settled_at) {
                (true, None) => settled_at = Some(tick),
                (false, Some(_)) => settled_at = None,
                _ => {}
            }
        }
        let settled_s = f64::from(settled_at.expect("settled")) * config.dt_s;
        assert!(
            settled_s <= predicted_s,
            "settled to 2 % at {settled_s} s, the design predicts {predicted_s} s"
        );
        assert!(state.plant.values[idx::Z].abs() < 1e-3, "{:?}", state.plant);
        assert!(peak_tilt < 25f64.to_radians(), "{}", peak_tilt.to_degrees());
    }

    #[test]
    fn two_agents_hold_their_offsets_from_each_other() {
        let (config, _) = formation_leader();
        let offsets = [[0.0, 0.0, 0.0], [-2.0, 1.5, 0.5]];
        let mut states = [AgentState::default(), AgentState::default()];
        states[1].plant.values[idx::X] = 0.5;
        let reference = [1.0, 0.0, 0.0, 0.0, 3.0, 0.0];
        for _ in 0..30_000 {
            let before = states;
            for (i, state) in states.iter_mut().enumerate() {
                let other = 1 - i;
                let term = Term::now(&before[other].plant).with_offset(offsets[other]);
                let mut input = TickInput::new((i == 0).then_some(&reference), false);
                input.offset_m = offsets[i];
                step_agent(&config, state, [term], input);
            }
        }
        let [leader, follower] = states.map(|s| s.plant.position_m());
        let expected_leader = [3.0, 0.0, 1.0];
        for axis in 0..3 {
            assert!(
                (leader[axis] - expected_leader[axis]).abs() < 1e-2,
                "{leader:?}"
            );
            let want = expected_leader[axis] + offsets[1][axis];
            assert!((follower[axis] - want).abs() < 1e-2, "{follower:?}");
        }
    }

    /// A 5 m step asks for far more than the tilt allows: the vehicle flies at the tilt limit,
    /// and the x integral holds meanwhile, so that it does not wind up and overshoot.
    #[test]
    fn a_saturated_step_in_x_stays_within_the_tilt_and_does_not_wind_up() {
        let (config, _) = formation_leader();
        let mut state = AgentState::default();
        let reference = [0.0, 0.0, 0.0, 0.0, 5.0, 0.0];
        let (mut peak_tilt, mut overshoot, mut saturated_ticks) = (0.0f64, 0.0f64, 0);
        for _ in 0..20_000 {
            let report = step_agent(
                &config,
                &mut state,
                [],
                TickInput::new(Some(&reference), false),
            );
            saturated_ticks += u32::from(report.tilt_saturated);
            peak_tilt = peak_tilt.max(tilt_rad(&state.plant));
            overshoot = overshoot.max(state.plant.values[idx::X] - 5.0);
        }
        assert!(
            saturated_ticks > 500,
            "{saturated_ticks} ticks at the limit"
        );
        assert!(peak_tilt.to_degrees() < 25.5, "{}", peak_tilt.to_degrees());
        // 1.7 m here; without the hold the integral winds up to a 30 m overshoot.
        assert!(overshoot < 2.5, "overshoot {overshoot} m");
        assert!(
            (state.plant.values[idx::X] - 5.0).abs() < 0.01,
            "{:?}",
            state.plant
        );
    }
}
