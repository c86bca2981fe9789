//! A run as an MCAP file (`run.mcap`), the log format Foxglove and the ROS 2 tools read: one
//! channel per agent's state, the links, the reference and the timing, each JSON with a JSON
//! schema, stamped with simulated time so that a run can be scrubbed through.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use serde_json::{json, Value};

use crate::records::summary::TimingReport;
use crate::records::RecordRow;

pub const MCAP_FILE: &str = "run.mcap";

/// The topics of a run's MCAP file.
pub fn agent_topic(agent_id: usize) -> String {
    format!("/agent_{agent_id}/state")
}
pub const LINKS_TOPIC: &str = "/links";
pub const REFERENCE_TOPIC: &str = "/reference";
pub const TIMING_TOPIC: &str = "/timing";

/// Why the MCAP file could not be written.
#[derive(Debug, thiserror::Error)]
#[error("{}: {message}", path.display())]
pub struct McapError {
    pub path: PathBuf,
    pub message: String,
}

const STATE_SCHEMA: &str = r#"{
  "title": "quadfleet.AgentState",
  "description": "One quadrotor's state at a record tick (eq. 1-3) and its controller's integral states",
  "type": "object",
  "properties": {
    "t_s": {"type": "number"},
    "agent": {"type": "integer"},
    "position_m": {"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}},
    "velocity_m_s": {"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}},
    "attitude_rad": {"type": "object", "properties": {"roll": {"type": "number"}, "pitch": {"type": "number"}, "yaw": {"type": "number"}}},
    "attitude_rate_rad_s": {"type": "object", "properties": {"roll": {"type": "number"}, "pitch": {"type": "number"}, "yaw": {"type": "number"}}},
    "integral": {"type": "array", "items": {"type": "number"}},
    "control_effort": {"type": "number"},
    "thrust_saturations": {"type": "integer"}
  }
}"#;

const LINK_SCHEMA: &str = r#"{
  "title": "quadfleet.LinkEvent",
  "description": "A link lost beyond the communication range (or with a failed agent) or restored",
  "type": "object",
  "properties": {
    "t_s": {"type": "number"},
    "agent_a": {"type": "integer"},
    "agent_b": {"type": "integer"},
    "event": {"type": "string", "enum": ["lost", "restored"]}
  }
}"#;

const REFERENCE_SCHEMA: &str = r#"{
  "title": "quadfleet.Reference",
  "description": "r(t) per channel at a record tick",
  "type": "object",
  "properties": {
    "t_s": {"type": "number"},
    "z_m": {"type": "number"},
    "roll_rad": {"type": "number"},
    "pitch_rad": {"type": "number"},
    "yaw_rad": {"type": "number"}
  }
}"#;

const TIMING_SCHEMA: &str = r#"{
  "title": "quadfleet.Timing",
  "description": "The run's loop timing report (summary.json's timing), at the end of the run",
  "type": "object"
}"#;

/// Streams a run into `run.mcap`.
pub struct McapSink {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    state_channels: Vec<u16>,
    links: u16,
    reference: u16,
    timing: u16,
    sequence: u32,
}

impl McapSink {
    pub fn create(dir: &Path, agent_count: usize) -> Result<Self, McapError> {
        let path = dir.join(MCAP_FILE);
        let error = |e: &dyn std::fmt::Display| McapError {
            path: path.clone(),
            message: e.to_string(),
        };
        let file = File::create(&path).map_err(|e| error(&e))?;
        let mut writer = mcap::Writer::new(BufWriter::new(file)).map_err(|e| error(&e))?;
        let none = BTreeMap::new();
        let channel = |writer: &mut mcap::Writer<_>, name: &str, schema: &str, topic: &str| {
            let schema_id = writer
                .add_schema(name, "jsonschema", schema.as_bytes())
                .map_err(|e| error(&e))?;
            writer
                .add_channel(schema_id, topic, "json", &none)
                .map_err(|e| error(&e))
        };
        let mut state_channels = Vec::with_capacity(agent_count);
        for agent_id in 1..=agent_count {
            state_channels.push(channel(
                &mut writer,
                "quadfleet.AgentState",
                STATE_SCHEMA,
                &agent_topic(agent_id),
            )?);
        }
        let links = channel(&mut writer, "quadfleet.LinkEvent", LINK_SCHEMA, LINKS_TOPIC)?;
        let reference = channel(
            &mut writer,
            "quadfleet.Reference",
            REFERENCE_SCHEMA,
            REFERENCE_TOPIC,
        )?;
        let timing = channel(&mut writer, "quadfleet.Timing", TIMING_SCHEMA, TIMING_TOPIC)?;
        Ok(Self {
            path,
            writer,
            state_channels,
            links,
            reference,
            timing,
            sequence: 0,
        })
    }

    fn write(&mut self, channel_id: u16, t_s: f64, value: &Value) -> Result<(), McapError> {
        let time_ns = (t_s.max(0.0) * 1e9).round() as u64;
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: time_ns,
            publish_time: time_ns,
        };
        self.sequence = self.sequence.wrapping_add(1);
        let data = serde_json::to_vec(value).map_err(|e| McapError {
            path: self.path.clone(),
            message: e.to_string(),
        })?;
        self.writer
            .write_to_known_channel(&header, &data)
            .map_err(|e| McapError {
                path: self.path.clone(),
                message: e.to_string(),
            })
    }

    /// One record tick: each agent's state, and the reference.
    pub fn record(
        &mut self,
        t_s: f64,
        rows: &[RecordRow],
        reference: [f64; 4],
    ) -> Result<(), McapError> {
        for row in rows {
            let s = &row.state.plant.values;
            let value = json!({
                "t_s": t_s,
                "agent": row.agent + 1,
                "position_m": {"x": s[0], "y": s[1], "z": s[2]},
                "velocity_m_s": {"x": s[3], "y": s[4], "z": s[5]},
                "attitude_rad": {"roll": s[6], "pitch": s[7], "yaw": s[8]},
                "attitude_rate_rad_s": {"roll": s[9], "pitch": s[10], "yaw": s[11]},
                "integral": row.state.integral,
                "control_effort": row.totals.control_effort,
                "thrust_saturations": row.totals.thrust_saturations,
            });
            let Some(&channel) = self.state_channels.get(row.agent) else {
                continue;
            };
            self.write(channel, t_s, &value)?;
        }
        let value = json!({
            "t_s": t_s,
            "z_m": reference[0],
            "roll_rad": reference[1],
            "pitch_rad": reference[2],
            "yaw_rad": reference[3],
        });
        self.write(self.reference, t_s, &value)
    }

    pub fn link(
        &mut self,
        t_s: f64,
        agent_a: usize,
        agent_b: usize,
        lost: bool,
    ) -> Result<(), McapError> {
        let value = json!({
            "t_s": t_s,
            "agent_a": agent_a,
            "agent_b": agent_b,
            "event": if lost { "lost" } else { "restored" },
        });
        self.write(self.links, t_s, &value)
    }

    /// The timing report (if any) and the file's summary section.
    pub fn finish(mut self, end_t_s: f64, timing: Option<&TimingReport>) -> Result<(), McapError> {
        if let Some(timing) = timing {
            self.write(self.timing, end_t_s, &json!(timing))?;
        }
        self.writer.finish().map(|_| ()).map_err(|e| McapError {
            path: self.path.clone(),
            message: e.to_string(),
        })
    }
}
