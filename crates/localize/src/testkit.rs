//! Synthetic observations `z = (H + w)·e^{jα}` (eq. 25) with noise-free or
//! noisy fields and random phases, and a walk through the office as a
//! capture, for the tests and benchmarks of this and other crates. Behind
//! the `test-support` feature, so that no product build carries it.
//!
//! The office's figures they are given (sensor positions, TX moment, σ)
//! are read from office.toml by the scenario loader, in
//! `fixtures::testkit`; this crate cannot depend on `fixtures`, so its
//! unit tests take them from there through a dev-dependency.

use crate::capture::{
    Capture, CaptureHeader, CaptureKind, CaptureRecord, HeaderSensor, Reference, SensorReading,
    SignalPath,
};
use crate::dipole::field;
use crate::localizer::Localizer;
use crate::solver::Observation;
use crate::{CMatrix3, CVector3, Complex64, Pose, Sensor, SensorAddress};
use nalgebra::{Rotation3, Vector3};

#[cfg(test)]
pub(crate) use fixtures::testkit::{office_moment_am2, office_sensor_positions, office_sigma};

/// Field estimates `z = (H + w)·e^{jα}` at `sensors` for `pose`; `noise` holds
/// one complex 3-vector of `w` per sensor (zeros for none), `phases` one α.
pub fn observations(
    sensors: &[Vector3<f64>],
    pose: &Pose,
    moment: f64,
    phases: &[f64],
    noise: &[CVector3],
) -> Vec<Observation> {
    sensors
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let h = field(s, pose, moment).map(|x| Complex64::new(x, 0.0));
            let w = noise.get(i).copied().unwrap_or_else(CVector3::zeros);
            let alpha = phases.get(i).copied().unwrap_or(0.0);
            Observation::new(*s, (h + w) * Complex64::from_polar(1.0, alpha))
        })
        .collect()
}

/// A walk of `n` points through the office past its eight sensors at
/// `positions` with G = I, as a trajectory capture, and the localizer that
/// fits it with the office's `moment_am2` and `sigma_a_per_m`. `point`
/// gives each point's noise for [`observations`] (empty for none) and its
/// reference, in the points' order.
pub fn office_walk(
    positions: &[Vector3<f64>],
    moment_am2: f64,
    sigma_a_per_m: f64,
    n: u32,
    mut point: impl FnMut(&Pose) -> (Vec<CVector3>, Option<Reference>),
) -> (Capture, Localizer) {
    let addresses: Vec<SensorAddress> = (1..=8).map(SensorAddress).collect();
    let header = CaptureHeader::new(
        CaptureKind::Trajectory,
        125e3,
        addresses
            .iter()
            .zip(positions)
            .map(|(a, p)| HeaderSensor {
                address: *a,
                position_m: (*p).into(),
                rotation_deg: [0.0; 3],
            })
            .collect(),
    );
    let records = (0..n)
        .map(|k| {
            let f = f64::from(k) / f64::from(n);
            let pose = Pose::from_angles(Vector3::new(1.5 + 3.0 * f, 2.0, 1.2), 1.0, 2.0 * f);
            let (noise, reference) = point(&pose);
            let obs = observations(positions, &pose, moment_am2, &[0.4; 8], &noise);
            CaptureRecord {
                k,
                reference,
                sensors: addresses
                    .iter()
                    .zip(&obs)
                    .map(|(a, o)| SensorReading {
                        address: *a,
                        v_rx: std::array::from_fn(|i| [o.field[i].re, o.field[i].im]),
                        path: [SignalPath::Amp; 3],
                        saturated: [false; 3],
                    })
                    .collect(),
                extra: Default::default(),
            }
        })
        .collect();
    let localizer = Localizer {
        sensors: addresses
            .iter()
            .zip(positions)
            .map(|(a, p)| Sensor {
                address: *a,
                position_m: *p,
                rotation: Rotation3::identity(),
                g: CMatrix3::identity(),
                adc: None,
            })
            .collect(),
        moment_am2,
        sigma_a_per_m,
        options: Default::default(),
        search_box_m: (Vector3::zeros(), Vector3::new(7.0, 5.0, 3.0)),
        consistency_p: 1e-6,
        room: None,
    };
    (Capture { header, records }, localizer)
}
