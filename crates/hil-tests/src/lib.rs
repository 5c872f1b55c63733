//! Hardware-in-the-loop suite: the rig's capture path against the virtual
//! lab served on pseudo-terminals (`fixtures::serve`) and against recorded
//! transcripts, and against real instruments where their ports are named by
//! environment variables (see TESTING.md). This library holds what the
//! tests share: starting a lab, running a capture exactly as `rig
//! capture-*` does, and reading what it wrote.

use fixtures::faults::Faults;
use fixtures::scenario::Scenario;
use fixtures::serve::ServeOptions;
use lab::capture::commands::run_capture;
use lab::capture::progress::Quiet;
use lab::capture::{CaptureError, CaptureRequest, CaptureSummary, LinkMode};
use lab::config::RigConfig;
use localize::capture::{Capture, CaptureKind};
use rig::serve::ServedLab;
use std::path::{Path, PathBuf};

/// The office of the paper.
pub fn office() -> Scenario {
    Scenario::office().expect("the shipped office scenario loads")
}

/// Serves `scenario` at full speed (no modelled waiting) with `faults`.
pub fn lab(scenario: &Scenario, dir: &Path, faults: Faults) -> ServedLab {
    let mut options = ServeOptions::new(scenario.seed());
    options.speed = 0.0;
    options.faults = faults;
    rig::serve::start(scenario, dir, options).expect("the virtual lab starts")
}

/// A capture request.
pub fn request(kind: CaptureKind, out: PathBuf, points: Option<u32>) -> CaptureRequest {
    CaptureRequest {
        kind,
        out,
        points,
        resume: false,
        calibration: None,
    }
}

/// Runs a capture through the serial ports of `config`.
// The error is rig's own, as `rig capture-*` returns it.
#[allow(clippy::result_large_err)]
pub fn capture(config: &RigConfig, req: &CaptureRequest) -> Result<CaptureSummary, CaptureError> {
    run_capture(config, &LinkMode::Serial, req, &mut Quiet)
}

/// Reads a capture that must be whole.
pub fn read(path: &Path) -> Capture {
    let (c, warnings) = Capture::read(path).expect("the capture reads");
    assert!(warnings.is_empty(), "{warnings:?}");
    c
}

/// The ks of a capture, in file order.
pub fn ks(c: &Capture) -> Vec<u32> {
    c.records.iter().map(|r| r.k).collect()
}

/// Every record holds every configured sensor exactly once, a reference
/// and no mark of missing sensors.
pub fn assert_whole(c: &Capture, config: &RigConfig) {
    let bad = rig::faults_report::not_whole(c, config);
    assert!(bad.is_empty(), "points not whole: {bad:?}");
}

/// The values of two captures (sensor readings, references) are identical
/// point by point: the virtual lab draws every value from per-point,
/// per-sensor streams, so a value measured under faults equals the
/// fault-free one (`b`).
pub fn assert_same_readings(a: &Capture, b: &Capture) {
    assert_eq!(ks(a), ks(b));
    let d = rig::faults_report::differences(b, a);
    assert!(d.is_empty(), "values never measured: {d:?}");
}
