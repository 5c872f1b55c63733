//! Snapshots that pin the data contracts of model.md: the capture header of
//! the office, the key layout of a capture record, and a rig.toml.

use fixtures::scenario::Scenario;
use lab::config::RigConfig;

#[test]
fn office_capture_header() {
    let scenario = Scenario::office().expect("office");
    let sim = fixtures::simulate::simulate(&scenario, 1, true).expect("simulates");
    let header = serde_json::to_string_pretty(&sim.calibration.capture.header).expect("serialises");
    insta::assert_snapshot!(header);
}

/// Every key of a record, with its values replaced by their JSON type.
fn shape(v: &serde_json::Value) -> serde_json::Value {
    use serde_json::Value;
    match v {
        Value::Object(m) => Value::Object(m.iter().map(|(k, v)| (k.clone(), shape(v))).collect()),
        Value::Array(a) => Value::Array(a.iter().take(1).map(shape).collect()),
        Value::Number(_) => Value::String("number".into()),
        Value::String(_) => Value::String("string".into()),
        Value::Bool(_) => Value::String("bool".into()),
        Value::Null => Value::Null,
    }
}

#[test]
fn capture_record_layout() {
    let scenario = Scenario::office().expect("office");
    let sim = fixtures::simulate::simulate(&scenario, 1, false).expect("simulates");
    let record = serde_json::to_value(&sim.calibration.capture.records[0]).expect("serialises");
    insta::assert_snapshot!(serde_json::to_string_pretty(&shape(&record)).expect("serialises"));
}

#[test]
fn office_rig_toml() {
    let scenario = Scenario::office().expect("office");
    let config = rig::sim::host_config(&scenario.host_view());
    let text = config.to_toml();
    // What is written reads back as the same configuration.
    let back = RigConfig::parse(&text, std::path::Path::new("rig.toml")).expect("parses");
    assert_eq!(back, config);
    let first_sensor = text.find("[[sensor]]").unwrap_or(text.len());
    insta::assert_snapshot!(&text[..first_sensor]);
}
