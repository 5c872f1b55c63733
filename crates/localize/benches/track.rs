//! One filter update from eight sensors, the step the tracker takes every
//! epoch (the walk's prior: 1 mm and 0.1° from the pose, rates known),
//! under the constant-velocity model (the acceleration held at zero) and
//! under the turn model (the acceleration correlated with the pose, which
//! the update carries along); and the fixed-interval smoother over a walk
//! with a corner, which chooses the models again with hindsight.

use criterion::{Criterion, criterion_group, criterion_main};
use fixtures::testkit::{office_moment_am2, office_sensor_positions, office_sigma};
use localize::Pose;
use localize::testkit::observations;
use localize::track::{ProcessNoise, TimedObservation, TrackState, Tracker, TrackerSettings};
use localize::{CVector3, Complex64};
use nalgebra::{Matrix5, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use std::hint::black_box;

/// Epochs of the smoother's walk: 2 s straight at 0.5 m/s, a quarter turn
/// at 45°/s (2 s), 2 s straight, 0.16 s apart.
const WALK_EPOCHS: usize = 38;

/// The walk's position at `t`.
fn walk_position(t: f64) -> Vector3<f64> {
    let (v, w) = (0.5, 45f64.to_radians());
    let r = v / w;
    let start = Vector3::new(1.5, 1.5, 1.2);
    if t < 2.0 {
        return start + Vector3::x() * v * t;
    }
    let centre = start + Vector3::new(1.0, r, 0.0);
    if t < 4.0 {
        let a = w * (t - 2.0);
        return centre + Vector3::new(a.sin(), -a.cos(), 0.0) * r;
    }
    centre + Vector3::new(r, 0.0, 0.0) + Vector3::y() * v * (t - 4.0)
}

/// A tracker that has taken the walk with noisy sensors and kept its
/// history.
fn walked(beam: usize) -> Tracker {
    let sensors = office_sensor_positions();
    let mut settings = TrackerSettings::new(
        office_moment_am2(),
        office_sigma(),
        (Vector3::zeros(), Vector3::new(7.0, 5.0, 3.0)),
        sensors.len(),
    );
    settings.keep_history = true;
    settings.smoother_beam = beam;
    let mut tracker = Tracker::new(settings);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let s = office_sigma() / 2f64.sqrt();
    for k in 0..WALK_EPOCHS {
        let t = 0.16 * k as f64;
        let pose = Pose::from_angles(walk_position(t), 1.1, 0.7);
        let noise: Vec<CVector3> = sensors
            .iter()
            .map(|_| {
                CVector3::from_fn(|_, _| {
                    Complex64::new(
                        rng.sample::<f64, _>(StandardNormal) * s,
                        rng.sample::<f64, _>(StandardNormal) * s,
                    )
                })
            })
            .collect();
        let phases: Vec<f64> = sensors
            .iter()
            .map(|_| rng.random_range(-3.0..3.0))
            .collect();
        let m: Vec<_> = observations(&sensors, &pose, office_moment_am2(), &phases, &noise)
            .into_iter()
            .map(|observation| TimedObservation {
                t_s: t,
                observation,
            })
            .collect();
        tracker.epoch(t, &m);
    }
    tracker
}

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

/// The smoother over the walk's 38 epochs, with the default beam and with
/// a beam of one (the filter's own choice of models); per epoch, divide by
/// 38.
fn bench_smoother(c: &mut Criterion) {
    for (name, beam) in [
        ("smooth_38_epochs_beam_16", 16),
        ("smooth_38_epochs_beam_1", 1),
    ] {
        let tracker = walked(beam);
        assert!(tracker.smoothed().iter().all(Option::is_some));
        c.bench_function(name, |b| b.iter(|| black_box(&tracker).smoothed()));
    }
}

criterion_group!(benches, bench, bench_smoother);
criterion_main!(benches);
