//! One filter update from eight sensors, the step the tracker takes every
//! epoch (the walk's prior: 1 mm and 0.1° from the pose, rates known),
//! under the constant-velocity model (the acceleration held at zero) and
//! under the turn model (the acceleration correlated with the pose, which
//! the update carries along).

use criterion::{Criterion, criterion_group, criterion_main};
use localize::Pose;
use localize::testkit::{observations, office_moment_am2, office_sensor_positions, office_sigma};
use localize::track::{ProcessNoise, TimedObservation, TrackState};
use nalgebra::{Matrix5, Vector3};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let sensors = office_sensor_positions();
    let truth = Pose::from_angles(Vector3::new(2.2, 3.1, 1.3), 1.1, 0.7);
    let phases = [0.3, -1.0, 2.0, 0.1, -2.5, 1.7, 0.9, -0.4];
    let obs = observations(&sensors, &truth, office_moment_am2(), &phases, &[]);
    let timed: Vec<_> = obs
        .iter()
        .enumerate()
        .map(|(i, o)| TimedObservation {
            t_s: 1e-3 * i as f64,
            observation: *o,
        })
        .collect();
    let start = Pose::new(
        truth.position_m + Vector3::new(1e-3, -5e-4, 5e-4),
        truth.normal.into_inner() + Vector3::new(1e-3, 0.0, -1e-3),
    );
    let prior = TrackState::new(0.0, start, &(Matrix5::identity() * 1e-6), 0.05, 0.1);
    c.bench_function("filter_update_8_sensors", |b| {
        b.iter(|| black_box(&prior).update(black_box(&timed), office_moment_am2(), office_sigma()))
    });
    let turn = ProcessNoise {
        turn_jerk_m2_per_s5: Some(1.0),
        ..ProcessNoise::QUIET
    };
    let turning = TrackState::new(-0.16, start, &(Matrix5::identity() * 1e-6), 0.05, 0.1)
        .predict(0.0, &turn)
        .0;
    // The same prediction under the constant-velocity model, to tell the
    // prediction's wider prior from the turn model's own cost.
    let predicted = TrackState::new(-0.16, start, &(Matrix5::identity() * 1e-6), 0.05, 0.1)
        .predict(0.0, &ProcessNoise::QUIET)
        .0;
    c.bench_function("filter_update_8_sensors_predicted", |b| {
        b.iter(|| {
            black_box(&predicted).update(black_box(&timed), office_moment_am2(), office_sigma())
        })
    });
    c.bench_function("filter_update_8_sensors_turning", |b| {
        b.iter(|| {
            black_box(&turning).update(black_box(&timed), office_moment_am2(), office_sigma())
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
