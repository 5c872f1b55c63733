use super::*;
use crate::joint::problem::{FieldReading, JointProblem, JointState, Loss, PointData, PoseState};
use fixtures::scenario::Scenario;
use nalgebra::UnitQuaternion;

/// The office as the plan sees it, with the virtual lab's true G.
fn office_model(office: &Scenario) -> CalibrationModel {
    let view = office.host_view();
    let lab = fixtures::simulate::VirtualLab::new(office).unwrap();
    let lsb = 2.0 * view.adc_full_scale_v / 2f64.powi(view.adc_bits as i32);
    let kappa = localize::noise::dft_quantization_rms_lsb(
        view.frequency_hz,
        view.sample_rate_hz,
        view.dft_length as usize,
    );
    let abs = |g: [f64; 2]| [g[0].hypot(g[1]); 3];
    CalibrationModel {
        sensors_m: view.sensors.iter().map(|s| s.position_m.into()).collect(),
        g: view
            .sensors
            .iter()
            .map(|s| lab.sensor(s.address).unwrap().g_true)
            .collect(),
        amp_gain_abs: view.sensors.iter().map(|s| abs(s.amp_gain)).collect(),
        at_gain_abs: view.sensors.iter().map(|s| abs(s.at_gain)).collect(),
        dft_error_v: Some(kappa * lsb),
        full_scale_v: view.adc_full_scale_v,
        mux_threshold: view.mux_threshold,
        moment_am2: view.moment_am2,
        sigma_a_per_m: view.sigma_h_a_per_m,
        prisms_m: view.tachymeter.prisms_m.map(Vector3::from),
        prism_sigma_m: view.tachymeter.sigma_m,
    }
}

/// The prediction is the joint calibration's own bound: the covariance of
/// G that the joint solver gives at the truth, turned into the
/// trajectory's bound by `joint::bound_with_calibration`.
#[test]
fn the_prediction_is_the_joint_calibrations_bound_with_calibration() {
    let office = Scenario::office().unwrap();
    let model = office_model(&office);
    let poses = fixtures::poses::calibration_poses(&office).unwrap();
    let targets: Vec<Pose> = fixtures::poses::trajectory_poses(&office)
        .unwrap()
        .into_iter()
        .map(|p| p.pose)
        .collect();
    let rolled: Vec<(Pose, f64)> = poses.iter().map(|p| (p.pose, p.roll_rad)).collect();
    let prediction = Prediction::new(&model, &rolled, &targets).unwrap();
    let all: Vec<usize> = (0..poses.len()).collect();
    let predicted = prediction.bound(&all);

    let points = poses
        .iter()
        .enumerate()
        .map(|(k, p)| PointData {
            k: k as u32,
            readings: (0..model.g.len())
                .filter_map(|i| {
                    model.reading(i, &p.pose).map(|r| FieldReading {
                        sensor: i,
                        v_rx: r.v_rx,
                        floor_v: r.floor_v,
                    })
                })
                .collect(),
            prisms_m: Some(
                model
                    .prisms_m
                    .map(|b| p.pose.position_m + p.body_rotation() * b),
            ),
        })
        .collect();
    let problem = JointProblem {
        room: None,
        sensors_m: model.sensors_m.clone(),
        gauge: model.g.clone(),
        points,
        moment_am2: model.moment_am2,
        sigma_a_per_m: model.sigma_a_per_m,
        prism_offsets_m: model.prisms_m,
        prism_sigma_m: model.prism_sigma_m,
        field_loss: Loss::Squared,
        prism_loss: Loss::Squared,
        scale_pin: None,
    };
    let state = JointState {
        room: None,
        g: model.g.clone(),
        poses: poses
            .iter()
            .map(|p| PoseState {
                position_m: p.pose.position_m,
                rotation: UnitQuaternion::from_rotation_matrix(&p.body_rotation()),
            })
            .collect(),
    };
    let cov = crate::joint::sparse_lm::covariance(&problem, &state).unwrap();
    let covariance = crate::joint::GCovariance {
        addresses: office.sensors.iter().map(|s| s.address).collect(),
        matrix: cov.g,
    };
    let mut sum = 0.0;
    for t in &targets {
        let sensors: Vec<crate::joint::BoundSensor> = (0..model.g.len())
            .filter_map(|i| {
                let floor = model.reading(i, t)?.floor_v;
                Some(crate::joint::BoundSensor {
                    address: covariance.addresses[i],
                    position_m: model.sensors_m[i],
                    g: model.g[i],
                    whitening: Some(whitening(&model.g[i], model.sigma_a_per_m, &floor)),
                })
            })
            .collect();
        let b = crate::joint::bound_with_calibration(
            &sensors,
            &covariance,
            t,
            model.moment_am2,
            model.sigma_a_per_m,
        )
        .unwrap();
        sum += b.total.position_m.powi(2);
    }
    let direct = (sum / targets.len() as f64).sqrt();
    assert!(
        (predicted / direct - 1.0).abs() < 1e-6,
        "predicted {predicted} vs the joint calibration's {direct}"
    );
    // The calibration's share is what a plan can lower: it must be a fair
    // part of the bound, or no plan could lower it by 10 %.
    assert!(prediction.known.sqrt() < 0.9 * predicted);
}
