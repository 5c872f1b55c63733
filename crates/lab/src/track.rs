//! Tracking over the lab: live ([`live`]: the nodes triggered and read
//! epoch after epoch) and over a capture (the tracker of `localize::track`
//! with the localizer the point-by-point fit would use: the same G,
//! weights and room).

pub mod live;

use crate::config::RigConfig;
use crate::pipeline::{self, PipelineError};
use calib::CalibrationFile;
use localize::capture::Capture;
use localize::poses_csv::PoseRow;
use localize::track::{TrackOutput, settings_for, track_capture_with};

/// `rig localize --filter` or `--smooth`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tracked {
    /// The fixed-interval smoother after the filter.
    pub smooth: bool,
    /// The time between points where the capture records none, s.
    pub interval_s: f64,
}

/// The capture's poses from the filter, or from the smoother.
pub fn localize_tracked(
    config: &RigConfig,
    capture: &Capture,
    calibration: Option<&CalibrationFile>,
    args: &Tracked,
) -> Result<Vec<PoseRow>, PipelineError> {
    let localizer = pipeline::localizer(config, calibration)?;
    let output = if args.smooth {
        TrackOutput::Smoothed
    } else {
        TrackOutput::Filtered
    };
    // The smoother takes milliseconds an epoch: a bar on a terminal, a
    // line every tenth elsewhere.
    let bar = (args.smooth && std::io::IsTerminal::is_terminal(&std::io::stderr())).then(|| {
        let bar = indicatif::ProgressBar::new(capture.records.len() as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "smoothing {bar:30} {pos}/{len} epochs, {per_sec}, {eta} left",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        bar
    });
    let mut tenth = 0;
    let rows = track_capture_with(
        &localizer,
        capture,
        settings_for(&localizer),
        args.interval_s,
        output,
        &mut |done, total| match &bar {
            Some(bar) => bar.set_position(done as u64),
            None if args.smooth && total >= 1000 && done * 10 >= (tenth + 1) * total => {
                tenth = done * 10 / total;
                eprintln!("smoothing: {done} of {total} epochs");
            }
            None => {}
        },
    )?;
    if let Some(bar) = bar {
        bar.finish_and_clear();
    }
    Ok(rows)
}
