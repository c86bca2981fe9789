//! `--mcap` writes a run as MCAP with a channel per agent state, the links, the reference and
//! the timing; read back here with the mcap crate, channel by channel.

mod common;

use std::collections::BTreeMap;
use std::path::Path;

use common::*;

/// Per topic: (schema name, schema encoding, message encoding).
type Encodings = BTreeMap<String, (String, String, String)>;

/// Messages per topic, and each topic's encodings.
fn read_mcap(path: &Path) -> (BTreeMap<String, usize>, Encodings) {
    let bytes = std::fs::read(path).expect("run.mcap");
    let mut counts = BTreeMap::new();
    let mut channels = BTreeMap::new();
    for message in mcap::MessageStream::new(&bytes).expect("an MCAP file") {
        let message = message.expect("a readable message");
        let topic = message.channel.topic.clone();
        *counts.entry(topic.clone()).or_insert(0) += 1;
        let schema = message.channel.schema.as_ref().expect("a schema");
        channels.insert(
            topic,
            (
                schema.name.clone(),
                schema.encoding.clone(),
                message.channel.message_encoding.clone(),
            ),
        );
        let value: serde_json::Value = serde_json::from_slice(&message.data).expect("JSON");
        assert!(value.is_object());
    }
    (counts, channels)
}

#[test]
fn simulate_writes_every_record_and_link_event_as_mcap() {
    let dir = temp_dir();
    let out = dir.path().join("sim");
    run_ok(&[
        "simulate",
        scenario("paper-case2-noncooperative.toml")
            .to_str()
            .unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--mcap",
        "--no-plots",
        "--quiet",
    ]);
    let summary = summary(&out);
    let records = summary["record_ticks"].as_u64().unwrap() as usize;
    let link_events = summary["link_events"].as_u64().unwrap() as usize;
    assert_eq!(records, 1601);
    assert!(link_events >= 2);
    let (counts, channels) = read_mcap(&out.join("run.mcap"));
    for agent in 1..=5 {
        assert_eq!(
            counts[&format!("/agent_{agent}/state")],
            records,
            "agent {agent}"
        );
    }
    assert_eq!(counts["/reference"], records);
    assert_eq!(counts["/links"], link_events);
    // A simulation measures no loop timing.
    assert!(!counts.contains_key("/timing"));
    assert_eq!(
        channels["/agent_1/state"],
        (
            "quadfleet.AgentState".to_string(),
            "jsonschema".to_string(),
            "json".to_string()
        )
    );
}

#[test]
fn a_fleet_run_adds_its_timing_to_the_mcap_file() {
    let dir = temp_dir();
    let scenario = shortened("paper-case2-cooperative.toml", 5.0, dir.path());
    let out = dir.path().join("run");
    let fleet = fleet_name("mcap");
    FleetRun::run(&scenario, &fleet, &out)
        .lockstep()
        .arg("--mcap")
        .run_ok();
    let (counts, _) = read_mcap(&out.join("run.mcap"));
    assert_eq!(counts["/timing"], 1);
    assert_eq!(counts["/agent_3/state"], 51);
    assert_clean(&fleet);
}
