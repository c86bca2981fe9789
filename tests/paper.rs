//! The paper's own numbers and results, reproduced from the shipped scenarios.

mod common;

use common::first_loss;
use nalgebra::Complex;
use quadfleet::paths;
use records::summary::Summary;
use scenario::Scenario;

fn simulate(name: &str) -> (Summary, tempfile::TempDir) {
    let scenario = Scenario::load(&paths::scenario(name)).expect("shipped scenario loads");
    let dir = tempfile::tempdir().expect("temp dir");
    let summary = simulation::simulate(&scenario, dir.path(), &Default::default(), |_| {})
        .expect("simulates");
    (summary, dir)
}

#[test]
fn design_reproduces_min_eigenvalue_and_poles_of_h_b() {
    let scenario = Scenario::load(&paths::scenario("paper-case2-cooperative.toml")).unwrap();
    let design = &scenario.certificate().design;
    assert!(
        (design.min_re_eigenvalue - 0.0810).abs() < 5e-5,
        "{}",
        design.min_re_eigenvalue
    );
    let slowest = &design.modes[0];
    for want in [
        Complex::new(-0.0785, 0.3938),
        Complex::new(-0.0785, -0.3938),
        Complex::new(-0.0050, 0.0),
    ] {
        assert!(
            slowest.poles.iter().any(|p| (p - want).norm() < 5e-4),
            "{want} not in {:?}",
            slowest.poles
        );
    }
}

#[test]
fn placing_the_paper_poles_gives_k_2_2_and_f_0_01() {
    let scenario = Scenario::load(&paths::scenario("paper-case1.toml")).unwrap();
    let gains = scenario.gains;
    assert!(
        (gains.k[0] - 2.0).abs() < 0.01 && (gains.k[1] - 2.0).abs() < 0.01,
        "{:?}",
        gains.k
    );
    assert!((gains.f - 0.01).abs() < 2e-4, "F = {}", gains.f);
    assert!((gains.g - gains.k[0]).abs() < 1e-12);
}

#[test]
fn case2_non_cooperative_loses_link_4_5_around_80_s() {
    let (summary, dir) = simulate("paper-case2-noncooperative.toml");
    // As in the paper, the 4-5 link is the one that breaks.
    assert_eq!(summary.links_lost, vec![[4, 5]]);
    let causes: Vec<&str> = summary.link_losses.iter().map(|l| l.cause.key()).collect();
    assert_eq!(causes, ["range"], "{:?}", summary.link_losses);
    let loss_4_5_s = first_loss(dir.path(), 4, 5).expect("4-5 lost");
    assert!(
        (70.0..=90.0).contains(&loss_4_5_s),
        "4-5 lost at {loss_4_5_s} s"
    );
}

#[test]
fn case2_cooperative_keeps_every_link_and_followers_catch_up() {
    let (summary, _dir) = simulate("paper-case2-cooperative.toml");
    assert_eq!(summary.first_link_loss_s, None);
    assert!(summary.links_lost.is_empty());
    // The obstacle stretched the fleet, and after it the followers close up on the leader.
    assert!(
        summary.max_consensus_disagreement_m > 10.0,
        "{}",
        summary.max_consensus_disagreement_m
    );
    assert!(
        summary.final_consensus_disagreement_m < 1.5,
        "{}",
        summary.final_consensus_disagreement_m
    );
    for agent in &summary.agents {
        assert!(
            agent.final_tracking_error_m < 1.5,
            "agent {}: {}",
            agent.id,
            agent.final_tracking_error_m
        );
    }
}

#[test]
fn case2_li2013_benchmark_loses_link_4_5_around_80_s() {
    let (summary, dir) = simulate("paper-case2-li2013.toml");
    let loss_4_5_s = first_loss(dir.path(), 4, 5).expect("4-5 lost");
    assert!(
        (70.0..=90.0).contains(&loss_4_5_s),
        "4-5 lost at {loss_4_5_s} s"
    );
    assert!(summary.agents[4].final_tracking_error_m > 5.0);
}

#[test]
fn case1_tracks_all_four_channels() {
    let (summary, dir) = simulate("paper-case1.toml");
    for agent in &summary.agents {
        assert!(
            agent.final_tracking_error_m < 0.1,
            "agent {}: {}",
            agent.id,
            agent.final_tracking_error_m
        );
        for (channel, error) in agent.final_attitude_error_rad.iter().enumerate() {
            assert!(
                *error < 0.05,
                "agent {} channel {channel}: {error}",
                agent.id
            );
        }
        assert_eq!(agent.thrust_saturations, 0);
    }
    let trajectory = std::fs::read_to_string(dir.path().join("trajectory.csv")).unwrap();
    let mut lines = trajectory.lines();
    assert!(lines.next().unwrap().starts_with("t_s,agent,x_m,y_m,z_m,"));
    // 160 s at 10 Hz, both ends included, 5 agents.
    assert_eq!(lines.count(), 1601 * 5);
}
