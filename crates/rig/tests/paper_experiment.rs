//! The paper's experiment in the virtual lab, end to end: the offline
//! simulation of the office, the paper's calibration, the localization, the
//! errors against the truth, the bound.

use fixtures::scenario::Scenario;
use fixtures::simulate::simulate;
use lab::config::RigConfig;
use lab::pipeline;
use localize::localizer::StartMode;
use localize::metrics::{angle_error_rad, position_error_m};
use localize::sensor::g_relative_error;
use localize::truth::rows_to_matrix;

fn office() -> (Scenario, RigConfig) {
    let scenario = Scenario::office().expect("the shipped office scenario loads");
    let config = rig::sim::host_config(&scenario.host_view());
    (scenario, config)
}

#[test]
fn noise_free_office_recovers_every_g_and_every_pose() {
    let (scenario, config) = office();
    let sim = simulate(&scenario, scenario.seed(), true).expect("simulates");
    // Eq. (36) with every coil weighed by its ADC floor too (as the joint
    // calibration starts): noise-free, the quantisation is all that is
    // left, and σ alone (the paper's weighting) leaves G about 1.3e-3 off.
    let fits = calib::paper::calibrate_capture(
        &sim.calibration.capture,
        &calib::host::sensor_starts(&config.host()),
        config.moment_am2,
        config.sigma_a_per_m(),
        &Default::default(),
    )
    .expect("calibrates");
    let calibration = calib::CalibrationFile::new(
        "paper",
        fits.iter()
            .map(|f| calib::SensorCalibration::new(f.address, &f.fit.g, f.fit.cost, f.fit.points))
            .collect(),
    );
    for s in &calibration.sensors {
        let truth = rows_to_matrix(&sim.calibration.truth.g[&s.address.to_string()]);
        let err = g_relative_error(&s.g(), &truth);
        assert!(err < 1e-3, "sensor {}: G off by {err:.2e}", s.address);
    }
    let poses = pipeline::localize(
        &config,
        &sim.trajectory.capture,
        Some(&calibration),
        StartMode::Recursive,
    )
    .expect("localizes");
    assert_eq!(poses.len(), 100);
    for row in &poses {
        let truth = sim
            .trajectory
            .truth
            .point(row.k)
            .expect("truth of every point")
            .pose();
        let d = position_error_m(&row.pose, &truth);
        let a = angle_error_rad(&row.pose, &truth).to_degrees();
        assert!(row.converged, "k={} did not converge", row.k);
        assert!(d < 1e-3, "k={}: {:.3} mm off", row.k, d * 1e3);
        assert!(a < 0.05, "k={}: {a:.4}° off", row.k);
    }
}

#[test]
fn office_as_it_is_reproduces_the_papers_comparison() {
    let (scenario, config) = office();
    let sim = simulate(&scenario, scenario.seed(), false).expect("simulates");
    let traj = &sim.trajectory.capture;
    let truth = Some(&sim.trajectory.truth);
    let uncal = pipeline::localize(&config, traj, None, StartMode::Reference).expect("localizes");
    let e = pipeline::evaluate(traj, &uncal, truth).expect("evaluates");
    assert!(
        (0.30..=0.60).contains(&e.rmse_position_m),
        "uncalibrated {:.1} cm",
        e.rmse_position_m * 100.0
    );
    let calibration = pipeline::calibrate(&config, &sim.calibration.capture).expect("calibrates");
    for mode in [StartMode::Recursive, StartMode::Reference] {
        let cal = pipeline::localize(&config, traj, Some(&calibration), mode).expect("localizes");
        let e = pipeline::evaluate(traj, &cal, truth).expect("evaluates");
        assert!(
            e.rmse_position_m <= 0.02,
            "{mode:?}: calibrated {:.2} cm",
            e.rmse_position_m * 100.0
        );
        assert!(
            e.rmse_angle_deg <= 1.2,
            "{mode:?}: calibrated {:.2}°",
            e.rmse_angle_deg
        );
        // The paper's G is tachymeter-limited: its fits do not explain the
        // data to the noise, and the χ² test says so for every pose.
        assert_eq!(e.converged, 0, "{mode:?}");
    }
    let b = pipeline::bound(&config, traj, truth, None).expect("bounds");
    assert!(
        (b.rmse_position_m * 100.0 - 0.014).abs() < 0.002,
        "bound {:.4} cm",
        b.rmse_position_m * 100.0
    );
    assert!(
        (b.rmse_angle_deg - 0.006).abs() < 0.001,
        "bound {:.4}°",
        b.rmse_angle_deg
    );
}
