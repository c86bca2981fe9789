//! Where in the loop's period the host pauses the fleet's cores, and where the fleet's clock
//! should therefore start.
//!
//! On this project's VMs (2 vCPU, nested) the host stops both vCPUs for 130-280 us once every
//! 10 ms, at one fixed point of CLOCK_MONOTONIC, and for about 80 us once every 10 ms at a
//! point that drifts by some 7 us a second. A 1 kHz agent whose deadline falls inside the
//! fixed window wakes up to 280 us late on every tenth tick; an agent outside it never sees
//! it. Which agents fell inside depended on the random instant the fleet's clock started, and
//! it decided the fleet's p99: five agents at one phase, 47 us outside the window and 302 us
//! inside it (2026-12-20).
//!
//! So before the clock starts, [`survey`] runs one thread on each of the fleet's cores for a
//! moment that sleeps to deadlines [`SURVEY_STEP_NS`] apart and notes every wake-up much later
//! than its deadline, and [`place`] picks the start where those pauses would have delayed the
//! agents' deadlines least. The survey sleeps as the agents do, because what matters is when
//! a timer fires: a thread spinning on the clock saw the same host pause start at the same
//! instant but end 80-100 us before the timers due inside it fired. A pause that drifts is
//! avoided at the start only; a host without periodic pauses gets an arbitrary start, as
//! before.

use std::time::Duration;

use crate::rt;

/// How long each core is surveyed: 20 periods of a 10 ms host tick, the longest seen here.
pub const SURVEY_SPAN: Duration = Duration::from_millis(200);
/// The survey's deadlines are this far apart: a pause is seen to within this of its start
/// (and to the wake-up at its end).
pub const SURVEY_STEP_NS: u64 = 40_000;
/// A wake-up later than this is a pause (wake-ups here are 10-20 us late when nothing is in
/// the way).
const LATE_NS: u64 = 30_000;
/// The placement's resolution.
const BIN_NS: u64 = 5_000;
/// A deadline counts at most this late (and at most half a period), and a pause of a period
/// or more not at all: such a stall delays every phase, so it says nothing about where to
/// start, but counted it delays the phases just after its start most, and one 3.8 ms stall
/// in the survey outweighed twenty 260 us pauses at one phase (the clock started with two of
/// five agents inside them).
const MAX_COUNTED_LATENESS_NS: u64 = 500_000;
/// A survey thread keeps at most this many pauses (one per deadline of the span).
const MAX_PAUSES: usize = 10_000;
/// The start is chosen by the pauses' cost over this many bins either side, so that it keeps
/// clear of a pause's edge, known only to within [`SURVEY_STEP_NS`].
const MARGIN_BINS: usize = 4;
/// The host probe's thread on a core wakes at least this far (and a quarter of a period) from
/// every deadline of that core's agents: it runs one priority above them, and a wake-up here
/// comes 10-20 us late and takes a few us, so closer it would delay the agent it measures.
const PROBE_CLEARANCE_NS: u64 = 40_000;
/// ... and at most this much farther from the agent it stands beside, where a pause that
/// delays the agent most likely delays it too: matched on the survey's figure alone, over the
/// whole period, it chose a phase 160 us from any agent whose 200 ms happened to look alike.
const PROBE_REACH_NS: u64 = 40_000;

/// A deadline of a survey thread that woke late: a timer due in `[start_ns, start_ns +
/// length_ns)` fired at the end of it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pause {
    pub start_ns: u64,
    pub length_ns: u64,
}

/// The pauses each surveyed core saw over the same span.
#[derive(Debug, Clone, PartialEq)]
pub struct PauseSurvey {
    /// The cores surveyed, in the fleet's order (its `cores`, or every core this process may
    /// run on when the fleet is not pinned).
    pub cores: Vec<usize>,
    pub span_ns: u64,
    /// Per core, its pauses in order.
    pub pauses: Vec<Vec<Pause>>,
}

/// Why the host's pauses could not be surveyed.
#[derive(Debug, thiserror::Error)]
pub enum SurveyError {
    #[error("no core to survey")]
    NoCores,
    #[error("starting the survey thread for core {core}: {source}")]
    Spawn { core: usize, source: std::io::Error },
    #[error("the survey thread for core {core}: {source}")]
    Setting {
        core: usize,
        source: rt::SettingError,
    },
    #[error("the survey thread for core {core} panicked")]
    Panicked { core: usize },
}

/// Run one thread on each of `cores` (every core this process may use when empty) at
/// SCHED_FIFO `priority` (SCHED_OTHER when `None`) for `span`, all over the same span, waking
/// every [`SURVEY_STEP_NS`], and note every pause each saw.
pub fn survey(
    cores: &[usize],
    priority: Option<i32>,
    span: Duration,
) -> Result<PauseSurvey, SurveyError> {
    let cores: Vec<usize> = if cores.is_empty() {
        core_affinity::get_core_ids()
            .unwrap_or_default()
            .into_iter()
            .map(|c| c.id)
            .collect()
    } else {
        cores.to_vec()
    };
    if cores.is_empty() {
        return Err(SurveyError::NoCores);
    }
    let span_ns = span.as_nanos() as u64;
    // Every thread sets itself up, then waits for the word to spin: all spin over the same
    // span, and none spins at all if one could not be started (its sender is dropped).
    let (go, wait_for_go) = crossbeam::channel::bounded::<()>(cores.len());
    let mut threads = Vec::with_capacity(cores.len());
    for &core in &cores {
        let wait_for_go = wait_for_go.clone();
        let thread = std::thread::Builder::new()
            .name(format!("survey-{core}"))
            .spawn(move || -> Result<Vec<Pause>, rt::SettingError> {
                let not_set = rt::set_up_timed_thread(Some(core), priority);
                if wait_for_go.recv().is_err() {
                    return Ok(Vec::new());
                }
                // A survey that did not run as the agents will says nothing of their phases.
                if let Some(first) = not_set.into_iter().next() {
                    return Err(first);
                }
                Ok(wake_in_steps(span_ns))
            })
            .map_err(|source| SurveyError::Spawn { core, source })?;
        threads.push((core, thread));
    }
    for _ in &threads {
        // The receivers live until their threads end: a send cannot fail.
        let _ = go.send(());
    }
    let mut pauses = Vec::with_capacity(cores.len());
    let mut failure = None;
    for (core, thread) in threads {
        match thread.join() {
            Ok(Ok(seen)) => pauses.push(seen),
            Ok(Err(source)) => failure = failure.or(Some(SurveyError::Setting { core, source })),
            Err(_) => failure = failure.or(Some(SurveyError::Panicked { core })),
        }
    }
    match failure {
        Some(error) => Err(error),
        None => Ok(PauseSurvey {
            cores,
            span_ns,
            pauses,
        }),
    }
}

/// Sleep to deadlines [`SURVEY_STEP_NS`] apart for `span_ns` and keep every wake-up later
/// than [`LATE_NS`]. A wake-up past later deadlines skips them: they fell in the same pause.
fn wake_in_steps(span_ns: u64) -> Vec<Pause> {
    let mut pauses = Vec::with_capacity(MAX_PAUSES);
    let start_ns = rt::monotonic_ns();
    let mut deadline_ns = start_ns + SURVEY_STEP_NS;
    while deadline_ns - start_ns < span_ns {
        rt::sleep_until_ns(deadline_ns);
        let woke_ns = rt::monotonic_ns();
        let late_ns = woke_ns.saturating_sub(deadline_ns);
        if late_ns > LATE_NS && pauses.len() < MAX_PAUSES {
            pauses.push(Pause {
                start_ns: deadline_ns,
                length_ns: late_ns,
            });
        }
        deadline_ns = (deadline_ns + SURVEY_STEP_NS).max(woke_ns + SURVEY_STEP_NS / 2);
    }
    pauses
}

impl PauseSurvey {
    /// The share of the span in which a timer would have fired late, over all the cores.
    pub fn paused_fraction(&self) -> f64 {
        let paused_ns: u64 = self.pauses.iter().flatten().map(|p| p.length_ns).sum();
        paused_ns as f64 / (self.span_ns.max(1) * self.cores.len().max(1) as u64) as f64
    }

    /// The longest pause any core saw.
    pub fn longest_pause_ns(&self) -> u64 {
        self.pauses
            .iter()
            .flatten()
            .map(|p| p.length_ns)
            .max()
            .unwrap_or(0)
    }

    /// Per core, how late the surveyed pauses would have made a deadline at each phase of a
    /// `period_ns` period (bins of `period_ns / bins`), on average per period of the span:
    /// a deadline inside a pause wakes when the pause ends (pauses shorter than a period,
    /// each deadline counted up to [`MAX_COUNTED_LATENESS_NS`] or half a period).
    fn lateness_by_phase(&self, period_ns: u64, bins: usize) -> Vec<Vec<f64>> {
        let periods = (self.span_ns as f64 / period_ns as f64).max(1.0);
        let cap_ns = MAX_COUNTED_LATENESS_NS.min(period_ns / 2);
        self.pauses
            .iter()
            .map(|pauses| {
                let mut lateness = vec![0.0; bins];
                for pause in pauses.iter().filter(|p| p.length_ns < period_ns) {
                    let end_ns = pause.start_ns + pause.length_ns;
                    for (bin, late) in lateness.iter_mut().enumerate() {
                        let phase_ns = bin as u64 * period_ns / bins as u64;
                        // The first deadline at this phase inside the pause, then every period.
                        let mut deadline_ns = align_start(pause.start_ns, period_ns, phase_ns);
                        while deadline_ns < end_ns {
                            *late += (end_ns - deadline_ns).min(cap_ns) as f64;
                            deadline_ns += period_ns;
                        }
                    }
                }
                lateness.iter_mut().for_each(|late| *late /= periods);
                lateness
            })
            .collect()
    }
}

/// Where the fleet's clock starts, and what the surveyed pauses would have added to the
/// agents' wake-ups there and elsewhere.
#[derive(Debug, Clone, PartialEq)]
pub struct Placement {
    /// Start the clock (tick 0, before each agent's own phase) this long after a whole
    /// multiple of the period of CLOCK_MONOTONIC.
    pub start_phase_ns: u64,
    /// The mean lateness per agent tick the pauses would have added at that start ...
    pub expected_lateness_ns: f64,
    /// ... at a start chosen at random (what a clock not placed gets, on average) ...
    pub random_expected_lateness_ns: f64,
    /// ... and at the worst start.
    pub worst_expected_lateness_ns: f64,
    /// Per surveyed core (one entry when no agent is pinned: the probe's one thread, not
    /// pinned either, judged by every core's mean), where the host probe's thread on it wakes
    /// (an offset from the fleet's clock, as an agent's `phase_ns`): within [`PROBE_REACH_NS`] past
    /// [`PROBE_CLEARANCE_NS`] of the core's most exposed agent and that clear of all its
    /// agents, the phase the pauses would delay at least as much as that agent and by as
    /// little more as there is (else the most delayed there). The probe is the fleet's
    /// yardstick, so it stands where the fleet is most exposed and never understates the host
    /// there: at a random phase of its own it caught the pause that the placed agents missed (a
    /// p99 of 144 us to judge their 63 us by), or missed a pause that some of 64 agents could
    /// not; 40 us after an agent in a pause it woke 40 us less late than the agent.
    pub probe_phases_ns: Vec<u64>,
}

/// One agent of the fleet as placement sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AgentPhase {
    /// Index into the survey's cores (`None`: not pinned, it may run on any of them).
    pub core_slot: Option<usize>,
    /// Its deadlines' offset from the fleet's clock (`LoopSchedule::phase_ns`).
    pub phase_ns: u64,
}

/// The survey folded over one period: per core, the lateness a deadline at each phase
/// (bins of [`BIN_NS`]) would have had.
struct FoldedLateness {
    period_ns: u64,
    bins: usize,
    by_core: Vec<Vec<f64>>,
}

impl FoldedLateness {
    fn new(survey: &PauseSurvey, period_ns: u64) -> Self {
        let bins = (period_ns / BIN_NS).clamp(1, 10_000) as usize;
        FoldedLateness {
            period_ns,
            bins,
            by_core: survey.lateness_by_phase(period_ns, bins),
        }
    }

    fn bin_of(&self, ns: u64) -> usize {
        ((ns % self.period_ns) as u128 * self.bins as u128 / self.period_ns as u128) as usize
    }

    fn offset_of(&self, bin: usize) -> u64 {
        bin as u64 * self.period_ns / self.bins as u64
    }

    /// At `bin`, on core `slot`, or averaged over every core for a thread not pinned.
    fn at(&self, core_slot: Option<usize>, bin: usize) -> f64 {
        match core_slot.and_then(|slot| self.by_core.get(slot)) {
            Some(core) => core[bin],
            None => {
                let cores = self.by_core.len().max(1) as f64;
                self.by_core.iter().map(|core| core[bin]).sum::<f64>() / cores
            }
        }
    }

    /// At the deadline `ns` into the period, summed over [`MARGIN_BINS`] either side: what
    /// a choice is judged by, as a pause's edge is known only to within [`SURVEY_STEP_NS`].
    fn around(&self, core_slot: Option<usize>, ns: u64) -> f64 {
        window_sum(self.bins, self.bin_of(ns), |bin| self.at(core_slot, bin))
    }
}

/// `value` summed over the [`MARGIN_BINS`] either side of `bin` (and `bin`), round the period
/// of `bins` bins.
fn window_sum(bins: usize, bin: usize, value: impl Fn(usize) -> f64) -> f64 {
    // Signed, so that a period of fewer bins than the margin still wraps.
    let (bins, bin) = (bins.max(1) as i64, bin as i64);
    (-(MARGIN_BINS as i64)..=MARGIN_BINS as i64)
        .map(|k| value((bin + k).rem_euclid(bins) as usize))
        .sum()
}

/// The start of a clock with `period_ns` at which the surveyed pauses would have delayed
/// `agents`' deadlines least (summed over the agents; ties go to the earliest start).
pub fn place(survey: &PauseSurvey, period_ns: u64, agents: &[AgentPhase]) -> Placement {
    let lateness = FoldedLateness::new(survey, period_ns.max(1));
    let bins = lateness.bins;
    let cost: Vec<f64> = (0..bins)
        .map(|start| {
            let start_ns = lateness.offset_of(start);
            agents
                .iter()
                .map(|agent| {
                    let bin = lateness.bin_of(start_ns + agent.phase_ns);
                    lateness.at(agent.core_slot, bin)
                })
                .sum()
        })
        .collect();
    let around = |start: usize| window_sum(bins, start, |bin| cost[bin]);
    let best = (0..bins)
        .min_by(|&a, &b| around(a).total_cmp(&around(b)).then(a.cmp(&b)))
        .unwrap_or(0);
    let per_agent = |total: f64| total / agents.len().max(1) as f64;
    let start_phase_ns = lateness.offset_of(best);
    Placement {
        start_phase_ns,
        expected_lateness_ns: per_agent(cost[best]),
        random_expected_lateness_ns: per_agent(cost.iter().sum::<f64>() / bins as f64),
        worst_expected_lateness_ns: per_agent(cost.iter().copied().fold(0.0, f64::max)),
        probe_phases_ns: probe_slots(agents, lateness.by_core.len())
            .map(|slot| probe_phase(&lateness, start_phase_ns, agents, slot))
            .collect(),
    }
}

/// The probe's threads as placement sees them: one per surveyed core beside a pinned fleet;
/// beside a fleet of which no agent is pinned, one thread, not pinned either (`None`).
fn probe_slots(agents: &[AgentPhase], cores: usize) -> impl Iterator<Item = Option<usize>> {
    let pinned = agents.iter().any(|agent| agent.core_slot.is_some());
    let slots = if pinned { cores } else { 1 };
    (0..slots).map(move |slot| pinned.then_some(slot))
}

/// Where the probe's thread on core `slot` (`None`: not pinned) stands
/// (`Placement::probe_phases_ns`) for a clock started `start_phase_ns` into its period.
fn probe_phase(
    lateness: &FoldedLateness,
    start_phase_ns: u64,
    agents: &[AgentPhase],
    slot: Option<usize>,
) -> u64 {
    let period_ns = lateness.period_ns;
    // A thread not pinned may meet any agent; a pinned one those that may run on its core.
    let here: Vec<&AgentPhase> = agents
        .iter()
        .filter(|agent| slot.is_none() || agent.core_slot.is_none_or(|own| Some(own) == slot))
        .collect();
    // The first of equals: on a quiet host, the core's first agent.
    let (most_exposed_ns, worst) = here
        .iter()
        .map(|agent| {
            let delay = lateness.around(agent.core_slot, start_phase_ns + agent.phase_ns);
            (agent.phase_ns % period_ns, delay)
        })
        .reduce(|most, next| if next.1 > most.1 { next } else { most })
        .unwrap_or((0, 0.0));
    let clearance_ns = PROBE_CLEARANCE_NS.min(period_ns / 4);
    let distance = |a: u64, b: u64| {
        let d = a.abs_diff(b) % period_ns;
        d.min(period_ns - d)
    };
    let beyond_reach =
        |offset_ns| distance(offset_ns, most_exposed_ns) > clearance_ns + PROBE_REACH_NS;
    // Less delayed than the agent (beyond the sums' rounding), and by how much it is off.
    let off = |offset_ns| {
        let more_ns = lateness.around(slot, start_phase_ns + offset_ns) - worst;
        (more_ns < -1e-6, more_ns.abs())
    };
    (0..lateness.bins)
        .map(|bin| lateness.offset_of(bin))
        .filter(|&offset_ns| {
            here.iter()
                .all(|agent| distance(offset_ns, agent.phase_ns) >= clearance_ns)
        })
        .min_by(|&a, &b| {
            let ((a_less, a_off), (b_less, b_off)) = (off(a), off(b));
            beyond_reach(a)
                .cmp(&beyond_reach(b))
                .then(a_less.cmp(&b_less))
                .then(a_off.total_cmp(&b_off))
                .then(distance(a, most_exposed_ns).cmp(&distance(b, most_exposed_ns)))
                .then(a.cmp(&b))
        })
        .unwrap_or((most_exposed_ns + period_ns - clearance_ns) % period_ns)
}

/// The first instant at or after `earliest_ns` that lies `start_phase_ns` into a period.
pub fn align_start(earliest_ns: u64, period_ns: u64, start_phase_ns: u64) -> u64 {
    let period_ns = period_ns.max(1);
    let into_period = earliest_ns % period_ns;
    earliest_ns + (start_phase_ns % period_ns + period_ns - into_period) % period_ns
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    /// The host of 2026-12-20: 250 us every 10 ms starting 9.15 ms into each 10 ms, on both cores.
    fn host_with_a_10_ms_pause() -> PauseSurvey {
        let pauses: Vec<Pause> = (0..20)
            .map(|k| Pause {
                start_ns: 1_000 * MS + k * 10 * MS + 9_150_000,
                length_ns: 250_000,
            })
            .collect();
        PauseSurvey {
            cores: vec![0, 1],
            span_ns: 200 * MS,
            pauses: vec![pauses.clone(), pauses],
        }
    }

    fn agents(phases_us: &[u64]) -> Vec<AgentPhase> {
        phases_us
            .iter()
            .enumerate()
            .map(|(i, &us)| AgentPhase {
                core_slot: Some(i % 2),
                phase_ns: us * 1_000,
            })
            .collect()
    }

    #[test]
    fn a_deadline_in_a_pause_is_late_until_the_pause_ends() {
        let survey = host_with_a_10_ms_pause();
        let lateness = survey.lateness_by_phase(MS, 200);
        // 9.15 ms into 10 ms is 150 us into 1 ms: bin 30 (5 us bins) is at the pause's start,
        // late by 250 us once in every ten periods.
        assert!(
            (lateness[0][30] - 25_000.0).abs() < 1e-6,
            "{}",
            lateness[0][30]
        );
        assert!(
            (lateness[1][50] - 15_000.0).abs() < 1e-6,
            "{}",
            lateness[1][50]
        );
        assert_eq!(lateness[0][80], 0.0, "400 us: the pause ended at 400 us");
        assert_eq!(lateness[0][29], 0.0, "145 us: before it");
    }

    #[test]
    fn agents_at_one_phase_start_outside_the_pause() {
        let survey = host_with_a_10_ms_pause();
        let placement = place(&survey, MS, &agents(&[0, 0, 0, 0, 0]));
        let start_us = placement.start_phase_ns / 1_000;
        assert!(
            !(145..=400).contains(&start_us),
            "start at {start_us} us is inside the pause"
        );
        assert_eq!(placement.expected_lateness_ns, 0.0);
        // A random start falls in the 250 us pause a quarter of the time, 125 us late on
        // average, once every ten ticks: 3.1 us a tick.
        assert!(
            (placement.random_expected_lateness_ns - 3_125.0).abs() < 100.0,
            "{placement:?}"
        );
        assert!((placement.worst_expected_lateness_ns - 25_000.0).abs() < 1e-6);
    }

    #[test]
    fn a_long_stall_in_the_survey_does_not_put_an_agent_in_the_pause() {
        // Five agents 167 us apart (six groups at 1 kHz) can all miss the pause only from a
        // start 400-500 us into the period; a 3.8 ms stall anywhere must not move it.
        let fleet: Vec<AgentPhase> = (0..5)
            .map(|i| AgentPhase {
                core_slot: Some(i % 2),
                phase_ns: i as u64 * MS / 6,
            })
            .collect();
        for stall_phase_us in (0..1_000).step_by(50) {
            let mut survey = host_with_a_10_ms_pause();
            for core in &mut survey.pauses {
                core.push(Pause {
                    start_ns: 1_052 * MS + stall_phase_us * 1_000,
                    length_ns: 3_800_000,
                });
                core.sort_by_key(|p| p.start_ns);
            }
            let placement = place(&survey, MS, &fleet);
            for agent in &fleet {
                let phase_us = (placement.start_phase_ns + agent.phase_ns) % MS / 1_000;
                assert!(
                    !(150..400).contains(&phase_us),
                    "stall at {stall_phase_us} us: an agent at {phase_us} us: {placement:?}"
                );
            }
        }
    }

    #[test]
    fn staggered_agents_start_where_the_pause_costs_least() {
        // Five agents 200 us apart cannot all miss a 250 us pause: the best start leaves one
        // agent near its end.
        let survey = host_with_a_10_ms_pause();
        let fleet = agents(&[0, 200, 400, 600, 800]);
        let placement = place(&survey, MS, &fleet);
        assert!(placement.expected_lateness_ns < placement.random_expected_lateness_ns);
        assert!(
            placement.expected_lateness_ns <= 0.25 * placement.worst_expected_lateness_ns,
            "{placement:?}"
        );
    }

    #[test]
    fn on_a_quiet_host_the_probe_stands_just_clear_of_its_cores_first_agent() {
        let survey = PauseSurvey {
            cores: vec![0, 1],
            span_ns: 200 * MS,
            pauses: vec![Vec::new(), Vec::new()],
        };
        // Core 0 has the agents at 0, 333 and 667 us, core 1 those at 167 and 500 us.
        let placement = place(&survey, MS, &agents(&[0, 167, 333, 500, 667]));
        assert_eq!(placement.probe_phases_ns, vec![40_000, 125_000]);
    }

    #[test]
    fn the_probe_stands_in_the_pause_that_some_agents_cannot_miss() {
        // Six groups on each core cover the period: one or two of them are always in the
        // 250 us pause (150-400 us into each period), and the probe must see it with them.
        let survey = host_with_a_10_ms_pause();
        let fleet: Vec<AgentPhase> = (0..12)
            .map(|i| AgentPhase {
                core_slot: Some(i % 2),
                phase_ns: (i / 2) as u64 * MS / 6,
            })
            .collect();
        let placement = place(&survey, MS, &fleet);
        for (slot, &probe_ns) in placement.probe_phases_ns.iter().enumerate() {
            let at_us = (placement.start_phase_ns + probe_ns) % MS / 1_000;
            assert!(
                (150..400).contains(&at_us),
                "core {slot}: the probe at {at_us} us: {placement:?}"
            );
            for agent in fleet.iter().filter(|a| a.core_slot == Some(slot)) {
                let gap_ns = probe_ns.abs_diff(agent.phase_ns);
                assert!(
                    gap_ns.min(MS - gap_ns) >= PROBE_CLEARANCE_NS,
                    "{placement:?}"
                );
            }
        }
    }

    #[test]
    fn the_probe_stays_beside_the_agent_it_measures() {
        // One core, a 300 us pause at the start of every period that one of four agents
        // 250 us apart cannot miss, and a short pause elsewhere that no agent is in but that
        // delays a deadline inside it about as much as that agent is delayed.
        let pauses: Vec<Pause> = (0..200)
            .flat_map(|k| {
                let period_start_ns = 1_000 * MS + k * MS;
                [
                    Pause {
                        start_ns: period_start_ns,
                        length_ns: 300_000,
                    },
                    Pause {
                        start_ns: period_start_ns + 580_000,
                        length_ns: 80_000,
                    },
                ]
            })
            .collect();
        let survey = PauseSurvey {
            cores: vec![0],
            span_ns: 200 * MS,
            pauses: vec![pauses],
        };
        let fleet: Vec<AgentPhase> = (0..4)
            .map(|i| AgentPhase {
                core_slot: Some(0),
                phase_ns: i * 250_000,
            })
            .collect();
        let placement = place(&survey, MS, &fleet);
        let probe_at_us = (placement.start_phase_ns + placement.probe_phases_ns[0]) % MS / 1_000;
        assert!(
            probe_at_us < 300,
            "the probe at {probe_at_us} us, out of the agents' pause: {placement:?}"
        );
        // And before the agent in the pause, where it is delayed more, not after it, where
        // it would wake earlier than the agent it stands for.
        let exposed_at_us = fleet
            .iter()
            .map(|a| (placement.start_phase_ns + a.phase_ns) % MS / 1_000)
            .find(|&us| us < 300)
            .expect("an agent in the pause");
        assert!(
            probe_at_us < exposed_at_us,
            "the probe at {probe_at_us} us, the agent at {exposed_at_us} us: {placement:?}"
        );
    }

    /// A 10 kHz clock (100 us, 20 bins of 5 us) is shorter than the pause: every start is
    /// in it once every hundred ticks, and the one judged is still inside the period.
    #[test]
    fn a_period_of_few_bins_still_places() {
        let survey = host_with_a_10_ms_pause();
        for period_ns in [100_000, 10_000, 5_000, 1_000] {
            let placement = place(&survey, period_ns, &agents(&[0, 0]));
            assert!(placement.start_phase_ns < period_ns, "{placement:?}");
            assert!(
                placement
                    .probe_phases_ns
                    .iter()
                    .all(|&phase| phase < period_ns || phase == u64::MAX),
                "{placement:?}"
            );
        }
    }

    #[test]
    fn a_host_without_pauses_keeps_the_first_start() {
        let survey = PauseSurvey {
            cores: vec![0],
            span_ns: 200 * MS,
            pauses: vec![Vec::new()],
        };
        let placement = place(&survey, MS, &agents(&[0, 500]));
        assert_eq!(placement.start_phase_ns, 0);
        assert_eq!(placement.worst_expected_lateness_ns, 0.0);
    }

    #[test]
    fn an_agent_not_pinned_counts_every_cores_pauses() {
        let mut survey = host_with_a_10_ms_pause();
        survey.pauses[1].clear();
        let unpinned = [AgentPhase {
            core_slot: None,
            phase_ns: 0,
        }];
        let pinned_to_0 = [AgentPhase {
            core_slot: Some(0),
            phase_ns: 0,
        }];
        let half = place(&survey, MS, &unpinned).worst_expected_lateness_ns;
        let full = place(&survey, MS, &pinned_to_0).worst_expected_lateness_ns;
        assert!((half * 2.0 - full).abs() < 1e-6, "{half} {full}");
    }

    /// Beside a fleet that is not pinned the probe is one thread, not pinned either: one
    /// phase, clear of every agent, judged by what every core sees.
    #[test]
    fn a_fleet_not_pinned_has_one_probe_phase() {
        let survey = host_with_a_10_ms_pause();
        let fleet: Vec<AgentPhase> = [0, 333, 667]
            .iter()
            .map(|&us| AgentPhase {
                core_slot: None,
                phase_ns: us * 1_000,
            })
            .collect();
        let placement = place(&survey, MS, &fleet);
        assert_eq!(placement.probe_phases_ns.len(), 1, "{placement:?}");
        let probe_ns = placement.probe_phases_ns[0];
        for agent in &fleet {
            let apart = probe_ns
                .abs_diff(agent.phase_ns)
                .min(MS - probe_ns.abs_diff(agent.phase_ns));
            assert!(apart >= PROBE_CLEARANCE_NS, "{placement:?}");
        }
        assert_eq!(
            place(&survey, MS, &agents(&[0, 333, 667]))
                .probe_phases_ns
                .len(),
            2,
            "pinned: one per core"
        );
    }

    #[test]
    fn the_start_is_the_first_instant_at_its_phase() {
        assert_eq!(align_start(10_250_000, MS, 400_000), 10_400_000);
        assert_eq!(align_start(10_400_000, MS, 400_000), 10_400_000);
        assert_eq!(align_start(10_500_000, MS, 400_000), 11_400_000);
    }

    #[test]
    fn a_survey_sees_the_span_on_every_core() {
        // A real thread at SCHED_OTHER: what is asserted is only the bookkeeping.
        let survey = survey(&[0], None, Duration::from_millis(20)).expect("survey core 0");
        assert_eq!(survey.cores, vec![0]);
        assert_eq!(survey.pauses.len(), 1);
        // A fraction of the span: all of it when a host stall (50-120 ms here) covers the
        // 20 ms survey.
        assert!((0.0..=1.0).contains(&survey.paused_fraction()));
        for pause in &survey.pauses[0] {
            assert!(pause.length_ns > LATE_NS);
        }
    }
}
