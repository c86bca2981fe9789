//! Faults the fleet survives, each with real agent processes over real iceoryx2 shared memory:
//! an agent that crashes, one that hangs, one that publishes garbage, a restart policy of
//! `never`, a coordinator killed with SIGKILL, and a process built from another version of the
//! message types.

use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::{Duration, Instant};

use crate::common::*;
use quadfleet::paths;

/// Four agents on a path at 250 Hz for 8 s, with a range no flight reaches: every lost link
/// is a fault's doing.
const FAULT_SCENARIO: &str = r#"
name = "fault-test"
duration_s = 8.0
loop_rate_hz = 250.0
record_rate_hz = 10.0
comm_range_m = 50.0

[topology]
preset = "path"
cooperative_leader = true

[gains]
k = [2.0, 2.0]
f = 0.01

[[reference.z]]
kind = "ramp"
slope = 0.5

[[agents]]
id = 1
position_m = [0.0, 0.0, 0.0]

[[agents]]
id = 2
position_m = [1.0, 0.0, 0.0]

[[agents]]
id = 3
position_m = [2.0, 0.0, 0.0]

[[agents]]
id = 4
position_m = [3.0, 0.0, 0.0]
"#;

fn fault_scenario(dir: &Path) -> PathBuf {
    let path = dir.join("fault-test.toml");
    std::fs::write(&path, FAULT_SCENARIO).expect("write scenario");
    path
}

/// `coordinator run` of the fault scenario with agent 3 run by `program` (if any).
fn run_with(fleet: &str, dir: &Path, program: Option<&str>, extra: &[&str]) -> (Output, PathBuf) {
    let scenario = fault_scenario(dir);
    let out = dir.join("run");
    let mut run = FleetRun::run(&scenario, fleet, &out)
        .args(extra)
        // The fault strikes 2 s after the agent process starts.
        .env("QUADFLEET_FAULT_AFTER_S", "2");
    if let Some(program) = program {
        let path = paths::binary(program);
        run = run
            .arg("--agent-program")
            .arg(format!("3={}", path.display()));
    }
    (run.output(), out)
}

fn describe(output: &Output, out: &Path) -> String {
    format!(
        "status {}\nstdout:\n{}\nstderr:\n{}\nsummary faults: {}",
        output.status,
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr),
        std::fs::read_to_string(out.join("summary.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .map(|s| s["faults"].to_string())
            .unwrap_or_default()
    )
}

/// Agent 3's links (2-3 and 3-4) were lost for its process being down and later restored.
fn links_of_three_lost_and_restored(out: &Path) -> bool {
    let events = link_events(out);
    [(2, 3), (3, 4)].iter().all(|&(a, b)| {
        let lost = events
            .iter()
            .position(|e| (e.1, e.2) == (a, b) && e.3 == "lost" && e.4 == "agent_down");
        let restored = events
            .iter()
            .rposition(|e| (e.1, e.2) == (a, b) && e.3 == "restored" && e.4 == "agent_down");
        matches!((lost, restored), (Some(l), Some(r)) if l < r)
    })
}

/// Agents that have a row in trajectory.csv at the last record tick.
fn agents_in_last_record(out: &Path) -> Vec<usize> {
    let text = std::fs::read_to_string(out.join("trajectory.csv")).expect("trajectory.csv");
    let rows: Vec<(String, usize)> = text
        .lines()
        .skip(1)
        .map(|l| {
            let mut f = l.split(',');
            (
                f.next().unwrap().to_string(),
                f.next().unwrap().parse().unwrap(),
            )
        })
        .collect();
    let last_t = rows.last().expect("records").0.clone();
    rows.into_iter()
        .filter(|r| r.0 == last_t)
        .map(|r| r.1)
        .collect()
}

#[test]
fn crashed_agent_is_restarted_and_rejoins() {
    let _turn = fly(Flight::Beside);
    let dir = temp_dir();
    let fleet = fleet_name("crash");
    let (output, out) = run_with(
        &fleet,
        dir.path(),
        Some("crash-agent"),
        &[
            "--restart",
            "on-failure",
            "--restart-backoff",
            "200ms",
            "--hang-timeout",
            "3s",
        ],
    );
    let context = describe(&output, &out);
    // The run completed and the crash (nobody injected it) recovered: exit status 3.
    assert_eq!(output.status.code(), Some(3), "{context}");
    let summary = summary(&out);
    assert_eq!(summary["outcome"], "recovered", "{context}");
    assert_eq!(
        fault_kinds(&summary, 3),
        ["exited", "restarted", "rejoined"],
        "{context}"
    );
    assert!(links_of_three_lost_and_restored(&out), "{context}");
    assert_eq!(agents_in_last_record(&out), [1, 2, 3, 4], "{context}");
    assert!(summary["timing"]["agents_down_at_end"]
        .as_array()
        .unwrap()
        .is_empty());
    // The restarted process left its own timing files.
    assert!(out.join("timing/agent-3.r1.hlog").is_file());
    assert_clean(&fleet);
}

#[test]
fn hung_agent_is_killed_and_restarted() {
    let _turn = fly(Flight::Beside);
    let dir = temp_dir();
    let fleet = fleet_name("hang");
    let (output, out) = run_with(
        &fleet,
        dir.path(),
        Some("hang-agent"),
        &["--restart", "on-failure", "--hang-timeout", "300ms"],
    );
    let context = describe(&output, &out);
    // Restarted and rejoined, all agents up at the end: recovered, not failed.
    assert_eq!(output.status.code(), Some(3), "{context}");
    let summary = summary(&out);
    assert_eq!(summary["outcome"], "recovered", "{context}");
    // A host stall longer than the short timeout may add a later round; the first is this.
    assert_eq!(
        fault_kinds(&summary, 3)[..4],
        ["hung", "exited", "restarted", "rejoined"],
        "{context}"
    );
    assert!(links_of_three_lost_and_restored(&out), "{context}");
    assert_eq!(agents_in_last_record(&out), [1, 2, 3, 4], "{context}");
    assert_clean(&fleet);
}

#[test]
fn garbage_messages_are_rejected_and_counted_while_the_fleet_flies() {
    let _turn = fly(Flight::Beside);
    let dir = temp_dir();
    let fleet = fleet_name("garbage");
    // A host stall must not pass for a hang here: this test expects no fault at all.
    let (output, out) = run_with(
        &fleet,
        dir.path(),
        Some("garbage-agent"),
        &["--hang-timeout", "3s"],
    );
    let context = describe(&output, &out);
    assert_eq!(output.status.code(), Some(0), "{context}");
    let summary = summary(&out);
    assert!(fault_kinds(&summary, 3).is_empty(), "{context}");
    let agents = summary["timing"]["agents"].as_array().unwrap();
    let rejected = |id: u64| {
        agents
            .iter()
            .find(|a| a["id"].as_u64() == Some(id))
            .and_then(|a| a["rejected_messages"].as_u64())
            .unwrap()
    };
    // Agent 3's neighbours refuse the garbage; agents that do not hear 3 see none.
    assert!(rejected(2) > 100 && rejected(4) > 100, "{context}");
    assert_eq!(rejected(1), 0);
    assert!(
        summary["timing"]["rejected_states_at_coordinator"]
            .as_u64()
            .unwrap()
            > 100
    );
    // Nothing was lost: the good states kept every link up and every record complete.
    assert!(link_events(&out).is_empty(), "{:?}", link_events(&out));
    assert_eq!(summary["timing"]["missing_record_rows"].as_u64(), Some(0));
    assert_clean(&fleet);
}

#[test]
fn with_restart_never_the_fleet_flies_on_without_the_agent() {
    let _turn = fly(Flight::Beside);
    let dir = temp_dir();
    let fleet = fleet_name("never");
    let (output, out) = run_with(
        &fleet,
        dir.path(),
        Some("crash-agent"),
        &["--restart", "never", "--hang-timeout", "3s"],
    );
    let context = describe(&output, &out);
    assert_eq!(output.status.code(), Some(1), "{context}");
    let summary = summary(&out);
    assert_eq!(fault_kinds(&summary, 3), ["exited", "gave_up"], "{context}");
    assert_eq!(summary["outcome"], "failed", "{context}");
    // One failed process, counted alike on the live line and at the end (two fault lines).
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("1 agent failure(s)"), "{context}");
    let last_live = stderr.lines().rfind(|l| l.starts_with("[run]"));
    assert!(
        last_live.is_some_and(|l| l.ends_with("failures 1")),
        "{last_live:?}"
    );
    assert_eq!(
        summary["timing"]["agents_down_at_end"],
        serde_json::json!([3])
    );
    // The others flew to the end; the records up to the crash include agent 3.
    assert_eq!(agents_in_last_record(&out), [1, 2, 4], "{context}");
    let trajectory = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    assert!(
        trajectory.lines().any(|l| l.starts_with("1,3,")),
        "agent 3 at t = 1 s"
    );
    assert_clean(&fleet);
}

/// The leader's altitude error and the others' at the end of a run.
fn final_errors(out: &Path) -> Vec<(u64, f64)> {
    let summary = summary(out);
    summary["agents"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| {
            (
                a["id"].as_u64().unwrap(),
                a["final_tracking_error_m"].as_f64().unwrap(),
            )
        })
        .collect()
}

/// `[failover]`: the leader killed mid-climb, agent 2 notices its silence, takes the reference
/// over and the fleet keeps tracking it; the same kill without a successor leaves the fleet
/// behind the reference.
#[test]
fn a_killed_leader_is_replaced_by_its_successor_and_the_fleet_keeps_tracking() {
    let _turn = fly(Flight::Beside);
    let dir = temp_dir();
    let kill = ["--inject", "kill-leader-at=4s", "--restart", "never"];
    let with = shortened("paper-case2-failover.toml", 16.0, dir.path());
    let fleet = fleet_name("failover");
    let out = dir.path().join("with");
    let output = FleetRun::run(&with, &fleet, &out).args(kill).output();
    let context = describe(&output, &out);
    // The injected kill was planned and the successor took over: recovered as planned.
    assert_eq!(output.status.code(), Some(0), "{context}");
    assert_eq!(
        summary(&out)["outcome"],
        "recovered_as_planned",
        "{context}"
    );
    let handover = summary(&out)["handover"].clone();
    assert_eq!(handover["from"], 1, "{context}");
    assert_eq!(handover["to"], 2, "{context}");
    let latency_ms = handover["detection_latency_ns"].as_u64().unwrap() as f64 / 1e6;
    assert!(latency_ms >= 500.0 && latency_ms.is_finite(), "{handover}");
    let with_errors = final_errors(&out);
    assert!(
        with_errors.iter().all(|(_, e)| *e < 2.0),
        "with a successor: {with_errors:?}"
    );
    assert_clean(&fleet);

    let without = shortened("paper-case2-cooperative.toml", 16.0, dir.path());
    let fleet = fleet_name("no-failover");
    let out = dir.path().join("without");
    let output = FleetRun::run(&without, &fleet, &out).args(kill).output();
    let context = describe(&output, &out);
    assert_eq!(output.status.code(), Some(1), "{context}");
    assert_eq!(summary(&out)["outcome"], "failed", "{context}");
    assert!(summary(&out).get("handover").is_none());
    let errors = final_errors(&out);
    // Twelve seconds of a 0.5 m/s ramp that nobody hears: every agent falls further behind
    // than any did with the successor (whose bumpless start keeps the error it had at the
    // handover, see take_over).
    let worst_with = with_errors.iter().map(|(_, e)| *e).fold(0.0, f64::max);
    assert!(
        errors.iter().all(|(_, e)| *e > 1.5 * worst_with),
        "without a successor: {errors:?}, with one: {with_errors:?}"
    );
    assert_clean(&fleet);
}

/// `[failover]` with restarts: the killed leader comes back after its successor took over,
/// sees that the successor leads and steps down to follow it; one leader, every agent up and
/// tracking at the end.
#[test]
fn a_restarted_leader_steps_down_for_the_successor_that_took_over() {
    let _turn = fly(Flight::Beside);
    let dir = temp_dir();
    let with = shortened("paper-case2-failover.toml", 16.0, dir.path());
    let fleet = fleet_name("failback");
    let out = dir.path().join("run");
    // Back after 1 s, past the 500 ms of silence after which agent 2 takes over.
    let output = FleetRun::run(&with, &fleet, &out)
        .args(["--inject", "kill-leader-at=4s", "--restart", "on-failure"])
        .args(["--restart-backoff", "1s", "--hang-timeout", "3s"])
        .output();
    let context = describe(&output, &out);
    assert_eq!(output.status.code(), Some(0), "{context}");
    let summary = summary(&out);
    assert_eq!(summary["outcome"], "recovered_as_planned", "{context}");
    assert_eq!(
        fault_kinds(&summary, 1),
        ["injected_kill", "exited", "restarted", "rejoined"],
        "{context}"
    );
    let handover = &summary["handover"];
    assert_eq!(
        (handover["from"].as_u64(), handover["to"].as_u64()),
        (Some(1), Some(2)),
        "{context}"
    );
    let taken_over_s = handover["taken_over_s"].as_f64().unwrap();
    let stepped_down_s = handover["old_leader_stepped_down_s"]
        .as_f64()
        .unwrap_or_else(|| panic!("the old leader never stepped down: {context}"));
    assert!(stepped_down_s > taken_over_s, "{handover}");
    assert_eq!(agents_in_last_record(&out), [1, 2, 3, 4, 5], "{context}");
    let errors = final_errors(&out);
    assert!(errors.iter().all(|(_, e)| *e < 2.0), "{errors:?}");
    assert_clean(&fleet);
}

#[test]
fn a_killed_coordinator_takes_every_agent_with_it_and_the_next_run_starts_clean() {
    let _turn = fly(Flight::Beside);
    let dir = temp_dir();
    let fleet = fleet_name("coordkill");
    let scenario = fault_scenario(dir.path());
    let out = dir.path().join("first");
    let mut coordinator_process = FleetRun::run(&scenario, &fleet, &out).spawn();
    let started = Instant::now();
    while std::fs::read_to_string(out.join("trajectory.csv")).map_or(0, |t| t.lines().count()) < 10
    {
        assert!(started.elapsed() < Duration::from_secs(30), "no records");
        std::thread::sleep(Duration::from_millis(50));
    }
    let agents = fleet_processes(&fleet).len();
    assert_eq!(agents, 5, "coordinator and four agents");
    coordinator_process.kill().expect("SIGKILL the coordinator");
    coordinator_process.wait().expect("reap it");
    // Each agent holds for a second, then exits.
    let killed = Instant::now();
    while !fleet_processes(&fleet).is_empty() {
        assert!(
            killed.elapsed() < Duration::from_secs(10),
            "agents still alive 10 s after the coordinator died: {:?}",
            fleet_processes(&fleet)
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    // What was recorded before the crash is on disk and readable.
    let trajectory = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    assert!(trajectory.lines().count() > 10);
    // The dead coordinator's node is stale, not running: the same fleet name starts again.
    let second = dir.path().join("second");
    FleetRun::run(&scenario, &fleet, &second)
        // A host stall must not pass for a hang: this run is expected to succeed.
        .args(["--hang-timeout", "3s"])
        .run_ok();
    assert_clean(&fleet);
}

#[test]
fn a_process_built_from_another_version_of_the_messages_is_refused() {
    let _turn = fly(Flight::Beside);
    use iceoryx2::prelude::*;

    /// The agent state as an older contract had it.
    #[derive(Debug, Clone, Copy, ZeroCopySend)]
    #[repr(C)]
    #[type_name("quadfleet.AgentState.v0")]
    struct OldAgentState {
        agent_id: u32,
        z: f64,
    }

    let dir = temp_dir();
    let scenario = scenario::Scenario::load(&fault_scenario(dir.path())).unwrap();
    let fleet = fleet_name("version");
    let node = runtime::transport::create_node(&ipc_types::names::agent_node(&fleet, 1)).unwrap();
    let services = runtime::transport::FleetServices {
        node: &node,
        fleet: &fleet,
        sizing: runtime::transport::FleetSizing::from_scenario(&scenario),
    };
    let current = services.agent_state(1).expect("the current contract opens");
    let name = ipc_types::names::agent_state(&fleet, 1);
    let old = node
        .service_builder(&name.as_str().try_into().unwrap())
        .publish_subscribe::<OldAgentState>()
        .open_or_create();
    let Err(error) = old else {
        panic!("an old message type must be refused");
    };
    assert!(
        format!("{error:?}").contains("IncompatibleTypes"),
        "{error:?}"
    );
    drop(current);
    drop(node);
    assert_clean(&fleet);
}

#[test]
fn an_agent_started_by_hand_notices_its_coordinator_is_gone() {
    let _turn = fly(Flight::Beside);
    let dir = temp_dir();
    let fleet = fleet_name("byhand");
    let scenario = fault_scenario(dir.path());
    // A stand-in coordinator: only its iceoryx2 node, which the agent watches.
    let node =
        runtime::transport::create_node(&ipc_types::names::coordinator_node(&fleet)).unwrap();
    let mut agent = std::process::Command::new(paths::binary("agent"))
        .args(["--fleet", &fleet, "--id", "1", "--scenario"])
        .arg(&scenario)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start an agent by hand");
    // Let the agent see the coordinator alive, then take the coordinator away.
    std::thread::sleep(Duration::from_secs(1));
    assert!(
        agent.try_wait().unwrap().is_none(),
        "the agent waits for its coordinator"
    );
    drop(node);
    let gone = Instant::now();
    let status = loop {
        if let Some(status) = agent.try_wait().unwrap() {
            break status;
        }
        assert!(
            gone.elapsed() < Duration::from_secs(10),
            "the agent did not notice (its silence timeout is 30 s)"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let output = agent.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("the coordinator is gone"), "{stderr}");
    assert_clean(&fleet);
}
