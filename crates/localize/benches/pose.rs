//! One pose of eight sensors from a warm start (the recursive case), with
//! model.md's point dipole and with the room of office-real (loop TX, finite
//! and offset coils, a conducting floor).

use criterion::{Criterion, criterion_group, criterion_main};
use fixtures::testkit::{office_moment_am2, office_sensor_positions, warm_start};
use localize::Complex64;
use localize::room::{CoilModel, Conductor, RoomModel, SensorGeometry, Side, TxModel};
use localize::room_fit::{self, RoomFitProblem};
use localize::solver::{FitProblem, Observation, SolverOptions, fit_pose};
use nalgebra::{Rotation3, Vector3};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let case = warm_start();
    let (truth, phases, start) = (case.truth, case.phases, case.start);
    let problem = case.problem();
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
    let geometry: Vec<_> = office_sensor_positions()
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
