//! When, at what priority and with what routes the link between hosts runs, on either side of
//! it.

/// The link thread's SCHED_FIFO priority for agents at `agent_priority`: two above them (the
/// host probe runs one above), so that a core busy with agents never holds a sample back.
pub fn link_priority(agent_priority: Option<i32>) -> Option<i32> {
    agent_priority.map(|p| (p + 2).min(99))
}

/// The wall period the link between hosts wakes at, at least, to send what this host's
/// processes published, from 50 us to 1 ms.
///
/// In real time the state bridge sends each state when it is due out
/// (`crosshost::send_times`), so the period carries only the rest (record rows, commands, the
/// reference) and is the fleet's wall tick: with the timed sends, against rounds every quarter
/// tick, host b's process went from 28-29 % of a core to 18-19 % (Case 2, agents 4-5 on host
/// b, 1 kHz, docs/hosts.md). In lockstep, which
/// has no clock of its own, a state waits for the period: a quarter of the wall tick, at which
/// the cross-host one-hop latency's p50 went from 1.8 ms at a full tick to 0.8 ms.
pub fn link_period(
    scenario: &scenario::Scenario,
    time_scale: f64,
    realtime: bool,
) -> std::time::Duration {
    let tick_s = scenario.dt_s() / time_scale.max(1e-9);
    let ticks_per_round = if realtime { 1.0 } else { 0.25 };
    std::time::Duration::from_secs_f64((tick_s * ticks_per_round).clamp(50e-6, 1e-3))
}

/// The agents' state streams crossing through the state bridge on `routes`, for `scenario`
/// flown at `time_scale` in `phase_groups` (when known), in real time or not (`realtime`);
/// the reference too where `reference_heard` (see [`crosshost::link::StateCrossing`]).
#[cfg(feature = "cross-host")]
pub fn bridged(
    routes: crosshost::states::StateRoutes,
    scenario: &scenario::Scenario,
    time_scale: f64,
    phase_groups: Option<u32>,
    realtime: bool,
    reference_heard: bool,
) -> crosshost::link::StateCrossing {
    crosshost::link::StateCrossing::Bridged {
        routes,
        reference_heard,
        sizing: runtime::transport::FleetSizing::from_scenario(scenario),
        tick: crosshost::states::WallTick {
            period_ns: runtime::schedule::wall_period_ns(scenario.dt_s(), time_scale),
            on_the_clock: realtime,
            phase_groups,
        },
    }
}
