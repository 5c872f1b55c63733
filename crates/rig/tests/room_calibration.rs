//! The room-aware joint calibration (`rig calibrate --model room`) against
//! the oracle (the lab's own truth as a calibration, room.md "The oracle"):
//! in office-real, in office.toml, with each of room.md's effects alone, and
//! in a room with a conductor rig.toml does not name.
//!
//! Every figure is the trajectory's position and angle RMSE against the
//! lab's truth, localized recursively with the room model, on the same
//! capture as the oracle. The office-real runs take minutes in a debug
//! build: they are `#[ignore]`d (TESTING.md has the command); CI runs the
//! cheaper synthetic case in calib's unit tests.

use calib::joint::GeometryUnknowns;
use fixtures::scenario::Scenario;
use fixtures::simulate::simulate;
use lab::config::RigConfig;
use lab::pipeline;

mod room_common;
use room_common::{
    assert_floor_depth, assert_poses_pass, errors, office_real, office_real_text, office_real_with,
    room_bound, scenario, written_and_read_back,
};

/// What one run measured.
#[derive(Debug)]
struct Run {
    room: (f64, f64, usize, usize),
    oracle: (f64, f64, usize, usize),
    /// The χ² test of the calibration: statistic, dof, p.
    chi2: (f64, f64, f64),
    /// The RMS over the trajectory of the room-aware bound with the
    /// calibration's uncertainty (position m, angle °), where it has a room.
    bound: Option<(f64, f64)>,
    calibration: calib::joint::JointCalibration,
}

/// The joint calibration of `scenario`'s calibration capture with
/// `config`'s host (the room's terms where `room`), its trajectory
/// localized with it and with the oracle.
fn run(scenario: &Scenario, config: &RigConfig, seed: u64, room: bool) -> Run {
    let noise_free = std::env::var_os("ROOM_NOISE_FREE").is_some();
    let sim = simulate(scenario, seed, noise_free).expect("simulates");
    let (traj, truth) = (&sim.trajectory.capture, &sim.trajectory.truth);
    let t0 = std::time::Instant::now();
    let t = config.tachymeter.as_ref().expect("tachymeter");
    let starts = calib::host::sensor_starts(&config.host());
    let args = (
        &sim.calibration.capture,
        &starts[..],
        config.moment_am2,
        config.sigma_a_per_m(),
        t.prisms_m,
        t.sigma_m,
    );
    let options = calib::joint::JointOptions::default();
    let calibration = if room {
        calib::joint::calibrate_joint_room(
            args.0,
            args.1,
            args.2,
            args.3,
            args.4,
            args.5,
            pipeline::room_terms(config),
            &options,
        )
    } else {
        calib::joint::calibrate_joint(args.0, args.1, args.2, args.3, args.4, args.5, &options)
    }
    .expect("calibrates");
    let seconds = t0.elapsed().as_secs_f64();
    let file = calibration.to_file();
    let oracle = rig::oracle::true_calibration(scenario);
    // The dipole calibration is localized as the point dipole it fitted.
    let measured = if room {
        errors(config, traj, truth, &file)
    } else {
        let (host, file) = pipeline::point_dipole_host(config, Some(file.clone()));
        errors(&host, traj, truth, file.as_ref().expect("file"))
    };
    let oracle = errors(config, traj, truth, &oracle);
    let c = calibration.consistency;
    let bound = room_bound(config, traj, truth, &calibration);
    eprintln!(
        "{} seed {seed}: calibrated {:.4} cm {:.4}° ({}/{} pass) | oracle {:.4} cm {:.4}° ({}/{}) | ratio {:.3}× {:.3}× | χ² {:.1} / {:.0} dof, p = {:.3} | bound incl. calibration and ADC floor {} | {:.1} s",
        scenario.name(),
        measured.0 * 100.0,
        measured.1,
        measured.2,
        measured.3,
        oracle.0 * 100.0,
        oracle.1,
        oracle.2,
        oracle.3,
        measured.0 / oracle.0,
        measured.1 / oracle.1,
        c.statistic,
        c.dof,
        c.p_value,
        bound.map_or("-".into(), |(p, a)| format!(
            "{:.4} cm {:.4}°",
            p * 100.0,
            a
        )),
        seconds,
    );
    if let Some(sel) = calibration.room.as_ref().and_then(|r| r.selection.as_ref()) {
        eprint!("{sel}");
    }
    if std::env::var_os("ROOM_DEBUG").is_some() {
        diagnose(scenario, &file);
    }
    Run {
        room: measured,
        oracle,
        chi2: (c.statistic, c.dof, c.p_value),
        bound,
        calibration,
    }
}

/// What must hold of a room-aware calibration that models the room: its χ²
/// passes; the trajectory's poses pass their χ² test (at its false-alarm
/// rate the oracle itself fails up to two of 100, so three are allowed);
/// the trajectory error is within 1.3× the bound that includes the
/// calibration's uncertainty over every estimated unknown (what the capture
/// allows) and within `oracle`× the oracle.
fn assert_recovers(r: &Run, what: &str, oracle: f64) {
    assert!(
        r.chi2.2 > 1e-4,
        "{what}: the calibration fails χ², {:?}",
        r.chi2
    );
    assert_poses_pass(r.room, what);
    let (bp, ba) = r.bound.expect("a room-aware calibration has a room bound");
    assert!(
        r.room.0 <= 1.3 * bp && r.room.1 <= 1.3 * ba,
        "{what}: {:?} vs the bound with the calibration {:?}",
        r.room,
        r.bound
    );
    assert!(
        r.room.0 <= oracle * r.oracle.0 && r.room.1 <= oracle * r.oracle.1,
        "{what}: {:?} vs the oracle {:?}",
        r.room,
        r.oracle
    );
}

#[test]
fn office_real_room_calibration_explains_the_room() {
    // One seed in CI (seconds in the test profile); the sweep is below.
    let scenario = office_real();
    let config = rig::sim::host_config(&scenario.host_view());
    assert!(config.names_a_room());
    let r = run(&scenario, &config, 2019, true);
    assert_recovers(&r, "office-real seed 2019", 2.5);
    // Every effect is in office-real: the tests keep every geometry unknown.
    assert_eq!(kept(&r), GeometryUnknowns::All);
    // The file `rig calibrate` writes reads back as `rig localize` reads it,
    // with every estimate and its σ.
    let file = r.calibration.to_file();
    let read = written_and_read_back(&file, "room-calibration");
    // `rig bound` with the file read back gives the bound of the calibration
    // in memory: the room's field and the covariance of every estimate.
    let sim = simulate(&scenario, 2019, false).expect("simulates");
    let from_file = pipeline::room_bound(
        &config,
        &sim.trajectory.capture,
        Some(&sim.trajectory.truth),
        &read,
    )
    .expect("matches rig.toml")
    .expect("a room bound");
    let (bp, ba) = r.bound.expect("a room bound");
    let (fp, fa) = (
        from_file.calibrated_rmse_position_m.expect("position"),
        from_file.calibrated_rmse_angle_deg.expect("angle"),
    );
    assert!(
        (fp / bp - 1.0).abs() < 1e-9 && (fa / ba - 1.0).abs() < 1e-9,
        "from the file {fp} m {fa}°, in memory {bp} m {ba}°"
    );
    assert_floor_depth(&r.calibration, &scenario);
    // What `rig calibrate` prints: the room's bound at the refined poses,
    // each uncertainty adding to the last.
    let b = pipeline::room_calibration_bound(&config, &sim.calibration.capture, &r.calibration)
        .expect("a room bound");
    assert_eq!(b.points, 40);
    let (adc, cal) = (
        b.adc_rmse_position_m.expect("the ADC's floor"),
        b.calibrated_rmse_position_m.expect("the calibration's"),
    );
    assert!(
        b.rmse_position_m < adc && adc < cal,
        "{} < {adc} < {cal}",
        b.rmse_position_m
    );
    // The point-dipole joint calibration of the same capture fails χ².
    let dipole = run(&scenario, &config, 2019, false);
    assert!(
        pipeline::room_calibration_bound(&config, &sim.calibration.capture, &dipole.calibration)
            .is_none()
    );
    assert!(dipole.chi2.2 < 1e-6, "{:?}", dipole.chi2);
    assert_eq!(dipole.room.2, 0, "every dipole pose fails χ²");
}

#[test]
#[ignore = "a sweep of seeds, a minute in the test profile; see TESTING.md"]
fn office_real_room_calibration_over_seeds() {
    let scenario = office_real();
    let config = rig::sim::host_config(&scenario.host_view());
    for seed in [2019u64, 7, 11] {
        let r = run(&scenario, &config, seed, true);
        assert_recovers(&r, &format!("office-real seed {seed}"), 2.5);
    }
}

/// The geometry unknowns the calibration kept.
fn kept(r: &Run) -> GeometryUnknowns {
    r.calibration
        .room
        .as_ref()
        .and_then(|room| room.selection.as_ref())
        .expect("a room-aware joint calibration chooses its geometry")
        .kept
}

/// Each effect alone, with the geometry it needs and how close to the
/// oracle it comes. Where the effect needs no geometry unknown (the loops
/// rig.toml knows, the floor's depth) the tests hold every position and
/// coil centre, and the calibration is within 1.3× the oracle. Where it
/// needs them (each sensor's position, or its coil centres) forty poses fix
/// them to a millimetre or two, and the bound with their uncertainty is
/// itself about twice the oracle: each run is held within 1.3× that bound
/// (in `assert_recovers`) and, as a guard, 2.5× the oracle.
#[test]
#[ignore = "four scenarios, a minute in the test profile; see TESTING.md"]
fn each_effect_alone_is_recovered() {
    for (keep, geometry, oracle) in [
        (&["coils"][..], GeometryUnknowns::Surveyed, 1.3),
        (&["survey"], GeometryUnknowns::Positions, 2.5),
        (&["offsets"], GeometryUnknowns::All, 2.5),
        (&["floor"], GeometryUnknowns::Surveyed, 1.3),
    ] {
        let scenario = office_real_with(keep);
        let config = rig::sim::host_config(&scenario.host_view());
        for seed in [3u64, 4] {
            let r = run(&scenario, &config, seed, true);
            let what = format!("{keep:?} seed {seed}");
            assert_eq!(kept(&r), geometry, "{what}");
            assert_recovers(&r, &what, oracle);
        }
    }
}

#[test]
#[ignore = "two office runs, a minute in the test profile; see TESTING.md"]
fn office_with_the_room_model_estimates_no_room() {
    let scenario = Scenario::office().expect("office");
    let config = rig::sim::host_config(&scenario.host_view());
    assert!(!config.names_a_room());
    for seed in [1u64, 2] {
        let dipole = run(&scenario, &config, seed, false);
        let room = run(&scenario, &config, seed, true);
        let (p, a) = (room.room.0 / dipole.room.0, room.room.1 / dipole.room.1);
        eprintln!("office seed {seed}: room / dipole joint {p:.4}× {a:.4}×");
        // The lab has no survey error and concentric coils: the tests hold
        // every position and coil centre, and the room-aware calibration is
        // the dipole joint's to the digits the README prints.
        assert_eq!(kept(&room), GeometryUnknowns::Surveyed, "seed {seed}");
        assert!(
            (p - 1.0).abs() < 0.01 && (a - 1.0).abs() < 0.01,
            "seed {seed}: room {:?} vs dipole {:?}",
            room.room,
            dipole.room
        );
        assert_eq!(room.room.2, dipole.room.2, "seed {seed}: poses passing χ²");
        // In the fit with every unknown, each estimated correction and
        // offset is zero within its uncertainty, and so is each sensor's
        // set of coil centres taken together.
        let selection = room
            .calibration
            .room
            .as_ref()
            .unwrap()
            .selection
            .as_ref()
            .unwrap();
        for (s, chi2) in selection.all.iter().zip(&selection.all_centres_chi2) {
            for i in 0..3 {
                assert!(
                    s.correction_m[i].abs() <= 3.0 * s.position_sigma_m[i],
                    "seed {seed}: δ {} ± {}",
                    s.correction_m,
                    s.position_sigma_m
                );
                for k in 0..3 {
                    assert!(
                        s.coil_offsets_m[k][i].abs() <= 3.0 * s.coil_offsets_sigma_m[k][i],
                        "seed {seed}: offsets {:?} ± {:?}",
                        s.coil_offsets_m,
                        s.coil_offsets_sigma_m
                    );
                }
            }
            // χ²₉ beyond 33.7 has p = 1e-4.
            assert!(
                *chi2 < 33.7,
                "seed {seed}: sensor {}: χ² {chi2:.1}",
                s.address
            );
        }
    }
}

#[test]
#[ignore = "six office-real runs, minutes in the test profile; see TESTING.md"]
fn a_ceiling_rig_toml_does_not_name_is_flagged() {
    let text = office_real_text()
        + "\n[[conductor]]\nplane_z_m = 3.05\nconductivity_s_per_m = 4.0\nside = \"above\"\n";
    let scenario = scenario(&text, "office-real-ceiling.toml");
    let named = rig::sim::host_config(&scenario.host_view());
    assert_eq!(named.conductors.len(), 2);
    let mut floor_only = named.clone();
    floor_only.conductors.retain(|c| c.plane_z_m < 1.0);
    // A room model that cannot fit searches its iterations out: minutes in
    // the test profile.
    for seed in [5u64, 6] {
        let unknown = run(&scenario, &floor_only, seed, true);
        assert!(
            unknown.chi2.2 < 1e-6,
            "seed {seed}: the floor-only model passes χ², {:?}",
            unknown.chi2
        );
        let dipole = run(&scenario, &floor_only, seed, false);
        assert!(dipole.chi2.2 < 1e-6, "seed {seed}: {:?}", dipole.chi2);
        let known = run(&scenario, &named, seed, true);
        assert_recovers(&known, &format!("ceiling named, seed {seed}"), 2.5);
    }
}

/// Each sensor's coil centres against the lab's, in units of their σ.
fn diagnose(scenario: &Scenario, file: &calib::CalibrationFile) {
    use nalgebra::Vector3;
    for s in &scenario.sensors {
        let Some(c) = file.sensor(s.address) else {
            continue;
        };
        let (Some(p), Some(o), Some(ps), Some(os)) = (
            c.position_m,
            c.coil_offsets_m,
            c.position_sigma_m,
            c.coil_offsets_sigma_m,
        ) else {
            continue;
        };
        let r = s.rotation();
        let line: Vec<String> = (0..3)
            .map(|i| {
                let est = Vector3::from(p) + r * Vector3::from(o[i]);
                let tru = s.position_m + r * s.coil_offsets_m[i];
                format!("{:.2} mm", (est - tru).norm() * 1e3)
            })
            .collect();
        eprintln!(
            "sensor {}: centres off by {:?}; σ position {:.2?} mm, σ offsets {:.2?} mm; δ {:.2?} mm (survey err {:.2?})",
            s.address,
            line,
            ps.map(|x| x * 1e3),
            os.map(|v| v.map(|x| x * 1e3)),
            (Vector3::from(p) - s.surveyed_position_m()).map(|x| x * 1e3),
            (s.surveyed_position_m() - s.position_m).map(|x| x * 1e3),
        );
    }
    for c in &file.conductors {
        eprintln!(
            "conductor {} {:?}: p = {:?} ± {:?}",
            c.plane_z_m, c.side, c.p_m, c.p_sigma_m
        );
    }
    let truth = scenario.room_model();
    for c in &truth.conductors {
        eprintln!("true conductor {}: p = {}", c.plane_z_m, c.p_m);
    }
}
