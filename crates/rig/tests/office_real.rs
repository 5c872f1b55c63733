//! The paper's office as a real room (office-real: finite coils, coil
//! offsets, survey errors, a conducting floor), seen by model.md's
//! point-dipole host, as the paper's host saw its office:
//! - the paper's method, weighed as the paper weighs (σ alone), lands
//!   where the paper measured in its office (10.6 cm), within 6-12 cm;
//! - the joint calibration fails its χ² test and its diagnosis names the
//!   floor; in office.toml it does not complain, and with one sensor's
//!   position 10 cm off in rig.toml it names that sensor.

use calib::joint::Suspect;
use fixtures::scenario::Scenario;
use fixtures::simulate::simulate;
use lab::config::RigConfig;
use lab::pipeline::{self, CalibrationMethod};
use localize::capture::Capture;
use localize::localizer::StartMode;
use localize::room::Side;
use std::path::Path;

fn office_real() -> (Scenario, RigConfig) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/scenarios/office-real.toml");
    let scenario = Scenario::load(&path).expect("office-real loads");
    let config = rig::sim::host_config(&scenario.host_view());
    (scenario, config)
}

/// The paper's calibration on the point-dipole host, localized from the
/// reference poses: (position RMSE m, angle RMSE °).
fn papers_method(scenario: &Scenario, config: &RigConfig, seed: u64) -> (f64, f64) {
    let sim = simulate(scenario, seed, false).expect("simulates");
    let (host, _) = pipeline::point_dipole_host(config, None);
    let paper = pipeline::calibrate_with(&host, &sim.calibration.capture, CalibrationMethod::Paper)
        .expect("the paper's calibration")
        .file;
    assert_eq!(paper.adc_noise_floor, Some(false), "σ alone, as the paper");
    let traj = &sim.trajectory.capture;
    let poses =
        pipeline::localize(&host, traj, Some(&paper), StartMode::Reference).expect("localizes");
    let e = pipeline::evaluate(traj, &poses, Some(&sim.trajectory.truth)).expect("evaluates");
    eprintln!(
        "office-real seed {seed}: the paper's method {:.2} cm / {:.2}°, {} of {} poses pass χ²",
        e.rmse_position_m * 100.0,
        e.rmse_angle_deg,
        e.converged,
        e.points
    );
    (e.rmse_position_m, e.rmse_angle_deg)
}

fn assert_in_the_papers_range(seed: u64, (p, _): (f64, f64)) {
    assert!(
        (0.06..=0.12).contains(&p),
        "seed {seed}: the paper's method {:.2} cm, not 6-12 cm",
        p * 100.0
    );
}

/// Five seeds, about 3 s in the test profile.
#[test]
fn the_papers_method_lands_where_the_paper_measured() {
    let (scenario, config) = office_real();
    for seed in 2019..=2023 {
        assert_in_the_papers_range(seed, papers_method(&scenario, &config, seed));
    }
}

fn joint(config: &RigConfig, capture: &Capture) -> pipeline::CalibrationReport {
    pipeline::calibrate_with(config, capture, CalibrationMethod::Joint).expect("joint")
}

#[test]
fn the_joint_calibration_in_office_real_names_the_floor() {
    let (scenario, config) = office_real();
    let sim = simulate(&scenario, scenario.seed(), false).expect("simulates");
    let report = joint(&config, &sim.calibration.capture);
    let d = report.diagnosis.as_ref().expect("the joint diagnoses");
    assert!(!d.passed, "{d}");
    match &d.suspect {
        Suspect::Conductor { plane, .. } => {
            assert_eq!(plane.side, Side::Below);
            assert!((plane.plane_z_m + 0.05).abs() < 1e-12);
        }
        other => panic!("expected the floor, got {other:?}\n{d}"),
    }
    let verdict = d.verdict().expect("a failed test has a verdict");
    assert!(verdict.contains("the floor"), "{verdict}");
    let record = report.file.consistency.as_ref().expect("[consistency]");
    assert_eq!(record.verdict.as_deref(), Some(verdict.as_str()));
    insta::assert_snapshot!(verdict);
}

fn office() -> (Scenario, RigConfig) {
    let scenario = Scenario::office().expect("office");
    let config = rig::sim::host_config(&scenario.host_view());
    (scenario, config)
}

#[test]
fn the_joint_calibration_in_office_does_not_complain() {
    let (scenario, config) = office();
    for seed in [2019u64, 7] {
        let sim = simulate(&scenario, seed, false).expect("simulates");
        let report = joint(&config, &sim.calibration.capture);
        let d = report.diagnosis.as_ref().expect("the joint diagnoses");
        assert!(d.passed, "seed {seed}: {d}");
        assert_eq!(d.verdict(), None);
        assert_eq!(d.suspect, Suspect::Nothing);
        assert!(d.standout_sensors.is_empty(), "seed {seed}: {d:?}");
        // The shares add up to the field's part of the test.
        let dof: f64 = d.sensors.iter().map(|(_, s)| s.dof).sum();
        let pose_dof: f64 = d.poses.iter().map(|(_, s, _)| s.dof).sum();
        assert!((dof - pose_dof).abs() < 1e-6 * dof, "{dof} vs {pose_dof}");
        let record = report.file.consistency.as_ref().expect("[consistency]");
        assert_eq!(record.verdict, None);
        assert!((record.statistic - d.test.statistic).abs() <= 1e-9 * d.test.statistic);
    }
}

#[test]
fn a_sensor_10_cm_off_its_surveyed_position_is_named() {
    let (scenario, mut config) = office();
    let sim = simulate(&scenario, scenario.seed(), false).expect("simulates");
    let moved = config.sensors[5].address;
    config.sensors[5].position_m[0] += 0.1;
    let report = joint(&config, &sim.calibration.capture);
    let d = report.diagnosis.as_ref().expect("the joint diagnoses");
    assert!(!d.passed, "{d}");
    match &d.suspect {
        Suspect::Sensors(named) => assert_eq!(
            named.iter().map(|a| a.0).collect::<Vec<_>>(),
            vec![moved],
            "{d}"
        ),
        other => panic!("expected sensor {moved}, got {other:?}\n{d}"),
    }
    let verdict = d.verdict().expect("verdict");
    assert!(verdict.contains(&format!("sensor {moved} (")), "{verdict}");
}
