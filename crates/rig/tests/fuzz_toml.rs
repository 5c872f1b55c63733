//! The TOML loaders never panic, whatever the text: rig.toml, scenarios and
//! calibration files, each from a real file cut, spliced and mutated, the
//! newer keys (the room's, `[motion]`, a room-aware calibration's
//! covariance, `[calibrated_for]`) among them. The
//! fast version runs in CI; `-- --ignored` runs the long one.

use calib::CalibrationFile;
use fixtures::scenario::{OFFICE_TOML, Scenario};
use lab::config::RigConfig;
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use std::path::Path;

/// The texts the mutations start from: each reader's file of the office,
/// and of office-real for the newer keys (the room's, a `[motion]`, a
/// room-aware calibration with its covariance, `[calibrated_for]`).
struct Bases {
    rig: Vec<String>,
    scenario: Vec<String>,
    calibration: Vec<String>,
}

fn office_real() -> Scenario {
    Scenario::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/scenarios/office-real.toml"),
    )
    .expect("office-real")
}

fn bases() -> Bases {
    let calibration = |scenario: &Scenario, method| {
        let config = rig::sim::host_config(&scenario.host_view());
        let sim = fixtures::simulate::simulate(scenario, 3, false).expect("simulates");
        let report = lab::pipeline::calibrate_with(&config, &sim.calibration.capture, method)
            .expect("calibrates");
        report.file.to_toml()
    };
    let (office, real) = (Scenario::office().expect("office"), office_real());
    let real_text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/scenarios/office-real.toml"),
    )
    .expect("office-real");
    let motion = format!("{OFFICE_TOML}\n[motion]\nspeed_m_s = 0.5\nturn_rate_deg_s = 45.0\n");
    Scenario::from_toml_str(&motion, Path::new("motion.toml")).expect("the [motion] base loads");
    let room = calibration(&real, lab::pipeline::CalibrationMethod::JointRoom);
    assert!(room.contains("[room_covariance]") && room.contains("[calibrated_for]"));
    Bases {
        rig: vec![
            rig::sim::host_config(&office.host_view()).to_toml(),
            rig::sim::host_config(&real.host_view()).to_toml(),
        ],
        scenario: vec![OFFICE_TOML.to_owned(), real_text, motion],
        calibration: vec![
            calibration(&office, lab::pipeline::CalibrationMethod::Joint),
            room,
        ],
    }
}

/// `base` with a few bytes replaced by TOML-ish fragments, cut at some point.
fn mutated(base: String) -> impl Strategy<Value = String> {
    let fragments = prop::sample::select(vec![
        "",
        "=",
        "[",
        "]",
        "[[sensor]]",
        "\"",
        "1e400",
        "-1",
        "nan",
        "inf",
        "0",
        "{",
        "}",
        ",",
        "\n",
        "x = 1\n",
        "[node]\n",
        "#",
        "'''",
        "true",
        "255",
    ]);
    (
        proptest::collection::vec((any::<prop::sample::Index>(), fragments), 0..6),
        any::<prop::sample::Index>(),
    )
        .prop_map(move |(edits, cut)| {
            let mut s = base.clone();
            for (i, f) in edits {
                let mut at = i.index(s.len() + 1);
                while !s.is_char_boundary(at) {
                    at -= 1;
                }
                s.insert_str(at, f);
            }
            let mut end = cut.index(s.len() + 1).max(s.len() * 9 / 10);
            while !s.is_char_boundary(end) {
                end -= 1;
            }
            s.truncate(end);
            s
        })
}

/// Every reader on its text; a calibration and a rig.toml that both parse
/// are also checked against each other (`lab::belongs`).
fn check(rig: &str, scenario: &str, calibration: &str) {
    let config = RigConfig::parse(rig, Path::new("rig.toml"));
    let _ = Scenario::from_toml_str(scenario, Path::new("scenario.toml"));
    let file = CalibrationFile::parse(calibration, Path::new("calibration.toml"));
    if let (Ok(config), Ok(file)) = (config, file) {
        let _ =
            lab::belongs::calibration_with_config(&file, &"calibration.toml", &config, &"rig.toml");
    }
}

fn run(cases: u32) {
    let b = bases();
    let one_of = |texts: Vec<String>| {
        prop::strategy::Union::new(texts.into_iter().map(|t| mutated(t).boxed()))
    };
    let strategy = (one_of(b.rig), one_of(b.scenario), one_of(b.calibration));
    let mut runner = TestRunner::new(Config {
        cases,
        ..Config::default()
    });
    runner
        .run(&strategy, |(r, s, c)| {
            check(&r, &s, &c);
            Ok(())
        })
        .expect("no loader panics");
}

#[test]
fn toml_loaders_never_panic() {
    run(256);
}

/// A million inputs to each reader (each case feeds all three), or
/// `FUZZ_CASES`; about 20 ms a case in release, most of it the room-aware
/// calibration's 100 kB text.
#[test]
#[ignore = "long fuzz run; see docs/reliability.md"]
fn toml_loaders_never_panic_long() {
    let cases = std::env::var("FUZZ_CASES")
        .ok()
        .and_then(|n| n.parse().ok())
        .unwrap_or(1_000_000);
    run(cases);
}
