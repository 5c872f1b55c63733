//! One pose of eight sensors from a warm start (the recursive case), with
//! model.md's point dipole and with the room of office-real (loop TX, finite
//! and offset coils, a conducting floor).

use criterion::{Criterion, criterion_group, criterion_main};
use localize::room::{CoilModel, Conductor, RoomModel, SensorGeometry, Side, TxModel};
use localize::room_fit::{self, RoomFitProblem};
use localize::solver::Observation;
use localize::solver::{FitProblem, SolverOptions, fit_pose, retract};
use localize::testkit::{observations, office_moment_am2, office_sensor_positions, office_sigma};
use localize::{Complex64, Pose};
use nalgebra::Rotation3;
use nalgebra::{Vector3, Vector5};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let sensors = office_sensor_positions();
    let truth = Pose::from_angles(Vector3::new(2.2, 3.1, 1.3), 1.1, 0.7);
    let phases = [0.3, -1.0, 2.0, 0.1, -2.5, 1.7, 0.9, -0.4];
    let obs = observations(&sensors, &truth, office_moment_am2(), &phases, &[]);
    let problem = FitProblem {
        observations: &obs,
        moment_am2: office_moment_am2(),
        sigma_a_per_m: office_sigma(),
    };
    // A warm start: 2 cm and about 1° from the pose, as the previous point of
    // a trajectory sampled at walking speed would be.
    let start = retract(&truth, &Vector5::new(0.02, -0.01, 0.01, 0.015, -0.01));
    let options = SolverOptions::default();
    c.bench_function("pose_8_sensors_warm_start", |b| {
        b.iter(|| fit_pose(black_box(&problem), black_box(&start), &options))
    });

    let model = RoomModel {
        tx: TxModel::Loop { radius_m: 0.1 },
        coil: CoilModel::Loop { radius_m: 0.15 },
        conductors: vec![Conductor::from_conductivity(-0.05, Side::Below, 4.0, 125e3)],
        quadrature: Default::default(),
    };
    let geometry: Vec<_> = sensors
        .iter()
        .map(|p| SensorGeometry {
            position_m: *p,
            rotation: Rotation3::from_euler_angles(0.0, -0.17, 0.8),
            coil_offsets_m: [
                Vector3::new(-0.0094, 0.0033, -0.0098),
                Vector3::new(-0.0145, -0.0006, 0.0049),
                Vector3::new(-0.0030, 0.0127, -0.0026),
            ],
        })
        .collect();
    let room_obs: Vec<_> = geometry
        .iter()
        .zip(phases)
        .map(|(g, a)| {
            Observation::new(
                g.position_m,
                model.sensor_field(g, &truth, office_moment_am2()) * Complex64::from_polar(1.0, a),
            )
        })
        .collect();
    let room_problem = RoomFitProblem {
        base: FitProblem {
            observations: &room_obs,
            ..problem
        },
        model: &model,
        geometry: &geometry,
    };
    c.bench_function("pose_8_sensors_warm_start_room", |b| {
        b.iter(|| room_fit::fit_pose(black_box(&room_problem), black_box(&start), &options))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
