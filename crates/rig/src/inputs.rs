//! Reading the rig's inputs, shared by the commands: rig.toml, captures
//! (their warnings to stderr) and the prism labels a capture left open.

use anyhow::Result;
use lab::config::RigConfig;
use localize::capture::Capture;
use std::path::Path;

/// Rounds of calibrating and relabelling at most.
pub const LABEL_ROUNDS: u32 = 8;

/// Where a capture through the instruments left the prism labelling of
/// some points open (a symmetric mount), decides it by the field
/// (`calib::host::resolve_labels`) before calibrating.
pub fn resolve_labels(config: &RigConfig, capture: &mut Capture) -> Result<()> {
    let calib::host::Labelling { open, swapped } =
        calib::host::resolve_labels(&config.host(), capture, LABEL_ROUNDS)?;
    if open > 0 {
        eprintln!(
            "note: {open} points had two possible prism labellings; {swapped} were swapped to the one the field fits"
        );
    }
    Ok(())
}

/// Read a capture, printing any warning (a torn last line) to stderr.
pub fn read_capture(path: &Path) -> Result<Capture> {
    let (capture, warnings) = Capture::read(path)?;
    for w in warnings {
        eprintln!("warning: {w}");
    }
    Ok(capture)
}

pub fn read_config(path: &Path) -> Result<RigConfig> {
    Ok(RigConfig::read(path)?)
}
