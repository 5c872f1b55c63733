//! Every error in rig.toml names the file, the line, the key and what was
//! expected; the messages are pinned.

use fixtures::scenario::Scenario;
use lab::config::RigConfig;
use std::path::Path;

fn office_text() -> String {
    let scenario = Scenario::office().expect("office");
    rig::sim::host_config(&scenario.host_view()).to_toml()
}

fn error_of(text: &str) -> String {
    RigConfig::parse(text, Path::new("lab/rig.toml"))
        .expect_err("must be rejected")
        .to_string()
}

#[test]
fn unknown_key() {
    let text = office_text().replacen("mux_threshold = 0.8", "mux_treshold = 0.8", 1);
    insta::assert_snapshot!(error_of(&text));
}

#[test]
fn wrong_type() {
    let text = office_text().replacen("dft_length = 1024", "dft_length = \"1024\"", 1);
    insta::assert_snapshot!(error_of(&text));
}

#[test]
fn dft_length_not_allowed() {
    let text = office_text().replacen("dft_length = 1024", "dft_length = 1000", 1);
    insta::assert_snapshot!(error_of(&text));
}

#[test]
fn duplicate_sensor_address() {
    let text = office_text().replacen("address = 2\n", "address = 1\n", 1);
    insta::assert_snapshot!(error_of(&text));
}

#[test]
fn address_out_of_range() {
    let text = office_text().replacen("address = 3\n", "address = 255\n", 1);
    insta::assert_snapshot!(error_of(&text));
}

#[test]
fn missing_key() {
    let text = office_text().replacen("moment_am2 = ", "# moment_am2 = ", 1);
    insta::assert_snapshot!(error_of(&text));
}

#[test]
fn negative_sigma() {
    let text = office_text().replacen("sigma_a_per_m = ", "sigma_a_per_m = -", 1);
    insta::assert_snapshot!(error_of(&text));
}

#[test]
fn missing_key_in_a_table() {
    let text = office_text().replacen("mux_threshold = ", "# mux_threshold = ", 1);
    insta::assert_snapshot!(error_of(&text));
}
