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
    for path in crate::experiment::SimulatedFiles::in_dir(&a.out).all() {
        crate::inputs::refuse_to_overwrite(path, a.force)?;
    }
    let files = crate::experiment::simulate_into(&a.scenario, &a.out, a.seed, a.noise_free)?;
    let names: Vec<String> = files
        .all()
        .iter()
        .map(|p| p.display().to_string())
        .collect();
    println!("wrote {}", names.join(", "));
    Ok(())
}
