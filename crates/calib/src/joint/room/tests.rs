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
