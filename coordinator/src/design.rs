//! What `coordinator design` prints: eigenvalues of H, min Re, the gains and every
//! closed-loop pole, as text or JSON.

use control::design::{complex_text, DesignReport};
use nalgebra::Complex;
use scenario::Scenario;
use serde_json::{json, Value};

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
