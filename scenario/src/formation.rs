//! `[formation]`: formation flight, x and y reached through the attitude (not in the paper,
//! which names formation control as what its law is the foundation for).
//!
//! ```toml
//! [formation]
//! max_tilt_deg = 25.0                        # the most the thrust tilts from the vertical
//! attitude_poles = [[-24, 16], [-24, -16]]   # the inner roll and pitch loop
//! [formation.gains]                          # x and y; default: `[gains]`
//! poles = [[-0.6, 0.4], [-0.6, -0.4], [-0.3, 0]]
//! [[formation.shape]]                        # from at_s on, these offsets (agent order)
//! at_s = 60.0
//! offsets_m = [[0, 0, 0], [-1, 1, 0], ...]
//! ```
//!
//! Each agent's first offset is `formation_offset_m` in its `[[agents]]` entry.

use nalgebra::{Complex, DMatrix, RowDVector, RowVector2};
use serde::Deserialize;

use control::channel::ConsensusGains;
use control::design::{self, ChannelModel, DesignReport, Spectrum};
use control::position::{
    bandwidth_ratio, AttitudeTracking, FormationSchedule, PositionLoop, Shape,
};
use control::topology::{Topology, TopologySchedule};

use crate::check::{Checker, ScenarioError, Seg};
use crate::file::RawGains;

/// The tilt a formation may ask for when the file does not say.
const DEFAULT_MAX_TILT_DEG: f64 = 25.0;
/// Below this ratio of inner to outer bandwidth the scenario warns: the position loop then
/// sees the attitude lag behind what it asks.
pub const MIN_COMFORTABLE_BANDWIDTH_RATIO: f64 = 5.0;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawFormation {
    max_tilt_deg: Option<f64>,
    attitude_poles: Vec<[f64; 2]>,
    gains: Option<RawGains>,
    #[serde(default)]
    shape: Vec<RawShape>,
}

/// `[[formation.shape]]`: from `at_s` on, the agents fly at these offsets.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawShape {
    at_s: f64,
    offsets_m: Vec<[f64; 3]>,
}

/// Formation flight as the scenario sets it, with its design.
#[derive(Debug, Clone)]
pub struct Formation {
    pub position_loop: PositionLoop,
    /// The inner loop's poles, as given.
    pub attitude_poles: [Complex<f64>; 2],
    /// The consensus gains of the x and y channels.
    pub gains: ConsensusGains<2>,
    /// Proposition 1 for the x and y gains on the first graph.
    pub design: DesignReport,
    /// ... and on each switched-to graph, with its start time.
    pub switch_designs: Vec<(f64, DesignReport)>,
    /// The poles the x and y gains were placed from, if any.
    pub design_poles: Option<Vec<Complex<f64>>>,
    /// The inner loop's slowest pole over the position loop's fastest, on every graph.
    pub bandwidth_ratio: f64,
    /// Every agent's offset over the run.
    pub schedule: FormationSchedule,
}

/// What [`Checker::formation`] needs from the rest of the file.
pub(crate) struct FormationContext<'a> {
    pub graphs: &'a TopologySchedule,
    pub topology: &'a Topology,
    /// H and its eigenvalues on `topology`, then on each graph `graphs` switches to, as the
    /// rest of the file found them.
    pub spectrum: &'a Spectrum,
    pub switch_spectra: &'a [Spectrum],
    /// The scenario's `[gains]`, the x and y channels' when `[formation.gains]` is absent.
    pub gains: ConsensusGains<2>,
    pub gains_poles: Option<Vec<Complex<f64>>>,
    pub initial_offsets: Vec<[f64; 3]>,
    pub duration_s: f64,
    pub loop_rate_hz: f64,
    pub max_tilt_from_vehicle_rad: f64,
}

impl Checker<'_> {
    pub(crate) fn formation(
        &self,
        raw: &RawFormation,
        context: FormationContext,
        warnings: &mut Vec<String>,
    ) -> Result<Formation, ScenarioError> {
        use Seg::Key;
        let dt_s = 1.0 / context.loop_rate_hz;
        let max_tilt_deg = raw.max_tilt_deg.unwrap_or(DEFAULT_MAX_TILT_DEG);
        let tilt_key = [Key("formation"), Key("max_tilt_deg")];
        let max_tilt_rad = self.positive(&tilt_key, max_tilt_deg)?.to_radians();
        if max_tilt_rad >= context.max_tilt_from_vehicle_rad {
            return Err(self.error(
                &tilt_key,
                format!(
                    "must be below the {:.1} deg at which the thrust law saturates \
                     ([vehicle] min_tilt_cos)",
                    context.max_tilt_from_vehicle_rad.to_degrees()
                ),
            ));
        }

        let poles_key = [Key("formation"), Key("attitude_poles")];
        let attitude_poles = self.attitude_poles(&poles_key, &raw.attitude_poles)?;
        let attitude = AttitudeTracking::from_poles(attitude_poles);
        self.check_sampled_attitude(&poles_key, &attitude, &attitude_poles, dt_s)?;

        let model = ChannelModel::double_integrator();
        let gains_table = [Key("formation"), Key("gains")];
        let (gains, design_poles) = match &raw.gains {
            Some(raw_gains) => {
                let (k, f, poles) = self.gains(
                    &gains_table,
                    raw_gains,
                    &model,
                    context.spectrum.min_re_eigenvalue,
                )?;
                let g = match raw_gains.g {
                    Some(g) => self.finite(&[Key("formation"), Key("gains"), Key("g")], [g])?[0],
                    None => k[0],
                };
                let gains = ConsensusGains {
                    k: RowVector2::new(k[0], k[1]),
                    f,
                    g,
                };
                (gains, poles)
            }
            None => (context.gains, context.gains_poles.clone()),
        };
        let k_row = RowDVector::from_row_slice(&[gains.k[0], gains.k[1]]);
        let certify = |graph: &Topology, spectrum: &Spectrum, prefix: String| {
            design::certify(graph, spectrum, &model, &k_row, gains.f, dt_s)
                .map_err(|refused| self.refused(&gains_table, prefix, refused))
        };
        let design = certify(
            context.topology,
            context.spectrum,
            "the x and y channels: ".to_string(),
        )?;
        let mut switch_designs = Vec::new();
        for ((start_tick, graph), spectrum) in context.graphs.phases()[1..]
            .iter()
            .zip(context.switch_spectra)
        {
            let at_s = *start_tick as f64 * dt_s;
            let report = certify(
                graph,
                spectrum,
                format!("the x and y channels on the graph from {at_s} s: "),
            )?;
            switch_designs.push((at_s, report));
        }
        let outer: Vec<Complex<f64>> = std::iter::once(&design)
            .chain(switch_designs.iter().map(|(_, d)| d))
            .flat_map(|d| d.poles())
            .collect();
        let ratio = self.check_bandwidth(&poles_key, &attitude_poles, &outer, warnings)?;
        let changes = self.shape_changes(raw, &context)?;
        Ok(Formation {
            position_loop: PositionLoop {
                attitude,
                max_tilt_rad,
            },
            attitude_poles,
            gains,
            design,
            switch_designs,
            design_poles,
            bandwidth_ratio: ratio,
            schedule: FormationSchedule::new(context.initial_offsets, changes),
        })
    }

    /// The attitude loop's slowest pole over the position loop's fastest (`outer`, on every
    /// graph): refused at 1 or less, warned below a comfortable cascade's ratio.
    fn check_bandwidth(
        &self,
        poles_key: &[Seg],
        attitude_poles: &[Complex<f64>; 2],
        outer: &[Complex<f64>],
        warnings: &mut Vec<String>,
    ) -> Result<f64, ScenarioError> {
        let ratio = bandwidth_ratio(attitude_poles, outer).unwrap_or(f64::INFINITY);
        if ratio <= 1.0 {
            return Err(self.error(
                poles_key,
                format!(
                    "the attitude loop must be faster than the position loop it serves: its \
                     slowest pole is {ratio:.2} times the position loop's fastest \
                     (a cascade wants {MIN_COMFORTABLE_BANDWIDTH_RATIO} or more)"
                ),
            ));
        }
        if ratio < MIN_COMFORTABLE_BANDWIDTH_RATIO {
            warnings.push(
                self.error(
                    poles_key,
                    format!(
                        "the attitude loop is only {ratio:.2} times faster than the position \
                         loop (a cascade wants {MIN_COMFORTABLE_BANDWIDTH_RATIO} or more): \
                         the position loop will see the attitude lag"
                    ),
                )
                .to_string(),
            );
        }
        Ok(ratio)
    }

    /// `[[formation.shape]]`: each shape's start tick and offsets, in order within the run.
    fn shape_changes(
        &self,
        raw: &RawFormation,
        context: &FormationContext,
    ) -> Result<Vec<Shape>, ScenarioError> {
        use Seg::{Index, Key};
        let agents = context.initial_offsets.len();
        let mut changes = Vec::with_capacity(raw.shape.len());
        let mut previous_s = 0.0;
        for (i, shape) in raw.shape.iter().enumerate() {
            let key = |name| [Key("formation"), Key("shape"), Index(i), Key(name)];
            let at_s = shape.at_s;
            if !(at_s.is_finite() && at_s > previous_s && at_s < context.duration_s) {
                return Err(self.error(
                    &key("at_s"),
                    format!(
                        "must lie after the previous shape ({previous_s} s) and before the \
                         end of the run ({} s), got {at_s}",
                        context.duration_s
                    ),
                ));
            }
            previous_s = at_s;
            if shape.offsets_m.len() != agents {
                return Err(self.error(
                    &key("offsets_m"),
                    format!(
                        "needs one [dx, dy, dz] per agent ({agents}), got {}",
                        shape.offsets_m.len()
                    ),
                ));
            }
            for offset in &shape.offsets_m {
                self.finite(&key("offsets_m"), *offset)?;
            }
            let tick = (at_s * context.loop_rate_hz).round() as u64;
            changes.push((tick, shape.offsets_m.clone()));
        }
        Ok(changes)
    }

    /// Two poles in the open left half-plane, a conjugate pair or two real ones.
    fn attitude_poles(
        &self,
        key: &[Seg],
        given: &[[f64; 2]],
    ) -> Result<[Complex<f64>; 2], ScenarioError> {
        let poles: Vec<Complex<f64>> = given
            .iter()
            .map(|[re, im]| Complex::new(*re, *im))
            .collect();
        let [a, b] = poles[..] else {
            return Err(self.error(
                key,
                format!(
                    "needs two poles (the roll and pitch loops are double integrators), got {}",
                    poles.len()
                ),
            ));
        };
        if poles
            .iter()
            .any(|p| !(p.re.is_finite() && p.im.is_finite()))
        {
            return Err(self.error(key, "must be finite"));
        }
        if (a + b).im.abs() > 1e-9 || (a * b).im.abs() > 1e-9 * (a * b).norm().max(1.0) {
            return Err(self.error(
                key,
                "must be a conjugate pair or two real poles, so that the gains are real",
            ));
        }
        if let Some(bad) = poles.iter().find(|p| p.re >= 0.0) {
            return Err(self.error(
                key,
                format!(
                    "pole {} is not in the left half-plane: the attitude would not follow",
                    design::complex_text(bad)
                ),
            ));
        }
        Ok([a, b])
    }

    /// The inner loop sampled at `dt_s` (RK4 over a held input, as the agents step): refuse
    /// poles so fast that it grows from tick to tick.
    fn check_sampled_attitude(
        &self,
        key: &[Seg],
        attitude: &AttitudeTracking,
        poles: &[Complex<f64>; 2],
        dt_s: f64,
    ) -> Result<(), ScenarioError> {
        let model = ChannelModel::double_integrator();
        let (a, b) = design::rk4_held_input(&model, dt_s);
        let feedback = DMatrix::from_row_slice(1, 2, &[attitude.k_p, attitude.k_d]);
        let closed = a - b * feedback;
        let largest = design::eigenvalues(&closed)
            .iter()
            .map(|m| m.norm())
            .fold(0.0, f64::max);
        if largest >= 1.0 {
            return Err(self.error(
                key,
                format!(
                    "poles {} and {} are too fast for the loop at {} Hz: sampled, the attitude \
                     loop grows by {largest:.3} per tick",
                    design::complex_text(&poles[0]),
                    design::complex_text(&poles[1]),
                    1.0 / dt_s
                ),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use crate::{Scenario, ScenarioError};
    use std::path::Path;

    /// Two agents on a star whose leader hears nobody (H's eigenvalues both 1).
    const FORMATION: &str = r#"
duration_s = 30.0
[topology]
preset = "star"
cooperative_leader = false
[gains]
poles = [[-1.2, 0.8], [-1.2, -0.8], [-0.6, 0.0]]
[formation]
attitude_poles = [[-30.0, 20.0], [-30.0, -20.0]]
[[formation.shape]]
at_s = 10.0
offsets_m = [[0.0, 0.0, 0.0], [0.0, 2.0, 0.0]]
[[reference.x]]
kind = "ramp"
slope = 0.3
[[agents]]
id = 1
[[agents]]
id = 2
position_m = [-1.5, 0.0, 0.0]
formation_offset_m = [-1.5, 0.0, 0.0]
"#;

    fn load(text: &str) -> Result<Scenario, ScenarioError> {
        Scenario::from_toml(Path::new("test.toml"), text)
    }

    fn refusal(text: &str) -> String {
        load(text).expect_err("refused").to_string()
    }

    #[test]
    fn a_formation_resolves_its_loop_its_design_and_its_shapes() {
        let scenario = load(FORMATION).expect("valid");
        let formation = scenario.formation.as_ref().expect("formation");
        assert_eq!(formation.position_loop.attitude.k_p, 1300.0);
        assert_eq!(formation.position_loop.attitude.k_d, 60.0);
        assert!((formation.position_loop.max_tilt_rad.to_degrees() - 25.0).abs() < 1e-9);
        // Slowest attitude pole |-30 + 20i| over the position loop's fastest |-1.2 + 0.8i|.
        assert!((formation.bandwidth_ratio - 25.0).abs() < 1e-6);
        assert_eq!(scenario.formation_offset(1, 0), [-1.5, 0.0, 0.0]);
        assert_eq!(scenario.formation_offset(1, 9_999), [-1.5, 0.0, 0.0]);
        assert_eq!(scenario.formation_offset(1, 10_000), [0.0, 2.0, 0.0]);
        let config = scenario.agent_config(1);
        assert!(config.position.is_some());
        assert!(scenario.warnings.is_empty(), "{:?}", scenario.warnings);
    }

    #[test]
    fn x_and_y_without_a_formation_are_refused_at_their_key() {
        let without = FORMATION
            .replace("[formation]\nattitude_poles = [[-30.0, 20.0], [-30.0, -20.0]]\n", "")
            .replace(
                "[[formation.shape]]\nat_s = 10.0\noffsets_m = [[0.0, 0.0, 0.0], [0.0, 2.0, 0.0]]\n",
                "",
            );
        let err = refusal(&without);
        assert!(
            err.starts_with("test.toml:8: `reference.x`") && err.contains("[formation]"),
            "{err}"
        );
        let offset_only = without.replace("[[reference.x]]\nkind = \"ramp\"\nslope = 0.3\n", "");
        let err = refusal(&offset_only);
        assert!(
            err.contains("`agents[1].formation_offset_m`") && err.contains("[formation]"),
            "{err}"
        );
    }

    #[test]
    fn roll_and_pitch_references_are_refused_in_formation_flight() {
        let text = format!("{FORMATION}\n[[reference.phi]]\nkind = \"step\"\nvalue = 0.1\n");
        let err = refusal(&text);
        assert!(
            err.contains("`reference.phi`") && err.contains("position loop"),
            "{err}"
        );
    }

    #[test]
    fn an_attitude_loop_no_faster_than_the_position_loop_is_refused() {
        let slow = FORMATION.replace(
            "attitude_poles = [[-30.0, 20.0], [-30.0, -20.0]]",
            "attitude_poles = [[-1.0, 0.5], [-1.0, -0.5]]",
        );
        let err = refusal(&slow);
        assert!(
            err.contains("`formation.attitude_poles`") && err.contains("faster"),
            "{err}"
        );
        // Faster, but less than five times: flown, with a warning.
        let close = FORMATION.replace(
            "attitude_poles = [[-30.0, 20.0], [-30.0, -20.0]]",
            "attitude_poles = [[-3.0, 2.0], [-3.0, -2.0]]",
        );
        let scenario = load(&close).expect("flown");
        assert!(
            scenario
                .warnings
                .iter()
                .any(|w| w.contains("only 2.50 times")),
            "{:?}",
            scenario.warnings
        );
    }

    #[test]
    fn attitude_poles_beyond_the_loop_rate_are_refused_naming_the_rate() {
        let fast = FORMATION.replace(
            "attitude_poles = [[-30.0, 20.0], [-30.0, -20.0]]",
            "attitude_poles = [[-4000.0, 0.0], [-5000.0, 0.0]]",
        );
        let err = refusal(&fast);
        assert!(
            err.contains("`formation.attitude_poles`") && err.contains("1000 Hz"),
            "{err}"
        );
        for (poles, wanted) in [
            ("[[-30.0, 20.0]]", "two poles"),
            ("[[-30.0, 20.0], [-30.0, 20.0]]", "conjugate"),
            ("[[3.0, 0.0], [-30.0, 0.0]]", "left half-plane"),
        ] {
            let text = FORMATION.replace("[[-30.0, 20.0], [-30.0, -20.0]]", poles);
            let err = refusal(&text);
            assert!(err.contains(wanted), "{poles}: {err}");
        }
    }

    #[test]
    fn shapes_must_give_every_agent_a_place_in_time_order() {
        let short = FORMATION.replace(
            "offsets_m = [[0.0, 0.0, 0.0], [0.0, 2.0, 0.0]]",
            "offsets_m = [[0.0, 0.0, 0.0]]",
        );
        let err = refusal(&short);
        assert!(
            err.contains("`formation.shape[0].offsets_m`")
                && err.contains("one [dx, dy, dz] per agent (2)"),
            "{err}"
        );
        let late = FORMATION.replace("at_s = 10.0", "at_s = 40.0");
        let err = refusal(&late);
        assert!(err.contains("`formation.shape[0].at_s`"), "{err}");
        let tilted = FORMATION.replace("[formation]\n", "[formation]\nmax_tilt_deg = 70.0\n");
        let err = refusal(&tilted);
        assert!(
            err.contains("`formation.max_tilt_deg`") && err.contains("60.0 deg"),
            "{err}"
        );
    }

    #[test]
    fn the_li2013_controller_flies_no_formation() {
        let text = FORMATION.replace(
            "duration_s = 30.0",
            "duration_s = 30.0\n[law]\nkind = \"li2013\"",
        );
        let err = refusal(&text);
        assert!(
            err.contains("`formation`") && err.contains("consensus"),
            "{err}"
        );
    }
}
