//! Test helpers of the room-aware calibrations' integration tests
//! (room_calibration, room_selfcal).

use fixtures::scenario::Scenario;
use lab::config::RigConfig;
use lab::pipeline;
use localize::Pose;
use localize::capture::{Capture, CaptureRecord};
use localize::localizer::StartMode;
use localize::truth::Truth;
use std::path::Path;

/// Position (m) and angle (°) RMSE of the trajectory with `cal`, and how
/// many poses converged and passed χ², of how many.
pub fn errors(
    config: &RigConfig,
    traj: &Capture,
    truth: &Truth,
    cal: &calib::CalibrationFile,
) -> (f64, f64, usize, usize) {
    let poses =
        pipeline::localize(config, traj, Some(cal), StartMode::Recursive).expect("localizes");
    let e = pipeline::evaluate(traj, &poses, Some(truth)).expect("evaluates");
    (e.rmse_position_m, e.rmse_angle_deg, e.converged, e.points)
}

/// Each trajectory record with its true pose.
fn true_poses<'a>(traj: &'a Capture, truth: &Truth) -> Vec<(&'a CaptureRecord, Pose)> {
    traj.records
        .iter()
        .zip(&truth.points)
        .map(|(record, point)| {
            assert_eq!(record.k, point.k);
            (record, point.pose())
        })
        .collect()
}

/// The RMS over the trajectory's true poses of the room-aware bound with
/// the calibration's uncertainty and the ADC floors of the paths each
/// reading took, as `rig bound` weighs them (position m, angle °); `None`
/// where the calibration has no room.
pub fn room_bound(
    config: &RigConfig,
    traj: &Capture,
    truth: &Truth,
    cal: &calib::joint::JointCalibration,
) -> Option<(f64, f64)> {
    pipeline::room_bound_at(config, &true_poses(traj, truth), cal, "truth").map(|b| {
        (
            b.calibrated_rmse_position_m.expect("position"),
            b.calibrated_rmse_angle_deg.expect("angle"),
        )
    })
}

/// The trajectory's poses of [`errors`] pass their χ² test: at its
/// false-alarm rate the oracle itself fails up to two of 100, so three are
/// allowed.
pub fn assert_poses_pass(e: (f64, f64, usize, usize), what: &str) {
    assert!(e.2 + 3 >= e.3, "{what}: {} of {} poses pass χ²", e.2, e.3);
}

/// The floor's depth `cal` estimated, against the lab's within 4σ.
pub fn assert_floor_depth(cal: &calib::joint::JointCalibration, scenario: &Scenario) {
    let est = &cal.room.as_ref().unwrap().conductors[0];
    let truth = scenario.room_model().conductors[0].p_m;
    assert!(
        (est.p_m.re - truth.re).abs() < 4.0 * est.p_sigma_m[0]
            && (est.p_m.im - truth.im).abs() < 4.0 * est.p_sigma_m[1],
        "p = {} ± {:?}, the lab's {truth}",
        est.p_m,
        est.p_sigma_m
    );
}

/// `file` written and read back as `rig localize` reads it, equal to what
/// was written and carrying every room estimate's σ.
pub fn written_and_read_back(file: &calib::CalibrationFile, name: &str) -> calib::CalibrationFile {
    let dir = std::env::temp_dir().join(format!("{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join("calibration.toml");
    file.write(&path).expect("writes");
    let read = calib::CalibrationFile::read(&path).expect("reads");
    std::fs::remove_dir_all(&dir).ok();
    assert_eq!(&read, file);
    assert!(
        read.sensors
            .iter()
            .all(|s| s.position_sigma_m.is_some() && s.coil_offsets_sigma_m.is_some())
    );
    assert!(read.conductors.iter().all(|c| c.p_sigma_m.is_some()));
    read
}

pub fn scenario_text(name: &str) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../fixtures/scenarios")
        .join(name);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

pub fn scenario(text: &str, name: &str) -> Scenario {
    Scenario::from_toml_str(text, Path::new(name)).expect("scenario")
}

pub fn office_real_text() -> String {
    scenario_text("office-real.toml")
}

pub fn office_real() -> Scenario {
    scenario(&office_real_text(), "office-real.toml")
}

/// office-real with only the effects `keep` names left: "coils" (the loop
/// TX and coils), "offsets", "survey", "floor".
pub fn office_real_with(keep: &[&str]) -> Scenario {
    let mut out = Vec::new();
    let mut in_conductor = false;
    let text = office_real_text();
    for line in text.lines() {
        let t = line.trim();
        if t.starts_with("[[conductor]]") {
            in_conductor = true;
        } else if t.starts_with('[') {
            in_conductor = false;
        }
        let drop = (in_conductor && !keep.contains(&"floor"))
            || ((t == "model = \"loop\"" || t == "coil_model = \"loop\"")
                && !keep.contains(&"coils"))
            || (t.starts_with("coil_offsets_m") && !keep.contains(&"offsets"))
            || (t.starts_with("survey_error_m") && !keep.contains(&"survey"));
        if !drop {
            out.push(line);
        }
    }
    scenario(
        &out.join("\n"),
        &format!("office-real-{}.toml", keep.join("-")),
    )
}
