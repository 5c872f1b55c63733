//! `rig localize`: the TX at every point of a capture (eq. 38), each point
//! fitted alone, or the capture tracked by the filter or the smoother.

use super::Model;
use crate::inputs::{read_calibration, read_config, refuse_to_overwrite};
use anyhow::{Context, Result};
use calib::CalibrationFile;
use lab::belongs;
use lab::config::RigConfig;
use lab::pipeline;
use lab::track::Tracked;
use localize::localizer::StartMode;
use std::path::PathBuf;

#[derive(Debug)]
pub struct LocalizeRequest {
    pub config: PathBuf,
    pub capture: PathBuf,
    /// Without it the nominal G is used (the uncalibrated case).
    pub calibration: Option<PathBuf>,
    pub start: StartMode,
    /// `None`: the room where rig.toml names one, else the point dipole.
    pub model: Option<Model>,
    /// The filter or the smoother instead of a fit at each point.
    pub track: Option<Tracked>,
    pub out: PathBuf,
    /// Replace `out` if it exists.
    pub force: bool,
}

pub(super) fn run(a: &LocalizeRequest) -> Result<()> {
    refuse_to_overwrite(&a.out, a.force)?;
    let config = read_config(&a.config)?;
    // Parsed, fitted and formatted on every core (localize::batch).
    let threads = localize::batch::threads();
    let calibration = || {
        a.calibration
            .as_deref()
            .map(|path| {
                read_calibration(
                    path,
                    &config,
                    &a.config,
                    CalibrationFile::read_without_covariances,
                )
            })
            .transpose()
    };
    let with_model = |config: RigConfig, calibration| match a.model {
        Some(Model::Dipole) => pipeline::point_dipole_host(&config, calibration),
        _ => (config, calibration),
    };
    let (rows, csv) = if let Some(tracked) = &a.track {
        // The filter needs the whole capture in memory.
        let (capture, warnings) = localize::batch::read_capture(&a.capture, threads)?;
        for w in warnings {
            eprintln!("warning: {w}");
        }
        belongs::capture_with_config(
            &capture.header,
            &a.capture.display(),
            &config,
            &a.config.display(),
        )?;
        let calibration = calibration()?;
        let (config, calibration) = with_model(config, calibration);
        let rows = lab::track::localize_tracked(&config, &capture, calibration.as_ref(), tracked)?;
        let csv = localize::batch::poses_csv(&rows, threads);
        (rows, csv)
    } else {
        // Each record is parsed, fitted and formatted by one thread in one
        // pass. The header is checked first; the calibration is read while
        // the other threads read the first chunks, and its errors come
        // before the capture body's, as when one followed the other.
        let file = localize::batch::CaptureFile::open(&a.capture)?;
        belongs::capture_with_config(
            file.header(),
            &a.capture.display(),
            &config,
            &a.config.display(),
        )?;
        let make = || -> Result<localize::localizer::Localizer> {
            let calibration = calibration()?;
            let (config, calibration) = with_model(config.clone(), calibration);
            let mut localizer = pipeline::localizer(&config, calibration.as_ref())?;
            // Each fit stops within a thirtieth of its σ of the minimum,
            // not at the arithmetic's precision: the same poses to well
            // below their bound, in a third of the iterations.
            localizer.options = localize::solver::SolverOptions::statistical();
            Ok(localizer)
        };
        let done = file.localize_with(make, a.start, threads)??;
        for w in &done.warnings {
            eprintln!("warning: {w}");
        }
        (done.rows, done.csv)
    };
    std::fs::write(&a.out, csv).with_context(|| format!("writing {}", a.out.display()))?;
    let converged = rows.iter().filter(|r| r.converged).count();
    let dropped: usize = rows.iter().map(|r| r.sensors_dropped).sum();
    println!(
        "{} points, {} converged, {} sensor readings dropped (saturated); wrote {}",
        rows.len(),
        converged,
        dropped,
        a.out.display()
    );
    Ok(())
}
