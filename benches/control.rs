//! Criterion benches of the control core: one agent tick, and a whole Case 2 simulation.

use control::plant::PlantState;
use control::vehicle::{step_agent, AgentState, Term, TickInput};
use criterion::{criterion_group, criterion_main, Criterion};
use quadfleet::paths;
use scenario::Scenario;
use std::hint::black_box;

fn one_agent_tick(c: &mut Criterion) {
    let scenario =
        Scenario::load(&paths::scenario("paper-case2-cooperative.toml")).expect("scenario");
    // Agent 2 hears two neighbours (1 and 3).
    let config = scenario.agent_config(1);
    let neighbours = [
        PlantState::new([0.0, 0.0, 1.0], [0.0, 0.0, 0.5], [0.01, 0.0, 0.0], [0.0; 3]),
        PlantState::new([2.0, 0.0, 0.8], [0.0, 0.0, 0.4], [0.0, 0.01, 0.0], [0.0; 3]),
    ];
    let mut state = AgentState::at(PlantState::new(
        [1.0, 0.0, 0.9],
        [0.0; 3],
        [0.0; 3],
        [0.0; 3],
    ));
    let reference = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    c.bench_function("agent_tick_4_channels_2_neighbours_rk4", |b| {
        b.iter(|| {
            black_box(step_agent(
                &config,
                black_box(&mut state),
                black_box(&neighbours).iter().map(Term::now),
                TickInput::new(Some(&reference), false),
            ))
        })
    });
}

fn simulate_case2(c: &mut Criterion) {
    let scenario =
        Scenario::load(&paths::scenario("paper-case2-cooperative.toml")).expect("scenario");
    let dir = tempfile::tempdir().expect("temp dir");
    let mut group = c.benchmark_group("simulate");
    group.sample_size(10);
    group.bench_function("case2_5_agents_160_s_at_1_khz", |b| {
        b.iter(|| {
            simulation::simulate(&scenario, dir.path(), &Default::default(), |_| {})
                .expect("simulate")
        })
    });
    group.finish();
}

criterion_group!(benches, one_agent_tick, simulate_case2);
criterion_main!(benches);
