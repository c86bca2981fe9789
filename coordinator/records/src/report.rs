//! A finished run for people: `coordinator report`'s tables and `coordinator compare`'s
//! figures side by side.

use comm_range::LinkCause;
use serde::Serialize;
use std::path::PathBuf;

use crate::reader::RunDir;
use crate::summary::{AgentSummary, LiveSummary, Summary};
use crate::tables::timing_table;

fn number(value: Option<f64>, digits: usize) -> String {
    value.map_or("-".to_string(), |v| format!("{v:.digits$}"))
}

/// `coordinator report`: the run's summary as tables.
pub fn report_text(run: &RunDir) -> String {
    let s = &run.summary;
    let mut out = format!(
        "run {}: scenario `{}`, {} agents, {} s at {} Hz, law {}\n",
        run.dir.display(),
        s.scenario,
        s.agent_count,
        s.duration_s,
        s.loop_rate_hz,
        s.controller,
    );
    if let Some(interrupted) = s.interrupted_text() {
        out.push_str(&format!("INTERRUPTED: {interrupted}\n"));
    }
    out.push_str(&links_text(s));
    out.push_str(&handover_text(s));
    out.push_str(&network_text(s));
    out.push_str(&format!(
        "closest approach {} m; altitude spread max {} m, final {} m; {} record ticks\n",
        number(s.min_pairwise_distance_m, 3),
        number(Some(s.max_consensus_disagreement_m), 3),
        number(Some(s.final_consensus_disagreement_m), 4),
        s.record_ticks,
    ));
    out.push_str(&shape_text(s));
    out.push('\n');
    out.push_str(&format!(
        "{:<6} {:>16} {:>14} {:>15} {:>11} {:>15}\n",
        "agent", "final error m", "rms error m", "control effort", "thrust sat", "min distance m"
    ));
    for a in &s.agents {
        out.push_str(&format!(
            "{:<6} {:>16} {:>14} {:>15} {:>11} {:>15}\n",
            a.id,
            number(Some(a.final_tracking_error_m), 4),
            number(Some(a.rms_tracking_error_m), 4),
            number(Some(a.control_effort), 2),
            a.thrust_saturations,
            number(a.min_distance_to_others_m, 3),
        ));
    }
    if let Some(timing) = &s.timing {
        out.push_str(&timing_table(timing));
    }
    if !s.faults.is_empty() {
        out.push_str(&format!("\noutcome: {}\nfaults:\n", s.outcome.key()));
        for f in &s.faults {
            out.push_str(&format!(
                "  {:>9} s (t = {} s) agent {}: {}: {}\n",
                number(Some(f.wall_s), 3),
                number(Some(f.sim_t_s), 3),
                f.agent,
                f.kind.key(),
                f.detail,
            ));
        }
    }
    if let Some(live) = &s.live {
        out.push_str(&format!("\n{}\n", live_text(live)));
    }
    if let Some(soak) = &run.soak {
        let verdict = soak.verdict().word();
        out.push_str(&format!(
            "\nsoak: {verdict} after {} s; worst interval lateness p99 {} us, overrun rate {} (host probe {}), rss growth {} KiB\n",
            number(Some(soak.wall_s), 0),
            number(Some(soak.worst_interval_lateness_p99_ns as f64 / 1e3), 1),
            number(Some(soak.overrun_rate), 5),
            number(soak.probe_overrun_rate, 5),
            number(Some(soak.rss_growth_kib), 0),
        ));
        for host in &soak.hosts {
            out.push_str(&crate::tables::host_line(host));
            out.push('\n');
        }
        for line in soak.reason_lines() {
            out.push_str(&line);
            out.push('\n');
        }
    }
    out
}

/// What the live view delivered, in a line: each viewer's messages sent and missed.
pub fn live_text(live: &LiveSummary) -> String {
    let viewers: Vec<String> = live
        .clients
        .iter()
        .map(|c| {
            format!(
                "{} missed {} of {}",
                c.address,
                c.dropped,
                c.sent + c.dropped
            )
        })
        .collect();
    let mut text = format!(
        "live view on {}: {} messages, {} viewer(s){}{}",
        live.address,
        live.messages,
        live.clients.len(),
        if viewers.is_empty() { "" } else { "; " },
        viewers.join(", ")
    );
    if live.dropped > 0 {
        text.push_str(&format!(
            "; {} dropped before any viewer (the view's thread fell behind)",
            live.dropped
        ));
    }
    text
}

/// One compared figure: its name and each run's value.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ComparedFigure {
    pub figure: &'static str,
    pub a: Option<f64>,
    pub b: Option<f64>,
    pub b_minus_a: Option<f64>,
    #[serde(skip)]
    digits: usize,
}

/// `coordinator compare --json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Comparison {
    pub a: PathBuf,
    pub b: PathBuf,
    /// How the two runs differ in what they flew (agents, duration, rates): figures side by
    /// side of unlike runs are no comparison of the same flight. Empty for like runs.
    pub unlike: Vec<String>,
    pub figures: Vec<ComparedFigure>,
}

/// How two runs differ in what they flew, each in words ("3 agents against 10").
pub fn unlike(a: &Summary, b: &Summary) -> Vec<String> {
    let mut differences = Vec::new();
    if a.agent_count != b.agent_count {
        differences.push(format!(
            "{} agents against {}",
            a.agent_count, b.agent_count
        ));
    }
    if a.duration_s != b.duration_s {
        differences.push(format!("{} s against {} s", a.duration_s, b.duration_s));
    }
    if a.loop_rate_hz != b.loop_rate_hz {
        differences.push(format!(
            "{} Hz against {} Hz",
            a.loop_rate_hz, b.loop_rate_hz
        ));
    }
    if a.record_rate_hz != b.record_rate_hz {
        differences.push(format!(
            "records at {} Hz against {} Hz",
            a.record_rate_hz, b.record_rate_hz
        ));
    }
    differences
}

fn mean_over_agents(summary: &Summary, value: fn(&AgentSummary) -> f64) -> Option<f64> {
    let agents = &summary.agents;
    (!agents.is_empty()).then(|| agents.iter().map(value).sum::<f64>() / agents.len() as f64)
}

/// How many losses of `cause` the run had (none known for a summary without causes that lost
/// links).
fn losses_for(summary: &Summary, cause: LinkCause) -> Option<f64> {
    if summary.link_losses.is_empty() && !summary.links_lost.is_empty() {
        return None;
    }
    let times = summary.link_losses.iter().filter(|l| l.cause == cause);
    Some(times.map(|l| l.times).sum::<usize>() as f64)
}

fn compared_figures(a: &Summary, b: &Summary) -> Vec<ComparedFigure> {
    let both = |figure, digits, value: &dyn Fn(&Summary) -> Option<f64>| {
        let (a, b) = (value(a), value(b));
        ComparedFigure {
            figure,
            a,
            b,
            b_minus_a: a.zip(b).map(|(x, y)| y - x),
            digits,
        }
    };
    vec![
        both("first link loss (s)", 3, &|s| s.first_link_loss_s),
        both("links lost at least once", 0, &|s| {
            Some(s.links_lost.len() as f64)
        }),
        both("link events", 0, &|s| Some(s.link_events as f64)),
        both("links lost for range", 0, &|s| {
            losses_for(s, LinkCause::Range)
        }),
        both("links lost for loss", 0, &|s| {
            losses_for(s, LinkCause::Loss)
        }),
        both("links lost for topology", 0, &|s| {
            losses_for(s, LinkCause::Topology)
        }),
        both("links lost for a down agent", 0, &|s| {
            losses_for(s, LinkCause::AgentDown)
        }),
        both("closest approach (m)", 3, &|s| s.min_pairwise_distance_m),
        both("separation breaches", 0, &|s| {
            s.separation.as_ref().map(|sep| sep.breaches as f64)
        }),
        both("max formation error (m)", 3, &|s| {
            s.formation.as_ref().map(|f| f.max_formation_error_m)
        }),
        both("rms formation error (m)", 3, &|s| {
            s.formation.as_ref().map(|f| f.rms_formation_error_m)
        }),
        both("max altitude spread (m)", 3, &|s| {
            Some(s.max_consensus_disagreement_m)
        }),
        both("final altitude spread (m)", 4, &|s| {
            Some(s.final_consensus_disagreement_m)
        }),
        both("mean rms tracking error (m)", 4, &|s| {
            mean_over_agents(s, |a| a.rms_tracking_error_m)
        }),
        both("mean final tracking error (m)", 4, &|s| {
            mean_over_agents(s, |a| a.final_tracking_error_m)
        }),
        both("total control effort", 2, &|s| {
            Some(s.agents.iter().map(|a| a.control_effort).sum())
        }),
        both("wake lateness p99 (us)", 1, &|s| {
            let p99 = s.timing.as_ref()?.fleet.wake_lateness_ns.p99?;
            Some(p99 as f64 / 1e3)
        }),
        both("deadline overruns", 0, &|s| {
            Some(s.timing.as_ref()?.fleet.deadline_overruns as f64)
        }),
    ]
}

/// `coordinator compare`: two runs' figures side by side, with B - A.
pub fn compare_text(a: &RunDir, b: &RunDir) -> String {
    let (label_a, label_b) = (a.label(), b.label());
    let mut out = format!(
        "A = {} ({})\nB = {} ({})\n\n{:<32} {:>14} {:>14} {:>14}\n",
        a.dir.display(),
        a.summary.scenario,
        b.dir.display(),
        b.summary.scenario,
        "",
        short(&label_a),
        short(&label_b),
        "B - A"
    );
    for (name, run) in [("B", b), ("A", a)] {
        if let Some(interrupted) = run.summary.interrupted_text() {
            out.insert_str(0, &format!("warning: run {name} was {interrupted}\n"));
        }
    }
    let differences = unlike(&a.summary, &b.summary);
    if !differences.is_empty() {
        out.insert_str(
            0,
            &format!(
                "warning: the runs did not fly alike ({}): their figures side by side are not a \
                 comparison of one flight\n",
                differences.join("; ")
            ),
        );
    }
    for row in compared_figures(&a.summary, &b.summary) {
        let cell = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.*}", row.digits));
        out.push_str(&format!(
            "{:<32} {:>14} {:>14} {:>14}\n",
            row.figure,
            cell(row.a),
            cell(row.b),
            cell(row.b_minus_a)
        ));
    }
    out
}

fn short(label: &str) -> String {
    if label.chars().count() <= 14 {
        label.to_string()
    } else {
        let tail: String = label
            .chars()
            .rev()
            .take(13)
            .collect::<Vec<_>>()
            .into_iter()
            .rev()
            .collect();
        format!("~{tail}")
    }
}

pub fn comparison(a: &RunDir, b: &RunDir) -> Comparison {
    Comparison {
        a: a.dir.clone(),
        b: b.dir.clone(),
        unlike: unlike(&a.summary, &b.summary),
        figures: compared_figures(&a.summary, &b.summary),
    }
}

/// The links lost, each pair with its causes.
fn links_text(s: &Summary) -> String {
    let mut out = String::new();
    match s.first_link_loss_s {
        Some(t) => {
            // Each pair with its causes; a summary written before causes were recorded has
            // only the pairs.
            let lost: Vec<String> = s
                .links_lost
                .iter()
                .map(|&[a, b]| {
                    let causes: Vec<String> = s
                        .link_losses
                        .iter()
                        .filter(|l| l.agents == [a, b])
                        .map(|l| match l.times {
                            1 => l.cause.key().to_string(),
                            n => format!("{} x{n}", l.cause.key()),
                        })
                        .collect();
                    if causes.is_empty() {
                        format!("{a}-{b}")
                    } else {
                        format!("{a}-{b} ({})", causes.join(", "))
                    }
                })
                .collect();
            out.push_str(&format!(
                "links: first lost at t = {t} s; lost at least once: {} ({} events)\n",
                lost.join(", "),
                s.link_events
            ));
        }
        None => out.push_str("links: none lost\n"),
    }
    out
}

/// A change of leader the fleet made itself, if any.
fn handover_text(s: &Summary) -> String {
    let mut out = String::new();
    if let Some(h) = &s.handover {
        out.push_str(&format!(
            "change of leader: agent {} took over from agent {} at t = {:.3} s (the leader's last \
             state at t = {:.3} s; detected {:.1} ms after it, wall time)\n",
            h.to,
            h.from,
            h.taken_over_s,
            h.leader_last_state_s,
            h.detection_latency_ns
                .map_or(f64::NAN, |ns| ns as f64 / 1e6)
        ));
        if let Some(t_s) = h.old_leader_stepped_down_s {
            out.push_str(&format!(
                "  agent {} came back and stepped down at t = {t_s:.3} s: it follows\n",
                h.from
            ));
        }
    }
    out
}

/// What the emulated network did on each directed link.
fn network_text(s: &Summary) -> String {
    let mut out = String::new();
    if !s.network.is_empty() {
        out.push_str(&format!(
            "network (emulated, per directed link): {:<8} {:>12} {:>10} {:>10} {:>12} {:>14}\n",
            "link", "lost pkts", "used", "held", "missing", "mean age ticks"
        ));
        for link in &s.network {
            out.push_str(&format!(
                "{:>40} {:<8} {:>12} {:>10} {:>10} {:>12} {:>14.2}\n",
                "",
                format!("{} -> {}", link.from, link.to),
                link.lost_packets,
                link.used_ticks,
                link.held_ticks,
                link.missing_ticks,
                link.mean_age_ticks
            ));
        }
    }
    out
}

/// Formation flight's error and the separation asked for, if the scenario has them.
fn shape_text(s: &Summary) -> String {
    let mut out = String::new();
    if let Some(f) = &s.formation {
        let changes: Vec<String> = f.shape_changes_s.iter().map(|t| format!("{t} s")).collect();
        out.push_str(&format!(
            "formation error (from each agent's place in the shape): max {} m, rms {} m, final {} m{}\n",
            number(Some(f.max_formation_error_m), 3),
            number(Some(f.rms_formation_error_m), 3),
            number(Some(f.final_formation_error_m), 3),
            if changes.is_empty() {
                String::new()
            } else {
                format!("; shape changed at {}", changes.join(", "))
            }
        ));
    }
    if let Some(sep) = &s.separation {
        let pairs: Vec<String> = sep.pairs.iter().map(|[a, b]| format!("{a}-{b}")).collect();
        out.push_str(&match sep.first_breach_s {
            None => format!(
                "separation: no pair closer than {} m\n",
                sep.min_separation_m
            ),
            Some(t) => format!(
                "separation: {} breaches of {} m (pairs {}), the first at t = {t} s\n",
                sep.breaches,
                sep.min_separation_m,
                pairs.join(", ")
            ),
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::summary::RunOutcome;

    fn summary(first_loss: Option<f64>, links_lost: Vec<[usize; 2]>, rms: [f64; 2]) -> Summary {
        let agent = |id, rms_tracking_error_m| AgentSummary {
            id,
            final_tracking_error_m: 0.0,
            rms_tracking_error_m,
            final_attitude_error_rad: [0.0; 3],
            control_effort: 0.0,
            thrust_saturations: 0,
            min_distance_to_others_m: None,
            final_position_m: [0.0; 3],
            min_altitude_m: None,
        };
        Summary {
            scenario: "test".to_string(),
            source: "test.toml".to_string(),
            controller: "consensus".to_string(),
            agent_count: 2,
            duration_s: 1.0,
            loop_rate_hz: 1000.0,
            record_rate_hz: 10.0,
            comm_range_m: None,
            record_ticks: 11,
            first_link_loss_s: first_loss,
            link_events: links_lost.len() * 2,
            links_lost,
            link_losses: Vec::new(),
            min_pairwise_distance_m: None,
            final_consensus_disagreement_m: 0.0,
            max_consensus_disagreement_m: 0.0,
            agents: vec![agent(1, rms[0]), agent(2, rms[1])],
            timing: None,
            faults: Vec::new(),
            interrupted: false,
            network: Vec::new(),
            handover: None,
            outcome: RunOutcome::Completed,
            scenario_warnings: Vec::new(),
            warnings: Vec::new(),
            formation: None,
            separation: None,
            live: None,
        }
    }

    #[test]
    fn compared_figures_take_differences_and_skip_missing_figures() {
        let a = summary(Some(80.44), vec![[4, 5]], [1.0, 3.0]);
        let b = summary(None, vec![], [0.5, 0.5]);
        let rows = compared_figures(&a, &b);
        let row = |name: &str| rows.iter().find(|r| r.figure == name).expect("row");
        assert_eq!(row("first link loss (s)").b, None);
        assert_eq!(row("links lost at least once").a, Some(1.0));
        assert_eq!(row("links lost at least once").b_minus_a, Some(-1.0));
        assert_eq!(row("mean rms tracking error (m)").a, Some(2.0));
        assert_eq!(row("mean rms tracking error (m)").b, Some(0.5));
        assert_eq!(row("wake lateness p99 (us)").a, None);
    }
}
