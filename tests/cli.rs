//! The coordinator's command line on good and bad input.

mod common;

use common::coordinator_output as coordinator;
use quadfleet::paths;

fn write_scenario(dir: &std::path::Path, text: &str) -> String {
    let path = dir.join("bad.toml");
    std::fs::write(&path, text).unwrap();
    path.display().to_string()
}

const GOOD: &str = "duration_s = 1.0\n[topology]\npreset = \"path\"\n[gains]\nk = [2.0, 2.0]\nf = 0.01\n[[agents]]\nid = 1\n[[agents]]\nid = 2\n";

fn fails_with(text: &str, expected: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let path = write_scenario(dir.path(), text);
    let out = coordinator(&["design", &path]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "stderr: {stderr}");
    assert!(stderr.contains("bad.toml"), "{stderr}");
    for e in expected {
        assert!(stderr.contains(e), "expected `{e}` in: {stderr}");
    }
}

/// The toml crate alone would point at the first `[[reference.z]]` header (line 11).
#[test]
fn a_typo_in_the_second_of_an_array_of_tables_is_named_at_its_own_line() {
    let text = format!(
        "{GOOD}[[reference.z]]\nkind = \"ramp\"\nslope = 0.5\n[[reference.z]]\nkind = \"step\"\nvalu = 2.0\n"
    );
    fails_with(
        &text,
        &["bad.toml:16: `valu`", "expected `value` or `start_s`"],
    );
}

#[test]
fn syntax_error_names_file_and_line() {
    fails_with(&GOOD.replace("f = 0.01", "f = = 0.01"), &["line 6"]);
}

#[test]
fn unknown_key_names_the_key() {
    fails_with(
        &GOOD.replace("f = 0.01", "f = 0.01\nfoo = 1"),
        &["foo", "line 7"],
    );
}

#[test]
fn graph_without_spanning_tree_names_the_agents() {
    fails_with(
        &GOOD.replace("preset = \"path\"", "edges = [[1, 2]]"),
        &["agent(s) 2", "spanning tree"],
    );
}

#[test]
fn unstable_gains_name_the_pole() {
    fails_with(
        &GOOD.replace("k = [2.0, 2.0]", "k = [-2.0, 2.0]"),
        &["Proposition 1", "gains"],
    );
}

#[test]
fn design_json_matches_the_paper() {
    let path = paths::scenario("paper-case2-cooperative.toml");
    let out = coordinator(&["design", path.to_str().unwrap(), "--json"]);
    assert!(out.status.success());
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let min_re = json["min_re_eigenvalue"].as_f64().unwrap();
    assert!((min_re - 0.0810).abs() < 5e-5);
    assert_eq!(json["modes"].as_array().unwrap().len(), 5);
}

/// A scenario name that is no valid fleet name (spaces) flies under a fleet name made from it.
#[test]
fn a_scenario_name_with_spaces_flies_under_a_derived_fleet_name() {
    let dir = tempfile::tempdir().unwrap();
    let label = format!("spaced name {}", std::process::id());
    let path = write_scenario(dir.path(), &format!("name = \"{label}\"\n{GOOD}"));
    let out = dir.path().join("run");
    let output = coordinator(&[
        "run",
        &path,
        "--mode",
        "lockstep",
        "--quiet",
        "--no-plots",
        "--out",
        out.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["scenario"], label.as_str());
}

/// The delay margins of the paper's gains on H_(b), for both conventions, in `--json`.
#[test]
fn design_json_reports_the_delay_margins() {
    let path = paths::scenario("paper-case2-cooperative.toml");
    let out = coordinator(&["design", path.to_str().unwrap(), "--json"]);
    assert!(out.status.success());
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let network = &json["network"];
    assert_eq!(network["ideal"], true);
    let margins = network["delay_margins"].as_array().unwrap();
    assert_eq!(margins[0]["convention"], "relative");
    assert_eq!(margins[0]["sampled_ticks"], 197);
    let continuous_s = margins[0]["continuous"]["delay_s"].as_f64().unwrap();
    assert!((continuous_s - 0.1983).abs() < 5e-4, "{continuous_s}");
    assert_eq!(margins[1]["convention"], "neighbour");
    assert_eq!(margins[1]["sampled_ticks"], 1214);
    let limiting = margins[0]["limiting_mode"]["eigenvalue"][0]
        .as_f64()
        .unwrap();
    assert!((limiting - 3.6825).abs() < 1e-3, "{limiting}");
}

/// A sweep of the delay writes one row per case, its plot, and the design's margin; the
/// fleet is stable below the margin and not above it.
#[test]
fn sweep_writes_its_table_and_plot_with_the_predicted_margin() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = paths::scenario("paper-case2-cooperative.toml");
    let text = std::fs::read_to_string(&scenario)
        .unwrap()
        .replace("comm_range_m = 4.0\n", "")
        .replace("duration_s = 160.0", "duration_s = 60.0");
    let path = dir.path().join("case2-60s.toml");
    std::fs::write(&path, text).unwrap();
    let out_dir = dir.path().join("sweep");
    let out = coordinator(&[
        "sweep",
        path.to_str().unwrap(),
        "--set",
        "network.delay_ms=100,180,260",
        "--out",
        out_dir.to_str().unwrap(),
        "--json",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let table: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let rows = table["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 3);
    let margin_ms = table["predicted_limit"].as_f64().unwrap();
    assert!((margin_ms - 197.8).abs() < 0.5, "{margin_ms}");
    let spread = |i: usize| rows[i]["final_spread_m"].as_f64().unwrap_or(f64::INFINITY);
    // Agent 5 is held by the obstacle from 50 s: about 4 m apart at 60 s.
    assert!(spread(0) < 10.0 && spread(1) < 10.0, "{rows:?}");
    assert!(spread(2) > 1000.0, "260 ms is past the margin: {rows:?}");
    // How each run ended, in summary.json's words: a run that went to its end says no more
    // than that (agent 5 sits 4 m from the others), and one that left the envelope diverged.
    assert_eq!(rows[0]["outcome"], "completed", "{rows:?}");
    assert_eq!(rows[2]["outcome"], "diverged", "{rows:?}");
    let csv = std::fs::read_to_string(out_dir.join("sweep.csv")).unwrap();
    assert_eq!(csv.lines().count(), 4, "{csv}");
    assert!(csv.starts_with("network.delay_ms,run,outcome,"), "{csv}");
    assert!(out_dir.join("sweep.png").metadata().unwrap().len() > 1000);
    assert!(out_dir.join("case-002/summary.json").is_file());
    assert!(
        std::fs::read_to_string(out_dir.join("case-002/scenario.toml"))
            .unwrap()
            .contains("delay_ms = 260")
    );

    // A directory holding other files is refused, by flag.
    let busy = dir.path().join("busy");
    std::fs::create_dir_all(&busy).unwrap();
    std::fs::write(busy.join("notes.txt"), "mine").unwrap();
    refused_naming(
        &[
            "sweep",
            path.to_str().unwrap(),
            "--set",
            "network.delay_ms=1",
            "--out",
            busy.to_str().unwrap(),
        ],
        "--out",
    );
    assert!(busy.join("notes.txt").is_file());
}

#[test]
fn bad_sweep_values_are_refused_naming_the_flag_or_key() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = paths::scenario("paper-case2-cooperative.toml");
    let scenario = scenario.to_str().unwrap();
    let out = dir.path().join("out");
    let out = out.to_str().unwrap();
    for (set, expected) in [
        ("network.delay_ms", "--set"),
        ("network.delay_ms=10:0:20", "step must be positive"),
        ("network.delay_ms=a,b", "not a number"),
        // A value the scenario refuses names the key and the file of the case.
        ("network.delay_ms=-5", "network.delay_ms"),
        ("duration_s.x=1", "`duration_s` is not a table"),
    ] {
        refused_naming(&["sweep", scenario, "--set", set, "--out", out], expected);
    }
    // A value the scenario refuses is found before any case runs: nothing written, and the
    // error names the flag and the user's own file, not a case's copy.
    let refused = coordinator(&[
        "sweep",
        scenario,
        "--set",
        "network.loss.p=0.1,0.5",
        "--out",
        out,
    ]);
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("--set network.loss.p=0.1")
            && stderr.contains("paper-case2-cooperative.toml"),
        "{stderr}"
    );
    // The line it quotes is of the file with the key set, and the error says so.
    assert!(
        stderr.contains("paper-case2-cooperative.toml with network.loss.p = 0.1:"),
        "{stderr}"
    );
    assert!(!stderr.contains("case-000"), "{stderr}");
    assert!(!std::path::Path::new(out).join("case-000").exists());
    // A fleet's flag without a fleet to fly: refused before any case.
    let fresh = dir.path().join("never");
    let fresh = fresh.to_str().unwrap();
    let set = ["--set", "comm_range_m=4,5"];
    for (flag, value) in [
        ("--cores", "0"),
        ("--time-scale", "2"),
        ("--inject", "kill-agent-at=1s"),
    ] {
        let mut args = vec!["sweep", scenario, "--out", fresh, flag, value];
        args.extend(set);
        refused_naming(&args, &format!("{flag} flies a fleet: add --mode realtime"));
    }
    assert!(!std::path::Path::new(fresh).exists(), "nothing may start");
}

#[test]
fn design_from_poles_gives_the_paper_gains() {
    let path = paths::scenario("paper-case2-cooperative.toml");
    let out = coordinator(&[
        "design",
        path.to_str().unwrap(),
        "--json",
        "--poles=-0.0785+0.3938i,-0.0785-0.3938i,-0.005",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let k = json["gains"]["k"].as_array().unwrap();
    assert!((k[0].as_f64().unwrap() - 2.0).abs() < 0.01);
    assert!((json["gains"]["f"].as_f64().unwrap() - 0.01).abs() < 2e-4);
}

#[test]
fn simulate_writes_records_summary_and_plots() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("run");
    let path = paths::scenario("paper-case2-cooperative.toml");
    let out = coordinator(&[
        "simulate",
        path.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["scenario"], "paper-case2-cooperative");
    assert!(summary["first_link_loss_s"].is_null());
    assert_eq!(summary["agents"].as_array().unwrap().len(), 5);
    for png in ["altitude.png", "altitude_snapshots.png"] {
        let bytes = std::fs::read(out_dir.join(png)).unwrap();
        assert_eq!(&bytes[1..4], b"PNG", "{png}");
    }
    // Case 2 moves the altitude only: the attitude channels stay at 0 and are not drawn as
    // empty figures, and the user is told so.
    for png in ["roll.png", "pitch.png", "yaw.png"] {
        assert!(!out_dir.join(png).exists(), "{png}");
    }
    assert!(
        stdout.contains(
            "plots: 2 (roll, pitch, yaw stayed at 0 for every agent and the reference: not drawn)"
        ),
        "{stdout}"
    );
}

#[test]
fn out_of_range_values_name_key_and_line() {
    fails_with(
        &GOOD.replace("duration_s = 1.0", "duration_s = 1.0\ncomm_range_m = 0.0"),
        &["bad.toml:2:", "comm_range_m"],
    );
    fails_with(
        &GOOD.replace("duration_s = 1.0", "duration_s = 1.0\nloop_rate_hz = 0.0"),
        &["bad.toml:2:", "loop_rate_hz"],
    );
    fails_with(
        &GOOD.replace("[gains]", "[vehicle]\nmass_kg = -1.0\n[gains]"),
        &["bad.toml:5:", "mass_kg"],
    );
}

#[test]
fn more_agents_than_the_transport_holds_is_refused() {
    let mut text = GOOD.replace("[[agents]]\nid = 1\n[[agents]]\nid = 2\n", "");
    for id in 1..=ipc_types::MAX_AGENTS + 1 {
        text.push_str(&format!("[[agents]]\nid = {id}\n"));
    }
    let too_many = format!("{} agents", ipc_types::MAX_AGENTS + 1);
    let most = ipc_types::MAX_AGENTS.to_string();
    fails_with(&text, &[&too_many, &most]);
}

#[test]
fn soak_settings_out_of_range_name_key_and_line() {
    fails_with(
        &format!("{GOOD}[soak]\nmax_overrun_rate = 2.0\n"),
        &["bad.toml:12:", "soak.max_overrun_rate"],
    );
    fails_with(
        &format!("{GOOD}[soak]\nrestart = \"sometimes\"\n"),
        &["sometimes", "line 12"],
    );
}

/// `coordinator ARGS` exits 2 with `expected` in its message.
fn refused_naming(args: &[&str], expected: &str) {
    let output = coordinator(args);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{args:?}: {stderr}");
    assert!(
        stderr.contains(expected),
        "{args:?}: expected `{expected}` in {stderr}"
    );
}

/// Every duration flag reads the same syntax and its help says what a bare number means.
#[test]
fn every_duration_flag_says_a_bare_number_is_seconds() {
    for (command, flags) in [
        (
            vec!["run"],
            vec![
                "--hang-timeout",
                "--report-interval",
                "--restart-backoff",
                "--startup-timeout",
            ],
        ),
        (
            vec!["soak"],
            vec![
                "--duration",
                "--interval",
                "--hang-timeout",
                "--startup-timeout",
            ],
        ),
        (vec!["status"], vec!["--refresh"]),
        (vec!["bench", "fleet"], vec!["--duration"]),
        (vec!["bench", "transport"], vec!["--link-period"]),
    ] {
        let mut args = command.clone();
        args.push("--help");
        let help = String::from_utf8_lossy(&coordinator(&args).stdout).to_string();
        for flag in flags {
            let text = help
                .split("\n      -")
                .find(|entry| entry.starts_with(&flag[1..]))
                .unwrap_or_else(|| panic!("{command:?} {flag} missing from {help}"));
            assert!(
                text.contains("a bare number is seconds"),
                "{command:?} {flag}: {text}"
            );
        }
    }
}

/// Bad flags of `run` and `soak` are refused before anything starts.
#[test]
fn bad_fleet_flags_are_refused_with_what_is_wrong() {
    let path = paths::scenario("paper-case2-cooperative.toml");
    let scenario = path.to_str().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("never-written");
    let out = out.to_str().unwrap();
    for (args, expected) in [
        (
            vec!["soak", scenario, "--duration", "10 parsecs", "--out", out],
            "is not a duration",
        ),
        // One duration syntax: --report-interval takes a duration like every other flag.
        (
            vec!["run", scenario, "--out", out, "--report-interval", "0.1ms"],
            "--report-interval",
        ),
        (
            vec![
                "run",
                scenario,
                "--out",
                out,
                "--hang-timeout",
                "500 parsecs",
            ],
            "--hang-timeout",
        ),
        (
            vec!["run", scenario, "--out", out, "--startup-timeout", "0"],
            "--startup-timeout must be longer than 0 s",
        ),
        (
            vec![
                "soak",
                scenario,
                "--duration",
                "10s",
                "--out",
                out,
                "--inject",
                "explode=1s",
            ],
            "is not a fault to inject",
        ),
        (
            vec![
                "run",
                scenario,
                "--out",
                out,
                "--agent-program",
                "9=/bin/true",
            ],
            "agent 9 is not in",
        ),
        (
            vec![
                "run",
                scenario,
                "--out",
                out,
                "--mode",
                "lockstep",
                "--inject",
                "kill-agent-at=1s",
            ],
            "need --mode realtime",
        ),
        (
            vec!["run", scenario, "--out", out, "--time-scale=-1"],
            "--time-scale must be a positive number",
        ),
        (
            vec!["run", scenario, "--out", out, "--fleet", "my fleet"],
            "invalid value 'my fleet' for '--fleet <FLEET>': `my fleet` is not a fleet name",
        ),
        (
            vec![
                "run",
                scenario,
                "--out",
                out,
                "--time-scale",
                "2",
                "--inject",
                "kill-agent-at=90s",
            ],
            "falls after the run's end at 80.000 s",
        ),
        (
            vec![
                "soak",
                scenario,
                "--duration",
                "20s",
                "--out",
                out,
                "--inject",
                "kill-agent-every=30s",
            ],
            "falls after the run's end at 20.000 s",
        ),
        (
            vec![
                "soak",
                scenario,
                "--duration",
                "10s",
                "--out",
                out,
                "--max-overrun-rate=-0.5",
            ],
            "--max-overrun-rate must be a fraction of the ticks, from 0 to 1, got -0.5",
        ),
        // The flags' bounds are the [soak] keys' (they once drifted apart).
        (
            vec![
                "soak",
                scenario,
                "--duration",
                "10s",
                "--out",
                out,
                "--max-overrun-rate=2",
            ],
            "--max-overrun-rate must be a fraction of the ticks, from 0 to 1, got 2",
        ),
        (
            vec![
                "soak",
                scenario,
                "--duration",
                "10s",
                "--out",
                out,
                "--max-lateness-p99-us=0",
            ],
            "--max-lateness-p99-us must be a positive number of microseconds, got 0",
        ),
        (
            vec!["bench", "transport", "--link-period", "0ms"],
            "must be above 0 and at most 1s",
        ),
        (
            vec!["bench", "transport", "--link-period", "2s"],
            "must be above 0 and at most 1s",
        ),
    ] {
        refused_naming(&args, expected);
    }
    assert!(!std::path::Path::new(out).exists(), "nothing may start");
}

/// A mistyped QUADFLEET_DOMAIN is refused by name before anything opens iceoryx2: it would
/// put the fleet in the machine's default domain.
#[test]
fn an_invalid_iceoryx2_domain_is_refused_by_name() {
    let path = paths::scenario("paper-case2-cooperative.toml");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("never-written");
    let output = common::coordinator()
        .args([
            "run",
            path.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .env("QUADFLEET_DOMAIN", "Host B")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("QUADFLEET_DOMAIN=`Host B` is not a domain name"),
        "{stderr}"
    );
    assert!(!out.exists(), "nothing may start");
}

/// `coordinator plot` succeeded and drew the run's altitude as a PNG.
fn assert_plotted(output: &std::process::Output, run: &std::path::Path) {
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert_eq!(
        &std::fs::read(run.join("altitude.png")).unwrap()[1..4],
        b"PNG"
    );
}

#[test]
fn report_plot_and_compare_read_finished_runs() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("coop"), dir.path().join("noncoop"));
    common::simulate(&paths::scenario("paper-case2-cooperative.toml"), &a);
    common::simulate(&paths::scenario("paper-case2-noncooperative.toml"), &b);
    let (a_arg, b_arg) = (a.to_str().unwrap(), b.to_str().unwrap());

    let report = coordinator(&["report", b_arg]);
    let text = String::from_utf8_lossy(&report.stdout);
    assert!(report.status.success());
    assert!(
        text.contains("first lost at t = 80.441 s") && text.contains("4-5"),
        "{text}"
    );

    // The plots are drawn again from the records and the run's copy of its scenario.
    assert!(!b.join("altitude.png").exists());
    assert_plotted(&coordinator(&["plot", b_arg]), &b);

    let png = dir.path().join("compare.png");
    let compare = coordinator(&[
        "compare",
        a_arg,
        b_arg,
        "--json",
        "--plot",
        png.to_str().unwrap(),
    ]);
    assert!(
        compare.status.success(),
        "{}",
        String::from_utf8_lossy(&compare.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&compare.stdout).unwrap();
    let figure = |name: &str| {
        json["figures"]
            .as_array()
            .unwrap()
            .iter()
            .find(|f| f["figure"] == name)
            .cloned()
            .unwrap()
    };
    // The cooperative leader keeps every link; the non-cooperative one loses 4-5 at 80.44 s.
    assert!(figure("first link loss (s)")["a"].is_null());
    assert!((figure("first link loss (s)")["b"].as_f64().unwrap() - 80.441).abs() < 1e-9);
    assert_eq!(
        figure("links lost at least once")["b_minus_a"].as_f64(),
        Some(1.0)
    );
    assert_eq!(&std::fs::read(&png).unwrap()[1..4], b"PNG");

    let not_a_run = coordinator(&["report", dir.path().to_str().unwrap()]);
    assert_eq!(not_a_run.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&not_a_run.stderr).contains("not a run directory"));
}

#[test]
fn completions_and_help_cover_every_subcommand() {
    let bash = coordinator(&["completions", "bash"]);
    assert!(bash.status.success());
    let script = String::from_utf8_lossy(&bash.stdout);
    for sub in [
        "design", "simulate", "run", "soak", "list", "status", "stop", "clean", "report", "plot",
        "compare", "bench", "sweep",
    ] {
        assert!(script.contains(sub), "completion for {sub}");
        let help = coordinator(&[sub, "--help"]);
        let text = String::from_utf8_lossy(&help.stdout);
        assert!(help.status.success(), "{sub} --help");
        assert!(
            text.contains("Example: coordinator"),
            "{sub} --help has no example:\n{text}"
        );
    }
}

/// Flag values that cannot be honoured are refused by name before any process starts: cores
/// that are not online, empty counts, a zero rate; core lists take ranges, as taskset writes
/// them; every duration flag takes the same syntax.
#[test]
fn core_count_and_rate_flags_are_refused_by_name_before_anything_starts() {
    let path = paths::scenario("paper-case2-cooperative.toml");
    let scenario = path.to_str().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("never-written");
    let out = out.to_str().unwrap();
    for (args, expected) in [
        (
            vec!["run", scenario, "--out", out, "--cores", "4096"],
            "--cores",
        ),
        (
            vec!["run", scenario, "--out", out, "--cores", "0,4096"],
            "core 4096 is not online",
        ),
        (
            vec!["run", scenario, "--out", out, "--cores", "1-0"],
            "the range `1-0` is empty",
        ),
        (
            vec![
                "soak",
                scenario,
                "--duration",
                "10s",
                "--out",
                out,
                "--cores",
                "zero",
            ],
            "`zero` is not a core",
        ),
        (
            vec!["bench", "transport", "--cores", "0,4096"],
            "core 4096 is not online",
        ),
        (vec!["bench", "transport", "--samples", "0"], "--samples"),
        (
            vec!["bench", "fleet", "--agents", "0", "--out", out],
            "--agents",
        ),
        (
            vec!["bench", "fleet", "--agents", "1025", "--out", out],
            "must be 1 to 1024",
        ),
        (
            vec!["bench", "fleet", "--rate", "0", "--out", out],
            "must be a positive number",
        ),
        (
            vec!["bench", "fleet", "--duration", "ten", "--out", out],
            "a bare number is seconds",
        ),
        (
            vec!["bench", "fleet", "--pause", "0s", "--out", out],
            "give a length above 0",
        ),
        (
            vec![
                "bench",
                "fleet",
                "--pause",
                "3s",
                "--duration",
                "4s",
                "--no-cyclictest",
                "--out",
                out,
            ],
            "leaves no time to recover",
        ),
        (
            vec![
                "bench",
                "fleet",
                "--pause",
                "100ms",
                "--cpu-burst",
                "100ms",
                "--out",
                out,
            ],
            "cannot be used with",
        ),
        (
            vec!["bench", "fleet", "--rt-priority", "99", "--out", out],
            "--rt-priority",
        ),
        (
            vec!["run", scenario, "--rt", "--no-rt", "--out", out],
            "cannot be used with",
        ),
        (
            vec!["run", scenario, "--rt", "--mode", "lockstep", "--out", out],
            "--rt needs --mode realtime",
        ),
        (
            vec!["run", scenario, "--stagger", "--no-stagger", "--out", out],
            "cannot be used with",
        ),
    ] {
        refused_naming(&args, expected);
    }
    // A range, and a human duration for bench fleet, are read; what stops these runs is the
    // next flag's value, refused as above.
    for (args, expected) in [
        (
            vec![
                "soak",
                scenario,
                "--duration",
                "0s",
                "--out",
                out,
                "--cores",
                "0-1",
            ],
            "--duration must be longer than zero",
        ),
        (
            vec![
                "bench",
                "fleet",
                "--duration",
                "15s",
                "--agents",
                "0",
                "--out",
                out,
            ],
            "--agents",
        ),
    ] {
        let output = coordinator(&args);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(expected), "{args:?}: {stderr}");
        assert!(!stderr.contains("--cores"), "{args:?}: {stderr}");
        assert!(!stderr.contains("--duration <"), "{args:?}: {stderr}");
    }
    assert!(!std::path::Path::new(out).exists(), "nothing may start");
}

/// Case 2 with the issue's poles at 500 Hz: on H_(b) (eigenvalues up to 3.6) the closed-loop
/// poles reach -7046 rad/s, which a 2 ms tick cannot fly.
fn case2_with_the_issues_exploding_poles() -> String {
    let case2 = std::fs::read_to_string(paths::scenario("paper-case2-cooperative.toml")).unwrap();
    let text = case2
        .replace(
            "k = [2.0, 2.0]\nf = 0.01\ng = 2.0",
            "poles = [[-200.0, 0.0], [-300.0, 0.0], [-400.0, 0.0]]",
        )
        .replace("loop_rate_hz = 1000.0", "loop_rate_hz = 500.0");
    assert!(text.contains("poles =") && text.contains("500.0"));
    text
}

/// Gains that Proposition 1 accepts in continuous time but that the fleet's sampled loop cannot
/// fly (poles far beyond the loop rate) are refused before anything runs, naming the rate.
#[test]
fn gains_stable_on_paper_but_not_at_the_loop_rate_are_refused() {
    let text = case2_with_the_issues_exploding_poles();
    fails_with(
        &text,
        &["`gains`", "sampled closed loop is unstable at 500 Hz"],
    );
    let dir = tempfile::tempdir().unwrap();
    let path = write_scenario(dir.path(), &text);
    let out = dir.path().join("run");
    let output = coordinator(&["simulate", &path, "--out", out.to_str().unwrap(), "--quiet"]);
    assert_eq!(output.status.code(), Some(2));
    assert!(!out.exists(), "nothing may be simulated");
    // The same poles at a rate that can fly them are accepted.
    let fast = text.replace("loop_rate_hz = 500.0", "loop_rate_hz = 100000.0");
    let path = write_scenario(dir.path(), &fast);
    let output = coordinator(&["design", &path]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
}

/// `design` on a refused design shows what it computed, not only the error: H, its
/// eigenvalues and the pole table with the failing entries marked, then exit 2; `--json` the
/// same with each mode's verdict.
#[test]
fn design_shows_h_and_the_marked_poles_of_a_refused_design() {
    let case2 = std::fs::read_to_string(paths::scenario("paper-case2-cooperative.toml")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    // Sampled loop refused: the issue's poles at 500 Hz.
    let exploding = case2_with_the_issues_exploding_poles();
    let path = write_scenario(dir.path(), &exploding);
    let out = coordinator(&["design", &path]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("sampled closed loop is unstable at 500 Hz"),
        "{stderr}"
    );
    for shown in ["H = L + Q", "eigenvalues of H: 0.0810", "-7371.6757"] {
        assert!(stdout.contains(shown), "`{shown}` missing from: {stdout}");
    }
    let marked = stdout
        .lines()
        .filter(|l| l.contains("<- grows from tick to tick at 500 Hz"))
        .count();
    assert_eq!(
        marked, 4,
        "the four fast modes marked, the slowest not: {stdout}"
    );
    assert!(!stdout.contains("stable: every pole"), "{stdout}");

    let out = coordinator(&["design", &path, "--json"]);
    assert_eq!(out.status.code(), Some(2));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    assert_eq!(json["stable"], false);
    assert!(
        json["refused"].as_str().unwrap().contains("500 Hz"),
        "{json}"
    );
    let verdicts: Vec<bool> = json["modes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["stable_sampled"].as_bool().unwrap())
        .collect();
    assert_eq!(verdicts, [true, false, false, false, false]);

    // Refused in continuous time (Proposition 1): a negative integral gain.
    let unstable = case2.replace("f = 0.01", "f = -0.01");
    let path = write_scenario(dir.path(), &unstable);
    let out = coordinator(&["design", &path]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stdout.contains("H = L + Q") && stdout.contains("<- Re >= 0"),
        "{stdout}"
    );
}

/// Physics a scenario probably did not mean is said, not flown silently: agents at one point
/// and links out of range at the start (warnings before anything flies), an agent below the
/// ground (refused, key named), a fleet that falls with nothing under it (a warning at the
/// end), and the ground plane that stops it.
#[test]
fn silent_physics_mistakes_are_warned_of_and_a_ground_plane_stops_the_fall() {
    let case2 = std::fs::read_to_string(paths::scenario("paper-case2-cooperative.toml")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    // Agent 2 on top of agent 1, agent 5 moved 10 m out: links 1-2 fine, 4-5 out of range.
    let crowded = case2
        .replace(
            "position_m = [1.0, 0.0, 0.0]",
            "position_m = [0.0, 0.0, 0.0]",
        )
        .replace(
            "position_m = [4.2, 0.0, 0.0]",
            "position_m = [13.0, 0.0, 0.0]",
        );
    let path = write_scenario(dir.path(), &crowded);
    let out = coordinator(&["design", &path]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains("agents 1 and 2 start at the same point")
            && stderr.contains("`agents[1].position_m`"),
        "{stderr}"
    );
    assert!(
        stderr.contains("`comm_range_m`")
            && stderr.contains("1 of 4 links")
            && stderr.contains("4-5"),
        "{stderr}"
    );

    // Below the ground at the start: refused, naming the agent's key.
    let buried = case2
        .replace("comm_range_m = 4.0", "comm_range_m = 4.0\nground_z_m = 0.5")
        .replace(
            "position_m = [2.0, 0.0, 0.0]",
            "position_m = [2.0, 0.0, 1.0]",
        );
    let path = write_scenario(dir.path(), &buried);
    let out = coordinator(&["design", &path]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("`agents[0].position_m`") && stderr.contains("below the ground"),
        "{stderr}"
    );

    // A reference that goes down 0.5 m/s: with nothing under them the agents fall 80 m.
    let falling = case2.replace("slope = 0.5", "slope = -0.5");
    // Simulated without plots: its stderr and summary.json.
    let simulate = |text: &str, name: &str| {
        let path = write_scenario(dir.path(), text);
        let run = dir.path().join(name);
        let out = coordinator(&[
            "simulate",
            &path,
            "--out",
            run.to_str().unwrap(),
            "--no-plots",
            "--quiet",
        ]);
        let stderr = String::from_utf8_lossy(&out.stderr).to_string();
        assert!(out.status.success(), "{stderr}");
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap())
                .unwrap();
        (stderr, summary)
    };
    let (stderr, summary) = simulate(&falling, "falling");
    assert!(stderr.contains("agent 1 fell to z = -"), "{stderr}");
    assert!(
        summary["warnings"].as_array().unwrap().len() >= 5,
        "{summary}"
    );
    assert!(summary["agents"][0]["min_altitude_m"].as_f64().unwrap() < -70.0);

    // The same with a ground at z = -5 m: nobody goes below it, and the landing is said.
    let grounded = falling.replace(
        "comm_range_m = 4.0",
        "comm_range_m = 4.0\nground_z_m = -5.0",
    );
    let (stderr, summary) = simulate(&grounded, "grounded");
    assert!(!stderr.contains("fell to"), "{stderr}");
    assert!(
        stderr.contains("came down on the ground (ground_z_m = -5 m)"),
        "{stderr}"
    );
    for agent in summary["agents"].as_array().unwrap() {
        assert!(agent["min_altitude_m"].as_f64().unwrap() >= -5.0, "{agent}");
    }
}

/// A loop made unstable by a delay grows without overflowing for a long while (1e10 m after
/// 160 s at 210 ms): it is stopped as diverged once it leaves what a quadrotor can reach, with
/// the agent and tick named and the records kept, instead of exiting 0.
#[test]
fn a_diverging_delayed_fleet_is_stopped_as_diverged() {
    let case2 = std::fs::read_to_string(paths::scenario("paper-case2-cooperative.toml")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let delayed = format!(
        "{}\n[network]\ndelay_ms = 210.0\n",
        case2.replace("comm_range_m = 4.0\n", "")
    );
    let path = write_scenario(dir.path(), &delayed);
    let run = dir.path().join("run");
    let out = coordinator(&[
        "simulate",
        &path,
        "--out",
        run.to_str().unwrap(),
        "--no-plots",
        "--quiet",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("diverged") && stderr.contains("at tick"),
        "{stderr}"
    );
    let rows = std::fs::read_to_string(run.join("trajectory.csv"))
        .unwrap()
        .lines()
        .count();
    assert!(
        rows > 100,
        "the records up to the divergence are kept: {rows} lines"
    );
}

/// Plotting is bounded whatever the data: a run whose records hold 1e45 m and NaN (a diverged
/// run's) is drawn, clipped and said so, instead of keeping a core busy for minutes. The
/// deadline only catches a hang: drawing takes about a second.
#[test]
fn plots_of_huge_and_non_finite_values_are_clipped_and_finish() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    common::simulate(&paths::scenario("paper-case2-cooperative.toml"), &run);
    let trajectory = run.join("trajectory.csv");
    let text = std::fs::read_to_string(&trajectory).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    // Agent 5's altitude (column 5) becomes huge, then NaN, over the second half of the run.
    let rows = lines.len();
    for (i, line) in lines.iter_mut().enumerate().skip(rows / 2) {
        let mut fields: Vec<String> = line.split(',').map(String::from).collect();
        if fields[1] == "5" {
            fields[4] = if i % 2 == 0 {
                "1e45".into()
            } else {
                "NaN".into()
            };
            *line = fields.join(",");
        }
    }
    std::fs::write(&trajectory, lines.join("\n") + "\n").unwrap();
    let mut plot = common::coordinator()
        .args(["plot", run.to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let started = std::time::Instant::now();
    while plot.try_wait().unwrap().is_none() {
        if started.elapsed() > std::time::Duration::from_secs(300) {
            plot.kill().unwrap();
            panic!("`coordinator plot` still drawing after 300 s");
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    assert_plotted(&plot.wait_with_output().unwrap(), &run);
}

/// `--json` means the same for every command: alone or with `-` the document goes to stdout
/// (and the text stays off it); with a file name it goes into that file and the text is printed
/// as usual. No file named `-` is ever written.
#[test]
fn json_goes_to_stdout_or_to_the_file_named_the_same_everywhere() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = paths::scenario("paper-case2-cooperative.toml");
    let scenario = scenario.to_str().unwrap();
    for json in [vec!["--json"], vec!["--json", "-"]] {
        let mut args = vec!["design", scenario];
        args.extend(&json);
        let out = common::coordinator()
            .args(&args)
            .current_dir(dir.path())
            .output()
            .unwrap();
        assert!(out.status.success());
        let value: serde_json::Value = serde_json::from_slice(&out.stdout).expect("only JSON");
        assert_eq!(value["agents"], 5, "{json:?}");
        assert!(
            !dir.path().join("-").exists(),
            "{json:?} wrote a file named -"
        );
    }
    let file = dir.path().join("design.json");
    let out = coordinator(&["design", scenario, "--json", file.to_str().unwrap()]);
    assert!(out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("H = L + Q"),
        "the text as usual"
    );
    let value: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
    assert_eq!(value["agents"], 5);
    // `list` reads the same flag.
    let out = coordinator(&["list", "--json", "-"]);
    assert!(out.status.success());
    let fleets: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert!(fleets.is_array(), "{fleets}");
}

/// `--out` never mixes two runs: a directory holding an earlier run is emptied of its files
/// first; a non-empty directory with no run in it is refused (nothing written, nothing removed)
/// unless `--force`.
#[test]
fn out_directories_never_mix_two_runs() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let scenario = paths::scenario("paper-case2-cooperative.toml");
    common::simulate(&scenario, &out);
    // A file of the earlier run that the next one does not write (a fleet run's timing).
    std::fs::create_dir_all(out.join("timing")).unwrap();
    std::fs::write(out.join("timing/agent-9-compute_ns.hgrm"), "old").unwrap();
    common::simulate(&scenario, &out);
    assert!(
        !out.join("timing").exists(),
        "the earlier run's timing/ stayed"
    );
    assert!(out.join("summary.json").is_file());

    let other = dir.path().join("notes");
    std::fs::create_dir_all(&other).unwrap();
    std::fs::write(other.join("notes.txt"), "mine").unwrap();
    let args = [
        "simulate",
        scenario.to_str().unwrap(),
        "--out",
        other.to_str().unwrap(),
    ];
    let output = coordinator(&[&args[..], &["--no-plots", "--quiet"]].concat());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("holds no finished run")
            && stderr.contains("notes.txt")
            && stderr.contains("--force"),
        "{stderr}"
    );
    assert!(!other.join("summary.json").exists(), "nothing written");
    let output = coordinator(&[&args[..], &["--no-plots", "--quiet", "--force"]].concat());
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert_eq!(
        std::fs::read_to_string(other.join("notes.txt")).unwrap(),
        "mine"
    );
}

/// No command but the run itself writes onto a run's files, and a record file cut short is not
/// read as the whole run.
#[test]
fn a_runs_own_files_are_neither_overwritten_nor_read_when_cut() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    common::simulate(&paths::scenario("paper-case2-cooperative.toml"), &run);
    let run_arg = run.to_str().unwrap();
    let summary = run.join("summary.json");
    let before = std::fs::read(&summary).unwrap();
    let onto_summary = coordinator(&["report", run_arg, "--json", summary.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&onto_summary.stderr);
    assert_eq!(onto_summary.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("--json") && stderr.contains("summary.json of the run"),
        "{stderr}"
    );
    assert_eq!(
        std::fs::read(&summary).unwrap(),
        before,
        "the summary was overwritten"
    );
    let plot = run.join("altitude.png");
    let onto_plot = coordinator(&[
        "compare",
        run_arg,
        run_arg,
        "--plot",
        plot.to_str().unwrap(),
    ]);
    assert_eq!(onto_plot.status.code(), Some(2));
    let nowhere = coordinator(&["compare", run_arg, run_arg, "--plot", "no-such-dir/x.png"]);
    let stderr = String::from_utf8_lossy(&nowhere.stderr);
    assert!(
        stderr.contains("the folder no-such-dir does not exist"),
        "{stderr}"
    );

    // Cut mid-row, as a full disk or a stopped copy leaves it.
    let trajectory = run.join("trajectory.csv");
    let text = std::fs::read_to_string(&trajectory).unwrap();
    std::fs::write(&trajectory, &text[..text.len() / 2]).unwrap();
    for command in ["report", "plot"] {
        let cut = coordinator(&[command, run_arg]);
        let stderr = String::from_utf8_lossy(&cut.stderr);
        assert_eq!(cut.status.code(), Some(2), "{command}: {stderr}");
        assert!(stderr.contains("was cut short"), "{command}: {stderr}");
    }
    // Cut at a row's end: fewer record ticks than the summary counted.
    let whole_rows = &text[..text[..text.len() / 2].rfind('\n').unwrap() + 1];
    std::fs::write(&trajectory, whole_rows).unwrap();
    let cut = coordinator(&["report", run_arg]);
    let stderr = String::from_utf8_lossy(&cut.stderr);
    assert!(
        stderr.contains("record ticks") && stderr.contains("was cut short"),
        "{stderr}"
    );
}

/// Two runs that flew differently are said to be unlike before their figures are set side by
/// side, in the text and in the JSON.
#[test]
fn compare_says_when_the_runs_did_not_fly_alike() {
    let dir = tempfile::tempdir().unwrap();
    let (long, short) = (dir.path().join("long"), dir.path().join("short"));
    common::simulate(&paths::scenario("paper-case2-cooperative.toml"), &long);
    let shortened = common::shortened("paper-case2-cooperative.toml", 20.0, dir.path());
    common::simulate(&shortened, &short);
    let (long, short) = (long.to_str().unwrap(), short.to_str().unwrap());
    let text = coordinator(&["compare", long, short]);
    let stdout = String::from_utf8_lossy(&text.stdout);
    assert!(text.status.success());
    assert!(
        stdout.starts_with("warning: the runs did not fly alike (160 s against 20 s)"),
        "{stdout}"
    );
    let json = coordinator(&["compare", long, long, "--json"]);
    let json: serde_json::Value = serde_json::from_slice(&json.stdout).unwrap();
    assert_eq!(json["unlike"], serde_json::json!([]), "{json}");
}

/// The help examples of a subcommand (`coordinator bench fleet`: `["bench", "fleet"]`), each
/// as its arguments.
fn help_examples(subcommand: &[&str]) -> Vec<String> {
    let mut args = subcommand.to_vec();
    args.push("--help");
    let help = coordinator(&args);
    let help = String::from_utf8_lossy(&help.stdout).into_owned();
    let examples: Vec<String> = help
        .lines()
        .filter_map(|line| line.trim().strip_prefix("Example: coordinator "))
        // A shell redirection is the shell's: the command is what comes before it.
        .map(|example| example.split(" > ").next().unwrap_or(example).to_string())
        .collect();
    assert!(
        !examples.is_empty(),
        "{subcommand:?} --help has no example:\n{help}"
    );
    examples
}

/// A folder that holds the shipped `scenarios/`, as a new user's checkout does.
fn checkout_like() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    std::os::unix::fs::symlink(
        paths::workspace_root().join("scenarios"),
        dir.path().join("scenarios"),
    )
    .unwrap();
    dir
}

/// Splits an example into its arguments, quotes kept together (`--sweep "agents=5 rate=1"`).
fn example_args(example: &str) -> Vec<String> {
    let mut args = Vec::new();
    for (i, part) in example.split('"').enumerate() {
        if i % 2 == 1 {
            args.push(part.to_string());
        } else {
            args.extend(part.split_whitespace().map(str::to_string));
        }
    }
    args
}

/// The examples of the commands that fly for minutes (`run`, `soak`, `bench`) start as
/// written, in the order the help gives, and stop on Ctrl-C after a few seconds of flight with
/// exit status 130, keeping what they made. The four commands' examples fly side by side (one
/// after another within a command), each command in a domain of its own, so that their fleets
/// (named after the scenario, as a new user's are: `run`'s and `soak`'s share a name) meet
/// neither each other nor another test's. Left out: `host`, whose example listens on another
/// machine's address.
#[test]
fn the_long_help_examples_start_as_written_and_stop_on_ctrl_c() {
    let dir = checkout_like();
    let commands: [&[&str]; 4] = [
        &["run"],
        &["soak"],
        &["bench", "transport"],
        &["bench", "fleet"],
    ];
    std::thread::scope(|scope| {
        for (index, subcommand) in commands.into_iter().enumerate() {
            let dir = dir.path();
            let domain = format!("examples{}x{index}", std::process::id());
            // Removed when the thread that flew in it ends.
            let domain = common::EndedDomains(vec![domain]);
            scope.spawn(move || {
                for example in help_examples(subcommand) {
                    started_and_stopped_on_ctrl_c(&example, dir, &domain[0]);
                }
            });
        }
    });
    let runs = dir.path().join("runs");
    for made in [
        "rt/summary.json",
        "soak/soak-report.json",
        "bench-transport",
    ] {
        assert!(runs.join(made).exists(), "{made} kept after Ctrl-C");
    }
}

/// Start `coordinator EXAMPLE` in `dir`, let it fly for a few seconds, and insist that Ctrl-C
/// stops it with exit status 130, saying it was interrupted.
fn started_and_stopped_on_ctrl_c(example: &str, dir: &std::path::Path, domain: &str) {
    let mut child = common::coordinator()
        .args(example_args(example))
        .current_dir(dir)
        .env("QUADFLEET_DOMAIN", domain)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("coordinator");
    std::thread::sleep(std::time::Duration::from_secs(4));
    let early = child.try_wait().expect("status");
    if early.is_none() {
        // SAFETY: a signal to our own child, which has not been reaped.
        unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) };
    }
    let output = child.wait_with_output().expect("coordinator ends");
    let said = String::from_utf8_lossy(&output.stdout).into_owned()
        + &String::from_utf8_lossy(&output.stderr);
    assert_eq!(
        output.status.code(),
        Some(130),
        "`coordinator {example}` did not stop as Ctrl-C asks ({}):\n{said}",
        output.status
    );
    assert!(
        said.contains("interrupted"),
        "`coordinator {example}`:\n{said}"
    );
}

/// Every quick subcommand's help example runs as written, in the order the help gives, from a
/// folder that holds the shipped `scenarios/` (a new user's checkout). The long ones are
/// started and stopped above; left out here too: those that need a fleet flying (`status`,
/// `stop`) or `run`'s records (`compare`), and `clean`, which would tidy other tests' fleets.
#[test]
fn the_quick_help_examples_run_as_written_in_order() {
    let dir = checkout_like();
    for subcommand in [
        "design",
        "simulate",
        "sweep",
        "list",
        "report",
        "plot",
        "completions",
        "keys",
    ] {
        for example in help_examples(&[subcommand]) {
            let output = common::coordinator()
                .args(example_args(&example))
                .current_dir(dir.path())
                .output()
                .expect("coordinator");
            assert!(
                output.status.success(),
                "`coordinator {example}` failed ({}):\n{}",
                output.status,
                String::from_utf8_lossy(&output.stderr)
            );
        }
    }
}

/// A loop rate no agent can keep in real time (a 1 us tick) is refused before anything flies,
/// naming the file and the key; lockstep, which keeps no clock, takes it.
#[test]
fn a_realtime_period_no_agent_can_keep_is_refused_before_anything_starts() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_scenario(
        dir.path(),
        &GOOD.replace("duration_s = 1.0", "duration_s = 0.001\nloop_rate_hz = 1e6"),
    );
    let out_dir = dir.path().join("out");
    let out_text = out_dir.display().to_string();
    let fleet = common::fleet_name("period");
    let out = coordinator(&["run", &path, "--out", &out_text, "--fleet", &fleet]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "stderr: {stderr}");
    for expected in [
        "bad.toml",
        "`loop_rate_hz` = 1000000",
        "1.000 us",
        "100 us or more",
    ] {
        assert!(
            stderr.contains(expected),
            "expected `{expected}` in: {stderr}"
        );
    }
    assert!(!out_dir.exists(), "nothing was written");
    let time_scaled = coordinator(&[
        "run",
        &path,
        "--out",
        &out_text,
        "--fleet",
        &fleet,
        "--time-scale",
        "0.01",
    ]);
    let stderr = String::from_utf8_lossy(&time_scaled.stderr);
    assert!(!stderr.contains("100 us or more"), "{stderr}");
}
