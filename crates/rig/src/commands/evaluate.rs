//! `rig evaluate`: poses against the capture's references or the truth
//! (eq. 39-41).

use anyhow::Result;
use lab::pipeline;
use std::path::PathBuf;

#[derive(Debug)]
pub struct EvaluateRequest {
    pub capture: PathBuf,
    pub poses: PathBuf,
    pub truth: Option<PathBuf>,
    pub json: bool,
}

pub(super) fn run(a: &EvaluateRequest) -> Result<()> {
    let capture = crate::inputs::read_capture(&a.capture)?;
    let poses = localize::poses_csv::read(&a.poses)?;
    let truth = crate::inputs::read_truth(a.truth.as_deref(), &capture, &a.capture)?;
    let e = pipeline::evaluate(&capture, &poses, truth.as_ref())?;
    if a.json {
        println!("{}", serde_json::to_string(&e)?);
    } else {
        println!(
            "against the {}: position RMSE {:.4} cm (max {:.4} cm), angle RMSE {:.4}°, {} points, {} converged",
            e.against,
            e.rmse_position_m * 100.0,
            e.max_position_m * 100.0,
            e.rmse_angle_deg,
            e.points,
            e.converged
        );
    }
    Ok(())
}
