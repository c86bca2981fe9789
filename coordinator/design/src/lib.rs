//! What `coordinator design` prints: eigenvalues of H, min Re, the gains and every
//! closed-loop pole, as text or JSON.

use control::delay_margin::{delay_margin, Crossing, DelayMargin, MAX_AGENTS_FOR_MARGIN};
use control::design::{
    complex_text, largest_multiplier, multiplier_grows, pole_is_unstable, ChannelModel,
    DesignReport, RefusedDesign,
};
use control::network::{DelayConvention, LinkSettings, Loss, OnLoss};
use nalgebra::Complex;
use scenario::laws::LawChoice;
use scenario::{Formation, Scenario, MIN_COMFORTABLE_BANDWIDTH_RATIO};
use serde_json::{json, Value};

fn complex_json(z: &Complex<f64>) -> Value {
    json!([z.re, z.im])
}

/// The delay margins of the scenario's gains on its graph at its loop rate, for both
/// conventions (whatever the scenario's own network is: the margin is what it is compared
/// with).
pub fn margins(scenario: &Scenario) -> [DelayMargin; 2] {
    let model = ChannelModel::double_integrator();
    [DelayConvention::Relative, DelayConvention::Neighbour].map(|convention| {
        delay_margin(
            &scenario.topology,
            &model,
            &scenario.certificate().design,
            convention,
            scenario.dt_s(),
        )
    })
}

pub fn convention_key(convention: DelayConvention) -> &'static str {
    match convention {
        DelayConvention::Relative => "relative",
        DelayConvention::Neighbour => "neighbour",
    }
}

fn crossing_json(crossing: &Option<Crossing>, unit: &str) -> Value {
    match crossing {
        Some(c) => {
            json!({ format!("delay_{unit}"): c.delay, "frequency_rad_s": c.frequency_rad_s })
        }
        None => Value::Null,
    }
}

fn loss_json(loss: &Loss) -> Value {
    match *loss {
        Loss::None => json!({ "kind": "none" }),
        Loss::Bernoulli { p } => json!({ "kind": "bernoulli", "p": p }),
        Loss::GilbertElliott {
            good_to_bad,
            bad_to_good,
        } => json!({
            "kind": "gilbert-elliott",
            "good_to_bad": good_to_bad,
            "bad_to_good": bad_to_good,
            "loss_rate": loss.loss_rate(),
        }),
    }
}

fn link_json(link: &LinkSettings) -> Value {
    json!({
        "delay_ticks": link.delay_ticks,
        "jitter_ticks": link.jitter_ticks,
        "loss": loss_json(&link.loss),
    })
}

/// The scenario's network and the margins, as JSON.
fn network_json(scenario: &Scenario, margins: &[DelayMargin]) -> Value {
    let model = &scenario.network.model;
    let links: Vec<Value> = model
        .links
        .iter()
        .map(|((receiver, sender), link)| {
            let mut value = link_json(link);
            value["from"] = json!(sender + 1);
            value["to"] = json!(receiver + 1);
            value
        })
        .collect();
    let margins: Vec<Value> = margins
        .iter()
        .map(|m| {
            json!({
                "convention": convention_key(m.convention),
                "sampled_ticks": m.sampled_ticks,
                "sampled_ms": m.sampled_ticks.map(|t| t as f64 * 1e3 * scenario.dt_s()),
                "sampled_crossing": crossing_json(&m.sampled_crossing, "ticks"),
                "continuous": crossing_json(&m.continuous, "s"),
                "limiting_mode": m.limiting_mode.map(|(lambda, c)| json!({
                    "eigenvalue": complex_json(&lambda),
                    "delay_s": c.delay,
                    "frequency_rad_s": c.frequency_rad_s,
                })),
            })
        })
        .collect();
    json!({
        "ideal": model.is_ideal(),
        "seed": model.seed,
        "convention": convention_key(model.convention),
        "on_loss": match model.on_loss { OnLoss::Hold => "hold", OnLoss::Drop => "drop" },
        "hold_max_ticks": model.hold_max_ticks,
        "reference_delay_ticks": model.reference_delay_ticks,
        "default_link": link_json(&model.default_link),
        "links": links,
        "rounding": scenario.network.rounding,
        "delay_margins": margins,
    })
}

/// What `design` can say of the law a scenario flies.
#[derive(Debug)]
pub enum LawCertificate {
    /// The paper's law: Proposition 1, the sampled loop and the delay margins of `[gains]`.
    Paper,
    /// Li et al. 2013's followers: their coupling against its least value.
    Li2013,
    /// A registered law that is eq. 20-21 with gains of its own, checked by Proposition 1 and
    /// the sampled loop on the first graph (the text names the slowest pole, or the refusal).
    OwnGains {
        gains: control::channel::ConsensusGains<2>,
        verdict: Result<DesignReport, Box<RefusedDesign>>,
    },
    /// A law with no linear model: nothing here certifies it.
    Uncertified,
}

/// What `design` can certify of `scenario`'s law.
pub fn law_certificate(scenario: &Scenario) -> LawCertificate {
    match &scenario.law {
        LawChoice::Paper => LawCertificate::Paper,
        LawChoice::Li2013(_) => LawCertificate::Li2013,
        LawChoice::Registered(law) => match law.linear_model() {
            Some(gains) if gains == scenario.gains => LawCertificate::Paper,
            Some(gains) => {
                let k = nalgebra::RowDVector::from_row_slice(&[gains.k[0], gains.k[1]]);
                let verdict = control::design::certify(
                    &scenario.topology,
                    &scenario.certificate().design.spectrum(),
                    &ChannelModel::double_integrator(),
                    &k,
                    gains.f,
                    scenario.dt_s(),
                );
                LawCertificate::OwnGains { gains, verdict }
            }
            None => LawCertificate::Uncertified,
        },
    }
}

fn law_json(scenario: &Scenario) -> Value {
    let kind = scenario.law.kind();
    match law_certificate(scenario) {
        LawCertificate::Paper => json!({ "kind": kind, "certified_by": "proposition-1" }),
        LawCertificate::Li2013 => json!({ "kind": kind, "certified_by": "li2013-coupling" }),
        LawCertificate::OwnGains { gains, verdict } => json!({
            "kind": kind,
            "certified_by": verdict.is_ok().then_some("proposition-1"),
            "gains": { "k": [gains.k[0], gains.k[1]], "f": gains.f, "g": gains.g },
            "stable": verdict.is_ok(),
            "refused": verdict.err().map(|refused| refused.to_string()),
        }),
        LawCertificate::Uncertified => json!({ "kind": kind, "certified_by": null }),
    }
}

/// The law's line of the text: what below certifies it, if anything does.
fn law_text(scenario: &Scenario) -> String {
    let kind = scenario.law.kind();
    match law_certificate(scenario) {
        LawCertificate::Paper => {
            format!("law {kind}: eq. 20-21, certified by Proposition 1 below\n\n")
        }
        LawCertificate::Li2013 => format!(
            "law {kind}: Li et al. 2013 followers (their coupling at the end); the leader flies \
             eq. 20-21, certified by Proposition 1 below\n\n"
        ),
        LawCertificate::OwnGains { gains, verdict } => {
            let gains_text = format!(
                "K = [{:.4} {:.4}], F = {:.4}, G = {:.4}",
                gains.k[0], gains.k[1], gains.f, gains.g
            );
            match verdict {
                Ok(report) => format!(
                    "law {kind}: eq. 20-21 with its own gains {gains_text}: stable by \
                     Proposition 1, slowest pole {}; what follows is for `[gains]`\n\n",
                    complex_text(&slowest_pole(&report))
                ),
                Err(refused) => format!(
                    "law {kind}: eq. 20-21 with its own gains {gains_text}: NOT certified: \
                     {refused}\n\n"
                ),
            }
        }
        LawCertificate::Uncertified => format!(
            "law {kind}: cannot be certified here (it has no linear model); what follows is \
             the paper's law with `[gains]`, not this law\n\n"
        ),
    }
}

/// The design of `scenario` as JSON.
pub fn design_json(scenario: &Scenario) -> Value {
    let report: &DesignReport = &scenario.certificate().design;
    let mut value = json!({
        "scenario": scenario.name,
        "agents": scenario.agent_count(),
        "cooperative_leader": scenario.topology.leader_is_cooperative(),
        "h": h_json(report),
        "eigenvalues": report.eigenvalues.iter().map(complex_json).collect::<Vec<_>>(),
        "min_re_eigenvalue": report.min_re_eigenvalue,
        "gains": {
            "k": [scenario.gains.k[0], scenario.gains.k[1]],
            "f": scenario.gains.f,
            "g": scenario.gains.g,
        },
        "designed_from_poles": scenario.design_poles.as_ref()
            .map(|p| p.iter().map(complex_json).collect::<Vec<_>>()),
        "stable": true,
        "loop_rate_hz": 1.0 / scenario.dt_s(),
        "modes": modes_json(report, scenario.dt_s()),
    });
    value["law"] = law_json(scenario);
    value["network"] = network_json(scenario, &margins(scenario));
    value["switches"] = json!(scenario
        .certificate()
        .switch_designs
        .iter()
        .zip(&scenario.graphs.phases()[1..])
        .map(|((at_s, report), (_, graph))| json!({
            "at_s": at_s,
            "leader": graph.leader() + 1,
            "left": graph.left().iter().map(|a| a + 1).collect::<Vec<_>>(),
            "cooperative_leader": graph.leader_is_cooperative(),
            "eigenvalues": report.eigenvalues.iter().map(complex_json).collect::<Vec<_>>(),
            "min_re_eigenvalue": report.min_re_eigenvalue,
            "slowest_pole": complex_json(&slowest_pole(report)),
            "stable": true,
        }))
        .collect::<Vec<_>>());
    value["min_dwell_s"] = json!(scenario
        .graphs
        .min_dwell_ticks(scenario.tick_count())
        .map(|ticks| ticks as f64 * scenario.dt_s()));
    if let Some(formation) = &scenario.formation {
        value["formation"] = formation_json(scenario, formation);
    }
    if let LawChoice::Li2013(li) = &scenario.law {
        value["li2013"] = json!({
            "k": [li.gains.k[0], li.gains.k[1]],
            "coupling": li.gains.coupling,
            "min_coupling": li.min_coupling,
            "rho": li.gains.rho,
            "kappa": li.gains.kappa,
        });
    }
    value
}

/// The position loop of formation flight: its gains, Proposition 1 for them, the inner loop
/// and how much faster it is.
fn formation_json(scenario: &Scenario, formation: &Formation) -> Value {
    json!({
        "max_tilt_deg": formation.position_loop.max_tilt_rad.to_degrees(),
        "attitude_poles": formation.attitude_poles.iter().map(complex_json).collect::<Vec<_>>(),
        "attitude_gains": {
            "k_p": formation.position_loop.attitude.k_p,
            "k_d": formation.position_loop.attitude.k_d,
        },
        "gains": {
            "k": [formation.gains.k[0], formation.gains.k[1]],
            "f": formation.gains.f,
            "g": formation.gains.g,
        },
        "designed_from_poles": formation.design_poles.as_ref()
            .map(|p| p.iter().map(complex_json).collect::<Vec<_>>()),
        "modes": modes_json(&formation.design, scenario.dt_s()),
        "switches": formation.switch_designs.iter().map(|(at_s, report)| json!({
            "at_s": at_s,
            "slowest_pole": complex_json(&slowest_pole(report)),
            "stable": true,
        })).collect::<Vec<_>>(),
        "predicted_settling_s": formation.design.settling_time_s(),
        "bandwidth_ratio": formation.bandwidth_ratio,
        "bandwidth_ratio_wanted": MIN_COMFORTABLE_BANDWIDTH_RATIO,
        "shapes": formation.schedule.shapes().iter().map(|(tick, offsets)| json!({
            "at_s": scenario.tick_time_s(*tick),
            "offsets_m": offsets,
        })).collect::<Vec<_>>(),
    })
}

fn formation_text(scenario: &Scenario, formation: &Formation) -> String {
    let attitude = &formation.position_loop.attitude;
    let poles: Vec<String> = formation.attitude_poles.iter().map(complex_text).collect();
    let mut out = format!(
        "\nformation flight: x and y through roll and pitch (tilt at most {:.1} deg)\n",
        formation.position_loop.max_tilt_rad.to_degrees()
    );
    match &formation.design_poles {
        Some(p) => {
            let p: Vec<String> = p.iter().map(complex_text).collect();
            out.push_str(&format!(
                "  x and y gains placed (eq. 28) from poles {}\n",
                p.join(", ")
            ));
        }
        None => out.push_str("  x and y gains: those of [gains]\n"),
    }
    out.push_str(&format!(
        "  x and y gains: K = [{:.4} {:.4}], F = {:.4}, G = {:.4}; Proposition 1 for them:\n",
        formation.gains.k[0], formation.gains.k[1], formation.gains.f, formation.gains.g
    ));
    for line in modes_text(&formation.design, scenario.dt_s()).lines() {
        out.push_str(&format!("  {line}\n"));
    }
    for (at_s, report) in &formation.switch_designs {
        out.push_str(&format!(
            "  on the graph from {at_s} s: stable, slowest pole {}\n",
            complex_text(&slowest_pole(report))
        ));
    }
    if let Some(settling_s) = formation.design.settling_time_s() {
        out.push_str(&format!(
            "  predicted settling (2 %, 4 / |Re| of the slowest pole; longer than seen when that pole weighs little, as an integral pole does): {settling_s:.1} s\n"
        ));
    }
    let verdict = if formation.bandwidth_ratio >= MIN_COMFORTABLE_BANDWIDTH_RATIO {
        "enough"
    } else {
        "LOW: the position loop will see the attitude lag"
    };
    out.push_str(&format!(
        "  attitude loop: poles {} (k_p = {:.2}, k_d = {:.2}); bandwidth ratio {:.2} (its slowest \
         pole over the position loop's fastest; a cascade wants {MIN_COMFORTABLE_BANDWIDTH_RATIO} \
         or more): {verdict}\n",
        poles.join(", "),
        attitude.k_p,
        attitude.k_d,
        formation.bandwidth_ratio,
    ));
    for (tick, offsets) in formation.schedule.shapes() {
        let places: Vec<String> = offsets
            .iter()
            .enumerate()
            .map(|(i, d)| format!("{}: [{}, {}, {}]", i + 1, d[0], d[1], d[2]))
            .collect();
        out.push_str(&format!(
            "  shape from {} s: {}\n",
            scenario.tick_time_s(*tick),
            places.join(", ")
        ));
    }
    out
}

fn h_json(report: &DesignReport) -> Value {
    let rows: Vec<Vec<f64>> = report
        .h
        .row_iter()
        .map(|row| row.iter().copied().collect())
        .collect();
    json!(rows)
}

/// Each mode's poles (Proposition 1, eq. 27) and its largest tick-to-tick multiplier at the
/// loop's tick, with whether each passes.
fn modes_json(report: &DesignReport, dt_s: f64) -> Vec<Value> {
    let model = ChannelModel::double_integrator();
    report
        .modes
        .iter()
        .map(|mode| {
            let multiplier = largest_multiplier(&model, &report.k, report.f, mode.eigenvalue, dt_s);
            json!({
                "eigenvalue": complex_json(&mode.eigenvalue),
                "poles": mode.poles.iter().map(complex_json).collect::<Vec<_>>(),
                "stable_continuous": !mode.poles.iter().any(pole_is_unstable),
                "largest_multiplier_abs": multiplier.norm(),
                "stable_sampled": !multiplier_grows(&multiplier),
            })
        })
        .collect()
}

/// A refused design as JSON: what was computed, the failing entries flagged, and why.
pub fn refused_json(
    scenario_path: &std::path::Path,
    refused: &RefusedDesign,
    message: &str,
) -> Value {
    let report = &refused.report;
    json!({
        "scenario_file": scenario_path.display().to_string(),
        "stable": false,
        "refused": message,
        "h": h_json(report),
        "eigenvalues": report.eigenvalues.iter().map(complex_json).collect::<Vec<_>>(),
        "min_re_eigenvalue": report.min_re_eigenvalue,
        "gains": { "k": report.k.iter().copied().collect::<Vec<_>>(), "f": report.f },
        "loop_rate_hz": 1.0 / refused.dt_s,
        "modes": modes_json(report, refused.dt_s),
    })
}

fn h_text(report: &DesignReport) -> String {
    let mut out = String::from("H = L + Q (eq. 18-19):\n");
    for row in report.h.row_iter() {
        let cells: Vec<String> = row.iter().map(|v| format!("{v:5}")).collect();
        out.push_str(&format!("  [{}]\n", cells.join(" ")));
    }
    let eigen: Vec<String> = report.eigenvalues.iter().map(complex_text).collect();
    out.push_str(&format!(
        "\neigenvalues of H: {}\nmin Re(lambda) = {:.4}\n\n",
        eigen.join(", "),
        report.min_re_eigenvalue
    ));
    out
}

/// The pole table: each mode's closed-loop poles (Proposition 1, eq. 27) and its largest
/// tick-to-tick multiplier |z| at the loop rate, an entry that fails marked with `<-`.
fn modes_text(report: &DesignReport, dt_s: f64) -> String {
    let model = ChannelModel::double_integrator();
    let rate_hz = 1.0 / dt_s;
    let mut out = format!(
        "closed-loop poles per eigenvalue (Proposition 1, eq. 27), and the largest tick-to-tick \
         multiplier |z| of the loop sampled at {rate_hz} Hz (stable below 1):\n"
    );
    for mode in &report.modes {
        let poles: Vec<String> = mode
            .poles
            .iter()
            .map(|p| {
                if pole_is_unstable(p) {
                    format!("{} <- Re >= 0", complex_text(p))
                } else {
                    complex_text(p)
                }
            })
            .collect();
        let multiplier = largest_multiplier(&model, &report.k, report.f, mode.eigenvalue, dt_s);
        out.push_str(&format!(
            "  lambda = {:>16}: {}; |z| = {}{}\n",
            complex_text(&mode.eigenvalue),
            poles.join(", "),
            modulus_text(multiplier.norm()),
            if multiplier_grows(&multiplier) {
                format!(" <- grows from tick to tick at {rate_hz} Hz")
            } else {
                String::new()
            }
        ));
    }
    out
}

/// |z| to six places, or as 1 minus a small number where six places would round a decaying
/// mode (a slow integral pole at a fast rate) up to 1.
fn modulus_text(modulus: f64) -> String {
    if modulus < 1.0 && 1.0 - modulus < 5e-7 {
        format!("1 - {:.1e}", 1.0 - modulus)
    } else {
        format!("{modulus:.6}")
    }
}

/// A refused design as a readable text: H, its eigenvalues, the gains and the pole table with
/// the failing entries marked (the refusal itself is the error the caller prints).
pub fn refused_text(scenario_path: &std::path::Path, refused: &RefusedDesign) -> String {
    let report = &refused.report;
    let k: Vec<String> = report.k.iter().map(|v| format!("{v:.4}")).collect();
    format!(
        "scenario file {} (design refused)\n\n{}gains: K = [{}], F = {:.4}\n\n{}",
        scenario_path.display(),
        h_text(report),
        k.join(" "),
        report.f,
        modes_text(report, refused.dt_s)
    )
}

/// The design of `scenario` as a readable text.
pub fn design_text(scenario: &Scenario) -> String {
    let report = &scenario.certificate().design;
    let mut out = String::new();
    let topology = &scenario.topology;
    out.push_str(&format!(
        "scenario {} ({} agents, {} leader)\n\n",
        scenario.name,
        scenario.agent_count(),
        if topology.leader_is_cooperative() {
            "cooperative"
        } else {
            "non-cooperative"
        }
    ));
    out.push_str(&law_text(scenario));
    out.push_str(&h_text(report));
    if let Some(poles) = &scenario.design_poles {
        let p: Vec<String> = poles.iter().map(complex_text).collect();
        out.push_str(&format!(
            "gains placed (eq. 28) from poles {}\n",
            p.join(", ")
        ));
    }
    out.push_str(&format!(
        "gains: K = [{:.4} {:.4}], F = {:.4}, G = {:.4}\n\n",
        scenario.gains.k[0], scenario.gains.k[1], scenario.gains.f, scenario.gains.g
    ));
    out.push_str(&modes_text(report, scenario.dt_s()));
    out.push_str(&format!(
        "\nstable: every pole has Re < 0, and every mode decays from tick to tick at {} Hz\n",
        1.0 / scenario.dt_s()
    ));
    out.push_str(&switches_text(scenario));
    if let Some(formation) = &scenario.formation {
        out.push_str(&formation_text(scenario, formation));
    }
    out.push_str(&network_text(scenario, &margins(scenario)));
    if let LawChoice::Li2013(li) = &scenario.law {
        out.push_str(&format!(
            "\nLi et al. 2013 followers: K = [{:.4} {:.4}] (Riccati), c = {:.4} (>= {:.4}), rho = {}, kappa = {}\n",
            li.gains.k[0], li.gains.k[1], li.gains.coupling, li.min_coupling, li.gains.rho, li.gains.kappa
        ));
    }
    out
}

fn link_text(link: &LinkSettings, dt_ms: f64) -> String {
    let delay = link.delay_ticks as f64 * dt_ms;
    let mut text = match link.jitter_ticks {
        0 => format!("delay {} ticks ({delay} ms)", link.delay_ticks),
        _ => format!(
            "delay {}..{} ticks ({delay}..{} ms)",
            link.delay_ticks,
            link.max_delay_ticks(),
            link.max_delay_ticks() as f64 * dt_ms
        ),
    };
    text.push_str(&match link.loss {
        Loss::None => ", no loss".to_string(),
        Loss::Bernoulli { p } => format!(", Bernoulli loss p = {p}"),
        Loss::GilbertElliott {
            good_to_bad,
            bad_to_good,
        } => format!(
            ", Gilbert-Elliott bursts (good->bad {good_to_bad}, bad->good {bad_to_good}: mean \
             burst {:.1} ticks, loss rate {:.4})",
            1.0 / bad_to_good,
            link.loss.loss_rate()
        ),
    });
    text
}

/// The scenario's network and the delay margins, as text.
fn network_text(scenario: &Scenario, margins: &[DelayMargin]) -> String {
    let model = &scenario.network.model;
    let dt_ms = 1e3 * scenario.dt_s();
    let mut out = String::from("\nnetwork: ");
    if model.is_ideal() {
        out.push_str("ideal (every state arrives at once)\n");
    } else {
        out.push_str(&format!(
            "{} convention, on loss {}, seed {}\n  every link: {}\n",
            convention_key(model.convention),
            match model.on_loss {
                OnLoss::Hold => format!("hold the last state up to {} ticks", model.hold_max_ticks),
                OnLoss::Drop => "drop the term".to_string(),
            },
            model.seed,
            link_text(&model.default_link, dt_ms)
        ));
        for ((receiver, sender), link) in &model.links {
            out.push_str(&format!(
                "  link {} -> {}: {}\n",
                sender + 1,
                receiver + 1,
                link_text(link, dt_ms)
            ));
        }
        if model.reference_delay_ticks > 0 {
            out.push_str(&format!(
                "  the reference reaches the leader {} ticks late\n",
                model.reference_delay_ticks
            ));
        }
    }
    for note in &scenario.network.rounding {
        out.push_str(&format!("  note: {note}\n"));
    }
    out.push_str(&format!(
        "\ndelay margins (the same delay on every link, at {} Hz):\n",
        scenario.loop_rate_hz
    ));
    if scenario.agent_count() > MAX_AGENTS_FOR_MARGIN {
        out.push_str(&format!(
            "  the fleet's own margin is computed for up to {MAX_AGENTS_FOR_MARGIN} agents\n"
        ));
    }
    for margin in margins {
        let sampled = match (margin.sampled_ticks, margin.sampled_crossing) {
            (Some(ticks), Some(c)) => format!(
                "sampled {ticks} ticks ({:.1} ms; a root crosses at {:.2} ticks, {:.3} rad/s)",
                ticks as f64 * dt_ms,
                c.delay,
                c.frequency_rad_s
            ),
            _ => "sampled: no crossing found".to_string(),
        };
        let continuous = match margin.continuous {
            Some(c) => format!(
                "continuous {:.1} ms ({:.3} rad/s)",
                c.delay * 1e3,
                c.frequency_rad_s
            ),
            None => "continuous: no crossing found".to_string(),
        };
        out.push_str(&format!(
            "  {:<9} x_i{} - x_j(t - tau): {sampled}; {continuous}\n",
            convention_key(margin.convention),
            match margin.convention {
                DelayConvention::Relative => "(t - tau)",
                DelayConvention::Neighbour => "(t)",
            }
        ));
    }
    if let Some((lambda, c)) = margins.first().and_then(|m| m.limiting_mode) {
        out.push_str(&format!(
            "  limiting eigenvalue of H: {} (with every term of H delayed its mode alone \
             allows {:.1} ms, at {:.3} rad/s)\n",
            complex_text(&lambda),
            c.delay * 1e3,
            c.frequency_rad_s
        ));
    }
    let worst_delay = model.max_delay_ticks();
    if worst_delay > 0 {
        let own = margins.iter().find(|m| m.convention == model.convention);
        if let Some(ticks) = own.and_then(|m| m.sampled_ticks) {
            out.push_str(&format!(
                "  this scenario's largest link delay, {worst_delay} ticks, is {} the {} margin\n",
                if u64::from(worst_delay) <= ticks {
                    "within"
                } else {
                    "BEYOND"
                },
                convention_key(model.convention)
            ));
        }
    }
    out
}

/// The closed-loop pole nearest the imaginary axis over every mode: the slowest decay.
fn slowest_pole(report: &DesignReport) -> Complex<f64> {
    report
        .modes
        .iter()
        .flat_map(|m| m.poles.iter().copied())
        .max_by(|a, b| a.re.total_cmp(&b.re))
        .unwrap_or_default()
}

/// The switched-to graphs, each checked with the gains, and the dwell time between switches.
fn switches_text(scenario: &Scenario) -> String {
    if scenario.certificate().switch_designs.is_empty() {
        return String::new();
    }
    let mut out = String::from("\ntopology switches (each graph with the same gains):\n");
    let phases = &scenario.graphs.phases()[1..];
    for ((at_s, report), (_, graph)) in scenario.certificate().switch_designs.iter().zip(phases) {
        let eigen: Vec<String> = report.eigenvalues.iter().map(complex_text).collect();
        let left: Vec<String> = graph.left().iter().map(|a| (a + 1).to_string()).collect();
        out.push_str(&format!(
            "  from {at_s} s: leader agent {}{}, {}, eigenvalues of H {}, min Re {:.4}; stable \
             (slowest pole {})\n",
            graph.leader() + 1,
            if left.is_empty() {
                String::new()
            } else {
                format!(" (agents {} left)", left.join(", "))
            },
            if graph.leader_is_cooperative() {
                "cooperative"
            } else {
                "non-cooperative"
            },
            eigen.join(", "),
            report.min_re_eigenvalue,
            complex_text(&slowest_pole(report)),
        ));
    }
    if let Some(ticks) = scenario.graphs.min_dwell_ticks(scenario.tick_count()) {
        let dwell_s = ticks as f64 * scenario.dt_s();
        let slowest = std::iter::once(&scenario.certificate().design)
            .chain(scenario.certificate().switch_designs.iter().map(|(_, r)| r))
            .map(|r| -slowest_pole(r).re)
            .fold(f64::INFINITY, f64::min);
        out.push_str(&format!(
            "  shortest dwell {dwell_s} s; the slowest pole's time constant is {:.1} s{}\n",
            1.0 / slowest,
            if dwell_s * slowest < 1.0 {
                ": each graph being stable does not by itself make the switching stable"
            } else {
                ""
            }
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario(file: &str) -> Scenario {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../scenarios")
            .join(file);
        Scenario::load(&path).unwrap_or_else(|e| panic!("{file}: {e}"))
    }

    /// The text and the JSON are two views of one design: the same H, gains and certificate.
    #[test]
    fn the_text_and_the_json_report_the_same_design() {
        let case2 = scenario("paper-case2-cooperative.toml");
        let json = design_json(&case2);
        let text = design_text(&case2);
        assert_eq!(json["agents"], 5);
        assert_eq!(json["cooperative_leader"], true);
        assert!(text.starts_with("scenario paper-case2-cooperative (5 agents, cooperative leader)"));
        let eigenvalues = json["eigenvalues"].as_array().expect("eigenvalues");
        assert_eq!(eigenvalues.len(), 5);
        for (z, value) in case2
            .certificate()
            .design
            .eigenvalues
            .iter()
            .zip(eigenvalues)
        {
            assert_eq!(value, &json!([z.re, z.im]));
            assert!(text.contains(&complex_text(z)), "{z} in\n{text}");
        }
        // Proposition 1 needs every eigenvalue of H in the right half plane.
        let min_re = json["min_re_eigenvalue"].as_f64().expect("min Re");
        assert!(min_re > 0.0);
        assert!(text.contains(&format!("min Re(lambda) = {min_re:.4}")));
        let k = &case2.gains.k;
        assert_eq!(json["gains"]["k"], json!([k[0], k[1]]));
        assert!(
            text.contains(&format!("K = [{:.4} {:.4}]", k[0], k[1])),
            "{text}"
        );
        assert_eq!(json["loop_rate_hz"], 1.0 / case2.dt_s());
    }

    #[test]
    fn both_delay_conventions_have_a_margin() {
        let case2 = scenario("paper-case2-cooperative.toml");
        let json = design_json(&case2);
        let reported = json["network"]["delay_margins"]
            .as_array()
            .expect("margins");
        let conventions: Vec<&str> = reported
            .iter()
            .map(|m| m["convention"].as_str().expect("convention"))
            .collect();
        assert_eq!(conventions, ["relative", "neighbour"]);
        for (margin, computed) in reported.iter().zip(margins(&case2)) {
            assert_eq!(margin["sampled_ticks"], json!(computed.sampled_ticks));
            assert!(computed.sampled_ticks.is_some_and(|ticks| ticks > 0));
        }
        assert_eq!(json["network"]["ideal"], true);
        assert!(design_text(&case2).contains("\nnetwork: ideal"));
    }

    /// What a scenario adds to the paper's design gets its own part of the report: the
    /// non-cooperative leader, the switches, the formation's position loop, Li et al.'s gains.
    #[test]
    fn each_scenario_kind_gets_its_part_of_the_report() {
        let noncooperative = scenario("paper-case2-noncooperative.toml");
        assert_eq!(design_json(&noncooperative)["cooperative_leader"], false);
        assert!(design_text(&noncooperative).contains("non-cooperative leader"));

        let switch = scenario("paper-case2-switch.toml");
        let switches = design_json(&switch)["switches"].clone();
        assert_eq!(
            switches.as_array().map(Vec::len),
            Some(switch.certificate().switch_designs.len())
        );
        assert!(!switch.certificate().switch_designs.is_empty());
        assert!(design_text(&switch).contains("topology switches"));

        let formation = scenario("formation-v-cooperative.toml");
        assert!(design_json(&formation)["formation"].is_object());
        assert!(design_text(&formation).contains("\nformation flight: x and y"));
        assert!(design_json(&scenario("paper-case2-cooperative.toml"))
            .get("formation")
            .is_none());

        let li2013 = scenario("paper-case2-li2013.toml");
        let li = &design_json(&li2013)["li2013"];
        let coupling = li["coupling"].as_f64().expect("coupling");
        assert!(coupling >= li["min_coupling"].as_f64().expect("min coupling"));
        assert!(design_text(&li2013).contains("Li et al. 2013 followers"));
    }
}
