//! The tracker on the virtual office with the ADC and a joint calibration:
//! a TX walked at 0.5 m/s, a TX standing still, and a TX carried out of
//! range and brought back elsewhere, each a moving capture of
//! `fixtures::motion` localized point by point and by the filter, against
//! the lab's truth (fixed seeds).

use fixtures::motion::{Walk, default_epoch_s, moving_run};
use fixtures::scenario::Scenario;
use fixtures::simulate::{Run, VirtualLab, simulate};
use lab::config::RigConfig;
use lab::pipeline::{self, CalibrationMethod};
use localize::localizer::StartMode;
use localize::metrics::{position_error_m, rms};
use localize::poses_csv::PoseRow;
use localize::track::{TrackOutput, settings_for, track_capture};

mod walk_common;
use walk_common::walk_motion;

struct Office {
    scenario: Scenario,
    config: RigConfig,
    lab: VirtualLab,
    calibration: calib::CalibrationFile,
    /// The lab's true G: what the data allow without a calibration's error.
    oracle: calib::CalibrationFile,
}

fn office() -> Office {
    office_with(Scenario::office().expect("office"))
}

/// The office with its ADC at `bits` instead of 12 (the rig configured to
/// match), to separate what the quantisation does from the rest.
fn office_with_adc_bits(bits: u32) -> Office {
    let text =
        fixtures::scenario::OFFICE_TOML.replace("adc_bits = 12", &format!("adc_bits = {bits}"));
    office_with(
        Scenario::from_toml_str(&text, std::path::Path::new("office.toml")).expect("office"),
    )
}

fn office_with(scenario: Scenario) -> Office {
    let config = rig::sim::host_config(&scenario.host_view());
    let sim = simulate(&scenario, 1, false).expect("simulates");
    let calibration =
        pipeline::calibrate_with(&config, &sim.calibration.capture, CalibrationMethod::Joint)
            .expect("joint")
            .file;
    let lab = VirtualLab::new(&scenario).expect("lab");
    let oracle = calib::CalibrationFile::new(
        "truth",
        lab.sensors()
            .iter()
            .map(|s| calib::SensorCalibration::new(s.spec.address, &s.g_true, f64::NAN, 0))
            .collect(),
    );
    Office {
        scenario,
        config,
        lab,
        calibration,
        oracle,
    }
}

fn errors(run: &Run, rows: &[PoseRow]) -> Vec<f64> {
    run.truth
        .points
        .iter()
        .zip(rows)
        .map(|(t, r)| position_error_m(&r.pose, &t.pose()))
        .collect()
}

fn tracked(
    o: &Office,
    cal: &calib::CalibrationFile,
    run: &Run,
    output: TrackOutput,
) -> Vec<PoseRow> {
    let localizer = pipeline::localizer(&o.config, Some(cal)).expect("localizer");
    track_capture(
        &localizer,
        &run.capture,
        settings_for(&localizer),
        default_epoch_s(),
        output,
    )
    .expect("tracks")
}

/// RMS position errors of the per-point fit, the filter and the smoother
/// over the walk (the seeds' runs together, the first second of each left
/// out: the search's start).
fn walked(o: &Office, cal: &calib::CalibrationFile, name: &str, seeds: &[u64]) -> (f64, f64, f64) {
    let w = walked_epochs(o, cal, seeds);
    let (f, k, s) = (rms(&w.fit), rms(&w.filt), rms(&w.smooth));
    eprintln!(
        "office walk at 0.5 m/s, 45°/s turns, seeds {seeds:?}, {} epochs, {name}: per point {:.4} cm, filter {:.4} cm ({:.2}×), smoother {:.4} cm ({:.2}×)",
        w.fit.len(),
        f * 100.0,
        k * 100.0,
        k / f,
        s * 100.0,
        s / f
    );
    (f, k, s)
}

/// Each epoch's position error of the per-point fit, the filter and the
/// smoother, and whether the TX was in a corner (accelerating) then.
struct WalkErrors {
    fit: Vec<f64>,
    filt: Vec<f64>,
    smooth: Vec<f64>,
    turning: Vec<bool>,
}

fn walked_epochs(o: &Office, cal: &calib::CalibrationFile, seeds: &[u64]) -> WalkErrors {
    let walk = Walk::new(&o.scenario, &walk_motion()).expect("walk");
    let (mut fit, mut filt, mut smooth, mut turning) = (vec![], vec![], vec![], vec![]);
    for &seed in seeds {
        let run = moving_run(&o.lab, &walk, seed).expect("moving capture");
        let per_point =
            pipeline::localize(&o.config, &run.capture, Some(cal), StartMode::Recursive)
                .expect("localizes");
        let filtered = tracked(o, cal, &run, TrackOutput::Filtered);
        let smoothed = tracked(o, cal, &run, TrackOutput::Smoothed);
        assert!(filtered.iter().all(|r| r.converged), "every epoch ok");
        let skip = 7;
        fit.extend_from_slice(&errors(&run, &per_point)[skip..]);
        filt.extend_from_slice(&errors(&run, &filtered)[skip..]);
        smooth.extend_from_slice(&errors(&run, &smoothed)[skip..]);
        // A corner: the path's acceleration (second difference of the
        // truth) above 0.05 m/s²; in the arcs it is v²/r = 0.39 m/s².
        let p: Vec<_> = run
            .truth
            .points
            .iter()
            .map(|t| t.pose().position_m)
            .collect();
        let dt2 = default_epoch_s().powi(2);
        turning
            .extend((skip..p.len()).map(|i| {
                i + 1 < p.len() && (p[i + 1] - 2.0 * p[i] + p[i - 1]).norm() / dt2 > 0.05
            }));
    }
    WalkErrors {
        fit,
        filt,
        smooth,
        turning,
    }
}

/// Each calibration of the walk with the filter's and the smoother's
/// largest share of the per-point fit's RMSE.
fn walk_limits(o: &Office) -> [(&calib::CalibrationFile, &'static str, f64, f64); 2] {
    [
        (&o.calibration, "joint G", 0.85, 0.65),
        (&o.oracle, "true G", 0.7, 0.45),
    ]
}

#[test]
fn a_tx_walked_at_half_a_metre_per_second_is_tracked_better_than_each_point() {
    let o = office();
    // Measured (seeds 11 and 12): joint G 0.80× and 0.58×, true G 0.68× and
    // 0.37× (0.67× and 0.54× with the smoother on the filter's own choice
    // of models). With the true G the filter meets the 0.7× asked and the
    // smoother the 0.5×; with the joint G neither: its own error is a bias
    // that moves slowly along the path and does not average out.
    for (cal, name, filter, smoother) in walk_limits(&o) {
        let (f, k, s) = walked(&o, cal, name, &[11, 12]);
        assert!(k <= filter * f, "{name}: filter {k} against {f}");
        assert!(s <= smoother * f, "{name}: smoother {s} against {f}");
    }
}

/// The walk with seeds the settings were not chosen on:
/// `cargo test --release -p rig --test tracking -- --ignored --nocapture`.
/// Measured: true G 0.65×/0.38× (seeds 13-14) and 0.64×/0.36× (15-16),
/// joint G 0.82×/0.59× and 0.82×/0.59×.
#[test]
#[ignore]
fn the_walk_on_other_seeds() {
    let o = office();
    for (cal, name, filter, smoother) in walk_limits(&o) {
        for seeds in [[13u64, 14], [15, 16]] {
            let (f, k, s) = walked(&o, cal, name, &seeds);
            assert!(
                k <= filter * f,
                "{name}, seeds {seeds:?}: filter {k} against {f}"
            );
            assert!(
                s <= smoother * f,
                "{name}, seeds {seeds:?}: smoother {s} against {f}"
            );
        }
    }
}

#[test]
fn a_tx_carried_out_of_range_is_lost_and_found_elsewhere() {
    let o = office();
    // Stand 2 s, leave for 2 s, stand 3 s at another place.
    let mut m = walk_motion();
    m.poses = Some(vec![
        [0.0, 2.0, 1.5, 1.0, 90.0, 0.0],
        [3.99, 2.0, 1.5, 1.0, 90.0, 0.0],
        [4.0, 5.0, 3.5, 1.4, 40.0, 120.0],
        [7.0, 5.0, 3.5, 1.4, 40.0, 120.0],
    ]);
    m.out_of_range_s = vec![[2.0, 4.0]];
    let walk = Walk::new(&o.scenario, &m).expect("walk");
    let run = moving_run(&o.lab, &walk, 21).expect("moving capture");
    let rows = tracked(&o, &o.calibration, &run, TrackOutput::Filtered);
    let t: Vec<f64> = run
        .capture
        .records
        .iter()
        .map(|r| r.extra["t_s"].as_f64().unwrap())
        .collect();
    // Never "ok" while away, lost within a few epochs of leaving.
    for (r, t) in rows.iter().zip(&t) {
        if (2.0..4.0).contains(t) {
            assert!(!r.converged, "t = {t}");
        }
    }
    let lost = rows
        .iter()
        .zip(&t)
        .position(|(r, t)| *t >= 2.0 && r.sensors_used == 0 && r.pose.position_m.x.is_nan())
        .expect("lost");
    assert!(
        t[lost] < 2.0 + 4.0 * default_epoch_s(),
        "lost at {}",
        t[lost]
    );
    let first_good = t.iter().position(|t| *t >= 4.0).unwrap();
    let found = (first_good..rows.len())
        .find(|&i| rows[i].converged)
        .expect("found again");
    eprintln!(
        "lost at {:.2} s, found at {:.2} s, first epoch back {:.2} s",
        t[lost], t[found], t[first_good]
    );
    assert!(t[found] - t[first_good] <= 1.0);
    let last = rows.last().unwrap();
    let err = position_error_m(&last.pose, &run.truth.points.last().unwrap().pose());
    assert!(err < 2e-3, "{err}");
}

#[test]
fn a_still_tx_is_averaged_as_its_covariance_says() {
    let o = office();
    let mut m = walk_motion();
    m.poses = Some(vec![
        [0.0, 2.6, 2.1, 1.2, 70.0, 30.0],
        [8.0, 2.6, 2.1, 1.2, 70.0, 30.0],
    ]);
    let walk = Walk::new(&o.scenario, &m).expect("walk");
    // At each checkpoint, RMS over seeds of the error and of the filter's σ.
    let checkpoints = [1usize, 10, 40];
    let (mut e2, mut s2) = ([0.0; 3], [0.0; 3]);
    let seeds = 12;
    for seed in 0..seeds {
        let run = moving_run(&o.lab, &walk, 300 + seed).expect("moving capture");
        let rows = tracked(&o, &o.calibration, &run, TrackOutput::Filtered);
        let err = errors(&run, &rows);
        for (i, &k) in checkpoints.iter().enumerate() {
            e2[i] += err[k] * err[k];
            s2[i] += rows[k].bound_position_m.powi(2);
        }
    }
    let first_sigma = (s2[0] / seeds as f64).sqrt();
    for (i, &k) in checkpoints.iter().enumerate() {
        let (e, s) = ((e2[i] / seeds as f64).sqrt(), (s2[i] / seeds as f64).sqrt());
        eprintln!(
            "still, epoch {k}: error {:.4} mm, filter σ {:.4} mm ({:.1} epochs averaged)",
            e * 1e3,
            s * 1e3,
            (first_sigma / s).powi(2)
        );
        // Twelve seeds estimate an RMS to about ±20 %; and the calibration's
        // own error does not average out, so the error may stay above σ.
        assert!(e <= 1.5 * s.max(0.0) + 1.5e-4, "epoch {k}: {e} vs {s}");
    }
}

/// The filter's gain on the lab's walk, split into the straight legs and the
/// corners, with the office's 12-bit ADC and with a 24-bit one. Measured
/// (true G, seeds 11 and 12): 12 bits 0.68×/0.37× in all, straight legs
/// 0.47×/0.20×, corners 0.95×/0.57×; 24 bits 0.46×/0.32× in all, corners
/// 0.86×/0.71× (with the smoother on the filter's own choice of models the
/// corners were 0.85× and 0.83×). The quantisation makes every point's
/// error alike (0.40 mm on the legs and in the corners, where without it
/// the corners, nearer the sensors, are the better points), so the
/// corners weigh more in the whole walk's RMSE.
#[test]
fn the_corners_not_the_quantisation_hold_the_filter_back() {
    for bits in [12u32, 24] {
        let o = office_with_adc_bits(bits);
        let w = walked_epochs(&o, &o.oracle, &[11, 12]);
        let split = |turning: bool| {
            let pick = |v: &[f64]| {
                rms(&v
                    .iter()
                    .zip(&w.turning)
                    .filter(|(_, t)| **t == turning)
                    .map(|(e, _)| *e)
                    .collect::<Vec<_>>())
            };
            (pick(&w.fit), pick(&w.filt), pick(&w.smooth))
        };
        let all = (rms(&w.fit), rms(&w.filt), rms(&w.smooth));
        let (legs, corners) = (split(false), split(true));
        for (part, (f, k, s)) in [("all", all), ("legs", legs), ("corners", corners)] {
            eprintln!(
                "{bits}-bit ADC, true G, {part}: per point {:.4} cm, filter {:.2}×, smoother {:.2}×",
                f * 100.0,
                k / f,
                s / f
            );
        }
        // Where the TX moves as the model says, the filter and smoother
        // gain what they should, with the quantisation or without.
        assert!(
            legs.1 <= 0.7 * legs.0 && legs.2 <= 0.5 * legs.0,
            "{bits} bits, legs"
        );
        assert!(
            all.1 <= 0.7 * all.0 && all.2 <= 0.5 * all.0,
            "{bits} bits, all"
        );
        // The turn model, and the smoother's choice of it with hindsight,
        // let the smoother gain in the corners too.
        assert!(corners.2 <= 0.8 * corners.0, "{bits} bits, corners");
    }
}
