//! The self-calibration through the instruments: a calibration captured on the virtual
//! lab's pseudo-terminals without the total station, self-calibrated from
//! the field alone (`rig calibrate --method self`), localizes the trajectory
//! within 1.2× the bound that includes the calibration's own uncertainty.

use hil_tests::*;
use lab::pipeline::{self, CalibrationMethod};
use localize::capture::CaptureKind;
use localize::localizer::StartMode;

#[test]
fn a_capture_without_tachymeter_self_calibrates() {
    let dir = tempfile::tempdir().expect("tempdir");
    let lab = lab(&office(), dir.path(), fixtures::faults::Faults::none());
    // What `capture-calibration --no-tachymeter` does.
    let mut no_tachymeter = lab.config.clone();
    if let Some(d) = no_tachymeter.devices.as_mut() {
        d.tachymeter = None;
    }
    let cal_path = dir.path().join("calibration.jsonl");
    capture(
        &no_tachymeter,
        &request(CaptureKind::Calibration, cal_path.clone(), None),
    )
    .expect("captures");
    let cal_capture = read(&cal_path);
    assert_eq!(cal_capture.records.len(), 40);
    assert!(cal_capture.records.iter().all(|r| r.reference.is_none()));
    let report = pipeline::calibrate_with(
        &lab.config,
        &cal_capture,
        CalibrationMethod::SelfCal { anchors: false },
    )
    .expect("self-calibrates");
    let (chi2, dof, p) = report.consistency.expect("a χ² test");
    assert!(p > 1e-3, "χ² {chi2} for {dof}");

    let mut req = request(
        CaptureKind::Trajectory,
        dir.path().join("trajectory.jsonl"),
        None,
    );
    req.calibration = Some(report.file.clone());
    capture(&lab.config, &req).expect("captures the trajectory");
    lab.server.stop().expect("stops");
    let traj = read(&dir.path().join("trajectory.jsonl"));
    let truth =
        localize::truth::Truth::read(&dir.path().join("trajectory.truth.json")).expect("truth");
    let poses = pipeline::localize(&lab.config, &traj, Some(&report.file), StartMode::Recursive)
        .expect("localizes");
    let e = pipeline::evaluate(&traj, &poses, Some(&truth)).expect("evaluates");
    let b = pipeline::bound(&lab.config, &traj, Some(&truth), Some(&report.file)).expect("bound");
    let (bp, ba) = (
        b.calibrated_rmse_position_m.expect("covariance"),
        b.calibrated_rmse_angle_deg.expect("covariance"),
    );
    eprintln!(
        "self-calibrated through the ptys: {:.4} cm {:.4}° | bound incl. calibration {:.4} cm {:.4}° ({:.2}×, {:.2}×)",
        e.rmse_position_m * 100.0,
        e.rmse_angle_deg,
        bp * 100.0,
        ba,
        e.rmse_position_m / bp,
        e.rmse_angle_deg / ba
    );
    assert_eq!(e.converged, e.points);
    assert!(e.rmse_position_m <= 1.2 * bp && e.rmse_angle_deg <= 1.2 * ba);
}
