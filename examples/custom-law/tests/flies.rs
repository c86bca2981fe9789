//! The finite-time law flown by this crate's own binaries: Case 2 in `simulate` and in a
//! realtime fleet of agent processes, checked against what the law promises; a wrong key is
//! refused by its line before anything flies; `design` says it cannot certify the law.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn coordinator() -> Command {
    Command::new(env!("CARGO_BIN_EXE_finite-time-coordinator"))
}

fn scenario_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenarios")
        .join(name)
}

fn paper_scenario(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../scenarios")
        .join(name)
}

fn run(args: &[&str]) -> Output {
    coordinator()
        .args(args)
        .output()
        .expect("run finite-time-coordinator (cargo build --workspace builds it)")
}

fn run_ok(args: &[&str]) -> Output {
    let output = run(args);
    assert!(
        output.status.success(),
        "finite-time-coordinator {args:?} failed ({}):\n{}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    output
}

fn simulate(scenario: &Path, out: &Path) {
    run_ok(&[
        "simulate",
        scenario.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--no-plots",
        "--quiet",
    ]);
}

fn summary(out: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary.json is JSON")
}

/// Altitude of every agent at every record tick: `(t_s, [z of agent 1, 2, ...])`.
fn altitudes(out: &Path) -> Vec<(f64, Vec<f64>)> {
    let text = std::fs::read_to_string(out.join("trajectory.csv")).expect("trajectory.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("a header").split(',').collect();
    let column = |name: &str| header.iter().position(|h| *h == name).expect(name);
    let (t, agent, z) = (column("t_s"), column("agent"), column("z_m"));
    let mut rows: Vec<(f64, Vec<f64>)> = Vec::new();
    for line in lines {
        let fields: Vec<&str> = line.split(',').collect();
        let t_s: f64 = fields[t].parse().unwrap();
        let agent: usize = fields[agent].parse().unwrap();
        let z_m: f64 = fields[z].parse().unwrap();
        if rows
            .last()
            .is_none_or(|(last, _)| (*last - t_s).abs() > 1e-9)
        {
            rows.push((t_s, Vec::new()));
        }
        let zs = &mut rows.last_mut().unwrap().1;
        assert_eq!(zs.len() + 1, agent, "rows in agent order at {t_s} s");
        zs.push(z_m);
    }
    rows
}

/// The altitude spread max - min over the agents at each record tick.
fn spreads(rows: &[(f64, Vec<f64>)]) -> Vec<(f64, f64)> {
    rows.iter()
        .map(|(t, zs)| {
            let max = zs.iter().cloned().fold(f64::MIN, f64::max);
            let min = zs.iter().cloned().fold(f64::MAX, f64::min);
            (*t, max - min)
        })
        .collect()
}

/// When the spread, after `from_s`, last falls below `bound` for good (until `until_s`).
fn settled_below(spread: &[(f64, f64)], bound: f64, from_s: f64, until_s: f64) -> Option<f64> {
    let window: Vec<&(f64, f64)> = spread
        .iter()
        .filter(|(t, _)| *t >= from_s && *t < until_s)
        .collect();
    let last_above = window.iter().rposition(|(_, s)| *s >= bound);
    match last_above {
        None => window.first().map(|(t, _)| *t),
        Some(i) => window.get(i + 1).map(|(t, _)| *t),
    }
}

#[test]
fn case2_under_the_finite_time_law_settles_each_decade_faster_than_the_last() {
    let dir = tempfile::tempdir().unwrap();
    let finite = dir.path().join("finite-time");
    let paper = dir.path().join("paper");
    simulate(&scenario_path("case2-finite-time.toml"), &finite);
    simulate(&paper_scenario("paper-case2-cooperative.toml"), &paper);
    assert_eq!(summary(&finite)["controller"], "finite-time");
    assert_eq!(summary(&paper)["controller"], "consensus");

    let finite_rows = altitudes(&finite);
    let paper_rows = altitudes(&paper);
    assert_eq!(finite_rows.len(), paper_rows.len());
    // Really flown: the fleets part at the first records (the same start, another law).
    let apart = finite_rows
        .iter()
        .zip(&paper_rows)
        .map(|((_, a), (_, b))| {
            a.iter()
                .zip(b)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f64::max)
        })
        .fold(0.0, f64::max);
    assert!(apart > 0.1, "the laws flew within {apart} m of each other");

    // The law's promise, on the climb before the obstacle (0-50 s) and after it lets agent 5
    // go (85-160 s): the spread settles below each bound for good, and each decade of it is
    // crossed faster than the one before (finite time). An exponential law, as the paper's,
    // takes the same time for each decade, and the paper's slowest mode (-0.005) takes 460 s.
    let finite_spread = spreads(&finite_rows);
    let paper_spread = spreads(&paper_rows);
    for (from_s, until_s) in [(0.0, 50.0), (85.0, 160.0)] {
        let times: Vec<Option<f64>> = [1e-1, 1e-2, 1e-3, 1e-4]
            .iter()
            .map(|&bound| settled_below(&finite_spread, bound, from_s, until_s))
            .collect();
        let times: Vec<f64> = times
            .iter()
            .map(|t| t.unwrap_or_else(|| panic!("{from_s}-{until_s} s: not settled: {times:?}")))
            .collect();
        let decades: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
        eprintln!("{from_s}-{until_s} s: below 0.1, 0.01, 1e-3, 1e-4 m for good at {times:?} s; the paper's law below 1e-4 m at {:?} s", settled_below(&paper_spread, 1e-4, from_s, until_s));
        assert!(
            decades.windows(2).all(|w| w[1] <= w[0]) && decades[2] < 0.5 * decades[0],
            "{from_s}-{until_s} s: spread below 0.1, 0.01, 1e-3, 1e-4 m at {times:?} s"
        );
        let paper_time = settled_below(&paper_spread, 1e-4, from_s, until_s);
        assert!(
            paper_time.is_none_or(|t| t > times[3]),
            "the paper's law settled to 1e-4 m at {paper_time:?} s, the finite-time one at {} s",
            times[3]
        );
    }
}

#[test]
fn a_realtime_fleet_of_agent_processes_flies_the_law() {
    let dir = tempfile::tempdir().unwrap();
    // 200 Hz at ten times real time: a 500 us wall tick, which five agents on two shared cores
    // keep (1 kHz would be 100 us).
    let text = std::fs::read_to_string(scenario_path("case2-finite-time.toml"))
        .unwrap()
        .replace("loop_rate_hz = 1000.0", "loop_rate_hz = 200.0");
    let scenario = dir.path().join("case2-finite-time.toml");
    std::fs::write(&scenario, text).unwrap();
    let simulated = dir.path().join("simulated");
    let flown = dir.path().join("flown");
    simulate(&scenario, &simulated);
    // The paper's law on the same file at the same rate: what the fleet must not have flown.
    let paper_text = std::fs::read_to_string(paper_scenario("paper-case2-cooperative.toml"))
        .unwrap()
        .replace("loop_rate_hz = 1000.0", "loop_rate_hz = 200.0");
    let paper_file = dir.path().join("paper.toml");
    std::fs::write(&paper_file, paper_text).unwrap();
    let paper = dir.path().join("paper");
    simulate(&paper_file, &paper);
    let fleet = format!("t{}-finite-time", std::process::id());
    run_ok(&[
        "run",
        scenario.to_str().unwrap(),
        "--fleet",
        &fleet,
        "--out",
        flown.to_str().unwrap(),
        "--time-scale",
        "10",
        "--hang-timeout",
        "5s",
        "--no-plots",
        "--quiet",
    ]);
    let summary = summary(&flown);
    assert_eq!(summary["outcome"], "completed", "{summary}");
    assert_eq!(summary["controller"], "finite-time");
    // The agents flew the law, not the paper's: their altitudes follow the law's simulated ones
    // (0.07 m at worst on a quiet host: states a tick or two late) far closer than the paper's
    // law's (up to 17 m away at 200 Hz). A host stall at time scale 10 leaves the agents a
    // second of simulated time on stale states, which once moved them past 0.5 m: the bound is
    // a quarter of the two laws' distance, not an absolute a stall can break.
    let flown_rows = altitudes(&flown);
    let simulated_rows = altitudes(&simulated);
    let paper_rows = altitudes(&paper);
    assert_eq!(flown_rows.len(), simulated_rows.len());
    let worst_from = |rows: &[(f64, Vec<f64>)]| {
        flown_rows
            .iter()
            .zip(rows)
            .flat_map(|((_, a), (_, b))| a.iter().zip(b).map(|(x, y)| (x - y).abs()))
            .fold(0.0, f64::max)
    };
    let (from_law, from_paper) = (worst_from(&simulated_rows), worst_from(&paper_rows));
    eprintln!(
        "the fleet flew within {from_law} m of the law's simulate, {from_paper} m of the paper's"
    );
    assert!(
        from_law < 0.25 * from_paper,
        "the fleet flew {from_law} m from the law's simulate and {from_paper} m from the paper's"
    );
}

#[test]
fn a_wrong_key_of_the_law_is_refused_by_its_line_before_anything_flies() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(scenario_path("case2-finite-time.toml")).unwrap();
    let line_of = |needle: &str| {
        text.lines()
            .position(|line| line.starts_with(needle))
            .expect(needle)
            + 1
    };
    for (from, to, key, says) in [
        ("alpha = 0.5", "alpha = 1.5", "alpha", "between 0 and 1"),
        ("alpha = 0.5", "alpah = 0.5", "alpah", "unknown field"),
        (
            "k_velocity = 2.0",
            "k_velocity = \"fast\"",
            "k_velocity",
            "invalid type",
        ),
        (
            "kind = \"finite-time\"",
            "kind = \"finite-tme\"",
            "kind",
            "finite-time",
        ),
    ] {
        let line = line_of(from);
        let scenario = dir.path().join("wrong.toml");
        std::fs::write(&scenario, text.replace(from, to)).unwrap();
        let out = dir.path().join("never");
        let output = run(&[
            "simulate",
            scenario.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--quiet",
        ]);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{to}: {stderr}");
        let place = format!("wrong.toml:{line}: `law.{key}`");
        assert!(
            stderr.contains(&place) && stderr.contains(says),
            "{to}: wanted {place:?} and {says:?} in: {stderr}"
        );
        assert!(!out.exists(), "{to}: a run directory was made");
    }
}

#[test]
fn design_says_it_cannot_certify_the_law() {
    let scenario = scenario_path("case2-finite-time.toml");
    let output = run_ok(&["design", scenario.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&output.stdout);
    assert!(
        text.contains("law finite-time: cannot be certified"),
        "{text}"
    );
    let output = run_ok(&["design", scenario.to_str().unwrap(), "--json"]);
    let json: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(json["law"]["kind"], "finite-time");
    assert_eq!(json["law"]["certified_by"], serde_json::Value::Null);
}
