//! The hot loop allocates nothing of its own: 10,000 realtime ticks of a real agent (its real
//! iceoryx2 ports, both its neighbours publishing a state before every tick, the coordinator's
//! link mask arriving now and then, interval reports handed to the reporter thread) under a
//! global allocator that counts the allocations made on the loop's thread while a tick runs.
//!
//! iceoryx2 0.10 itself allocates when a publisher loans a sample (`send_copy` ->
//! `loan_uninit` -> `ChunkMutSharedState::new`, an `Rc` per sample). That cost is measured
//! beside the ticks, with a probe of bare sends on the same kind of publisher in this run, and
//! the ticks may allocate exactly that much per send they make and nothing more.

use std::time::Duration;

use agent::agent_loop::{AgentLoop, Flow};
use agent::process::AgentOptions;
use ipc_types::{names, AgentStateMsg, CommandKind, CommandMsg, LinkMaskMsg, RunMode};
use runtime::counting_alloc::{
    allocations, count_on_this_thread, per_call, reset, CountingAllocator,
};
use runtime::timing::Figure;
use runtime::transport::{self, FleetServices, FleetSizing};
use scenario::Scenario;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

const TICKS: u64 = 10_000;

const SCENARIO: &str = r#"
duration_s = 20.0
loop_rate_hz = 1000.0
comm_range_m = 4.0
[topology]
preset = "path"
cooperative_leader = true
[gains]
k = [2.0, 2.0]
f = 0.01
# Formation flight on, with a shape change inside the counted ticks: the position loop and the
# neighbours' offsets are looked up tick by tick.
[formation]
attitude_poles = [[-30.0, 20.0], [-30.0, -20.0]]
[[formation.shape]]
at_s = 5.0
offsets_m = [[0.0, 0.0, 0.0], [-1.0, 1.0, 0.0], [-1.0, -1.0, 0.0]]
[[reference.x]]
kind = "ramp"
slope = 0.2
[[agents]]
id = 1
[[agents]]
id = 2
position_m = [1.0, 0.0, 0.0]
formation_offset_m = [1.0, 0.0, 0.0]
[[agents]]
id = 3
position_m = [2.0, 0.0, 0.0]
formation_offset_m = [2.0, 0.0, 0.0]
"#;

#[test]
fn ten_thousand_realtime_ticks_allocate_nothing() {
    let dir = tempfile::tempdir().expect("temp dir");
    let scenario_path = dir.path().join("three.toml");
    std::fs::write(&scenario_path, SCENARIO).expect("scenario");
    let scenario = Scenario::load(&scenario_path).expect("valid scenario");
    let fleet = format!("zeroalloc{}", std::process::id());
    let options = AgentOptions {
        fleet: names::FleetName::new(&fleet).expect("a fleet name"),
        agent_id: 2,
        scenario: scenario_path,
        core: None,
        realtime: runtime::rt::RealtimeSettings::default(),
        timing_file: None,
        link_counts_file: None,
        coordinator_timeout: Duration::from_secs(30),
        interval_log: Some(dir.path().join("agent-2.hlog")),
        // Many intervals within the run: the handoff to the reporter is exercised too.
        report_interval: Duration::from_millis(20),
        rejoin: false,
        watch_coordinator: false,
        // As if agent 3 flew on another host: its latency is recorded twice, still without
        // allocating.
        agents_elsewhere: vec![3],
    };

    // The agent under test, and the coordinator's and neighbours' side of its services.
    let agent_node = transport::create_node(&names::agent_node(&fleet, 2)).expect("agent node");
    let mut agent = AgentLoop::new(&scenario, &options, &agent_node).expect("agent's ports");
    let peer_node = transport::create_node(&names::coordinator_node(&fleet)).expect("peer node");
    let services = FleetServices {
        node: &peer_node,
        fleet: &fleet,
        sizing: FleetSizing::from_scenario(&scenario),
    };
    let neighbour = |id: usize| {
        let name = names::agent_state(&fleet, id);
        let service = services.agent_state(id).expect("state service");
        (
            transport::publisher(&service, &name).expect("publisher"),
            name,
        )
    };
    let neighbours = [neighbour(1), neighbour(3)];
    let links_name = names::links(&fleet);
    let links = transport::publisher(&services.links().expect("links"), &links_name)
        .expect("links publisher");

    // The probe: what iceoryx2 allocates per send here (neighbour 1's publisher, same type).
    let probe_sends = 1_000u64;
    let (probe_publisher, probe_name) = &neighbours[0];
    let per_send = per_call(probe_sends, |sequence| {
        let state = AgentStateMsg {
            agent_id: 1,
            sequence,
            ..AgentStateMsg::zeroed()
        };
        let _ = transport::send(probe_publisher, state, probe_name);
    })
    .unwrap_or_else(|why| panic!("iceoryx2's {why}"));
    eprintln!("iceoryx2 allocates {per_send} per send");
    reset();

    let mut start = CommandMsg::new(CommandKind::Start, RunMode::Realtime, 0, 0);
    start.start_time_ns = runtime::rt::monotonic_ns();
    agent.start_realtime(&start).expect("realtime start");

    let mask = LinkMaskMsg::all_up(0);
    for tick in 0..TICKS {
        for (index, (publisher, name)) in neighbours.iter().enumerate() {
            let state = AgentStateMsg {
                agent_id: if index == 0 { 1 } else { 3 },
                // After the probe's sequence numbers, which agent 2 saw first.
                sequence: probe_sends + tick,
                tick,
                send_time_ns: runtime::rt::monotonic_ns(),
                ..AgentStateMsg::zeroed()
            };
            transport::send(publisher, state, name).expect("neighbour sends");
        }
        if tick % 100 == 0 {
            transport::send(&links, mask, &links_name).expect("mask sends");
        }
        count_on_this_thread(true);
        let flow = agent.tick(tick);
        count_on_this_thread(false);
        assert_eq!(flow.expect("tick"), Flow::Continue, "tick {tick}");
    }

    let timings = agent.settled_timings();
    let counters = timings.total.counters;
    assert_eq!(counters.ticks, TICKS, "every tick ran");
    assert_eq!(counters.rejected_messages, 0);
    let heard = timings.total.histogram(Figure::OneHopLatency).len();
    assert!(heard >= TICKS, "the neighbours' states arrived: {heard}");
    // Each tick publishes its state; every record tick also its record.
    let sends = TICKS + TICKS / scenario.record_every_ticks();
    assert_eq!(
        allocations(),
        per_send * sends,
        "allocations inside {TICKS} ticks, beyond iceoryx2's own {per_send} per send ({sends} sends)"
    );
}
