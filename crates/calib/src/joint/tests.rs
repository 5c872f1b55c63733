//! Tests of the joint calibration on synthetic office data (fixed seeds).

use super::synthetic::{Rng, SyntheticCalibration, SyntheticSetup, TruePose};
use super::*;
use crate::paper::fix_gauge;
use localize::Complex64;
use localize::bound::pose_bound;
use localize::sensor::g_relative_error;
use localize::solver::{FitProblem, SolverOptions, fit_pose};
use nalgebra::UnitQuaternion;

fn office(seed: u64) -> (SyntheticSetup, SyntheticCalibration) {
    let setup = SyntheticSetup::office(seed, 0.7);
    let mut rng = Rng::new(seed.wrapping_mul(31) + 7);
    let poses = setup.random_poses(40, &mut rng);
    let cal = setup.calibration_capture(&poses, &mut rng, true);
    (setup, cal)
}

fn joint(setup: &SyntheticSetup, capture: &Capture) -> JointCalibration {
    calibrate_joint(
        capture,
        &setup.sensor_starts(),
        setup.moment_am2,
        setup.sigma_a_per_m,
        setup.prism_offsets_m,
        setup.prism_sigma_m,
        &JointOptions::default(),
    )
    .expect("joint calibration")
}

fn paper_g(setup: &SyntheticSetup, capture: &Capture) -> Vec<CMatrix3> {
    calibrate_capture(
        capture,
        &setup.sensor_starts(),
        setup.moment_am2,
        setup.sigma_a_per_m,
        &PaperOptions::default(),
    )
    .expect("paper calibration")
    .iter()
    .map(|f| f.fit.g)
    .collect()
}

/// RMS position (m) and angle (rad) errors of the trajectory localized with
/// `g`, and the RMS of the Cramér-Rao bound (G known) over the same poses.
struct TrajectoryErrors {
    position_m: f64,
    angle_rad: f64,
    crb_position_m: f64,
    crb_angle_rad: f64,
}

fn trajectory_errors(setup: &SyntheticSetup, g: &[CMatrix3], seed: u64) -> TrajectoryErrors {
    let mut rng = Rng::new(seed ^ 0xdead_beef);
    let positions: Vec<_> = setup.sensors.iter().map(|s| s.position_m).collect();
    let (mut e_p, mut e_a, mut b_p, mut b_a) = (0.0, 0.0, 0.0, 0.0);
    let trajectory = setup.trajectory(100);
    for pose in &trajectory {
        let obs = setup.observations(g, pose, &mut rng, true);
        let problem = FitProblem {
            observations: &obs,
            moment_am2: setup.moment_am2,
            sigma_a_per_m: setup.sigma_a_per_m,
        };
        let fit = fit_pose(&problem, pose, &SolverOptions::default());
        let est = fit.pose.in_hemisphere_of(&pose.normal);
        e_p += (est.position_m - pose.position_m).norm_squared();
        e_a += est.normal.dot(&pose.normal).clamp(-1.0, 1.0).acos().powi(2);
        let b = pose_bound(&positions, pose, setup.moment_am2, setup.sigma_a_per_m).unwrap();
        b_p += b.position_m.powi(2);
        b_a += b.angle_rad.powi(2);
    }
    let n = trajectory.len() as f64;
    TrajectoryErrors {
        position_m: (e_p / n).sqrt(),
        angle_rad: (e_a / n).sqrt(),
        crb_position_m: (b_p / n).sqrt(),
        crb_angle_rad: (b_a / n).sqrt(),
    }
}

/// The RMS over the trajectory of the bound that includes the calibration's
/// uncertainty.
fn calibrated_bound_rms(setup: &SyntheticSetup, cal: &JointCalibration) -> (f64, f64) {
    let trajectory = setup.trajectory(100);
    let (mut p, mut a) = (0.0, 0.0);
    for pose in &trajectory {
        let b = cal
            .bound(pose, setup.moment_am2, setup.sigma_a_per_m)
            .unwrap();
        p += b.total.position_m.powi(2);
        a += b.total.angle_rad.powi(2);
    }
    let n = trajectory.len() as f64;
    ((p / n).sqrt(), (a / n).sqrt())
}

/// The joint problem of a synthetic capture: every sensor's reading of
/// every point (no ADC floors), the prisms of each point's reference where
/// `prisms`, the field residuals under `field_loss`.
fn problem_of(
    setup: &SyntheticSetup,
    capture: &Capture,
    prisms: bool,
    field_loss: Loss,
) -> JointProblem {
    JointProblem {
        room: None,
        sensors_m: setup.sensors.iter().map(|s| s.position_m).collect(),
        gauge: setup.sensors.iter().map(|s| s.g_start).collect(),
        points: capture
            .records
            .iter()
            .map(|r| PointData {
                k: r.k,
                readings: r
                    .sensors
                    .iter()
                    .enumerate()
                    .map(|(i, s)| FieldReading {
                        sensor: i,
                        v_rx: s.v_rx(),
                        floor_v: Vector3::zeros(),
                    })
                    .collect(),
                prisms_m: prisms.then(|| r.reference.as_ref().unwrap().prisms_m.map(Vector3::from)),
            })
            .collect(),
        moment_am2: setup.moment_am2,
        sigma_a_per_m: setup.sigma_a_per_m,
        prism_offsets_m: setup.prism_offsets(),
        prism_sigma_m: setup.prism_sigma_m,
        field_loss,
        prism_loss: Loss::Squared,
        scale_pin: None,
    }
}

#[test]
fn noise_free_start_off_by_the_tachymeter_converges_to_the_truth() {
    // Field and prisms exact, but the solve starts where a real one does: G
    // from the paper's calibration at poses fitted to noisy prisms.
    let seed = 11;
    let setup = SyntheticSetup::office(seed, 0.7);
    let mut rng = Rng::new(5);
    let poses = setup.random_poses(40, &mut rng);
    let exact = setup.calibration_capture(&poses, &mut rng, false);
    let mut noisy_prisms = exact.capture.clone();
    for record in &mut noisy_prisms.records {
        let offsets = std::array::from_fn(|_| std::array::from_fn(|_| 0.003 * rng.normal()));
        setup.disturb_prisms(record, offsets);
    }
    let g_start = paper_g(&setup, &noisy_prisms);
    let offsets = setup.prism_offsets();
    let problem = problem_of(&setup, &exact.capture, true, Loss::Squared);
    let mut state = JointState {
        room: None,
        g: g_start.clone(),
        poses: noisy_prisms
            .records
            .iter()
            .map(|r| {
                let prisms = r.reference.as_ref().unwrap().prisms_m.map(Vector3::from);
                let fit = fit_reference(&offsets, &prisms).unwrap();
                PoseState {
                    position_m: fit.pose.position_m,
                    rotation: UnitQuaternion::from_rotation_matrix(&fit.rotation),
                }
            })
            .collect(),
    };
    let worst_start = g_start
        .iter()
        .zip(&setup.sensors)
        .map(|(g, s)| g_relative_error(g, &s.g_true))
        .fold(0.0, f64::max);
    assert!(worst_start > 1e-3, "the start is too good: {worst_start}");
    let report = sparse_lm::solve(&problem, &mut state, &SolveOptions::default()).unwrap();
    assert!(report.converged, "{report:?}");
    for (g, s) in state.g.iter().zip(&setup.sensors) {
        let err = g_relative_error(g, &s.g_true);
        assert!(err < 1e-6, "sensor {}: G off by {err}", s.address);
        let tr = (s.g_start.adjoint() * g).trace();
        assert!(tr.im.abs() < 1e-6 * tr.norm() && tr.re > 0.0, "gauge: {tr}");
    }
    for (ps, tp) in state.poses.iter().zip(&poses) {
        assert!((ps.position_m - tp.position_m).norm() < 1e-6);
        let turned = problem::rotation_angle(
            &ps.rotation,
            &UnitQuaternion::from_rotation_matrix(&tp.rotation),
        );
        assert!(turned < 1e-6, "turned {turned}");
    }
}

#[test]
fn noise_free_capture_is_recovered_exactly() {
    let setup = SyntheticSetup::office(3, 0.7);
    let mut rng = Rng::new(9);
    let poses = setup.random_poses(40, &mut rng);
    let cal = setup.calibration_capture(&poses, &mut rng, false);
    let result = joint(&setup, &cal.capture);
    assert!(result.flagged.is_empty(), "{:?}", result.flagged);
    for (js, s) in result.sensors.iter().zip(&setup.sensors) {
        assert!(g_relative_error(&js.g, &s.g_true) < 1e-6);
        assert_eq!(js.points, 40);
    }
    for (rp, tp) in result.poses.iter().zip(&poses) {
        let moved = (rp.pose.position_m - tp.position_m).norm();
        let turned = problem::rotation_angle(
            &UnitQuaternion::from_rotation_matrix(&rp.rotation),
            &UnitQuaternion::from_rotation_matrix(&tp.rotation),
        );
        assert!(
            moved < 1e-6 && turned < 1e-6,
            "k={}: moved {moved}, turned {turned}, {rp:?}",
            rp.k
        );
    }
}

/// The Mahalanobis distance² of the G error (in the gauge) under the
/// reported covariance; χ² with 17 dof per sensor if the covariance is right.
fn g_error_mahalanobis(setup: &SyntheticSetup, cal: &JointCalibration) -> f64 {
    let e: Vec<f64> = cal
        .sensors
        .iter()
        .zip(&setup.sensors)
        .flat_map(|(js, s)| {
            let truth = fix_gauge(&s.g_true, &s.g_start);
            (problem::g_to_params(&js.g) - problem::g_to_params(&truth))
                .iter()
                .copied()
                .collect::<Vec<_>>()
        })
        .collect();
    let e = nalgebra::DVector::from_vec(e);
    let svd = cal.covariance.matrix.clone().svd(true, true);
    let tol = 1e-9 * svd.singular_values.max();
    let rank = svd.singular_values.iter().filter(|s| **s > tol).count();
    assert_eq!(
        rank,
        17 * setup.sensors.len(),
        "the gauge leaves 17 per sensor"
    );
    let pinv = svd.pseudo_inverse(tol).unwrap();
    (e.transpose() * pinv * &e)[(0, 0)]
}

#[test]
fn noisy_office_joint_is_within_twice_the_bound_where_the_paper_is_a_centimetre_off() {
    let mut mahalanobis = 0.0;
    let seeds = [1u64, 2, 3];
    for seed in seeds {
        let (setup, cal) = office(seed);
        let result = joint(&setup, &cal.capture);
        assert!(result.converged);
        assert!(
            result.flagged.is_empty(),
            "seed {seed}: {:?}",
            result.flagged
        );
        assert!(
            result.consistency.p_value > 1e-3,
            "seed {seed}: {:?}",
            result.consistency
        );
        let ej = trajectory_errors(&setup, &result.g(), seed);
        let ep = trajectory_errors(&setup, &paper_g(&setup, &cal.capture), seed);
        let (bp, ba) = calibrated_bound_rms(&setup, &result);
        println!(
            "seed {seed}: joint {:.4} cm {:.4}° | paper {:.3} cm {:.3}° | CRB {:.4} cm {:.4}° | with calibration {:.4} cm {:.4}°",
            ej.position_m * 100.0,
            ej.angle_rad.to_degrees(),
            ep.position_m * 100.0,
            ep.angle_rad.to_degrees(),
            ej.crb_position_m * 100.0,
            ej.crb_angle_rad.to_degrees(),
            bp * 100.0,
            ba.to_degrees()
        );
        assert!(ej.position_m < 2.0 * ej.crb_position_m, "seed {seed}");
        assert!(ej.angle_rad < 2.0 * ej.crb_angle_rad, "seed {seed}");
        assert!(
            ep.position_m > 0.5e-2,
            "seed {seed}: the paper's method did well?"
        );
        // One calibration's error is one draw, common to the whole
        // trajectory, so its share fluctuates: a loose check here.
        assert!(
            ej.position_m < 1.5 * bp && ej.angle_rad < 1.5 * ba,
            "seed {seed}"
        );
        assert!(bp > ej.crb_position_m && ba > ej.crb_angle_rad);
        mahalanobis += g_error_mahalanobis(&setup, &result);
    }
    // χ² with 3·136 dof: mean 408, σ 29.
    assert!(
        (300.0..530.0).contains(&mahalanobis),
        "G error against its covariance: {mahalanobis}"
    );
}

/// A capture with the prisms of point `k` moved by `offsets`.
fn disturbed(
    seed: u64,
    k: usize,
    offsets: [[f64; 3]; 3],
) -> (SyntheticSetup, SyntheticCalibration) {
    let (setup, mut cal) = office(seed);
    setup.disturb_prisms(&mut cal.capture.records[k], offsets);
    (setup, cal)
}

fn direction(seed: u64) -> Vector3<f64> {
    let mut rng = Rng::new(seed + 100);
    Vector3::new(rng.normal(), rng.normal(), rng.normal()).normalize()
}

#[test]
fn a_point_with_all_three_prisms_off_by_5_cm_is_named_and_no_other() {
    for seed in [1u64, 4] {
        let k = (seed as usize * 7) % 40;
        let shift: [f64; 3] = (direction(seed) * 0.05).into();
        let (setup, cal) = disturbed(seed, k, [shift; 3]);
        let result = joint(&setup, &cal.capture);
        let flagged: Vec<u32> = result.flagged.iter().map(|f| f.k).collect();
        assert_eq!(flagged, vec![k as u32], "seed {seed}");
        let f = &result.flagged[0];
        assert!(matches!(f.reason, FlagReason::PrismsDisagree { .. }));
        assert!(f.prism_chi2 > 300.0 && f.p_value < 1e-50, "{f:?}");
        for d in f.prism_residual_m {
            assert!((d - 0.05).abs() < 0.01, "{f:?}");
        }
        let pose = &result.poses[k];
        assert!(!pose.prisms_used);
        // The field put the pose back where it was, about 5 cm from the
        // tachymeter's.
        assert!((pose.pose.position_m - cal.poses[k].position_m).norm() < 1e-3);
        assert!((pose.moved_m - 0.05).abs() < 0.005, "{pose:?}");
        let ej = trajectory_errors(&setup, &result.g(), seed);
        assert!(ej.position_m < 2.0 * ej.crb_position_m, "seed {seed}");
        assert!(ej.angle_rad < 2.0 * ej.crb_angle_rad, "seed {seed}");
    }
}

#[test]
fn a_point_with_one_prism_off_by_5_cm_is_named_and_no_other() {
    for seed in [2u64, 3] {
        let k = (seed as usize * 7) % 40;
        let prism = seed as usize % 3;
        let mut offsets = [[0.0; 3]; 3];
        offsets[prism] = (direction(seed) * 0.05).into();
        let (setup, cal) = disturbed(seed, k, offsets);
        let result = joint(&setup, &cal.capture);
        let flagged: Vec<u32> = result.flagged.iter().map(|f| f.k).collect();
        assert_eq!(flagged, vec![k as u32], "seed {seed}");
        // The worst prism is the one that was off.
        let r = result.flagged[0].prism_residual_m;
        let worst = (0..3).max_by(|a, b| r[*a].total_cmp(&r[*b])).unwrap();
        assert_eq!(worst, prism, "{r:?}");
        let ej = trajectory_errors(&setup, &result.g(), seed);
        assert!(ej.position_m < 2.0 * ej.crb_position_m, "seed {seed}");
        assert!(ej.angle_rad < 2.0 * ej.crb_angle_rad, "seed {seed}");
    }
}

#[test]
fn saturated_readings_are_left_out_and_counted() {
    let (setup, mut cal) = office(7);
    cal.capture.records[5].sensors[2].saturated[1] = true;
    cal.capture.records[9].sensors[2].saturated[0] = true;
    let result = joint(&setup, &cal.capture);
    assert_eq!(result.sensors[2].points, 38);
    assert_eq!(result.sensors[2].saturated_points, 2);
    assert_eq!(result.sensors[0].points, 40);
    assert!(result.flagged.is_empty());
}

#[test]
fn bound_with_calibration_adds_to_the_crb() {
    let (setup, cal) = office(1);
    let result = joint(&setup, &cal.capture);
    let positions: Vec<_> = setup.sensors.iter().map(|s| s.position_m).collect();
    let pose = setup.trajectory(100)[37];
    let b = result
        .bound(&pose, setup.moment_am2, setup.sigma_a_per_m)
        .unwrap();
    let crb = pose_bound(&positions, &pose, setup.moment_am2, setup.sigma_a_per_m).unwrap();
    assert!((b.known_g.covariance - crb.covariance).norm() < 1e-9 * crb.covariance.norm());
    assert!(b.calibration.symmetric_eigenvalues().min() > -1e-12 * b.calibration.norm());
    assert!(b.total.position_m > b.known_g.position_m);
    // A calibration without uncertainty adds nothing.
    let zero = GCovariance {
        addresses: result.covariance.addresses.clone(),
        matrix: result.covariance.matrix.map(|_| 0.0),
    };
    let sensors: Vec<BoundSensor> = result
        .sensors
        .iter()
        .map(|s| BoundSensor {
            address: s.address,
            position_m: s.position_m,
            g: s.g,
            whitening: None,
        })
        .collect();
    let b0 = bound_with_calibration(
        &sensors,
        &zero,
        &pose,
        setup.moment_am2,
        setup.sigma_a_per_m,
    )
    .unwrap();
    assert_eq!(b0.total, b0.known_g);
    let missing = GCovariance {
        addresses: zero.addresses[1..].to_vec(),
        matrix: zero.matrix.view((18, 18), (126, 126)).into_owned(),
    };
    assert_eq!(
        bound_with_calibration(
            &sensors,
            &missing,
            &pose,
            setup.moment_am2,
            setup.sigma_a_per_m
        ),
        Err(BoundError::NotInCovariance(SensorAddress(1)))
    );
}

#[test]
fn the_joint_file_round_trips_and_keeps_the_keys_of_model_md() {
    let shift: [f64; 3] = (direction(5) * 0.05).into();
    let (setup, cal) = disturbed(5, 12, [shift; 3]);
    let result = joint(&setup, &cal.capture);
    let file = result.to_file();
    let text = file.to_toml();
    let back = CalibrationFile::parse(&text, std::path::Path::new("joint.toml")).expect("parses");
    assert_eq!(back.method.as_deref(), Some("joint"));
    assert_eq!(back.sensors.len(), 8);
    assert_eq!(back.poses.len(), 40);
    assert_eq!(back.flagged.len(), 1);
    assert_eq!(back.flagged[0].k, 12);
    assert!(!back.poses[12].prisms_used);
    assert!((back.poses[12].moved_m - 0.05).abs() < 0.005);
    let cov = back.covariance().expect("has a covariance");
    assert_eq!(cov.addresses, result.covariance.addresses);
    assert!((cov.matrix - &result.covariance.matrix).norm() == 0.0);
    for (s, js) in back.sensors.iter().zip(&result.sensors) {
        assert_eq!(s.g(), js.g);
        assert_eq!(s.points, 40);
    }
    // A reader that knows only model.md's keys reads the file.
    #[derive(serde::Deserialize)]
    #[allow(dead_code)]
    struct ModelMdFile {
        format: String,
        version: u32,
        sensor: Vec<crate::file::SensorCalibration>,
    }
    let plain: ModelMdFile = toml::from_str(&text).expect("model.md keys");
    assert_eq!(plain.sensor.len(), 8);
    // A damaged covariance is refused with what is wrong.
    let mut bad = file.clone();
    if let Some(c) = bad.g_covariance.as_mut() {
        c.upper[3].values.pop();
    }
    let err = CalibrationFile::parse(&bad.to_toml(), std::path::Path::new("j.toml"))
        .unwrap_err()
        .to_string();
    assert_eq!(
        err,
        "j.toml:499:2: g_covariance: g_covariance.upper[3] has 140 entries, expected 141"
    );
}

#[test]
fn bad_inputs_are_clear_errors() {
    let (setup, mut cal) = office(2);
    let run = |capture: &Capture, offsets: [[f64; 3]; 3], prism_sigma: f64| {
        calibrate_joint(
            capture,
            &setup.sensor_starts(),
            setup.moment_am2,
            setup.sigma_a_per_m,
            offsets,
            prism_sigma,
            &JointOptions::default(),
        )
    };
    let line = [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.2, 0.0, 0.0]];
    assert_eq!(
        run(&cal.capture, line, 0.003).unwrap_err(),
        JointError::CollinearPrisms(line)
    );
    assert!(matches!(
        run(&cal.capture, setup.prism_offsets_m, 0.0).unwrap_err(),
        JointError::BadSigma { .. }
    ));
    for r in &mut cal.capture.records {
        r.reference = None;
    }
    assert!(matches!(
        run(&cal.capture, setup.prism_offsets_m, 0.003).unwrap_err(),
        JointError::Start(CalibrateError::TooFewPoints { .. })
    ));
}

/// The numbers for the report, over ten seeds, and what they show: on every
/// seed the joint calibration localizes within 1.25× the bound with its
/// own uncertainty, the paper's calibration is ten times further off, and
/// no good point is flagged:
/// `cargo test -p calib --lib report_numbers -- --ignored --nocapture`.
#[test]
#[ignore]
fn report_numbers() {
    let (mut rj, mut rp, mut rb) = (Vec::new(), Vec::new(), Vec::new());
    let mut false_alarms = 0;
    for seed in 1u64..=10 {
        let (setup, cal) = office(seed);
        let t0 = std::time::Instant::now();
        let result = joint(&setup, &cal.capture);
        let dt = t0.elapsed();
        false_alarms += result.flagged.len();
        let ej = trajectory_errors(&setup, &result.g(), seed);
        let ep = trajectory_errors(&setup, &paper_g(&setup, &cal.capture), seed);
        let (bp, ba) = calibrated_bound_rms(&setup, &result);
        let moved = result.poses.iter().map(|p| p.moved_m).sum::<f64>() / 40.0;
        let turned = result.poses.iter().map(|p| p.turned_rad).sum::<f64>() / 40.0;
        println!(
            "seed {seed:2}: joint {:.4} cm {:.4}° ({:.2}/{:.2} × CRB, {:.2}/{:.2} × CRB+cal) | paper {:.3} cm {:.3}° | CRB {:.4} cm {:.4}° | CRB+cal {:.4} cm {:.4}° | poses moved {:.1} mm {:.2}° | {} it, {:?}, p {:.2}",
            ej.position_m * 100.0,
            ej.angle_rad.to_degrees(),
            ej.position_m / ej.crb_position_m,
            ej.angle_rad / ej.crb_angle_rad,
            ej.position_m / bp,
            ej.angle_rad / ba,
            ep.position_m * 100.0,
            ep.angle_rad.to_degrees(),
            ej.crb_position_m * 100.0,
            ej.crb_angle_rad.to_degrees(),
            bp * 100.0,
            ba.to_degrees(),
            moved * 1e3,
            turned.to_degrees(),
            result.iterations,
            dt,
            result.consistency.p_value,
        );
        assert!(
            ej.position_m < 1.25 * bp && ej.angle_rad < 1.25 * ba,
            "seed {seed}"
        );
        assert!(ep.position_m > 10.0 * ej.position_m, "seed {seed}");
        rj.push((ej.position_m, ej.angle_rad));
        rp.push((ep.position_m, ep.angle_rad));
        rb.push((ej.crb_position_m, ej.crb_angle_rad, bp, ba));
    }
    let rms = |v: &mut dyn Iterator<Item = f64>| {
        let v: Vec<f64> = v.collect();
        (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
    };
    println!(
        "RMS over seeds: joint {:.4} cm {:.4}° | paper {:.3} cm {:.3}° | CRB {:.4} cm {:.4}° | CRB+cal {:.4} cm {:.4}° | false alarms {false_alarms}/400",
        rms(&mut rj.iter().map(|x| x.0)) * 100.0,
        rms(&mut rj.iter().map(|x| x.1)).to_degrees(),
        rms(&mut rp.iter().map(|x| x.0)) * 100.0,
        rms(&mut rp.iter().map(|x| x.1)).to_degrees(),
        rms(&mut rb.iter().map(|x| x.0)) * 100.0,
        rms(&mut rb.iter().map(|x| x.1)).to_degrees(),
        rms(&mut rb.iter().map(|x| x.2)) * 100.0,
        rms(&mut rb.iter().map(|x| x.3)).to_degrees(),
    );
    assert_eq!(false_alarms, 0);
}

/// The solver as the self-calibration uses it: no prisms at all
/// (the field alone, the sensors' positions and the moment fix everything
/// but each G's phase), a heavy-tailed loss per (sensor, point), the poses
/// started from elsewhere.
#[test]
fn the_solver_solves_a_self_calibration_without_prisms() {
    let setup = SyntheticSetup::office(21, 0.7);
    let mut rng = Rng::new(77);
    let poses = setup.random_poses(40, &mut rng);
    let exact = setup.calibration_capture(&poses, &mut rng, false);
    let mut problem = problem_of(&setup, &exact.capture, false, Loss::Cauchy { scale: 25.0 });
    // One reading spoiled (a sensor that glitched at one point).
    problem.points[13].readings[4].v_rx *= localize::Complex64::new(1.3, 0.4);
    // Start 1 to 2 cm and about 1.5° off, G from the paper at those poses.
    let mut start_capture = exact.capture.clone();
    let starts: Vec<PoseState> = poses
        .iter()
        .zip(&mut start_capture.records)
        .map(|(tp, record)| {
            let step =
                nalgebra::Vector6::from_fn(|i, _| if i < 3 { 0.01 } else { 0.015 } * rng.normal());
            let ps = tp.state().retract(&step);
            let pose = ps.pose();
            if let Some(reference) = record.reference.as_mut() {
                reference.position_m = pose.position_m.into();
                reference.elevation_rad = pose.elevation_rad();
                reference.azimuth_rad = pose.azimuth_rad();
            }
            ps
        })
        .collect();
    let mut state = JointState {
        room: None,
        g: paper_g(&setup, &start_capture),
        poses: starts,
    };
    let report = sparse_lm::solve(&problem, &mut state, &SolveOptions::default()).unwrap();
    assert!(report.converged, "{report:?}");
    for (g, s) in state.g.iter().zip(&setup.sensors) {
        let err = g_relative_error(g, &s.g_true);
        assert!(err < 1e-5, "sensor {}: {err}", s.address);
    }
    for (k, (ps, tp)) in state.poses.iter().zip(&poses).enumerate() {
        let moved = (ps.position_m - tp.position_m).norm();
        let tilt = ps.pose().normal.cross(&(tp.rotation * Vector3::z())).norm();
        // The spoiled reading still pulls a little at its own point (the
        // Cauchy weight is small, not zero) and, through G, at the others.
        let tol = if k == 13 { 1e-5 } else { 2e-6 };
        assert!(moved < tol && tilt < tol, "k={k}: {moved} m, {tilt} rad");
    }
    let residuals = residuals::block_residuals(&problem, &state);
    assert!(
        residuals.field[13][4] > 1e4,
        "the spoiled reading stands out"
    );
    // Every pose's covariance is finite, the roll (unseen) held.
    let cov = sparse_lm::covariance(&problem, &state).unwrap();
    assert!(
        cov.poses
            .iter()
            .all(|c| c[(5, 5)] == 0.0 && c[(0, 0)] > 0.0)
    );
}

/// The field-only office from the true poses with every true G 10 % too
/// small: held by a [`ScalePin`], the solve keeps the common scale where it
/// was pinned and fits the rest; without it, the same solve restores the
/// scale that the moment fixes.
#[test]
fn a_scale_pin_holds_the_common_scale_and_releasing_it_restores_it() {
    let (setup, cal) = office(21);
    let problem = problem_of(&setup, &cal.capture, false, Loss::Squared);
    let start = JointState {
        room: None,
        g: setup
            .sensors
            .iter()
            .map(|s| fix_gauge(&s.g_true, &s.g_start) * Complex64::new(0.9, 0.0))
            .collect(),
        poses: cal.poses.iter().map(TruePose::state).collect(),
    };
    let norm = |g: &[CMatrix3]| g.iter().map(|g| g.norm_squared()).sum::<f64>().sqrt();
    let truth: Vec<CMatrix3> = setup
        .sensors
        .iter()
        .map(|s| fix_gauge(&s.g_true, &s.g_start))
        .collect();
    let readings = problem.points.iter().map(|p| p.readings.len()).sum();
    let pin = ScalePin::at(&start.g, setup.moment_am2, setup.sigma_a_per_m, readings);
    let pinned_problem = JointProblem {
        scale_pin: Some(pin.clone()),
        ..problem.clone()
    };
    let mut pinned = start.clone();
    sparse_lm::solve(&pinned_problem, &mut pinned, &SolveOptions::default()).unwrap();
    assert!(
        pin.residual(&pinned.g).abs() < 1e-4 * pin.at,
        "moved by {}",
        pin.residual(&pinned.g) / pin.at
    );
    let mut free = start;
    sparse_lm::solve(&problem, &mut free, &SolveOptions::default()).unwrap();
    let scale = norm(&free.g) / norm(&truth);
    assert!((scale - 1.0).abs() < 1e-2, "free scale {scale}");
}

/// A start outside the poses' box is clamped in before the first step, by
/// the point dipole's solver and the room's alike: from the true G and
/// poses but one, started above the ceiling, each reaches the truth on
/// noise-free data. (The room's model here is the point dipole at the
/// survey, so the two solve the same problem.)
#[test]
fn a_start_outside_the_bounds_is_brought_in() {
    use super::room::{GeometryUnknowns, RoomState, RoomTerms};
    let setup = SyntheticSetup::office(11, 0.7);
    let mut rng = Rng::new(5);
    let poses = setup.random_poses(40, &mut rng);
    let exact = setup.calibration_capture(&poses, &mut rng, false);
    let options = SolveOptions {
        position_bounds_m: Some((Vector3::zeros(), setup.room_m)),
        ..SolveOptions::default()
    };
    for with_room in [false, true] {
        let mut problem = problem_of(&setup, &exact.capture, true, Loss::Squared);
        let mut state = JointState {
            room: None,
            g: setup.sensors.iter().map(|s| s.g_true).collect(),
            poses: poses.iter().map(TruePose::state).collect(),
        };
        if with_room {
            let terms = RoomTerms {
                model: localize::room::RoomModel::point_dipole(),
                rotations: setup
                    .sensors
                    .iter()
                    .map(|s| localize::rotation::sensor_rotation_from_deg(s.rotation_deg))
                    .collect(),
                survey_sigma_m: 0.005,
                offset_sigma_m: 0.01,
                geometry: GeometryUnknowns::Surveyed,
            };
            state.room = Some(RoomState::start(setup.sensors.len(), &terms));
            problem.room = Some(terms);
        }
        state.poses[0].position_m.z = setup.room_m.z + 2.0;
        let report = sparse_lm::solve(&problem, &mut state, &options).unwrap();
        let off = (state.poses[0].position_m - poses[0].position_m).norm();
        assert!(
            report.converged && off < 1e-6,
            "room model {with_room}: {report:?}, the pose off by {off} m"
        );
    }
}

/// A room-aware calibration file read with a room of other sensors or
/// other conductors is refused, saying which; with its own room it gives
/// the solution.
#[test]
fn a_room_solution_is_read_only_with_its_own_room() {
    use crate::file::{CalibrationFile, RoomCovarianceRecord, SensorCalibration};
    use localize::room::{Conductor, RoomModel, Side};
    let mut file = CalibrationFile::new(
        "joint",
        vec![SensorCalibration::new(
            SensorAddress(3),
            &CMatrix3::identity(),
            1.0,
            4,
        )],
    );
    let m = nalgebra::DMatrix::from_fn(30, 30, |i, j| if i == j { 1e-6 } else { 0.0 });
    file.room_covariance = Some(RoomCovarianceRecord::new(vec![SensorAddress(3)], 0, &m));
    let terms = |sensors: usize, conductors: Vec<Conductor>| room::RoomTerms {
        model: RoomModel {
            conductors,
            ..RoomModel::point_dipole()
        },
        rotations: vec![nalgebra::Rotation3::identity(); sensors],
        survey_sigma_m: 0.005,
        offset_sigma_m: 0.01,
        geometry: room::GeometryUnknowns::All,
    };
    let surveyed = vec![Vector3::new(1.0, 2.0, 0.3)];
    assert_eq!(
        RoomSolution::from_file(&file, terms(2, vec![]), surveyed.clone()),
        Err(RoomMismatch::Sensors {
            sensors: 1,
            surveyed: 1,
            rotations: 2
        })
    );
    let floor = Conductor::from_conductivity(-0.05, Side::Below, 4.0, 125e3);
    assert_eq!(
        RoomSolution::from_file(&file, terms(1, vec![floor]), surveyed.clone()),
        Err(RoomMismatch::Conductors)
    );
    let solution = RoomSolution::from_file(&file, terms(1, vec![]), surveyed)
        .expect("its own room")
        .expect("a room covariance");
    assert_eq!(solution.covariance, m);
    assert_eq!(solution.addresses, vec![SensorAddress(3)]);
}
