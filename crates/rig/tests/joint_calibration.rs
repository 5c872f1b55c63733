//! The joint calibration's claims at the level of the rig: the joint calibration on the
//! virtual office (ADC included), against the bound that includes the
//! calibration's own uncertainty, and with a mis-sighted calibration point.

use fixtures::scenario::Scenario;
use fixtures::simulate::simulate;
use lab::config::RigConfig;
use lab::pipeline::{self, CalibrationMethod};
use localize::capture::Capture;
use localize::localizer::StartMode;
use nalgebra::Vector3;

mod common;

fn office() -> (Scenario, RigConfig) {
    let scenario = Scenario::office().expect("office");
    let config = rig::sim::host_config(&scenario.host_view());
    (scenario, config)
}

/// Position (m) and angle (°) RMSE of the trajectory with a calibration, and
/// whether every pose converged and passed its χ² test.
fn errors(
    config: &RigConfig,
    traj: &Capture,
    truth: &localize::truth::Truth,
    cal: &calib::CalibrationFile,
) -> (f64, f64, bool) {
    let poses =
        pipeline::localize(config, traj, Some(cal), StartMode::Recursive).expect("localizes");
    let e = pipeline::evaluate(traj, &poses, Some(truth)).expect("evaluates");
    (e.rmse_position_m, e.rmse_angle_deg, e.converged == e.points)
}

#[test]
fn joint_calibration_reaches_what_the_data_allow() {
    let (scenario, config) = office();
    for seed in [1u64, 2, 3] {
        let sim = simulate(&scenario, seed, false).expect("simulates");
        let (traj, truth) = (&sim.trajectory.capture, &sim.trajectory.truth);
        let joint =
            pipeline::calibrate_with(&config, &sim.calibration.capture, CalibrationMethod::Joint)
                .expect("joint");
        assert!(
            joint.flagged.is_empty(),
            "seed {seed}: flagged {:?}",
            joint.flagged
        );
        let paper =
            pipeline::calibrate_with(&config, &sim.calibration.capture, CalibrationMethod::Paper)
                .expect("paper");
        let b = pipeline::bound(&config, traj, Some(truth), Some(&joint.file)).expect("bound");
        let (cal_p, cal_a) = (
            b.calibrated_rmse_position_m.expect("covariance"),
            b.calibrated_rmse_angle_deg.expect("covariance"),
        );
        let (jp, ja, joint_good) = errors(&config, traj, truth, &joint.file);
        let (pp, _, paper_good) = errors(&config, traj, truth, &paper.file);
        // The joint G explains the data to the noise; the paper's does not,
        // and its poses say so.
        assert!(joint_good && !paper_good, "seed {seed}");
        eprintln!(
            "seed {seed}: joint {:.4} cm {:.4}° | bound incl. calibration {:.4} cm {:.4}° ({:.2}×, {:.2}×) | σ-only CRB {:.4} cm ({:.2}×) | paper {:.2} cm",
            jp * 100.0,
            ja,
            cal_p * 100.0,
            cal_a,
            jp / cal_p,
            ja / cal_a,
            b.rmse_position_m * 100.0,
            jp / b.rmse_position_m,
            pp * 100.0
        );
        assert!(jp <= 1.2 * cal_p && ja <= 1.2 * cal_a, "seed {seed}");
        assert!(
            pp >= 0.008,
            "seed {seed}: the paper's method is tachymeter-limited, {pp}"
        );
    }
}

/// Move some prisms of point `k` by 5 cm and refit its reference pose from
/// them, as a mis-sighted point would come out of the capture.
fn mis_sight(capture: &mut Capture, k: usize, prisms: &[usize], config: &RigConfig) {
    let offsets: Vec<Vector3<f64>> = config
        .tachymeter
        .as_ref()
        .expect("tachymeter")
        .prisms_m
        .iter()
        .map(|p| Vector3::from(*p))
        .collect();
    let reference = capture.records[k].reference.as_mut().expect("reference");
    for &i in prisms {
        reference.prisms_m[i][0] += 0.03;
        reference.prisms_m[i][1] += 0.04;
    }
    let measured: Vec<Vector3<f64>> = reference
        .prisms_m
        .iter()
        .map(|p| Vector3::from(*p))
        .collect();
    let fit = localize::prisms::fit_reference(&offsets, &measured).expect("fits");
    reference.position_m = fit.pose.position_m.into();
    reference.elevation_rad = fit.pose.elevation_rad();
    reference.azimuth_rad = fit.pose.azimuth_rad();
}

#[test]
fn a_mis_sighted_point_is_named_and_does_no_harm() {
    let (scenario, config) = office();
    let sim = simulate(&scenario, 4, false).expect("simulates");
    let (traj, truth) = (&sim.trajectory.capture, &sim.trajectory.truth);
    let clean =
        pipeline::calibrate_with(&config, &sim.calibration.capture, CalibrationMethod::Joint)
            .expect("joint");
    let (clean_p, _, _) = errors(&config, traj, truth, &clean.file);
    for prisms in [&[0usize, 1, 2][..], &[1][..]] {
        let mut capture = sim.calibration.capture.clone();
        mis_sight(&mut capture, 17, prisms, &config);
        let joint =
            pipeline::calibrate_with(&config, &capture, CalibrationMethod::Joint).expect("joint");
        assert_eq!(joint.flagged, vec![17], "prisms {prisms:?}");
        let b = pipeline::bound(&config, traj, Some(truth), Some(&joint.file)).expect("bound");
        let (p, a, good) = errors(&config, traj, truth, &joint.file);
        assert!(good, "prisms {prisms:?}");
        eprintln!(
            "prisms {prisms:?} off by 5 cm: joint {:.4} cm {:.4}° (clean {:.4} cm)",
            p * 100.0,
            a,
            clean_p * 100.0
        );
        assert!(p <= 1.2 * b.calibrated_rmse_position_m.expect("covariance"));
        assert!(a <= 1.2 * b.calibrated_rmse_angle_deg.expect("covariance"));
    }
}

/// At the phasor level (eq. 31 exactly, no ADC) the joint calibration of the
/// office gets within 2× the σ-only Cramér-Rao bound;
/// with the ADC of model.md's signal chain that bound is out of reach even
/// for the true G (see `joint_calibration_reaches_what_the_data_allow`).
#[test]
fn at_the_phasor_level_joint_is_within_twice_the_cramer_rao_bound() {
    let (scenario, mut config) = office();
    config.node.adc_noise_floor = false;
    for seed in [5u64, 6] {
        let (cal, traj, truth) = common::phasor_captures(&scenario, seed);
        let joint =
            pipeline::calibrate_with(&config, &cal, CalibrationMethod::Joint).expect("joint");
        let b = pipeline::bound(&config, &traj, Some(&truth), Some(&joint.file)).expect("bound");
        let (p, a, good) = errors(&config, &traj, &truth, &joint.file);
        assert!(good, "seed {seed}");
        eprintln!(
            "phasor level, seed {seed}: joint {:.4} cm {:.4}° | CRB {:.4} cm {:.4}° ({:.2}×, {:.2}×) | incl. calibration {:.4} cm ({:.2}×)",
            p * 100.0,
            a,
            b.rmse_position_m * 100.0,
            b.rmse_angle_deg,
            p / b.rmse_position_m,
            a / b.rmse_angle_deg,
            b.calibrated_rmse_position_m.unwrap_or(f64::NAN) * 100.0,
            p / b.calibrated_rmse_position_m.unwrap_or(f64::NAN)
        );
        assert!(
            p <= 2.0 * b.rmse_position_m && a <= 2.0 * b.rmse_angle_deg,
            "seed {seed}"
        );
        let (cp, ca) = (
            b.calibrated_rmse_position_m.expect("covariance"),
            b.calibrated_rmse_angle_deg.expect("covariance"),
        );
        assert!(p <= 1.2 * cp && a <= 1.2 * ca, "seed {seed}");
    }
}
