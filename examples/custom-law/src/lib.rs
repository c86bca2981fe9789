//! A law of one's own, in one file: finite-time consensus tracking for the double-integrator
//! channels the quadrotor is linearised into.
//!
//! The law is the homogeneous controller of Bhat and Bernstein ("Continuous finite-time
//! stabilization of the translational and rotational double integrators", IEEE TAC 43(5),
//! 1998) applied to each agent's disagreement, as in the distributed finite-time tracking
//! laws that followed it (for example Li, Du and Lin, Automatica 47(8), 2011):
//!
//! v_i = -k_p sig(e_p)^a1 - k_v sig(e_v)^a2,  sig(w)^a = sign(w) |w|^a,
//! a2 = alpha, a1 = alpha / (2 - alpha),  0 < alpha < 1,
//!
//! with e = sum_j a_ij (x_i - x_j), plus q_i (x_i - [r, r']) for the agent the reference
//! reaches. Where the paper's law (alpha = 1, no integral) closes on its disagreement
//! exponentially, this one reaches it in finite time: its gain grows as the disagreement
//! shrinks, so each decade of the disagreement is crossed faster than the one before. It is
//! nonlinear, so `coordinator design` cannot certify it by Proposition 1.
//!
//! The reference's rate r' is not sent to the leader; the law estimates it from two
//! successive samples, keeping the last one in its own state (the slot the paper's law keeps
//! its integral in).

use std::sync::Arc;

use control::law::{ChannelCommand, ChannelView, TrackingLaw};
use scenario::laws::{LawEntry, LawParams};
use scenario::ScenarioError;
use serde::Deserialize;

/// How a scenario chooses this law: `[law] kind = "finite-time"`.
pub const KIND: &str = "finite-time";

/// The entry the binaries register: `coordinator::main_with_laws(&[custom_law::LAW])`.
pub const LAW: LawEntry = LawEntry { kind: KIND, parse };

/// The finite-time law's gains.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FiniteTime {
    /// k_p, on the disagreement in value.
    pub k_position: f64,
    /// k_v, on the disagreement in rate.
    pub k_velocity: f64,
    /// alpha in (0, 1): 1 would be the linear law; smaller settles sooner and chatters more
    /// between ticks.
    pub alpha: f64,
    /// The control tick, for the reference's rate.
    pub dt_s: f64,
}

/// sign(w) |w|^power.
fn sig(w: f64, power: f64) -> f64 {
    w.signum() * w.abs().powf(power)
}

impl TrackingLaw for FiniteTime {
    fn kind(&self) -> &str {
        KIND
    }

    fn command(&self, view: &ChannelView) -> ChannelCommand {
        let mut position = view.disagreement[0];
        let mut velocity = view.disagreement[1];
        // The law's own state is the reference's last sample: its rate is the step since.
        let mut last_reference_rate = 0.0;
        if let Some(reference) = view.leader_reference {
            let reference_rate = (reference - view.integral) / self.dt_s;
            position += view.own[0] - reference;
            velocity += view.own[1] - reference_rate;
            // d/dt of the state that makes it the new sample after the tick's Euler step.
            last_reference_rate = reference_rate;
        }
        let position_power = self.alpha / (2.0 - self.alpha);
        ChannelCommand {
            input: -self.k_position * sig(position, position_power)
                - self.k_velocity * sig(velocity, self.alpha),
            integral_rate: last_reference_rate,
        }
    }
}

/// `[law]`'s keys (besides `kind`), each with its default.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Keys {
    #[serde(default = "default_k_position")]
    k_position: f64,
    #[serde(default = "default_k_velocity")]
    k_velocity: f64,
    #[serde(default = "default_alpha")]
    alpha: f64,
}

fn default_k_position() -> f64 {
    1.0
}

fn default_k_velocity() -> f64 {
    2.0
}

fn default_alpha() -> f64 {
    0.5
}

/// Reads `[law]` into the law every agent flies.
fn parse(params: &LawParams) -> Result<Arc<dyn TrackingLaw>, ScenarioError> {
    let keys: Keys = params.parse()?;
    for (key, value) in [
        ("k_position", keys.k_position),
        ("k_velocity", keys.k_velocity),
    ] {
        if !(value.is_finite() && value > 0.0) {
            return Err(params.error(key, format!("must be a positive gain, got {value}")));
        }
    }
    if !(keys.alpha > 0.0 && keys.alpha < 1.0) {
        return Err(params.error(
            "alpha",
            format!(
                "must lie strictly between 0 and 1 (1 is the linear law), got {}",
                keys.alpha
            ),
        ));
    }
    Ok(Arc::new(FiniteTime {
        k_position: keys.k_position,
        k_velocity: keys.k_velocity,
        alpha: keys.alpha,
        dt_s: params.dt_s,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;

    fn law() -> FiniteTime {
        FiniteTime {
            k_position: 1.0,
            k_velocity: 2.0,
            alpha: 0.5,
            dt_s: 0.001,
        }
    }

    #[test]
    fn a_follower_pushes_against_its_disagreement_with_fractional_powers() {
        let own = Vector2::new(5.0, 0.0);
        let disagreement = Vector2::new(8.0, -0.25);
        let command = law().command(&ChannelView {
            channel: 0,
            own: &own,
            disagreement: &disagreement,
            integral: 0.0,
            leader_reference: None,
        });
        // -1 * 8^(1/3) - 2 * sig(-0.25)^0.5 = -2 + 1.
        assert!((command.input + 1.0).abs() < 1e-12, "{command:?}");
        assert_eq!(command.integral_rate, 0.0);
    }

    #[test]
    fn the_leader_tracks_the_reference_and_its_rate() {
        // On the ramp r = 0.5 t at r(t) = 2.0, last sample 1.9995: r' = 0.5. Sitting on it
        // with that rate, the leader needs no input; its state steps to the new sample.
        let own = Vector2::new(2.0, 0.5);
        let zero = Vector2::zeros();
        let command = law().command(&ChannelView {
            channel: 0,
            own: &own,
            disagreement: &zero,
            integral: 1.9995,
            leader_reference: Some(2.0),
        });
        // The rate's rounding (1e-13) comes out as 1e-6 through the square root.
        assert!(command.input.abs() < 1e-5, "{command:?}");
        assert!((1.9995 + 0.001 * command.integral_rate - 2.0).abs() < 1e-12);
    }
}
