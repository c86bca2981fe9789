//! When and at what priority the link between hosts runs, on either side of it.

/// The link thread's (and Zenoh's threads') SCHED_FIFO priority for agents at
/// `agent_priority`: the agents' own. The agents wake the link after each publish; above them
/// it preempted each agent mid-tick (Case 2 across two hosts at 1 kHz, 20 s: 158-189 overruns
/// in 100,000 ticks, lateness p99 0.16-0.28 ms), at their priority it runs when an agent sleeps
/// (19-48 overruns, 0.073-0.078 ms, and the crossing p99 0.89-1.24 ms instead of 1.1-1.8).
pub fn link_priority(agent_priority: Option<i32>) -> Option<i32> {
    agent_priority
}

/// The wall period the link between hosts wakes at, at least, to send what this host's agents
/// published: a quarter of the fleet's wall tick, from 50 us to 1 ms (lockstep has no clock
/// of its own). A state then waits a quarter tick at most before it crosses: at 1 kHz the
/// cross-host one-hop latency's p50 went from 1.8 ms at a full tick to 0.8 ms at 200 us.
pub fn link_period(scenario: &scenario::Scenario, time_scale: f64) -> std::time::Duration {
    let tick_s = scenario.dt_s() / time_scale.max(1e-9);
    std::time::Duration::from_secs_f64((tick_s / 4.0).clamp(50e-6, 1e-3))
}
