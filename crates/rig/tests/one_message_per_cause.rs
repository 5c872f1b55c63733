//! A command that fails says why once, and gives a hint only where it is
//! true: a capture or a track that never started does not say it stopped,
//! nor that --resume would continue it.

use std::process::Command;

fn rig(dir: &std::path::Path, args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_rig"))
        .current_dir(dir)
        .args(args)
        .output()
        .expect("runs rig");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn a_capture_and_a_track_that_never_started_say_so_without_a_false_hint() {
    let dir = tempfile::tempdir().expect("temp dir");
    let scenario = fixtures::scenario::Scenario::office().expect("office");
    // rig.toml of the offline lab: no [devices] table.
    std::fs::write(
        dir.path().join("rig.toml"),
        rig::sim::host_config(&scenario.host_view()).to_toml(),
    )
    .expect("rig.toml");
    let (ok, stderr) = rig(
        dir.path(),
        &[
            "capture-calibration",
            "--config",
            "rig.toml",
            "--out",
            "c.jsonl",
        ],
    );
    assert!(!ok);
    assert!(
        stderr.starts_with("error: capture c.jsonl did not start: rig.toml has no [devices]"),
        "{stderr}"
    );
    assert!(!stderr.contains("--resume"), "{stderr}");
    assert!(!dir.path().join("c.jsonl").exists());

    let oracle = rig::oracle::true_calibration(&scenario);
    oracle
        .write(&dir.path().join("cal.toml"))
        .expect("calibration");
    let (ok, stderr) = rig(
        dir.path(),
        &[
            "track",
            "--config",
            "rig.toml",
            "--calibration",
            "cal.toml",
            "--epochs",
            "1",
        ],
    );
    assert!(!ok);
    assert!(
        stderr.starts_with("error: the track did not start: rig.toml has no [devices]"),
        "{stderr}"
    );
    assert!(!stderr.contains("stopped"), "{stderr}");
}
