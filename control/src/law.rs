//! A distributed tracking law as a trait: what [`crate::vehicle::step_agent`] asks of an
//! agent's controller on each channel it tracks, so that a researcher's own law flies wherever
//! the paper's does (simulation, a realtime or lockstep fleet, soaks, benches, across hosts).
//!
//! The paper's law ([`PaperLaw`], eq. 20-21) and the benchmark of Li et al. 2013
//! ([`Li2013Law`]) are two implementations. A law sees only what one agent can know: its own
//! channel state, the disagreement with the neighbours it hears, the reference when it reaches
//! this agent, and a state of its own per channel (the paper's integral xi_i).

use std::fmt::Debug;

use crate::channel::{
    channel_index, ChannelState, ConsensusGains, ConsensusLaw, Li2013Gains, CHANNELS,
};

/// What a law sees of one channel at one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChannelView<'a> {
    /// Which channel ([`channel_index`]): a law may hold different gains per channel.
    pub channel: usize,
    /// x_i = [value, rate] (in formation flight, less this agent's offset).
    pub own: &'a ChannelState<2>,
    /// sum_j a_ij (x_i - x_j) over the neighbours heard this tick (zero when none is).
    pub disagreement: &'a ChannelState<2>,
    /// The law's own state on this channel as the last tick left it (the paper's xi_i; zero
    /// for a law that keeps none).
    pub integral: f64,
    /// r(t) on this channel when the reference reaches this agent (q_i = 1), else `None`.
    pub leader_reference: Option<f64>,
}

/// What a law returns for one channel.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ChannelCommand {
    /// The channel's virtual input v (eq. 12-15); in formation flight, on x and y, the
    /// acceleration asked of the position loop.
    pub input: f64,
    /// The rate of the law's own state on this channel, integrated by forward Euler over the
    /// tick; zero for a law that keeps none.
    pub integral_rate: f64,
}

/// A distributed consensus-tracking law, applied channel by channel.
///
/// It is called once per tracked channel and tick, on the control path: it must not allocate,
/// lock or block. The input is held over the tick (zero-order hold), as the paper's is.
pub trait TrackingLaw: Debug + Send + Sync {
    /// The name a scenario chooses it by (`[law] kind`).
    fn kind(&self) -> &str;

    /// The channel's input and the rate of the law's own state.
    fn command(&self, view: &ChannelView) -> ChannelCommand;

    /// The gains (K, F, G) with which this law is eq. 20-21 on every tracked channel, if it
    /// is: then Proposition 1, the sampled loop and the delay margin apply to it and
    /// `coordinator design` checks them. `None` (a nonlinear law): `design` says it cannot
    /// certify the law, and the fleet flies it all the same.
    fn linear_model(&self) -> Option<ConsensusGains<2>> {
        None
    }
}

/// The paper's consensus tracking with a cooperative leader (eq. 20-21), per channel (formation
/// flight holds other gains on x and y).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PaperLaw {
    pub channels: [ConsensusLaw<2>; CHANNELS],
}

/// `[law] kind` of [`PaperLaw`].
pub const PAPER_LAW: &str = "consensus";
/// `[law] kind` of [`Li2013Law`].
pub const LI2013_LAW: &str = "li2013";

impl PaperLaw {
    /// The same `law` on every channel.
    pub fn uniform(law: ConsensusLaw<2>) -> Self {
        Self {
            channels: [law; CHANNELS],
        }
    }
}

impl TrackingLaw for PaperLaw {
    fn kind(&self) -> &str {
        PAPER_LAW
    }

    fn command(&self, view: &ChannelView) -> ChannelCommand {
        let law = &self.channels[view.channel];
        ChannelCommand {
            input: law.input(
                view.own,
                view.disagreement,
                view.integral,
                view.leader_reference,
            ),
            integral_rate: law.integral_rate(view.own, view.disagreement, view.leader_reference),
        }
    }

    fn linear_model(&self) -> Option<ConsensusGains<2>> {
        Some(self.channels[channel_index::Z].gains)
    }
}

/// The benchmark law of Li, Liu, Ren and Xie 2013 for a follower, per channel (its leader flies
/// the paper's law to track r). It keeps no state of its own.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Li2013Law {
    pub channels: [Li2013Gains<2>; CHANNELS],
}

impl TrackingLaw for Li2013Law {
    fn kind(&self) -> &str {
        LI2013_LAW
    }

    fn command(&self, view: &ChannelView) -> ChannelCommand {
        ChannelCommand {
            input: self.channels[view.channel].input(view.disagreement),
            integral_rate: 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::channel::consensus_law;
    use nalgebra::{RowVector2, Vector2};

    #[test]
    fn the_paper_law_is_eq_20_and_21_on_each_channel() {
        let gains = ConsensusGains {
            k: RowVector2::new(2.0, 2.0),
            f: 0.01,
            g: 2.0,
        };
        let law = PaperLaw::uniform(consensus_law(gains));
        let own = Vector2::new(1.0, 0.5);
        let disagreement = Vector2::new(0.3, -0.1);
        let view = ChannelView {
            channel: channel_index::PSI,
            own: &own,
            disagreement: &disagreement,
            integral: 2.0,
            leader_reference: Some(4.0),
        };
        let command = law.command(&view);
        let direct = consensus_law(gains);
        assert_eq!(
            command.input,
            direct.input(&own, &disagreement, 2.0, Some(4.0))
        );
        assert_eq!(
            command.integral_rate,
            direct.integral_rate(&own, &disagreement, Some(4.0))
        );
        assert_eq!(law.linear_model(), Some(gains));
    }

    #[test]
    fn li2013_keeps_no_state_and_has_no_linear_model() {
        let gains = Li2013Gains {
            k: RowVector2::new(-1.0, -1.0),
            coupling: 2.0,
            rho: 0.5,
            kappa: 0.1,
        };
        let law = Li2013Law {
            channels: [gains; CHANNELS],
        };
        let zero = Vector2::zeros();
        let disagreement = Vector2::new(3.0, 0.0);
        let command = law.command(&ChannelView {
            channel: channel_index::Z,
            own: &zero,
            disagreement: &disagreement,
            integral: 5.0,
            leader_reference: None,
        });
        assert_eq!(command.input, gains.input(&disagreement));
        assert_eq!(command.integral_rate, 0.0);
        assert_eq!(law.linear_model(), None);
    }
}
