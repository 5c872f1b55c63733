//! The self-calibration on realistic captures of the office from
//! the virtual lab (`fixtures::simulate`: the node's paths, 12-bit ADC and
//! flat-top DFT), every reference removed, started from the nominal G.
//!
//! The ADC's quantisation leaves about ten times σ on a divider-path coil
//! (`localize::noise`), so model.md's σ-only bound is out of reach here
//! whatever the calibration: every figure is held against the bound with the
//! ADC floors (G known), and "the bound that includes the calibration's
//! uncertainty" is that bound plus the self-calibration's G covariance. The
//! σ-only claims are checked on phasor-level data in `src/selfcal/tests.rs`.
//!
//! `cargo test -p calib --test selfcal -- --nocapture` prints the numbers;
//! `-- --ignored` adds seven more seeds of the 100 points.

mod common;

use calib::paper::SensorStart;
use calib::selfcal::{SelfCalError, SelfCalOptions, SelfCalibration, calibrate_self, moment_named};
use common::{Office, Rms};
use fixtures::simulate::Simulation;
use localize::capture::Capture;
use localize::sensor::g_relative_error;
use nalgebra::Vector3;

impl Office {
    fn options(&self) -> SelfCalOptions {
        SelfCalOptions {
            search_box_m: Some((Vector3::zeros(), Vector3::from(self.host.room_size_m))),
            ..SelfCalOptions::default()
        }
    }

    /// A seed's simulation with every reference removed from its
    /// calibration capture.
    fn simulate(&self, seed: u64) -> (Simulation, Capture) {
        let sim = self.lab.simulate(seed, false).expect("simulates");
        let mut capture = sim.calibration.capture.clone();
        for r in &mut capture.records {
            r.reference = None;
        }
        (sim, capture)
    }

    fn calibrate(
        &self,
        capture: &Capture,
        sensors: &[SensorStart],
        moment_am2: f64,
    ) -> Result<SelfCalibration, SelfCalError> {
        calibrate_self(capture, sensors, moment_am2, self.sigma(), &self.options())
    }

    /// Self-calibrate `seed`, print the numbers, and return the trajectory's
    /// errors over the bound with the ADC floors and over that bound with the
    /// calibration's uncertainty.
    fn check(&self, seed: u64) -> (Rms, Rms) {
        let (sim, capture) = self.simulate(seed);
        let t0 = std::time::Instant::now();
        let cal = self
            .calibrate(&capture, &self.starts(true), self.lab.moment_am2())
            .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        let dt = t0.elapsed();
        let g_true = self.g_true(&sim);
        let start_error = self
            .lab
            .sensors()
            .iter()
            .zip(&g_true)
            .map(|(s, g)| g_relative_error(&s.g_nominal, g))
            .fold(0.0, f64::max);
        let runs = self.trajectories(&sim, seed);
        let [_, floor_bound, cal_bound] = self.bounds(&runs, &cal.sensors, &cal.covariance);
        let truth = self.localize(&runs, &g_true);
        let with_self = self.localize(&runs, &cal.g());
        let ratio = Rms {
            position_m: with_self.position_m / cal_bound.position_m,
            angle_rad: with_self.angle_rad / cal_bound.angle_rad,
        };
        let worst_pose = cal
            .poses
            .iter()
            .zip(&sim.calibration.truth.points)
            .map(|(p, t)| (p.pose.position_m - t.pose().position_m).norm())
            .fold(0.0, f64::max);
        println!(
            "seed {seed}: {} points, nominal G up to {:.0} % off, {} rounds, {} iterations, {dt:.2?}; χ² {:.0} for {:.0} dof (p {:.2})\n  bound with ADC floors {} | + calibration {} | localized with true G {} | self {} ({:.2}×/{:.2}× the bound with the calibration) | worst calibration pose {:.3} mm off",
            cal.poses.len(),
            100.0 * start_error,
            cal.rounds,
            cal.iterations,
            cal.consistency.statistic,
            cal.consistency.dof,
            cal.consistency.p_value,
            floor_bound.show(),
            cal_bound.show(),
            truth.show(),
            with_self.show(),
            ratio.position_m,
            ratio.angle_rad,
            worst_pose * 1e3,
        );
        let floor_ratio = Rms {
            position_m: with_self.position_m / floor_bound.position_m,
            angle_rad: with_self.angle_rad / floor_bound.angle_rad,
        };
        (floor_ratio, ratio)
    }
}

/// Started from the nominal G, every reference removed, each seed
/// converges and localizes the trajectory within 1.2× the bound (with the
/// ADC floors) that includes the calibration's uncertainty.
#[test]
fn office_without_references_is_within_the_bound_with_the_calibration() {
    let office = Office::new(None);
    for seed in 1u64..=5 {
        let (_, ratio) = office.check(seed);
        assert!(
            ratio.position_m < 1.2 && ratio.angle_rad < 1.2,
            "seed {seed}: {ratio:?}"
        );
    }
}

/// With 100 calibration points: within 1.2× the bound with the ADC
/// floors (G known), the CRB of these captures. Measured on seeds 1-10:
/// 1.07-1.20× in position (seed 1 the worst), 1.03-1.13× in angle; the
/// bound with the calibration's uncertainty is 1.09× the floors', and the
/// true G localizes at 1.00-1.02× on the same draws.
fn hundred_points(seeds: std::ops::RangeInclusive<u64>) {
    let office = Office::new(Some(100));
    for seed in seeds {
        let (floor_ratio, ratio) = office.check(seed);
        println!("  {floor_ratio:?} × the bound with the ADC floors");
        assert!(
            ratio.position_m < 1.2 && ratio.angle_rad < 1.2,
            "seed {seed}: {ratio:?}"
        );
        assert!(
            floor_ratio.position_m < 1.2 && floor_ratio.angle_rad < 1.2,
            "seed {seed}: {floor_ratio:?}"
        );
    }
}

#[test]
fn hundred_points_are_within_1_2_times_the_bound_with_the_floors() {
    hundred_points(1..=3);
}

/// Seven more seeds (~2.5 s a calibration): `-- --ignored`.
#[test]
#[ignore]
fn hundred_points_on_more_seeds() {
    hundred_points(4..=10);
}

/// A wrong TX moment (×1.1, and ×0.9 and ×1.2) and a sensor 10 cm off its
/// configured position are flagged as inconsistent, never reported as a
/// good calibration.
#[test]
fn a_wrong_moment_and_a_misplaced_sensor_are_flagged() {
    let office = Office::new(None);
    let (_, capture) = office.simulate(1);
    let m = office.lab.moment_am2();
    for factor in [1.1, 0.9, 1.2] {
        let err = office
            .calibrate(&capture, &office.starts(true), factor * m)
            .unwrap_err();
        println!("moment ×{factor}: {err}");
        let (chi2, dof, p, fits) = moment_named(&err);
        // The ADC floors do not scale with the moment, so χ²/dof moves
        // less than the factor², but it moves the same way.
        assert!(
            p < 1e-3 && (chi2 / dof - 1.0) * (factor - 1.0) > 0.0,
            "{err}"
        );
        // The moment the hint names allows for the floors.
        assert!((fits / m - 1.0).abs() < 0.03, "{fits} vs {m}");
    }

    let mut sensors = office.starts(true);
    sensors[2].position_m += Vector3::new(0.0, 0.1, 0.0);
    let err = office.calibrate(&capture, &sensors, m).unwrap_err();
    println!("sensor 3 moved by 10 cm: {err}");
    let SelfCalError::Inconsistent { p, hint, .. } = &err else {
        panic!("{err}");
    };
    assert!(*p < 1e-12, "{err}");
    assert!(hint.starts_with("sensor 3's residual"), "{hint}");
}
