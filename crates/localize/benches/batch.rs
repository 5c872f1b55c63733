//! `rig localize`'s batch path per pose: a 2000-point walk past the office's
//! eight sensors (G = I, noise at the office's σ, a reference per point),
//! written as a capture file and localized from the file on two threads,
//! in one pass ([`CaptureFile::localize`]) and in three steps, each
//! waiting for the one before (read, fit, format; the steps `rig localize`
//! took before, now with the same line reader). Criterion's throughput is
//! poses per second.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use localize::batch::{CaptureFile, locate_capture, poses_csv, read_capture};
use localize::capture::{
    Capture, CaptureHeader, CaptureKind, CaptureRecord, HeaderSensor, Reference, SensorReading,
    SignalPath, write_capture,
};
use localize::localizer::{Localizer, StartMode};
use localize::testkit::{observations, office_moment_am2, office_sensor_positions, office_sigma};
use localize::{CMatrix3, CVector3, Complex64, Pose, Sensor, SensorAddress};
use nalgebra::{Rotation3, Vector3};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use std::hint::black_box;

const POINTS: u32 = 2000;

fn walk() -> (Capture, Localizer) {
    let positions = office_sensor_positions();
    let addresses: Vec<SensorAddress> = (1..=8).map(SensorAddress).collect();
    let header = CaptureHeader::new(
        CaptureKind::Trajectory,
        125e3,
        addresses
            .iter()
            .zip(&positions)
            .map(|(a, p)| HeaderSensor {
                address: *a,
                position_m: (*p).into(),
                rotation_deg: [0.0; 3],
            })
            .collect(),
    );
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2019);
    let n = Normal::new(0.0, office_sigma() / std::f64::consts::SQRT_2).unwrap();
    let records = (0..POINTS)
        .map(|k| {
            let f = f64::from(k) / f64::from(POINTS);
            let pose = Pose::from_angles(Vector3::new(1.5 + 3.0 * f, 2.0, 1.2), 1.0, 2.0 * f);
            let noise: Vec<CVector3> = (0..8)
                .map(|_| {
                    CVector3::from_fn(|_, _| Complex64::new(n.sample(&mut rng), n.sample(&mut rng)))
                })
                .collect();
            let obs = observations(&positions, &pose, office_moment_am2(), &[0.4; 8], &noise);
            let p = pose.position_m;
            CaptureRecord {
                k,
                reference: Some(Reference {
                    position_m: [p.x + 0.002, p.y - 0.001, p.z],
                    elevation_rad: pose.elevation_rad(),
                    azimuth_rad: pose.azimuth_rad(),
                    prisms_m: [[p.x, p.y, p.z]; 3],
                }),
                sensors: addresses
                    .iter()
                    .zip(&obs)
                    .map(|(a, o)| SensorReading {
                        address: *a,
                        v_rx: std::array::from_fn(|i| [o.field[i].re, o.field[i].im]),
                        path: [SignalPath::Amp; 3],
                        saturated: [false; 3],
                    })
                    .collect(),
                extra: Default::default(),
            }
        })
        .collect();
    let localizer = Localizer {
        sensors: addresses
            .iter()
            .zip(&positions)
            .map(|(a, p)| Sensor {
                address: *a,
                position_m: *p,
                rotation: Rotation3::identity(),
                g: CMatrix3::identity(),
                adc: None,
            })
            .collect(),
        moment_am2: office_moment_am2(),
        sigma_a_per_m: office_sigma(),
        options: Default::default(),
        search_box_m: (Vector3::zeros(), Vector3::new(7.0, 5.0, 3.0)),
        consistency_p: 1e-6,
        room: None,
    };
    (Capture { header, records }, localizer)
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
