//! `coordinator run --mode lockstep` against `simulate`: real agent processes, real iceoryx2
//! shared memory, byte-identical records.

mod common;

use common::*;

fn lockstep_equals_simulate(name: &str, label: &str) {
    let dir = temp_dir();
    let scenario = scenario(name);
    let sim = dir.path().join("sim");
    let run = dir.path().join("run");
    simulate(&scenario, &sim);
    let fleet = fleet_name(label);
    FleetRun::run(&scenario, &fleet, &run).lockstep().run_ok();
    let expected = std::fs::read(sim.join("trajectory.csv")).unwrap();
    let actual = std::fs::read(run.join("trajectory.csv")).unwrap();
    assert!(expected.len() > 10_000);
    assert!(
        expected == actual,
        "{name}: lockstep trajectory.csv differs from simulate's"
    );
    assert_eq!(
        std::fs::read(sim.join("links.csv")).unwrap(),
        std::fs::read(run.join("links.csv")).unwrap()
    );
    let timing = &summary(&run)["timing"];
    assert_eq!(timing["mode"], "lockstep");
    assert_eq!(timing["agents"].as_array().unwrap().len(), 5);
    assert!(run.join("timing/fleet-compute_ns.hgrm").is_file());
    assert_clean(&fleet);
}

#[test]
fn lockstep_equals_simulate_case2_cooperative() {
    lockstep_equals_simulate("paper-case2-cooperative.toml", "ls-coop");
}

#[test]
fn lockstep_equals_simulate_case2_noncooperative() {
    lockstep_equals_simulate("paper-case2-noncooperative.toml", "ls-noncoop");
}

/// Two fleets at once, different names: each still equals its own simulation.
#[test]
fn two_fleets_run_side_by_side_without_interfering() {
    let dir = temp_dir();
    let coop = shortened("paper-case2-cooperative.toml", 20.0, dir.path());
    let case1 = dir.path().join("case1.toml");
    std::fs::write(
        &case1,
        std::fs::read_to_string(scenario("paper-case1.toml"))
            .unwrap()
            .replace("duration_s = 160.0", "duration_s = 20.0"),
    )
    .unwrap();
    let runs: Vec<_> = [(&coop, "pair-a"), (&case1, "pair-b")]
        .into_iter()
        .map(|(scenario, label)| {
            let out = dir.path().join(label);
            let fleet = fleet_name(label);
            let child = FleetRun::run(scenario, &fleet, &out).lockstep().spawn();
            (scenario.clone(), out, fleet, child)
        })
        .collect();
    for (scenario, out, fleet, mut child) in runs {
        assert!(child.wait().unwrap().success());
        let sim = out.with_extension("sim");
        simulate(&scenario, &sim);
        assert!(
            std::fs::read(sim.join("trajectory.csv")).unwrap()
                == std::fs::read(out.join("trajectory.csv")).unwrap(),
            "{fleet}: differs from its simulation"
        );
        assert_clean(&fleet);
    }
}
