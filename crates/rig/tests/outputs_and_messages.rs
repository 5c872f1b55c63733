//! What a person meets when a command cannot do what was asked: an output
//! that exists is refused and left as it was unless --force says to
//! replace it (a calibration or a poses file a person may still need is
//! never written over quietly); and a command that fails says why once,
//! with a hint only where it is true (a capture or a track that never
//! started does not say it stopped, nor that --resume would continue it).

use std::path::Path;
use std::process::Command;

fn rig(dir: &Path, args: &[&str]) -> (bool, String) {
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
fn calibrate_and_localize_refuse_an_existing_output_and_replace_it_with_force() {
    let dir = tempfile::tempdir().expect("temp dir");
    let scenario = fixtures::scenario::Scenario::office().expect("office");
    rig::experiment::simulate_scenario(&scenario, dir.path(), Some(2), false).expect("simulates");
    let calibrate: &[&str] = &[
        "calibrate",
        "--config",
        "rig.toml",
        "--capture",
        "calibration.jsonl",
        "--method",
        "paper",
        "--out",
        "cal.toml",
    ];
    let localize: &[&str] = &[
        "localize",
        "--config",
        "rig.toml",
        "--capture",
        "trajectory.jsonl",
        "--out",
        "poses.csv",
    ];
    for (args, out) in [(calibrate, "cal.toml"), (localize, "poses.csv")] {
        let kept = "a file someone still needs\n";
        std::fs::write(dir.path().join(out), kept).expect("writes");
        let (ok, stderr) = rig(dir.path(), args);
        assert!(!ok, "{} wrote over {out}", args[0]);
        assert!(
            stderr.contains(&format!(
                "{out} exists: rig does not write over it (--force replaces it)"
            )),
            "{stderr}"
        );
        assert_eq!(std::fs::read_to_string(dir.path().join(out)).unwrap(), kept);
        let forced = [args, &["--force"]].concat();
        let (ok, stderr) = rig(dir.path(), &forced);
        assert!(ok, "{stderr}");
        assert_ne!(std::fs::read_to_string(dir.path().join(out)).unwrap(), kept);
    }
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
