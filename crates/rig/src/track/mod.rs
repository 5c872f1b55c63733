//! Tracking in the rig: `rig track` follows the TX live ([`live`]), and
//! `rig localize --filter` and `--smooth` run the tracker of
//! `localize::track` over a capture, with the localizer the point-by-point
//! fit would use (the same G, weights and room).

pub mod live;

use crate::cli::{LocalizeArgs, TrackArgs};
use crate::config::RigConfig;
use crate::pipeline::{self, PipelineError};
use anyhow::Context;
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

/// `rig track`.
pub fn command(a: &TrackArgs) -> anyhow::Result<()> {
    let config = RigConfig::read(&a.config)?;
    let calibration = CalibrationFile::read(&a.calibration)?;
    let igtl = a
        .igtl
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
