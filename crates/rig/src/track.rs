//! Tracking in the rig: `rig localize --filter` and `--smooth` run the
//! tracker of `localize::track` over a capture, with the localizer the
//! point-by-point fit would use (the same G, weights and room).

use crate::cli::LocalizeArgs;
use crate::config::RigConfig;
use crate::pipeline::{self, PipelineError};
use calib::CalibrationFile;
use localize::capture::Capture;
use localize::poses_csv::PoseRow;
use localize::track::{TrackOutput, settings_for, track_capture};

/// The capture's poses from the filter, or from the smoother.
pub fn localize_tracked(
    config: &RigConfig,
    capture: &Capture,
    calibration: Option<&CalibrationFile>,
    args: &LocalizeArgs,
) -> Result<Vec<PoseRow>, PipelineError> {
    let localizer = pipeline::localizer(config, calibration)?;
    let output = if args.smooth {
        TrackOutput::Smoothed
    } else {
        TrackOutput::Filtered
    };
    Ok(track_capture(
        &localizer,
        capture,
        settings_for(&localizer),
        args.interval_s,
        output,
    )?)
}
