//! Distributed tracking laws for one single-input single-output linear channel
//! x' = A x + B v, y = C x (eq. 16). For the quadrotor each of altitude, roll, pitch and yaw is
//! such a channel with A = [0 1; 0 0], B = [0; 1], C = [1 0] (eq. 29-32).
//!
//! Both laws see only what one agent can know: its own channel state, the disagreement
//! sum_j a_ij (x_i - x_j) over the neighbours it currently hears, and, for the agent the
//! reference reaches (the leader), the reference sample r.

use nalgebra::{RowSVector, RowVector2, SVector};

/// Number of tracked channels: the paper's altitude, roll, pitch and yaw, then the horizontal
/// position x and y of formation flight. References, integral states and the messages that
/// carry them are indexed by these.
pub const CHANNELS: usize = 6;
/// Channel names as used in files.
pub const CHANNEL_NAMES: [&str; CHANNELS] = ["z", "phi", "theta", "psi", "x", "y"];

/// Index of each channel in a reference or integral array.
pub mod channel_index {
    pub const Z: usize = 0;
    pub const PHI: usize = 1;
    pub const THETA: usize = 2;
    pub const PSI: usize = 3;
    pub const X: usize = 4;
    pub const Y: usize = 5;
}

/// Channel state x_i (for the quadrotor: [value, rate]).
pub type ChannelState<const N: usize> = SVector<f64, N>;

/// Gains of the consensus tracking law with a cooperative leader (eq. 20-21).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConsensusGains<const N: usize> {
    /// State feedback K (1 x n).
    pub k: RowSVector<f64, N>,
    /// Integral gain F.
    pub f: f64,
    /// Reference feed-forward G (the paper uses G = K_1).
    pub g: f64,
}

/// The consensus tracking law of eq. 20-21 on one channel with output matrix C.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConsensusLaw<const N: usize> {
    pub gains: ConsensusGains<N>,
    pub c: RowSVector<f64, N>,
}

impl<const N: usize> ConsensusLaw<N> {
    /// Eq. 20: v_i = -K sum_j a_ij (x_i - x_j) + F xi_i, plus G r - K x_i for the leader.
    pub fn input(
        &self,
        own: &ChannelState<N>,
        disagreement: &ChannelState<N>,
        integral: f64,
        leader_reference: Option<f64>,
    ) -> f64 {
        let gains = &self.gains;
        let mut v = -(gains.k * disagreement)[0] + gains.f * integral;
        if let Some(r) = leader_reference {
            v += gains.g * r - (gains.k * own)[0];
        }
        v
    }

    /// Eq. 21: xi_i' = -(sum_j a_ij (y_i - y_j)), the leader adding (y_i - r).
    /// Since y = C x, the output disagreement is C times the state disagreement.
    pub fn integral_rate(
        &self,
        own: &ChannelState<N>,
        disagreement: &ChannelState<N>,
        leader_reference: Option<f64>,
    ) -> f64 {
        let mut rate = -(self.c * disagreement)[0];
        if let Some(r) = leader_reference {
            rate -= (self.c * own)[0] - r;
        }
        rate
    }
}

/// The law of eq. 20-21 on a channel with output y = value (C = [1 0]).
pub fn consensus_law(gains: ConsensusGains<2>) -> ConsensusLaw<2> {
    ConsensusLaw {
        gains,
        c: RowVector2::new(1.0, 0.0),
    }
}

/// Gains of the benchmark law of Li, Liu, Ren and Xie (IEEE TAC 58(2), 2013), continuous form.
///
/// How they are chosen (see `design::li2013_feedback`): K = -B^T X with X the stabilising
/// solution of the Riccati equation A^T X + X A - X B B^T X + I = 0, so that
/// X A + A^T X - 2 X B B^T X < 0 as Li et al. require of P^-1; c >= 1 / lambda_min of the
/// followers' block of H; rho at least the bound of the leader's input; kappa the width of the
/// boundary layer that replaces the discontinuous sign function.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Li2013Gains<const N: usize> {
    pub k: RowSVector<f64, N>,
    pub coupling: f64,
    pub rho: f64,
    pub kappa: f64,
}

impl<const N: usize> Li2013Gains<N> {
    /// u_i = c K e_i + rho g(K e_i), e_i = sum_j a_ij (x_i - x_j) including the leader, with the
    /// boundary-layer g(w) = w / max(|w|, kappa).
    pub fn input(&self, disagreement: &ChannelState<N>) -> f64 {
        let w = (self.k * disagreement)[0];
        self.coupling * w + self.rho * w / w.abs().max(self.kappa)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{RowVector2, Vector2};

    fn paper_law() -> ConsensusLaw<2> {
        ConsensusLaw {
            gains: ConsensusGains {
                k: RowVector2::new(2.0, 2.0),
                f: 0.01,
                g: 2.0,
            },
            c: RowVector2::new(1.0, 0.0),
        }
    }

    #[test]
    fn follower_input_is_minus_k_times_disagreement_plus_integral() {
        let law = paper_law();
        let own = Vector2::new(1.0, 0.5);
        let disagreement = Vector2::new(0.3, -0.1);
        let v = law.input(&own, &disagreement, 2.0, None);
        assert!((v - (-(2.0 * 0.3 + 2.0 * -0.1) + 0.01 * 2.0)).abs() < 1e-15);
        assert!((law.integral_rate(&own, &disagreement, None) + 0.3).abs() < 1e-15);
    }

    #[test]
    fn leader_adds_reference_terms() {
        let law = paper_law();
        let own = Vector2::new(1.0, 0.5);
        let zero = Vector2::zeros();
        let v = law.input(&own, &zero, 0.0, Some(4.0));
        assert!((v - (2.0 * 4.0 - (2.0 * 1.0 + 2.0 * 0.5))).abs() < 1e-15);
        assert!((law.integral_rate(&own, &zero, Some(4.0)) - 3.0).abs() < 1e-15);
    }

    #[test]
    fn li2013_boundary_layer_is_linear_inside_and_saturates_outside() {
        let gains = Li2013Gains {
            k: RowVector2::new(-1.0, -1.0),
            coupling: 2.0,
            rho: 0.5,
            kappa: 0.1,
        };
        let small = gains.input(&Vector2::new(0.02, 0.0));
        assert!((small - (2.0 * -0.02 + 0.5 * -0.02 / 0.1)).abs() < 1e-15);
        let large = gains.input(&Vector2::new(3.0, 0.0));
        assert!((large - (2.0 * -3.0 - 0.5)).abs() < 1e-15);
    }
}
