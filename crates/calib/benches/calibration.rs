//! The paper's calibration (eq. 36) of 8 sensors × 40 points, each sensor
//! started from a G that is tens of per cent off, as the nominal one is.

use calib::joint::synthetic::noise_free_points;
use calib::paper::{CalibrationPoint, PaperOptions, calibrate_sensor};
use criterion::{Criterion, criterion_group, criterion_main};
use fixtures::testkit::{office_moment_am2, office_sensor_positions, office_sigma};
use localize::{CMatrix3, Complex64};
use std::hint::black_box;

fn problem() -> Vec<(Vec<CalibrationPoint>, CMatrix3)> {
    office_sensor_positions()
        .iter()
        .enumerate()
        .map(|(s, pos)| {
            let g_true = CMatrix3::from_fn(|r, c| {
                let base = if r == c { 1.0 } else { 0.0 };
                let t = (s * 9 + r * 3 + c) as f64;
                Complex64::new(base + 0.3 * t.sin(), 0.4 * (1.3 * t).cos())
            }) * Complex64::new(5e-3, 0.0);
            let points = noise_free_points(pos, &g_true, 40, office_moment_am2());
            (points, CMatrix3::identity() * Complex64::new(5e-3, 0.0))
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let sensors = problem();
    let options = PaperOptions::default();
    c.bench_function("paper_calibration_8_sensors_40_points", |b| {
        b.iter(|| {
            for (points, start) in &sensors {
                black_box(calibrate_sensor(
                    black_box(points),
                    start,
                    office_sigma(),
                    &options,
                ));
            }
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
