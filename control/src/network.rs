//! The emulated network between agents, the first of the paper's open issues (section 6):
//! per-link delay with bounded jitter, packet loss (Bernoulli or Gilbert-Elliott bursts) and
//! what the law does while a neighbour's packet is missing.
//!
//! Every decision is a function of (seed, receiver, sender, tick) alone, made where the state
//! is received: the in-process simulator, a lockstep fleet and a realtime fleet decide the
//! same delays and losses for the same link and tick. A realtime fleet adds its own transport
//! latency on top (a packet that has not physically arrived cannot be used early).

use crate::plant::PlantState;
use crate::vehicle::Term;

/// Which state a delayed term of the law compares (the theory differs, so the file names it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DelayConvention {
    /// x_i(t - tau) - x_j(t - tau): the whole relative state is late, as with a delayed
    /// relative measurement.
    #[default]
    Relative,
    /// x_i(t) - x_j(t - tau): only the neighbour's state is late.
    Neighbour,
}

/// How packets of one link are lost.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Loss {
    #[default]
    None,
    /// Each packet independently, with probability `p`.
    Bernoulli { p: f64 },
    /// Gilbert's two-state burst model: in the bad state every packet is lost, in the good state
    /// none. Per tick the chain moves good to bad with `good_to_bad`, bad to good with
    /// `bad_to_good`: bursts last 1 / `bad_to_good` ticks on average and the long-run loss rate
    /// is good_to_bad / (good_to_bad + bad_to_good).
    GilbertElliott { good_to_bad: f64, bad_to_good: f64 },
}

impl Loss {
    /// The long-run fraction of packets lost.
    pub fn loss_rate(&self) -> f64 {
        match *self {
            Loss::None => 0.0,
            Loss::Bernoulli { p } => p,
            Loss::GilbertElliott {
                good_to_bad,
                bad_to_good,
            } => good_to_bad / (good_to_bad + bad_to_good),
        }
    }
}

/// What the law does on a tick whose due packet was lost.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OnLoss {
    /// Use the last state received while it is at most `hold_max_ticks` old.
    #[default]
    Hold,
    /// Leave the neighbour's term out of the law until a packet arrives again.
    Drop,
}

/// One directed link's delay and loss.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LinkSettings {
    /// Every packet is late by at least this many ticks ...
    pub delay_ticks: u32,
    /// ... and at most this many more (uniform, drawn per packet).
    pub jitter_ticks: u32,
    pub loss: Loss,
}

impl LinkSettings {
    /// The largest delay a packet of this link can have.
    pub fn max_delay_ticks(&self) -> u32 {
        self.delay_ticks + self.jitter_ticks
    }
}

/// The network of a whole fleet: the default link, the links that differ, and the rules for
/// delayed and missing states.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct NetworkModel {
    pub seed: u64,
    pub convention: DelayConvention,
    pub on_loss: OnLoss,
    /// A held state older than this counts as a lost link ([`OnLoss::Hold`]).
    pub hold_max_ticks: u32,
    pub default_link: LinkSettings,
    /// (receiver, sender) agent indices and their own settings.
    pub links: Vec<((usize, usize), LinkSettings)>,
    /// Ticks the reference takes to reach the leader.
    pub reference_delay_ticks: u32,
}

impl DelayConvention {
    /// The term of neighbour state `neighbour`, sent at `sent_tick`, under this convention;
    /// `None` when the own state of that tick is no longer in `history`.
    pub fn term<'a>(
        self,
        history: &'a StateHistory,
        sent_tick: u64,
        neighbour: &'a PlantState,
    ) -> Option<Term<'a>> {
        match self {
            DelayConvention::Neighbour => Some(Term::now(neighbour)),
            DelayConvention::Relative => history.at(sent_tick).map(|own| Term {
                own_then: Some(own),
                ..Term::now(neighbour)
            }),
        }
    }
}

impl NetworkModel {
    /// A network that delivers every state at once: the paper's setting.
    pub fn ideal() -> Self {
        Self::default()
    }

    /// The settings of the link over which `receiver` hears `sender`.
    pub fn link(&self, receiver: usize, sender: usize) -> LinkSettings {
        self.links
            .iter()
            .find(|(key, _)| *key == (receiver, sender))
            .map_or(self.default_link, |(_, link)| *link)
    }

    /// Whether any link delays or loses anything.
    pub fn is_ideal(&self) -> bool {
        let ideal = |link: &LinkSettings| link.max_delay_ticks() == 0 && link.loss == Loss::None;
        ideal(&self.default_link)
            && self.links.iter().all(|(_, link)| ideal(link))
            && self.reference_delay_ticks == 0
    }

    /// The largest delay any link's packet can have.
    pub fn max_delay_ticks(&self) -> u32 {
        self.links
            .iter()
            .map(|(_, link)| link.max_delay_ticks())
            .fold(self.default_link.max_delay_ticks(), u32::max)
    }

    /// How many past own states a receiver keeps for the relative convention: as old as any
    /// term it may use.
    pub fn history_ticks(&self) -> u32 {
        let max_delay = self.max_delay_ticks();
        match self.on_loss {
            OnLoss::Hold => max_delay.max(self.hold_max_ticks),
            OnLoss::Drop => max_delay,
        }
    }
}

/// What one link did over a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkCounts {
    /// Packets the network lost (whether or not they were ever sent).
    pub lost_packets: u64,
    /// Ticks whose term used a state older than the link's own delay (a lost or late packet).
    pub held_ticks: u64,
    /// Ticks with no term from this neighbour: lost and dropped, or held too long.
    pub missing_ticks: u64,
    /// Sum over used terms of their age in ticks (mean delay = this / used terms).
    pub age_ticks_sum: u64,
    pub used_ticks: u64,
}

impl LinkCounts {
    /// The counts as one row of numbers, in the order of the fields (for files).
    pub fn to_array(&self) -> [u64; 5] {
        [
            self.lost_packets,
            self.held_ticks,
            self.missing_ticks,
            self.age_ticks_sum,
            self.used_ticks,
        ]
    }

    pub fn from_array(values: [u64; 5]) -> Self {
        let [lost_packets, held_ticks, missing_ticks, age_ticks_sum, used_ticks] = values;
        Self {
            lost_packets,
            held_ticks,
            missing_ticks,
            age_ticks_sum,
            used_ticks,
        }
    }

    /// Add another process's counts of the same link (a restarted agent's).
    pub fn add(&mut self, other: &LinkCounts) {
        self.lost_packets += other.lost_packets;
        self.held_ticks += other.held_ticks;
        self.missing_ticks += other.missing_ticks;
        self.age_ticks_sum += other.age_ticks_sum;
        self.used_ticks += other.used_ticks;
    }
}

/// A packet kept by the receiver: the sender's state at the start of `tick`, and what the
/// transport says about it (`M`: a realtime agent keeps the send time).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Packet<M> {
    tick: u64,
    plant: PlantState,
    meta: M,
}

/// Room for packets that arrive a tick or two early in a realtime fleet (a neighbour that
/// wakes earlier in the period has already sent the next tick's state).
const AHEAD_SLOTS: usize = 2;

/// One receiver's view of one neighbour: the packets in flight, the loss chain and the last
/// state used. Every buffer is allocated at creation; `offer` and `take` allocate nothing.
#[derive(Debug, Clone)]
pub struct LinkInbox<M: Copy = ()> {
    seed: u64,
    receiver: usize,
    sender: usize,
    settings: LinkSettings,
    on_loss: OnLoss,
    hold_max_ticks: u64,
    /// Packets by tick modulo the length.
    in_flight: Vec<Option<Packet<M>>>,
    /// Whether the packet of each tick is lost, by tick modulo the length (the window the
    /// delays reach back over).
    lost: Vec<bool>,
    /// The next tick whose loss is not yet decided, and the burst chain's state before it.
    next_loss_tick: u64,
    bursting: bool,
    held: Option<Packet<M>>,
    counts: LinkCounts,
}

impl<M: Copy> LinkInbox<M> {
    pub fn new(model: &NetworkModel, receiver: usize, sender: usize) -> Self {
        let settings = model.link(receiver, sender);
        let window = settings.max_delay_ticks() as usize + 1 + AHEAD_SLOTS;
        Self {
            seed: model.seed,
            receiver,
            sender,
            settings,
            on_loss: model.on_loss,
            hold_max_ticks: u64::from(model.hold_max_ticks),
            in_flight: vec![None; window],
            lost: vec![false; window],
            next_loss_tick: 0,
            bursting: false,
            held: None,
            counts: LinkCounts::default(),
        }
    }

    pub fn sender(&self) -> usize {
        self.sender
    }

    pub fn counts(&self) -> LinkCounts {
        self.counts
    }

    /// The sender's state at the start of `tick` reached the receiver's host.
    pub fn offer(&mut self, tick: u64, plant: &PlantState, meta: M) {
        let slot = tick as usize % self.in_flight.len();
        self.in_flight[slot] = Some(Packet {
            tick,
            plant: *plant,
            meta,
        });
    }

    /// The packet of `tick` arrives this many ticks after it was sent.
    fn delay_of(&self, tick: u64) -> u64 {
        let jitter = u64::from(self.settings.jitter_ticks);
        let extra = if jitter == 0 {
            0
        } else {
            (draw(self.seed, self.receiver, self.sender, tick, Stream::Jitter)
                * (jitter + 1) as f64) as u64
        };
        u64::from(self.settings.delay_ticks) + extra.min(jitter)
    }

    fn is_lost(&self, tick: u64) -> bool {
        self.lost[tick as usize % self.lost.len()]
    }

    /// Decide the losses of every tick up to `tick`, in order (the burst chain has memory).
    pub fn decide_losses_to(&mut self, tick: u64) {
        while self.next_loss_tick <= tick {
            let k = self.next_loss_tick;
            let u = draw(self.seed, self.receiver, self.sender, k, Stream::Loss);
            let lost = match self.settings.loss {
                Loss::None => false,
                Loss::Bernoulli { p } => u < p,
                Loss::GilbertElliott {
                    good_to_bad,
                    bad_to_good,
                } => {
                    self.bursting = if self.bursting {
                        u >= bad_to_good
                    } else {
                        u < good_to_bad
                    };
                    self.bursting
                }
            };
            let slot = k as usize % self.lost.len();
            self.lost[slot] = lost;
            self.counts.lost_packets += u64::from(lost);
            self.next_loss_tick += 1;
        }
    }

    /// Whether the newest state this link delivered by `tick` (counted from tick 0 before the
    /// first one) is older than the staleness rule allows: `hold_max_ticks`, and never less
    /// than the link's own largest delay. Call after [`LinkInbox::take`] for `tick`. A link
    /// starved this way counts as lost for loss in `links.csv`, whatever `on_loss` says.
    pub fn starved(&self, tick: u64) -> bool {
        let newest = self.held.as_ref().map_or(0, |packet| packet.tick);
        let allowed = self
            .hold_max_ticks
            .max(u64::from(self.settings.max_delay_ticks()));
        tick.saturating_sub(newest) > allowed
    }

    /// The neighbour's state the law may use at `tick`, with the tick it was sent at and its
    /// transport record; `None` while the link has nothing usable (counted).
    pub fn take(&mut self, tick: u64) -> Option<Received<'_, M>> {
        self.decide_losses_to(tick);
        let window = self.settings.max_delay_ticks() as u64;
        // The newest packet an ideal link would have delivered by now, and the newest one
        // that did arrive and was not lost.
        let mut due = None;
        for sent in (tick.saturating_sub(window)..=tick).rev() {
            if sent + self.delay_of(sent) > tick {
                continue;
            }
            due.get_or_insert(sent);
            if self.is_lost(sent) {
                continue;
            }
            let slot = sent as usize % self.in_flight.len();
            if let Some(packet) = self.in_flight[slot].filter(|p| p.tick == sent) {
                if self.held.is_none_or(|held| held.tick < sent) {
                    self.held = Some(packet);
                }
                break;
            }
        }
        let held = self.held.as_ref()?;
        let age = tick.saturating_sub(held.tick);
        let lost_due = due.is_some_and(|d| held.tick < d && self.is_lost(d));
        let usable = match self.on_loss {
            OnLoss::Hold => age <= self.hold_max_ticks.max(window),
            OnLoss::Drop => !lost_due,
        };
        if !usable {
            self.counts.missing_ticks += 1;
            return None;
        }
        self.counts.held_ticks += u64::from(age > window);
        self.counts.age_ticks_sum += age;
        self.counts.used_ticks += 1;
        Some(Received {
            sent_tick: held.tick,
            plant: &held.plant,
            meta: &held.meta,
        })
    }
}

/// What [`LinkInbox::take`] hands the law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Received<'a, M> {
    pub sent_tick: u64,
    pub plant: &'a PlantState,
    pub meta: &'a M,
}

/// The receiver's own past states, for the relative convention.
#[derive(Debug, Clone)]
pub struct StateHistory {
    ring: Vec<Option<Packet<()>>>,
}

impl StateHistory {
    /// Room for `ticks` past states besides the current one.
    pub fn new(ticks: u32) -> Self {
        Self {
            ring: vec![None; ticks as usize + 1],
        }
    }

    /// The own state at the start of `tick`.
    pub fn record(&mut self, tick: u64, plant: &PlantState) {
        let slot = tick as usize % self.ring.len();
        self.ring[slot] = Some(Packet {
            tick,
            plant: *plant,
            meta: (),
        });
    }

    pub fn at(&self, tick: u64) -> Option<&PlantState> {
        self.ring[tick as usize % self.ring.len()]
            .as_ref()
            .filter(|p| p.tick == tick)
            .map(|p| &p.plant)
    }
}

/// Independent random streams of one link and tick.
#[derive(Clone, Copy)]
enum Stream {
    Loss = 1,
    Jitter = 2,
}

/// A uniform number in [0, 1) that depends only on its arguments (SplitMix64 finalisers over
/// the key): every run mode draws the same for the same link and tick, in any order.
fn draw(seed: u64, receiver: usize, sender: usize, tick: u64, stream: Stream) -> f64 {
    let mix = |mut z: u64| {
        z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    };
    let mut z = mix(seed);
    for part in [receiver as u64, sender as u64, tick, stream as u64] {
        z = mix(z ^ part);
    }
    (z >> 11) as f64 / (1u64 << 53) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(z: f64) -> PlantState {
        PlantState::new([0.0, 0.0, z], [0.0; 3], [0.0; 3], [0.0; 3])
    }

    fn model(link: LinkSettings, on_loss: OnLoss) -> NetworkModel {
        NetworkModel {
            seed: 42,
            on_loss,
            hold_max_ticks: 5,
            default_link: link,
            ..NetworkModel::ideal()
        }
    }

    /// Offer tick `t`'s state (z = t) and take at `t`: the sent tick of what is used.
    fn run(inbox: &mut LinkInbox, ticks: u64) -> Vec<Option<u64>> {
        (0..ticks)
            .map(|t| {
                inbox.offer(t, &state(t as f64), ());
                inbox.take(t).map(|received| {
                    assert_eq!(received.plant.position_m()[2], received.sent_tick as f64);
                    received.sent_tick
                })
            })
            .collect()
    }

    #[test]
    fn an_ideal_link_delivers_every_tick_at_once() {
        let mut inbox: LinkInbox = LinkInbox::new(&NetworkModel::ideal(), 1, 0);
        let used = run(&mut inbox, 100);
        assert!(used.iter().enumerate().all(|(t, s)| *s == Some(t as u64)));
        assert_eq!(inbox.counts().held_ticks + inbox.counts().missing_ticks, 0);
    }

    #[test]
    fn a_constant_delay_shifts_by_its_ticks() {
        let link = LinkSettings {
            delay_ticks: 3,
            ..LinkSettings::default()
        };
        let mut inbox = LinkInbox::new(&model(link, OnLoss::Hold), 1, 0);
        let used = run(&mut inbox, 20);
        assert_eq!(&used[..3], &[None, None, None]);
        assert!(used[3..]
            .iter()
            .enumerate()
            .all(|(t, s)| *s == Some(t as u64)));
    }

    #[test]
    fn jitter_stays_in_its_bounds_and_never_goes_back_in_time() {
        let link = LinkSettings {
            delay_ticks: 2,
            jitter_ticks: 4,
            ..LinkSettings::default()
        };
        let mut inbox = LinkInbox::new(&model(link, OnLoss::Hold), 2, 1);
        let used = run(&mut inbox, 2000);
        let mut last = 0;
        for (t, sent) in used.iter().enumerate().skip(10) {
            let sent = sent.expect("within the hold limit");
            assert!(
                t as u64 - sent <= 6 && sent >= last,
                "tick {t}: sent {sent}"
            );
            last = sent;
        }
        let ages: Vec<u64> = used
            .iter()
            .enumerate()
            .skip(10)
            .map(|(t, s)| t as u64 - s.expect("used"))
            .collect();
        assert!(
            ages.contains(&2) && ages.contains(&6),
            "the whole range is drawn"
        );
    }

    #[test]
    fn bernoulli_loss_rate_and_seed_repeatability() {
        let link = LinkSettings {
            loss: Loss::Bernoulli { p: 0.2 },
            ..LinkSettings::default()
        };
        let network = model(link, OnLoss::Drop);
        let mut a = LinkInbox::new(&network, 1, 0);
        let used_a = run(&mut a, 20_000);
        let rate = a.counts().lost_packets as f64 / 20_000.0;
        assert!((rate - 0.2).abs() < 0.015, "loss rate {rate}");
        // Dropped exactly on the lost ticks.
        assert_eq!(a.counts().missing_ticks, a.counts().lost_packets);
        let mut b = LinkInbox::new(&network, 1, 0);
        assert_eq!(run(&mut b, 20_000), used_a, "same seed, same losses");
        let mut other_link = LinkInbox::new(&network, 2, 0);
        assert_ne!(run(&mut other_link, 20_000), used_a, "links draw apart");
    }

    #[test]
    fn gilbert_elliott_bursts_have_their_mean_length() {
        let link = LinkSettings {
            loss: Loss::GilbertElliott {
                good_to_bad: 0.01,
                bad_to_good: 0.25,
            },
            ..LinkSettings::default()
        };
        let mut inbox = LinkInbox::new(&model(link, OnLoss::Drop), 1, 0);
        let used = run(&mut inbox, 200_000);
        let mut bursts = Vec::new();
        let mut length = 0;
        for sent in &used {
            match sent {
                None => length += 1,
                Some(_) if length > 0 => {
                    bursts.push(length);
                    length = 0;
                }
                Some(_) => {}
            }
        }
        let mean = bursts.iter().sum::<u64>() as f64 / bursts.len() as f64;
        assert!((mean - 4.0).abs() < 0.3, "mean burst {mean}");
        let rate = inbox.counts().lost_packets as f64 / 200_000.0;
        assert!((rate - link.loss.loss_rate()).abs() < 0.01, "rate {rate}");
    }

    #[test]
    fn hold_uses_the_last_state_until_it_is_too_old() {
        let link = LinkSettings {
            loss: Loss::Bernoulli { p: 1.0 },
            ..LinkSettings::default()
        };
        let network = model(link, OnLoss::Hold);
        let mut inbox = LinkInbox::new(&network, 1, 0);
        // Nothing ever arrives: nothing to hold.
        assert!(run(&mut inbox, 10).iter().all(Option::is_none));

        // Tick 0's packet arrives, then every packet is lost.
        let mut inbox_hold = LinkInbox::new(&network, 1, 0);
        inbox_hold.held = Some(Packet {
            tick: 0,
            plant: state(0.0),
            meta: (),
        });
        for t in 1..=5 {
            inbox_hold.offer(t, &state(t as f64), ());
            let sent = inbox_hold.take(t).map(|r| r.sent_tick);
            assert_eq!(sent, Some(0), "tick {t}");
        }
        assert!(inbox_hold.take(6).is_none(), "older than hold_max_ticks");
    }

    #[test]
    fn own_history_answers_only_for_the_ticks_it_still_holds() {
        let mut history = StateHistory::new(3);
        for t in 0..10 {
            history.record(t, &state(t as f64));
        }
        assert_eq!(history.at(9).map(|p| p.position_m()[2]), Some(9.0));
        assert_eq!(history.at(6).map(|p| p.position_m()[2]), Some(6.0));
        assert!(history.at(5).is_none());
    }
}
