//! A recorded virtual-lab session (`crates/fixtures/recordings/`) replayed
//! byte for byte through the same capture code: any byte the rig sends that
//! the recorded session did not is an error, a session that ends early is
//! an error, and the capture it produces must equal the recorded capture.
//! Re-record with `just record` (see TESTING.md) after a deliberate change
//! of the rig's traffic.

use hil_tests::*;
use lab::capture::LinkMode;
use lab::capture::commands::run_capture;
use lab::capture::progress::Quiet;
use lab::config::RigConfig;
use localize::capture::CaptureKind;
use std::path::PathBuf;

fn recording() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../fixtures/recordings/office-calibration-4")
}

#[test]
fn capture_calibration_replays_the_recorded_session_exactly() {
    let dir = recording();
    let config = RigConfig::read(&dir.join("rig.toml")).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("calibration.jsonl");
    let s = run_capture(
        &config,
        &LinkMode::Replay(dir.clone()),
        &request(CaptureKind::Calibration, out.clone(), Some(4)),
        &mut Quiet,
    )
    .unwrap();
    assert_eq!(s.written, 4);
    let replayed = read(&out);
    let recorded = read(&dir.join("calibration.jsonl"));
    assert_eq!(replayed, recorded);
}

#[test]
fn a_deviation_from_the_recording_is_an_error() {
    let dir = recording();
    let mut config = RigConfig::read(&dir.join("rig.toml")).unwrap();
    // Another MUX threshold: the first setter's bytes differ.
    config.node.mux_threshold = 0.7;
    let tmp = tempfile::tempdir().unwrap();
    let e = run_capture(
        &config,
        &LinkMode::Replay(dir),
        &request(
            CaptureKind::Calibration,
            tmp.path().join("c.jsonl"),
            Some(4),
        ),
        &mut Quiet,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("replay of") && e.contains("gateway.jsonl"),
        "{e}"
    );
}
