//! The TOML loaders never panic, whatever the text: rig.toml, scenarios and
//! calibration files, each from a real file cut, spliced and mutated. The
//! fast version runs in CI; `-- --ignored` runs the long one.

use calib::CalibrationFile;
use fixtures::scenario::{OFFICE_TOML, Scenario};
use lab::config::RigConfig;
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use std::path::Path;

fn rig_toml() -> String {
    let scenario = Scenario::office().expect("office");
    rig::sim::host_config(&scenario.host_view()).to_toml()
}

fn calibration_toml() -> String {
    let scenario = Scenario::office().expect("office");
    let config = rig::sim::host_config(&scenario.host_view());
    let sim = fixtures::simulate::simulate(&scenario, 3, false).expect("simulates");
    let report = lab::pipeline::calibrate_with(
        &config,
        &sim.calibration.capture,
        lab::pipeline::CalibrationMethod::Joint,
    )
    .expect("joint");
    report.file.to_toml()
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

fn check(rig: &str, scenario: &str, calibration: &str) {
    let _ = RigConfig::parse(rig, Path::new("rig.toml"));
    let _ = Scenario::from_toml_str(scenario, Path::new("scenario.toml"));
    let _ = CalibrationFile::parse(calibration, Path::new("calibration.toml"));
}

fn run(cases: u32) {
    let (rig, cal) = (rig_toml(), calibration_toml());
    let strategy = (mutated(rig), mutated(OFFICE_TOML.to_owned()), mutated(cal));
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
    run(128);
}

#[test]
#[ignore = "long fuzz run; see docs/reliability.md"]
fn toml_loaders_never_panic_long() {
    run(20_000);
}
