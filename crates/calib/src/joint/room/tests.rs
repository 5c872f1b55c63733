use super::*;
use localize::room::{CoilModel, Conductor, Quadrature, Side, TxModel};
use nalgebra::UnitQuaternion;

fn office_like_model() -> RoomModel {
    RoomModel {
        tx: TxModel::Loop { radius_m: 0.1 },
        coil: CoilModel::Loop { radius_m: 0.15 },
        conductors: vec![Conductor::from_conductivity(-0.05, Side::Below, 4.0, 125e3)],
        quadrature: Quadrature::default(),
    }
}

fn pose_state() -> super::super::problem::PoseState {
    super::super::problem::PoseState {
        position_m: Vector3::new(2.0, 1.5, 1.2),
        rotation: UnitQuaternion::from_rotation_matrix(&localize::rotation::tx_body_rotation(
            1.1, -0.7, 0.4,
        )),
    }
}

/// The geometry and depth columns against a direct central difference of
/// each unknown itself (each offset moved alone, p moved in ℓ).
#[test]
fn room_columns_match_direct_differences() {
    let model = office_like_model();
    let geometry = SensorGeometry {
        position_m: Vector3::new(0.3, 0.4, 2.6),
        rotation: localize::rotation::sensor_rotation_from_deg([20.0, -35.0, 110.0]),
        coil_offsets_m: [
            Vector3::new(-0.01, 0.003, -0.01),
            Vector3::new(-0.015, 0.0, 0.005),
            Vector3::new(-0.003, 0.013, -0.003),
        ],
    };
    let ps = pose_state();
    let m = fixtures::testkit::office_moment_am2();
    let rm = reading_model(&model, &geometry, &ps, m);
    let eps = 1e-5;
    let field = |g: &SensorGeometry, model: &RoomModel| model.sensor_field(g, &ps.pose(), m);
    for k in 0..GEOMETRY_PARAMS {
        let moved = |s: f64| {
            let mut g = geometry;
            if k < 3 {
                g.position_m[k] += s;
            } else {
                g.coil_offsets_m[(k - 3) / 3][(k - 3) % 3] += s;
            }
            g
        };
        let fd = (field(&moved(eps), &model) - field(&moved(-eps), &model))
            / Complex64::new(2.0 * eps, 0.0);
        let scale = rm.h.norm();
        assert!(
            (fd - rm.geometry[k]).norm() < 1e-6 * scale,
            "geometry column {k}: {fd} vs {}",
            rm.geometry[k]
        );
    }
    for part in 0..2 {
        let moved = |s: f64| {
            let mut md = model.clone();
            let l = md.conductors[0].p_m.ln()
                + if part == 0 {
                    Complex64::new(s, 0.0)
                } else {
                    Complex64::new(0.0, s)
                };
            md.conductors[0].p_m = l.exp();
            md
        };
        let fd = (field(&geometry, &moved(1e-6)) - field(&geometry, &moved(-1e-6)))
            / Complex64::new(2e-6, 0.0);
        assert!(
            (fd - rm.depth[part]).norm() < 1e-6 * rm.h.norm(),
            "depth column {part}: {fd} vs {}",
            rm.depth[part]
        );
    }
}

/// The room-aware and the dipole joint calibration of
/// [`SyntheticRoom::office`], and the lab's floor and geometry.
fn synthetic_room(
    seed: u64,
    survey_m: f64,
    offset_m: f64,
) -> (
    crate::joint::JointCalibration,
    crate::joint::JointCalibration,
    Conductor,
    Vec<SensorGeometry>,
) {
    use crate::joint::synthetic::SyntheticRoom;
    use crate::joint::{JointOptions, calibrate_joint, calibrate_joint_room};
    let SyntheticRoom {
        setup,
        calibration: cal,
        floor,
        truth,
        terms,
    } = SyntheticRoom::office(seed, survey_m, offset_m);
    let args = (
        &cal.capture,
        &setup.sensor_starts()[..],
        setup.moment_am2,
        setup.sigma_a_per_m,
        setup.prism_offsets_m,
        setup.prism_sigma_m,
    );
    let room = calibrate_joint_room(
        args.0,
        args.1,
        args.2,
        args.3,
        args.4,
        args.5,
        terms,
        &JointOptions::default(),
    )
    .expect("room calibration");
    let dipole = calibrate_joint(
        args.0,
        args.1,
        args.2,
        args.3,
        args.4,
        args.5,
        &JointOptions::default(),
    )
    .expect("dipole calibration");
    (room, dipole, floor, truth)
}

/// The floor's estimated p against the lab's, within 4σ.
fn assert_floor(room: &crate::joint::JointCalibration, floor: &Conductor, what: &str) {
    let p = room.room.as_ref().expect("room estimate").conductors[0];
    assert!(
        (p.p_m - floor.p_m).re.abs() < 4.0 * p.p_sigma_m[0]
            && (p.p_m - floor.p_m).im.abs() < 4.0 * p.p_sigma_m[1],
        "{what}: p = {} ± {:?}, truth {}",
        p.p_m,
        p.p_sigma_m,
        floor.p_m
    );
}

/// Survey errors of 4 mm and coils up to 2 cm off centre: the room-aware
/// joint calibration keeps every geometry unknown, passes χ², finds the
/// floor's p and every coil centre within their uncertainty; the dipole
/// joint calibration of the same data fails χ².
#[test]
fn synthetic_room_is_recovered_within_its_uncertainty() {
    for seed in [3u64, 8] {
        let (room, dipole, floor, truth) = synthetic_room(seed, 0.004, 0.02);
        assert!(
            room.consistency.p_value > 1e-4,
            "seed {seed}: {:?}",
            room.consistency
        );
        assert!(
            dipole.consistency.p_value < 1e-6,
            "seed {seed}: {:?}",
            dipole.consistency
        );
        let est = room.room.as_ref().expect("room estimate");
        let selection = est.selection.as_ref().expect("a selection");
        assert_eq!(selection.kept, GeometryUnknowns::All, "seed {seed}");
        assert!(selection.tests.iter().all(|t| !t.passed));
        assert_floor(&room, &floor, &format!("seed {seed}"));
        // Each coil centre `r + δ + R·o_i` against the truth, by its 3×3
        // covariance from the 12×12 geometry block: χ²_3 under 1e-5.
        for (eta, (s, t)) in est.sensors.iter().zip(&truth).enumerate() {
            let r = t.rotation.matrix();
            let centres = centres_covariance(&est.covariance.geometry(eta), r);
            for i in 0..3 {
                let cov = centres.view((3 * i, 3 * i), (3, 3)).into_owned();
                let e = (s.position_m + r * s.coil_offsets_m[i])
                    - (t.position_m + r * t.coil_offsets_m[i]);
                let e = DVector::from_column_slice(e.as_slice());
                let chi2 = (e.transpose() * cov.try_inverse().unwrap() * &e)[(0, 0)];
                assert!(
                    chi2 < 25.0,
                    "seed {seed}: sensor {eta} coil {i}: off by {:.2} mm, χ² {chi2:.1}",
                    e.norm() * 1e3
                );
            }
        }
    }
}

/// Where the data show no geometry error, the calibration holds what it
/// need not estimate: an exact survey and concentric coils keep the survey
/// (the floor still estimated, and the file says nothing of positions or
/// offsets); a survey a few millimetres off with concentric coils keeps
/// the positions alone, each within its uncertainty of the truth.
#[test]
fn geometry_the_data_do_not_show_is_held() {
    let (room, _, floor, _) = synthetic_room(5, 0.0, 0.0);
    let est = room.room.as_ref().expect("room estimate");
    let selection = est.selection.as_ref().expect("a selection");
    assert_eq!(selection.kept, GeometryUnknowns::Surveyed, "{selection}");
    assert!(room.consistency.p_value > 1e-4, "{:?}", room.consistency);
    assert_floor(&room, &floor, "exact survey");
    let file = room.to_file();
    assert!(
        file.sensors
            .iter()
            .all(|s| s.position_m.is_none() && s.coil_offsets_m.is_none())
    );
    assert_eq!(file.conductors.len(), 1);

    let (room, _, floor, truth) = synthetic_room(5, 0.004, 0.0);
    let est = room.room.as_ref().expect("room estimate");
    let selection = est.selection.as_ref().expect("a selection");
    assert_eq!(selection.kept, GeometryUnknowns::Positions, "{selection}");
    assert!(room.consistency.p_value > 1e-4, "{:?}", room.consistency);
    assert_floor(&room, &floor, "survey off");
    for (eta, (s, t)) in est.sensors.iter().zip(&truth).enumerate() {
        let c = est
            .covariance
            .geometry(eta)
            .view((0, 0), (3, 3))
            .into_owned();
        let e = DVector::from_column_slice((s.position_m - t.position_m).as_slice());
        let chi2 = (e.transpose() * c.try_inverse().unwrap() * &e)[(0, 0)];
        assert!(chi2 < 25.0, "sensor {eta}: χ² {chi2:.1}");
        assert_eq!(s.coil_offsets_m, [Vector3::zeros(); 3]);
    }
    let file = room.to_file();
    assert!(
        file.sensors
            .iter()
            .all(|s| s.position_m.is_some() && s.coil_offsets_m.is_none())
    );
}
