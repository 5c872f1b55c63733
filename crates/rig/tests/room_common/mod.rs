//! Test helpers of the room-aware calibrations' integration tests
//! (room_calibration, room_selfcal).

use localize::Pose;
use localize::capture::{Capture, CaptureRecord};
use localize::localizer::StartMode;
use localize::truth::Truth;
use rig::config::RigConfig;
use rig::pipeline;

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
pub fn true_poses<'a>(traj: &'a Capture, truth: &Truth) -> Vec<(&'a CaptureRecord, Pose)> {
    traj.records
        .iter()
        .zip(&truth.points)
        .map(|(record, point)| {
            assert_eq!(record.k, point.k);
            (record, point.pose())
        })
        .collect()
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
