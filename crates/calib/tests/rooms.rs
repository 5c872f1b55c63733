//! The self-calibration across rooms it was not tuned on: seeded random
//! rooms (`SyntheticSetup::random_room`: 6-8 sensors on the walls, floor or
//! ceiling of a 5-12 m × 4-8 m × 2.5-4 m room, 24-40 random or listed poses,
//! 50-60 dB, phasor-level data), every reference removed. A room passes when
//! the calibration converges and localizes random poses within 1.3× the
//! bound that includes the calibration's uncertainty; one that does not
//! converge must say so with an error, never with a wrong calibration.
//!
//! The full sweep (100 rooms, the rate and the slowest room):
//! `cargo test --release -p calib --test rooms -- --ignored --nocapture`.

use calib::joint::synthetic::Rng;
use calib::joint::synthetic::{RoomDraw, SyntheticSetup};
use calib::selfcal::{SelfCalOptions, SelfCalibration, calibrate_self};
use localize::solver::{FitProblem, Observation, SolverOptions, fit_pose};
use nalgebra::Vector3;
use std::time::{Duration, Instant};

/// The criterion: RMS error within this many times the bound with the
/// calibration's uncertainty, in position and in angle.
const WITHIN: f64 = 1.3;
/// Test poses per room, and noise draws of each.
const TEST_POSES: usize = 60;
const DRAWS: usize = 25;

/// How a room went.
#[derive(Debug)]
enum Verdict {
    /// Converged, with the RMS error over the bound with the calibration,
    /// `(position, angle)`.
    Converged { ratio: (f64, f64), rounds: u32 },
    /// The calibration said it did not converge.
    Rejected(String),
}

#[derive(Debug)]
struct RoomResult {
    draw: RoomDraw,
    verdict: Verdict,
    took: Duration,
}

impl RoomResult {
    fn passed(&self) -> bool {
        matches!(self.verdict, Verdict::Converged { ratio, .. } if ratio.0 < WITHIN && ratio.1 < WITHIN)
    }

    /// Converged, but not as good as it says.
    fn wrong(&self) -> bool {
        matches!(self.verdict, Verdict::Converged { .. }) && !self.passed()
    }
}

impl std::fmt::Display for RoomResult {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} | {:.2} s | ", self.draw, self.took.as_secs_f64())?;
        match &self.verdict {
            Verdict::Converged { ratio, rounds } => write!(
                f,
                "converged in {rounds} rounds, {:.2}× / {:.2}× the bound with the calibration{}",
                ratio.0,
                ratio.1,
                if self.passed() { "" } else { "  WRONG" }
            ),
            Verdict::Rejected(e) => write!(f, "rejected: {e}"),
        }
    }
}

/// RMS errors of `cal` at random poses of the room over the RMS of the
/// bound with the calibration, `(position, angle)`.
fn against_bound(setup: &SyntheticSetup, cal: &SelfCalibration, seed: u64) -> (f64, f64) {
    let mut rng = Rng::new(seed ^ 0x7e57_7e57);
    let poses: Vec<_> = setup
        .random_poses(TEST_POSES, &mut rng)
        .iter()
        .map(|p| p.pose())
        .collect();
    let g = cal.g();
    let (mut bound, mut error) = ([0.0; 2], [0.0; 2]);
    for pose in &poses {
        let t = cal
            .bound(pose, setup.moment_am2, setup.sigma_a_per_m)
            .expect("a bound")
            .total;
        bound[0] += t.position_m.powi(2) * DRAWS as f64;
        bound[1] += t.angle_rad.powi(2) * DRAWS as f64;
        for _ in 0..DRAWS {
            let obs: Vec<Observation> = setup.observations(&g, pose, &mut rng, true);
            let problem = FitProblem {
                observations: &obs,
                moment_am2: setup.moment_am2,
                sigma_a_per_m: setup.sigma_a_per_m,
            };
            let est = fit_pose(&problem, pose, &SolverOptions::default())
                .pose
                .in_hemisphere_of(&pose.normal);
            error[0] += (est.position_m - pose.position_m).norm_squared();
            error[1] += est.normal.dot(&pose.normal).clamp(-1.0, 1.0).acos().powi(2);
        }
    }
    ((error[0] / bound[0]).sqrt(), (error[1] / bound[1]).sqrt())
}

fn room(seed: u64) -> RoomResult {
    let (setup, poses, draw) = SyntheticSetup::random_room(seed);
    let mut rng = Rng::new(seed ^ 0xca1b);
    let mut capture = setup.calibration_capture(&poses, &mut rng, true).capture;
    for r in &mut capture.records {
        r.reference = None;
    }
    let options = SelfCalOptions {
        // As `rig calibrate` searches: the room of rig.toml.
        search_box_m: Some((Vector3::zeros(), setup.room_m)),
        ..SelfCalOptions::default()
    };
    let started = Instant::now();
    let result = calibrate_self(
        &capture,
        &setup.sensor_starts(),
        setup.moment_am2,
        setup.sigma_a_per_m,
        &options,
    );
    let took = started.elapsed();
    let verdict = match result {
        Ok(cal) => Verdict::Converged {
            ratio: against_bound(&setup, &cal, seed),
            rounds: cal.rounds,
        },
        Err(e) => Verdict::Rejected(e.to_string()),
    };
    RoomResult {
        draw,
        verdict,
        took,
    }
}

/// The rooms `seeds`, on every core.
fn sweep(seeds: &[u64]) -> Vec<RoomResult> {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut out: Vec<(usize, RoomResult)> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|_| {
                s.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let Some(&seed) = seeds.get(i) else { break };
                        let r = room(seed);
                        println!("{r}");
                        mine.push((i, r));
                    }
                    mine
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("a room panicked"))
            .collect()
    });
    out.sort_by_key(|(i, _)| *i);
    out.into_iter().map(|(_, r)| r).collect()
}

/// Converged within the bound on every room of the reduced sweep, and never
/// a wrong "converged".
#[test]
fn a_few_random_rooms_converge_within_the_bound() {
    let results = sweep(&[1, 2, 3]);
    for r in &results {
        assert!(r.passed(), "{r}");
    }
}

/// At least 98 % of 100 random rooms converge within 1.3× the bound with
/// the calibration; every other one is an error, none a wrong calibration.
#[test]
#[ignore]
fn hundred_random_rooms() {
    let seeds: Vec<u64> = (1..=100).collect();
    let results = sweep(&seeds);
    let passed = results.iter().filter(|r| r.passed()).count();
    let wrong: Vec<&RoomResult> = results.iter().filter(|r| r.wrong()).collect();
    let slowest = results.iter().max_by_key(|r| r.took).expect("rooms");
    println!(
        "{passed} of {} rooms converged within {WITHIN}× the bound with the calibration; {} rejected, {} wrong",
        results.len(),
        results.len() - passed - wrong.len(),
        wrong.len()
    );
    println!("slowest: {slowest}");
    for r in results.iter().filter(|r| !r.passed()) {
        println!("not passed: {r}");
    }
    assert!(wrong.is_empty(), "{wrong:#?}");
    assert!(100 * passed >= 98 * results.len());
}
