//! `rig calibrate`: every sensor's G from a calibration capture (eq. 36),
//! by the paper's method, the joint calibration or the self-calibration.

use super::Model;
use crate::inputs::{read_capture_for, read_config, refuse_to_overwrite, resolve_labels};
use crate::report::calibration_summary;
use anyhow::Result;
use lab::pipeline::{self, CalibrationMethod};
use std::path::PathBuf;

#[derive(Debug)]
pub struct CalibrateRequest {
    pub config: PathBuf,
    pub capture: PathBuf,
    pub out: PathBuf,
    /// Replace `out` if it exists.
    pub force: bool,
    pub method: Method,
}

/// The method as asked; where no model was chosen, rig.toml's room decides.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    Paper,
    Joint { model: Option<Model> },
    SelfCal { anchors: bool, model: Option<Model> },
}

impl Method {
    /// The method for a rig.toml that does (`room`) or does not name a room.
    fn resolve(self, room: bool) -> CalibrationMethod {
        match self {
            Method::Paper => CalibrationMethod::Paper,
            Method::Joint {
                model: Some(Model::Room),
            } => CalibrationMethod::JointRoom,
            Method::Joint { model: None } if room => CalibrationMethod::JointRoom,
            Method::Joint { .. } => CalibrationMethod::Joint,
            Method::SelfCal {
                model: Some(Model::Room),
                ..
            } => CalibrationMethod::SelfCalRoom,
            Method::SelfCal {
                anchors: false,
                model: None,
            } if room => CalibrationMethod::SelfCalRoom,
            Method::SelfCal { anchors, .. } => CalibrationMethod::SelfCal { anchors },
        }
    }
}

pub(super) fn run(a: &CalibrateRequest) -> Result<()> {
    refuse_to_overwrite(&a.out, a.force)?;
    let config = read_config(&a.config)?;
    let mut capture = read_capture_for(&a.capture, &config, &a.config)?;
    resolve_labels(&config, &mut capture)?;
    let method = a.method.resolve(config.names_a_room());
    let report = pipeline::calibrate_with(&config, &capture, method)?;
    report.file.write(&a.out)?;
    let bound = report
        .room_calibration
        .as_ref()
        .and_then(|c| pipeline::room_calibration_bound(&config, &capture, c))
        .or_else(|| pipeline::calibration_bound(&config, &capture, &report.file));
    print!("{}", calibration_summary(&report, bound.as_ref()));
    println!("wrote {}", a.out.display());
    // The file is the lab's to judge: it is written, and the verdict (also
    // in its [consistency] table) says loudly why its model fails.
    if report.diagnosis.as_ref().is_some_and(|d| !d.passed) {
        eprintln!(
            "warning: the joint calibration fails its χ² test: its G does not explain the data to the noise, and localizing with {} will say so for every pose; the verdict above says where the residual sits and why",
            a.out.display()
        );
    }
    Ok(())
}
