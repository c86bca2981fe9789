//! When, at what priority and with what routes the link between hosts runs, on either side of
//! it.

/// The link thread's SCHED_FIFO priority for agents at `agent_priority`: two above them (the
/// host probe runs one above), so that a core busy with agents never holds a sample back.
pub fn link_priority(agent_priority: Option<i32>) -> Option<i32> {
    agent_priority.map(|p| (p + 2).min(99))
}

/// The wall period the link between hosts wakes at, at least, to send what this host's agents
/// published: a quarter of the fleet's wall tick, from 50 us to 1 ms (lockstep has no clock
/// of its own). A state then waits a quarter tick at most before it crosses: at 1 kHz the
/// cross-host one-hop latency's p50 went from 1.8 ms at a full tick to 0.8 ms at 200 us.
pub fn link_period(scenario: &scenario::Scenario, time_scale: f64) -> std::time::Duration {
    let tick_s = scenario.dt_s() / time_scale.max(1e-9);
    std::time::Duration::from_secs_f64((tick_s / 4.0).clamp(50e-6, 1e-3))
}

/// The agents' state streams crossing through the state bridge on `routes`, for `scenario`
/// flown at `time_scale`.
#[cfg(feature = "cross-host")]
pub fn bridged(
    routes: crosshost::states::StateRoutes,
    scenario: &scenario::Scenario,
    time_scale: f64,
) -> crosshost::link::StateCrossing {
    crosshost::link::StateCrossing::Bridged {
        routes,
        sizing: runtime::transport::FleetSizing::from_scenario(scenario),
        wall_rate_hz: time_scale / scenario.dt_s(),
    }
}
