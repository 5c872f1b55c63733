//! Tests of the self-calibration on synthetic phasor-level office data
//! (`joint::synthetic`, no ADC), held against model.md's σ-only bounds.

use super::start::read_points;
use super::*;
use crate::joint::JointState;
use crate::joint::residuals;
use crate::joint::sparse_lm;
use crate::joint::synthetic::{Rng, SyntheticSetup, TruePose};
use crate::paper::fix_gauge;
use localize::bound::pose_bound;
use localize::sensor::g_relative_error;

/// The office, true G 70 % off nominal, `n` calibration points with every
/// reference removed.
fn office(seed: u64, n: usize) -> (SyntheticSetup, Capture) {
    let setup = SyntheticSetup::office(seed, 0.7);
    let mut rng = Rng::new(seed.wrapping_mul(31) + 7);
    let poses = setup.random_poses(n, &mut rng);
    let mut capture = setup.calibration_capture(&poses, &mut rng, true).capture;
    for r in &mut capture.records {
        r.reference = None;
    }
    (setup, capture)
}

fn run(setup: &SyntheticSetup, capture: &Capture) -> Result<SelfCalibration, SelfCalError> {
    run_with(setup, capture, &SelfCalOptions::default())
}

fn run_with(
    setup: &SyntheticSetup,
    capture: &Capture,
    options: &SelfCalOptions,
) -> Result<SelfCalibration, SelfCalError> {
    calibrate_self(
        capture,
        &setup.sensor_starts(),
        setup.moment_am2,
        setup.sigma_a_per_m,
        options,
    )
}

/// Noise draws of the trajectory per evaluation. The bound is on the
/// expected squared error; one draw of 100 poses estimates it only to about
/// ±10 % (the poses far from the sensors dominate the RMS), which is half the
/// margin the criteria allow, so every pose is localized this many times.
const DRAWS: usize = 20;

/// The office trajectory (100 poses) localized from each true pose with the
/// calibration's G and with the true G, [`DRAWS`] noise draws of each pose:
/// RMS errors and bounds, each `(position m, angle rad)`.
#[derive(Debug, Clone, Copy)]
pub(super) struct Evaluation {
    pub error: (f64, f64),
    /// With the true G: what the same draws allow with G known (the
    /// evaluation's own scatter about the CRB).
    pub true_g: (f64, f64),
    /// model.md's CRB (G known).
    pub crb: (f64, f64),
    /// The CRB with the calibration's uncertainty.
    pub total: (f64, f64),
}

pub(super) fn trajectory(setup: &SyntheticSetup, cal: &SelfCalibration, seed: u64) -> Evaluation {
    let g = cal.g();
    let g_true: Vec<CMatrix3> = setup.sensors.iter().map(|s| s.g_true).collect();
    let positions: Vec<_> = setup.sensors.iter().map(|s| s.position_m).collect();
    let poses = setup.trajectory(100);
    let mut rng = Rng::new(seed ^ 0xdead_beef);
    let rms = |sum: [f64; 2], n: usize| ((sum[0] / n as f64).sqrt(), (sum[1] / n as f64).sqrt());
    let add = |sum: &mut [f64; 2], (p, a): (f64, f64)| {
        sum[0] += p * p;
        sum[1] += a * a;
    };
    let (mut crb, mut total) = ([0.0; 2], [0.0; 2]);
    for pose in &poses {
        let b = pose_bound(&positions, pose, setup.moment_am2, setup.sigma_a_per_m).unwrap();
        add(&mut crb, (b.position_m, b.angle_rad));
        let t = cal
            .bound(pose, setup.moment_am2, setup.sigma_a_per_m)
            .unwrap()
            .total;
        add(&mut total, (t.position_m, t.angle_rad));
    }
    let (mut error, mut with_true) = ([0.0; 2], [0.0; 2]);
    for _ in 0..DRAWS {
        for pose in &poses {
            // The same voltages for both G: the difference is the calibration's.
            let v = setup.voltages(pose, &mut rng, true);
            for (g, sum) in [(&g, &mut error), (&g_true, &mut with_true)] {
                add(sum, setup.localization_error(g, &v, pose));
            }
        }
    }
    let n = poses.len();
    Evaluation {
        error: rms(error, n * DRAWS),
        true_g: rms(with_true, n * DRAWS),
        crb: rms(crb, n),
        total: rms(total, n),
    }
}

fn g_error(setup: &SyntheticSetup, cal: &SelfCalibration) -> f64 {
    cal.sensors
        .iter()
        .zip(&setup.sensors)
        .map(|(a, s)| g_relative_error(&a.g, &s.g_true))
        .fold(0.0, f64::max)
}

fn show(seed: u64, cal: &SelfCalibration, r: &Evaluation, gerr: f64) -> String {
    let cm = |x: (f64, f64)| format!("{:.4} cm {:.4}°", x.0 * 100.0, x.1.to_degrees());
    let over = |a: (f64, f64), b: (f64, f64)| format!("{:.2}×/{:.2}×", a.0 / b.0, a.1 / b.1);
    format!(
        "seed {seed}: {} points, {} rounds, {} it, χ² {:.0}/{:.0} (p {:.2}) | trajectory {} | true G {} ({} CRB) | CRB(σ) {} | + calibration {} | {} the bound with the calibration, {} CRB | worst G {gerr:.1e}",
        cal.poses.len(),
        cal.rounds,
        cal.iterations,
        cal.consistency.statistic,
        cal.consistency.dof,
        cal.consistency.p_value,
        cm(r.error),
        cm(r.true_g),
        over(r.true_g, r.crb),
        cm(r.crb),
        cm(r.total),
        over(r.error, r.total),
        over(r.error, r.crb),
    )
}

/// The office, nominal G 70 % off, every reference removed: converges
/// on each seed and localizes the trajectory within 1.2× the bound that
/// includes the calibration's uncertainty (σ-only: no ADC here).
#[test]
fn office_without_references_is_within_the_bound_with_the_calibration() {
    for seed in 1u64..=5 {
        let (setup, capture) = office(seed, 40);
        let cal = run(&setup, &capture).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        let r = trajectory(&setup, &cal, seed);
        println!("{}", show(seed, &cal, &r, g_error(&setup, &cal)));
        assert!(cal.consistency.p_value >= 1e-3);
        assert!(
            r.error.0 < 1.2 * r.total.0 && r.error.1 < 1.2 * r.total.1,
            "seed {seed}"
        );
        // About 0.02 cm, about 1.4× the CRB.
        assert!(
            r.total.0 < 1.6 * r.crb.0 && r.total.0 > r.crb.0,
            "seed {seed}"
        );
        assert!(
            cal.poses
                .iter()
                .all(|p| p.roll_rad.is_none() && !p.anchored)
        );
    }
}

/// With 100 calibration points, within 1.2× model.md's CRB.
#[test]
fn hundred_points_are_within_1_2_times_the_crb() {
    for seed in [1u64, 2] {
        let (setup, capture) = office(seed, 100);
        let cal = run(&setup, &capture).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        let r = trajectory(&setup, &cal, seed);
        println!("{}", show(seed, &cal, &r, g_error(&setup, &cal)));
        assert!(
            r.error.0 < 1.2 * r.crb.0 && r.error.1 < 1.2 * r.crb.1,
            "seed {seed}"
        );
    }
}

/// More seeds of both claims, each held on all ten: within 1.2× the bound
/// with the calibration at 40 points and 1.2× the CRB at 100:
/// `cargo test --release -p calib --lib selfcal::tests::report -- --ignored --nocapture`.
#[test]
#[ignore]
fn report() {
    for n in [40, 100] {
        let (mut worst, mut worst_angle): (f64, f64) = (0.0, 0.0);
        for seed in 1u64..=10 {
            let (setup, capture) = office(seed, n);
            let cal = run(&setup, &capture).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
            let r = trajectory(&setup, &cal, seed);
            println!("{}", show(seed, &cal, &r, g_error(&setup, &cal)));
            let against = if n == 40 { r.total } else { r.crb };
            worst = worst.max(r.error.0 / against.0);
            worst_angle = worst_angle.max(r.error.1 / against.1);
        }
        println!(
            "{n} points: worst ratio {worst:.2} (position), {worst_angle:.2} (angle) to {}",
            if n == 40 {
                "the bound with the calibration"
            } else {
                "the CRB"
            }
        );
        assert!(worst < 1.2 && worst_angle < 1.2, "{n} points");
    }
}

/// A moment 10 % or 20 % too large or too small is flagged (the test is
/// two-sided: too small a moment makes every residual too small), and the
/// hint names the moment that fits the noise.
#[test]
fn a_wrong_moment_is_flagged_and_the_right_one_named() {
    let (setup, capture) = office(1, 40);
    for factor in [1.1, 0.9, 1.2, 0.8] {
        let err = calibrate_self(
            &capture,
            &setup.sensor_starts(),
            factor * setup.moment_am2,
            setup.sigma_a_per_m,
            &SelfCalOptions::default(),
        )
        .unwrap_err();
        println!("moment ×{factor}: {err}");
        let (chi2, dof, p, fits) = moment_named(&err);
        // G follows the moment, so the settled fit's residuals scale by it.
        assert!(p < 1e-5, "{err}");
        assert!((chi2 / dof - factor * factor).abs() < 0.05, "{err}");
        assert!(
            (fits / setup.moment_am2 - 1.0).abs() < 0.02,
            "{fits} vs {}",
            setup.moment_am2
        );
    }
}

#[test]
fn a_sensor_10_cm_off_its_position_is_flagged_and_named() {
    let (setup, capture) = office(2, 40);
    let mut sensors = setup.sensor_starts();
    sensors[4].position_m += Vector3::new(0.06, -0.08, 0.0);
    let err = calibrate_self(
        &capture,
        &sensors,
        setup.moment_am2,
        setup.sigma_a_per_m,
        &SelfCalOptions::default(),
    )
    .unwrap_err();
    println!("{err}");
    let SelfCalError::Inconsistent {
        p,
        hint,
        fitting_moment_am2,
        ..
    } = &err
    else {
        panic!("{err}");
    };
    assert!(*p < 1e-12, "{err}");
    assert!(hint.starts_with("sensor 5's residual"), "{hint}");
    assert_eq!(*fitting_moment_am2, None, "one sensor stands out");
    assert!(hint.contains("position_m"), "{hint}");
}

/// The office of seed `seed` with `n` calibration points, the first
/// `anchors` keeping their references.
fn anchored(seed: u64, n: usize, anchors: usize) -> (SyntheticSetup, Vec<TruePose>, Capture) {
    let setup = SyntheticSetup::office(seed, 0.7);
    let mut rng = Rng::new(seed.wrapping_mul(31) + 7);
    let poses = setup.random_poses(n, &mut rng);
    let mut capture = setup.calibration_capture(&poses, &mut rng, true).capture;
    for r in capture.records.iter_mut().skip(anchors) {
        r.reference = None;
    }
    (setup, poses, capture)
}

/// Four anchors (references, their prisms unused) make a single
/// solve enough: G starts from the paper's calibration at them, and one
/// round of the loop passes the χ² test, on every seed, within 1.2× the
/// bound with the calibration's uncertainty.
#[test]
fn four_anchors_make_one_round_enough() {
    let options = SelfCalOptions {
        anchors: true,
        ..SelfCalOptions::default()
    };
    for seed in 1u64..=5 {
        let (setup, _, capture) = anchored(seed, 40, MIN_ANCHORS);
        let cal =
            run_with(&setup, &capture, &options).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        let r = trajectory(&setup, &cal, seed);
        println!("anchored {}", show(seed, &cal, &r, g_error(&setup, &cal)));
        assert!(cal.started_from_anchors, "seed {seed}");
        assert_eq!(cal.rounds, 1, "seed {seed}: {:?}", cal.history);
        assert_eq!(cal.anchors_used, 0, "no tachymeter geometry, no prisms");
        assert!(
            r.error.0 < 1.2 * r.total.0 && r.error.1 < 1.2 * r.total.1,
            "seed {seed}"
        );
    }
}

/// Fewer anchors than [`MIN_ANCHORS`] do not start G: the realness start does.
#[test]
fn three_anchors_leave_the_start_to_the_field() {
    let (setup, _, capture) = anchored(2, 40, MIN_ANCHORS - 1);
    let options = SelfCalOptions {
        anchors: true,
        ..SelfCalOptions::default()
    };
    let cal = run_with(&setup, &capture, &options).unwrap();
    assert!(!cal.started_from_anchors);
    assert!(g_error(&setup, &cal) < 1e-3);
}

#[test]
fn four_anchors_with_prisms_enter_the_fit_and_see_their_roll() {
    let (setup, poses, capture) = anchored(3, 40, 4);
    let options = SelfCalOptions {
        anchors: true,
        tachymeter: Some(PrismGeometry {
            prism_offsets_m: setup.prism_offsets_m,
            sigma_m: setup.prism_sigma_m,
        }),
        ..SelfCalOptions::default()
    };
    let cal = run_with(&setup, &capture, &options).unwrap();
    assert!(cal.started_from_anchors);
    assert_eq!(cal.rounds, 1, "{:?}", cal.history);
    assert_eq!(cal.anchors_used, 4);
    assert!(g_error(&setup, &cal) < 2e-3);
    let anchored: Vec<_> = cal.poses.iter().filter(|p| p.anchored).collect();
    assert_eq!(anchored.len(), 4);
    for p in anchored {
        // The prisms see the roll; the field pins the rest.
        let truth = &poses[p.k as usize];
        let (_, _, roll) = localize::rotation::tx_body_angles(&truth.rotation);
        let d = (p.roll_rad.unwrap() - roll + std::f64::consts::PI)
            .rem_euclid(2.0 * std::f64::consts::PI)
            - std::f64::consts::PI;
        assert!(d.abs() < 0.1, "k={}: roll off by {d}", p.k);
        assert!(p.prism_chi2.unwrap() < 40.0);
    }
}

#[test]
fn the_self_file_round_trips_with_its_test() {
    let (setup, capture) = office(5, 40);
    let cal = run(&setup, &capture).unwrap();
    let file = cal.to_file();
    assert_eq!(file.method.as_deref(), Some("self"));
    let text = file.to_toml();
    let back = CalibrationFile::parse(&text, std::path::Path::new("self.toml")).unwrap();
    assert_eq!(back, file);
    let c = back.consistency.as_ref().unwrap();
    assert_eq!(c.rounds, cal.rounds);
    assert!((c.p_value - cal.consistency.p_value).abs() < 1e-12);
    assert_eq!(back.poses.len(), 40);
    assert!(back.poses.iter().all(|p| !p.prisms_used));
    let cov = back.covariance().unwrap();
    assert!((cov.matrix - &cal.covariance.matrix).amax() <= 1e-12 * cal.covariance.matrix.amax());
    for (s, g) in back.sensors.iter().zip(cal.g()) {
        assert_eq!(s.g(), g);
    }
}

#[test]
fn bad_inputs_are_clear_errors() {
    let (setup, capture) = office(1, 40);
    let sensors = setup.sensor_starts();
    let o = SelfCalOptions::default();
    assert_eq!(
        calibrate_self(&capture, &sensors, setup.moment_am2, 0.0, &o).unwrap_err(),
        SelfCalError::BadSigma(0.0)
    );
    assert_eq!(
        calibrate_self(&capture, &sensors, f64::NAN, 1.0, &o)
            .unwrap_err()
            .to_string(),
        "the TX moment must be positive and finite: NaN A·m²"
    );
    let mut few = capture.clone();
    few.records.truncate(5);
    assert!(matches!(
        calibrate_self(&few, &sensors, setup.moment_am2, setup.sigma_a_per_m, &o).unwrap_err(),
        SelfCalError::TooFewPoints { points: 5, .. }
    ));
    let mut unknown = capture.clone();
    unknown.records[3].sensors[0].address = SensorAddress(77);
    assert_eq!(
        calibrate_self(
            &unknown,
            &sensors,
            setup.moment_am2,
            setup.sigma_a_per_m,
            &o
        )
        .unwrap_err()
        .to_string(),
        "point k=3: sensor 77 is in the capture but not in the configuration"
    );
}

/// Seed 4 of 100 synthetic points: the realness start leads the loop into a
/// minimum far from the noise (χ² ≈ 8000× its dof); the retry from the
/// nominal G converges.
#[test]
fn a_start_that_does_not_settle_is_retried_from_the_nominal_g() {
    let (setup, capture) = office(4, 100);
    let cal = run(&setup, &capture).expect("the retry converges");
    assert!(cal.consistency.p_value >= 1e-3, "{:?}", cal.consistency);
    assert!(g_error(&setup, &cal) < 1e-3);
}

/// The loop ends at the maximum-likelihood estimate, not merely at a
/// minimum that passes the χ² test: a solve started from the truth (true G,
/// true poses) ends at the same cost and the same G.
#[test]
fn the_loop_ends_where_a_solve_from_the_truth_ends() {
    let (seed, n) = (7u64, 40);
    let setup = SyntheticSetup::office(seed, 0.7);
    let mut rng = Rng::new(seed.wrapping_mul(31) + 7);
    let poses = setup.random_poses(n, &mut rng);
    let (_, capture) = office(seed, n);
    let cal = run(&setup, &capture).unwrap();
    let sensors = setup.sensor_starts();
    let problem = read_points(
        &capture,
        &sensors,
        setup.moment_am2,
        setup.sigma_a_per_m,
        &SelfCalOptions::default(),
    )
    .unwrap()
    .problem;
    let mut state = JointState {
        room: None,
        g: setup
            .sensors
            .iter()
            .map(|s| fix_gauge(&s.g_true, &s.g_start))
            .collect(),
        poses: poses.iter().map(TruePose::state).collect(),
    };
    let at_truth = residuals::consistency(&problem, &residuals::block_residuals(&problem, &state));
    sparse_lm::solve(&problem, &mut state, &SolveOptions::default()).unwrap();
    let from_truth =
        residuals::consistency(&problem, &residuals::block_residuals(&problem, &state));
    println!(
        "χ² at the truth {:.1}, solved from the truth {:.1}, the loop {:.1}",
        at_truth.statistic, from_truth.statistic, cal.consistency.statistic
    );
    // The fit takes about one χ² unit per parameter off the truth's cost.
    assert!(at_truth.statistic > from_truth.statistic + 0.5 * (8.0 * 17.0 + 5.0 * n as f64));
    assert!(
        (from_truth.statistic - cal.consistency.statistic).abs() < 1e-6 * from_truth.statistic,
        "{from_truth:?} vs {:?}",
        cal.consistency
    );
    for (a, s) in cal.sensors.iter().zip(&state.g) {
        assert!(g_relative_error(&a.g, &fix_gauge(s, &a.g)) < 1e-6);
    }
}
/// Never a silent bad G: with too few points (6 to 12, where the loop
/// sometimes fails) a calibration is either rejected by its χ² test or as
/// good as it says, the trajectory within 1.5× the bound that includes its
/// own uncertainty. Measured on seeds 1-10: 7, 9, 9 and 9 of 10 accepted at
/// 6, 8, 10 and 12 points, every one from 16 points on.
#[test]
fn with_few_points_a_calibration_is_rejected_or_as_good_as_it_says() {
    let mut accepted = 0;
    for n in [6usize, 8, 10, 12] {
        for seed in 1u64..=4 {
            let (setup, capture) = office(seed, n);
            match run(&setup, &capture) {
                Ok(cal) => {
                    accepted += 1;
                    let r = trajectory(&setup, &cal, seed);
                    assert!(
                        r.error.0 < 1.5 * r.total.0 && r.error.1 < 1.5 * r.total.1,
                        "{n} points, seed {seed}: {}",
                        show(seed, &cal, &r, g_error(&setup, &cal))
                    );
                }
                Err(SelfCalError::Inconsistent { .. }) => {}
                Err(e) => panic!("{n} points, seed {seed}: {e}"),
            }
        }
    }
    // Most are accepted: the test is not passed by rejecting everything.
    assert!(accepted >= 12, "{accepted} of 16 accepted");
}
