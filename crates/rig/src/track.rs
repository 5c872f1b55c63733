//! `rig track`: the TX followed live through the instruments
//! (`lab::track::live`), poses written as JSON lines and served over
//! OpenIGTLink.

use anyhow::Context;
use calib::CalibrationFile;
use lab::capture::CaptureError;
use lab::config::RigConfig;
use lab::track::live;
use std::path::PathBuf;

/// `rig track`.
#[derive(Debug)]
pub struct TrackCommandRequest {
    pub config: PathBuf,
    pub calibration: PathBuf,
    /// JSON lines; `None`: standard output.
    pub out: Option<PathBuf>,
    /// Replace `out` if it exists.
    pub force: bool,
    /// Serve OpenIGTLink on this TCP port (0: any free port).
    pub igtl_port: Option<u16>,
    pub capture: Option<PathBuf>,
    pub epochs: Option<u32>,
    pub duration_s: Option<f64>,
}

/// `rig track`.
pub fn command(a: &TrackCommandRequest) -> anyhow::Result<()> {
    if let Some(out) = &a.out {
        crate::inputs::refuse_to_overwrite(out, a.force)?;
    }
    let config = RigConfig::read(&a.config)?;
    let calibration = crate::inputs::read_calibration(
        &a.calibration,
        &config,
        &a.config,
        CalibrationFile::read_without_covariances,
    )?;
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
    let s = live::track(&config, &lab::capture::LinkMode::Serial, &req, true).map_err(|e| {
        let context = match e {
            CaptureError::Setup(_) | CaptureError::Exists { .. } => "the track did not start",
            _ => "the track stopped",
        };
        anyhow::Error::new(e).context(context)
    })?;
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
