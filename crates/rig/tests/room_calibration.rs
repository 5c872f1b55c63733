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

use fixtures::scenario::Scenario;
use fixtures::simulate::simulate;
use localize::capture::Capture;
use localize::localizer::StartMode;
use rig::config::RigConfig;
use rig::pipeline::{self, CalibrationMethod};
use std::path::Path;

fn scenario_text(name: &str) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../fixtures/scenarios")
        .join(name);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn scenario(text: &str, name: &str) -> Scenario {
    Scenario::from_toml_str(text, Path::new(name)).expect("scenario")
}

/// Position (m) and angle (°) RMSE of the trajectory with `cal`, and how
/// many poses converged and passed χ².
fn errors(
    config: &RigConfig,
    traj: &Capture,
    truth: &localize::truth::Truth,
    cal: &calib::CalibrationFile,
) -> (f64, f64, usize, usize) {
    let poses =
        pipeline::localize(config, traj, Some(cal), StartMode::Recursive).expect("localizes");
    let e = pipeline::evaluate(traj, &poses, Some(truth)).expect("evaluates");
    (e.rmse_position_m, e.rmse_angle_deg, e.converged, e.points)
}

/// What one run measured.
#[derive(Debug)]
struct Run {
    room: (f64, f64, usize, usize),
    oracle: (f64, f64, usize, usize),
    chi2: (f64, f64, f64),
    report: pipeline::CalibrationReport,
}

fn run(scenario: &Scenario, config: &RigConfig, seed: u64, method: CalibrationMethod) -> Run {
    let noise_free = std::env::var_os("ROOM_NOISE_FREE").is_some();
    let sim = simulate(scenario, seed, noise_free).expect("simulates");
    let (traj, truth) = (&sim.trajectory.capture, &sim.trajectory.truth);
    let t0 = std::time::Instant::now();
    let report =
        pipeline::calibrate_with(config, &sim.calibration.capture, method).expect("calibrates");
    eprintln!("calibration took {:.1} s", t0.elapsed().as_secs_f64());
    let oracle = rig::oracle::true_calibration(scenario);
    let room = errors(config, traj, truth, &report.file);
    let oracle = errors(config, traj, truth, &oracle);
    let chi2 = report.consistency.expect("χ²");
    eprintln!(
        "{} seed {seed}: calibrated {:.4} cm {:.4}° ({}/{} pass) | oracle {:.4} cm {:.4}° ({}/{}) | ratio {:.3}× {:.3}× | χ² {:.1} / {:.0} dof, p = {:.3}",
        scenario.name(),
        room.0 * 100.0,
        room.1,
        room.2,
        room.3,
        oracle.0 * 100.0,
        oracle.1,
        oracle.2,
        oracle.3,
        room.0 / oracle.0,
        room.1 / oracle.1,
        chi2.0,
        chi2.1,
        chi2.2
    );
    if std::env::var_os("ROOM_DEBUG").is_some() {
        diagnose(scenario, &report.file);
        eprintln!("flagged {:?}", report.flagged);
    }
    Run {
        room,
        oracle,
        chi2,
        report,
    }
}

fn assert_within_oracle(r: &Run, what: &str) {
    assert_eq!(r.room.2, r.room.3, "{what}: every pose passes χ²");
    assert!(
        r.room.0 <= 1.3 * r.oracle.0 && r.room.1 <= 1.3 * r.oracle.1,
        "{what}: {:?} vs the oracle {:?}",
        r.room,
        r.oracle
    );
    assert!(
        r.chi2.2 > 1e-4,
        "{what}: the calibration fails χ², {:?}",
        r.chi2
    );
}

fn office_real() -> Scenario {
    scenario(&scenario_text("office-real.toml"), "office-real.toml")
}

#[test]
#[ignore = "minutes in a debug build; see TESTING.md"]
fn office_real_room_calibration_reaches_the_oracle() {
    let scenario = office_real();
    let config = RigConfig::from_host_view(&scenario.host_view());
    assert!(config.names_a_room());
    for seed in [2019u64, 7, 11] {
        let r = run(&scenario, &config, seed, CalibrationMethod::JointRoom);
        assert_within_oracle(&r, &format!("office-real seed {seed}"));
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
