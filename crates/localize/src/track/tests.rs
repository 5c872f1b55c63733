//! The filter, smoother and tracker at the phasor level (model.md's field
//! noise σ, the office's eight sensors, fixed seeds), against the truth and
//! the Cramér-Rao bound.

use super::*;
use crate::bound::pose_bound;
use crate::metrics::{angle_error_rad, position_error_m, rms};
use crate::solver::{FitProblem, Observation, SolverOptions, fit_pose};
use crate::testkit::{office_moment_am2, office_sensor_positions, office_sigma};
use crate::{CVector3, Complex64, Pose};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// The epoch interval the radio allows for eight nodes (docs/tracking.md).
const EPOCH_S: f64 = 0.15;

fn settings() -> TrackerSettings {
    let mut s = TrackerSettings::new(
        office_moment_am2(),
        office_sigma(),
        (Vector3::zeros(), Vector3::new(7.0, 5.0, 3.0)),
        8,
    );
    s.keep_history = true;
    s
}

/// One sensor's field estimate at `pose` with noise σ and a random phase;
/// `moment` 0 is a TX out of range (noise only).
fn observe(sensor: &Vector3<f64>, pose: &Pose, moment: f64, rng: &mut ChaCha8Rng) -> Observation {
    let s = office_sigma() / 2f64.sqrt();
    let h = crate::dipole::field(sensor, pose, moment).map(|x| Complex64::new(x, 0.0));
    let w = CVector3::from_fn(|_, _| {
        Complex64::new(
            rng.sample::<f64, _>(StandardNormal) * s,
            rng.sample::<f64, _>(StandardNormal) * s,
        )
    });
    let alpha: f64 = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
    Observation::new(*sensor, (h + w) * Complex64::from_polar(1.0, alpha))
}

/// An epoch at `t`: every sensor acquires at `t` plus up to `jitter_s`
/// (a node triggered again), at the pose `truth` gives for its own time.
fn epoch(
    t: f64,
    jitter_s: f64,
    truth: &dyn Fn(f64) -> (Pose, f64),
    rng: &mut ChaCha8Rng,
) -> Vec<TimedObservation> {
    office_sensor_positions()
        .iter()
        .map(|s| {
            let ts = t + jitter_s * rng.random::<f64>();
            let (pose, moment) = truth(ts);
            TimedObservation {
                t_s: ts,
                observation: observe(s, &pose, moment, rng),
            }
        })
        .collect()
}

fn mean_time(m: &[TimedObservation]) -> f64 {
    m.iter().map(|o| o.t_s).sum::<f64>() / m.len() as f64
}

/// A walk at 0.5 m/s: along x, a quarter circle of 1 m radius (turn rate
/// 0.5 rad/s, 29°/s), then along y; the normal turns at 10°/s.
fn walk(t: f64) -> (Pose, f64) {
    let v = 0.5;
    let start = Vector3::new(1.5, 1.2, 1.2);
    let (straight, radius) = (2.0, 1.0);
    let arc = std::f64::consts::FRAC_PI_2 * radius;
    let s = v * t;
    let p = if s < straight {
        start + Vector3::new(s, 0.0, 0.0)
    } else if s < straight + arc {
        let phi = (s - straight) / radius;
        start
            + Vector3::new(
                straight + radius * phi.sin(),
                radius * (1.0 - phi.cos()),
                0.0,
            )
    } else {
        start + Vector3::new(straight + radius, radius + s - straight - arc, 0.0)
    };
    // As the scenario's slerp between waypoints: a great circle at a
    // constant rate, about an axis orthogonal to the normal.
    let axis = nalgebra::Unit::new_normalize(Vector3::new(1.0, 1.0, 0.5));
    let n0 = Vector3::new(1.0, -1.0, 0.0).normalize();
    let turn = nalgebra::Rotation3::from_axis_angle(&axis, 10f64.to_radians() * t);
    (Pose::new(p, turn * n0), office_moment_am2())
}

/// Per-epoch fits from the previous estimate, the tracker's filtered and
/// smoothed estimates, all against the truth at each epoch's time.
struct Run {
    fit_position_m: Vec<f64>,
    filtered_position_m: Vec<f64>,
    smoothed_position_m: Vec<f64>,
    fit_angle_rad: Vec<f64>,
    filtered_angle_rad: Vec<f64>,
    epochs: Vec<TrackEpoch>,
    tracker: Tracker,
}

fn run(
    truth: &dyn Fn(f64) -> (Pose, f64),
    epochs: usize,
    jitter_s: f64,
    seed: u64,
    settings: TrackerSettings,
) -> Run {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut tracker = Tracker::new(settings);
    let mut out = Run {
        fit_position_m: vec![],
        filtered_position_m: vec![],
        smoothed_position_m: vec![],
        fit_angle_rad: vec![],
        filtered_angle_rad: vec![],
        epochs: vec![],
        tracker: tracker.clone(),
    };
    let mut last_fit: Option<Pose> = None;
    let mut times = Vec::new();
    for k in 0..epochs {
        let m = epoch(k as f64 * EPOCH_S, jitter_s, truth, &mut rng);
        let t = mean_time(&m);
        times.push(t);
        let e = tracker.epoch(t, &m);
        let (true_pose, _) = truth(t);
        if let Some(st) = &e.state {
            out.filtered_position_m
                .push(position_error_m(&st.pose, &true_pose));
            out.filtered_angle_rad
                .push(angle_error_rad(&st.pose, &true_pose));
            let obs: Vec<_> = m.iter().map(|o| o.observation).collect();
            let problem = FitProblem {
                observations: &obs,
                moment_am2: office_moment_am2(),
                sigma_a_per_m: office_sigma(),
            };
            let start = last_fit.unwrap_or(st.pose);
            let fit = fit_pose(&problem, &start, &SolverOptions::default());
            last_fit = Some(fit.pose);
            out.fit_position_m
                .push(position_error_m(&fit.pose, &true_pose));
            out.fit_angle_rad
                .push(angle_error_rad(&fit.pose, &true_pose));
        }
        out.epochs.push(e);
    }
    for (s, t) in tracker.smoothed().iter().zip(&times) {
        if let Some(s) = s {
            out.smoothed_position_m
                .push(position_error_m(&s.pose, &truth(*t).0));
        }
    }
    out.tracker = tracker;
    out
}

/// Filtered and smoothed RMS position errors over the walk, with the
/// per-epoch fit's (three seeds, the first five epochs left out: they hold
/// what the search found).
fn walked(jitter_s: f64) -> (f64, f64, f64) {
    let (mut fit, mut filt, mut smooth, mut fit_a, mut filt_a) =
        (vec![], vec![], vec![], vec![], vec![]);
    for seed in 0..3 {
        let r = run(&walk, 67, jitter_s, seed, settings());
        assert!(
            r.epochs.iter().all(|e| e.status == TrackStatus::Ok),
            "seed {seed}: {:?}",
            r.epochs.iter().map(|e| e.status).collect::<Vec<_>>()
        );
        assert!(r.epochs[0].acquired, "the first epoch starts the track");
        fit.extend_from_slice(&r.fit_position_m[5..]);
        filt.extend_from_slice(&r.filtered_position_m[5..]);
        smooth.extend_from_slice(&r.smoothed_position_m[5..]);
        fit_a.extend_from_slice(&r.fit_angle_rad[5..]);
        filt_a.extend_from_slice(&r.filtered_angle_rad[5..]);
    }
    let (f, k, s) = (rms(&fit), rms(&filt), rms(&smooth));
    eprintln!(
        "walk at 0.5 m/s, nodes up to {:.0} ms apart: per-epoch fit {:.3} mm, filter {:.3} mm ({:.2}×), smoother {:.3} mm ({:.2}×); angle fit {:.4}°, filter {:.4}°",
        jitter_s * 1e3,
        f * 1e3,
        k * 1e3,
        k / f,
        s * 1e3,
        s / f,
        rms(&fit_a).to_degrees(),
        rms(&filt_a).to_degrees()
    );
    (f, k, s)
}

#[test]
fn a_walked_tx_is_tracked_better_than_each_epoch_alone() {
    // 10 s of walking (66 epochs): the nodes of a broadcast trigger acquire
    // together; nodes triggered again acquire up to 20 ms later, which a
    // fit of one pose per epoch cannot follow and the filter can.
    // With every node at one time, a third of this walk is a 1 m-radius
    // turn (0.25 m/s²) that a constant-velocity model follows only with
    // its process noise raised, and there the filter is the fit: measured
    // 0.83× and 0.70× overall. With nodes apart in time the fit breaks down
    // and the filter does not: 0.13× and 0.10×.
    let (f, k, s) = walked(0.0);
    assert!(k <= 0.9 * f, "filter {k} vs fit {f}");
    assert!(s <= 0.8 * f, "smoother {s} vs fit {f}");
    let (f, k, s) = walked(0.02);
    assert!(k <= 0.7 * f, "filter {k} vs fit {f}");
    assert!(s <= 0.5 * f, "smoother {s} vs fit {f}");
}

#[test]
fn a_still_tx_is_averaged_as_its_covariance_says() {
    // The filter averages more epochs the longer the TX stands still; the
    // number it averages, n = (bound / filter σ)², must show in the error:
    // RMS error within 1.5× of bound/sqrt(n).
    let pose = Pose::from_angles(Vector3::new(2.2, 3.1, 1.3), 1.1, 0.7);
    let still = move |_t: f64| (pose, office_moment_am2());
    let bound = pose_bound(
        &office_sensor_positions(),
        &pose,
        office_moment_am2(),
        office_sigma(),
    )
    .unwrap();
    let checkpoints = [1usize, 5, 20, 60];
    let mut err2 = [0.0; 4];
    let mut sigma2 = [0.0; 4];
    let seeds = 60;
    for seed in 0..seeds {
        let r = run(&still, 61, 0.0, 100 + seed, settings());
        for (i, &k) in checkpoints.iter().enumerate() {
            err2[i] += r.filtered_position_m[k].powi(2);
            sigma2[i] += r.epochs[k].state.unwrap().position_sigma_m().powi(2);
        }
    }
    let mut last_n = 0.0;
    for (i, &k) in checkpoints.iter().enumerate() {
        let rms_err = (err2[i] / seeds as f64).sqrt();
        let sigma = (sigma2[i] / seeds as f64).sqrt();
        let n = (bound.position_m / sigma).powi(2);
        let expected = bound.position_m / n.sqrt();
        eprintln!(
            "still, epoch {k}: error {:.4} mm, bound/sqrt(n) {:.4} mm with n = {n:.1} epochs averaged",
            rms_err * 1e3,
            expected * 1e3
        );
        assert!(
            rms_err <= 1.5 * expected && rms_err >= expected / 1.5,
            "epoch {k}: {rms_err} vs {expected}"
        );
        assert!(
            n >= 0.95 * last_n,
            "the filter averages no fewer epochs over time"
        );
        last_n = n;
    }
    assert!(last_n > 4.0, "{last_n}");
}

#[test]
fn a_tx_out_of_range_is_lost_and_found_again_elsewhere() {
    // Walk 3 s, out of range for 2 s, then still at another place.
    let elsewhere = Pose::from_angles(Vector3::new(5.5, 3.8, 0.9), 2.0, -1.0);
    let truth = move |t: f64| {
        if t < 3.0 {
            walk(t)
        } else if t < 5.0 {
            (walk(t).0, 0.0)
        } else {
            (elsewhere, office_moment_am2())
        }
    };
    for seed in 0..3 {
        let r = run(&truth, 60, 0.0, 200 + seed, settings());
        let lost = r
            .epochs
            .iter()
            .position(|e| e.status == TrackStatus::Lost)
            .unwrap_or_else(|| {
                panic!(
                    "the track is never lost: {:?}",
                    r.epochs
                        .iter()
                        .map(|e| (e.status, e.chi2_p, e.state.map(|s| s.position_sigma_m())))
                        .collect::<Vec<_>>()
                )
            });
        assert!(r.epochs[lost].t_s >= 3.0 && r.epochs[lost].t_s < 3.0 + 4.0 * EPOCH_S);
        // Never "ok" while the TX is away.
        assert!(
            r.epochs
                .iter()
                .filter(|e| (3.0..5.0).contains(&e.t_s))
                .all(|e| e.status != TrackStatus::Ok)
        );
        let first_good = r.epochs.iter().position(|e| e.t_s >= 5.0).unwrap();
        let found = r.tracker.reacquisitions();
        assert_eq!(found.len(), 1, "{found:?}");
        assert!(
            found[0].found_at_s - r.epochs[first_good].t_s <= 1.0,
            "{found:?}"
        );
        let after = r.epochs.last().unwrap();
        assert_eq!(after.status, TrackStatus::Ok);
        let err = position_error_m(&after.state.unwrap().pose, &elsewhere);
        assert!(err < 1e-3, "{err}");
        eprintln!(
            "lost at {:.2} s, found at {:.2} s ({} searches), first good epoch {:.2} s",
            found[0].lost_at_s, found[0].found_at_s, found[0].searches, r.epochs[first_good].t_s
        );
    }
}

#[test]
fn missing_sensors_make_a_partial_epoch_with_a_wider_covariance() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut tracker = Tracker::new(settings());
    let mut sigmas = Vec::new();
    for k in 0..20 {
        let mut m = epoch(k as f64 * EPOCH_S, 0.0, &walk, &mut rng);
        if k % 2 == 1 {
            m.truncate(3);
        }
        let e = tracker.epoch(mean_time(&m), &m);
        let expected = if k % 2 == 1 {
            TrackStatus::Partial
        } else {
            TrackStatus::Ok
        };
        assert_eq!(e.status, expected, "epoch {k}");
        sigmas.push(e.state.unwrap().position_sigma_m());
    }
    // A partial epoch knows less than the full ones around it.
    for k in (11..19).step_by(2) {
        assert!(sigmas[k] > sigmas[k + 1], "{sigmas:?}");
    }
}

#[test]
fn the_smoother_of_one_step_is_the_filter() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut tracker = Tracker::new(settings());
    let m = epoch(0.0, 0.0, &walk, &mut rng);
    let e = tracker.epoch(0.0, &m);
    assert_eq!(tracker.smoothed(), vec![e.state]);
}
