//! `rig simulate`: a scenario simulated offline into a folder.

use anyhow::Result;
use std::path::PathBuf;

#[derive(Debug)]
pub struct SimulateRequest {
    pub scenario: PathBuf,
    pub out: PathBuf,
    pub seed: Option<u64>,
    pub noise_free: bool,
    /// Replace the files of an earlier simulation in `out`.
    pub force: bool,
}

pub(super) fn run(a: &SimulateRequest) -> Result<()> {
    let f = crate::experiment::SimulatedFiles::in_dir(&a.out);
    for path in [
        &f.config,
        &f.calibration,
        &f.trajectory,
        &f.calibration_truth,
        &f.trajectory_truth,
        &f.true_calibration,
    ] {
        crate::inputs::refuse_to_overwrite(path, a.force)?;
    }
    let files = crate::experiment::simulate_into(&a.scenario, &a.out, a.seed, a.noise_free)?;
    println!(
        "wrote {}, {}, {}, {}, {}, {}",
        files.config.display(),
        files.calibration.display(),
        files.trajectory.display(),
        files.calibration_truth.display(),
        files.trajectory_truth.display(),
        files.true_calibration.display()
    );
    Ok(())
}
