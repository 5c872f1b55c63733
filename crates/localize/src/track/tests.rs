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

/// The epoch interval the radio allows for eight nodes (docs/live.md).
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

/// The office scenario's trajectory walked as the virtual lab walks it
/// (`fixtures::motion`): its waypoints at `speed` m/s, each corner rounded
/// by an arc turned at `turn_deg_s`, the normal slerped between the
/// waypoints' normals by path length (held at a corner's arc midpoint).
#[derive(Clone)]
struct OfficeWalk {
    /// (path length at its start, start point, end point or arc centre and axis).
    pieces: Vec<(f64, Vector3<f64>, Piece)>,
    stations: Vec<(f64, Vector3<f64>)>,
    speed: f64,
}

#[derive(Clone, Copy)]
enum Piece {
    Line(Vector3<f64>),
    Arc(Vector3<f64>, nalgebra::Unit<Vector3<f64>>),
}

impl OfficeWalk {
    fn new(speed: f64, turn_deg_s: f64) -> Self {
        let wp: Vec<Pose> = [
            [1.5, 1.2, 1.0, 90.0, 0.0],
            [5.5, 1.2, 1.2, 60.0, 45.0],
            [5.5, 3.8, 1.4, 30.0, 120.0],
            [1.5, 3.8, 1.2, 60.0, -150.0],
            [1.5, 1.8, 1.0, 90.0, -60.0],
        ]
        .iter()
        .map(|w| {
            Pose::from_angles(
                Vector3::new(w[0], w[1], w[2]),
                w[3].to_radians(),
                w[4].to_radians(),
            )
        })
        .collect();
        let radius = speed / turn_deg_s.to_radians();
        let mut walk = Self {
            pieces: vec![],
            stations: vec![(0.0, wp[0].normal.into_inner())],
            speed,
        };
        let (mut cursor, mut s) = (wp[0].position_m, 0.0);
        for i in 1..wp.len() {
            let p = wp[i].position_m;
            let d_in = (p - wp[i - 1].position_m).normalize();
            let n = wp[i].normal.into_inner();
            if i + 1 == wp.len() {
                walk.pieces.push((s, cursor, Piece::Line(p)));
                s += (p - cursor).norm();
                walk.stations.push((s, n));
                break;
            }
            let d_out = (wp[i + 1].position_m - p).normalize();
            let turn = d_in.dot(&d_out).clamp(-1.0, 1.0).acos();
            let axis = nalgebra::Unit::new_normalize(d_in.cross(&d_out));
            let cut = radius * (turn / 2.0).tan();
            let end = p - d_in * cut;
            walk.pieces.push((s, cursor, Piece::Line(end)));
            s += (end - cursor).norm();
            let centre = end + axis.cross(&d_in).normalize() * radius;
            walk.pieces.push((s, end, Piece::Arc(centre, axis)));
            walk.stations.push((s + radius * turn / 2.0, n));
            s += radius * turn;
            cursor = p + d_out * cut;
        }
        walk
    }

    fn duration_s(&self) -> f64 {
        self.stations.last().unwrap().0 / self.speed
    }

    fn pose(&self, t: f64) -> Pose {
        let s = (self.speed * t).clamp(0.0, self.stations.last().unwrap().0);
        let &(s0, a, piece) = self.pieces.iter().rev().find(|p| p.0 <= s).unwrap();
        let l = s - s0;
        let p = match piece {
            Piece::Line(b) => a + (b - a).normalize() * l,
            Piece::Arc(c, axis) => {
                let r = (a - c).norm();
                c + nalgebra::Rotation3::from_axis_angle(&axis, l / r) * (a - c)
            }
        };
        let i = self
            .stations
            .windows(2)
            .position(|w| s <= w[1].0)
            .unwrap_or(self.stations.len() - 2);
        let ((sa, na), (sb, nb)) = (self.stations[i], self.stations[i + 1]);
        let f = (s - sa) / (sb - sa);
        let theta = na.dot(&nb).clamp(-1.0, 1.0).acos();
        let n = if theta < 1e-12 {
            na
        } else {
            (na * ((1.0 - f) * theta).sin() + nb * (f * theta).sin()) / theta.sin()
        };
        Pose::new(p, n)
    }
}

#[test]
fn the_office_walk_has_the_labs_shape() {
    let w = OfficeWalk::new(0.5, 45.0);
    // Continuous, at the walking speed everywhere.
    let dt = 1e-3;
    let mut t = 0.0;
    while t + dt < w.duration_s() {
        let d = (w.pose(t + dt).position_m - w.pose(t).position_m).norm();
        assert!((d / dt - 0.5).abs() < 1e-3, "{t}: {}", d / dt);
        t += dt;
    }
    let end = w.pose(w.duration_s()).position_m;
    assert!((end - Vector3::new(1.5, 1.8, 1.0)).norm() < 1e-9, "{end}");
}

/// Per-epoch fits from the previous estimate, the tracker's filtered and
/// smoothed estimates, all against the truth at each epoch's time.
struct Run {
    fit_position_m: Vec<f64>,
    filtered_position_m: Vec<f64>,
    smoothed_position_m: Vec<f64>,
    fit_angle_rad: Vec<f64>,
    filtered_angle_rad: Vec<f64>,
    /// The filtered position error against its own covariance (χ², 3 DoF).
    filtered_chi2: Vec<f64>,
    /// The smoothed one against the smoother's covariance.
    smoothed_chi2: Vec<f64>,
    epochs: Vec<TrackEpoch>,
    tracker: Tracker,
}

/// The position error of `st` against its own covariance: χ² with 3 DoF.
fn position_chi2(st: &TrackState, truth: &Pose) -> f64 {
    let e = st.pose.position_m - truth.position_m;
    let c = st.covariance.fixed_view::<3, 3>(0, 0).into_owned();
    c.cholesky().map_or(f64::INFINITY, |c| e.dot(&c.solve(&e)))
}

fn run_at(
    epoch_s: f64,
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
        filtered_chi2: vec![],
        smoothed_chi2: vec![],
        epochs: vec![],
        tracker: tracker.clone(),
    };
    let mut last_fit: Option<Pose> = None;
    let mut times = Vec::new();
    for k in 0..epochs {
        let m = epoch(k as f64 * epoch_s, jitter_s, truth, &mut rng);
        let t = mean_time(&m);
        times.push(t);
        let e = tracker.epoch(t, &m);
        let (true_pose, _) = truth(t);
        if let Some(st) = &e.state {
            out.filtered_position_m
                .push(position_error_m(&st.pose, &true_pose));
            out.filtered_angle_rad
                .push(angle_error_rad(&st.pose, &true_pose));
            out.filtered_chi2.push(position_chi2(st, &true_pose));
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
            let true_pose = truth(*t).0;
            out.smoothed_position_m
                .push(position_error_m(&s.pose, &true_pose));
            out.smoothed_chi2.push(position_chi2(s, &true_pose));
        }
    }
    out.tracker = tracker;
    out
}

/// Filtered and smoothed RMS position errors over the walk, with the
/// per-epoch fit's (three seeds, the first five epochs left out: they hold
/// what the search found).
fn walked(jitter_s: f64) -> (f64, f64, f64) {
    walked_along("walk", EPOCH_S, &walk, 67, jitter_s, 0..3, settings())
}

fn walked_along(
    name: &str,
    epoch_s: f64,
    truth: &dyn Fn(f64) -> (Pose, f64),
    epochs: usize,
    jitter_s: f64,
    seeds: std::ops::Range<u64>,
    settings: TrackerSettings,
) -> (f64, f64, f64) {
    let (mut fit, mut filt, mut smooth, mut fit_a, mut filt_a, mut chi2, mut chi2_s) =
        (vec![], vec![], vec![], vec![], vec![], vec![], vec![]);
    for seed in seeds {
        let r = run_at(epoch_s, truth, epochs, jitter_s, seed, settings);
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
        chi2.extend_from_slice(&r.filtered_chi2[5..]);
        chi2_s.extend_from_slice(&r.smoothed_chi2[5..]);
    }
    // The covariance of an ok epoch is honest on average through the
    // turns too: χ² of the position error about 3 (the live track's test
    // allows 2.5× that).
    let mean_chi2 = chi2.iter().sum::<f64>() / chi2.len() as f64;
    let worst = chi2.iter().cloned().fold(0.0, f64::max);
    eprintln!(
        "{name}: filtered position error against its covariance, mean χ²₃ {mean_chi2:.2} (worst {worst:.1})"
    );
    assert!(mean_chi2 < 3.0 * 2.5, "{mean_chi2}");
    // So is the smoother's, though it chose its models for the run's
    // likelihood: a choice of too little process noise would show here.
    let mean_s = chi2_s.iter().sum::<f64>() / chi2_s.len() as f64;
    let worst_s = chi2_s.iter().cloned().fold(0.0, f64::max);
    eprintln!(
        "{name}: smoothed position error against its covariance, mean χ²₃ {mean_s:.2} (worst {worst_s:.1})"
    );
    assert!(mean_s < 3.0 * 2.5, "{mean_s}");
    let (f, k, s) = (rms(&fit), rms(&filt), rms(&smooth));
    eprintln!(
        "{name} at 0.5 m/s, nodes up to {:.0} ms apart: per-epoch fit {:.3} mm, filter {:.3} mm ({:.2}×), smoother {:.3} mm ({:.2}×); angle fit {:.4}°, filter {:.4}°",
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
    // its process noise raised, and there the filter is about the fit:
    // measured 0.70× and 0.59× overall. With nodes apart in time the fit
    // breaks down and the filter does not: 0.08× and 0.07×.
    // The smoother, which chooses its models again with hindsight:
    // 0.32× and 0.04× (0.44× and 0.06× with the filter's own choice).
    let (f, k, s) = walked(0.0);
    assert!(k <= 0.8 * f, "filter {k} vs fit {f}");
    assert!(s <= 0.45 * f, "smoother {s} vs fit {f}");
    let (f, k, s) = walked(0.02);
    assert!(k <= 0.2 * f, "filter {k} vs fit {f}");
    assert!(s <= 0.1 * f, "smoother {s} vs fit {f}");
}

#[test]
fn the_office_walk_is_tracked_better_than_each_epoch_alone() {
    // The lab's walk of the office trajectory: 0.5 m/s, corners turned at
    // 45°/s (0.64 m radius, 0.39 m/s²), the normal turning at up to 14°/s;
    // epochs at the radio's 0.1608 s, every node at the broadcast's time.
    // A quarter of the walk is in the corners, where the filter is about
    // the fit; on the straights it averages the epochs since the corner.
    // Eight seeds, the first five epochs of each left out. Measured: filter
    // 0.49×, smoother 0.32× (0.38× with the filter's own choice of models).
    let w = OfficeWalk::new(0.5, 45.0);
    let epochs = (w.duration_s() / 0.1608) as usize;
    let truth = move |t: f64| (w.pose(t), office_moment_am2());
    let along =
        |settings| walked_along("office walk", 0.1608, &truth, epochs, 0.0, 10..18, settings);
    let (f, k, s) = along(settings());
    assert!(k <= 0.7 * f, "filter {k} vs fit {f}");
    assert!(s <= 0.4 * f, "smoother {s} vs fit {f}");
    // The smoother's choice with hindsight is what gains in the corners:
    // with the filter's choice (a beam of one) the same filter smooths
    // worse.
    let greedy = TrackerSettings {
        smoother_beam: 1,
        ..settings()
    };
    let (f1, k1, s1) = along(greedy);
    assert_eq!(
        (f1, k1),
        (f, k),
        "the filter does not depend on the smoother"
    );
    assert!(s <= 0.9 * s1, "hindsight {s} vs the filter's choice {s1}");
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
        let r = run_at(EPOCH_S, &still, 61, 0.0, 100 + seed, settings());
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
        let r = run_at(EPOCH_S, &truth, 60, 0.0, 200 + seed, settings());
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
fn a_smoother_beam_of_one_takes_the_filters_own_models() {
    // The last smoothed state is the filtered one under the same models:
    // with a beam of one the smoother's choice is the filter's, to the
    // bit; with the default beam it is another sequence through the turn.
    let last = |beam: usize| {
        let settings = TrackerSettings {
            smoother_beam: beam,
            ..settings()
        };
        let r = run_at(EPOCH_S, &walk, 40, 0.0, 3, settings);
        let filtered = r.epochs.last().unwrap().state.unwrap();
        let smoothed = r.tracker.smoothed().last().copied().flatten().unwrap();
        (filtered, smoothed)
    };
    let (filtered, smoothed) = last(1);
    assert_eq!(filtered, smoothed);
    let (filtered, smoothed) = last(16);
    assert_ne!(filtered, smoothed);
}

#[test]
fn the_smoother_of_one_step_is_the_filter() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut tracker = Tracker::new(settings());
    let m = epoch(0.0, 0.0, &walk, &mut rng);
    let e = tracker.epoch(0.0, &m);
    assert_eq!(tracker.smoothed(), vec![e.state]);
}

#[test]
fn the_turn_model_follows_a_circle_and_holds_nothing_still() {
    // On a circle of radius r at speed v in a tilted plane: the prediction
    // over a second (a turn of 45°) lands on the circle, its velocity and
    // acceleration turned with it.
    let (r, v) = (0.64, 0.5);
    let w = v / r;
    let (e1, e2) = (
        Vector3::new(1.0, 0.0, 0.2).normalize(),
        Vector3::new(0.0, 1.0, 0.0),
    );
    let centre = Vector3::new(3.0, 2.0, 1.0);
    let on_circle = |t: f64| {
        let (s, c) = (w * t).sin_cos();
        (
            centre + (e1 * c + e2 * s) * r,
            (e2 * c - e1 * s) * v,
            -(e1 * c + e2 * s) * (v * w),
        )
    };
    let (p0, v0, a0) = on_circle(0.0);
    let mut state = TrackState::new(
        0.0,
        Pose::from_angles(p0, 1.0, 0.5),
        &(nalgebra::Matrix5::identity() * 1e-6),
        0.01,
        0.01,
    );
    state.velocity_m_s = v0;
    state.acceleration_m_s2 = a0;
    let turn = ProcessNoise {
        turn_jerk_m2_per_s5: Some(1e-6),
        ..ProcessNoise::QUIET
    };
    let mut s = state;
    for k in 1..=10 {
        s = s.predict(0.1 * f64::from(k), &turn).0;
    }
    let (p1, v1, a1) = on_circle(1.0);
    assert!(
        (s.pose.position_m - p1).norm() < 1e-9,
        "{}",
        s.pose.position_m - p1
    );
    assert!((s.velocity_m_s - v1).norm() < 1e-9);
    assert!((s.acceleration_m_s2 - a1).norm() < 1e-9);
    // The constant-velocity model holds the acceleration at zero and keeps
    // it out of the pose's covariance.
    let (cv, f) = state.predict(0.16, &ProcessNoise::QUIET);
    assert_eq!(cv.acceleration_m_s2, Vector3::zeros());
    assert!((cv.pose.position_m - (p0 + v0 * 0.16)).norm() < 1e-12);
    assert_eq!(f.fixed_view::<3, 3>(10, 10).norm(), 0.0);
    assert_eq!(cv.covariance.fixed_view::<10, 3>(0, 10).norm(), 0.0);
}

#[test]
fn an_update_moves_the_acceleration_through_its_correlation_only() {
    let sensors = office_sensor_positions();
    let truth = Pose::from_angles(Vector3::new(2.2, 3.1, 1.3), 1.1, 0.7);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let m: Vec<_> = sensors
        .iter()
        .map(|s| TimedObservation {
            t_s: 1.0,
            observation: observe(s, &truth, office_moment_am2(), &mut rng),
        })
        .collect();
    let start = TrackState::new(
        0.84,
        Pose::new(
            truth.position_m - Vector3::new(0.003, 0.0, 0.0),
            truth.normal.into_inner(),
        ),
        &(nalgebra::Matrix5::identity() * 1e-6),
        0.05,
        0.05,
    );
    let turn = ProcessNoise {
        turn_jerk_m2_per_s5: Some(1.0),
        ..ProcessNoise::QUIET
    };
    for (noise, moves) in [(ProcessNoise::QUIET, false), (turn, true)] {
        let (prior, _) = start.predict(1.0, &noise);
        let (post, o) = prior
            .update(&m, office_moment_am2(), office_sigma())
            .expect("updates");
        assert!(o.chi2.is_finite() && o.log_det_ratio > 0.0);
        let da = post.acceleration_m_s2 - prior.acceleration_m_s2;
        assert_eq!(da.norm() > 1e-6, moves, "{da}");
        let c = post.covariance;
        assert!((c - c.transpose()).norm() < 1e-15 * c.norm());
        assert!(c.cholesky().is_some(), "positive definite");
        // The acceleration is seen only through the pose: the update
        // narrows it no more than its prior.
        for i in 10..13 {
            assert!(c[(i, i)] <= prior.covariance[(i, i)] * (1.0 + 1e-12));
        }
    }
}
