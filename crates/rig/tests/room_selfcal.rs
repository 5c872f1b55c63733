//! The room-aware self-calibration (`rig calibrate --method self` where
//! rig.toml names a room) on office-real, every reference stripped, against
//! the oracle (`true-calibration.toml`, the lab's own truth) and the
//! room-aware joint calibration (with the tachymeter's prisms) on the same
//! capture.
//!
//! Every figure is the trajectory's position and angle RMSE against the
//! lab's truth, localized recursively with the room model. One seed runs in
//! CI; the sweep is `#[ignore]`d (TESTING.md has the command).

use fixtures::scenario::Scenario;
use fixtures::simulate::simulate;
use lab::config::RigConfig;
use lab::pipeline;
use localize::capture::Capture;
use localize::localizer::StartMode;

mod room_common;
use room_common::{
    assert_floor_depth, assert_poses_pass, errors, office_real, office_real_with, room_bound,
    written_and_read_back,
};

/// The trajectory's position RMSE once the best similarity (rotation,
/// translation, scale) from its estimates to the truth is taken out, and
/// that similarity's translation (m), rotation (rad) and scale − 1: how
/// much of the error is the frame, which without references only the
/// sensors' survey fixes.
fn frame_part(
    config: &RigConfig,
    traj: &Capture,
    truth: &localize::truth::Truth,
    cal: &calib::CalibrationFile,
) -> (f64, f64, f64, f64) {
    use nalgebra::{Matrix3, Vector3};
    let poses =
        pipeline::localize(config, traj, Some(cal), StartMode::Recursive).expect("localizes");
    let est: Vec<Vector3<f64>> = poses.iter().map(|r| r.pose.position_m).collect();
    let tru: Vec<Vector3<f64>> = truth
        .points
        .iter()
        .map(|p| Vector3::from(p.position_m))
        .collect();
    let n = est.len() as f64;
    let ce = est.iter().sum::<Vector3<f64>>() / n;
    let ct = tru.iter().sum::<Vector3<f64>>() / n;
    let mut h = Matrix3::zeros();
    for (e, t) in est.iter().zip(&tru) {
        h += (e - ce) * (t - ct).transpose();
    }
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u.unwrap(), svd.v_t.unwrap());
    let mut d = Matrix3::identity();
    if (v_t.transpose() * u.transpose()).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = v_t.transpose() * d * u.transpose();
    let var_e: f64 = est.iter().map(|e| (e - ce).norm_squared()).sum();
    let scale = (svd.singular_values.component_mul(&d.diagonal())).sum() / var_e;
    let residual = (est
        .iter()
        .zip(&tru)
        .map(|(e, t)| (scale * r * (e - ce) + ct - t).norm_squared())
        .sum::<f64>()
        / n)
        .sqrt();
    let angle = nalgebra::Rotation3::from_matrix_unchecked(r).angle();
    (
        residual,
        (ct - r * ce * scale).norm().min((ct - ce).norm()),
        angle,
        scale - 1.0,
    )
}

/// `capture` with every reference stripped: no tachymeter pose at all.
fn without_references(capture: &Capture) -> Capture {
    let mut stripped = capture.clone();
    for r in &mut stripped.records {
        r.reference = None;
    }
    stripped
}

/// What one seed measured.
#[derive(Debug)]
struct Run {
    selfcal: (f64, f64, usize, usize),
    joint: (f64, f64, usize, usize),
    oracle: (f64, f64, usize, usize),
    /// The self-calibration's χ² test: statistic, dof, p.
    chi2: (f64, f64, f64),
    bound: (f64, f64),
    /// [`frame_part`] of the self-calibration's trajectory.
    frame: (f64, f64, f64, f64),
    calibration: calib::selfcal::room::RoomSelfCalibration,
}

fn run(scenario: &Scenario, seed: u64) -> Run {
    let config = rig::sim::host_config(&scenario.host_view());
    assert!(config.names_a_room());
    let sim = simulate(scenario, seed, false).expect("simulates");
    let (cal_capture, traj, truth) = (
        &sim.calibration.capture,
        &sim.trajectory.capture,
        &sim.trajectory.truth,
    );
    // The capture the self-calibration sees.
    let stripped = without_references(cal_capture);
    let starts = calib::host::sensor_starts(&config.host());
    let t0 = std::time::Instant::now();
    let calibration = calib::selfcal::room::calibrate_self_room(
        &stripped,
        &starts,
        config.moment_am2,
        config.sigma_a_per_m(),
        &pipeline::room_terms(&config),
        &calib::selfcal::SelfCalOptions {
            search_box_m: Some((
                nalgebra::Vector3::zeros(),
                nalgebra::Vector3::from(config.room.size_m),
            )),
            ..Default::default()
        },
    )
    .unwrap_or_else(|e| panic!("seed {seed}: the room-aware self-calibration: {e}"));
    let seconds = t0.elapsed().as_secs_f64();
    let t1 = std::time::Instant::now();
    let joint =
        pipeline::calibrate_with(&config, cal_capture, pipeline::CalibrationMethod::JointRoom)
            .expect("the room-aware joint")
            .file;
    let joint_seconds = t1.elapsed().as_secs_f64();
    let selfcal = errors(&config, traj, truth, &calibration.to_file());
    let joint = errors(&config, traj, truth, &joint);
    let oracle = errors(
        &config,
        traj,
        truth,
        &rig::oracle::true_calibration(scenario),
    );
    let bound = room_bound(&config, traj, truth, &calibration.calibration).expect("a room bound");
    let frame = frame_part(&config, traj, truth, &calibration.to_file());
    eprintln!(
        "office-real seed {seed}: the self-calibration's trajectory with its best similarity to the truth taken out: {:.4} cm (the similarity: centroids {:.3} mm apart, turned {:.3} mrad, scale − 1 = {:.2e})",
        frame.0 * 100.0,
        frame.1 * 1e3,
        frame.2 * 1e3,
        frame.3
    );
    let c = calibration.calibration.consistency;
    let d = calibration.dipole_start;
    eprintln!(
        "office-real seed {seed}: self (room) {:.4} cm {:.4}° ({}/{} pass) | joint (room) {:.4} cm {:.4}° ({}/{}) | oracle {:.4} cm {:.4}° ({}/{}) | self/oracle {:.3}× {:.3}× | self/joint {:.3}× {:.3}× | bound with calibration {:.4} cm {:.4}° | χ² {:.1} / {:.0} dof, p = {:.3} | dipole start χ² {:.0} / {:.0} after {} rounds, attempt {} | room rounds {:?} | {:.1} s (joint {:.1} s)",
        selfcal.0 * 100.0,
        selfcal.1,
        selfcal.2,
        selfcal.3,
        joint.0 * 100.0,
        joint.1,
        joint.2,
        joint.3,
        oracle.0 * 100.0,
        oracle.1,
        oracle.2,
        oracle.3,
        selfcal.0 / oracle.0,
        selfcal.1 / oracle.1,
        selfcal.0 / joint.0,
        selfcal.1 / joint.1,
        bound.0 * 100.0,
        bound.1,
        c.statistic,
        c.dof,
        c.p_value,
        d.statistic,
        d.dof,
        calibration.dipole_rounds,
        calibration.attempt,
        calibration
            .history
            .iter()
            .map(|h| (h.relocalized_max_m, h.restarted, h.consistency.statistic))
            .collect::<Vec<_>>(),
        seconds,
        joint_seconds,
    );
    Run {
        selfcal,
        joint,
        oracle,
        chi2: (c.statistic, c.dof, c.p_value),
        bound,
        frame,
        calibration,
    }
}

/// What holds of the room-aware self-calibration: its χ² passes; the
/// trajectory's poses pass theirs (the oracle itself fails up to two of 100
/// at the test's false-alarm rate, so three are allowed); its error is
/// within 1.3× its bound with the calibration's uncertainty (what the
/// capture and the priors allow); its angle within `of_joint`× the
/// room-aware joint's; its position within `of_oracle`× the oracle's, and
/// with the frame taken out (the similarity the field cannot see,
/// [`frame_part`]) within `frame_of_oracle`× (regression guards at the
/// figures measured, TESTING.md).
fn assert_holds(r: &Run, what: &str, of_joint: f64, of_oracle: f64, frame_of_oracle: f64) {
    assert!(
        r.chi2.2 > 1e-3 && r.chi2.2 < 1.0 - 1e-3,
        "{what}: the calibration fails χ², {:?}",
        r.chi2
    );
    assert_poses_pass(r.selfcal, what);
    let (s, b, j, o) = (r.selfcal, r.bound, r.joint, r.oracle);
    assert!(
        s.0 <= 1.3 * b.0 && s.1 <= 1.3 * b.1,
        "{what}: {s:?} vs the bound with the calibration {b:?}"
    );
    assert!(
        s.1 <= of_joint * j.1,
        "{what}: {s:?} vs the room-aware joint {j:?}"
    );
    assert!(
        s.0 <= of_oracle * o.0 && s.1 <= of_oracle * o.1,
        "{what}: {s:?} vs the oracle {o:?}"
    );
    assert!(
        r.frame.0 <= frame_of_oracle * o.0,
        "{what}: {:?} with the frame taken out vs the oracle {o:?}",
        r.frame
    );
}

#[test]
fn office_real_room_self_calibration_without_references() {
    let scenario = office_real();
    let r = run(&scenario, 2019);
    assert_holds(&r, "office-real seed 2019", 2.3, 25.0, 1.6);
    // The file `rig calibrate --method self` writes carries every estimate
    // with its σ, as the room-aware joint's does, and reads back.
    let file = r.calibration.to_file();
    assert_eq!(file.method.as_deref(), Some("self"));
    let read = written_and_read_back(&file, "room-selfcal");
    assert!(read.poses.iter().all(|p| !p.prisms_used));
    assert_floor_depth(&r.calibration.calibration, &scenario);
}

#[test]
#[ignore = "a sweep of seeds, minutes in the test profile; see TESTING.md"]
fn office_real_room_self_calibration_over_seeds() {
    let scenario = office_real();
    for seed in [2019u64, 7, 11, 3, 4] {
        let r = run(&scenario, seed);
        assert_holds(&r, &format!("office-real seed {seed}"), 2.3, 25.0, 1.6);
    }
}

/// office.toml has no room to estimate: the room-aware self-calibration's
/// tests hold every position and coil centre at the survey, and it is the
/// dipole self-calibration of the same capture to the digits the README
/// prints.
#[test]
#[ignore = "two self-calibrations, a minute in the test profile; see TESTING.md"]
fn office_room_self_calibration_is_the_dipole_one() {
    let scenario = Scenario::office().expect("office");
    let config = rig::sim::host_config(&scenario.host_view());
    for seed in [1u64, 2] {
        let sim = simulate(&scenario, seed, false).expect("simulates");
        let (traj, truth) = (&sim.trajectory.capture, &sim.trajectory.truth);
        let capture = &sim.calibration.capture;
        let calibrate =
            |method| pipeline::calibrate_with(&config, capture, method).expect("self-calibrates");
        let room = calibrate(pipeline::CalibrationMethod::SelfCalRoom);
        let dipole = calibrate(pipeline::CalibrationMethod::SelfCal { anchors: false });
        let selection = room.room_geometry.as_ref().expect("a selection");
        assert_eq!(
            selection.kept,
            calib::joint::GeometryUnknowns::Surveyed,
            "seed {seed}: {selection}"
        );
        let r = errors(&config, traj, truth, &room.file);
        let d = errors(&config, traj, truth, &dipole.file);
        eprintln!("office seed {seed}: room-aware self {r:?}, dipole self {d:?}");
        assert!(
            (r.0 / d.0 - 1.0).abs() < 0.01 && (r.1 / d.1 - 1.0).abs() < 0.01,
            "seed {seed}: room-aware {r:?} vs dipole {d:?}"
        );
        assert_eq!(r.2, d.2, "seed {seed}: poses passing χ²");
    }
}

/// Each of office-real's effects alone, every reference stripped. Where
/// the effect needs no geometry unknown (the loops rig.toml knows, the
/// floor's depth) the tests hold the survey, which then fixes the frame
/// exactly, and the self-calibration comes within 1.3× the oracle. A
/// survey error keeps the positions, and the frame is then the survey's:
/// the similarity from the true positions to the surveyed ones moves the
/// trajectory by 2.6 mm RMS, about six times the oracle's error, which no
/// calibration without references can undo (a guard at 7×).
#[test]
#[ignore = "six self-calibrations, a minute in the test profile; see TESTING.md"]
fn each_effect_alone_is_self_calibrated() {
    use calib::joint::GeometryUnknowns;
    for (keep, geometry, of_oracle) in [
        (&["coils"][..], GeometryUnknowns::Surveyed, (1.3, 1.3)),
        (&["floor"], GeometryUnknowns::Surveyed, (1.3, 1.3)),
        (&["survey"], GeometryUnknowns::Positions, (7.0, 4.0)),
    ] {
        let scenario = office_real_with(keep);
        let config = rig::sim::host_config(&scenario.host_view());
        for seed in [3u64, 4] {
            let sim = simulate(&scenario, seed, false).expect("simulates");
            let (traj, truth) = (&sim.trajectory.capture, &sim.trajectory.truth);
            let stripped = without_references(&sim.calibration.capture);
            let cal = pipeline::calibrate_with(
                &config,
                &stripped,
                pipeline::CalibrationMethod::SelfCalRoom,
            )
            .unwrap_or_else(|e| panic!("{keep:?} seed {seed}: {e}"));
            let what = format!("{keep:?} seed {seed}");
            let selection = cal.room_geometry.as_ref().expect("a selection");
            assert_eq!(selection.kept, geometry, "{what}: {selection}");
            let (_, _, p) = cal.consistency.expect("a χ² test");
            assert!(p > 1e-4 && p < 1.0 - 1e-4, "{what}: p = {p}");
            let r = errors(&config, traj, truth, &cal.file);
            let o = errors(
                &config,
                traj,
                truth,
                &rig::oracle::true_calibration(&scenario),
            );
            eprintln!(
                "{what}: room-aware self {:.4} cm {:.4}° ({}/{}) | oracle {:.4} cm {:.4}° | {:.3}× {:.3}×",
                r.0 * 100.0,
                r.1,
                r.2,
                r.3,
                o.0 * 100.0,
                o.1,
                r.0 / o.0,
                r.1 / o.1
            );
            assert_poses_pass(r, &what);
            assert!(
                r.0 <= of_oracle.0 * o.0 && r.1 <= of_oracle.1 * o.1,
                "{what}: {r:?} vs the oracle {o:?}"
            );
        }
    }
}
