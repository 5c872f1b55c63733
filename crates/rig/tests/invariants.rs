//! Invariants of calibration and localization together, at the phasor level
//! (no ADC, so that the model of eq. 31 holds exactly):
//! - scaling every impairment by 0 to 4 leaves the calibrated error as it
//!   is: the calibration fits `G = K·G_true`, and the problem in K does not
//!   involve `G_true`;
//! - turning a sensor and its measurements together leaves the fit as it is.

mod common;

use common::phasor_captures;
use fixtures::scenario::Scenario;
use lab::pipeline;
use localize::localizer::StartMode;
use proptest::prelude::*;

/// Calibrated position and angle RMSE of a scenario at the phasor level.
fn calibrated_errors(scenario: &Scenario) -> (f64, f64) {
    let mut config = rig::sim::host_config(&scenario.host_view());
    config.node.adc_noise_floor = false;
    let (cal, traj, truth) = phasor_captures(scenario, 11);
    let calibration = pipeline::calibrate(&config, &cal).expect("calibrates");
    let poses = pipeline::localize(&config, &traj, Some(&calibration), StartMode::Reference)
        .expect("localizes");
    let e = pipeline::evaluate(&traj, &poses, Some(&truth)).expect("evaluates");
    (e.rmse_position_m, e.rmse_angle_deg)
}

fn office() -> Scenario {
    let mut s = Scenario::office().expect("office");
    // A shorter trajectory keeps each case quick; the claim is per point.
    s.file.trajectory.points = 25;
    s
}

fn close(a: (f64, f64), b: (f64, f64)) -> bool {
    (a.0 - b.0).abs() <= 1e-6 * b.0 + 1e-9 && (a.1 - b.1).abs() <= 1e-6 * b.1 + 1e-9
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(6))]

    #[test]
    fn calibrated_error_does_not_depend_on_the_impairments(scale in 0.0..4.0f64) {
        let base = office();
        let mut scaled = base.clone();
        for s in &mut scaled.sensors {
            let i = &mut s.impairments;
            i.misalignment_deg = i.misalignment_deg.map(|x| x * scale);
            i.coupling = i.coupling.map(|x| x * scale);
            i.detuning = i.detuning.map(|x| x * scale);
            i.area_scale = i.area_scale.map(|x| 1.0 + (x - 1.0) * scale);
        }
        let (a, b) = (calibrated_errors(&scaled), calibrated_errors(&base));
        prop_assert!(close(a, b), "scale {scale}: {a:?} vs {b:?}");
    }

    #[test]
    fn turning_a_sensor_with_its_measurements_changes_nothing(yaw in -180.0..180.0f64, pitch in -80.0..80.0f64, roll in -180.0..180.0f64, which in 0usize..8) {
        let base = office();
        let mut turned = base.clone();
        turned.sensors[which].rotation_deg = [yaw, pitch, roll];
        let (a, b) = (calibrated_errors(&turned), calibrated_errors(&base));
        prop_assert!(close(a, b), "sensor {which} turned to {:?}: {a:?} vs {b:?}", [yaw, pitch, roll]);
    }
}
