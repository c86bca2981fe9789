//! `--mcap` writes a run as MCAP with a channel per agent state, the links, the reference and
//! the timing; read back here with the mcap crate, channel by channel.

use std::collections::BTreeMap;
use std::path::Path;

use crate::common::*;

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

/// Case 2 under H_(a) simulated into `out` with `--mcap`.
fn simulate_noncooperative_with_mcap(out: &Path) {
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
}

#[test]
fn simulate_writes_every_record_and_link_event_as_mcap() {
    let _turn = fly(Flight::OffClock);
    let dir = temp_dir();
    let out = dir.path().join("sim");
    simulate_noncooperative_with_mcap(&out);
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
    let _turn = fly(Flight::OffClock);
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

/// The fleet as a 3-D scene in Foxglove's own schemas: `/tf` (foxglove.FrameTransforms) and
/// `/scene` (foxglove.SceneUpdate) carry the schemas exactly as `@foxglove/schemas` publishes
/// them, every message on them is valid against those schemas, the frames follow the
/// trajectory and the lost 4-5 link shows red once it is lost.
#[test]
fn the_mcap_file_holds_the_fleet_as_a_foxglove_scene() {
    let _turn = fly(Flight::OffClock);
    let dir = temp_dir();
    let out = dir.path().join("sim");
    simulate_noncooperative_with_mcap(&out);
    let published = |name: &str| -> serde_json::Value {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("coordinator/records/foxglove-schemas")
            .join(name);
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
    };
    let schemas = [
        (
            "/tf",
            "foxglove.FrameTransforms",
            published("FrameTransforms.json"),
        ),
        (
            "/scene",
            "foxglove.SceneUpdate",
            published("SceneUpdate.json"),
        ),
    ];
    let validators: Vec<_> = schemas
        .iter()
        .map(|(_, _, schema)| jsonschema::validator_for(schema).expect("a valid JSON schema"))
        .collect();
    // The validators do refuse what Foxglove would not draw.
    assert!(!validators[0].is_valid(&serde_json::json!({"transforms": [{"parent_frame_id": 1}]})));
    assert!(!validators[1].is_valid(&serde_json::json!({"entities": []})));
    let bytes = std::fs::read(out.join("run.mcap")).unwrap();
    let mut seen = [0usize; 2];
    let mut red_after_loss = false;
    let mut last_tf: Option<serde_json::Value> = None;
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        let Some(k) = schemas
            .iter()
            .position(|(t, _, _)| *t == message.channel.topic)
        else {
            continue;
        };
        let schema = message.channel.schema.as_ref().unwrap();
        assert_eq!(schema.name, schemas[k].1);
        assert_eq!(schema.encoding, "jsonschema");
        assert_eq!(message.channel.message_encoding, "json");
        let carried: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
        assert_eq!(
            carried, schemas[k].2,
            "{} carries Foxglove's schema unchanged",
            schemas[k].0
        );
        let value: serde_json::Value = serde_json::from_slice(&message.data).unwrap();
        if let Some(error) = validators[k].iter_errors(&value).next() {
            panic!(
                "{} message invalid: {error} at {}",
                schemas[k].0,
                error.instance_path()
            );
        }
        seen[k] += 1;
        let t_s = message.log_time as f64 / 1e9;
        if k == 0 {
            last_tf = Some(value);
        } else if t_s > 81.0 && t_s < 92.0 {
            let links = value["entities"]
                .as_array()
                .unwrap()
                .iter()
                .find(|e| e["id"] == "links")
                .unwrap();
            // The second line list holds the lost links: 4-5 only, two points.
            red_after_loss |= links["lines"][1]["points"].as_array().unwrap().len() == 2;
        }
    }
    assert_eq!(seen, [1601, 1601], "one message per record tick on each");
    assert!(red_after_loss, "the lost 4-5 link is drawn red");
    // The last frames are the agents' last positions in trajectory.csv.
    let last_tf = last_tf.unwrap();
    let final_z = summary(&out)["agents"][4]["final_position_m"][2]
        .as_f64()
        .unwrap();
    let frame = &last_tf["transforms"][4];
    assert_eq!(frame["child_frame_id"], "agent_5");
    assert_eq!(frame["parent_frame_id"], "world");
    assert!((frame["translation"]["z"].as_f64().unwrap() - final_z).abs() < 1e-9);
}
