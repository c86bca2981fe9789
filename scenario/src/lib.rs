//! Scenario files: the one source of a run's settings. A TOML file is parsed strictly (unknown
//! keys are errors), checked, and resolved into a [`Scenario`] with designed gains.
//!
//! Every error names the file, and where it can the line and the key.

use std::path::{Path, PathBuf};

use nalgebra::{Complex, RowDVector, RowVector2};
use serde::Deserialize;

use std::sync::{Arc, OnceLock};

use control::channel::ConsensusGains;
use control::design::{self, ChannelModel, DesignReport};
use control::law::{Li2013Law, PaperLaw, TrackingLaw, PAPER_LAW};
use control::plant::{PlantState, VehicleParams};
use control::reference::{References, Signal};

mod check;
mod file;
mod formation;
pub mod hosts;
pub mod laws;
mod network;
mod soak;
pub use check::ScenarioError;
use check::{syntax_error, Checker, Seg};
use control::topology::{Preset, Topology, TopologySchedule, LEADER};
use control::vehicle::{channel_index, consensus_law, AgentConfig, CHANNELS};
use file::{RawGains, RawPreset, RawSignal};
pub use formation::{Formation, MIN_COMFORTABLE_BANDWIDTH_RATIO};
pub use laws::Li2013Design;
use laws::{LawChoice, LawParams, RawLaw};
pub use network::NetworkSettings;
pub use soak::{SoakThreshold, ThresholdValues};

/// Why [`Scenario::with_poles`] cannot fly the poles asked for.
#[derive(Debug, thiserror::Error)]
pub enum PolesError {
    #[error(transparent)]
    Placement(#[from] design::DesignError),
    #[error("{0}")]
    Refused(Box<design::RefusedDesign>),
}

/// Two agents closer than this at the start are taken to be at the same point.
const SAME_POINT_M: f64 = 1e-3;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScenario {
    name: Option<String>,
    #[serde(default)]
    description: String,
    duration_s: f64,
    #[serde(default = "default_loop_rate_hz")]
    loop_rate_hz: f64,
    #[serde(default = "default_record_rate_hz")]
    record_rate_hz: f64,
    comm_range_m: Option<f64>,
    ground_z_m: Option<f64>,
    /// Replaced by `[law] kind`; kept to say so.
    controller: Option<toml::Value>,
    #[serde(default)]
    vehicle: RawVehicle,
    topology: RawTopology,
    gains: RawGains,
    /// Replaced by `[law] kind = "li2013"`; kept to say so.
    li2013: Option<toml::Value>,
    law: Option<RawLaw>,
    #[serde(default)]
    reference: RawReferences,
    agents: Vec<RawAgent>,
    #[serde(default)]
    events: Vec<RawEvent>,
    #[serde(default)]
    soak: RawSoak,
    #[serde(default)]
    network: network::RawNetwork,
    failover: Option<RawFailover>,
    signals_after: Option<RawSignalsAfter>,
    formation: Option<formation::RawFormation>,
    min_separation_m: Option<f64>,
}

/// `[soak]`: how `coordinator soak` runs this scenario and judges it. Flags override.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSoak {
    reference: Option<SignalsAfter>,
    interval_s: Option<f64>,
    max_lateness_p99_us: Option<f64>,
    max_overrun_rate: Option<f64>,
    max_rss_growth_kib: Option<f64>,
    max_lateness_vs_probe: Option<f64>,
    max_overrun_vs_probe: Option<f64>,
    restart: Option<RestartKind>,
    max_restarts: Option<u32>,
    restart_backoff_s: Option<f64>,
}

/// `[failover]`: who takes over when the leader falls silent in a realtime fleet.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFailover {
    successor: i64,
    #[serde(default = "default_silence_ms")]
    silence_ms: f64,
}

fn default_silence_ms() -> f64 {
    500.0
}

/// A change of leader decided by the fleet itself: when `successor` has heard nothing from
/// the leader for `silence_ticks`, it takes the reference over (a realtime fleet; the leader's
/// process killed, say).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Failover {
    /// Agent index (0-based).
    pub successor: usize,
    /// Simulated ticks of silence (wall time divides by the time scale).
    pub silence_ticks: u64,
}

/// `[signals_after]`: what the reference and the events do past `after_s` (written by
/// `coordinator soak` into the scenario it derives for a run longer than the original).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSignalsAfter {
    after_s: f64,
    mode: SignalsAfter,
}

/// What the reference and the events do past the scenario's own duration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SignalsAfter {
    /// Start over: time is taken modulo the original duration.
    Repeat,
    /// Stay as they are at the end of the original duration.
    Hold,
}

/// Whether a failed agent process is started again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartKind {
    Never,
    OnFailure,
}

/// The `[soak]` table, checked; every field optional (the coordinator has defaults).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SoakSettings {
    pub reference: Option<SignalsAfter>,
    pub interval_s: Option<f64>,
    /// `max_lateness_p99_us`, `max_overrun_rate`, ...: one key per [`SoakThreshold`].
    pub thresholds: ThresholdValues,
    pub restart: Option<RestartKind>,
    pub max_restarts: Option<u32>,
    pub restart_backoff_s: Option<f64>,
}

impl RawSoak {
    /// The value the file gives `threshold` (its key is `threshold.key()`), if any.
    fn threshold(&self, threshold: SoakThreshold) -> Option<f64> {
        match threshold {
            SoakThreshold::LatenessP99Us => self.max_lateness_p99_us,
            SoakThreshold::OverrunRate => self.max_overrun_rate,
            SoakThreshold::RssGrowthKib => self.max_rss_growth_kib,
            SoakThreshold::LatenessVsProbe => self.max_lateness_vs_probe,
            SoakThreshold::OverrunVsProbe => self.max_overrun_vs_probe,
        }
    }
}

fn default_loop_rate_hz() -> f64 {
    1000.0
}
fn default_record_rate_hz() -> f64 {
    10.0
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawVehicle {
    #[serde(default = "paper_mass")]
    mass_kg: f64,
    #[serde(default = "paper_inertia")]
    inertia_kg_m2: [f64; 3],
    #[serde(default = "paper_gravity")]
    gravity_m_s2: f64,
    #[serde(default = "paper_min_tilt_cos")]
    min_tilt_cos: f64,
}

fn paper_mass() -> f64 {
    VehicleParams::default().mass_kg
}
fn paper_inertia() -> [f64; 3] {
    VehicleParams::default().inertia_kg_m2
}
fn paper_gravity() -> f64 {
    VehicleParams::default().gravity_m_s2
}
fn paper_min_tilt_cos() -> f64 {
    VehicleParams::default().min_tilt_cos
}

impl Default for RawVehicle {
    fn default() -> Self {
        Self {
            mass_kg: paper_mass(),
            inertia_kg_m2: paper_inertia(),
            gravity_m_s2: paper_gravity(),
            min_tilt_cos: paper_min_tilt_cos(),
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTopology {
    preset: Option<RawPreset>,
    /// (i, j) pairs: agent i hears agent j.
    edges: Option<Vec<[i64; 2]>>,
    cooperative_leader: Option<bool>,
    /// `[[topology.switch]]`: graphs that replace the graph at given times.
    #[serde(default)]
    switch: Vec<RawSwitch>,
}

/// `[[topology.switch]]`: from `at_s` on, this graph.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSwitch {
    at_s: f64,
    preset: Option<RawPreset>,
    edges: Option<Vec<[i64; 2]>>,
    cooperative_leader: Option<bool>,
    /// The agent the reference reaches from `at_s` (a change of leader); default: unchanged.
    leader: Option<i64>,
    /// Agents that leave the fleet at `at_s`: their links are gone and they stay where they are.
    #[serde(default)]
    leave: Vec<i64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawReferences {
    #[serde(default)]
    z: Vec<RawSignal>,
    #[serde(default)]
    phi: Vec<RawSignal>,
    #[serde(default)]
    theta: Vec<RawSignal>,
    #[serde(default)]
    psi: Vec<RawSignal>,
    #[serde(default)]
    x: Vec<RawSignal>,
    #[serde(default)]
    y: Vec<RawSignal>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAgent {
    id: i64,
    #[serde(default)]
    position_m: [f64; 3],
    #[serde(default)]
    velocity_m_s: [f64; 3],
    #[serde(default)]
    attitude_rad: [f64; 3],
    #[serde(default)]
    attitude_rate_rad_s: [f64; 3],
    /// Where in the formation this agent flies: [dx, dy, dz] from r(t) (`[formation]`).
    formation_offset_m: Option<[f64; 3]>,
}

#[derive(Debug, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
enum RawEvent {
    /// The paper's virtual obstacle: the agent's rates and accelerations are held at zero.
    Block {
        agent: i64,
        start_s: f64,
        end_s: f64,
    },
}

/// An agent held by a virtual obstacle over [start_s, end_s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlockEvent {
    /// Agent index (0-based).
    pub agent: usize,
    pub start_s: f64,
    pub end_s: f64,
}

/// Proposition 1 (eq. 24-27) and the sampled loop's check for the consensus gains, on the run's
/// first graph and on each graph it switches to.
#[derive(Debug, Clone)]
pub struct Certificate {
    /// On the first graph (`topology`).
    pub design: DesignReport,
    /// On each switched-to graph, with its start time.
    pub switch_designs: Vec<(f64, DesignReport)>,
}

impl Certificate {
    /// The reports of `gains` on `topology` and on each graph `graphs` switches to, passing
    /// or not.
    fn survey(
        topology: &Topology,
        graphs: &TopologySchedule,
        gains: &ConsensusGains<2>,
        dt_s: f64,
    ) -> Certificate {
        let model = ChannelModel::double_integrator();
        let k = RowDVector::from_row_slice(&[gains.k[0], gains.k[1]]);
        let report = |graph| design::survey(&design::Spectrum::of(graph), &model, &k, gains.f);
        Certificate {
            design: report(topology),
            switch_designs: graphs.phases()[1..]
                .iter()
                .map(|(start_tick, graph)| (*start_tick as f64 * dt_s, report(graph)))
                .collect(),
        }
    }
}

/// A checked scenario, ready to run.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub source: PathBuf,
    pub name: String,
    pub description: String,
    pub duration_s: f64,
    pub loop_rate_hz: f64,
    pub record_rate_hz: f64,
    /// Links between agents further apart than this are lost; `None`: unlimited range.
    pub comm_range_m: Option<f64>,
    /// The ground plane: no vehicle sinks below this altitude (`None`: no ground).
    pub ground_z_m: Option<f64>,
    /// What the file asks for that is allowed but probably not meant (agents that start out of
    /// range of every neighbour, two at one point), each as `file:line: \`key\`: message`.
    pub warnings: Vec<String>,
    /// The law the fleet flies (`[law]`).
    pub law: LawChoice,
    pub vehicle: VehicleParams,
    /// The graph the run starts with (the one the gains are designed on).
    pub topology: Topology,
    /// The graph at every tick: `topology`, then each `[[topology.switch]]`; its union is who
    /// may ever hear whom.
    pub graphs: TopologySchedule,
    /// The paper's gains (`[gains]`, eq. 24-28): its law's, and the leader's under Li et al.
    /// 2013.
    pub gains: ConsensusGains<2>,
    pub references: References,
    pub initial_states: Vec<PlantState>,
    pub blocks: Vec<BlockEvent>,
    /// Proposition 1 for the consensus gains on every graph ([`Scenario::certificate`]): made
    /// and checked by [`Scenario::load`], made when first asked after
    /// [`Scenario::load_trusting_design`].
    certificate: OnceLock<Certificate>,
    /// The desired poles the gains were placed from, if any.
    pub design_poles: Option<Vec<Complex<f64>>>,
    pub soak: SoakSettings,
    /// Delays and losses between agents; ideal unless the file has a `[network]` table.
    pub network: NetworkSettings,
    /// Who takes over from a silent leader (`[failover]`).
    pub failover: Option<Failover>,
    /// Past this time, the reference and the events repeat or hold.
    pub signals_after: Option<(f64, SignalsAfter)>,
    /// Formation flight (`[formation]`): x and y tracked through the attitude, offsets.
    pub formation: Option<Formation>,
    /// Agents closer than this are a breach, counted in the summary (`None`: not checked).
    pub min_separation_m: Option<f64>,
}

impl Scenario {
    /// Read, parse, check and resolve a scenario file.
    pub fn load(path: &Path) -> Result<Scenario, ScenarioError> {
        Self::read_and_parse(path, false)
    }

    /// As [`Scenario::load`], without certifying the consensus gains (Proposition 1, the
    /// sampled loop): for an agent, which flies the file its coordinator loaded and certified.
    /// H's eigendecomposition on every graph was most of an agent's start-up at 256 agents.
    /// [`Scenario::certificate`] still makes the reports when asked.
    pub fn load_trusting_design(path: &Path) -> Result<Scenario, ScenarioError> {
        Self::read_and_parse(path, true)
    }

    fn read_and_parse(path: &Path, trust_design: bool) -> Result<Scenario, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(path, &text, trust_design)
    }

    /// Parse scenario text; `path` is used in messages and for the default name.
    pub fn from_toml(path: &Path, text: &str) -> Result<Scenario, ScenarioError> {
        Self::parse(path, text, false)
    }

    fn parse(path: &Path, text: &str, trust_design: bool) -> Result<Scenario, ScenarioError> {
        let raw: RawScenario = toml::from_str(text).map_err(|e| syntax_error(path, text, &e))?;
        let checker = Checker {
            path,
            text,
            trust_design,
        };
        checker.resolve(raw)
    }

    /// Proposition 1 for the consensus gains on every graph of the run.
    pub fn certificate(&self) -> &Certificate {
        self.certificate.get_or_init(|| {
            Certificate::survey(&self.topology, &self.graphs, &self.gains, self.dt_s())
        })
    }

    /// The same scenario with its consensus gains placed from `poles` (eq. 28) at min
    /// Re(lambda(H)); G follows K_1 as in the paper.
    pub fn with_poles(&self, poles: &[Complex<f64>]) -> Result<Scenario, PolesError> {
        let model = ChannelModel::double_integrator();
        let before = self.certificate();
        let spectrum = before.design.spectrum();
        let (k, f) = design::place_poles(&model, spectrum.min_re_eigenvalue, poles)?;
        let design = design::certify(&self.topology, &spectrum, &model, &k, f, self.dt_s())
            .map_err(PolesError::Refused)?;
        let mut switch_designs = Vec::with_capacity(before.switch_designs.len());
        for ((at_s, before), (_, graph)) in
            before.switch_designs.iter().zip(&self.graphs.phases()[1..])
        {
            let report = design::certify(graph, &before.spectrum(), &model, &k, f, self.dt_s())
                .map_err(PolesError::Refused)?;
            switch_designs.push((*at_s, report));
        }
        let mut scenario = self.clone();
        scenario.gains = ConsensusGains {
            k: RowVector2::new(k[0], k[1]),
            f,
            g: k[0],
        };
        scenario.certificate = OnceLock::from(Certificate {
            design,
            switch_designs,
        });
        scenario.design_poles = Some(poles.to_vec());
        Ok(scenario)
    }

    pub fn agent_count(&self) -> usize {
        self.initial_states.len()
    }

    pub fn dt_s(&self) -> f64 {
        1.0 / self.loop_rate_hz
    }

    /// Number of control ticks in the run.
    pub fn tick_count(&self) -> u64 {
        (self.duration_s * self.loop_rate_hz).round() as u64
    }

    /// Ticks between two records.
    pub fn record_every_ticks(&self) -> u64 {
        (self.loop_rate_hz / self.record_rate_hz).round() as u64
    }

    /// Time of tick `tick`, computed from the tick count so that it never drifts.
    pub fn tick_time_s(&self, tick: u64) -> f64 {
        tick as f64 / self.loop_rate_hz
    }

    /// The time the reference and the events are read at, at run time `t_s`: past
    /// `[signals_after] after_s` they repeat or hold.
    pub fn signal_time_s(&self, t_s: f64) -> f64 {
        match self.signals_after {
            Some((after_s, SignalsAfter::Repeat)) if t_s >= after_s => t_s % after_s,
            Some((after_s, SignalsAfter::Hold)) => t_s.min(after_s),
            _ => t_s,
        }
    }

    /// r(t) per channel at run time `t_s`.
    pub fn reference_at(&self, t_s: f64) -> [f64; CHANNELS] {
        self.references.sample(self.signal_time_s(t_s))
    }

    /// The reference the leader uses at `tick`: r(t) as it arrives over the network (late by
    /// `[network] reference_delay_ms`, r(0) before it first arrives).
    pub fn reference_for_tick(&self, tick: u64) -> [f64; CHANNELS] {
        let sent = tick.saturating_sub(u64::from(self.network.model.reference_delay_ticks));
        self.reference_at(self.tick_time_s(sent))
    }

    /// Whether agent `agent` is held by an obstacle at run time `t_s`, or has left the fleet
    /// (it stays where it is).
    pub fn is_blocked(&self, agent: usize, t_s: f64) -> bool {
        let tick = (t_s * self.loop_rate_hz).round() as u64;
        self.graphs.at(tick).left().contains(&agent) || self.is_held_by_obstacle(agent, t_s)
    }

    /// Whether a `[[events]]` block (the paper's virtual obstacle) holds agent `agent` at run
    /// time `t_s`.
    pub fn is_held_by_obstacle(&self, agent: usize, t_s: f64) -> bool {
        let t_s = self.signal_time_s(t_s);
        self.blocks
            .iter()
            .any(|b| b.agent == agent && t_s >= b.start_s && t_s < b.end_s)
    }

    /// The agents whose states agent `agent` subscribes to (0-based, sorted): those it hears
    /// in any graph of the run and, for the leader a `[failover]` successor may replace, that
    /// successor (it steps down once the successor's states say it leads).
    pub fn listened_agents(&self, agent: usize) -> Vec<usize> {
        let mut listened = self.graphs.union().hears(agent).to_vec();
        if let Some(failover) = self.failover {
            if self.graphs.leader_at(0) == agent && !listened.contains(&failover.successor) {
                listened.push(failover.successor);
                listened.sort_unstable();
            }
        }
        listened
    }

    /// Whether agent `agent` (0-based) reads the reference: a leader of some graph of the run,
    /// or the `[failover]` successor that may take the lead.
    pub fn hears_reference(&self, agent: usize) -> bool {
        self.graphs.ever_leads(agent) || self.failover.is_some_and(|f| f.successor == agent)
    }

    /// The fixed configuration of agent `agent` (0-based).
    pub fn agent_config(&self, agent: usize) -> AgentConfig {
        let is_leader = agent == LEADER;
        let mut config = AgentConfig::consensus(self.vehicle, self.gains, self.dt_s());
        config.ground_z_m = self.ground_z_m;
        config.law = match &self.law {
            LawChoice::Li2013(li) if !is_leader => Arc::new(Li2013Law {
                channels: [li.gains; CHANNELS],
            }),
            LawChoice::Registered(law) => law.clone(),
            LawChoice::Paper | LawChoice::Li2013(_) => Arc::new(self.paper_law()),
        };
        if let Some(formation) = &self.formation {
            config.position = Some(formation.position_loop);
        }
        config
    }

    /// The paper's law (eq. 20-21) with `[gains]`, and formation flight's gains on x and y.
    pub fn paper_law(&self) -> PaperLaw {
        let mut law = PaperLaw::uniform(consensus_law(self.gains));
        if let Some(formation) = &self.formation {
            for c in [channel_index::X, channel_index::Y] {
                law.channels[c] = consensus_law(formation.gains);
            }
        }
        law
    }

    /// The law agent `agent` (0-based) flies.
    pub fn law_of(&self, agent: usize) -> Arc<dyn TrackingLaw> {
        self.agent_config(agent).law
    }

    /// Agent `agent`'s formation offset [dx, dy, dz] at `tick` (zero without `[formation]`).
    pub fn formation_offset(&self, agent: usize, tick: u64) -> [f64; 3] {
        self.formation
            .as_ref()
            .map_or([0.0; 3], |f| f.schedule.offset_at(agent, tick))
    }
}

/// What [`Checker::consensus_plan`] found: the gains, Proposition 1 on every graph, and the
/// graphs.
struct ConsensusPlan {
    gains: ConsensusGains<2>,
    /// `None` when the design is trusted.
    certificate: Option<Certificate>,
    /// The poles the gains were placed from, if any.
    design_poles: Option<Vec<Complex<f64>>>,
    /// H and its eigenvalues on the first graph, when they were needed (a certificate, gains
    /// placed from poles).
    spectrum: Option<design::Spectrum>,
    graphs: TopologySchedule,
}

/// H and its eigenvalues on the first graph and on each graph `graphs` switches to: from the
/// certificate when there is one, else decomposed here (`first`: the first graph's, if
/// already decomposed).
fn phase_spectra(
    certificate: Option<&Certificate>,
    first: Option<&design::Spectrum>,
    graphs: &TopologySchedule,
) -> (design::Spectrum, Vec<design::Spectrum>) {
    if let Some(certificate) = certificate {
        let switches = certificate
            .switch_designs
            .iter()
            .map(|(_, report)| report.spectrum())
            .collect();
        return (certificate.design.spectrum(), switches);
    }
    let phases = graphs.phases();
    let switches = phases[1..]
        .iter()
        .map(|(_, graph)| design::Spectrum::of(graph))
        .collect();
    let first = first
        .cloned()
        .unwrap_or_else(|| design::Spectrum::of(&phases[0].1));
    (first, switches)
}

/// Why a key of the consensus controller is refused with the Li (2013) one.
const IS_CONSENSUS_ONLY: &str = "is built for the consensus controller only";

/// A graph's keys as read: `preset`, `edges`, `cooperative_leader`.
type GraphKeys<'a> = (
    &'a Option<RawPreset>,
    &'a Option<Vec<[i64; 2]>>,
    Option<bool>,
);

impl Checker<'_> {
    fn resolve(&self, raw: RawScenario) -> Result<Scenario, ScenarioError> {
        use Seg::Key;
        let (duration_s, loop_rate_hz, record_rate_hz) = self.rates(&raw)?;
        let comm_range_m = raw
            .comm_range_m
            .map(|r| self.positive(&[Key("comm_range_m")], r))
            .transpose()?;
        let vehicle = self.vehicle(&raw.vehicle)?;
        let initial_states = self.agents(&raw.agents)?;
        let agent_count = initial_states.len();
        let topology = self.first_topology(&raw.topology, agent_count)?;
        let ground_z_m = raw
            .ground_z_m
            .map(|z| self.finite(&[Key("ground_z_m")], [z]).map(|[z]| z))
            .transpose()?;
        let mut warnings =
            self.start_checks(&raw, &initial_states, &topology, comm_range_m, ground_z_m)?;

        self.link_capacity(&topology)?;
        let ConsensusPlan {
            gains,
            certificate,
            design_poles,
            spectrum,
            graphs,
        } = self.consensus_plan(&raw, &topology, duration_s, loop_rate_hz)?;
        self.replaced_keys(&raw)?;
        let law = self.law(
            raw.law.as_ref(),
            &LawParams {
                checker: self,
                paper_gains: gains,
                topology: &topology,
                dt_s: 1.0 / loop_rate_hz,
            },
        )?;

        let references = self.references(&raw.reference)?;
        let formation = match &raw.formation {
            None => {
                self.no_formation_keys(&raw.agents, &references)?;
                None
            }
            Some(raw_formation) => {
                self.formation_references(&references)?;
                self.consensus_only(&raw, true, &[Key("formation")], IS_CONSENSUS_ONLY)?;
                let (first, switch_spectra) =
                    phase_spectra(certificate.as_ref(), spectrum.as_ref(), &graphs);
                let context = formation::FormationContext {
                    graphs: &graphs,
                    topology: &topology,
                    spectrum: &first,
                    switch_spectra: &switch_spectra,
                    gains,
                    gains_poles: design_poles.clone(),
                    initial_offsets: self.initial_offsets(&raw.agents, agent_count)?,
                    duration_s,
                    loop_rate_hz,
                    max_tilt_from_vehicle_rad: vehicle.min_tilt_cos.acos(),
                };
                Some(self.formation(raw_formation, context, &mut warnings)?)
            }
        };
        let min_separation_m = raw
            .min_separation_m
            .map(|m| self.positive(&[Key("min_separation_m")], m))
            .transpose()?;
        let blocks = self.blocks(&raw, agent_count, duration_s, &mut warnings)?;
        let soak = self.soak(&raw.soak)?;
        self.link_capacity(graphs.union())?;
        let network = self.network(&raw.network, graphs.union(), loop_rate_hz, duration_s)?;
        let failover = self.failover_of(&raw, &graphs, loop_rate_hz)?;
        Ok(Scenario {
            source: self.path.to_path_buf(),
            name: self.name_of(&raw),
            description: raw.description.clone(),
            duration_s,
            loop_rate_hz,
            record_rate_hz,
            comm_range_m,
            ground_z_m,
            law,
            vehicle,
            gains,
            initial_states,
            blocks,
            warnings,
            certificate: certificate.map_or_else(OnceLock::new, OnceLock::from),
            design_poles,
            soak,
            network,
            topology,
            graphs,
            references,
            failover,
            signals_after: self.signals_after(&raw)?,
            formation,
            min_separation_m,
        })
    }

    /// The consensus controller's gains (`[gains]`, eq. 24-28) and Proposition 1's verdict on
    /// them, on the first graph and on each graph `[topology]` switches to.
    fn consensus_plan(
        &self,
        raw: &RawScenario,
        topology: &Topology,
        duration_s: f64,
        loop_rate_hz: f64,
    ) -> Result<ConsensusPlan, ScenarioError> {
        use Seg::Key;
        let model = ChannelModel::double_integrator();
        // A trusted design needs H's eigenvalues only to place gains from poles (eq. 28).
        let spectrum = (!self.trust_design || raw.gains.poles.is_some())
            .then(|| design::Spectrum::of(topology));
        let min_re = spectrum.as_ref().map_or(f64::NAN, |s| s.min_re_eigenvalue);
        let (k, f, design_poles) = self.gains(&[Key("gains")], &raw.gains, &model, min_re)?;
        let g = match raw.gains.g {
            Some(g) => self.finite(&[Key("gains"), Key("g")], [g])?[0],
            // The paper's choice (section 4): G = K_1, so the leader's steady state is y = r.
            None => k[0],
        };
        let k_row = RowDVector::from_row_slice(&k);
        let design = match &spectrum {
            Some(spectrum) if !self.trust_design => Some(
                design::certify(topology, spectrum, &model, &k_row, f, 1.0 / loop_rate_hz)
                    .map_err(|refused| self.refused(&[Key("gains")], String::new(), refused))?,
            ),
            _ => None,
        };
        let (graphs, switch_designs) = self.switches(
            &raw.topology,
            topology,
            &model,
            &k_row,
            f,
            duration_s,
            loop_rate_hz,
        )?;
        self.consensus_only(
            raw,
            graphs.phases().len() > 1,
            &[Key("topology"), Key("switch")],
            "topology switches are built for the consensus controller only",
        )?;
        Ok(ConsensusPlan {
            gains: ConsensusGains {
                k: RowVector2::new(k[0], k[1]),
                f,
                g,
            },
            certificate: design.map(|design| Certificate {
                design,
                switch_designs,
            }),
            design_poles,
            spectrum,
            graphs,
        })
    }

    /// `graph` links no more pairs than the link mask has bits for: the first graph's checked
    /// before its spectrum is computed, the union of every graph's after the switches.
    fn link_capacity(&self, graph: &Topology) -> Result<(), ScenarioError> {
        let link_count = graph.link_pairs().len();
        if link_count > ipc_types::MAX_LINKS {
            return Err(self.error(
                &[Seg::Key("topology")],
                format!(
                    "the graphs link {link_count} pairs of agents, but the link mask is sized \
                     for at most {}",
                    ipc_types::MAX_LINKS
                ),
            ));
        }
        Ok(())
    }

    /// `[failover]`, for the consensus controller only.
    fn failover_of(
        &self,
        raw: &RawScenario,
        graphs: &TopologySchedule,
        loop_rate_hz: f64,
    ) -> Result<Option<Failover>, ScenarioError> {
        let failover = raw
            .failover
            .as_ref()
            .map(|f| self.failover(f, graphs, loop_rate_hz))
            .transpose()?;
        let key = [Seg::Key("failover")];
        self.consensus_only(raw, failover.is_some(), &key, IS_CONSENSUS_ONLY)?;
        Ok(failover)
    }

    /// `duration_s`, `loop_rate_hz` and `record_rate_hz`, the last a whole divisor of the loop's.
    fn rates(&self, raw: &RawScenario) -> Result<(f64, f64, f64), ScenarioError> {
        use Seg::Key;
        let duration_s = self.positive(&[Key("duration_s")], raw.duration_s)?;
        let loop_rate_hz = self.positive(&[Key("loop_rate_hz")], raw.loop_rate_hz)?;
        let record_rate_hz = self.positive(&[Key("record_rate_hz")], raw.record_rate_hz)?;
        let ratio = loop_rate_hz / record_rate_hz;
        if ratio < 1.0 - 1e-9 || (ratio - ratio.round()).abs() > 1e-9 {
            return Err(self.error(
                &[Key("record_rate_hz")],
                format!("must divide loop_rate_hz ({loop_rate_hz} Hz) a whole number of times"),
            ));
        }
        Ok((duration_s, loop_rate_hz, record_rate_hz))
    }

    /// `[topology]`'s first graph, which must hold a spanning tree rooted at the leader.
    fn first_topology(
        &self,
        raw: &RawTopology,
        agent_count: usize,
    ) -> Result<Topology, ScenarioError> {
        let key = [Seg::Key("topology")];
        let keys = (&raw.preset, &raw.edges, raw.cooperative_leader);
        let topology = self.graph(&key, keys, agent_count, LEADER, &[])?;
        design::check_spanning_tree(&topology).map_err(|e| self.error(&key, e.to_string()))?;
        Ok(topology)
    }

    /// Refuses `key` (when `used`) with a law other than the paper's, which the key is not
    /// built for.
    fn consensus_only(
        &self,
        raw: &RawScenario,
        used: bool,
        key: &[Seg],
        message: &str,
    ) -> Result<(), ScenarioError> {
        let kind = raw.law.as_ref().map_or(PAPER_LAW, |law| law.kind.as_str());
        if used && kind != PAPER_LAW {
            return Err(self.error(key, format!("{message} (this file flies `{kind}`)")));
        }
        Ok(())
    }

    /// The keys `[law]` replaced, refused with what to write instead.
    fn replaced_keys(&self, raw: &RawScenario) -> Result<(), ScenarioError> {
        use Seg::Key;
        if raw.controller.is_some() {
            return Err(self.error(
                &[Key("controller")],
                "is replaced by `[law]`: write `[law]` with `kind = \"consensus\"` (the \
                 default) or `kind = \"li2013\"`",
            ));
        }
        if raw.li2013.is_some() {
            return Err(self.error(
                &[Key("li2013")],
                "is replaced by `[law]` with `kind = \"li2013\"` and the same keys",
            ));
        }
        Ok(())
    }

    /// Each agent's `formation_offset_m` at the start (zero where not given), by id.
    fn initial_offsets(
        &self,
        agents: &[RawAgent],
        agent_count: usize,
    ) -> Result<Vec<[f64; 3]>, ScenarioError> {
        use Seg::{Index, Key};
        let mut initial_offsets = vec![[0.0; 3]; agent_count];
        for (i, agent) in agents.iter().enumerate() {
            if let Some(offset) = agent.formation_offset_m {
                let key = [Key("agents"), Index(i), Key("formation_offset_m")];
                initial_offsets[agent.id as usize - 1] = self.finite(&key, offset)?;
            }
        }
        Ok(initial_offsets)
    }

    /// `[signals_after]`: what a signal does after `after_s`.
    fn signals_after(
        &self,
        raw: &RawScenario,
    ) -> Result<Option<(f64, SignalsAfter)>, ScenarioError> {
        use Seg::Key;
        raw.signals_after
            .as_ref()
            .map(|after| {
                self.positive(&[Key("signals_after"), Key("after_s")], after.after_s)
                    .map(|after_s| (after_s, after.mode))
            })
            .transpose()
    }

    /// The scenario's `name`, or its file's stem.
    fn name_of(&self, raw: &RawScenario) -> String {
        raw.name.clone().unwrap_or_else(|| {
            self.path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "scenario".to_string())
        })
    }

    /// Without `[formation]` nothing controls x and y: refuse their references and offsets.
    /// `[vehicle]`: the quadrotor's mass, inertia, gravity and tilt limit (eq. 1-3).
    fn vehicle(&self, raw: &RawVehicle) -> Result<VehicleParams, ScenarioError> {
        use Seg::Key;
        Ok(VehicleParams {
            mass_kg: self.positive(&[Key("vehicle"), Key("mass_kg")], raw.mass_kg)?,
            inertia_kg_m2: {
                let key = [Key("vehicle"), Key("inertia_kg_m2")];
                for v in raw.inertia_kg_m2 {
                    self.positive(&key, v)?;
                }
                raw.inertia_kg_m2
            },
            gravity_m_s2: {
                let g = raw.gravity_m_s2;
                if !(g.is_finite() && g >= 0.0) {
                    return Err(self.error(
                        &[Key("vehicle"), Key("gravity_m_s2")],
                        format!("must be zero or positive, got {g}"),
                    ));
                }
                g
            },
            min_tilt_cos: {
                let c = raw.min_tilt_cos;
                if !(c > 0.0 && c < 1.0) {
                    return Err(self.error(
                        &[Key("vehicle"), Key("min_tilt_cos")],
                        format!("must lie strictly between 0 and 1, got {c}"),
                    ));
                }
                c
            },
        })
    }

    /// `[[agents]]`: ids 1 to N, each once, and each agent's initial state.
    fn agents(&self, raw: &[RawAgent]) -> Result<Vec<PlantState>, ScenarioError> {
        use Seg::{Index, Key};
        // Agents: ids 1..N, each once.
        let agent_count = raw.len();
        if agent_count == 0 {
            return Err(self.error(
                &[Key("agents")],
                "the scenario needs at least one [[agents]] entry",
            ));
        }
        if agent_count > ipc_types::MAX_AGENTS {
            return Err(self.error(
                &[Key("agents")],
                format!(
                    "{agent_count} agents, but the transport is sized for at most {}",
                    ipc_types::MAX_AGENTS
                ),
            ));
        }
        let mut initial_states = vec![PlantState::default(); agent_count];
        let mut seen = vec![false; agent_count];
        for (i, agent) in raw.iter().enumerate() {
            let id_key = [Key("agents"), Index(i), Key("id")];
            if agent.id < 1 || agent.id as usize > agent_count {
                return Err(self.error(
                    &id_key,
                    format!(
                        "agent ids must run from 1 to {agent_count}, got {}",
                        agent.id
                    ),
                ));
            }
            let index = agent.id as usize - 1;
            if seen[index] {
                return Err(self.error(&id_key, format!("agent {} is listed twice", agent.id)));
            }
            seen[index] = true;
            let key = |name| [Key("agents"), Index(i), Key(name)];
            initial_states[index] = PlantState::new(
                self.finite(&key("position_m"), agent.position_m)?,
                self.finite(&key("velocity_m_s"), agent.velocity_m_s)?,
                self.finite(&key("attitude_rad"), agent.attitude_rad)?,
                self.finite(&key("attitude_rate_rad_s"), agent.attitude_rate_rad_s)?,
            );
        }
        Ok(initial_states)
    }

    /// `[reference]`: each channel's signal r(t).
    fn references(&self, raw: &RawReferences) -> Result<References, ScenarioError> {
        Ok(References {
            channels: [
                self.signals("z", raw.z.clone())?,
                self.signals("phi", raw.phi.clone())?,
                self.signals("theta", raw.theta.clone())?,
                self.signals("psi", raw.psi.clone())?,
                self.signals("x", raw.x.clone())?,
                self.signals("y", raw.y.clone())?,
            ],
        })
    }

    /// `[[events]]`: blocks of agents (the paper's virtual obstacle), each within the fleet and
    /// with an end after its start; one that starts after the run's end is a warning.
    fn blocks(
        &self,
        raw: &RawScenario,
        agent_count: usize,
        duration_s: f64,
        warnings: &mut Vec<String>,
    ) -> Result<Vec<BlockEvent>, ScenarioError> {
        use Seg::{Index, Key};
        let mut blocks = Vec::with_capacity(raw.events.len());
        for (i, event) in raw.events.iter().enumerate() {
            let RawEvent::Block {
                agent,
                start_s,
                end_s,
            } = *event;
            let key = |name| [Key("events"), Index(i), Key(name)];
            if agent < 1 || agent as usize > agent_count {
                return Err(self.error(
                    &key("agent"),
                    format!("agent {agent} is not in the fleet (agents 1 to {agent_count})"),
                ));
            }
            if !(start_s.is_finite() && start_s >= 0.0) {
                return Err(self.error(&key("start_s"), format!("must be >= 0, got {start_s}")));
            }
            // A soak's derived scenario (with `[signals_after]`) may be shorter than the
            // original whose events it keeps; the original's were checked when it was read.
            // A scenario shortened for a quick run keeps its later events: said, not refused.
            if raw.signals_after.is_none() && start_s >= duration_s {
                warnings.push(
                    self.error(
                        &key("start_s"),
                        format!(
                            "starts at {start_s} s, after the run's end at {duration_s} s: this \
                             event never happens"
                        ),
                    )
                    .to_string(),
                );
            }
            if !(end_s.is_finite() && end_s > start_s) {
                return Err(self.error(
                    &key("end_s"),
                    format!("must be after start_s ({start_s}), got {end_s}"),
                ));
            }
            blocks.push(BlockEvent {
                agent: agent as usize - 1,
                start_s,
                end_s,
            });
        }
        Ok(blocks)
    }

    fn no_formation_keys(
        &self,
        agents: &[RawAgent],
        references: &References,
    ) -> Result<(), ScenarioError> {
        use Seg::{Index, Key};
        for (channel, name) in [(channel_index::X, "x"), (channel_index::Y, "y")] {
            if !references.channels[channel].is_empty() {
                return Err(self.error(
                    &[Key("reference"), Key(name)],
                    "needs a [formation] table: without it nothing controls x and y (they \
                     follow whatever the attitude does)",
                ));
            }
        }
        if let Some(i) = agents.iter().position(|a| a.formation_offset_m.is_some()) {
            return Err(self.error(
                &[Key("agents"), Index(i), Key("formation_offset_m")],
                "needs a [formation] table to fly in",
            ));
        }
        Ok(())
    }

    /// In formation flight roll and pitch follow the position loop: refuse their references.
    fn formation_references(&self, references: &References) -> Result<(), ScenarioError> {
        use Seg::Key;
        for (channel, name) in [(channel_index::PHI, "phi"), (channel_index::THETA, "theta")] {
            if !references.channels[channel].is_empty() {
                return Err(self.error(
                    &[Key("reference"), Key(name)],
                    "in formation flight roll and pitch follow the position loop: give \
                     [[reference.x]] and [[reference.y]] instead",
                ));
            }
        }
        Ok(())
    }

    /// The start as the file places it: an agent below the ground is refused; two agents at
    /// one point, and links of the first graph whose agents start beyond `comm_range_m`
    /// (lost at t = 0), are warnings.
    fn start_checks(
        &self,
        raw: &RawScenario,
        initial_states: &[PlantState],
        topology: &Topology,
        comm_range_m: Option<f64>,
        ground_z_m: Option<f64>,
    ) -> Result<Vec<String>, ScenarioError> {
        use Seg::{Index, Key};
        // The file's entry of each agent (entries may be in any order of id).
        let entry = |agent: usize| {
            raw.agents
                .iter()
                .position(|a| a.id as usize == agent + 1)
                .unwrap_or(agent)
        };
        let position_key = |agent: usize| [Key("agents"), Index(entry(agent)), Key("position_m")];
        if let Some(ground) = ground_z_m {
            for (agent, state) in initial_states.iter().enumerate() {
                let z = state.position_m()[2];
                if z < ground {
                    return Err(self.error(
                        &position_key(agent),
                        format!(
                            "agent {} starts at z = {z} m, below the ground at ground_z_m = {ground} m",
                            agent + 1
                        ),
                    ));
                }
            }
        }
        let warning = |key: &[Seg], message: String| self.error(key, message).to_string();
        let mut warnings = Vec::new();
        for a in 0..initial_states.len() {
            for b in a + 1..initial_states.len() {
                if initial_states[a].distance_m(&initial_states[b]) < SAME_POINT_M {
                    warnings.push(warning(
                        &position_key(b),
                        format!(
                            "agents {} and {} start at the same point: the model lets them fly \
                             through each other",
                            a + 1,
                            b + 1
                        ),
                    ));
                }
            }
        }
        if let Some(range) = comm_range_m {
            let pairs = topology.link_pairs();
            let links = pairs.len();
            let mut out_of_range = Vec::new();
            for (a, b) in pairs {
                let distance = initial_states[a].distance_m(&initial_states[b]);
                if distance > range {
                    out_of_range.push(format!("{}-{} ({distance:.2} m)", a + 1, b + 1));
                }
            }
            if !out_of_range.is_empty() {
                let how_many = if out_of_range.len() == links {
                    "every link".to_string()
                } else {
                    format!("{} of {links} links", out_of_range.len())
                };
                warnings.push(warning(
                    &[Key("comm_range_m")],
                    format!(
                        "{how_many} of the first graph start further apart than comm_range_m = \
                         {range} m and are lost at t = 0: {}",
                        out_of_range.join(", ")
                    ),
                ));
            }
        }
        Ok(warnings)
    }

    fn soak(&self, raw: &RawSoak) -> Result<SoakSettings, ScenarioError> {
        use Seg::Key;
        // `[soak].key`, if given, must satisfy `valid`; `expected` says what it must be.
        let checked =
            |key: &'static str, value: Option<f64>, valid: fn(f64) -> bool, expected: &str| {
                value
                    .map(|v| {
                        if valid(v) {
                            Ok(v)
                        } else {
                            Err(self
                                .error(&[Key("soak"), Key(key)], format!("{expected}, got {v}")))
                        }
                    })
                    .transpose()
            };
        // The thresholds' rules are theirs, shared with `coordinator soak`'s flags.
        let thresholds = ThresholdValues::from_fn(|threshold| raw.threshold(threshold));
        thresholds.check().map_err(|(threshold, message)| {
            self.error(&[Key("soak"), Key(threshold.key())], message)
        })?;
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let at_least_zero = |v: f64| v.is_finite() && v >= 0.0;
        Ok(SoakSettings {
            reference: raw.reference,
            interval_s: checked(
                "interval_s",
                raw.interval_s,
                positive,
                "must be a positive number",
            )?,
            thresholds,
            restart: raw.restart,
            max_restarts: raw.max_restarts,
            restart_backoff_s: checked(
                "restart_backoff_s",
                raw.restart_backoff_s,
                at_least_zero,
                "must be 0 or more seconds",
            )?,
        })
    }

    /// A graph from `preset` or `edges`, its keys under `base`, with the reference reaching
    /// `leader` and the agents of `left` out of the fleet. `cooperative_leader` speaks of that
    /// leader: with a preset it says whether the leader hears its neighbours; with `edges` the
    /// list alone decides, and a `cooperative_leader` that disagrees with it is refused.
    fn graph(
        &self,
        base: &[Seg],
        (preset, edges, cooperative_leader): GraphKeys,
        agent_count: usize,
        leader: usize,
        left: &[usize],
    ) -> Result<Topology, ScenarioError> {
        use Seg::{Index, Key};
        let key = |tail: &[Seg<'static>]| -> Vec<Seg> {
            base.iter().copied().chain(tail.iter().copied()).collect()
        };
        match (preset, edges) {
            (Some(_), Some(_)) => Err(self.error(
                &key(&[Key("edges")]),
                "give either `preset` or `edges`, not both",
            )),
            (None, None) => Err(self.error(
                base,
                "needs `preset` (path, ring, star, complete) or `edges`",
            )),
            (Some(preset), None) => {
                let graph = Topology::from_preset(Preset::from(*preset), agent_count, true)
                    .with_leader(leader)
                    .without(left);
                Ok(if cooperative_leader.unwrap_or(false) {
                    graph
                } else {
                    graph.non_cooperative()
                })
            }
            (None, Some(edges)) => {
                let mut pairs = Vec::with_capacity(edges.len());
                for (e, [i, j]) in edges.iter().copied().enumerate() {
                    let key = key(&[Key("edges"), Index(e)]);
                    for id in [i, j] {
                        if id < 1 || id as usize > agent_count {
                            return Err(self.error(
                                &key,
                                format!(
                                    "agent {id} is not in the fleet (agents 1 to {agent_count})"
                                ),
                            ));
                        }
                    }
                    if i == j {
                        return Err(self.error(&key, format!("agent {i} cannot hear itself")));
                    }
                    pairs.push((i as usize - 1, j as usize - 1));
                }
                let topology = Topology::from_edges(agent_count, &pairs)
                    .with_leader(leader)
                    .without(left);
                if let Some(cooperative) = cooperative_leader {
                    if cooperative != topology.leader_is_cooperative() {
                        return Err(self.error(
                            &key(&[Key("cooperative_leader")]),
                            format!(
                                "is {cooperative}, but the edges give the leader (agent {}) {} \
                                 incoming edges; with `edges` the list alone decides",
                                leader + 1,
                                if cooperative { "no" } else { "some" }
                            ),
                        ));
                    }
                }
                Ok(topology)
            }
        }
    }

    fn failover(
        &self,
        raw: &RawFailover,
        graphs: &TopologySchedule,
        loop_rate_hz: f64,
    ) -> Result<Failover, ScenarioError> {
        use Seg::Key;
        let key = |name| [Key("failover"), Key(name)];
        let agent_count = graphs.union().agent_count();
        let leader = graphs.leader_at(0);
        let id = raw.successor;
        if id < 1 || id as usize > agent_count {
            return Err(self.error(
                &key("successor"),
                format!("agent {id} is not in the fleet (agents 1 to {agent_count})"),
            ));
        }
        let successor = id as usize - 1;
        if successor == leader {
            return Err(self.error(&key("successor"), "is the leader itself"));
        }
        if graphs.phases().iter().any(|(_, g)| g.leader() != leader) {
            return Err(self.error(
                &[Key("failover")],
                "cannot be combined with a scheduled change of leader ([[topology.switch]] leader)",
            ));
        }
        if !graphs.at(0).hears(successor).contains(&leader) {
            return Err(self.error(
                &key("successor"),
                format!(
                    "agent {id} does not hear the leader (agent {}): it could not notice its \
                     silence",
                    leader + 1
                ),
            ));
        }
        let silence_ms = self.positive(&key("silence_ms"), raw.silence_ms)?;
        Ok(Failover {
            successor,
            silence_ticks: ((silence_ms * 1e-3 * loop_rate_hz).round() as u64).max(1),
        })
    }

    /// `[[topology.switch]]`: each graph checked with the gains designed on the first one
    /// (Lemma 2, Proposition 1, the sampled loop).
    #[allow(clippy::too_many_arguments)]
    fn switches(
        &self,
        raw: &RawTopology,
        initial: &Topology,
        model: &ChannelModel,
        k: &RowDVector<f64>,
        f: f64,
        duration_s: f64,
        loop_rate_hz: f64,
    ) -> Result<(TopologySchedule, Vec<(f64, DesignReport)>), ScenarioError> {
        use Seg::{Index, Key};
        let agent_count = initial.agent_count();
        let mut switches = Vec::with_capacity(raw.switch.len());
        let mut designs = Vec::with_capacity(raw.switch.len());
        let mut previous_s = 0.0;
        let mut previous_leader = initial.leader();
        let mut previous_left: Vec<usize> = Vec::new();
        for (n, switch) in raw.switch.iter().enumerate() {
            let base = [Key("topology"), Key("switch"), Index(n)];
            let at_key = [Key("topology"), Key("switch"), Index(n), Key("at_s")];
            let at_s = switch.at_s;
            if !(at_s.is_finite() && at_s > previous_s && at_s < duration_s) {
                return Err(self.error(
                    &at_key,
                    format!(
                        "must fall after {previous_s} s (the previous graph's start) and before the run's end at {duration_s} s, got {at_s}"
                    ),
                ));
            }
            previous_s = at_s;
            let mut leaving: Vec<usize> = previous_left.clone();
            for (m, &id) in switch.leave.iter().enumerate() {
                let key = [
                    Key("topology"),
                    Key("switch"),
                    Index(n),
                    Key("leave"),
                    Index(m),
                ];
                if id < 1 || id as usize > agent_count {
                    return Err(self.error(
                        &key,
                        format!("agent {id} is not in the fleet (agents 1 to {agent_count})"),
                    ));
                }
                leaving.push(id as usize - 1);
            }
            let leader = match switch.leader {
                None => previous_leader,
                Some(id) if id >= 1 && (id as usize) <= agent_count => id as usize - 1,
                Some(id) => {
                    return Err(self.error(
                        &[Key("topology"), Key("switch"), Index(n), Key("leader")],
                        format!("agent {id} is not in the fleet (agents 1 to {agent_count})"),
                    ))
                }
            };
            if leaving.contains(&leader) {
                return Err(self.error(
                    &[Key("topology"), Key("switch"), Index(n), Key("leader")],
                    format!("agent {} leads but has left the fleet", leader + 1),
                ));
            }
            let graph = self.graph(
                &base,
                (&switch.preset, &switch.edges, switch.cooperative_leader),
                agent_count,
                leader,
                &leaving,
            )?;
            previous_leader = leader;
            previous_left = graph.left().to_vec();
            if !self.trust_design {
                let report = design::certify(
                    &graph,
                    &design::Spectrum::of(&graph),
                    model,
                    k,
                    f,
                    1.0 / loop_rate_hz,
                )
                .map_err(|refused| {
                    self.refused(&base, "with the gains of the first graph: ".into(), refused)
                })?;
                designs.push((at_s, report));
            }
            switches.push(((at_s * loop_rate_hz).round() as u64, graph));
        }
        Ok((
            TopologySchedule::switching(initial.clone(), switches),
            designs,
        ))
    }

    #[allow(clippy::type_complexity)]
    /// The gains of the table at `table` (`[gains]` or `[formation.gains]`).
    fn gains(
        &self,
        table: &[Seg],
        raw: &RawGains,
        model: &ChannelModel,
        min_re: f64,
    ) -> Result<([f64; 2], f64, Option<Vec<Complex<f64>>>), ScenarioError> {
        let key = |name| [table, &[Seg::Key(name)]].concat();
        match (&raw.poles, raw.k, raw.f) {
            (Some(_), Some(_), _) | (Some(_), _, Some(_)) => Err(self.error(
                &key("poles"),
                "give either `poles` or `k` and `f`, not both",
            )),
            (Some(poles), None, None) => {
                let poles: Vec<Complex<f64>> = poles
                    .iter()
                    .map(|[re, im]| Complex::new(*re, *im))
                    .collect();
                let (k, f) = design::place_poles(model, min_re, &poles)
                    .map_err(|e| self.error(&key("poles"), e.to_string()))?;
                Ok(([k[0], k[1]], f, Some(poles)))
            }
            (None, Some(k), Some(f)) => {
                let k = self.finite(&key("k"), k)?;
                let [f] = self.finite(&key("f"), [f])?;
                Ok((k, f, None))
            }
            (None, _, _) => Err(self.error(
                table,
                "needs `k` and `f` (and optionally `g`), or `poles` to design them from",
            )),
        }
    }

    fn signals(
        &self,
        channel: &'static str,
        signals: Vec<RawSignal>,
    ) -> Result<Vec<Signal>, ScenarioError> {
        use Seg::{Index, Key};
        let signals: Vec<Signal> = signals.into_iter().map(Signal::from).collect();
        for (i, signal) in signals.iter().enumerate() {
            let key = [Key("reference"), Key(channel), Index(i)];
            if !signal.start_s().is_finite() || signal.start_s() < 0.0 {
                return Err(self.error(&key, "start_s must be a finite time >= 0"));
            }
            if let Signal::Points { points, .. } = signal {
                if points.is_empty() {
                    return Err(
                        self.error(&key, "`points` needs at least one [time_s, value] pair")
                    );
                }
                if points.iter().flatten().any(|v| !v.is_finite()) {
                    return Err(self.error(&key, "`points` must be finite"));
                }
                if let Some(w) = points.windows(2).find(|w| w[1][0] <= w[0][0]) {
                    return Err(self.error(
                        &key,
                        format!(
                            "point times must increase strictly ({} then {})",
                            w[0][0], w[1][0]
                        ),
                    ));
                }
            }
        }
        Ok(signals)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"
duration_s = 1.0
[topology]
preset = "path"
[gains]
k = [2.0, 2.0]
f = 0.01
[[agents]]
id = 1
[[agents]]
id = 2
position_m = [1.0, 0.0, 0.0]
"#;

    fn load(text: &str) -> Result<Scenario, ScenarioError> {
        Scenario::from_toml(Path::new("test.toml"), text)
    }

    #[test]
    fn minimal_scenario_loads_with_defaults() {
        let s = load(MINIMAL).expect("valid");
        assert_eq!(s.agent_count(), 2);
        assert_eq!(s.tick_count(), 1000);
        assert_eq!(s.record_every_ticks(), 100);
        assert_eq!(s.gains.g, 2.0);
        assert_eq!(s.name, "test");
    }

    #[test]
    fn unknown_key_names_key_and_line() {
        let text = MINIMAL.replace("duration_s = 1.0", "duration_s = 1.0\ndurration = 2");
        let err = load(&text).expect_err("unknown key").to_string();
        assert!(err.contains("test.toml"), "{err}");
        assert!(err.contains("durration"), "{err}");
        assert!(err.contains("line 3"), "{err}");
    }

    #[test]
    fn the_law_is_chosen_by_kind_and_its_keys_are_checked_where_they_are() {
        let paper = load(MINIMAL).expect("valid");
        assert_eq!(paper.law.kind(), "consensus");
        let li = MINIMAL.replace("[gains]", "[law]\nkind = \"li2013\"\nrho = 2.0\n[gains]");
        let li = load(&li).expect("valid");
        let LawChoice::Li2013(design) = &li.law else {
            panic!("{:?}", li.law)
        };
        assert_eq!(design.gains.rho, 2.0);
        // Line 7 of the text (it starts with an empty line): `rhoo`.
        let misspelt = MINIMAL.replace("[gains]", "[law]\nkind = \"li2013\"\nrhoo = 2.0\n[gains]");
        let err = load(&misspelt).expect_err("unknown key").to_string();
        assert!(
            err.starts_with("test.toml:7: `law.rhoo`: unknown field"),
            "{err}"
        );
        let negative = MINIMAL.replace("[gains]", "[law]\nkind = \"li2013\"\nrho = -1.0\n[gains]");
        let err = load(&negative).expect_err("negative rho").to_string();
        assert!(
            err.starts_with("test.toml:7: `law.rho`: must be a positive"),
            "{err}"
        );
        let extra = MINIMAL.replace("[gains]", "[law]\nkind = \"consensus\"\nk = 1.0\n[gains]");
        let err = load(&extra)
            .expect_err("a key the paper's law has not")
            .to_string();
        assert!(
            err.starts_with("test.toml:7: `law.k`: unknown field"),
            "{err}"
        );
        let unknown = MINIMAL.replace("[gains]", "[law]\nkind = \"finite\"\n[gains]");
        let err = load(&unknown).expect_err("unknown kind").to_string();
        assert!(
            err.starts_with("test.toml:6: `law.kind`: `finite` is not a law this program knows")
                && err.contains("`consensus`, `li2013`"),
            "{err}"
        );
    }

    #[test]
    fn the_keys_law_replaced_say_what_to_write() {
        let old = MINIMAL.replace(
            "duration_s = 1.0",
            "duration_s = 1.0\ncontroller = \"li2013\"",
        );
        let err = load(&old).expect_err("controller").to_string();
        assert!(
            err.starts_with("test.toml:3: `controller`: is replaced by `[law]`"),
            "{err}"
        );
        let old = format!("{MINIMAL}[li2013]\nrho = 1.0\n");
        let err = load(&old).expect_err("[li2013]").to_string();
        assert!(err.contains("`li2013`: is replaced by `[law]`"), "{err}");
    }

    #[test]
    fn syntax_error_names_line() {
        let text = MINIMAL.replace("preset = \"path\"", "preset = \"path");
        let err = load(&text).expect_err("syntax").to_string();
        assert!(err.contains("line 4"), "{err}");
    }

    #[test]
    fn negative_mass_names_key_and_line() {
        let text = format!("{MINIMAL}\n[vehicle]\nmass_kg = -1.0\n");
        let err = load(&text).expect_err("negative mass").to_string();
        assert!(err.starts_with("test.toml:15: `vehicle.mass_kg`"), "{err}");
    }

    #[test]
    fn bad_agent_id_is_located() {
        let text = MINIMAL.replace("id = 2", "id = 7");
        let err = load(&text).expect_err("bad id").to_string();
        assert!(
            err.contains("`agents[1].id`") && err.contains(":11:"),
            "{err}"
        );
    }

    #[test]
    fn graph_without_spanning_tree_is_refused() {
        let text = MINIMAL.replace("preset = \"path\"", "edges = [[1, 2]]");
        let err = load(&text).expect_err("agent 2 hears nobody").to_string();
        assert!(
            err.contains("`topology`") && err.contains("agent(s) 2"),
            "{err}"
        );
    }

    #[test]
    fn unstable_gains_are_refused() {
        let text = MINIMAL.replace("k = [2.0, 2.0]", "k = [2.0, -2.0]");
        let err = load(&text).expect_err("unstable").to_string();
        assert!(
            err.contains("`gains`") && err.contains("Proposition 1"),
            "{err}"
        );
    }

    /// An agent's load leaves the design to its coordinator: the same scenario otherwise, and
    /// the certificate, made when asked, the checked load's.
    #[test]
    fn a_load_trusting_the_design_skips_only_the_certificate() {
        // `load_trusting_design` is this parse of the file's text.
        let trusting = |text: &str| Scenario::parse(Path::new("test.toml"), text, true);
        let switching = format!(
            "{MINIMAL}[[topology.switch]]\nat_s = 0.5\npreset = \"star\"\n[[agents]]\nid = 3\n"
        );
        let checked = load(&switching).expect("valid");
        let trusted = trusting(&switching).expect("valid");
        assert!(
            trusted.certificate.get().is_none(),
            "nothing certified on load"
        );
        assert_eq!(trusted.gains, checked.gains);
        assert_eq!(trusted.graphs.phases(), checked.graphs.phases());
        let (made, certified) = (trusted.certificate(), checked.certificate());
        assert_eq!(made.design, certified.design);
        assert_eq!(made.switch_designs, certified.switch_designs);
        assert_eq!(certified.switch_designs.len(), 1);
        // What a coordinator refuses, an agent does not check.
        let unstable = MINIMAL.replace("k = [2.0, 2.0]", "k = [2.0, -2.0]");
        assert!(load(&unstable).is_err());
        assert!(trusting(&unstable).is_ok());
        // Gains placed from poles still need H's eigenvalues, and get the same gains.
        let poles = MINIMAL.replace(
            "k = [2.0, 2.0]\nf = 0.01",
            "poles = [[-1.0, 0.5], [-1.0, -0.5], [-0.2, 0.0]]",
        );
        assert_eq!(
            trusting(&poles).expect("valid").gains,
            load(&poles).expect("valid").gains
        );
    }

    #[test]
    fn wrong_type_is_named() {
        let text = MINIMAL.replace("duration_s = 1.0", "duration_s = \"long\"");
        let err = load(&text).expect_err("wrong type").to_string();
        assert!(
            err.contains("duration_s") && err.contains("line 2"),
            "{err}"
        );
    }

    #[test]
    fn network_times_round_to_ticks_and_say_so() {
        let text = format!(
            "{MINIMAL}\n[network]\ndelay_ms = 2.5\njitter_ms = 1.0\nloss = {{ kind = \"bernoulli\", p = 0.1 }}\n"
        );
        let scenario = load(&text).expect("loads");
        let link = scenario.network.model.default_link;
        assert_eq!((link.delay_ticks, link.jitter_ticks), (3, 1));
        assert_eq!(link.loss, control::network::Loss::Bernoulli { p: 0.1 });
        assert_eq!(
            scenario.network.rounding.len(),
            1,
            "{:?}",
            scenario.network.rounding
        );
        assert!(scenario.network.rounding[0].contains("delay_ms: 2.5 ms rounds to 3 ticks"));
        assert!(load(MINIMAL).expect("loads").network.model.is_ideal());
    }

    #[test]
    fn bursts_are_the_chain_with_that_loss_rate_and_mean_burst() {
        let text = format!(
            "{MINIMAL}\n[network]\nloss = {{ kind = \"bursts\", loss_rate = 0.09, mean_burst_ms = 20.0 }}\n"
        );
        let loss = load(&text).expect("loads").network.model.default_link.loss;
        let dt_ms = 1e3 / load(MINIMAL).expect("loads").loop_rate_hz;
        let control::network::Loss::GilbertElliott {
            good_to_bad,
            bad_to_good,
        } = loss
        else {
            panic!("{loss:?}");
        };
        assert!((1.0 / bad_to_good * dt_ms - 20.0).abs() < 1e-9, "{loss:?}");
        assert!((loss.loss_rate() - 0.09).abs() < 1e-12, "{loss:?}");
        assert!(good_to_bad < bad_to_good);
    }

    #[test]
    fn bad_network_values_name_their_key_and_line() {
        let cases = [
            ("delay_ms = -1.0", "network.delay_ms", ":14:"),
            (
                "loss = { kind = \"bernoulli\", p = 1.5 }",
                "network.loss",
                ":14:",
            ),
            (
                "loss = { kind = \"gilbert-elliott\", good_to_bad = 0.1, bad_to_good = 0.0 }",
                "network.loss",
                ":14:",
            ),
            (
                "loss = { kind = \"bursts\", loss_rate = 1.0, mean_burst_ms = 20.0 }",
                "network.loss",
                ":14:",
            ),
            (
                "loss = { kind = \"bursts\", loss_rate = 0.1, mean_burst_ms = 0.1 }",
                "network.loss",
                ":14:",
            ),
            (
                "[[network.links]]\nfrom = 1\nto = 7",
                "network.links[0].to",
                ":16:",
            ),
            // A path: agent 1 does not hear agent 2 without a cooperative leader.
            (
                "[[network.links]]\nfrom = 2\nto = 1\ndelay_ms = 5.0",
                "network.links[0].to",
                ":16:",
            ),
        ];
        for (network, key, line) in cases {
            let text = format!("{MINIMAL}[network]\n{network}\n");
            let err = load(&text).expect_err(network).to_string();
            assert!(err.contains(key) && err.contains(line), "{network}: {err}");
        }
        let text = format!("{MINIMAL}[network]\nconvention = \"sideways\"\n");
        let err = load(&text).expect_err("unknown convention").to_string();
        assert!(err.contains("sideways") && err.contains("line 14"), "{err}");
        // A delay as long as the run (1 s) would deliver nothing before the end.
        for network in ["delay_ms = 1000.0", "reference_delay_ms = 5000.0"] {
            let text = format!("{MINIMAL}[network]\n{network}\n");
            let err = load(&text).expect_err(network).to_string();
            assert!(
                err.contains("as long as the run") && err.contains(":14:"),
                "{err}"
            );
        }
        assert!(load(&format!("{MINIMAL}[network]\ndelay_ms = 999.0\n")).is_ok());
        let text = format!("{MINIMAL}[network]\nconvention = \"sideways\"\n");
        let err = load(&text).expect_err("unknown convention").to_string();
        assert!(err.contains("sideways") && err.contains("line 14"), "{err}");
    }

    #[test]
    fn an_event_that_starts_after_the_end_is_said_by_its_key() {
        let event = |start_s: f64| {
            format!("{MINIMAL}[[events]]\nkind = \"block\"\nagent = 1\nstart_s = {start_s:?}\nend_s = 60.0\n")
        };
        let late = load(&event(50.0)).expect("a shortened scenario still loads");
        assert!(
            late.warnings.iter().any(|w| w.contains("events[0].start_s")
                && w.contains("after the run's end")
                && w.contains("never happens")),
            "{:?}",
            late.warnings
        );
        let inside = load(&event(0.5)).expect("a block to past the end holds to the end");
        assert!(inside.warnings.is_empty(), "{:?}", inside.warnings);
    }

    #[test]
    fn topology_switches_are_scheduled_and_each_graph_checked() {
        let switch =
            "[[topology.switch]]\nat_s = 0.5\npreset = \"path\"\ncooperative_leader = true\n";
        let text = MINIMAL.replace(
            "preset = \"path\"\n",
            &format!("preset = \"path\"\n{switch}"),
        );
        let scenario = load(&text).expect("loads");
        assert_eq!(scenario.certificate().switch_designs.len(), 1);
        assert!(!scenario.graphs.hears_at(499, 0, 1));
        assert!(scenario.graphs.hears_at(500, 0, 1));
        assert!(scenario.graphs.union().hears(0).contains(&1));

        // Out of order, past the end, a bad graph: each named by its own key and line.
        let bad_time = text.replace("at_s = 0.5", "at_s = 2.0");
        let err = load(&bad_time).expect_err("after the end").to_string();
        assert!(
            err.contains("topology.switch[0].at_s") && err.contains(":6:"),
            "{err}"
        );
        let no_tree = text.replace(
            "preset = \"path\"\ncooperative_leader = true",
            "edges = [[1, 2]]",
        );
        let err = load(&no_tree).expect_err("no spanning tree").to_string();
        assert!(
            err.contains("topology.switch[0]") && err.contains("Lemma 2"),
            "{err}"
        );
        let gone_leader = text.replace("at_s = 0.5", "at_s = 0.5\nleader = 1\nleave = [1]");
        let err = load(&gone_leader).expect_err("leader left").to_string();
        assert!(
            err.contains("topology.switch[0].leader") && err.contains("left"),
            "{err}"
        );
        let handover = text.replace("at_s = 0.5", "at_s = 0.5\nleader = 2\nleave = [1]");
        let scenario = load(&handover).expect("agent 2 leads alone");
        assert_eq!(scenario.graphs.leader_at(499), 0);
        assert!(scenario.graphs.takes_over_at(1, 500));
        assert!(scenario.is_blocked(0, 0.6) && !scenario.is_blocked(1, 0.6));
        let typo = text.replace("at_s = 0.5", "at_s = 0.5\npresett = 1");
        let err = load(&typo).expect_err("unknown key").to_string();
        assert!(err.contains("presett"), "{err}");
    }

    #[test]
    fn failover_names_a_successor_that_hears_the_leader() {
        let with = |table: &str| format!("{MINIMAL}{table}");
        // The minimal path without a cooperative leader: agent 2 hears agent 1.
        let scenario = load(&with("[failover]\nsuccessor = 2\n")).expect("loads");
        let failover = scenario.failover.expect("failover");
        assert_eq!((failover.successor, failover.silence_ticks), (1, 500));
        for (table, expected) in [
            ("[failover]\nsuccessor = 1\n", "is the leader itself"),
            ("[failover]\nsuccessor = 3\n", "not in the fleet"),
            (
                "[failover]\nsuccessor = 2\nsilence_ms = 0.0\n",
                "failover.silence_ms",
            ),
        ] {
            let err = load(&with(table)).expect_err(table).to_string();
            assert!(
                err.contains(expected) && err.contains("failover"),
                "{table}: {err}"
            );
        }
    }

    #[test]
    fn an_unknown_key_in_the_second_of_an_array_of_tables_is_named_at_its_own_line() {
        let text = MINIMAL.replace(
            "[[agents]]\nid = 1",
            "[[reference.z]]\nkind = \"ramp\"\nslope = 0.5\n[[reference.z]]\nkind = \"step\"\nvalu = 2.0\n[[agents]]\nid = 1",
        );
        let err = load(&text).expect_err("unknown key").to_string();
        // Line 13 holds `valu`; the toml crate alone points at line 8, the first header.
        assert!(err.starts_with("test.toml:13: `valu`"), "{err}");
        assert!(err.contains("expected `value` or `start_s`"), "{err}");
    }
}
