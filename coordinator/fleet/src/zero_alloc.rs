//! The coordinator's period allocates nothing of its own: 5,000 realtime periods of the real
//! mode loop (its real iceoryx2 ports, every agent's state arriving before each period and its
//! record at each record tick, the range judged, the reference sent, the record ticks
//! assembled and written to trajectory.csv) under a global allocator that counts the
//! allocations made on the loop's thread while a period runs.
//!
//! iceoryx2 0.10 allocates when a publisher loans a sample (an `Rc` per sample, see
//! `agent/tests/zero_alloc.rs`): that cost is measured beside the periods with a probe of bare
//! sends on the same kind of publisher, and the periods may allocate exactly that much per
//! send they make and nothing more.

use ipc_types::names::FleetName;
use ipc_types::{names, AgentStateMsg, RunMode};
use launch::RunOptions;
use records::sink::RecordSink;
use records::writer::RunWriter;
use runtime::counting_alloc::{
    allocations, count_on_this_thread, per_call, reset, CountingAllocator,
};
use runtime::transport::{self, FleetServices, FleetSizing};
use scenario::Scenario;

use super::children::Children;
use super::collector::RecordCollector;
use super::mode_loop::{FleetClock, LinksOut, LoopParts, ModeLoop};
use super::open_ports;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

const PERIODS: u64 = 5_000;
/// Periods before the count starts: a subscriber connects to a new publisher on its first
/// receives (iceoryx2 allocates the connection's name then), once per connection.
const WARM_UP_PERIODS: u64 = 100;

/// Three agents within range of each other all along, a reference that changes every tick.
const SCENARIO: &str = r#"
duration_s = 20.0
loop_rate_hz = 1000.0
comm_range_m = 50.0
[topology]
preset = "path"
cooperative_leader = true
[gains]
k = [2.0, 2.0]
f = 0.01
[[reference.z]]
kind = "ramp"
slope = 0.1
[[agents]]
id = 1
[[agents]]
id = 2
position_m = [1.0, 0.0, 0.0]
[[agents]]
id = 3
position_m = [2.0, 0.0, 0.0]
"#;

#[test]
fn five_thousand_realtime_periods_allocate_nothing() {
    let dir = tempfile::tempdir().expect("temp dir");
    let scenario_path = dir.path().join("three.toml");
    std::fs::write(&scenario_path, SCENARIO).expect("scenario");
    let scenario = Scenario::load(&scenario_path).expect("valid scenario");
    let n = scenario.agent_count();
    let fleet = format!("coordzeroalloc{}", std::process::id());
    let options = RunOptions::new(
        FleetName::new(&fleet).expect("a fleet name"),
        RunMode::Realtime,
        "agent".into(),
    );

    // The coordinator's ports, and the agents' side of their state services.
    let node = transport::create_node(&names::coordinator_node(&fleet)).expect("node");
    let mut ports = open_ports(&node, &scenario, &options, dir.path()).expect("ports");
    let agents_node = transport::create_node(&names::agent_node(&fleet, 1)).expect("agents");
    let services = FleetServices {
        node: &agents_node,
        fleet: &fleet,
        sizing: FleetSizing::from_scenario(&scenario),
    };
    let agents: Vec<_> = (1..=n)
        .map(|id| {
            let name = names::agent_state(&fleet, id);
            let service = services.agent_state(id).expect("state service");
            (
                transport::publisher(&service, &name).expect("publisher"),
                name,
            )
        })
        .collect();
    let records_name = names::records(&fleet);
    let records_service = services.records().expect("records service");
    let records: Vec<_> = (1..=n)
        .map(|_| transport::publisher(&records_service, &records_name).expect("publisher"))
        .collect();
    let record_every = scenario.record_every_ticks();

    // The probe: what iceoryx2 allocates per send here (the reference's publisher).
    let per_send = per_call(1_000, |tick| {
        let _ = ports.publish_reference(&scenario, tick);
    })
    .unwrap_or_else(|why| panic!("iceoryx2's {why}"));
    eprintln!("iceoryx2 allocates {per_send} per send");

    let writer = RunWriter::create(dir.path(), &scenario).expect("writer");
    let mut sink = RecordSink::start(writer, n).expect("writer thread");
    let mut children = Children {
        children: Vec::new(),
    };
    let timing_dir = dir.path().join("timing");
    let mut hosts = hosts::Hosts::launch(&scenario, &options, &timing_dir).expect("no other host");
    let mut collector = RecordCollector::new(&scenario, None);
    let mut latest: Vec<Option<AgentStateMsg>> = vec![None; n];
    let parts = LoopParts {
        scenario: &scenario,
        options: &options,
        timing_dir: &timing_dir,
        latest: &mut latest,
        ports: &mut ports,
        children: &mut children,
        hosts: &mut hosts,
        sink: &mut sink,
        collector: &mut collector,
        observer: &mut (),
    };
    let mut run = ModeLoop::new(parts, 0, None);
    let clock = FleetClock {
        start_ns: runtime::rt::monotonic_ns(),
        time_scale: 1.0,
        phase_groups: 1,
    };
    let mut plants = run.plants();
    for period in 0..WARM_UP_PERIODS + PERIODS {
        if period == WARM_UP_PERIODS {
            reset();
        }
        let tick = period;
        for (index, (publisher, name)) in agents.iter().enumerate() {
            let mut state = AgentStateMsg {
                agent_id: index as u32 + 1,
                sequence: tick,
                tick,
                send_time_ns: runtime::rt::monotonic_ns(),
                ..AgentStateMsg::zeroed()
            };
            // Each agent climbs at its place on the line: the range has real distances.
            state.plant = scenario.initial_states[index].values;
            state.plant[control::plant::idx::Z] += tick as f64 * 1e-4;
            transport::send(publisher, state, name).expect("agent sends");
            if tick.is_multiple_of(record_every) {
                transport::send(&records[index], state, &records_name).expect("record sends");
            }
        }
        count_on_this_thread(period >= WARM_UP_PERIODS);
        let polled = run.poll_states();
        run.track_lateness(&clock);
        let coordinated = run.coordinate(&mut plants, tick, tick, LinksOut::OnChange);
        count_on_this_thread(false);
        polled.expect("states polled");
        coordinated.expect("period");
    }
    assert_eq!(run.rejected_states, 0, "every state was taken");
    assert!(
        run.parts
            .latest
            .iter()
            .all(|s| s.is_some_and(|s| s.tick == WARM_UP_PERIODS + PERIODS - 1)),
        "every agent's last state was seen"
    );
    assert!(run
        .links
        .pairs()
        .iter()
        .all(|&(a, b)| run.links.is_up(a, b)));
    // Every record tick was assembled and written, the last one included.
    let last_record = (WARM_UP_PERIODS + PERIODS - 1) / record_every * record_every;
    assert_eq!(run.parts.collector.next_tick, last_record + record_every);
    assert_eq!(run.parts.collector.missing_rows, 0);
    // One reference a period; the mask never changed, so it was never sent.
    let sends = PERIODS;
    assert_eq!(
        allocations(),
        per_send * sends,
        "allocations inside {PERIODS} periods, beyond iceoryx2's own {per_send} per send ({sends} sends)"
    );
}
