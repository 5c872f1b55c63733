//! The oracle (room.md, "The oracle"): the virtual lab's own truth written
//! as a calibration file, `true-calibration.toml` beside the truth files:
//! every sensor's true G, its true position and coil centres, and each
//! conductor's true depth p. `rig localize` reads it like any calibration;
//! localizing with it is the best any calibration can do on a capture, so
//! every room-aware accuracy figure is held against it.

use anyhow::{Context, Result};
use calib::file::{CalibrationFile, ConductorCalibration, SensorCalibration};
use fixtures::scenario::Scenario;
use std::path::{Path, PathBuf};

/// The oracle's file name.
pub const TRUE_CALIBRATION: &str = "true-calibration.toml";

/// The scenario's truth as a calibration (`method = "oracle"`).
pub fn true_calibration(scenario: &Scenario) -> CalibrationFile {
    let sensors = scenario
        .sensors
        .iter()
        .map(|s| SensorCalibration {
            position_m: Some(s.position_m.into()),
            coil_offsets_m: Some(s.coil_offsets_m.map(Into::into)),
            ..SensorCalibration::new(s.address, &scenario.true_g(s), 0.0, 0)
        })
        .collect();
    let mut file = CalibrationFile::new("oracle", sensors);
    file.conductors = scenario
        .room_model()
        .conductors
        .iter()
        .map(|c| ConductorCalibration {
            plane_z_m: c.plane_z_m,
            side: c.side,
            p_m: [c.p_m.re, c.p_m.im],
            p_sigma_m: None,
        })
        .collect();
    file
}

/// Write [`true_calibration`] into `dir`.
pub fn write_true_calibration(scenario: &Scenario, dir: &Path) -> Result<PathBuf> {
    let path = dir.join(TRUE_CALIBRATION);
    true_calibration(scenario)
        .write(&path)
        .with_context(|| format!("cannot write the oracle {}", path.display()))?;
    Ok(path)
}
