//! `coordinator run --mode lockstep` against `simulate`: real agent processes, real iceoryx2
//! shared memory, byte-identical records.

use crate::common::*;

fn lockstep_equals_simulate(name: &str, label: &str) {
    let dir = temp_dir();
    lockstep_equals_simulate_of(&scenario(name), label, &dir);
}

fn lockstep_equals_simulate_of(scenario: &std::path::Path, label: &str, dir: &tempfile::TempDir) {
    let name = scenario.display();
    let sim = dir.path().join("sim");
    let run = dir.path().join("run");
    simulate(scenario, &sim);
    let fleet = fleet_name(label);
    FleetRun::run(scenario, &fleet, &run).lockstep().run_ok();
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
    let _turn = fly(Flight::OffClock);
    lockstep_equals_simulate("paper-case2-cooperative.toml", "ls-coop");
}

#[test]
fn lockstep_equals_simulate_case2_noncooperative() {
    let _turn = fly(Flight::OffClock);
    lockstep_equals_simulate("paper-case2-noncooperative.toml", "ls-noncoop");
}

/// The emulated network decides the same in every mode: with delay, jitter and burst loss on
/// every link, the agent processes fly byte for byte what `simulate` computes.
#[test]
fn lockstep_equals_simulate_with_delay_jitter_and_burst_loss() {
    let _turn = fly(Flight::OffClock);
    let dir = temp_dir();
    let bursts = shortened("paper-case2-cooperative-bursts.toml", 30.0, dir.path());
    lockstep_equals_simulate_of(&bursts, "ls-bursts", &dir);
    // The equal links.csv holds links cut by bursts longer than the hold, named for it.
    let run = dir.path().join("run");
    let events = link_events(&run);
    assert!(
        events.iter().any(|e| e.3 == "lost" && e.4 == "loss"),
        "{events:?}"
    );
    // The agents' own counts of each link, merged by the coordinator, are simulate's.
    let network = &summary(&run)["network"];
    assert_eq!(network.as_array().map(Vec::len), Some(8), "{network}");
    assert_eq!(*network, summary(&dir.path().join("sim"))["network"]);
}

/// The neighbour convention, a long delay and Bernoulli loss with dropped terms.
#[test]
fn lockstep_equals_simulate_with_neighbour_convention_and_dropped_terms() {
    let _turn = fly(Flight::OffClock);
    let dir = temp_dir();
    let text = std::fs::read_to_string(scenario("paper-case2-cooperative-delay.toml"))
        .unwrap()
        .replace("duration_s = 160.0", "duration_s = 30.0")
        .replace(
            "convention = \"relative\"",
            "convention = \"neighbour\"\non_loss = \"drop\"\nseed = 7\n\
             loss = { kind = \"bernoulli\", p = 0.2 }",
        );
    let path = dir.path().join("neighbour-drop.toml");
    std::fs::write(&path, text).unwrap();
    lockstep_equals_simulate_of(&path, "ls-drop", &dir);
}

/// A scheduled switch of the graph (H_(a) to H_(b)) with delay and loss on every link: the
/// same tick of the switch in every mode.
#[test]
fn lockstep_equals_simulate_across_a_topology_switch_with_the_network_on() {
    let _turn = fly(Flight::OffClock);
    let dir = temp_dir();
    let text = std::fs::read_to_string(scenario("paper-case2-switch.toml"))
        .unwrap()
        .replace("duration_s = 160.0", "duration_s = 30.0")
        .replace("at_s = 70.0", "at_s = 12.5")
        .replace(
            "[[events]]",
            "[network]\ndelay_ms = 40.0\nloss = { kind = \"bernoulli\", p = 0.1 }\n\n[[events]]",
        );
    let path = dir.path().join("switch.toml");
    std::fs::write(&path, text).unwrap();
    lockstep_equals_simulate_of(&path, "ls-switch", &dir);
}

/// A change of leader: agent 1 leaves, agent 2 takes the reference over (bumpless), the same
/// tick in every mode.
#[test]
fn lockstep_equals_simulate_across_a_change_of_leader() {
    let _turn = fly(Flight::OffClock);
    let dir = temp_dir();
    let text = std::fs::read_to_string(scenario("paper-case2-leader-change.toml"))
        .unwrap()
        .replace("duration_s = 160.0", "duration_s = 30.0")
        .replace("at_s = 40.0", "at_s = 12.5");
    let path = dir.path().join("leader-change.toml");
    std::fs::write(&path, text).unwrap();
    lockstep_equals_simulate_of(&path, "ls-leader", &dir);
    // Agent 1 left: its link is lost for the topology, not the range.
    let events = link_events(&dir.path().join("run"));
    assert_eq!(
        events
            .iter()
            .map(|e| (e.0, e.1, e.2, e.3.as_str(), e.4.as_str()))
            .collect::<Vec<_>>(),
        [(12.5, 1, 2, "lost", "topology")],
        "{events:?}"
    );
}

/// Two fleets at once, different names: each still equals its own simulation.
#[test]
fn two_fleets_run_side_by_side_without_interfering() {
    let _turn = fly(Flight::OffClock);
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
