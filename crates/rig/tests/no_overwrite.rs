//! An output that exists is refused, left as it was, unless --force says
//! to replace it: a calibration or a poses file a person may still need is
//! never written over quietly.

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
