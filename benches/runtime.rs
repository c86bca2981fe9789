//! Criterion benches of the runtime's pieces: one publish plus receive of an agent state
//! through iceoryx2, and the link-mask update for 64 agents.

use comm_range::{LinkTracker, PositionHistory};
use control::network::NetworkModel;
use control::plant::PlantState;
use control::topology::{link_number, Preset, Topology, TopologySchedule};
use criterion::{criterion_group, criterion_main, Criterion};
use ipc_types::{AgentStateMsg, LinkMaskMsg};
use runtime::transport::{self, FleetServices, FleetSizing};
use std::hint::black_box;

fn publish_and_receive(c: &mut Criterion) {
    let fleet = format!("criterion{}", std::process::id());
    let node = transport::create_node(&format!("quadfleet/{fleet}/bench")).expect("node");
    let services = FleetServices {
        node: &node,
        fleet: &fleet,
        sizing: FleetSizing {
            agent_count: 2,
            max_listeners_per_agent: 1,
        },
    };
    let service = services.agent_state(1).expect("service");
    let name = ipc_types::names::agent_state(&fleet, 1);
    let publisher = transport::publisher(&service, &name).expect("publisher");
    let subscriber = transport::subscriber(&service, &name, 1).expect("subscriber");
    let message = AgentStateMsg {
        agent_id: 1,
        flags: 0,
        sequence: 0,
        tick: 0,
        send_time_ns: 0,
        plant: [0.5; 12],
        integral: [0.0; ipc_types::CHANNELS],
        control_effort: 0.0,
        thrust_saturations: 0,
    };
    c.bench_function("iceoryx2_publish_plus_receive_agent_state", |b| {
        b.iter(|| {
            transport::send(&publisher, black_box(message), &name).expect("send");
            black_box(transport::latest(&subscriber, &name).expect("receive"))
        })
    });
}

fn link_mask_update_64_agents(c: &mut Criterion) {
    let topology = TopologySchedule::fixed(Topology::from_preset(Preset::Path, 64, true));
    let mut tracker = LinkTracker::new(&topology, Some(4.0), &NetworkModel::ideal());
    let mut mask = Box::new(LinkMaskMsg::all_up(0));
    // Every other gap just beyond the range, so that links flip on alternate calls.
    let near: Vec<PlantState> = (0..64)
        .map(|i| PlantState::new([i as f64, 0.0, 0.0], [0.0; 3], [0.0; 3], [0.0; 3]))
        .collect();
    let far: Vec<PlantState> = (0..64)
        .map(|i| {
            PlantState::new(
                [i as f64 * if i % 2 == 0 { 1.0 } else { 4.2 }, 0.0, 0.0],
                [0.0; 3],
                [0.0; 3],
                [0.0; 3],
            )
        })
        .collect();
    let mut history = PositionHistory::new(&near);
    let pairs = topology.union().link_pairs();
    let mut tick = 0u64;
    c.bench_function("link_mask_update_64_agents_path", |b| {
        b.iter(|| {
            tick += 1;
            let plants = if tick.is_multiple_of(2) { &near } else { &far };
            // As the coordinator does: each agent's newest state into the history, then the
            // links judged on it.
            for (agent, plant) in plants.iter().enumerate() {
                history.record(agent, tick, plant);
            }
            tracker.update(
                tick,
                |a, b| history.distance_m(a, b),
                |e| {
                    if let Some(link) = link_number(&pairs, e.agent_a, e.agent_b) {
                        mask.set(link, !e.lost);
                    }
                },
            );
            black_box(&mask);
        })
    });
}

criterion_group!(benches, publish_and_receive, link_mask_update_64_agents);
criterion_main!(benches);
