//! Whether a step's inputs belong together: a capture and the rig.toml it
//! is processed with, a calibration and rig.toml, a truth and its capture.
//! Inputs of two labs give poses that are wrong without any error of their
//! own (a fit that does not converge, a 4 m RMSE), so each step checks
//! them first and names both files and the first difference.
//!
//! A capture's header holds its sensors as rig.toml gave them when it was
//! taken; a calibration names its lab in `[calibrated_for]` (files written
//! before that table hold only their sensors' addresses); a truth file
//! holds its capture's kind, points and sensors. The tests are in
//! crates/rig/tests/mismatched_inputs.rs, on the virtual lab's files.

use crate::config::RigConfig;
use calib::CalibrationFile;
use calib::file::{CalibratedFor, ConductorPlane, SensorPlace};
use localize::SensorAddress;
use localize::capture::{Capture, CaptureHeader};
use localize::rotation::sensor_rotation_from_deg;
use localize::truth::Truth;
use nalgebra::Vector3;
use std::collections::BTreeSet;
use std::fmt::Display;

/// How far a sensor may be from where the other file has it, m, at the
/// least: a re-survey moves a sensor by millimetres, another layout by
/// metres. Three σ of rig.toml's survey where that is more.
pub const POSITION_TOLERANCE_M: f64 = 0.01;
/// How far a sensor's rotation may differ, degrees.
pub const ROTATION_TOLERANCE_DEG: f64 = 1.0;

/// Two inputs that do not belong together.
#[derive(Debug, thiserror::Error)]
#[error("{first} does not belong with {second}: {difference}")]
pub struct Mismatch {
    pub first: String,
    pub second: String,
    /// The first difference found.
    pub difference: String,
}

/// A difference, where there is one, as the refusal naming both files.
fn refuse(
    difference: Option<String>,
    first: &dyn Display,
    second: &dyn Display,
) -> Result<(), Mismatch> {
    match difference {
        Some(difference) => Err(Mismatch {
            first: first.to_string(),
            second: second.to_string(),
            difference,
        }),
        None => Ok(()),
    }
}

/// The first address in one set and not the other, said as such.
fn differing_address(
    first: &BTreeSet<SensorAddress>,
    second: &BTreeSet<SensorAddress>,
    first_has: &str,
    second_has: &str,
) -> Option<String> {
    if let Some(a) = first.difference(second).next() {
        return Some(format!(
            "sensor {a} is in {first_has} but not in {second_has}"
        ));
    }
    second
        .difference(first)
        .next()
        .map(|a| format!("sensor {a} is in {second_has} but not in {first_has}"))
}

fn tolerance_m(config: &RigConfig) -> f64 {
    POSITION_TOLERANCE_M.max(3.0 * config.room.survey_sigma_m.unwrap_or(0.0))
}

/// A sensor's place in another file against rig.toml's.
fn place_difference(config: &RigConfig, place: &SensorPlace, other_has: &str) -> Option<String> {
    let Some(c) = config.sensor(place.address) else {
        return Some(format!(
            "sensor {} is in {other_has} but not in rig.toml",
            place.address
        ));
    };
    let apart = (Vector3::from(place.position_m) - c.position()).norm();
    if apart > tolerance_m(config) {
        return Some(format!(
            "sensor {} is at {:?} m in {other_has} and at {:?} m in rig.toml ({:.3} m apart)",
            place.address, place.position_m, c.position_m, apart
        ));
    }
    let turned = (sensor_rotation_from_deg(place.rotation_deg).inverse()
        * sensor_rotation_from_deg(c.rotation_deg))
    .angle()
    .to_degrees();
    (turned > ROTATION_TOLERANCE_DEG).then(|| {
        format!(
            "sensor {} is rotated {:?}° in {other_has} and {:?}° in rig.toml ({turned:.1}° apart)",
            place.address, place.rotation_deg, c.rotation_deg
        )
    })
}

/// A capture (its header) against rig.toml: the same sensors, each where
/// rig.toml has it, and the same TX frequency.
pub fn capture_with_config(
    header: &CaptureHeader,
    capture_name: &dyn Display,
    config: &RigConfig,
    config_name: &dyn Display,
) -> Result<(), Mismatch> {
    let captured: BTreeSet<_> = header.sensors.iter().map(|s| s.address).collect();
    let configured: BTreeSet<_> = config.sensors.iter().map(|s| s.sensor_address()).collect();
    let difference = differing_address(&captured, &configured, "the capture", "rig.toml")
        .or_else(|| {
            header.sensors.iter().find_map(|s| {
                let place = SensorPlace {
                    address: s.address,
                    position_m: s.position_m,
                    rotation_deg: s.rotation_deg,
                };
                place_difference(config, &place, "the capture")
            })
        })
        .or_else(|| {
            let (a, b) = (header.frequency_hz, config.frequency_hz);
            ((a - b).abs() > 1e-9 * b.abs())
                .then(|| format!("the capture's TX is at {a} Hz and rig.toml's at {b} Hz"))
        });
    refuse(difference, capture_name, config_name)
}

/// What a calibration made with `config` records of its lab.
pub fn calibrated_for(config: &RigConfig) -> CalibratedFor {
    CalibratedFor {
        tx_model: config.tx.as_ref().map(|t| t.model).unwrap_or_default(),
        coil_model: config.node.coil_model,
        conductors: config
            .conductors
            .iter()
            .map(|c| ConductorPlane {
                plane_z_m: c.plane_z_m,
                side: c.side,
            })
            .collect(),
        sensors: config
            .sensors
            .iter()
            .map(|s| SensorPlace {
                address: s.sensor_address(),
                position_m: s.position_m,
                rotation_deg: s.rotation_deg,
            })
            .collect(),
    }
}

/// A calibration against rig.toml: the same sensors and, where the file
/// records its lab, each sensor where rig.toml has it and, for a
/// calibration made in a room (a loop TX or coil, a conductor), the same
/// room. A calibration made with the point dipole may serve a room's
/// rig.toml (its point-dipole host); one made in a room serves no other.
pub fn calibration_with_config(
    calibration: &CalibrationFile,
    calibration_name: &dyn Display,
    config: &RigConfig,
    config_name: &dyn Display,
) -> Result<(), Mismatch> {
    let calibrated: BTreeSet<_> = calibration.sensors.iter().map(|s| s.address).collect();
    let configured: BTreeSet<_> = config.sensors.iter().map(|s| s.sensor_address()).collect();
    let difference = differing_address(&calibrated, &configured, "the calibration", "rig.toml")
        .or_else(|| {
            let made_for = calibration.calibrated_for.as_ref()?;
            made_for
                .sensors
                .iter()
                .find_map(|p| place_difference(config, p, "the calibration's lab"))
                .or_else(|| room_difference(made_for, &calibrated_for(config)))
        });
    refuse(difference, calibration_name, config_name)
}

/// The room a calibration was made in against rig.toml's.
fn room_difference(made_for: &CalibratedFor, config: &CalibratedFor) -> Option<String> {
    let in_a_room = made_for.tx_model != Default::default()
        || made_for.coil_model != Default::default()
        || !made_for.conductors.is_empty();
    if !in_a_room {
        return None;
    }
    let say = |c: &CalibratedFor| {
        format!(
            "TX model {:?}, coil model {:?}, {} conductors",
            c.tx_model,
            c.coil_model,
            c.conductors.len()
        )
        .to_lowercase()
    };
    let same_planes = made_for.conductors.len() == config.conductors.len()
        && made_for
            .conductors
            .iter()
            .zip(&config.conductors)
            .all(|(a, b)| {
                a.side == b.side && (a.plane_z_m - b.plane_z_m).abs() <= POSITION_TOLERANCE_M
            });
    (made_for.tx_model != config.tx_model
        || made_for.coil_model != config.coil_model
        || !same_planes)
        .then(|| {
            format!(
                "the calibration was made in a room with {} and rig.toml names {}",
                say(made_for),
                say(config)
            )
        })
}

/// How far a point's truth may be from the capture's reference pose, m:
/// the tachymeter's error is millimetres, another trajectory's metres.
pub const REFERENCE_TOLERANCE_M: f64 = 0.1;

/// The first point whose reference pose is not where the truth has the TX.
fn reference_difference(truth: &Truth, capture: &Capture) -> Option<String> {
    capture.records.iter().find_map(|r| {
        let reference = r.reference.as_ref()?.pose().position_m;
        let true_position = truth.point(r.k)?.pose().position_m;
        let apart = (reference - true_position).norm();
        (apart > REFERENCE_TOLERANCE_M).then(|| {
            format!(
                "point k={}: the truth has the TX {apart:.3} m from the capture's reference pose",
                r.k
            )
        })
    })
}

/// A truth file against its capture: the same kind, the same points, the
/// TX where the capture's references have it, and the same sensors.
pub fn truth_with_capture(
    truth: &Truth,
    truth_name: &dyn Display,
    capture: &Capture,
    capture_name: &dyn Display,
) -> Result<(), Mismatch> {
    let in_truth: BTreeSet<u32> = truth.points.iter().map(|p| p.k).collect();
    let captured: BTreeSet<u32> = capture.records.iter().map(|r| r.k).collect();
    let truth_sensors: BTreeSet<String> = truth.g.keys().cloned().collect();
    let capture_sensors: BTreeSet<String> = capture
        .header
        .sensors
        .iter()
        .map(|s| s.address.to_string())
        .collect();
    let difference = if truth.kind != capture.header.kind {
        Some(format!(
            "the truth is of a {} capture and the capture a {}",
            truth.kind.as_str(),
            capture.header.kind.as_str()
        ))
    } else if let Some(k) = captured.difference(&in_truth).next() {
        Some(format!(
            "point k={k} is in the capture but not in the truth ({} points and {})",
            in_truth.len(),
            captured.len()
        ))
    } else if let Some(d) = reference_difference(truth, capture) {
        Some(d)
    } else if truth_sensors != capture_sensors {
        Some(format!(
            "the truth's sensors are {truth_sensors:?} and the capture's {capture_sensors:?}"
        ))
    } else {
        None
    };
    refuse(difference, truth_name, capture_name)
}
