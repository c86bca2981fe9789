//! A half-minute soak in the suite: Case 2's fleet of 5 at 1 kHz on two cores, an agent killed
//! half-way. It must pass its thresholds, have the agent back, and leave nothing behind.

use crate::common::*;
use quadfleet::paths;

#[test]
fn a_half_minute_soak_with_an_agent_killed_half_way_passes_and_leaves_nothing() {
    let _turn = fly(Flight::Alone);
    let dir = temp_dir();
    let fleet = fleet_name("soak");
    let out = dir.path().join("soak");
    let scenario = scenario("paper-case2-cooperative.toml");
    let output = FleetRun::soak(&scenario, &fleet, &out, "30s")
        .args(["--cores", "0,1", "--interval", "5s"])
        .args(["--inject", "kill-agent-at=15s"])
        // Only the injected fault is expected: a host stall must not pass for a hang.
        .args(["--hang-timeout", "3s"])
        // A shared VM stalls now and then for 50-110 ms, and one stall puts an interval's
        // p99 at tens of ms (seen: 9.5 ms in one CI run): these thresholds catch a loop that
        // falls behind or leaks, not a noisy host (the defaults are for a quiet machine).
        .args([
            "--max-lateness-p99-us",
            "50000",
            "--max-overrun-rate",
            "0.05",
        ])
        .output();
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("soak-report.json")).expect("soak-report.json"),
    )
    .expect("json");
    let context = format!(
        "status {}\n{stdout}\n{stderr}\nfailures: {}\nfaults: {}",
        output.status, report["failures"], report["faults"]
    );
    // Pass, or host-limited: an absolute limit missed where the host probe beside the fleet
    // missed it too (a host that stalls its bare threads), never a failure of the runtime.
    let verdict = report["verdict"].as_str().unwrap_or("missing");
    match output.status.code() {
        Some(0) => assert_eq!(verdict, "pass", "{context}"),
        Some(4) => assert_eq!(verdict, "host_limited", "{context}"),
        _ => panic!("the soak failed: {context}"),
    }
    assert_eq!(report["failures"], serde_json::json!([]), "{context}");
    // One kill, noticed, restarted, back.
    let kinds: Vec<&str> = report["faults"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["kind"].as_str().unwrap())
        .collect();
    assert_eq!(
        kinds,
        ["injected_kill", "exited", "restarted", "rejoined"],
        "{context}"
    );
    assert!(report["agents_down_at_end"].as_array().unwrap().is_empty());
    // An interval line every 5 s, each with every process's memory, written as it went.
    let lines = std::fs::read_to_string(out.join("soak-intervals.jsonl")).unwrap();
    assert!(lines.lines().count() >= 6, "{lines}");
    let first: serde_json::Value = serde_json::from_str(lines.lines().next().unwrap()).unwrap();
    assert_eq!(first["rss_kib"].as_object().unwrap().len(), 6, "{first}");
    let reporting: Vec<u64> = lines
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["agents_reporting"]
                .as_u64()
                .unwrap()
        })
        .collect();
    assert!(
        reporting.contains(&5),
        "agents with a new interval, per line: {reporting:?}"
    );
    // The host probe's overruns beside the fleet's: two threads (one per core) at 1 kHz wake
    // about 10,000 times in a 5 s interval, every missed deadline counted.
    let second: serde_json::Value = serde_json::from_str(lines.lines().nth(1).unwrap()).unwrap();
    let probe_wake_ups = second["probe_wake_ups"].as_u64().unwrap_or(0);
    assert!(
        (9_000..=11_000).contains(&probe_wake_ups),
        "probe wake-ups in the second interval: {second}"
    );
    assert!(second["probe_overruns"].as_u64().unwrap_or(u64::MAX) <= probe_wake_ups);
    let probe_rate = report["probe_overrun_rate"].as_f64().unwrap_or(-1.0);
    assert!((0.0..=1.0).contains(&probe_rate), "{context}");
    // Every tick of every agent: 30 s at 1 kHz, less what the killed agent missed while down
    // and the figures of its last, partial interval (up to 5 s), which died with it.
    let ticks = report["ticks"].as_u64().unwrap();
    assert!((142_000..=150_000).contains(&ticks), "{ticks} ticks");
    // Nothing left: no process, no iceoryx2 node or service of the fleet, no more shm files.
    assert_clean(&fleet);
    assert!(
        report["shm_files_after"].as_u64() <= report["shm_files_before"].as_u64(),
        "{context}"
    );
}

/// An agent whose ticks outgrow their period (50 ms of work after each, from 4 s on) makes the
/// soak fail, and the report blames that agent: the host probe thread on its core, with the same
/// period and priority, kept its deadlines far better.
#[test]
fn a_soak_with_a_slow_agent_fails_and_blames_that_agent_not_the_host() {
    let _turn = fly(Flight::Alone);
    let dir = temp_dir();
    let fleet = fleet_name("slow");
    let out = dir.path().join("soak");
    let slow_agent = paths::binary("slow-agent");
    let output = FleetRun::soak(
        &scenario("paper-case2-cooperative.toml"),
        &fleet,
        &out,
        "16s",
    )
    .args(["--cores", "0,1", "--interval", "4s", "--hang-timeout", "3s"])
    .arg("--agent-program")
    .arg(format!("3={}", slow_agent.display()))
    .env("QUADFLEET_FAULT_AFTER_S", "4")
    .env("QUADFLEET_BURN_US", "50000")
    .output();
    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("soak-report.json")).expect("soak-report.json"),
    )
    .expect("json");
    let context = format!(
        "status {}\n{}\nfailures: {}\nintervals: {}",
        output.status,
        String::from_utf8_lossy(&output.stderr),
        report["failures"],
        report["intervals"]
    );
    assert_eq!(output.status.code(), Some(1), "{context}");
    assert_eq!(report["pass"], false, "{context}");
    assert_eq!(report["verdict"], "fail", "{context}");
    let failures: Vec<&str> = report["failures"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|f| f.as_str())
        .collect();
    assert!(
        failures
            .iter()
            // Agents spread round robin over `--cores 0,1`: agent 3 flies on core 0.
            .any(|f| f.contains(": agent-3 on core 0 woke") && f.contains("where the host did not")),
        "{context}"
    );
    assert!(
        !failures.iter().any(|f| f.contains(": agent-1 ")),
        "only the slow agent is blamed: {context}"
    );
    assert_clean(&fleet);
}
