//! Reading the rig's inputs, shared by the commands: rig.toml, captures
//! (their warnings to stderr) and the prism labels a capture left open.

use anyhow::Result;
use calib::CalibrationFile;
use lab::config::RigConfig;
use localize::capture::Capture;
use localize::truth::Truth;
use std::path::Path;

/// Rounds of calibrating and relabelling at most.
pub const LABEL_ROUNDS: u32 = 8;

/// Where a capture through the instruments left the prism labelling of
/// some points open (a symmetric mount), decides it by the field
/// (`calib::host::resolve_labels`) before calibrating.
pub fn resolve_labels(config: &RigConfig, capture: &mut Capture) -> Result<()> {
    let calib::host::Labelling { open, swapped } =
        calib::host::resolve_labels(&config.host(), capture, LABEL_ROUNDS)?;
    if open > 0 {
        eprintln!(
            "note: {open} points had two possible prism labellings; {swapped} were swapped to the one the field fits"
        );
    }
    Ok(())
}

/// Read a capture, printing any warning (a torn last line) to stderr.
pub fn read_capture(path: &Path) -> Result<Capture> {
    let (capture, warnings) = Capture::read(path)?;
    for w in warnings {
        eprintln!("warning: {w}");
    }
    Ok(capture)
}

/// [`read_capture`], checked against the rig.toml it will be processed
/// with (`lab::belongs`).
pub fn read_capture_for(path: &Path, config: &RigConfig, config_path: &Path) -> Result<Capture> {
    let capture = read_capture(path)?;
    lab::belongs::capture_with_config(
        &capture.header,
        &path.display(),
        config,
        &config_path.display(),
    )?;
    Ok(capture)
}

pub fn read_config(path: &Path) -> Result<RigConfig> {
    Ok(RigConfig::read(path)?)
}

/// Read a calibration file by `read` and check that it belongs with
/// rig.toml (`lab::belongs`).
pub fn read_calibration<E>(
    path: &Path,
    config: &RigConfig,
    config_path: &Path,
    read: impl FnOnce(&Path) -> Result<CalibrationFile, E>,
) -> Result<CalibrationFile>
where
    E: std::error::Error + Send + Sync + 'static,
{
    let calibration = read(path)?;
    lab::belongs::calibration_with_config(
        &calibration,
        &path.display(),
        config,
        &config_path.display(),
    )?;
    Ok(calibration)
}

/// Read a truth file, where given, and check that it is the capture's.
pub fn read_truth(
    path: Option<&Path>,
    capture: &Capture,
    capture_path: &Path,
) -> Result<Option<Truth>> {
    let Some(path) = path else { return Ok(None) };
    let truth = Truth::read(path)?;
    lab::belongs::truth_with_capture(&truth, &path.display(), capture, &capture_path.display())?;
    Ok(Some(truth))
}

/// An output that exists is refused unless `--force` says to replace it:
/// a result a person may still need is never written over quietly.
pub fn refuse_to_overwrite(path: &Path, force: bool) -> Result<()> {
    if path.exists() && !force {
        anyhow::bail!(
            "{} exists: rig does not write over it (--force replaces it)",
            path.display()
        );
    }
    Ok(())
}
