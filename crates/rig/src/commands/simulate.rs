//! `rig simulate`: a scenario simulated offline into a folder.

use anyhow::Result;
use std::path::PathBuf;

#[derive(Debug)]
pub struct SimulateRequest {
    pub scenario: PathBuf,
    pub out: PathBuf,
    pub seed: Option<u64>,
    pub noise_free: bool,
}

pub(super) fn run(a: &SimulateRequest) -> Result<()> {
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
