use super::*;

/// The request of a command line, as `rig` builds it (the plan's tests use it too).
pub(crate) fn request(args: &[&str]) -> Result<Request, UsageError> {
    Request::try_from(Cli::try_parse_from(args).expect("clap accepts it"))
}

#[test]
fn combinations_that_cannot_work_are_refused_before_any_file_is_read() {
    // None of these files exists: the refusal must not need them.
    let calibrate = [
        "rig",
        "calibrate",
        "--config",
        "none.toml",
        "--capture",
        "none.jsonl",
    ];
    let out = ["--out", "none.out.toml"];
    for (extra, expected) in [
        (
            &["--method", "paper", "--model", "room"][..],
            "--model room applies",
        ),
        (
            &["--method", "joint", "--anchors"][..],
            "--anchors applies to --method self",
        ),
        (
            &["--method", "self", "--anchors", "--model", "room"][..],
            "point-dipole self",
        ),
    ] {
        let args: Vec<&str> = calibrate.iter().chain(&out).chain(extra).copied().collect();
        let e = request(&args).unwrap_err().to_string();
        assert!(e.contains(expected), "{args:?}: {e}");
    }
    let e = request(&[
        "rig",
        "sim",
        "serve",
        "--scenario",
        "s",
        "--out",
        "o",
        "--speed=-1",
    ])
    .unwrap_err()
    .to_string();
    assert!(e.contains("--speed -1"), "{e}");
}

#[test]
fn a_method_without_a_model_is_left_for_the_room_to_decide() {
    let args = [
        "rig",
        "calibrate",
        "--config",
        "c",
        "--capture",
        "k",
        "--out",
        "o",
    ];
    let Ok(Request::Calibrate(r)) = request(&args) else {
        panic!("not calibrate");
    };
    assert_eq!(r.method, commands::Method::Joint { model: None });
}

#[test]
fn for_takes_a_file_or_a_box() {
    let Ok(plan::Targets::Volume { lo, hi, grid: 3 }) =
        calibration_targets(Some("1,2,1,3,3,1.5"), 3)
    else {
        panic!("not a box");
    };
    assert_eq!(
        (lo, hi),
        (Vector3::new(1.0, 2.0, 1.0), Vector3::new(3.0, 3.0, 1.5))
    );
    let e = calibration_targets(Some("1,2,x"), 4)
        .unwrap_err()
        .to_string();
    assert!(e.contains("--for"), "{e}");
    let e = calibration_targets(Some("1,2,3"), 4)
        .unwrap_err()
        .to_string();
    assert!(e.contains("six numbers"), "{e}");
    assert!(matches!(
        calibration_targets(Some("out/trajectory.jsonl"), 4),
        Ok(plan::Targets::Trajectory(p)) if p == std::path::Path::new("out/trajectory.jsonl")
    ));
    assert!(matches!(
        calibration_targets(None, 4),
        Ok(plan::Targets::ScenarioTrajectory)
    ));
}

#[test]
fn surfaces_are_named_once_each() {
    let names: Vec<String> = ["walls", "floor", "walls"].map(String::from).into();
    let s = surfaces(&names).unwrap();
    assert_eq!(s.len(), localize::design::Surface::WALLS.len() + 1);
    let e = surfaces(&["roof".to_owned()]).unwrap_err().to_string();
    assert!(e.contains("\"roof\""), "{e}");
}
