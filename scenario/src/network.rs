//! `[network]`: the emulated delays and losses between agents (see [`control::network`]).
//! Times are given in milliseconds and rounded to whole loop ticks; the rounding is kept as a
//! note that `coordinator design` prints.

use control::network::{DelayConvention, LinkSettings, Loss, NetworkModel, OnLoss};
use control::topology::Topology;
use serde::Deserialize;

use crate::check::{Checker, ScenarioError, Seg};

/// How long a held state may be used by default ([`OnLoss::Hold`]): the realtime staleness
/// rule's own limit at 1 kHz.
const DEFAULT_HOLD_MAX_MS: f64 = 50.0;

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawNetwork {
    #[serde(default)]
    seed: u64,
    #[serde(default)]
    convention: RawConvention,
    #[serde(default)]
    on_loss: RawOnLoss,
    hold_max_ms: Option<f64>,
    #[serde(default)]
    delay_ms: f64,
    #[serde(default)]
    jitter_ms: f64,
    #[serde(default)]
    loss: Option<RawLoss>,
    #[serde(default)]
    reference_delay_ms: f64,
    #[serde(default)]
    links: Vec<RawLink>,
}

#[derive(Debug, Default, Clone, Copy, Deserialize)]
#[serde(rename_all = "lowercase")]
enum RawConvention {
    #[default]
    Relative,
    Neighbour,
}

#[derive(Debug, Default, Clone, Copy, Deserialize)]
#[serde(rename_all = "lowercase")]
enum RawOnLoss {
    #[default]
    Hold,
    Drop,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
enum RawLoss {
    None,
    Bernoulli {
        p: f64,
    },
    GilbertElliott {
        good_to_bad: f64,
        bad_to_good: f64,
    },
    /// The Gilbert-Elliott chain given by what it does: its long-run loss rate and its mean
    /// burst length, so that a sweep can change one and keep the other.
    Bursts {
        loss_rate: f64,
        mean_burst_ms: f64,
    },
}

/// `[[network.links]]`: one directed link that differs from the default.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLink {
    /// The agent that sends its state ...
    from: i64,
    /// ... and the one that hears it.
    to: i64,
    delay_ms: Option<f64>,
    jitter_ms: Option<f64>,
    loss: Option<RawLoss>,
}

/// The checked network and what rounding to ticks did to its times.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct NetworkSettings {
    pub model: NetworkModel,
    /// One line per time that is not a whole number of ticks.
    pub rounding: Vec<String>,
}

impl Checker<'_> {
    pub(crate) fn network(
        &self,
        raw: &RawNetwork,
        topology: &Topology,
        loop_rate_hz: f64,
        duration_s: f64,
    ) -> Result<NetworkSettings, ScenarioError> {
        use Seg::{Index, Key};
        let run_ticks = (duration_s * loop_rate_hz).round();
        let within_run = |key: &[Seg], ms: f64, delay_ticks: u32| {
            self.within_run(key, ms, delay_ticks, run_ticks, duration_s)
        };
        let mut rounding = Vec::new();
        let mut ticks = |key: &[Seg], ms: f64| -> Result<u32, ScenarioError> {
            if !(ms.is_finite() && ms >= 0.0) {
                return Err(self.error(key, format!("must be 0 or more milliseconds, got {ms}")));
            }
            let exact = ms * 1e-3 * loop_rate_hz;
            let whole = exact.round();
            if whole > f64::from(u16::MAX) {
                return Err(self.error(
                    key,
                    format!("{ms} ms is {whole} ticks at {loop_rate_hz} Hz; at most 65535"),
                ));
            }
            if (exact - whole).abs() > 1e-9 {
                rounding.push(format!(
                    "network.{}: {ms} ms rounds to {whole} ticks ({} ms at {loop_rate_hz} Hz)",
                    crate::check::key_text(&key[1..]),
                    whole * 1e3 / loop_rate_hz
                ));
            }
            Ok(whole as u32)
        };
        let delay_key = [Key("network"), Key("delay_ms")];
        let default_link = LinkSettings {
            delay_ticks: within_run(&delay_key, raw.delay_ms, ticks(&delay_key, raw.delay_ms)?)?,
            jitter_ticks: ticks(&[Key("network"), Key("jitter_ms")], raw.jitter_ms)?,
            loss: self.loss(&[Key("network"), Key("loss")], raw.loss, loop_rate_hz)?,
        };
        let hold_max_ticks = ticks(
            &[Key("network"), Key("hold_max_ms")],
            raw.hold_max_ms.unwrap_or(DEFAULT_HOLD_MAX_MS),
        )?;
        let reference_key = [Key("network"), Key("reference_delay_ms")];
        let reference_delay_ticks = within_run(
            &reference_key,
            raw.reference_delay_ms,
            ticks(&reference_key, raw.reference_delay_ms)?,
        )?;
        let mut links: Vec<((usize, usize), LinkSettings)> = Vec::with_capacity(raw.links.len());
        for (n, link) in raw.links.iter().enumerate() {
            let key = |name| [Key("network"), Key("links"), Index(n), Key(name)];
            let (receiver, sender) = self.link_ends(n, link, topology, &links)?;
            let settings = LinkSettings {
                delay_ticks: match link.delay_ms {
                    Some(ms) => within_run(&key("delay_ms"), ms, ticks(&key("delay_ms"), ms)?)?,
                    None => default_link.delay_ticks,
                },
                jitter_ticks: match link.jitter_ms {
                    Some(ms) => ticks(&key("jitter_ms"), ms)?,
                    None => default_link.jitter_ticks,
                },
                loss: match link.loss {
                    Some(loss) => self.loss(&key("loss"), Some(loss), loop_rate_hz)?,
                    None => default_link.loss,
                },
            };
            links.push(((receiver, sender), settings));
        }
        Ok(NetworkSettings {
            model: NetworkModel {
                seed: raw.seed,
                convention: match raw.convention {
                    RawConvention::Relative => DelayConvention::Relative,
                    RawConvention::Neighbour => DelayConvention::Neighbour,
                },
                on_loss: match raw.on_loss {
                    RawOnLoss::Hold => OnLoss::Hold,
                    RawOnLoss::Drop => OnLoss::Drop,
                },
                hold_max_ticks,
                default_link,
                links,
                reference_delay_ticks,
            },
            rounding,
        })
    }

    /// A delay as long as the run delivers nothing before its end: no state would ever be
    /// used, and the run would read as one with a network that never lost a thing.
    fn within_run(
        &self,
        key: &[Seg],
        ms: f64,
        delay_ticks: u32,
        run_ticks: f64,
        duration_s: f64,
    ) -> Result<u32, ScenarioError> {
        if f64::from(delay_ticks) >= run_ticks {
            return Err(self.error(
                key,
                format!(
                    "a delay of {ms} ms is as long as the run ({duration_s} s): nothing sent \
                     would arrive before its end"
                ),
            ));
        }
        Ok(delay_ticks)
    }

    /// `[[network.links]]` entry `n`'s ends (receiver, sender), from 0: agents of the fleet,
    /// a link of the topology, listed once.
    fn link_ends(
        &self,
        n: usize,
        link: &RawLink,
        topology: &Topology,
        links: &[((usize, usize), LinkSettings)],
    ) -> Result<(usize, usize), ScenarioError> {
        use Seg::{Index, Key};
        let key = |name| [Key("network"), Key("links"), Index(n), Key(name)];
        let agent_count = topology.agent_count();
        for (name, id) in [("from", link.from), ("to", link.to)] {
            if id < 1 || id as usize > agent_count {
                return Err(self.error(
                    &key(name),
                    format!("agent {id} is not in the fleet (agents 1 to {agent_count})"),
                ));
            }
        }
        let (sender, receiver) = (link.from as usize - 1, link.to as usize - 1);
        if !topology.hears(receiver).contains(&sender) {
            return Err(self.error(
                &key("to"),
                format!(
                    "agent {} does not hear agent {} in the topology: no such link",
                    link.to, link.from
                ),
            ));
        }
        if links.iter().any(|(k, _)| *k == (receiver, sender)) {
            return Err(self.error(
                &key("to"),
                format!("the link {} -> {} is listed twice", link.from, link.to),
            ));
        }
        Ok((receiver, sender))
    }

    fn loss(
        &self,
        key: &[Seg],
        raw: Option<RawLoss>,
        loop_rate_hz: f64,
    ) -> Result<Loss, ScenarioError> {
        let probability = |name: &str, p: f64, zero_ok: bool| {
            let ok = p.is_finite() && p <= 1.0 && if zero_ok { p >= 0.0 } else { p > 0.0 };
            if ok {
                Ok(p)
            } else {
                let range = if zero_ok {
                    "0 to 1"
                } else {
                    "above 0, at most 1"
                };
                Err(self.error(
                    key,
                    format!("`{name}` must be a probability {range}, got {p}"),
                ))
            }
        };
        Ok(match raw {
            None | Some(RawLoss::None) => Loss::None,
            Some(RawLoss::Bernoulli { p }) => Loss::Bernoulli {
                p: probability("p", p, true)?,
            },
            Some(RawLoss::GilbertElliott {
                good_to_bad,
                bad_to_good,
            }) => Loss::GilbertElliott {
                good_to_bad: probability("good_to_bad", good_to_bad, true)?,
                // Zero would be a burst that never ends.
                bad_to_good: probability("bad_to_good", bad_to_good, false)?,
            },
            Some(RawLoss::Bursts {
                loss_rate,
                mean_burst_ms,
            }) => self.bursts(key, loss_rate, mean_burst_ms, loop_rate_hz)?,
        })
    }

    /// `kind = "bursts"`: the chain whose bursts last `mean_burst_ms` on average (1 /
    /// bad_to_good ticks) and whose long-run loss is `loss_rate` (good_to_bad / (good_to_bad +
    /// bad_to_good)).
    fn bursts(
        &self,
        key: &[Seg],
        loss_rate: f64,
        mean_burst_ms: f64,
        loop_rate_hz: f64,
    ) -> Result<Loss, ScenarioError> {
        if !(loss_rate.is_finite() && (0.0..1.0).contains(&loss_rate)) {
            return Err(self.error(
                key,
                format!("`loss_rate` must be at least 0 and below 1, got {loss_rate}"),
            ));
        }
        let tick_ms = 1e3 / loop_rate_hz;
        let burst_ticks = mean_burst_ms / tick_ms;
        if !(burst_ticks.is_finite() && burst_ticks >= 1.0) {
            return Err(self.error(
                key,
                format!(
                    "`mean_burst_ms` must be at least one tick ({tick_ms} ms at {loop_rate_hz} \
                     Hz), got {mean_burst_ms}"
                ),
            ));
        }
        let bad_to_good = 1.0 / burst_ticks;
        let good_to_bad = loss_rate * bad_to_good / (1.0 - loss_rate);
        if good_to_bad > 1.0 {
            return Err(self.error(
                key,
                format!(
                    "a loss rate of {loss_rate} in bursts of {mean_burst_ms} ms needs gaps \
                     shorter than a tick between bursts: longer bursts or a lower rate"
                ),
            ));
        }
        Ok(Loss::GilbertElliott {
            good_to_bad,
            bad_to_good,
        })
    }
}
