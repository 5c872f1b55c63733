use super::*;
use crate::joint::room::{DEFAULT_OFFSET_SIGMA_M, DEFAULT_SURVEY_SIGMA_M, GeometryUnknowns};
use crate::joint::synthetic::{Rng, SyntheticSetup};
use localize::Complex64;
use localize::room::{Conductor, RoomModel, Side};
use nalgebra::Rotation3;

/// A synthetic office with a conducting floor, survey errors of 4 mm and
/// coil centres up to 2 cm off (point coils, so that it is cheap), its
/// calibration capture without a single reference; the room's terms as the
/// host knows them (the floor's plane, not its depth); the true poses.
fn synthetic_room(
    seed: u64,
) -> (
    SyntheticSetup,
    Capture,
    RoomTerms,
    Conductor,
    Vec<localize::Pose>,
) {
    let setup = SyntheticSetup::office(seed, 0.7);
    let mut rng = Rng::new(seed * 17 + 1);
    let poses = setup.random_poses(40, &mut rng);
    let mut cal = setup.calibration_capture(&poses, &mut rng, true);
    let floor = Conductor::from_conductivity(-0.05, Side::Below, 4.0, 125e3);
    let truth_model = RoomModel {
        conductors: vec![floor],
        ..RoomModel::point_dipole()
    };
    let rotations: Vec<Rotation3<f64>> = setup
        .sensors
        .iter()
        .map(|s| localize::rotation::sensor_rotation_from_deg(s.rotation_deg))
        .collect();
    let truth: Vec<SensorGeometry> = setup
        .sensors
        .iter()
        .zip(&rotations)
        .map(|(s, r)| SensorGeometry {
            position_m: s.position_m + Vector3::from_fn(|_, _| 0.004 * rng.normal()),
            rotation: *r,
            coil_offsets_m: std::array::from_fn(|_| {
                Vector3::from_fn(|_, _| rng.range(-0.02, 0.02))
            }),
        })
        .collect();
    for (record, tp) in cal.capture.records.iter_mut().zip(&poses) {
        for (reading, (s, geometry)) in record
            .sensors
            .iter_mut()
            .zip(setup.sensors.iter().zip(&truth))
        {
            let h = truth_model.sensor_field(geometry, &tp.pose(), setup.moment_am2);
            let v = s.g_true.try_inverse().unwrap()
                * (h + rng.field_noise(setup.sigma_a_per_m))
                * Complex64::from_polar(1.0, rng.range(-3.0, 3.0));
            reading.v_rx = std::array::from_fn(|i| [v[i].re, v[i].im]);
        }
        // Every reference stripped.
        record.reference = None;
    }
    let terms = RoomTerms {
        model: RoomModel {
            conductors: vec![Conductor {
                p_m: Complex64::new(0.0, 0.0),
                ..floor
            }],
            ..RoomModel::point_dipole()
        },
        rotations,
        survey_sigma_m: DEFAULT_SURVEY_SIGMA_M,
        offset_sigma_m: DEFAULT_OFFSET_SIGMA_M,
        geometry: GeometryUnknowns::All,
    };
    let true_poses = poses.iter().map(|p| p.pose()).collect();
    (setup, cal.capture, terms, floor, true_poses)
}

/// From the field alone the room-aware self-calibration passes its χ²,
/// finds the floor's depth within its uncertainty and every calibration
/// pose within a few σ of its own covariance (the frame fixed by the survey
/// prior, no gauge left free: every pose's covariance is finite).
#[test]
fn synthetic_room_is_self_calibrated_without_references() {
    let (setup, capture, terms, floor, truth) = synthetic_room(3);
    let cal = calibrate_self_room(
        &capture,
        &setup.sensor_starts(),
        setup.moment_am2,
        setup.sigma_a_per_m,
        &terms,
        &SelfCalOptions {
            search_box_m: Some((Vector3::zeros(), setup.room_m)),
            ..Default::default()
        },
    )
    .expect("the room-aware self-calibration");
    let c = cal.calibration.consistency;
    assert!(c.p_value > 1e-3 && c.p_value < 1.0 - 1e-3, "{c:?}");
    // The dipole start does not fit the floor.
    assert!(cal.dipole_start.p_value < 1e-6, "{:?}", cal.dipole_start);
    let p = cal.calibration.room.as_ref().expect("room").conductors[0];
    assert!(
        (p.p_m - floor.p_m).re.abs() < 4.0 * p.p_sigma_m[0]
            && (p.p_m - floor.p_m).im.abs() < 4.0 * p.p_sigma_m[1],
        "p = {} ± {:?}, truth {}",
        p.p_m,
        p.p_sigma_m,
        floor.p_m
    );
    for (pose, t) in cal.calibration.poses.iter().zip(&truth) {
        let e = pose.pose.position_m - t.position_m;
        let cov = pose.covariance.fixed_view::<3, 3>(0, 0).into_owned();
        let chi2 = (e.transpose() * cov.try_inverse().expect("finite") * e)[(0, 0)];
        assert!(
            chi2 < 30.0,
            "k={}: off by {:.2} mm, χ² {chi2:.1}",
            pose.k,
            e.norm() * 1e3
        );
    }
    // The file says what it is.
    let file = cal.to_file();
    assert_eq!(file.method.as_deref(), Some("self"));
    assert_eq!(file.conductors.len(), 1);
    assert!(file.poses.iter().all(|p| !p.prisms_used));
}

#[test]
fn room_terms_that_do_not_match_the_sensors_are_refused() {
    let (setup, capture, mut terms, _, _) = synthetic_room(3);
    terms.rotations.pop();
    let e = calibrate_self_room(
        &capture,
        &setup.sensor_starts(),
        setup.moment_am2,
        setup.sigma_a_per_m,
        &terms,
        &SelfCalOptions::default(),
    )
    .unwrap_err();
    assert!(matches!(e, SelfCalError::BadRoom { .. }), "{e}");
}
