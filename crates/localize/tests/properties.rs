//! Invariants of the phase removal and the pose fit (eq. 38, 42), checked on
//! random poses and phases.

use fixtures::testkit::{office_moment_am2, office_sensor_positions, office_sigma};
use localize::phase::{optimal_phase_complex, phase_free_residual};
use localize::solver::{
    FitProblem, SolverOptions, cost, fit_pose, residuals_and_jacobian, retract,
};
use localize::testkit::observations;
use localize::{CVector3, Complex64, Pose};
use nalgebra::{Vector3, Vector5};
use proptest::prelude::*;
use std::f64::consts::PI;

fn cvec() -> impl Strategy<Value = CVector3> {
    proptest::array::uniform6(-1.0..1.0f64).prop_map(|a| {
        CVector3::new(
            Complex64::new(a[0], a[1]),
            Complex64::new(a[2], a[3]),
            Complex64::new(a[4], a[5]),
        )
    })
}

/// A TX pose inside the office, away from the walls.
fn office_pose() -> impl Strategy<Value = Pose> {
    (
        1.0..6.0f64,
        1.0..4.0f64,
        0.5..2.5f64,
        0.0..std::f64::consts::PI,
        -PI..PI,
    )
        .prop_map(|(x, y, z, t, p)| Pose::from_angles(Vector3::new(x, y, z), t, p))
}

fn phases() -> impl Strategy<Value = Vec<f64>> {
    proptest::collection::vec(-PI..PI, 8)
}

fn angle_between(a: &Pose, b: &Pose) -> f64 {
    localize::metrics::angle_error_rad(a, b)
}

/// The analytic Jacobian of the projected residual against central differences.
fn check_jacobian(problem: &FitProblem<'_>, pose: &Pose) -> Result<(), TestCaseError> {
    let (_, jac) = residuals_and_jacobian(problem, pose);
    let scale = jac.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    for col in 0..5 {
        let h = if col < 3 { 1e-6 } else { 1e-7 };
        let mut step = Vector5::zeros();
        step[col] = h;
        let (rp, _) = residuals_and_jacobian(problem, &retract(pose, &step));
        step[col] = -h;
        let (rm, _) = residuals_and_jacobian(problem, &retract(pose, &step));
        for i in 0..rp.len() {
            let fd = (rp[i] - rm[i]) / (2.0 * h);
            prop_assert!(
                (fd - jac[i][col]).abs() <= 1e-5 * scale,
                "row {} col {}: fd {} analytic {}",
                i,
                col,
                fd,
                jac[i][col]
            );
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// eq. (42): no phase does better than the analytic one.
    #[test]
    fn analytic_phase_is_optimal(h in cvec(), z in cvec(), trial in -3.2..3.2f64) {
        let best = optimal_phase_complex(&h, &z);
        let at = |a: f64| (z - h * Complex64::from_polar(1.0, a)).norm_squared();
        prop_assert!(at(best) <= at(trial) + 1e-12);
        // For a real h the closed form of the minimum agrees.
        let hr = h.map(|c| c.re);
        let hc = hr.map(|x| Complex64::new(x, 0.0));
        let best_r = optimal_phase_complex(&hc, &z);
        prop_assert!((phase_free_residual(&hr, &z) - (z - hc * Complex64::from_polar(1.0, best_r)).norm_squared()).abs() < 1e-12);
    }

    /// The cost does not see a phase turn of one sensor's measurement, nor n → −n.
    #[test]
    fn cost_is_phase_and_sign_invariant(pose in office_pose(), truth in office_pose(), ph in phases(), turn in -3.2..3.2f64, which in 0usize..8) {
        let sensors = office_sensor_positions();
        let sigma = office_sigma();
        let obs = observations(&sensors, &truth, office_moment_am2(), &ph, &[]);
        let problem = FitProblem { observations: &obs, moment_am2: office_moment_am2(), sigma_a_per_m: sigma };
        let c0 = cost(&problem, &pose);
        let mut turned = obs.clone();
        turned[which].field *= Complex64::from_polar(1.0, turn);
        let c1 = cost(&FitProblem { observations: &turned, ..problem }, &pose);
        let flipped = Pose { normal: -pose.normal, ..pose };
        let c2 = cost(&problem, &flipped);
        prop_assert!((c0 - c1).abs() <= 1e-9 * c0.max(1.0));
        prop_assert!((c0 - c2).abs() <= 1e-9 * c0.max(1.0));
    }

    /// The analytic Jacobian of the projected residual equals central differences.
    #[test]
    fn jacobian_matches_finite_differences(pose in office_pose(), truth in office_pose(), ph in phases()) {
        let sensors = office_sensor_positions();
        let obs = observations(&sensors, &truth, office_moment_am2(), &ph, &[]);
        let problem = FitProblem { observations: &obs, moment_am2: office_moment_am2(), sigma_a_per_m: office_sigma() };
        check_jacobian(&problem, &pose)?;
    }

    /// A noiseless measurement solves back to its pose from a start within 0.3 m and 20°.
    #[test]
    fn noiseless_fit_returns_the_pose(truth in office_pose(), ph in phases(), dir in proptest::array::uniform3(-1.0..1.0f64), turn in proptest::array::uniform2(-1.0..1.0f64), dist in 0.0..0.3f64, ang in 0.0..20.0f64) {
        let sensors = office_sensor_positions();
        let obs = observations(&sensors, &truth, office_moment_am2(), &ph, &[]);
        let problem = FitProblem { observations: &obs, moment_am2: office_moment_am2(), sigma_a_per_m: office_sigma() };
        let d = Vector3::from(dir);
        let d = if d.norm() > 1e-6 { d.normalize() * dist } else { Vector3::zeros() };
        let t = nalgebra::Vector2::from(turn);
        let t = if t.norm() > 1e-6 { t.normalize() * ang.to_radians().tan() } else { nalgebra::Vector2::zeros() };
        let start = retract(&truth, &Vector5::new(d.x, d.y, d.z, t.x, t.y));
        let fit = fit_pose(&problem, &start, &SolverOptions::default());
        let pose = fit.pose.in_hemisphere_of(&truth.normal);
        prop_assert!(fit.converged);
        prop_assert!((pose.position_m - truth.position_m).norm() < 1e-6, "position off by {}", (pose.position_m - truth.position_m).norm());
        prop_assert!(angle_between(&pose, &truth) < 1e-6);
    }
}

/// A whitening `L⁻¹` of a random covariance `σ²I + G·diag(s²)·Gᴴ`.
fn random_whitening(seed: [f64; 6]) -> localize::CMatrix3 {
    let g = localize::CMatrix3::from_fn(|r, c| {
        Complex64::new(
            if r == c { 1.0 } else { 0.0 } + 0.3 * seed[(r + c) % 6],
            0.2 * seed[(2 * r + c) % 6],
        )
    });
    let floors = nalgebra::Vector3::new(seed[0].abs() * 3.0, seed[1].abs() * 3.0, seed[2].abs());
    localize::noise::whitening(&g, office_sigma(), &(floors * office_sigma()))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(32))]

    /// With a whitening per sensor the analytic Jacobian still equals central differences.
    #[test]
    fn whitened_jacobian_matches_finite_differences(pose in office_pose(), truth in office_pose(), ph in phases(), seed in proptest::array::uniform6(-1.0..1.0f64)) {
        let sensors = office_sensor_positions();
        let mut obs = observations(&sensors, &truth, office_moment_am2(), &ph, &[]);
        for (i, o) in obs.iter_mut().enumerate() {
            let mut s = seed;
            s.rotate_left(i % 6);
            o.whitening = Some(random_whitening(s));
        }
        let problem = FitProblem { observations: &obs, moment_am2: office_moment_am2(), sigma_a_per_m: office_sigma() };
        check_jacobian(&problem, &pose)?;
        // And the whitened noiseless fit still returns the pose.
        let start = retract(&truth, &Vector5::new(0.1, -0.1, 0.05, 0.1, 0.05));
        let fit = fit_pose(&problem, &start, &SolverOptions::default());
        prop_assert!((fit.pose.position_m - truth.position_m).norm() < 1e-6);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(32))]

    /// `cost` is the sum of squares of the residuals the fit minimises,
    /// whitened or not.
    #[test]
    fn cost_is_the_sum_of_squared_residuals(pose in office_pose(), truth in office_pose(), ph in phases(), seed in proptest::array::uniform6(-1.0..1.0f64), whiten in any::<bool>()) {
        let sensors = office_sensor_positions();
        let mut obs = observations(&sensors, &truth, office_moment_am2(), &ph, &[]);
        if whiten {
            for o in obs.iter_mut() {
                o.whitening = Some(random_whitening(seed));
            }
        }
        let problem = FitProblem { observations: &obs, moment_am2: office_moment_am2(), sigma_a_per_m: office_sigma() };
        let (res, _) = residuals_and_jacobian(&problem, &pose);
        let ss: f64 = res.iter().map(|r| r * r).sum();
        prop_assert!((cost(&problem, &pose) - ss).abs() <= 1e-9 * ss.max(1.0));
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// The statistical stop lands within its stated distance of the
    /// minimum: the step left to the fully converged fit, measured by the
    /// Fisher information `2JᵀJ` there, is at most the tolerance in χ²
    /// (twice it, for the quadratic model's error), from noisy fields and
    /// a start a few σ away.
    #[test]
    fn the_statistical_stop_is_within_its_tolerance_of_the_minimum(truth in office_pose(), ph in phases(), noise in proptest::collection::vec(-1.0..1.0f64, 48), dir in proptest::array::uniform5(-1.0..1.0f64)) {
        let sensors = office_sensor_positions();
        let sigma = office_sigma();
        // Uniform on ±√3σ per component: variance σ², as the model's noise.
        let w: Vec<CVector3> = noise
            .chunks(6)
            .map(|c| {
                let s = 3f64.sqrt() * sigma;
                CVector3::new(
                    Complex64::new(c[0] * s, c[1] * s),
                    Complex64::new(c[2] * s, c[3] * s),
                    Complex64::new(c[4] * s, c[5] * s),
                )
            })
            .collect();
        let obs = observations(&sensors, &truth, office_moment_am2(), &ph, &w);
        let problem = FitProblem { observations: &obs, moment_am2: office_moment_am2(), sigma_a_per_m: sigma };
        // A few millimetres and milliradians: the previous point of a walk.
        let start = retract(&truth, &Vector5::new(3e-3 * dir[0], 3e-3 * dir[1], 3e-3 * dir[2], 3e-3 * dir[3], 3e-3 * dir[4]));
        let full = fit_pose(&problem, &start, &SolverOptions::default());
        let options = SolverOptions::statistical();
        let quick = fit_pose(&problem, &start, &options);
        prop_assert!(full.converged && quick.converged);
        prop_assert!(quick.iterations <= full.iterations);
        let (u, v) = localize::pose::tangent_basis(&full.pose.normal);
        let q = quick.pose.in_hemisphere_of(&full.pose.normal);
        let dn = q.normal.into_inner() - full.pose.normal.into_inner();
        let d = q.position_m - full.pose.position_m;
        let delta = Vector5::new(d.x, d.y, d.z, dn.dot(&u), dn.dot(&v));
        let (_, jac) = residuals_and_jacobian(&problem, &full.pose);
        let mut info = nalgebra::Matrix5::<f64>::zeros();
        for row in &jac {
            let r = Vector5::from_row_slice(row);
            info += 2.0 * r * r.transpose();
        }
        let left = (delta.transpose() * info * delta)[0];
        prop_assert!(left <= 2.0 * options.decrease_tolerance, "{left:.3e} of χ² left, tolerance {:.0e}", options.decrease_tolerance);
        prop_assert!(2.0 * (quick.cost - full.cost) <= 2.0 * options.decrease_tolerance);
    }
}
