//! A capture against the fault-free one of the same seed, value by value:
//! the lab draws every value from per-point, per-sensor streams, so a value
//! that differs was never measured.

use lab::config::RigConfig;
use localize::capture::Capture;
use serde::Serialize;
use std::collections::BTreeSet;

/// How a capture compares with the fault-free one.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct Comparison {
    /// Distinct points in the capture.
    pub captured: u32,
    /// Records of a point already in the file.
    pub duplicates: u32,
    /// Records without every configured sensor, without a reference, or
    /// marked with missing sensors.
    pub not_whole: u32,
    /// Sensor readings and references that differ from the fault-free
    /// capture's of the same point (or have no counterpart there).
    pub wrong_values: u32,
    /// Where they differ: `k=3 sensor 5`, `k=4 reference`.
    pub differences: Vec<String>,
}

/// The values of `got` that differ from the fault-free `baseline`'s of the
/// same point, or have no counterpart there: `k=3 sensor 5`,
/// `k=4 reference`. Empty when every value was measured.
pub fn differences(baseline: &Capture, got: &Capture) -> Vec<String> {
    let mut out = Vec::new();
    for r in &got.records {
        let base = baseline.records.iter().find(|b| b.k == r.k);
        for s in &r.sensors {
            if base.and_then(|b| b.reading(s.address)) != Some(s) {
                out.push(format!("k={} sensor {}", r.k, s.address.0));
            }
        }
        if r.reference.is_some() && base.map(|b| &b.reference) != Some(&r.reference) {
            out.push(format!("k={} reference", r.k));
        }
    }
    out
}

/// The points of `got` that are not whole: without every sensor of
/// `config` (or with one it lacks), without a reference, or marked with
/// missing sensors.
pub fn not_whole(got: &Capture, config: &RigConfig) -> Vec<u32> {
    let mut want: Vec<u8> = config.sensors.iter().map(|s| s.address).collect();
    want.sort_unstable();
    got.records
        .iter()
        .filter(|r| {
            let mut have: Vec<u8> = r.sensors.iter().map(|s| s.address.0).collect();
            have.sort_unstable();
            have != want || r.reference.is_none() || r.extra.contains_key("missing")
        })
        .map(|r| r.k)
        .collect()
}

/// Compares `got` with the fault-free `baseline` value by value; `config`
/// says which sensors a whole point holds.
pub fn compare(baseline: &Capture, got: &Capture, config: &RigConfig) -> Comparison {
    let mut seen = BTreeSet::new();
    let duplicates = got.records.iter().filter(|r| !seen.insert(r.k)).count();
    let differences = differences(baseline, got);
    Comparison {
        captured: seen.len() as u32,
        duplicates: duplicates as u32,
        not_whole: not_whole(got, config).len() as u32,
        wrong_values: differences.len() as u32,
        differences,
    }
}
