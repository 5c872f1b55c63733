//! Inputs that do not belong together are refused, naming both files:
//! a capture with a rig.toml of another sensor layout, a calibration made
//! in another room, a truth file of another capture. Each ran to exit 0
//! with wrong figures before (`lab::belongs`); and what does belong
//! together still runs.

use fixtures::scenario::Scenario;
use std::path::Path;
use std::process::{Command, Output};
use std::sync::OnceLock;

/// The office simulated into a folder, once per test binary.
fn office() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().expect("temp dir");
        let scenario = Scenario::office().expect("office");
        rig::experiment::simulate_scenario(&scenario, dir.path(), Some(5), false)
            .expect("simulates");
        dir
    })
    .path()
}

fn rig(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rig"))
        .current_dir(dir)
        .args(args)
        .output()
        .expect("runs rig")
}

/// Refused, with both files and `why` in the message.
fn assert_refused(out: &Output, files: [&str; 2], why: &str) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "exit 0; stderr: {stderr}");
    assert!(
        out.stdout.is_empty(),
        "printed a result: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    for f in files {
        assert!(stderr.contains(f), "{f} is not named: {stderr}");
    }
    assert!(stderr.contains("does not belong with"), "{stderr}");
    assert!(stderr.contains(why), "no {why:?} in: {stderr}");
}

fn assert_ran(out: &Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The office's rig.toml with sensor 3 moved by `dx_m` along x, written as
/// `name` beside the office's files.
fn moved_config(dx_m: f64, name: &str) -> String {
    let path = office().join("rig.toml");
    let mut config = lab::config::RigConfig::read(&path).expect("rig.toml");
    let s = config
        .sensors
        .iter_mut()
        .find(|s| s.address == 3)
        .expect("sensor 3");
    s.position_m[0] += dx_m;
    std::fs::write(office().join(name), config.to_toml()).expect("writes");
    name.to_owned()
}

#[test]
fn a_capture_with_another_layouts_rig_toml_is_refused_by_every_step_naming_both_files() {
    let other = moved_config(1.5, "other-layout.toml");
    let dir = office();
    for args in [
        vec![
            "localize",
            "--config",
            &other,
            "--capture",
            "trajectory.jsonl",
            "--out",
            "p.csv",
        ],
        vec![
            "localize",
            "--config",
            &other,
            "--capture",
            "trajectory.jsonl",
            "--out",
            "p.csv",
            "--filter",
        ],
        vec!["bound", "--config", &other, "--capture", "trajectory.jsonl"],
        vec![
            "calibrate",
            "--config",
            &other,
            "--capture",
            "calibration.jsonl",
            "--out",
            "c.toml",
        ],
    ] {
        let out = rig(dir, &args);
        assert_refused(
            &out,
            [
                &other,
                if args[0] == "calibrate" {
                    "calibration.jsonl"
                } else {
                    "trajectory.jsonl"
                },
            ],
            "sensor 3 is at",
        );
    }
    assert!(!dir.join("p.csv").exists() && !dir.join("c.toml").exists());
}

#[test]
fn a_re_survey_within_the_tolerance_still_runs() {
    let resurveyed = moved_config(0.004, "resurveyed.toml");
    assert_ran(&rig(
        office(),
        &[
            "bound",
            "--config",
            &resurveyed,
            "--capture",
            "trajectory.jsonl",
        ],
    ));
}

#[test]
fn a_calibration_made_in_another_room_is_refused_and_one_of_this_lab_is_not() {
    let dir = office();
    // office-real: the office with a loop TX, finite coils and a conducting
    // floor and ceiling; its sensors surveyed within millimetres of the
    // office's, so only the room tells the two apart.
    let real_dir = tempfile::tempdir().expect("temp dir");
    let real = Scenario::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/scenarios/office-real.toml"),
    )
    .expect("office-real");
    let files =
        rig::experiment::simulate_scenario(&real, real_dir.path(), Some(5), false).expect("sim");
    let config = lab::config::RigConfig::read(&files.config).expect("rig.toml");
    let (capture, _) = localize::capture::Capture::read(&files.calibration).expect("capture");
    let paper = lab::pipeline::calibrate(&config, &capture).expect("calibrates");
    assert!(paper.calibrated_for.is_some(), "the file names its lab");
    paper
        .write(&dir.join("real-calibration.toml"))
        .expect("writes");
    let localize = |calibration: &str| {
        rig(
            dir,
            &[
                "localize",
                "--config",
                "rig.toml",
                "--capture",
                "trajectory.jsonl",
                "--calibration",
                calibration,
                "--out",
                "poses.real.csv",
            ],
        )
    };
    assert_refused(
        &localize("real-calibration.toml"),
        ["real-calibration.toml", "rig.toml"],
        "made in a room with tx model loop",
    );
    assert!(!dir.join("poses.real.csv").exists());
    // The office's own calibration belongs.
    assert_ran(&rig(
        dir,
        &[
            "calibrate",
            "--config",
            "rig.toml",
            "--capture",
            "calibration.jsonl",
            "--method",
            "paper",
            "--out",
            "own.toml",
        ],
    ));
    assert_ran(&localize("own.toml"));
}

/// `rig bound` on the office's trajectory with the truth file `truth`.
fn bound_with_truth(truth: &str) -> Output {
    rig(
        office(),
        &[
            "bound",
            "--config",
            "rig.toml",
            "--capture",
            "trajectory.jsonl",
            "--truth",
            truth,
        ],
    )
}

/// The office trajectory's truth changed by `change`, written as `name`.
fn changed_truth(name: &str, change: impl FnOnce(&mut localize::truth::Truth)) {
    let dir = office();
    let mut truth =
        localize::truth::Truth::read(&dir.join("trajectory.truth.json")).expect("truth");
    change(&mut truth);
    std::fs::write(dir.join(name), serde_json::to_string(&truth).expect("json")).expect("writes");
}

#[test]
fn a_truth_of_another_capture_is_refused_naming_both_files() {
    let dir = office();
    // The calibration's truth against the trajectory: another kind.
    assert_refused(
        &bound_with_truth("calibration.truth.json"),
        ["calibration.truth.json", "trajectory.jsonl"],
        "of a calibration capture",
    );
    // The same points with the TX elsewhere: another trajectory's truth.
    changed_truth("moved.truth.json", |t| {
        for p in &mut t.points {
            p.position_m[1] += 0.5;
        }
    });
    assert_refused(
        &bound_with_truth("moved.truth.json"),
        ["moved.truth.json", "trajectory.jsonl"],
        "point k=0: the truth has the TX 0.4",
    );
    // A trajectory's truth of 90 points against a capture of 100.
    changed_truth("short.truth.json", |t| t.points.truncate(90));
    assert_ran(&rig(
        dir,
        &[
            "localize",
            "--config",
            "rig.toml",
            "--capture",
            "trajectory.jsonl",
            "--out",
            "own.csv",
        ],
    ));
    let out = rig(
        dir,
        &[
            "evaluate",
            "--capture",
            "trajectory.jsonl",
            "--poses",
            "own.csv",
            "--truth",
            "short.truth.json",
        ],
    );
    assert_refused(
        &out,
        ["short.truth.json", "trajectory.jsonl"],
        "point k=90 is in the capture but not in the truth",
    );
    assert_ran(&rig(
        dir,
        &[
            "evaluate",
            "--capture",
            "trajectory.jsonl",
            "--poses",
            "own.csv",
            "--truth",
            "trajectory.truth.json",
        ],
    ));
}
