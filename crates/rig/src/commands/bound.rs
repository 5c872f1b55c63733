//! `rig bound`: the Cramér-Rao bound at every point of a capture.

use crate::inputs::{read_calibration, read_capture_for, read_config, read_truth};
use anyhow::Result;
use calib::CalibrationFile;
use lab::pipeline;
use std::path::PathBuf;

#[derive(Debug)]
pub struct BoundRequest {
    pub config: PathBuf,
    pub capture: PathBuf,
    pub truth: Option<PathBuf>,
    pub calibration: Option<PathBuf>,
    pub json: bool,
}

pub(super) fn run(a: &BoundRequest) -> Result<()> {
    let config = read_config(&a.config)?;
    let capture = read_capture_for(&a.capture, &config, &a.config)?;
    let truth = read_truth(a.truth.as_deref(), &capture, &a.capture)?;
    let calibration = a
        .calibration
        .as_deref()
        .map(|path| read_calibration(path, &config, &a.config, CalibrationFile::read))
        .transpose()?;
    // A room-aware calibration's bound is the room's, with every estimate's
    // uncertainty; any other's is model.md's point dipole.
    let room = match &calibration {
        Some(c) => pipeline::room_bound(&config, &capture, truth.as_ref(), c)?,
        None => None,
    };
    let b = match room {
        Some(b) => b,
        None => pipeline::bound(&config, &capture, truth.as_ref(), calibration.as_ref())?,
    };
    if let (Some(c), Some(path)) = (&calibration, &a.calibration) {
        if c.holds_room_estimates() && c.room_covariance.is_none() {
            eprintln!(
                "note: {} has room estimates but no [room_covariance]: these bounds are the point dipole's at the surveyed positions with its G covariance alone",
                path.display()
            );
        }
    }
    if a.json {
        println!("{}", serde_json::to_string(&b)?);
    } else {
        print!("{}", crate::report::bound_lines(&b));
    }
    Ok(())
}
