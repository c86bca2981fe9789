//! Formation flight: x and y tracked through the attitude, offsets and shape changes, in
//! `simulate`, lockstep (byte-equal) and realtime fleets of real agent processes.

use crate::common::*;
use std::path::Path;

/// Per agent (from 1), the (x, y, z) of each record at time `t_s` in trajectory.csv.
fn positions_at(dir: &Path, t_s: f64) -> Vec<[f64; 3]> {
    let text = std::fs::read_to_string(dir.join("trajectory.csv")).expect("trajectory.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let column = |name: &str| header.iter().position(|h| *h == name).expect(name);
    let (t, agent, x, y, z) = (
        column("t_s"),
        column("agent"),
        column("x_m"),
        column("y_m"),
        column("z_m"),
    );
    let mut rows: Vec<(usize, [f64; 3])> = lines
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|f| (f[t].parse::<f64>().unwrap() - t_s).abs() < 1e-9)
        .map(|f| {
            let value = |c: usize| f[c].parse::<f64>().unwrap();
            (f[agent].parse().unwrap(), [value(x), value(y), value(z)])
        })
        .collect();
    rows.sort_by_key(|r| r.0);
    rows.into_iter().map(|r| r.1).collect()
}

/// The largest distance of an agent from its place: the leader's position plus its offset
/// less the leader's.
fn worst_place_error_m(positions: &[[f64; 3]], offsets: &[[f64; 3]]) -> f64 {
    let leader = positions[0];
    positions
        .iter()
        .zip(offsets)
        .map(|(p, d)| {
            let place: Vec<f64> = (0..3).map(|a| leader[a] - offsets[0][a] + d[a]).collect();
            (0..3)
                .map(|a| (p[a] - place[a]).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .fold(0.0, f64::max)
}

const V_SHAPE: [[f64; 3]; 5] = [
    [0.0, 0.0, 0.0],
    [-1.5, 1.5, 0.0],
    [-1.5, -1.5, 0.0],
    [-3.0, 3.0, 0.0],
    [-3.0, -3.0, 0.0],
];
const COLUMN: [[f64; 3]; 5] = [
    [0.0, 0.0, 0.0],
    [-1.5, 0.0, 0.0],
    [-3.0, 0.0, 0.0],
    [-4.5, 0.0, 0.0],
    [-6.0, 0.0, 0.0],
];

#[test]
fn simulate_flies_the_v_under_both_leaders_and_reports_its_formation() {
    let _turn = fly(Flight::OffClock);
    let dir = temp_dir();
    let mut first_45_loss = Vec::new();
    for name in [
        "formation-v-cooperative.toml",
        "formation-v-noncooperative.toml",
    ] {
        let out = dir.path().join(name);
        simulate(&scenario(name), &out);
        let summary = summary(&out);
        let formation = &summary["formation"];
        assert_eq!(formation["shape_changes_s"], serde_json::json!([90.0]));
        // In its shape before the block and at the end, far from it while agent 5 is held.
        let final_m = formation["final_formation_error_m"].as_f64().unwrap();
        let max_m = formation["max_formation_error_m"].as_f64().unwrap();
        assert!(final_m < 1.0 && max_m > 5.0, "{name}: {formation}");
        let before_block = positions_at(&out, 49.0);
        let v = [
            [-2.0, 2.0, 0.0],
            [-1.0, 1.0, 0.0],
            [0.0, 0.0, 0.0],
            [-1.0, -1.0, 0.0],
            [-2.0, -2.0, 0.0],
        ];
        let before = worst_place_error_m(&before_block, &v);
        assert!(before < 0.05, "{name}: {before} m off the V at 49 s");
        assert_eq!(summary["separation"]["min_separation_m"], 0.5);
        first_45_loss.push(first_loss(&out, 4, 5).expect("4-5 lost in the V"));
    }
    // The cooperative leader holds the fleet together longer, as in the paper's Case 2.
    assert!(
        first_45_loss[0] > first_45_loss[1] + 3.0,
        "4-5 lost at {first_45_loss:?} (H_(b), H_(a))"
    );
}

#[test]
fn the_plots_of_a_formation_flight_hold_a_top_view_and_the_position_channels() {
    let _turn = fly(Flight::OffClock);
    let dir = temp_dir();
    let out = dir.path().join("run");
    let shape = shortened("formation-shape-change.toml", 45.0, dir.path());
    simulate(&shape, &out);
    run_ok(&["plot", out.to_str().unwrap()]);
    for file in [
        "top_view.png",
        "position_x.png",
        "position_y.png",
        "altitude.png",
    ] {
        let bytes = std::fs::metadata(out.join(file)).map_or(0, |m| m.len());
        assert!(bytes > 10_000, "{file}: {bytes} bytes");
    }
    // The paper's scenarios fly no formation: no x-y plots beside their figures.
    let paper = dir.path().join("paper");
    simulate(
        &shortened("paper-case2-cooperative.toml", 5.0, dir.path()),
        &paper,
    );
    run_ok(&["plot", paper.to_str().unwrap()]);
    assert!(!paper.join("top_view.png").exists());
    assert!(!paper.join("position_x.png").exists());
}

#[test]
fn lockstep_equals_simulate_with_formations_and_shape_changes() {
    let _turn = fly(Flight::OffClock);
    let dir = temp_dir();
    let shape = shortened("formation-shape-change.toml", 50.0, dir.path());
    let sim = dir.path().join("sim");
    let run = dir.path().join("run");
    simulate(&shape, &sim);
    let fleet = fleet_name("formation-ls");
    FleetRun::run(&shape, &fleet, &run).lockstep().run_ok();
    let expected = std::fs::read(sim.join("trajectory.csv")).unwrap();
    let actual = std::fs::read(run.join("trajectory.csv")).unwrap();
    assert!(expected.len() > 10_000);
    assert!(
        expected == actual,
        "lockstep trajectory.csv differs from simulate's"
    );
    assert_eq!(summary(&sim)["formation"], summary(&run)["formation"]);
    // Both shapes were flown: the V before the second change, the column after.
    assert!(worst_place_error_m(&positions_at(&sim, 39.0), &V_SHAPE) < 0.05);
    assert!(worst_place_error_m(&positions_at(&sim, 49.9), &COLUMN) < 0.1);
    assert_clean(&fleet);
}

#[test]
fn a_shape_change_is_flown_in_realtime() {
    let _turn = fly(Flight::Beside);
    let dir = temp_dir();
    let out = dir.path().join("run");
    let fleet = fleet_name("formation-rt");
    FleetRun::run(&scenario("formation-shape-change.toml"), &fleet, &out)
        .args(["--time-scale", "4"])
        .run_ok();
    let summary = summary(&out);
    assert_eq!(summary["outcome"], "completed");
    // Each shape held before the next change, as simulate flies it.
    let line_abreast = [
        [0.0, 0.0, 0.0],
        [0.0, 1.5, 0.0],
        [0.0, -1.5, 0.0],
        [0.0, 3.0, 0.0],
        [0.0, -3.0, 0.0],
    ];
    for (t_s, shape, name) in [
        (19.0, line_abreast, "line abreast"),
        (39.0, V_SHAPE, "V"),
        (59.9, COLUMN, "column"),
    ] {
        let error = worst_place_error_m(&positions_at(&out, t_s), &shape);
        assert!(error < 0.1, "{name} at {t_s} s: {error} m off");
    }
    let formation = &summary["formation"];
    assert!(
        formation["final_formation_error_m"].as_f64().unwrap() < 0.1,
        "{formation}"
    );
    assert_eq!(summary["separation"]["breaches"], 0, "{summary}");
    assert_clean(&fleet);
}

/// A formation key where it cannot be flown is refused before anything starts.
#[test]
fn formation_keys_without_a_formation_are_refused_naming_the_key() {
    let dir = temp_dir();
    let text = std::fs::read_to_string(scenario("paper-case2-cooperative.toml"))
        .unwrap()
        .replace(
            "[[reference.z]]",
            "[[reference.x]]\nkind = \"ramp\"\nslope = 0.2\n\n[[reference.z]]",
        );
    let path = dir.path().join("x-without-formation.toml");
    std::fs::write(&path, text).unwrap();
    let out_dir = dir.path().join("run");
    let out = coordinator_output(&[
        "simulate",
        path.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("x-without-formation.toml:")
            && stderr.contains("`reference.x`")
            && stderr.contains("[formation]"),
        "{stderr}"
    );
    assert!(
        !out_dir.exists(),
        "nothing is written for a refused scenario"
    );
}

/// `run.mcap`'s 3-D scene moves with the fleet in the plane: the frames on `/tf` start where
/// the agents take off and end where trajectory.csv has them, metres along x and y away.
#[test]
fn the_foxglove_scene_moves_with_the_formation() {
    let _turn = fly(Flight::OffClock);
    let dir = temp_dir();
    let out = dir.path().join("sim");
    let shape = shortened("formation-shape-change.toml", 45.0, dir.path());
    run_ok(&[
        "simulate",
        shape.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--no-plots",
        "--quiet",
        "--mcap",
    ]);
    let bytes = std::fs::read(out.join("run.mcap")).unwrap();
    let frames: Vec<serde_json::Value> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == "/tf")
        .map(|m| serde_json::from_slice(&m.data).unwrap())
        .collect();
    let translation = |frame: &serde_json::Value, agent: usize| {
        let t = &frame["transforms"][agent]["translation"];
        [t["x"].as_f64().unwrap(), t["y"].as_f64().unwrap()]
    };
    let summary = summary(&out);
    for agent in 0..5 {
        let first = translation(&frames[0], agent);
        let last = translation(frames.last().unwrap(), agent);
        let end = &summary["agents"][agent]["final_position_m"];
        assert!(
            (last[0] - end[0].as_f64().unwrap()).abs() < 1e-9,
            "{last:?} {end}"
        );
        assert!(
            (last[1] - end[1].as_f64().unwrap()).abs() < 1e-9,
            "{last:?} {end}"
        );
        // 45 s at 0.3 m/s along x, less each agent's place behind the leader.
        assert!(
            last[0] - first[0] > 6.0,
            "agent {}: {first:?} -> {last:?}",
            agent + 1
        );
    }
}
