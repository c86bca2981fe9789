//! The files of a run: `trajectory.csv`, `links.csv` and `summary.json`, written the same way
//! by `simulate` and `run`. Rows are streamed and flushed as they come, so that a run cut
//! short still leaves its records on disk.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use control::plant::idx;
use scenario::Scenario;

use crate::intervals::IntervalSeries;
use crate::mcap::{McapError, MessageTap, RunMessages};
use crate::summary::{
    AgentFormationSummary, AgentSummary, FaultEvent, FormationSummary, HandoverSummary,
    LinkLossSummary, LinkNetworkSummary, RunOutcome, SeparationSummary, Summary, TimingReport,
};
use crate::{same_file, RecordRow, LINKS_FILE, SCENARIO_FILE, SUMMARY_FILE, TRAJECTORY_FILE};
use comm_range::LinkEvent;

/// Why a run's files could not be written.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: cannot encode the summary: {source}", path.display())]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error(transparent)]
    Mcap(#[from] McapError),
}

/// A column of `trajectory.csv`, in the file's order (the plant's state as
/// `control::plant::idx` orders it, the integrals, the totals): the one home of their names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrajectoryColumn {
    Time,
    Agent,
    X,
    Y,
    Z,
    Vx,
    Vy,
    Vz,
    Phi,
    Theta,
    Psi,
    PhiRate,
    ThetaRate,
    PsiRate,
    XiZ,
    XiPhi,
    XiTheta,
    XiPsi,
    XiX,
    XiY,
    ControlEffort,
    ThrustSaturations,
}

impl TrajectoryColumn {
    pub const ALL: [TrajectoryColumn; 22] = {
        use TrajectoryColumn::*;
        [
            Time,
            Agent,
            X,
            Y,
            Z,
            Vx,
            Vy,
            Vz,
            Phi,
            Theta,
            Psi,
            PhiRate,
            ThetaRate,
            PsiRate,
            XiZ,
            XiPhi,
            XiTheta,
            XiPsi,
            XiX,
            XiY,
            ControlEffort,
            ThrustSaturations,
        ]
    };

    /// The column's name in the header.
    pub fn name(self) -> &'static str {
        use TrajectoryColumn::*;
        match self {
            Time => "t_s",
            Agent => "agent",
            X => "x_m",
            Y => "y_m",
            Z => "z_m",
            Vx => "vx_m_s",
            Vy => "vy_m_s",
            Vz => "vz_m_s",
            Phi => "phi_rad",
            Theta => "theta_rad",
            Psi => "psi_rad",
            PhiRate => "phi_rate_rad_s",
            ThetaRate => "theta_rate_rad_s",
            PsiRate => "psi_rate_rad_s",
            XiZ => "xi_z",
            XiPhi => "xi_phi",
            XiTheta => "xi_theta",
            XiPsi => "xi_psi",
            XiX => "xi_x",
            XiY => "xi_y",
            ControlEffort => "control_effort",
            ThrustSaturations => "thrust_saturations",
        }
    }

    /// The header line of `trajectory.csv`.
    pub fn header() -> String {
        let names: Vec<&str> = Self::ALL.iter().map(|c| c.name()).collect();
        names.join(",")
    }
}

/// Streams a run's records to its directory and keeps the running figures of its summary.
pub struct RunWriter {
    dir: PathBuf,
    scenario: Scenario,
    trajectory: BufWriter<File>,
    links: BufWriter<File>,
    record_ticks: u64,
    squared_error_sum: Vec<f64>,
    last_rows: Vec<RecordRow>,
    min_distance: Vec<Option<f64>>,
    max_disagreement_m: f64,
    link_events: Vec<LinkEvent>,
    faults: Vec<FaultEvent>,
    network: Vec<LinkNetworkSummary>,
    handover: Option<HandoverSummary>,
    /// `run.mcap` and the live view, where asked for.
    messages: Option<RunMessages>,
    /// The agents' interval logs, followed for the messages' timing series (fleet runs).
    intervals: Option<IntervalSeries>,
    interrupted: bool,
    /// What the run could not do as asked ([`RunWriter::set_run_warnings`]).
    run_warnings: Vec<String>,
    /// Per agent: what its altitude and envelope did, for the physics warnings.
    watch: Vec<PhysicsWatch>,
    /// Why the run stopped early on a diverged state.
    diverged: Option<String>,
    /// Formation error per agent (formation flight only).
    formation: Option<FormationWatch>,
    /// Breaches of `min_separation_m` (when the scenario sets one).
    separation: Option<SeparationWatch>,
}

/// Running formation errors, per agent (see [`FormationSummary`]).
#[derive(Debug, Clone)]
struct FormationWatch {
    squared_sum: Vec<f64>,
    max: Vec<f64>,
    last: Vec<f64>,
    ticks: u64,
}

impl FormationWatch {
    fn new(agents: usize) -> Self {
        Self {
            squared_sum: vec![0.0; agents],
            max: vec![0.0; agents],
            last: vec![0.0; agents],
            ticks: 0,
        }
    }

    /// One record tick: each agent's position less its offset, against the fleet's mean.
    fn see(&mut self, scenario: &Scenario, rows: &[RecordRow]) {
        let place = |row: &RecordRow| {
            let p = row.state.plant.position_m();
            let d = scenario.formation_offset(row.agent, row.tick);
            [p[0] - d[0], p[1] - d[1], p[2] - d[2]]
        };
        let mut mean = [0.0; 3];
        for row in rows {
            for (m, v) in mean.iter_mut().zip(place(row)) {
                *m += v / rows.len() as f64;
            }
        }
        for row in rows {
            let q = place(row);
            let error =
                ((q[0] - mean[0]).powi(2) + (q[1] - mean[1]).powi(2) + (q[2] - mean[2]).powi(2))
                    .sqrt();
            let Some(last) = self.last.get_mut(row.agent) else {
                continue;
            };
            *last = error;
            self.squared_sum[row.agent] += error * error;
            self.max[row.agent] = self.max[row.agent].max(error);
        }
        self.ticks += 1;
    }

    fn summary(&self, scenario: &Scenario) -> FormationSummary {
        let ticks = self.ticks.max(1) as f64;
        let agents: Vec<AgentFormationSummary> = (0..self.last.len())
            .map(|agent| AgentFormationSummary {
                id: agent + 1,
                max_formation_error_m: self.max[agent],
                rms_formation_error_m: (self.squared_sum[agent] / ticks).sqrt(),
                final_formation_error_m: self.last[agent],
            })
            .collect();
        let all = self.squared_sum.iter().sum::<f64>() / (ticks * self.last.len().max(1) as f64);
        FormationSummary {
            max_formation_error_m: self.max.iter().copied().fold(0.0, f64::max),
            rms_formation_error_m: all.sqrt(),
            final_formation_error_m: self.last.iter().copied().fold(0.0, f64::max),
            shape_changes_s: scenario
                .formation
                .iter()
                .flat_map(|f| f.schedule.shapes()[1..].iter())
                .map(|(tick, _)| scenario.tick_time_s(*tick))
                .collect(),
            agents,
        }
    }
}

/// Pairs closer than `min_separation_m`, entered and left.
#[derive(Debug, Clone)]
struct SeparationWatch {
    min_separation_m: f64,
    /// Per pair (a * agents + b, a < b): closer than the limit at the last record tick.
    breached_now: Vec<bool>,
    breaches: u64,
    pairs: Vec<[usize; 2]>,
    first_breach_s: Option<f64>,
}

impl SeparationWatch {
    fn new(min_separation_m: f64, agents: usize) -> Self {
        Self {
            min_separation_m,
            breached_now: vec![false; agents * agents],
            breaches: 0,
            pairs: Vec::new(),
            first_breach_s: None,
        }
    }

    /// The pair `a` < `b` at `distance_m` at time `t_s`.
    fn see(&mut self, t_s: f64, a: usize, b: usize, distance_m: f64, agents: usize) {
        let Some(now) = self.breached_now.get_mut(a * agents + b) else {
            return;
        };
        let breached = distance_m < self.min_separation_m;
        if breached && !*now {
            self.breaches += 1;
            self.first_breach_s.get_or_insert(t_s);
            let pair = [a.min(b) + 1, a.max(b) + 1];
            if !self.pairs.contains(&pair) {
                self.pairs.push(pair);
            }
        }
        *now = breached;
    }

    fn summary(&self) -> SeparationSummary {
        let mut pairs = self.pairs.clone();
        pairs.sort_unstable();
        SeparationSummary {
            min_separation_m: self.min_separation_m,
            breaches: self.breaches,
            pairs,
            first_breach_s: self.first_breach_s,
        }
    }
}

/// An agent that ends this far below where it started, with no ground to stop it, is warned
/// of: nothing holds it up (the -76 m of an agent whose only neighbour was killed).
const FALL_WARNING_M: f64 = 10.0;

/// Above the ground by this much, a vehicle has taken off.
const AIRBORNE_M: f64 = 0.01;

/// What one agent's records showed that a scenario may not have meant.
#[derive(Debug, Clone, Copy, Default)]
struct PhysicsWatch {
    start_z_m: Option<f64>,
    /// The lowest altitude and when.
    lowest: Option<(f64, f64)>,
    /// It has been above the ground plane (a start on the ground is not a landing).
    airborne: bool,
    /// First record back on the ground plane after being airborne.
    on_ground_s: Option<f64>,
    /// First record outside the physical envelope.
    outside_envelope_s: Option<f64>,
}

impl PhysicsWatch {
    fn see(&mut self, t_s: f64, plant: &control::plant::PlantState, ground_z_m: Option<f64>) {
        let z = plant.position_m()[2];
        self.start_z_m.get_or_insert(z);
        if self.lowest.is_none_or(|(lowest, _)| z < lowest) {
            self.lowest = Some((z, t_s));
        }
        if let Some(ground) = ground_z_m {
            if z > ground + AIRBORNE_M {
                self.airborne = true;
            } else if z <= ground && self.airborne {
                self.on_ground_s.get_or_insert(t_s);
            }
        }
        if !plant.within_envelope() {
            self.outside_envelope_s.get_or_insert(t_s);
        }
    }

    /// The warnings of agent `id` (from 1).
    fn warnings(&self, id: usize, ground_z_m: Option<f64>) -> Vec<String> {
        let mut out = Vec::new();
        if let Some(t_s) = self.outside_envelope_s {
            out.push(format!(
                "agent {id} diverged: at t = {t_s} s its state was outside what a quadrotor can \
                 reach ({}), the loop is unstable",
                control::plant::envelope_text()
            ));
        }
        if let Some(t_s) = self.on_ground_s {
            out.push(format!(
                "agent {id} came down on the ground (ground_z_m = {} m) at t = {t_s} s",
                ground_z_m.unwrap_or_default()
            ));
        }
        if let (None, Some(start), Some((lowest, t_s))) = (ground_z_m, self.start_z_m, self.lowest)
        {
            if start - lowest > FALL_WARNING_M {
                out.push(format!(
                    "agent {id} fell to z = {lowest:.1} m at t = {t_s} s, {:.1} m below its \
                     start, with no ground to stop it (declare one with ground_z_m)",
                    start - lowest
                ));
            }
        }
        out
    }
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> OutputError + '_ {
    move |source| OutputError::Io {
        path: path.to_path_buf(),
        source,
    }
}

impl RunWriter {
    /// Create `dir` (and parents) and open the record files.
    pub fn create(dir: &Path, scenario: &Scenario) -> Result<Self, OutputError> {
        std::fs::create_dir_all(dir).map_err(io_error(dir))?;
        let open = |name: &str, header: &str| -> Result<BufWriter<File>, OutputError> {
            let path = dir.join(name);
            let mut file = BufWriter::new(File::create(&path).map_err(io_error(&path))?);
            writeln!(file, "{header}").map_err(io_error(&path))?;
            Ok(file)
        };
        let n = scenario.agent_count();
        // The run's directory holds the scenario it flew, unless that is where it came from.
        let copy = dir.join(SCENARIO_FILE);
        if !same_file(&scenario.source, &copy) {
            std::fs::copy(&scenario.source, &copy).map_err(io_error(&copy))?;
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            scenario: scenario.clone(),
            trajectory: open(TRAJECTORY_FILE, &TrajectoryColumn::header())?,
            links: open(LINKS_FILE, "t_s,agent_a,agent_b,event,cause")?,
            record_ticks: 0,
            squared_error_sum: vec![0.0; n],
            last_rows: Vec::with_capacity(n),
            min_distance: vec![None; n],
            max_disagreement_m: 0.0,
            link_events: Vec::new(),
            faults: Vec::new(),
            network: Vec::new(),
            handover: None,
            messages: None,
            intervals: None,
            interrupted: false,
            run_warnings: Vec::new(),
            watch: vec![PhysicsWatch::default(); n],
            diverged: None,
            formation: scenario.formation.as_ref().map(|_| FormationWatch::new(n)),
            separation: scenario
                .min_separation_m
                .map(|limit| SeparationWatch::new(limit, n)),
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Also write the run as `run.mcap` (`mcap`), and hand the same messages to `live`.
    pub fn enable_messages(
        &mut self,
        mcap: bool,
        live: Option<Box<dyn MessageTap>>,
    ) -> Result<(), OutputError> {
        if mcap || live.is_some() {
            self.messages = Some(RunMessages::create(&self.dir, &self.scenario, mcap, live)?);
        }
        Ok(())
    }

    /// Follow the agents' interval logs in `timing_dir` as the run goes, for the messages'
    /// timing series (`/timing/intervals`); nothing without [`RunWriter::enable_messages`].
    pub fn follow_interval_logs(&mut self, timing_dir: &Path) {
        if self.messages.is_some() {
            self.intervals = Some(IntervalSeries::new(timing_dir, self.scenario.agent_count()));
        }
    }

    /// Write one record tick: every agent's row, in agent order. Straight into the buffered
    /// file, without a line built first: a fleet's coordinator calls it from its loop.
    pub fn record_tick(&mut self, rows: &[RecordRow]) -> Result<(), OutputError> {
        let Some(first) = rows.first() else {
            return Ok(());
        };
        let t_s = self.scenario.tick_time_s(first.tick);
        let reference = self.scenario.reference_at(t_s);
        for row in rows {
            let s = &row.state.plant.values;
            let file = &mut self.trajectory;
            let written = (|| {
                write!(file, "{t_s},{}", row.agent + 1)?;
                for v in s.iter().chain(&row.state.integral) {
                    write!(file, ",{v}")?;
                }
                writeln!(
                    file,
                    ",{},{}",
                    row.totals.control_effort, row.totals.thrust_saturations
                )
            })();
            written.map_err(|e| io_error(&self.dir.join(TRAJECTORY_FILE))(e))?;
            let dz = self.scenario.formation_offset(row.agent, row.tick)[2];
            self.squared_error_sum[row.agent] += (s[idx::Z] - dz - reference[0]).powi(2);
            self.watch[row.agent].see(t_s, &row.state.plant, self.scenario.ground_z_m);
        }
        for (i, a) in rows.iter().enumerate() {
            for b in &rows[i + 1..] {
                let d = a.state.plant.distance_m(&b.state.plant);
                for agent in [a.agent, b.agent] {
                    let slot = &mut self.min_distance[agent];
                    *slot = Some(slot.map_or(d, |m: f64| m.min(d)));
                }
                if let Some(separation) = &mut self.separation {
                    let agents = self.min_distance.len();
                    separation.see(t_s, a.agent, b.agent, d, agents);
                }
            }
        }
        if let Some(formation) = &mut self.formation {
            formation.see(&self.scenario, rows);
        }
        self.max_disagreement_m = self.max_disagreement_m.max(altitude_spread(rows));
        if let Some(messages) = &mut self.messages {
            messages.record(t_s, rows, reference)?;
            if let Some(intervals) = &mut self.intervals {
                for interval in intervals.read_new(t_s) {
                    messages.interval(t_s, &interval)?;
                }
            }
        }
        self.record_ticks += 1;
        self.last_rows.clear();
        self.last_rows.extend_from_slice(rows);
        Ok(())
    }

    pub fn link_event(&mut self, event: LinkEvent) -> Result<(), OutputError> {
        let path = self.dir.join(LINKS_FILE);
        writeln!(
            self.links,
            "{},{},{},{},{}",
            self.scenario.tick_time_s(event.tick),
            event.agent_a + 1,
            event.agent_b + 1,
            event.event_key(),
            event.cause.key()
        )
        .map_err(io_error(&path))?;
        if let Some(messages) = &mut self.messages {
            let t_s = self.scenario.tick_time_s(event.tick);
            messages.link(t_s, &event)?;
        }
        self.link_events.push(event);
        Ok(())
    }

    /// Say in the summary that the run was cut short.
    pub fn set_interrupted(&mut self) {
        self.interrupted = true;
    }

    /// The run stopped because a state diverged: `outcome` says so, `warnings` say how.
    pub fn set_diverged(&mut self, message: String) {
        self.diverged = Some(message);
    }

    /// What the run could not do as asked (an injected fault another host did not cause, say),
    /// for summary.json's `warnings`.
    pub fn set_run_warnings(&mut self, warnings: &[String]) {
        self.run_warnings = warnings.to_vec();
    }

    /// The faults to report in summary.json.
    pub fn set_faults(&mut self, faults: &[FaultEvent]) {
        self.faults = faults.to_vec();
    }

    /// The change of leader the fleet made, for summary.json.
    pub fn set_handover(&mut self, handover: Option<HandoverSummary>) {
        self.handover = handover;
    }

    /// What the emulated network did, per link, for summary.json.
    pub fn set_network(&mut self, links: Vec<LinkNetworkSummary>) {
        self.network = links;
    }

    /// Push what is buffered to disk.
    pub fn flush(&mut self) -> Result<(), OutputError> {
        let trajectory = self.dir.join(TRAJECTORY_FILE);
        self.trajectory.flush().map_err(io_error(&trajectory))?;
        let links = self.dir.join(LINKS_FILE);
        self.links.flush().map_err(io_error(&links))
    }

    /// Flush the records and write `summary.json`, with `timing` if the run measured any.
    pub fn finish(mut self, timing: Option<TimingReport>) -> Result<Summary, OutputError> {
        self.flush()?;
        let mut summary = self.summary(timing);
        if let Some(messages) = self.messages.take() {
            let end_t_s = self
                .last_rows
                .first()
                .map_or(0.0, |r| self.scenario.tick_time_s(r.tick));
            summary.live = messages.finish(end_t_s, summary.timing.as_ref())?;
        }
        let path = self.dir.join(SUMMARY_FILE);
        let text = serde_json::to_string_pretty(&summary).map_err(|source| OutputError::Json {
            path: path.clone(),
            source,
        })?;
        std::fs::write(&path, text + "\n").map_err(io_error(&path))?;
        Ok(summary)
    }

    /// Each agent's figures at its last record.
    fn agent_summaries(&self) -> Vec<AgentSummary> {
        let scenario = &self.scenario;
        let final_t_s = self
            .last_rows
            .first()
            .map_or(0.0, |r| scenario.tick_time_s(r.tick));
        let reference = scenario.reference_at(final_t_s);
        self.last_rows
            .iter()
            .map(|row| {
                let s = &row.state.plant.values;
                let dz = scenario.formation_offset(row.agent, row.tick)[2];
                AgentSummary {
                    id: row.agent + 1,
                    final_tracking_error_m: (s[idx::Z] - dz - reference[0]).abs(),
                    rms_tracking_error_m: (self.squared_error_sum[row.agent]
                        / self.record_ticks.max(1) as f64)
                        .sqrt(),
                    final_attitude_error_rad: [
                        (s[idx::PHI] - reference[1]).abs(),
                        (s[idx::THETA] - reference[2]).abs(),
                        (s[idx::PSI] - reference[3]).abs(),
                    ],
                    control_effort: row.totals.control_effort,
                    thrust_saturations: row.totals.thrust_saturations,
                    min_distance_to_others_m: self.min_distance[row.agent],
                    min_altitude_m: self.watch[row.agent].lowest.map(|(z, _)| z),
                    final_position_m: row.state.plant.position_m(),
                }
            })
            .collect()
    }

    /// Each pair's losses, per cause, sorted by pair and cause.
    fn link_losses(&self) -> Vec<LinkLossSummary> {
        let scenario = &self.scenario;
        let mut link_losses: Vec<LinkLossSummary> = Vec::new();
        for event in self.link_events.iter().filter(|e| e.lost) {
            let agents = [event.agent_a + 1, event.agent_b + 1];
            let cause = event.cause;
            match link_losses
                .iter_mut()
                .find(|l| l.agents == agents && l.cause == cause)
            {
                Some(loss) => loss.times += 1,
                None => link_losses.push(LinkLossSummary {
                    agents,
                    cause,
                    times: 1,
                    first_s: scenario.tick_time_s(event.tick),
                }),
            }
        }
        link_losses
            .sort_by(|a, b| (a.agents.cmp(&b.agents)).then(a.cause.key().cmp(b.cause.key())));
        link_losses
    }

    fn summary(&self, timing: Option<TimingReport>) -> Summary {
        let scenario = &self.scenario;
        let outcome = if self.diverged.is_some() {
            RunOutcome::Diverged
        } else if self.interrupted {
            RunOutcome::Interrupted
        } else {
            let down = timing.as_ref().map_or(&[][..], |t| &t.agents_down_at_end);
            let missing = timing.as_ref().map_or(0, |t| t.missing_record_rows);
            RunOutcome::judge(&self.faults, down, self.handover.as_ref(), missing)
        };
        let agents = self.agent_summaries();
        let link_losses = self.link_losses();
        // Sorted by pair: each pair lost at least once, once.
        let mut links_lost: Vec<[usize; 2]> = link_losses.iter().map(|l| l.agents).collect();
        links_lost.dedup();
        Summary {
            scenario: scenario.name.clone(),
            source: scenario.source.display().to_string(),
            controller: scenario.law.kind().to_string(),
            agent_count: scenario.agent_count(),
            duration_s: scenario.duration_s,
            loop_rate_hz: scenario.loop_rate_hz,
            record_rate_hz: scenario.record_rate_hz,
            comm_range_m: scenario.comm_range_m,
            record_ticks: self.record_ticks,
            first_link_loss_s: self
                .link_events
                .iter()
                .find(|e| e.lost)
                .map(|e| scenario.tick_time_s(e.tick)),
            links_lost,
            link_losses,
            link_events: self.link_events.len(),
            min_pairwise_distance_m: self.min_distance.iter().flatten().copied().reduce(f64::min),
            final_consensus_disagreement_m: altitude_spread(&self.last_rows),
            max_consensus_disagreement_m: self.max_disagreement_m,
            agents,
            timing,
            faults: self.faults.clone(),
            interrupted: self.interrupted,
            network: self.network.clone(),
            handover: self.handover.clone(),
            outcome,
            scenario_warnings: scenario.warnings.clone(),
            warnings: self
                .diverged
                .iter()
                .cloned()
                .chain(
                    self.watch
                        .iter()
                        .enumerate()
                        .flat_map(|(agent, watch)| watch.warnings(agent + 1, scenario.ground_z_m)),
                )
                .chain(self.run_warnings.iter().cloned())
                .collect(),
            formation: self.formation.as_ref().map(|f| f.summary(scenario)),
            separation: self.separation.as_ref().map(SeparationWatch::summary),
            live: None,
        }
    }
}

fn altitude_spread(rows: &[RecordRow]) -> f64 {
    let altitudes = rows.iter().map(|r| r.state.plant.values[idx::Z]);
    let max = altitudes.clone().fold(f64::NEG_INFINITY, f64::max);
    let min = altitudes.fold(f64::INFINITY, f64::min);
    if rows.is_empty() {
        0.0
    } else {
        max - min
    }
}

/// Write one histogram's percentile distribution in HdrHistogram's `.hgrm` text format.
pub fn write_hgrm(path: &Path, histogram: &hdrhistogram::Histogram<u64>) -> std::io::Result<()> {
    use std::fmt::Write as _;
    let mut text = String::from("       Value     Percentile TotalCount 1/(1-Percentile)\n\n");
    for v in histogram.iter_quantiles(1) {
        let q = v.quantile_iterated_to();
        let inverse = if q < 1.0 {
            format!("{:.2}", 1.0 / (1.0 - q))
        } else {
            "inf".to_string()
        };
        let _ = writeln!(
            text,
            "{:12} {:14.12} {:10} {:>14}",
            v.value_iterated_to(),
            q,
            v.count_since_last_iteration(),
            inverse
        );
    }
    let _ = writeln!(
        text,
        "#[Mean    = {:12.3}, StdDeviation   = {:12.3}]\n#[Max     = {:12}, Total count    = {:12}]",
        histogram.mean(),
        histogram.stdev(),
        histogram.max(),
        histogram.len()
    );
    std::fs::write(path, text)
}

#[cfg(test)]
mod tests {
    use super::TrajectoryColumn;
    use control::plant::{idx, PLANT_STATES};
    use control::vehicle::CHANNELS;

    #[test]
    fn the_trajectory_columns_follow_the_row_as_written() {
        let at = |column| {
            TrajectoryColumn::ALL
                .iter()
                .position(|&c| c == column)
                .expect("listed")
        };
        // A row: time, agent, the plant's state, the integrals, the totals.
        assert_eq!(TrajectoryColumn::ALL.len(), 2 + PLANT_STATES + CHANNELS + 2);
        assert_eq!(at(TrajectoryColumn::X), 2 + idx::X);
        assert_eq!(at(TrajectoryColumn::Z), 2 + idx::Z);
        assert_eq!(at(TrajectoryColumn::Phi), 2 + idx::PHI);
        assert_eq!(at(TrajectoryColumn::Psi), 2 + idx::PSI);
        assert_eq!(at(TrajectoryColumn::XiZ), 2 + PLANT_STATES);
        assert_eq!(
            TrajectoryColumn::header().split(',').count(),
            TrajectoryColumn::ALL.len()
        );
    }
}
