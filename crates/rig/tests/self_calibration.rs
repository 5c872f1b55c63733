//! The self-calibration's anchors at the level of the rig: `rig calibrate --method self
//! --anchors` on the virtual office (ADC included) with only four of the
//! calibration points sighted by the tachymeter.

use fixtures::scenario::Scenario;
use fixtures::simulate::simulate;
use lab::pipeline::{self, CalibrationMethod};
use localize::localizer::StartMode;

/// Four references (the rest removed, as if only four poses were sighted):
/// G starts from them, their prisms enter the fit (rig.toml has the
/// tachymeter's geometry), one round passes the χ² test, and the trajectory
/// is within 1.2× the bound that includes the calibration's uncertainty.
#[test]
fn four_anchors_start_the_self_calibration_and_one_round_is_enough() {
    let scenario = Scenario::office().expect("office");
    let config = rig::sim::host_config(&scenario.host_view());
    let sim = simulate(&scenario, 1, false).expect("simulates");
    let mut capture = sim.calibration.capture.clone();
    rig::inputs::resolve_labels(&config, &mut capture).expect("labels");
    for r in capture.records.iter_mut().skip(4) {
        r.reference = None;
    }
    let report = pipeline::calibrate_with(
        &config,
        &capture,
        CalibrationMethod::SelfCal { anchors: true },
    )
    .expect("self-calibrates");
    let summary = report.self_calibration.expect("a self-calibration");
    assert!(summary.started_from_anchors, "{summary:?}");
    assert_eq!(summary.anchors_used, 4);
    assert_eq!(summary.rounds, 1, "{summary:?}");
    let (_, _, p) = report.consistency.expect("a χ² test");
    assert!(p > 1e-3);
    let file = &report.file;
    assert_eq!(file.poses.iter().filter(|p| p.prisms_used).count(), 4);
    // What `rig calibrate` reports: the bound at the refined poses, each
    // term adding to the one before.
    let at_poses = pipeline::calibration_bound(&config, &capture, file).expect("refined poses");
    assert_eq!(at_poses.points, 40);
    let (floors, total) = (
        at_poses.adc_rmse_position_m.expect("floors"),
        at_poses.calibrated_rmse_position_m.expect("covariance"),
    );
    assert!(at_poses.rmse_position_m < floors && floors < total);
    insta::assert_snapshot!(rig::report::calibration_summary(&report, Some(&at_poses)));

    let (traj, truth) = (&sim.trajectory.capture, &sim.trajectory.truth);
    let poses =
        pipeline::localize(&config, traj, Some(file), StartMode::Recursive).expect("localizes");
    let e = pipeline::evaluate(traj, &poses, Some(truth)).expect("evaluates");
    let b = pipeline::bound(&config, traj, Some(truth), Some(file)).expect("bound");
    let (bp, ba) = (
        b.calibrated_rmse_position_m.expect("covariance"),
        b.calibrated_rmse_angle_deg.expect("covariance"),
    );
    println!(
        "4 anchors: {:.4} cm {:.4}° | bound incl. calibration {:.4} cm {:.4}°",
        e.rmse_position_m * 100.0,
        e.rmse_angle_deg,
        bp * 100.0,
        ba
    );
    assert_eq!(e.converged, e.points);
    assert!(e.rmse_position_m <= 1.2 * bp && e.rmse_angle_deg <= 1.2 * ba);
}

/// Without `--method self`, `--anchors` is refused rather than ignored.
#[test]
fn anchors_need_the_self_method() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_rig"))
        .args([
            "calibrate",
            "--config",
            "rig.toml",
            "--capture",
            "c.jsonl",
            "--out",
            "o.toml",
            "--method",
            "joint",
            "--anchors",
        ])
        .output()
        .expect("runs rig");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--anchors applies to --method self only"),
        "{err}"
    );
}
