//! A run as an MCAP file (`run.mcap`), the log format Foxglove and the ROS 2 tools read: one
//! channel per agent's state, the links, the reference and the timing, each JSON with a JSON
//! schema, stamped with simulated time so that a run can be scrubbed through; and the fleet as
//! a 3-D scene in Foxglove's own schemas (`/tf` frame transforms, `/scene` entities), which its
//! 3D panel draws.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use serde_json::{json, Value};

use control::vehicle::{channel_index, CHANNELS};
use scenario::Scenario;

use crate::summary::{LiveSummary, TimingInterval, TimingReport};
use crate::RecordRow;
use comm_range::LinkEvent;

pub const MCAP_FILE: &str = crate::RunFile::Mcap.name();

/// The topics of a run's MCAP file.
pub fn agent_topic(agent_id: usize) -> String {
    format!("/agent_{agent_id}/state")
}
pub const LINKS_TOPIC: &str = "/links";
pub const REFERENCE_TOPIC: &str = "/reference";
pub const TIMING_TOPIC: &str = "/timing";
/// Each agent's loop timing per interval of its interval log: [`TimingInterval`].
pub const INTERVALS_TOPIC: &str = "/timing/intervals";
/// `foxglove.FrameTransforms`: each agent's frame in the world frame.
pub const TF_TOPIC: &str = "/tf";
/// `foxglove.SceneUpdate`: a body per agent, the reference, the obstacle while it holds an
/// agent, and the links, up and lost.
pub const SCENE_TOPIC: &str = "/scene";
pub const WORLD_FRAME: &str = "world";

pub fn agent_frame(agent_id: usize) -> String {
    format!("agent_{agent_id}")
}

/// Foxglove's schemas as `@foxglove/schemas` publishes them (see
/// `coordinator/records/foxglove-schemas/README.md`).
pub const FRAME_TRANSFORMS_SCHEMA: &str = include_str!("../foxglove-schemas/FrameTransforms.json");
pub const SCENE_UPDATE_SCHEMA: &str = include_str!("../foxglove-schemas/SceneUpdate.json");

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
    "integral": {"type": "array", "description": "xi per channel: z, roll, pitch, yaw, x, y", "items": {"type": "number"}},
    "control_effort": {"type": "number"},
    "thrust_saturations": {"type": "integer"}
  }
}"#;

const LINK_SCHEMA: &str = r#"{
  "title": "quadfleet.LinkEvent",
  "description": "A link lost or restored, and why it was lost (the cause column of links.csv)",
  "type": "object",
  "properties": {
    "t_s": {"type": "number"},
    "agent_a": {"type": "integer"},
    "agent_b": {"type": "integer"},
    "event": {"type": "string", "enum": ["lost", "restored"]},
    "cause": {"type": "string", "enum": ["range", "loss", "topology", "agent_down"]}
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
    "yaw_rad": {"type": "number"},
    "x_m": {"type": "number"},
    "y_m": {"type": "number"}
  }
}"#;

const TIMING_SCHEMA: &str = r#"{
  "title": "quadfleet.Timing",
  "description": "The run's loop timing report (summary.json's timing), at the end of the run",
  "type": "object"
}"#;

const INTERVAL_SCHEMA: &str = r#"{
  "title": "quadfleet.TimingInterval",
  "description": "One agent's loop timing over one interval of its interval log",
  "type": "object",
  "properties": {
    "t_s": {"type": "number"},
    "agent": {"type": "integer"},
    "ticks": {"type": "integer"},
    "wake_lateness_p99_us": {"type": "number"},
    "overruns": {"type": "integer"}
  }
}"#;

/// The agents' colours in the scene, in turn.
const AGENT_COLOURS: [[f64; 3]; 6] = [
    [0.12, 0.47, 0.71],
    [1.0, 0.5, 0.05],
    [0.17, 0.63, 0.17],
    [0.58, 0.4, 0.74],
    [0.55, 0.34, 0.29],
    [0.89, 0.47, 0.76],
];

/// One channel of a run's messages, as `run.mcap` and the live view both carry it: JSON
/// messages with a JSON schema.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelSpec {
    pub topic: String,
    pub schema_name: &'static str,
    pub schema: &'static str,
}

/// Where a run's messages go besides `run.mcap`: the live view (the `live` crate). Called on
/// the records' writer thread, never on a fleet's loop; it must not wait on its readers.
pub trait MessageTap: Send {
    /// Once, before any message: the channels, in the order `message` numbers them.
    fn start(&mut self, channels: &[ChannelSpec]);
    /// One message on channel `channel`, stamped `time_ns` (simulated time).
    fn message(&mut self, channel: usize, time_ns: u64, json: &[u8]);
    /// The run is over: what the tap delivered and dropped, for summary.json.
    fn finish(self: Box<Self>) -> LiveSummary;
}

/// The channels' places in [`run_channels`].
struct ChannelIndex {
    states: std::ops::Range<usize>,
    links: usize,
    reference: usize,
    timing: usize,
    intervals: usize,
    tf: usize,
    scene: usize,
}

impl ChannelIndex {
    fn new(agent_count: usize) -> Self {
        let after = agent_count;
        Self {
            states: 0..agent_count,
            links: after,
            reference: after + 1,
            timing: after + 2,
            intervals: after + 3,
            tf: after + 4,
            scene: after + 5,
        }
    }
}

/// Every channel of a run of `agent_count` agents, in [`ChannelIndex`]'s order: the one list
/// `run.mcap` and the live view are made from.
pub fn run_channels(agent_count: usize) -> Vec<ChannelSpec> {
    let spec = |topic: &str, schema_name, schema| ChannelSpec {
        topic: topic.to_string(),
        schema_name,
        schema,
    };
    let mut channels: Vec<ChannelSpec> = (1..=agent_count)
        .map(|agent_id| spec(&agent_topic(agent_id), "quadfleet.AgentState", STATE_SCHEMA))
        .collect();
    channels.extend([
        spec(LINKS_TOPIC, "quadfleet.LinkEvent", LINK_SCHEMA),
        spec(REFERENCE_TOPIC, "quadfleet.Reference", REFERENCE_SCHEMA),
        spec(TIMING_TOPIC, "quadfleet.Timing", TIMING_SCHEMA),
        spec(INTERVALS_TOPIC, "quadfleet.TimingInterval", INTERVAL_SCHEMA),
        spec(
            TF_TOPIC,
            "foxglove.FrameTransforms",
            FRAME_TRANSFORMS_SCHEMA,
        ),
        spec(SCENE_TOPIC, "foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA),
    ]);
    channels
}

/// A run's messages, built once and written to `run.mcap` and handed to a live view, each
/// where asked.
pub struct RunMessages {
    path: PathBuf,
    file: Option<McapFile>,
    tap: Option<Box<dyn MessageTap>>,
    channels: ChannelIndex,
    /// The pairs that can be linked (over every graph of the run), and which are lost now.
    pairs: Vec<(usize, usize)>,
    lost: Vec<bool>,
    /// The run's scenario: when its obstacle holds which agent.
    scenario: Scenario,
    /// The agents some obstacle holds during the run (0-based, sorted).
    obstacle_agents: Vec<usize>,
}

/// `run.mcap` being written, and its channels' ids in [`run_channels`]' order.
struct McapFile {
    writer: mcap::Writer<BufWriter<File>>,
    channel_ids: Vec<u16>,
    sequence: u32,
}

impl McapFile {
    fn create(path: &Path, channels: &[ChannelSpec]) -> Result<Self, McapError> {
        let error = |e: &dyn std::fmt::Display| McapError {
            path: path.to_path_buf(),
            message: e.to_string(),
        };
        let file = File::create(path).map_err(|e| error(&e))?;
        let mut writer = mcap::Writer::new(BufWriter::new(file)).map_err(|e| error(&e))?;
        let none = BTreeMap::new();
        let mut schema_ids = BTreeMap::new();
        let mut channel_ids = Vec::with_capacity(channels.len());
        for channel in channels {
            let schema_id = match schema_ids.get(channel.schema_name) {
                Some(&id) => id,
                None => {
                    let id = writer
                        .add_schema(channel.schema_name, "jsonschema", channel.schema.as_bytes())
                        .map_err(|e| error(&e))?;
                    schema_ids.insert(channel.schema_name, id);
                    id
                }
            };
            channel_ids.push(
                writer
                    .add_channel(schema_id, &channel.topic, "json", &none)
                    .map_err(|e| error(&e))?,
            );
        }
        Ok(Self {
            writer,
            channel_ids,
            sequence: 0,
        })
    }

    fn write(&mut self, channel: usize, time_ns: u64, data: &[u8]) -> Result<(), mcap::McapError> {
        let header = mcap::records::MessageHeader {
            channel_id: self.channel_ids[channel],
            sequence: self.sequence,
            log_time: time_ns,
            publish_time: time_ns,
        };
        self.sequence = self.sequence.wrapping_add(1);
        self.writer.write_to_known_channel(&header, data)
    }
}

/// The rotation of eq. 1-3's Z-Y-X Euler angles (yaw psi, then pitch theta, then roll phi) as
/// a unit quaternion [x, y, z, w].
pub fn quaternion_from_euler(roll_rad: f64, pitch_rad: f64, yaw_rad: f64) -> [f64; 4] {
    let (sr, cr) = (roll_rad / 2.0).sin_cos();
    let (sp, cp) = (pitch_rad / 2.0).sin_cos();
    let (sy, cy) = (yaw_rad / 2.0).sin_cos();
    [
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ]
}

/// Foxglove's `time`: seconds and nanoseconds.
fn foxglove_time(t_s: f64) -> Value {
    let ns = (t_s.max(0.0) * 1e9).round() as u64;
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

/// A `foxglove.SceneEntity` with every list its schema requires, empty but for what is given.
fn scene_entity(t_s: f64, frame_id: &str, id: &str, mut parts: Value) -> Value {
    let mut entity = json!({
        "timestamp": foxglove_time(t_s),
        "frame_id": frame_id,
        "id": id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": true,
        "metadata": [],
        "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [],
        "triangles": [], "texts": [], "models": [],
    });
    if let (Some(entity), Some(parts)) = (entity.as_object_mut(), parts.as_object_mut()) {
        entity.append(parts);
    }
    entity
}

fn point([x, y, z]: [f64; 3]) -> Value {
    json!({"x": x, "y": y, "z": z})
}

/// A pose at `position`, not turned.
fn pose_at(position: [f64; 3]) -> Value {
    json!({"position": point(position), "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}})
}

/// Agent `agent` (0-based) in its own frame: a body the size of a quadrotor and its number.
fn agent_entity(t_s: f64, agent: usize) -> Value {
    let id = agent_frame(agent + 1);
    let [r, g, b] = AGENT_COLOURS[agent % AGENT_COLOURS.len()];
    scene_entity(
        t_s,
        &id,
        &id,
        json!({
            "metadata": [{"key": "agent", "value": (agent + 1).to_string()}],
            // A quadrotor's size: 0.45 m across, 0.1 m tall.
            "cubes": [{"pose": pose_at([0.0; 3]), "size": {"x": 0.45, "y": 0.45, "z": 0.1}, "color": {"r": r, "g": g, "b": b, "a": 1.0}}],
            "texts": [{
                "pose": pose_at([0.0, 0.0, 0.35]),
                "billboard": true, "font_size": 14.0, "scale_invariant": true,
                "color": {"r": 0.1, "g": 0.1, "b": 0.1, "a": 1.0},
                "text": (agent + 1).to_string(),
            }],
        }),
    )
}

/// The reference r(t) where it is (its x, y and z channels), a red ball labelled `r(t)`.
fn reference_entity(t_s: f64, reference: [f64; CHANNELS]) -> Value {
    let [x, y, z] = [channel_index::X, channel_index::Y, channel_index::Z].map(|c| reference[c]);
    scene_entity(
        t_s,
        WORLD_FRAME,
        "reference",
        json!({
            "spheres": [{"pose": pose_at([x, y, z]), "size": {"x": 0.3, "y": 0.3, "z": 0.3}, "color": {"r": 0.84, "g": 0.15, "b": 0.16, "a": 0.6}}],
            "texts": [{
                "pose": pose_at([x, y, z + 0.35]),
                "billboard": true, "font_size": 14.0, "scale_invariant": true,
                "color": {"r": 0.84, "g": 0.15, "b": 0.16, "a": 1.0}, "text": "r(t)",
            }],
        }),
    )
}

impl RunMessages {
    /// The messages of a run of `scenario`. `mcap`: write `run.mcap` into `dir`; `tap`: hand
    /// every message to it too.
    pub fn create(
        dir: &Path,
        scenario: &Scenario,
        mcap: bool,
        mut tap: Option<Box<dyn MessageTap>>,
    ) -> Result<Self, McapError> {
        let path = dir.join(MCAP_FILE);
        let agent_count = scenario.agent_count();
        let pairs = scenario.graphs.union().link_pairs();
        let mut obstacle_agents: Vec<usize> = scenario.blocks.iter().map(|b| b.agent).collect();
        obstacle_agents.sort_unstable();
        obstacle_agents.dedup();
        let channels = run_channels(agent_count);
        let file = if mcap {
            Some(McapFile::create(&path, &channels)?)
        } else {
            None
        };
        if let Some(tap) = &mut tap {
            tap.start(&channels);
        }
        Ok(Self {
            path,
            file,
            tap,
            channels: ChannelIndex::new(agent_count),
            lost: vec![false; pairs.len()],
            pairs,
            scenario: scenario.clone(),
            obstacle_agents,
        })
    }

    fn write(&mut self, channel: usize, t_s: f64, value: &Value) -> Result<(), McapError> {
        let time_ns = (t_s.max(0.0) * 1e9).round() as u64;
        let data = serde_json::to_vec(value).map_err(|e| McapError {
            path: self.path.clone(),
            message: e.to_string(),
        })?;
        if let Some(tap) = &mut self.tap {
            tap.message(channel, time_ns, &data);
        }
        let Some(file) = &mut self.file else {
            return Ok(());
        };
        file.write(channel, time_ns, &data).map_err(|e| McapError {
            path: self.path.clone(),
            message: e.to_string(),
        })
    }

    /// One record tick: each agent's state, and the reference.
    pub fn record(
        &mut self,
        t_s: f64,
        rows: &[RecordRow],
        reference: [f64; CHANNELS],
    ) -> Result<(), McapError> {
        for row in rows {
            if !self.channels.states.contains(&row.agent) {
                continue;
            }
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
            self.write(self.channels.states.start + row.agent, t_s, &value)?;
        }
        let value = json!({
            "t_s": t_s,
            "z_m": reference[0],
            "roll_rad": reference[1],
            "pitch_rad": reference[2],
            "yaw_rad": reference[3],
            "x_m": reference[4],
            "y_m": reference[5],
        });
        self.write(self.channels.reference, t_s, &value)?;
        self.scene_tick(t_s, rows, reference)
    }

    /// The fleet at one record tick in Foxglove's schemas: each agent's frame (`/tf`), and a
    /// body and label per agent, the reference r(t) as a red ball, a grey slab over each agent
    /// while the obstacle holds it, and the links between agents, green while up and red while
    /// lost (`/scene`).
    fn scene_tick(
        &mut self,
        t_s: f64,
        rows: &[RecordRow],
        reference: [f64; CHANNELS],
    ) -> Result<(), McapError> {
        let mut position = vec![None; self.channels.states.len()];
        let transforms: Vec<Value> = rows
            .iter()
            .map(|row| {
                let s = &row.state.plant.values;
                if let Some(slot) = position.get_mut(row.agent) {
                    *slot = Some([s[0], s[1], s[2]]);
                }
                let [x, y, z, w] = quaternion_from_euler(s[6], s[7], s[8]);
                json!({
                    "timestamp": foxglove_time(t_s),
                    "parent_frame_id": WORLD_FRAME,
                    "child_frame_id": agent_frame(row.agent + 1),
                    "translation": {"x": s[0], "y": s[1], "z": s[2]},
                    "rotation": {"x": x, "y": y, "z": z, "w": w},
                })
            })
            .collect();
        self.write(self.channels.tf, t_s, &json!({ "transforms": transforms }))?;

        let mut entities: Vec<Value> = rows
            .iter()
            .map(|row| agent_entity(t_s, row.agent))
            .collect();
        entities.push(reference_entity(t_s, reference));
        entities.extend(self.obstacle_entities(t_s, &position));
        entities.push(self.links_entity(t_s, &position));
        self.write(
            self.channels.scene,
            t_s,
            &json!({"deletions": [], "entities": entities}),
        )
    }

    /// An entity per agent the obstacle ever holds, every tick, with a slab over the agent
    /// only while it holds it: Foxglove keeps an entity until one of the same id replaces it.
    fn obstacle_entities(&self, t_s: f64, position: &[Option<[f64; 3]>]) -> Vec<Value> {
        self.obstacle_agents
            .iter()
            .map(|&agent| {
                let held = self.scenario.is_held_by_obstacle(agent, t_s);
                let slab = match position.get(agent).copied().flatten() {
                    Some([x, y, z]) if held => vec![json!({
                        "pose": pose_at([x, y, z + 0.3]),
                        "size": {"x": 1.2, "y": 1.2, "z": 0.08},
                        "color": {"r": 0.45, "g": 0.45, "b": 0.45, "a": 0.7},
                    })],
                    _ => Vec::new(),
                };
                scene_entity(
                    t_s,
                    WORLD_FRAME,
                    &format!("obstacle_{}", agent + 1),
                    json!({
                        "metadata": [{"key": "holds agent", "value": (agent + 1).to_string()}],
                        "cubes": slab,
                    }),
                )
            })
            .collect()
    }

    /// The links between agents at their positions: a green line list of those up, a red one
    /// of those lost.
    fn links_entity(&self, t_s: f64, position: &[Option<[f64; 3]>]) -> Value {
        let segments = |lost: bool| -> Vec<Value> {
            self.pairs
                .iter()
                .zip(&self.lost)
                .filter(|(_, &l)| l == lost)
                .filter_map(|(&(a, b), _)| {
                    Some([position.get(a).copied()??, position.get(b).copied()??])
                })
                .flat_map(|[a, b]| [point(a), point(b)])
                .collect()
        };
        let line = |points: Vec<Value>, [r, g, b]: [f64; 3]| {
            json!({
                "type": 2, // LINE_LIST: one segment per pair of points
                "pose": pose_at([0.0; 3]), "thickness": 3.0, "scale_invariant": true,
                "points": points, "color": {"r": r, "g": g, "b": b, "a": 1.0},
                "colors": [], "indices": [],
            })
        };
        let lines = vec![
            line(segments(false), [0.1, 0.7, 0.2]),
            line(segments(true), [0.9, 0.1, 0.1]),
        ];
        scene_entity(t_s, WORLD_FRAME, "links", json!({ "lines": lines }))
    }

    pub fn link(&mut self, t_s: f64, event: &LinkEvent) -> Result<(), McapError> {
        let value = json!({
            "t_s": t_s,
            "agent_a": event.agent_a + 1,
            "agent_b": event.agent_b + 1,
            "event": event.event_key(),
            "cause": event.cause.key(),
        });
        let pair = (event.agent_a, event.agent_b);
        if let Some(index) = self.pairs.iter().position(|&p| p == pair) {
            self.lost[index] = event.lost;
        }
        self.write(self.channels.links, t_s, &value)
    }

    /// One agent's timing over one interval of its loop (its interval log), at simulated
    /// time `t_s` (the interval's end): a plottable series per agent.
    pub fn interval(&mut self, t_s: f64, interval: &TimingInterval) -> Result<(), McapError> {
        let value = serde_json::to_value(interval).map_err(|e| McapError {
            path: self.path.clone(),
            message: e.to_string(),
        })?;
        self.write(self.channels.intervals, t_s, &value)
    }

    /// The timing report (if any), the file's summary section, and what the live view (if
    /// any) delivered.
    pub fn finish(
        mut self,
        end_t_s: f64,
        timing: Option<&TimingReport>,
    ) -> Result<Option<LiveSummary>, McapError> {
        if let Some(timing) = timing {
            self.write(self.channels.timing, end_t_s, &json!(timing))?;
        }
        let live = self.tap.take().map(|tap| tap.finish());
        if let Some(mut file) = self.file {
            file.writer.finish().map_err(|e| McapError {
                path: self.path.clone(),
                message: e.to_string(),
            })?;
        }
        Ok(live)
    }
}

#[cfg(test)]
mod tests {
    use super::{quaternion_from_euler, LINK_SCHEMA};

    #[test]
    fn the_link_schema_names_every_cause() {
        let schema: serde_json::Value = serde_json::from_str(LINK_SCHEMA).expect("JSON");
        let named = &schema["properties"]["cause"]["enum"];
        let causes: Vec<&str> = comm_range::LinkCause::ALL.iter().map(|c| c.key()).collect();
        let mut listed: Vec<&str> = named
            .as_array()
            .expect("an enum")
            .iter()
            .filter_map(|v| v.as_str())
            .collect();
        listed.sort_unstable();
        let mut expected = causes.clone();
        expected.sort_unstable();
        assert_eq!(listed, expected);
    }

    #[test]
    fn euler_angles_become_the_quaternions_foxglove_expects() {
        let close = |a: [f64; 4], b: [f64; 4]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-12);
        let half = std::f64::consts::FRAC_1_SQRT_2;
        assert!(close(
            quaternion_from_euler(0.0, 0.0, 0.0),
            [0.0, 0.0, 0.0, 1.0]
        ));
        // Foxglove's own example: 90 degrees about z is (0, 0, 0.707, 0.707).
        let yaw = quaternion_from_euler(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        assert!(close(yaw, [0.0, 0.0, half, half]), "{yaw:?}");
        let roll = quaternion_from_euler(std::f64::consts::FRAC_PI_2, 0.0, 0.0);
        assert!(close(roll, [half, 0.0, 0.0, half]), "{roll:?}");
        let any = quaternion_from_euler(0.3, -0.2, 1.1);
        let norm: f64 = any.iter().map(|v| v * v).sum();
        assert!((norm - 1.0).abs() < 1e-12);
    }
}
