//! Tracking in the rig: `rig track` follows the TX live ([`live`]), and
//! `rig localize --filter` and `--smooth` run the tracker of
//! `localize::track` over a capture, with the localizer the point-by-point
//! fit would use (the same G, weights and room).

pub mod live;

use crate::config::RigConfig;
use crate::pipeline::{self, PipelineError};
use anyhow::Context;
use calib::CalibrationFile;
use localize::capture::Capture;
use localize::poses_csv::PoseRow;
use localize::track::{TrackOutput, settings_for, track_capture_with};
use std::path::PathBuf;

/// `rig localize --filter` or `--smooth`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tracked {
    /// The fixed-interval smoother after the filter.
    pub smooth: bool,
    /// The time between points where the capture records none, s.
    pub interval_s: f64,
}

/// `rig track`.
#[derive(Debug)]
pub struct TrackCommandRequest {
    pub config: PathBuf,
    pub calibration: PathBuf,
    /// JSON lines; `None`: standard output.
    pub out: Option<PathBuf>,
    /// Serve OpenIGTLink on this TCP port (0: any free port).
    pub igtl_port: Option<u16>,
    pub capture: Option<PathBuf>,
    pub epochs: Option<u32>,
    pub duration_s: Option<f64>,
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

/// `rig track`.
pub fn command(a: &TrackCommandRequest) -> anyhow::Result<()> {
    let config = RigConfig::read(&a.config)?;
    let calibration = CalibrationFile::read_without_covariances(&a.calibration)?;
    let igtl = a
        .igtl_port
        .map(|port| {
            igtl::server::Server::bind(&format!("0.0.0.0:{port}"))
                .with_context(|| format!("cannot serve OpenIGTLink on port {port}"))
        })
        .transpose()?;
    if let Some(s) = &igtl {
        eprintln!("OpenIGTLink: serving TRANSFORM \"TX\" on {}", s.address());
    }
    let req = live::TrackRequest {
        out: a.out.clone(),
        capture: a.capture.clone(),
        calibration: Some(calibration),
        igtl,
        epochs: a.epochs,
        duration_s: a.duration_s,
        stop: Default::default(),
        status_line: std::io::IsTerminal::is_terminal(&std::io::stderr()),
    };
    let s = live::track(&config, &crate::capture::LinkMode::Serial, &req, true)
        .context("the track stopped")?;
    eprintln!(
        "{} epochs in {:.1} s: {:.2} Hz (the radio allows {:.2} Hz), median latency {:.3} ms; {} ok, {} partial, {} lost; {} re-acquisitions, {} node reboots, {} settings re-applied, {} re-triggers, {} radio retries, {} readings left out for their timing, {} OpenIGTLink messages dropped",
        s.epochs,
        s.elapsed_s,
        s.rate_hz(),
        1.0 / s.radio_epoch_s,
        s.median_latency_ms(),
        s.ok,
        s.partial,
        s.lost,
        s.reacquisitions.len(),
        s.node_reboots,
        s.settings_lost,
        s.retriggers,
        s.radio_retries,
        s.untimed,
        s.igtl_dropped
    );
    for r in &s.reacquisitions {
        eprintln!(
            "  lost at {:.2} s, found at {:.2} s after {} searches",
            r.lost_at_s, r.found_at_s, r.searches
        );
    }
    Ok(())
}
