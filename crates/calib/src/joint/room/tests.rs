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
    let m = localize::testkit::office_moment_am2();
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

/// A synthetic office with a floor of 4 S/m, each sensor's survey a few
/// millimetres off and its coils up to 2 cm off centre (point dipole TX and
/// point coils, so that it is cheap): the room-aware joint calibration
/// passes χ², finds the floor's p and every coil centre within their
/// uncertainty; the dipole joint calibration of the same data fails χ².
#[test]
fn synthetic_room_is_recovered_within_its_uncertainty() {
    use crate::joint::synthetic::{Rng, SyntheticSetup};
    use crate::joint::{JointOptions, calibrate_joint, calibrate_joint_room};
    for seed in [3u64, 8] {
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
        // The room's field in place of the dipole's, the same noise model.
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
        }
        let terms = RoomTerms {
            model: RoomModel {
                conductors: vec![Conductor {
                    p_m: Complex64::new(0.0, 0.0),
                    ..floor
                }],
                ..RoomModel::point_dipole()
            },
            rotations: rotations.clone(),
            survey_sigma_m: DEFAULT_SURVEY_SIGMA_M,
            offset_sigma_m: DEFAULT_OFFSET_SIGMA_M,
        };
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
        let p = est.conductors[0];
        assert!(
            (p.p_m - floor.p_m).re.abs() < 4.0 * p.p_sigma_m[0]
                && (p.p_m - floor.p_m).im.abs() < 4.0 * p.p_sigma_m[1],
            "seed {seed}: p = {} ± {:?}, truth {}",
            p.p_m,
            p.p_sigma_m,
            floor.p_m
        );
        // Each coil centre `r + δ + R·o_i` against the truth, by its 3×3
        // covariance from the 12×12 geometry block: χ²_3 under 1e-5.
        for (eta, (s, t)) in est.sensors.iter().zip(&truth).enumerate() {
            let c = est.covariance.geometry(eta);
            let r = rotations[eta].matrix();
            for i in 0..3 {
                let mut j = DMatrix::<f64>::zeros(3, GEOMETRY_PARAMS);
                j.view_mut((0, 0), (3, 3)).fill_with_identity();
                j.view_mut((0, 3 + 3 * i), (3, 3)).copy_from(r);
                let cov = &j * &c * j.transpose();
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
