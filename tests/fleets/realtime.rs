//! `coordinator run --mode realtime`: the agents' own clocks, a time scale, the paper's
//! Case 2 result, and clean shutdown on SIGINT.

use crate::common::*;

/// Case 2 in real time at ten times its speed, at 200 Hz instead of the paper's 1 kHz: at 1 kHz
/// that is a 100 us wall period, which five agents on two shared cores do not keep (49-86 % of
/// ticks overran here, the fleet fell up to 1 s behind and the links it kept depended on how
/// it was scheduled); at 200 Hz it is 500 us (0.7 % overran). The simulated result is the same
/// to 0.1 mm (final spread 0.9323 m at 200 Hz, 0.9324 m at 1 kHz).
fn realtime(name: &str, label: &str) -> (tempfile::TempDir, std::path::PathBuf, String) {
    let dir = temp_dir();
    let out = dir.path().join("run");
    let fleet = fleet_name(label);
    let scenario = with_settings(name, &[("loop_rate_hz", 200.0)], dir.path());
    // These tests judge links and tracking, not hang detection (tests/fleets/faults.rs does): a host
    // stall must not get an agent killed as hung. A fresh-clone CI run (stop 20) saw three
    // agents' states stop reaching the coordinator for 615 ms, past the 500 ms default.
    FleetRun::run(&scenario, &fleet, &out)
        .args(["--time-scale", "10", "--hang-timeout", "5s"])
        .run_ok();
    (dir, out, fleet)
}

#[test]
fn realtime_case2_noncooperative_loses_a_link_of_the_stretched_chain_around_80_s() {
    let _turn = fly(Flight::Alone);
    let (_dir, out, fleet) = realtime("paper-case2-noncooperative.toml", "rt-noncoop");
    // The chain stretches past the range around 80 s (Figure 9: link 4-5, which simulate and
    // lockstep lose at 80.44 s exactly). Links 2-3, 3-4 and 4-5 are then within 6 cm of each
    // other in length at the edge of the 4 m range (3.939, 3.940 and 3.995 m at 80.4 s), and a
    // 60-120 ms host stall at time scale 10 (0.6-1.2 s of stale neighbour states) can make the
    // real-time fleet part another of them first (seen once: 3-4 at 78.4 s); any of them is
    // the paper's stretched chain.
    let loss = [(4, 5), (3, 4), (2, 3)]
        .into_iter()
        .filter_map(|(a, b)| first_loss(&out, a, b).map(|t| (t, a, b)))
        .min_by(|x, y| x.0.total_cmp(&y.0));
    let Some((loss_s, a, b)) = loss else {
        panic!(
            "no link of the chain lost; links.csv:\n{}\nsummary:\n{}",
            std::fs::read_to_string(out.join("links.csv")).unwrap_or_default(),
            std::fs::read_to_string(out.join("summary.json")).unwrap_or_default()
        )
    };
    assert!(
        (70.0..=90.0).contains(&loss_s),
        "{a}-{b} lost at {loss_s} s"
    );
    let summary = summary(&out);
    assert_eq!(summary["timing"]["mode"], "realtime");
    // Every record tick of every agent is there: 160 s at 10 Hz, both ends, 5 agents.
    let rows = std::fs::read_to_string(out.join("trajectory.csv"))
        .unwrap()
        .lines()
        .count()
        - 1;
    assert_eq!(rows, 1601 * 5);
    // Every agent flew every tick: 160 s at 200 Hz, 5 agents.
    assert_eq!(
        summary["timing"]["fleet"]["wake_lateness_ns"]["count"].as_u64(),
        Some(160 * 200 * 5)
    );
    assert_clean(&fleet);
}

#[test]
fn realtime_case2_cooperative_keeps_every_link() {
    let _turn = fly(Flight::Alone);
    let (_dir, out, fleet) = realtime("paper-case2-cooperative.toml", "rt-coop");
    let summary = summary(&out);
    assert!(
        summary["first_link_loss_s"].is_null(),
        "links lost: {}",
        summary["links_lost"]
    );
    assert!(
        summary["final_consensus_disagreement_m"].as_f64().unwrap() < 1.5,
        "final altitude spread {} m; timing: {}",
        summary["final_consensus_disagreement_m"],
        summary["timing"]["fleet"]
    );
    // The clock was started from a survey of this machine's cores (every core the fleet may
    // use: it is not pinned), at the start the survey found best.
    let placement = &summary["timing"]["phase_placement"];
    assert_eq!(placement["outcome"], "placed", "{placement}");
    assert_eq!(placement["survey_ms"].as_f64(), Some(200.0));
    assert!(!placement["cores"].as_array().unwrap().is_empty());
    let expected = placement["expected_lateness_us"].as_f64().unwrap();
    let random = placement["random_expected_lateness_us"].as_f64().unwrap();
    let worst = placement["worst_expected_lateness_us"].as_f64().unwrap();
    assert!(expected <= random && random <= worst, "{placement}");
    let start_us = placement["start_phase_us"].as_f64().unwrap();
    assert!(
        (0.0..500.0).contains(&start_us),
        "a 500 us period: {placement}"
    );
    // The host probe's place, inside the period: one, as the fleet is not pinned (pinned,
    // one per core surveyed).
    let probe_phases = placement["probe_phase_us"].as_array().unwrap();
    assert_eq!(probe_phases.len(), 1, "{placement}");
    assert!(
        probe_phases
            .iter()
            .all(|us| (0.0..500.0).contains(&us.as_f64().unwrap())),
        "{placement}"
    );
    assert_clean(&fleet);
}

/// A realtime fleet over the lossy network: each agent leaves its links' counts, and the
/// packets lost are the very ones `simulate` loses (the same seeded decisions), whatever the
/// transport did to the timing.
#[test]
fn a_realtime_fleet_loses_the_packets_simulate_loses_and_counts_them() {
    let _turn = fly(Flight::Alone);
    let (dir, out, fleet) = realtime("paper-case2-cooperative-bursts.toml", "rt-bursts");
    let sim = dir.path().join("sim");
    simulate(
        &with_settings(
            "paper-case2-cooperative-bursts.toml",
            &[("loop_rate_hz", 200.0)],
            dir.path(),
        ),
        &sim,
    );
    let (flown, simulated) = (summary(&out), summary(&sim));
    let links = |s: &serde_json::Value| -> Vec<(u64, u64, u64)> {
        s["network"]
            .as_array()
            .expect("a network section")
            .iter()
            .map(|l| {
                let n = |key: &str| l[key].as_u64().unwrap();
                (n("from"), n("to"), n("lost_packets"))
            })
            .collect()
    };
    assert_eq!(links(&flown).len(), 8, "{}", flown["network"]);
    assert_eq!(links(&flown), links(&simulated));
    for link in flown["network"].as_array().unwrap() {
        assert!(link["used_ticks"].as_u64().unwrap() > 20_000, "{link}");
    }
    assert_clean(&fleet);
}

/// `coordinator bench fleet ARGS` without cyclictest and the probe, its output and its
/// `fleet.json`.
fn bench_fleet(args: &[&str]) -> (std::process::Output, serde_json::Value) {
    let dir = temp_dir();
    let json = dir.path().join("fleet.json");
    let out = dir.path().join("bench");
    let mut all = vec!["bench", "fleet"];
    all.extend_from_slice(args);
    all.extend(["--no-cyclictest", "--no-probe", "--json"]);
    all.extend([json.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    let output = coordinator_output(&all);
    let report = std::fs::read_to_string(&json)
        .ok()
        .and_then(|text| serde_json::from_str(&text).ok())
        .unwrap_or_default();
    (output, report)
}

/// The whole fleet stopped (SIGSTOP) for 200 ms in the middle of a `bench fleet` case: every
/// agent catches up on the ticks it missed in one go and is back on its deadlines within the
/// case; the real-time settings are said in one line for the fleet, not per agent.
#[test]
fn a_fleet_stopped_for_200_ms_catches_up_and_is_back_on_time() {
    let _turn = fly(Flight::Alone);
    let (output, report) = bench_fleet(&["--agents", "3", "--duration", "3s", "--pause", "200ms"]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    assert_eq!(
        stderr.matches("real-time settings:").count(),
        1,
        "one line for the fleet: {stderr}"
    );
    assert!(!stderr.contains("NOT applied"), "{stderr}");
    // Turned off is not missing: nothing about cyclictest at all.
    assert!(!stderr.contains("cyclictest"), "{stderr}");
    // The table's figures carry their unit in the header.
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(stdout.contains("wake lateness p50/p99/max us"), "{stdout}");
    let case = &report["cases"][0];
    let recovery = &case["disturbance"];
    assert_eq!(recovery["kind"], "pause");
    assert!(
        recovery["not_applied"].as_array().unwrap().is_empty(),
        "{recovery}"
    );
    assert!(
        recovery["recovered_after_ns"].is_u64(),
        "the fleet was not back on its deadlines within the case: {recovery}"
    );
    // 200 ms at 1 kHz: about 200 missed ticks per agent, caught up rather than run late one by
    // one (host stalls only add to it).
    let caught_up = case["fleet"]["caught_up_ticks"].as_u64().unwrap();
    assert!(caught_up >= 3 * 150, "caught up {caught_up} ticks: {case}");
}

/// 64 agents at 2 kHz on one core need more CPU than the core gives (each wake-up alone costs
/// 10-16 us of CPU on these hosts: at least 1.3 cores): the fleet says so within a second of
/// flying, and the bench's line and `fleet.json` name it with its figures.
#[test]
fn a_fleet_over_its_cores_capacity_says_so() {
    let _turn = fly(Flight::Alone);
    let (output, report) = bench_fleet(&[
        "--agents",
        "64",
        "--topology",
        "ring",
        "--rate",
        "2000",
        "--duration",
        "2s",
        "--cores",
        "0",
    ]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{stderr}");
    let capacity = &report["cases"][0]["capacity"];
    assert_eq!(capacity["over_capacity"], true, "{capacity}\n{stdout}");
    assert_eq!(capacity["cores"], 1, "{capacity}");
    assert_eq!(capacity["agents"], 64, "{capacity}");
    assert!(
        capacity["needed_cores"].as_f64().unwrap_or(0.0) > 1.0,
        "{capacity}"
    );
    assert!(
        stdout.contains("64 agents at 2000 Hz: OVER CAPACITY: the fleet needs"),
        "{stdout}"
    );
    assert!(
        stderr.contains("OVER CAPACITY"),
        "said while flying: {stderr}"
    );
}

#[test]
fn sigint_stops_the_fleet_reaps_every_agent_and_keeps_the_records() {
    let _turn = fly(Flight::Beside);
    let dir = temp_dir();
    let out = dir.path().join("run");
    let fleet = fleet_name("sigint");
    let mut child = start_flying_fleet(&fleet, &out);
    assert!(
        fleet_processes(&fleet).len() >= 5,
        "the agents should be running"
    );
    // A second coordinator for the same fleet is refused, naming the running one.
    let second = FleetRun::run(
        &scenario("paper-case2-cooperative.toml"),
        &fleet,
        &dir.path().join("second"),
    )
    .output();
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("already running") && stderr.contains(&format!("pid {}", child.id())),
        "{stderr}"
    );
    // SAFETY: signalling our own child.
    unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) };
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "interrupted runs exit 130");
    let summary = summary(&out);
    assert_eq!(summary["timing"]["interrupted"], true);
    // `report` and `compare` say so, and how far it got.
    let report = run_ok(&["report", out.to_str().unwrap()]);
    let report = String::from_utf8_lossy(&report.stdout);
    assert!(
        report.contains("INTERRUPTED: interrupted at t = ")
            && report.contains("of the planned 160 s"),
        "{report}"
    );
    let compare = run_ok(&["compare", out.to_str().unwrap(), out.to_str().unwrap()]);
    let compare = String::from_utf8_lossy(&compare.stdout);
    assert!(
        compare.starts_with("warning: run A was interrupted"),
        "{compare}"
    );
    let rows = std::fs::read_to_string(out.join("trajectory.csv"))
        .unwrap()
        .lines()
        .count()
        - 1;
    assert!(rows >= 25 && rows.is_multiple_of(5), "{rows} rows kept");
    assert_clean(&fleet);
}

#[test]
fn interval_logs_hold_every_tick_as_the_run_goes() {
    let _turn = fly(Flight::Beside);
    let dir = temp_dir();
    let scenario = shortened("paper-case2-cooperative.toml", 20.0, dir.path());
    let out = dir.path().join("run");
    let fleet = fleet_name("hlog");
    FleetRun::run(&scenario, &fleet, &out)
        .args(["--time-scale", "10", "--report-interval", "500ms"])
        .args(["--hang-timeout", "5s", "--no-phase-placement"])
        .run_ok();
    assert!(
        summary(&out)["timing"].get("phase_placement").is_none(),
        "--no-phase-placement: the clock starts where it falls"
    );
    for agent in 1..=5 {
        let text = std::fs::read(out.join(format!("timing/agent-{agent}.hlog"))).unwrap();
        let part = runtime::timing::parse_interval_log(&text);
        let intervals = part.intervals;
        let lateness_samples = part
            .timings
            .histogram(quadfleet::runtime::timing::Figure::WakeLateness)
            .len();
        // 2 s of wall time in 0.5 s intervals, plus the last partial one.
        assert!(intervals >= 3, "agent {agent}: {intervals} intervals");
        // Every one of the 20 000 ticks is in exactly one interval.
        assert_eq!(lateness_samples, 20_000, "agent {agent}");
    }
    assert_clean(&fleet);
}

#[test]
fn list_shows_a_running_fleet_and_stop_ends_it_cleanly() {
    let _turn = fly(Flight::Beside);
    let dir = temp_dir();
    let out = dir.path().join("run");
    let fleet = fleet_name("stop");
    let mut child = start_flying_fleet(&fleet, &out);
    let list = run_ok(&["list", "--json"]);
    let fleets: serde_json::Value = serde_json::from_slice(&list.stdout).unwrap();
    let ours = fleets
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["fleet"] == fleet.as_str())
        .unwrap_or_else(|| panic!("{fleet} not in {fleets}"));
    assert_eq!(ours["agents"], 5);
    assert_eq!(ours["coordinator_pid"], child.id());
    assert!(ours["uptime_s"].as_f64().unwrap() >= 0.0);

    // `status` attaches to the fleet's own services as one more subscriber. A link counts as
    // up only while its samples are fresh (50 ms here), so one host stall can make a snapshot
    // show a link down: every link must be up in one of a few snapshots.
    let mut every_link_up = false;
    let mut tables = Vec::new();
    for _ in 0..5 {
        let status = run_ok(&["status", &fleet, "--once", "--json"]);
        let table: serde_json::Value = serde_json::from_slice(&status.stdout).unwrap();
        assert_eq!(table["coordinator_pid"], child.id());
        let agents = table["agents"].as_array().unwrap();
        assert_eq!(agents.len(), 5);
        for agent in agents {
            assert!(agent["tick"].as_u64().unwrap() > 0, "{agent}");
            assert!(agent["position_m"][2].as_f64().unwrap().is_finite());
        }
        every_link_up = agents
            .iter()
            .all(|agent| agent["links_up"] == agent["links_total"]);
        tables.push(table);
        if every_link_up {
            break;
        }
    }
    assert!(every_link_up, "a link down in every snapshot: {tables:#?}");

    run_ok(&["stop", &fleet]);
    assert_eq!(
        child.wait().unwrap().code(),
        Some(130),
        "a stopped run exits as interrupted"
    );
    assert_eq!(summary(&out)["timing"]["interrupted"], true);
    assert_clean(&fleet);

    let again = coordinator().args(["stop", &fleet]).output().unwrap();
    assert_eq!(again.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&again.stderr).contains("is not running"));
}

/// `sweep --mode realtime` flies each case as a fleet of agent processes, `--mode lockstep`
/// gives the simulated table exactly; the range swept from 4 m to 0.5 m loses every link.
#[test]
fn a_sweep_flies_its_cases_as_fleets() {
    let _turn = fly(Flight::Alone);
    let dir = temp_dir();
    let scenario = with_settings(
        "paper-case2-cooperative.toml",
        &[("duration_s", 10.0), ("loop_rate_hz", 200.0)],
        dir.path(),
    );
    let sweep = |mode: &str, extra: &[&str]| -> serde_json::Value {
        let out = dir.path().join(mode);
        let mut args = vec![
            "sweep",
            scenario.to_str().unwrap(),
            "--set",
            "comm_range_m=4,0.5",
            "--out",
            out.to_str().unwrap(),
            "--mode",
            mode,
            "--json",
        ];
        args.extend(extra);
        let output = run_ok(&args);
        serde_json::from_slice(&output.stdout).expect("the table as JSON")
    };
    let fleet = fleet_name("sweep");
    let simulated = sweep("simulate", &[]);
    let lockstep = sweep("lockstep", &["--fleet", &fleet]);
    let realtime = sweep(
        "realtime",
        &[
            "--fleet",
            &fleet,
            "--time-scale",
            "10",
            "--hang-timeout",
            "5s",
        ],
    );
    assert_eq!(simulated["mode"], "simulate");
    assert_eq!(lockstep["mode"], "lockstep");
    assert_eq!(realtime["mode"], "realtime");
    assert_eq!(
        lockstep["rows"], simulated["rows"],
        "lockstep is simulate, case by case"
    );
    let rows = realtime["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[0]["outcome"], "completed", "{realtime}");
    assert_eq!(rows[0]["links_lost"], 0, "{realtime}");
    assert_eq!(
        rows[1]["links_lost"], 4,
        "0.5 m parts every pair: {realtime}"
    );
    // Each case is a fleet run of its own, its timing measured by the agents.
    let case = summary(&dir.path().join("realtime/case-001"));
    assert_eq!(case["timing"]["mode"], "realtime");
    assert_clean(&fleet);
}
