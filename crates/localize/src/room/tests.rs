//! The room's field held against second routes: the elliptic-integral loop
//! field against a dipole-sheet quadrature and against the semicircle nodes,
//! the coil's node rule against a Gauss-Legendre × midpoint disc quadrature,
//! a perfect conductor against the mirror condition (no normal field on the
//! plane), the far field against eq. (1), and the Jacobian against finite
//! differences.

use super::*;
use crate::dipole;

const MOMENT: f64 = 0.422 * 20.0 * PI * 0.01;
const A_TX: f64 = 0.1;

fn rel(a: &CVector3, b: &CVector3) -> f64 {
    (a - b).norm() / b.norm()
}

fn real(v: Vector3<f64>) -> CVector3 {
    v.map(|x| Complex64::new(x, 0.0))
}

/// Gauss-Legendre nodes and weights on [0, 1], by Newton on P_n.
fn gauss_legendre01(n: usize) -> Vec<(f64, f64)> {
    (0..n)
        .map(|i| {
            let mut x = (PI * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
            let mut dp = 0.0;
            for _ in 0..100 {
                let (mut p0, mut p1) = (1.0, x);
                for k in 2..=n {
                    let p2 = ((2 * k - 1) as f64 * x * p1 - (k - 1) as f64 * p0) / k as f64;
                    p0 = p1;
                    p1 = p2;
                }
                dp = n as f64 * (x * p1 - p0) / (x * x - 1.0);
                let dx = p1 / dp;
                x -= dx;
                if dx.abs() < 1e-16 {
                    break;
                }
            }
            ((x + 1.0) / 2.0, 1.0 / ((1.0 - x * x) * dp * dp))
        })
        .collect()
}

/// Two unit vectors completing `n` to an orthonormal frame.
fn frame(n: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    crate::pose::tangent_basis(n)
}

/// The mean of `f` over the disc of `radius` about `centre` with normal `n`:
/// Gauss-Legendre in radius (weight r dr) × midpoint in angle.
fn disc_mean<T, F>(
    centre: &Vector3<f64>,
    n: &Vector3<f64>,
    radius: f64,
    nr: usize,
    na: usize,
    f: F,
) -> T
where
    T: std::ops::Add<Output = T> + std::ops::Mul<f64, Output = T> + Copy,
    F: Fn(&Vector3<f64>) -> T,
{
    let (e1, e2) = frame(n);
    let mut acc: Option<T> = None;
    for (x, wx) in gauss_legendre01(nr) {
        // ∫₀¹ g(ρ) 2ρ dρ with ρ = x: weight 2x.
        for j in 0..na {
            let phi = 2.0 * PI * (j as f64 + 0.5) / na as f64;
            let p = centre + (e1 * phi.cos() + e2 * phi.sin()) * (radius * x);
            let term = f(&p) * (wx * 2.0 * x / na as f64);
            acc = Some(match acc {
                None => term,
                Some(a) => a + term,
            });
        }
    }
    acc.unwrap_or_else(|| f(centre) * 0.0)
}

fn loop_model() -> RoomModel {
    RoomModel {
        tx: TxModel::Loop { radius_m: A_TX },
        ..RoomModel::point_dipole()
    }
}

fn probe_points() -> Vec<Vector3<f64>> {
    vec![
        Vector3::new(0.3, 0.3, 0.3),
        Vector3::new(3.5, 0.3, 2.7),
        Vector3::new(6.7, 4.7, 0.3),
        Vector3::new(3.0, 2.5, 1.9),
        Vector3::new(2.2, 3.1, 0.45),
    ]
}

fn office_pose() -> Pose {
    Pose::from_angles(Vector3::new(2.2, 3.1, 1.3), 1.1, 0.7)
}

#[test]
fn elliptic_loop_field_equals_a_dipole_sheet() {
    let pose = office_pose();
    let n = pose.normal.into_inner();
    let ampere_turns = MOMENT / (PI * A_TX * A_TX);
    for p in probe_points() {
        let exact = loop_field(&p, &pose.position_m, &n, A_TX, ampere_turns);
        // A uniform sheet of dipoles of total moment m over the disc.
        let sheet = disc_mean(&pose.position_m, &n, A_TX, 16, 64, |s| {
            dipole::field(&p, &Pose::new(*s, n), MOMENT)
        });
        assert!(
            (exact - sheet).norm() < 1e-12 * exact.norm(),
            "{p}: {exact} vs {sheet}"
        );
    }
    // Near the wire too, where no expansion converges fast: on the axis the
    // closed form I·N·a²/(2(a²+z²)^{3/2}) holds at any distance.
    let on_axis = loop_field(
        &Vector3::new(0.0, 0.0, 0.05),
        &Vector3::zeros(),
        &Vector3::z(),
        A_TX,
        1.0,
    );
    let expected = A_TX * A_TX / (2.0 * (A_TX * A_TX + 0.0025f64).powf(1.5));
    assert!((on_axis.z - expected).abs() < 1e-13 * expected && on_axis.xy().norm() < 1e-13);
}

#[test]
fn semicircle_nodes_reproduce_the_elliptic_loop_field() {
    let model = loop_model();
    let pose = office_pose();
    let ampere_turns = MOMENT / (PI * A_TX * A_TX);
    for p in probe_points() {
        let geometry = SensorGeometry::concentric(p, Rotation3::identity());
        let nodes = model.sensor_field(&geometry, &pose, MOMENT);
        let exact = loop_field(&p, &pose.position_m, &pose.normal, A_TX, ampere_turns);
        let d = rel(&nodes, &real(exact));
        eprintln!("loop nodes at {:.2} m: {d:e}", (p - pose.position_m).norm());
        // room.md asks 1e-7; the nearest of these points is 0.85 m away.
        assert!(d < 1e-8, "{p}: {d:e}");
    }
}

#[test]
fn coil_nodes_reproduce_a_gauss_legendre_disc_mean() {
    let b = 0.15;
    let model = RoomModel {
        coil: CoilModel::Loop { radius_m: b },
        ..loop_model()
    };
    let pose = office_pose();
    let ampere_turns = MOMENT / (PI * A_TX * A_TX);
    let rotation = Rotation3::from_euler_angles(0.2, -0.3, 0.9);
    let offsets = [
        Vector3::new(-0.0094, 0.0033, -0.0098),
        Vector3::new(-0.0145, -0.0006, 0.0049),
        Vector3::new(-0.0030, 0.0127, -0.0026),
    ];
    for p in probe_points() {
        let geometry = SensorGeometry {
            position_m: p,
            rotation,
            coil_offsets_m: offsets,
        };
        let got = model.sensor_field(&geometry, &pose, MOMENT);
        let r_nb = rotation.matrix();
        let mut u = Vector3::zeros();
        for i in 0..3 {
            let axis: Vector3<f64> = r_nb.column(i).into_owned();
            let centre = p + r_nb * offsets[i];
            u[i] = disc_mean(&centre, &axis, b, 12, 48, |q| {
                loop_field(q, &pose.position_m, &pose.normal, A_TX, ampere_turns).dot(&axis)
            });
        }
        let expected = real(r_nb * u);
        let d = rel(&got, &expected);
        eprintln!("coil nodes at {:.2} m: {d:e}", (p - pose.position_m).norm());
        assert!(d < 1e-8, "{p}: {d:e}");
        // room.md's own rule, 4 × 12, already agrees with 12 × 48.
        let mut u4 = Vector3::zeros();
        for i in 0..3 {
            let axis: Vector3<f64> = r_nb.column(i).into_owned();
            let centre = p + r_nb * offsets[i];
            u4[i] = disc_mean(&centre, &axis, b, 4, 12, |q| {
                loop_field(q, &pose.position_m, &pose.normal, A_TX, ampere_turns).dot(&axis)
            });
        }
        assert!((u4 - u).norm() < 1e-9 * u.norm());
    }
}

#[test]
fn a_perfect_conductor_leaves_no_normal_field_on_its_plane() {
    for tx in [TxModel::Dipole, TxModel::Loop { radius_m: A_TX }] {
        for side in [Side::Below, Side::Above] {
            let plane = if side == Side::Below { -0.05 } else { 3.0 };
            let model = RoomModel {
                tx,
                conductors: vec![Conductor {
                    plane_z_m: plane,
                    side,
                    p_m: Complex64::new(0.0, 0.0),
                }],
                ..RoomModel::point_dipole()
            };
            let pose = office_pose();
            for (x, y) in [(0.3, 0.3), (3.5, 2.0), (6.7, 4.7)] {
                let geometry =
                    SensorGeometry::concentric(Vector3::new(x, y, plane), Rotation3::identity());
                let h = model.sensor_field(&geometry, &pose, MOMENT);
                assert!(h.z.norm() < 1e-12 * h.norm(), "{tx:?} {side:?}: {h}");
                // The tangential field doubles.
                let free = RoomModel {
                    tx,
                    ..RoomModel::point_dipole()
                }
                .sensor_field(&geometry, &pose, MOMENT);
                assert!((h.xy() - free.xy() * Complex64::new(2.0, 0.0)).norm() < 1e-12 * h.norm());
            }
        }
    }
}

#[test]
fn a_poor_conductor_vanishes_and_a_good_one_is_the_mirror() {
    let pose = office_pose();
    let geometry = SensorGeometry::concentric(Vector3::new(0.3, 0.3, 0.3), Rotation3::identity());
    let free = RoomModel::point_dipole().sensor_field(&geometry, &pose, MOMENT);
    let with = |sigma: f64| RoomModel {
        conductors: vec![Conductor::from_conductivity(
            -0.05,
            Side::Below,
            sigma,
            125e3,
        )],
        ..RoomModel::point_dipole()
    };
    assert!(rel(&with(1e-12).sensor_field(&geometry, &pose, MOMENT), &free) < 1e-6);
    let mirror = RoomModel {
        conductors: vec![Conductor {
            plane_z_m: -0.05,
            side: Side::Below,
            p_m: Complex64::new(0.0, 0.0),
        }],
        ..RoomModel::point_dipole()
    };
    let good = with(1e12).sensor_field(&geometry, &pose, MOMENT);
    assert!(rel(&good, &mirror.sensor_field(&geometry, &pose, MOMENT)) < 1e-5);
    // 2p = δ(1 − j), δ the skin depth sqrt(2/(ωμ0σ)): 0.71 m at 4 S/m.
    let p = complex_depth(4.0, 125e3);
    let delta = (2.0 / (2.0 * PI * 125e3 * MU0 * 4.0)).sqrt();
    assert!((p * 2.0 - Complex64::new(delta, -delta)).norm() < 1e-12);
    assert!((delta - 0.7118).abs() < 1e-3);
}

#[test]
fn far_away_the_room_is_eq_1() {
    let model = RoomModel {
        coil: CoilModel::Loop { radius_m: 0.15 },
        ..loop_model()
    };
    let pose = Pose::from_angles(Vector3::zeros(), 0.7, 0.3);
    for d in [30.0, 100.0] {
        let p = Vector3::new(0.6, -0.3, 0.74).normalize() * d;
        let geometry = SensorGeometry::concentric(p, Rotation3::from_euler_angles(0.1, 0.2, 0.3));
        let got = model.sensor_field(&geometry, &pose, MOMENT);
        let eq1 = real(dipole::field(&p, &pose, MOMENT));
        // The first correction is of order (a/d)².
        assert!(rel(&got, &eq1) < 3.0 * (0.15f64 / d).powi(2), "{d}");
    }
}

#[test]
fn model_mds_room_is_eq_1_to_the_bit() {
    let pose = office_pose();
    let model = RoomModel::point_dipole();
    let (u, v) = pose.tangent_basis();
    for p in probe_points() {
        let geometry = SensorGeometry::concentric(p, Rotation3::from_euler_angles(0.1, 0.2, 0.3));
        let h = model.sensor_field(&geometry, &pose, MOMENT);
        assert_eq!(h, real(dipole::field(&p, &pose, MOMENT)));
        let (h2, cols) = model.sensor_field_with_pose_columns(&geometry, &pose, MOMENT, &u, &v);
        let (hd, cd) = dipole::field_with_pose_columns(&p, &pose, MOMENT, &u, &v);
        assert_eq!(h2, real(hd));
        assert_eq!(cols, cd.map(real));
    }
}

/// Every effect at once, in the office's sizes.
pub(crate) fn full_room() -> RoomModel {
    RoomModel {
        tx: TxModel::Loop { radius_m: A_TX },
        coil: CoilModel::Loop { radius_m: 0.15 },
        conductors: vec![
            Conductor::from_conductivity(-0.05, Side::Below, 4.0, 125e3),
            Conductor::from_conductivity(3.1, Side::Above, 40.0, 125e3),
        ],
        quadrature: Quadrature::default(),
    }
}

#[test]
fn the_pose_jacobian_matches_finite_differences() {
    let model = full_room();
    let pose = office_pose();
    let (u, v) = pose.tangent_basis();
    for p in probe_points().into_iter().take(3) {
        let geometry = SensorGeometry {
            position_m: p,
            rotation: Rotation3::from_euler_angles(0.4, -0.1, 2.0),
            coil_offsets_m: [
                Vector3::new(0.01, 0.0, -0.02),
                Vector3::new(0.0, 0.015, 0.0),
                Vector3::new(-0.01, 0.0, 0.012),
            ],
        };
        let (h, cols) = model.sensor_field_with_pose_columns(&geometry, &pose, MOMENT, &u, &v);
        assert!(rel(&h, &model.sensor_field(&geometry, &pose, MOMENT)) < 1e-14);
        let eps = 1e-6;
        for (j, col) in cols.iter().enumerate() {
            let mut step = nalgebra::Vector5::zeros();
            step[j] = eps;
            let plus = crate::solver::retract(&pose, &step);
            step[j] = -eps;
            let minus = crate::solver::retract(&pose, &step);
            let fd = (model.sensor_field(&geometry, &plus, MOMENT)
                - model.sensor_field(&geometry, &minus, MOMENT))
                / Complex64::new(2.0 * eps, 0.0);
            assert!(
                (fd - col).norm() < 1e-6 * col.norm().max(h.norm()),
                "{p} column {j}: {fd} vs {col}"
            );
        }
    }
}

/// A rule chosen for the noise differs from the full rule by less than a
/// hundredth of σ at every sensor, from 0.5 m to 6 m, in every direction
/// and orientation tried, with offset coils and both conductors.
#[test]
fn the_rule_chosen_for_the_noise_stays_below_a_hundredth_of_it() {
    let model = full_room();
    let sigma = 3.3e-7;
    let moment = 0.265;
    let mut fewer = 0;
    let mut tried = 0;
    for k in 0..200 {
        let f = |i: u32| ((k * 7919 + i * 104_729) % 1000) as f64 / 1000.0;
        let pose = Pose::from_angles(
            Vector3::new(0.5 + 6.0 * f(1), 0.5 + 4.0 * f(2), 0.3 + 2.4 * f(3)),
            PI * f(4),
            2.0 * PI * f(5),
        );
        let dir = Vector3::new(f(6) - 0.5, f(7) - 0.5, f(8) - 0.5).normalize();
        let geometry = SensorGeometry {
            position_m: pose.position_m + dir * (0.5 + 5.5 * f(9)),
            rotation: nalgebra::Rotation3::from_euler_angles(f(10) * 6.0, f(11), f(12) * 3.0),
            coil_offsets_m: [
                Vector3::new(-0.0094, 0.0033, -0.0098),
                Vector3::new(-0.0296, 0.0024, 0.0034),
                Vector3::new(-0.0030, 0.0127, -0.0026),
            ],
        };
        let rule = model.rule_for_noise(&geometry, &pose, moment, sigma);
        let exact = model.sensor_field(&geometry, &pose, moment);
        let cheap = model.sensor_field_by(rule, &geometry, &pose, moment);
        let err = (cheap - exact).norm();
        assert!(
            err <= 0.01 * sigma,
            "{k}: {rule:?}, error {err:e} A/m, σ {sigma:e}, sensor at {:?}, TX at {:?}",
            geometry.position_m,
            pose.position_m
        );
        let (u, v) = crate::pose::tangent_basis(&pose.normal);
        let (h, cols) =
            model.sensor_field_with_pose_columns_by(rule, &geometry, &pose, moment, &u, &v);
        assert!((h - cheap).norm() <= 1e-12 * exact.norm());
        assert!(cols.iter().all(|c| c.iter().all(|x| x.re.is_finite())));
        tried += 1;
        if rule.tx_nodes * rule.coil_nodes < model.quadrature.tx_nodes * model.quadrature.coil_nodes
        {
            fewer += 1;
        }
    }
    // Most sensors are far enough for fewer nodes.
    assert!(fewer * 2 > tried, "{fewer} of {tried}");
}

/// The algebraic root is the polar one: the same branch, to rounding.
#[test]
fn the_principal_root_and_its_inverse_are_the_polar_ones() {
    for k in 0..2000 {
        let f = |i: u32| ((k * 7919 + i * 104_729) % 2001) as f64 / 1000.0 - 1.0;
        let z = Complex64::new(f(1) * 10f64.powf(3.0 * f(2)), f(3) * 10f64.powf(3.0 * f(4)));
        let (fast, polar) = (principal_sqrt(z), z.sqrt());
        assert!(
            (fast - polar).norm() <= 1e-15 * polar.norm().max(1e-300),
            "{z}: {fast} vs {polar}"
        );
        assert!(fast.re >= 0.0);
        let (inv, polar_inv) = (inv_principal_sqrt(z), polar.inv());
        assert!(
            (inv - polar_inv).norm() <= 1e-15 * polar_inv.norm(),
            "{z}: {inv} vs {polar_inv}"
        );
    }
    assert_eq!(
        principal_sqrt(Complex64::new(4.0, 0.0)),
        Complex64::new(2.0, 0.0)
    );
    assert_eq!(
        principal_sqrt(Complex64::new(-4.0, 0.0)),
        Complex64::new(0.0, 2.0)
    );
    assert_eq!(
        principal_sqrt(Complex64::new(0.0, 0.0)),
        Complex64::new(0.0, 0.0)
    );
}
