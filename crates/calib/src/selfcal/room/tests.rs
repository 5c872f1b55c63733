use super::*;
use crate::joint::synthetic::{SyntheticRoom, SyntheticSetup};
use localize::room::Conductor;

/// [`SyntheticRoom::office`] with survey errors of 4 mm and coil centres
/// up to 2 cm off, its calibration capture without a single reference; the
/// room's terms as the host knows them; the true poses.
fn synthetic_room(
    seed: u64,
) -> (
    SyntheticSetup,
    Capture,
    RoomTerms,
    Conductor,
    Vec<localize::Pose>,
) {
    let SyntheticRoom {
        setup,
        mut calibration,
        floor,
        terms,
        ..
    } = SyntheticRoom::office(seed, 0.004, 0.02);
    for record in &mut calibration.capture.records {
        // Every reference stripped.
        record.reference = None;
    }
    let true_poses = calibration.poses.iter().map(|p| p.pose()).collect();
    (setup, calibration.capture, terms, floor, true_poses)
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
