//! A one-minute soak in the suite: Case 2's fleet of 5 at 1 kHz on two cores, an agent killed
//! half-way. It must pass its thresholds, have the agent back, and leave nothing behind.

mod common;

use common::*;

#[test]
fn a_minute_long_soak_with_an_agent_killed_half_way_passes_and_leaves_nothing() {
    let dir = temp_dir();
    let fleet = fleet_name("soak");
    let out = dir.path().join("soak");
    let scenario = scenario("paper-case2-cooperative.toml");
    let output = FleetRun::soak(&scenario, &fleet, &out, "60s")
        .args(["--cores", "0,1", "--interval", "10s"])
        .args(["--inject", "kill-agent-at=30s"])
        // Only the injected fault is expected: a host stall must not pass for a hang.
        .args(["--hang-timeout", "3s"])
        // A shared VM stalls now and then for 50-110 ms, and one stall puts a 10 s interval's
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
    assert_eq!(output.status.code(), Some(0), "{context}");
    assert_eq!(report["pass"], serde_json::json!(true), "{context}");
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
    // An interval line every 10 s, each with every process's memory, written as it went.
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
    // Every tick of every agent: 60 s at 1 kHz, less what the killed agent missed while down
    // and the figures of its last, partial interval (up to 10 s), which died with it.
    let ticks = report["ticks"].as_u64().unwrap();
    assert!((285_000..=300_000).contains(&ticks), "{ticks} ticks");
    // Nothing left: no process, no iceoryx2 node or service of the fleet, no more shm files.
    assert_clean(&fleet);
    assert!(
        report["shm_files_after"].as_u64() <= report["shm_files_before"].as_u64(),
        "{context}"
    );
}
