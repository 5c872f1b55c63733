//! `rig localize` as a person runs it, on a capture of the virtual office
//! with the lab's true G: the poses of the one-pass batch path (the
//! calibration read while the first chunks are parsed, each fit stopped by
//! the statistical rule) against the sequential fit's, and its errors, each
//! naming its file.

use fixtures::scenario::Scenario;
use fixtures::simulate::simulate;
use lab::pipeline;
use localize::localizer::StartMode;
use std::path::Path;
use std::process::Command;

fn rig_localize(dir: &Path, capture: &str, calibration: &str) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_rig"))
        .current_dir(dir)
        .args([
            "localize",
            "--config",
            "rig.toml",
            "--capture",
            capture,
            "--calibration",
            calibration,
            "--out",
            "poses.csv",
            "--force",
        ])
        .output()
        .expect("runs rig")
}

#[test]
fn rig_localize_finds_the_sequential_fits_poses_and_names_what_it_cannot_read() {
    let scenario = Scenario::office().expect("office");
    let config = rig::sim::host_config(&scenario.host_view());
    let sim = simulate(&scenario, 3, false).expect("simulates");
    let capture = &sim.trajectory.capture;
    let calibration = rig::oracle::true_calibration(&scenario);
    let dir = tempfile::tempdir().expect("temp dir");
    std::fs::write(dir.path().join("rig.toml"), config.to_toml()).expect("rig.toml");
    localize::capture::write_capture(&dir.path().join("walk.jsonl"), capture).expect("capture");
    calibration
        .write(&dir.path().join("cal.toml"))
        .expect("calibration");

    let out = rig_localize(dir.path(), "walk.jsonl", "cal.toml");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows = localize::poses_csv::read(&dir.path().join("poses.csv")).expect("poses.csv");
    let sequential = pipeline::localize(&config, capture, Some(&calibration), StartMode::Recursive)
        .expect("localizes");
    assert_eq!(rows.len(), sequential.len());
    assert_eq!(rows.len(), capture.records.len());
    for (a, b) in rows.iter().zip(&sequential) {
        assert_eq!(a.k, b.k);
        assert!(a.converged && b.converged, "point {}", a.k);
        // The statistical stop: within a thirtieth of σ of the minimum
        // (less than a twentieth of the bound here, which is what the
        // file prints to its digits).
        let d = (a.pose.position_m - b.pose.position_m).norm();
        assert!(
            d <= 0.05 * b.bound_position_m,
            "point {}: {d:.3e} m from the sequential fit, bound {:.3e} m",
            a.k,
            b.bound_position_m
        );
        assert!(a.iterations <= b.iterations);
    }
    // And in fewer iterations: what the rule is for.
    let iterations =
        |r: &[localize::poses_csv::PoseRow]| r.iter().map(|r| r.iterations).sum::<u32>();
    assert!(
        2 * iterations(&rows) <= iterations(&sequential),
        "{} iterations against {}",
        iterations(&rows),
        iterations(&sequential)
    );

    // A calibration that is not there is named, before the capture's body
    // is looked at (here damaged on its line 5).
    let text = std::fs::read_to_string(dir.path().join("walk.jsonl")).expect("capture text");
    let mut lines: Vec<&str> = text.lines().collect();
    lines[4] = "{\"k\": 3, \"sensors\": oops";
    std::fs::write(dir.path().join("damaged.jsonl"), lines.join("\n") + "\n").expect("damaged");
    let out = rig_localize(dir.path(), "damaged.jsonl", "missing.toml");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("missing.toml"), "{err}");
    // With the calibration there, the damaged line is named by file and line.
    let out = rig_localize(dir.path(), "damaged.jsonl", "cal.toml");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("damaged.jsonl:5"), "{err}");
}
