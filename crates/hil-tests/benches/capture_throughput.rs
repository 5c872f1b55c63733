//! Capture throughput (points per second) through the pseudo-terminals: the
//! whole per-point path (positioner move, TX checks, status, trigger and
//! read of all eight nodes, three prisms) of the office.
//!
//! At full speed (the lab answers at once) it measures the rig's own cost.
//! At lab speed 10 (every modelled device time divided by ten) it measures
//! what measuring the prisms while the nodes acquire saves along the
//! trajectory, against measuring them in turn.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use fixtures::faults::Faults;
use fixtures::serve::ServeOptions;
use localize::capture::CaptureKind;

const POINTS: u32 = 10;

fn throughput(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let scenario = hil_tests::office();
    let lab = hil_tests::lab(&scenario, dir.path(), Faults::none());
    let mut group = c.benchmark_group("capture");
    group.sample_size(10);
    group.throughput(Throughput::Elements(u64::from(POINTS)));
    let mut n = 0u32;
    group.bench_function("calibration points through the ptys", |b| {
        b.iter(|| {
            n += 1;
            let out = dir.path().join(format!("c{n}.jsonl"));
            hil_tests::capture(
                &lab.config,
                &hil_tests::request(CaptureKind::Calibration, out, Some(POINTS)),
            )
            .unwrap()
        })
    });
    group.finish();
    lab.server.stop().unwrap();
}

fn early_prisms(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let scenario = hil_tests::office();
    let mut options = ServeOptions::new(scenario.seed());
    options.speed = 10.0;
    let lab = rig::serve::start(&scenario, dir.path(), options).expect("the virtual lab starts");
    let mut group = c.benchmark_group("capture at lab speed 10");
    group.sample_size(10);
    // A point takes seconds here (the telescope's motion dominates).
    const STEPS: u32 = 4;
    group.throughput(Throughput::Elements(u64::from(STEPS)));
    let mut n = 0u32;
    for early in [true, false] {
        let mut config = lab.config.clone();
        config
            .capture
            .get_or_insert_with(Default::default)
            .early_prisms = early;
        let name = if early {
            "trajectory, prisms while the nodes acquire"
        } else {
            "trajectory, prisms after the nodes"
        };
        group.bench_function(name, |b| {
            b.iter(|| {
                n += 1;
                let out = dir.path().join(format!("t{n}.jsonl"));
                hil_tests::capture(
                    &config,
                    &hil_tests::request(CaptureKind::Trajectory, out, Some(STEPS)),
                )
                .unwrap()
            })
        });
    }
    group.finish();
    lab.server.stop().unwrap();
}

criterion_group!(benches, throughput, early_prisms);
criterion_main!(benches);
