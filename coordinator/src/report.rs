//! What `coordinator design` prints: eigenvalues of H, min Re, the gains and every
//! closed-loop pole, as text or JSON.

use control::design::{complex_text, DesignReport};
use nalgebra::Complex;
use scenario::Scenario;
use serde_json::{json, Value};
use std::path::Path;

fn complex_json(z: &Complex<f64>) -> Value {
    json!([z.re, z.im])
}

/// The design of `scenario` as JSON.
pub fn design_json(scenario: &Scenario) -> Value {
    let report: &DesignReport = &scenario.design;
    let h: Vec<Vec<f64>> = report
        .h
        .row_iter()
        .map(|row| row.iter().copied().collect())
        .collect();
    let modes: Vec<Value> = report
        .modes
        .iter()
        .map(|m| {
            json!({
                "eigenvalue": complex_json(&m.eigenvalue),
                "poles": m.poles.iter().map(complex_json).collect::<Vec<_>>(),
            })
        })
        .collect();
    let mut value = json!({
        "scenario": scenario.name,
        "agents": scenario.agent_count(),
        "cooperative_leader": scenario.topology.leader_is_cooperative(),
        "h": h,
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
        "modes": modes,
    });
    if let Some(li) = &scenario.li2013 {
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

/// The design of `scenario` as a readable text.
pub fn design_text(scenario: &Scenario) -> String {
    let report = &scenario.design;
    let mut out = String::new();
    let topology = &scenario.topology;
    out.push_str(&format!(
        "scenario {} ({} agents, {} leader)\n\nH = L + Q (eq. 18-19):\n",
        scenario.name,
        scenario.agent_count(),
        if topology.leader_is_cooperative() {
            "cooperative"
        } else {
            "non-cooperative"
        }
    ));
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
    if let Some(poles) = &scenario.design_poles {
        let p: Vec<String> = poles.iter().map(complex_text).collect();
        out.push_str(&format!(
            "gains placed (eq. 28) from poles {}\n",
            p.join(", ")
        ));
    }
    out.push_str(&format!(
        "gains: K = [{:.4} {:.4}], F = {:.4}, G = {:.4}\n\nclosed-loop poles per eigenvalue (Proposition 1, eq. 27):\n",
        scenario.gains.k[0], scenario.gains.k[1], scenario.gains.f, scenario.gains.g
    ));
    for mode in &report.modes {
        let p: Vec<String> = mode.poles.iter().map(complex_text).collect();
        out.push_str(&format!(
            "  lambda = {:>16}: {}\n",
            complex_text(&mode.eigenvalue),
            p.join(", ")
        ));
    }
    out.push_str("\nstable: every pole has Re < 0\n");
    if let Some(li) = &scenario.li2013 {
        out.push_str(&format!(
            "\nLi et al. 2013 followers: K = [{:.4} {:.4}] (Riccati), c = {:.4} (>= {:.4}), rho = {}, kappa = {}\n",
            li.gains.k[0], li.gains.k[1], li.gains.coupling, li.min_coupling, li.gains.rho, li.gains.kappa
        ));
    }
    out
}

/// The timing report of a run as a table, in microseconds.
pub fn timing_table(timing: &Value) -> String {
    let mut out = String::new();
    let figures = runtime::timing::FIGURES;
    let us = |v: &Value, key: &str| {
        v.get(key)
            .and_then(Value::as_f64)
            .map_or("-".to_string(), |ns| format!("{:.1}", ns / 1000.0))
    };
    out.push_str(&format!(
        "\ntiming ({} mode), microseconds: p50 / p99 / p99.9 / max\n{:<8}",
        timing["mode"].as_str().unwrap_or("?"),
        "agent"
    ));
    for figure in figures {
        out.push_str(&format!(" {:>30}", figure.trim_end_matches("_ns")));
    }
    out.push_str(&format!(
        " {:>9} {:>7} {:>9}\n",
        "overruns", "cpu %", "rss KiB"
    ));
    let mut rows: Vec<(String, &Value)> = timing["agents"]
        .as_array()
        .map(|a| a.iter().map(|v| (v["id"].to_string(), v)).collect())
        .unwrap_or_default();
    rows.push(("fleet".to_string(), &timing["fleet"]));
    for (name, v) in rows {
        out.push_str(&format!("{name:<8}"));
        for figure in figures {
            let h = &v[figure];
            let cell = format!(
                "{}/{}/{}/{}",
                us(h, "p50"),
                us(h, "p99"),
                us(h, "p99_9"),
                us(h, "max")
            );
            out.push_str(&format!(" {cell:>30}"));
        }
        let cpu = v
            .get("cpu_percent")
            .and_then(Value::as_f64)
            .map_or("-".to_string(), |c| format!("{c:.1}"));
        let rss = v
            .get("peak_rss_kib")
            .and_then(Value::as_u64)
            .map_or("-".to_string(), |r| r.to_string());
        out.push_str(&format!(
            " {:>9} {:>7} {:>9}\n",
            v["deadline_overruns"], cpu, rss
        ));
    }
    out
}

/// count, p50, p99, p99.9 and max of a histogram.
pub fn percentiles(histogram: &hdrhistogram::Histogram<u64>) -> Value {
    if histogram.is_empty() {
        return json!({ "count": 0 });
    }
    json!({
        "count": histogram.len(),
        "p50": histogram.value_at_quantile(0.5),
        "p99": histogram.value_at_quantile(0.99),
        "p99_9": histogram.value_at_quantile(0.999),
        "max": histogram.max(),
    })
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

/// A warning when a realtime run did not keep its clock: more of its ticks overran their
/// deadline than a soak allows by default. The run's figures are still right for the fleet that
/// flew, but that fleet ran late, so its results are not those of the scenario's timing.
pub fn fell_behind_warning(timing: &Value, scenario: &Scenario) -> Option<String> {
    if timing["mode"].as_str() != Some("realtime") {
        return None;
    }
    let fleet = &timing["fleet"];
    let ticks = fleet["ticks"].as_f64().filter(|t| *t > 0.0)?;
    let overrun_rate = fleet["deadline_overruns"].as_f64()? / ticks;
    if overrun_rate <= crate::soak::Thresholds::default().max_overrun_rate {
        return None;
    }
    let time_scale = timing["time_scale"].as_f64().unwrap_or(1.0);
    let schedule =
        runtime::schedule::LoopSchedule::new(0, scenario.dt_s(), time_scale, false, 0, 1);
    let period_us = schedule.period_ns as f64 / 1e3;
    let loop_rate_hz = scenario.loop_rate_hz;
    let worst_ms = fleet["wake_lateness_ns"]["max"].as_f64().unwrap_or(0.0) / 1e6;
    let advice = if time_scale > 1.0 {
        "a smaller --time-scale (or loop_rate_hz) gives each tick more time"
    } else {
        "a lower loop_rate_hz, more --cores or --rt give each tick more room"
    };
    Some(format!(
        "warning: the fleet did not keep its clock: {:.1} % of ticks overran their deadline \
         (worst wake-up {worst_ms:.1} ms late) at a wall period of {period_us:.0} us \
         ({loop_rate_hz} Hz x time scale {time_scale}); the results are those of a fleet running \
         late; {advice}.",
        overrun_rate * 100.0
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn timing(mode: &str, overruns: u64) -> Value {
        json!({
            "mode": mode,
            "time_scale": 10.0,
            "fleet": {"ticks": 1000, "deadline_overruns": overruns,
                      "wake_lateness_ns": {"max": 2_500_000.0}},
        })
    }

    #[test]
    fn a_realtime_run_that_overran_more_than_a_soak_allows_is_warned_about() {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper-case2-cooperative.toml");
        let scenario = Scenario::load(&path).expect("shipped scenario");
        let fell_behind_warning = |timing: &Value| fell_behind_warning(timing, &scenario);
        let warning = fell_behind_warning(&timing("realtime", 490)).expect("warned");
        assert!(warning.contains("49.0 % of ticks"), "{warning}");
        assert!(warning.contains("100 us"), "{warning}");
        assert!(warning.contains("2.5 ms late"), "{warning}");
        assert!(warning.contains("1000 Hz x time scale 10"), "{warning}");
        assert_eq!(fell_behind_warning(&timing("realtime", 10)), None);
        // Lockstep has no deadlines to keep.
        assert_eq!(fell_behind_warning(&timing("lockstep", 490)), None);
    }
}
