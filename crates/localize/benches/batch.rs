//! `rig localize`'s batch path per pose: a 2000-point walk past the office's
//! eight sensors (G = I, noise at the office's σ, a reference per point),
//! written as a capture file and localized from the file on two threads,
//! in one pass ([`CaptureFile::localize`]) and in three steps, each
//! waiting for the one before (read, fit, format; the steps `rig localize`
//! took before, now with the same line reader). Criterion's throughput is
//! poses per second.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use fixtures::testkit::{office_moment_am2, office_sensor_positions, office_sigma};
use localize::batch::{CaptureFile, locate_capture, poses_csv, read_capture};
use localize::capture::{Capture, Reference, write_capture};
use localize::localizer::{Localizer, StartMode};
use localize::testkit::office_walk;
use localize::{CVector3, Complex64};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use std::hint::black_box;

const POINTS: u32 = 2000;

fn walk() -> (Capture, Localizer) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2019);
    let n = Normal::new(0.0, office_sigma() / std::f64::consts::SQRT_2).unwrap();
    let positions = office_sensor_positions();
    office_walk(
        &positions,
        office_moment_am2(),
        office_sigma(),
        POINTS,
        |pose| {
            let noise: Vec<CVector3> = (0..8)
                .map(|_| {
                    CVector3::from_fn(|_, _| Complex64::new(n.sample(&mut rng), n.sample(&mut rng)))
                })
                .collect();
            let p = pose.position_m;
            let reference = Reference {
                position_m: [p.x + 0.002, p.y - 0.001, p.z],
                elevation_rad: pose.elevation_rad(),
                azimuth_rad: pose.azimuth_rad(),
                prisms_m: [[p.x, p.y, p.z]; 3],
            };
            (noise, Some(reference))
        },
    )
}

fn bench(c: &mut Criterion) {
    let (capture, localizer) = walk();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("walk.jsonl");
    write_capture(&path, &capture).unwrap();
    let mut g = c.benchmark_group("batch_localize_2000_points_2_threads");
    g.sample_size(10);
    g.throughput(Throughput::Elements(u64::from(POINTS)));
    g.bench_function("one_pass", |b| {
        b.iter(|| {
            let file = CaptureFile::open(black_box(&path)).unwrap();
            file.localize(&localizer, StartMode::Recursive, 2)
                .unwrap()
                .csv
                .len()
        })
    });
    g.bench_function("read_fit_format", |b| {
        b.iter(|| {
            let (c, _) = read_capture(black_box(&path), 2).unwrap();
            let rows = locate_capture(&localizer, &c, StartMode::Recursive, 2).unwrap();
            poses_csv(&rows, 2).len()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
