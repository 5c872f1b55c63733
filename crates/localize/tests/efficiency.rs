//! The fit is efficient: with noise at the office's 60 dB, its RMS errors
//! over many draws approach the Cramér-Rao bound (fixed seed).

use fixtures::testkit::{office_moment_am2, office_sensor_positions, office_sigma};
use localize::bound::pose_bound;
use localize::metrics::{angle_error_rad, position_error_m, rms};
use localize::solver::{FitProblem, SolverOptions, fit_pose};
use localize::testkit::observations;
use localize::{CVector3, Complex64, Pose};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// The RMS of the position and angle errors are each within 12 % of the
/// bound.
fn assert_meets(pos: &[f64], ang: &[f64], bound: &localize::bound::PoseBound) {
    let (p, a) = (rms(pos), rms(ang));
    assert!(
        (p / bound.position_m - 1.0).abs() < 0.12,
        "position RMSE {p} vs bound {}",
        bound.position_m
    );
    assert!(
        (a / bound.angle_rad - 1.0).abs() < 0.12,
        "angle RMSE {a} vs bound {}",
        bound.angle_rad
    );
}

#[test]
fn noisy_fits_meet_the_cramer_rao_bound() {
    let sensors = office_sensor_positions();
    let sigma = office_sigma();
    let truth = Pose::from_angles(Vector3::new(2.2, 3.1, 1.3), 1.1, 0.7);
    let bound = pose_bound(&sensors, &truth, office_moment_am2(), sigma).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    // Each of re, im has variance σ²/2, so E|w|² = σ².
    let normal = Normal::new(0.0, sigma / 2f64.sqrt()).unwrap();
    let (mut pos, mut ang) = (Vec::new(), Vec::new());
    let mut costs = Vec::new();
    for _ in 0..400 {
        let phases: Vec<f64> = (0..8)
            .map(|_| rng.random_range(-std::f64::consts::PI..std::f64::consts::PI))
            .collect();
        let noise: Vec<CVector3> = (0..8)
            .map(|_| {
                CVector3::from_fn(|_, _| {
                    Complex64::new(normal.sample(&mut rng), normal.sample(&mut rng))
                })
            })
            .collect();
        let obs = observations(&sensors, &truth, office_moment_am2(), &phases, &noise);
        let problem = FitProblem {
            observations: &obs,
            moment_am2: office_moment_am2(),
            sigma_a_per_m: sigma,
        };
        let fit = fit_pose(&problem, &truth, &SolverOptions::default());
        assert!(fit.converged);
        pos.push(position_error_m(&fit.pose, &truth));
        ang.push(angle_error_rad(&fit.pose, &truth));
        costs.push(fit.cost);
    }
    // 400 draws estimate an RMS to about ±4 %.
    assert_meets(&pos, &ang, &bound);
    // Expected cost: (6·8 − 5 − 8)/2 = 17.5 (model.md).
    let mean_cost = costs.iter().sum::<f64>() / costs.len() as f64;
    assert!((mean_cost - 17.5).abs() < 1.0, "mean cost {mean_cost}");
}

/// With coloured noise (a floor on some coils, as the ADC leaves) the
/// whitened fit meets the whitened bound, phases eliminated per sensor.
#[test]
fn whitened_fits_meet_the_whitened_bound() {
    use localize::CMatrix3;
    use localize::bound::pose_bound_whitened;
    let sensors = office_sensor_positions();
    let sigma = office_sigma();
    let truth = Pose::from_angles(Vector3::new(2.2, 3.1, 1.3), 1.1, 0.7);
    // A G of mixed coils and per-sensor floors of up to ten times σ.
    let g = CMatrix3::from_fn(|r, c| {
        Complex64::new(if r == c { 1.0 } else { 0.2 }, 0.1 * (r as f64 - c as f64))
    });
    let floors: Vec<Vector3<f64>> = (0..8)
        .map(|i| {
            Vector3::new(
                10.0 * sigma * (i % 2) as f64,
                3.0 * sigma * (i % 3) as f64,
                0.0,
            )
        })
        .collect();
    let whitening: Vec<CMatrix3> = floors
        .iter()
        .map(|f| localize::noise::whitening(&g, sigma, f))
        .collect();
    let bound_in: Vec<_> = sensors
        .iter()
        .zip(&whitening)
        .map(|(s, w)| (*s, *w))
        .collect();
    let bound = pose_bound_whitened(&bound_in, &truth, office_moment_am2()).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let unit = Normal::new(0.0, 1.0 / 2f64.sqrt()).unwrap();
    let (mut pos, mut ang) = (Vec::new(), Vec::new());
    for _ in 0..400 {
        let phases: Vec<f64> = (0..8)
            .map(|_| rng.random_range(-std::f64::consts::PI..std::f64::consts::PI))
            .collect();
        // Noise of covariance W⁻¹W⁻ᴴ = C.
        let noise: Vec<CVector3> = whitening
            .iter()
            .map(|w| {
                let n = CVector3::from_fn(|_, _| {
                    Complex64::new(unit.sample(&mut rng), unit.sample(&mut rng))
                });
                w.try_inverse().unwrap() * n
            })
            .collect();
        let mut obs = observations(&sensors, &truth, office_moment_am2(), &phases, &noise);
        for (o, w) in obs.iter_mut().zip(&whitening) {
            o.whitening = Some(*w);
        }
        let problem = FitProblem {
            observations: &obs,
            moment_am2: office_moment_am2(),
            sigma_a_per_m: sigma,
        };
        let fit = fit_pose(&problem, &truth, &SolverOptions::default());
        pos.push(position_error_m(&fit.pose, &truth));
        ang.push(angle_error_rad(&fit.pose, &truth));
    }
    assert_meets(&pos, &ang, &bound);
}

#[test]
fn warm_start_takes_few_iterations() {
    let case = fixtures::testkit::warm_start();
    let fit = fit_pose(&case.problem(), &case.start, &SolverOptions::default());
    assert!(fit.converged);
    // Gauss-Newton converges quadratically from 2 cm: a handful of steps.
    assert!(fit.iterations <= 6, "{} iterations", fit.iterations);
}
