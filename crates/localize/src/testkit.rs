//! The paper's office for tests and benchmarks, read from the office
//! scenario itself (`crates/fixtures/scenarios/office.toml`), and synthetic
//! observations `z = (H + w)·e^{jα}` (eq. 25) with noise-free or noisy
//! fields and random phases, and a walk through the office as a capture.
//!
//! Only the figures a phasor-level test needs are read (sensor positions and
//! rotations, the TX coil, the noise rule, the prisms, the trajectory's
//! waypoints and the node coil); the scenario loader of `fixtures` reads the
//! whole file. Behind the `test-support` feature, so that no product build
//! carries it.

use crate::capture::{
    Capture, CaptureHeader, CaptureKind, CaptureRecord, HeaderSensor, Reference, SensorReading,
    SignalPath,
};
use crate::dipole::field;
use crate::localizer::Localizer;
use crate::solver::{FitProblem, Observation, retract};
use crate::{CMatrix3, CVector3, Complex64, Pose, Sensor, SensorAddress};
use nalgebra::{Rotation3, Vector3, Vector5};
use serde::Deserialize;
use std::f64::consts::PI;
use std::sync::OnceLock;

/// The office scenario, compiled in so that a test needs no path.
const OFFICE_TOML: &str = include_str!("../../fixtures/scenarios/office.toml");

/// The figures of office.toml that phasor-level tests use.
#[derive(Debug, Clone, PartialEq)]
pub struct Office {
    pub room_m: Vector3<f64>,
    /// In the file's order of `[[sensor]]`.
    pub sensor_positions_m: Vec<Vector3<f64>>,
    pub sensor_rotations_deg: Vec<[f64; 3]>,
    /// `current · turns · π · radius²`.
    pub moment_am2: f64,
    /// σ of one field component for a DFT of `dft_length` samples: the
    /// equatorial field at the reference distance over the SNR (model.md).
    pub sigma_a_per_m: f64,
    pub prisms_m: [[f64; 3]; 3],
    pub tachymeter_sigma_m: f64,
    /// `[x, y, z, elevation_deg, azimuth_deg]`.
    pub waypoints: Vec<[f64; 5]>,
    pub node: OfficeNode,
}

/// The sensor coil of office.toml's `[node]`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct OfficeNode {
    pub coil_radius_m: f64,
    pub turns: f64,
    pub inductance_h: f64,
    pub resistance_ohm: f64,
    pub capacitance_f: f64,
}

#[derive(Deserialize)]
struct File {
    room: FileRoom,
    tx: FileTx,
    noise: FileNoise,
    tachymeter: FileTachymeter,
    node: OfficeNode,
    trajectory: FileTrajectory,
    sensor: Vec<FileSensor>,
}

#[derive(Deserialize)]
struct FileRoom {
    size_m: [f64; 3],
}

#[derive(Deserialize)]
struct FileTx {
    current_a: f64,
    coil_radius_m: f64,
    turns: f64,
}

#[derive(Deserialize)]
struct FileNoise {
    snr_db: f64,
    reference_distance_m: f64,
}

#[derive(Deserialize)]
struct FileTachymeter {
    sigma_m: f64,
    prisms_m: [[f64; 3]; 3],
}

#[derive(Deserialize)]
struct FileTrajectory {
    waypoints: Vec<[f64; 5]>,
}

#[derive(Deserialize)]
struct FileSensor {
    position_m: [f64; 3],
    rotation_deg: [f64; 3],
}

impl Office {
    fn parse(text: &str) -> Result<Self, toml::de::Error> {
        let f: File = toml::from_str(text)?;
        let moment_am2 = f.tx.current_a * f.tx.turns * PI * f.tx.coil_radius_m.powi(2);
        let r = f.noise.reference_distance_m;
        let equatorial = moment_am2 / (4.0 * PI * r.powi(3));
        Ok(Self {
            room_m: Vector3::from(f.room.size_m),
            sensor_positions_m: f
                .sensor
                .iter()
                .map(|s| Vector3::from(s.position_m))
                .collect(),
            sensor_rotations_deg: f.sensor.iter().map(|s| s.rotation_deg).collect(),
            moment_am2,
            sigma_a_per_m: equatorial / 10f64.powf(f.noise.snr_db / 20.0),
            prisms_m: f.tachymeter.prisms_m,
            tachymeter_sigma_m: f.tachymeter.sigma_m,
            waypoints: f.trajectory.waypoints,
            node: f.node,
        })
    }
}

/// The office of office.toml, read once.
pub fn office() -> &'static Office {
    static OFFICE: OnceLock<Office> = OnceLock::new();
    OFFICE.get_or_init(|| {
        // The file is compiled in and checked by this module's test: a
        // failure here is a broken checkout, not an input error.
        Office::parse(OFFICE_TOML).expect("crates/fixtures/scenarios/office.toml parses")
    })
}

/// The sensor positions of the paper's office.
pub fn office_sensor_positions() -> Vec<Vector3<f64>> {
    office().sensor_positions_m.clone()
}

/// The office's TX moment (`0.422 A · 20 · π·(0.1 m)²` today).
pub fn office_moment_am2() -> f64 {
    office().moment_am2
}

/// The office's σ: the equatorial field at 4 m over 60 dB (today).
pub fn office_sigma() -> f64 {
    office().sigma_a_per_m
}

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

/// One pose seen noise-free by the office's eight sensors, each with its
/// own phase, and a warm start 2 cm and about 1° from it, as the previous
/// point of a trajectory sampled at walking speed would be (the warm-start
/// benchmark's case, which a test holds to a few iterations).
#[derive(Debug, Clone, PartialEq)]
pub struct WarmStart {
    pub truth: Pose,
    /// α of each sensor, in the order of [`office_sensor_positions`].
    pub phases: [f64; 8],
    pub observations: Vec<Observation>,
    pub start: Pose,
}

impl WarmStart {
    /// The fit of the observations with the office's moment and σ.
    pub fn problem(&self) -> FitProblem<'_> {
        FitProblem {
            observations: &self.observations,
            moment_am2: office_moment_am2(),
            sigma_a_per_m: office_sigma(),
        }
    }
}

/// The [`WarmStart`] case.
pub fn warm_start() -> WarmStart {
    let truth = Pose::from_angles(Vector3::new(2.2, 3.1, 1.3), 1.1, 0.7);
    let phases = [0.3, -1.0, 2.0, 0.1, -2.5, 1.7, 0.9, -0.4];
    let observations = observations(
        &office_sensor_positions(),
        &truth,
        office_moment_am2(),
        &phases,
        &[],
    );
    let start = retract(&truth, &Vector5::new(0.02, -0.01, 0.01, 0.015, -0.01));
    WarmStart {
        truth,
        phases,
        observations,
        start,
    }
}

/// A walk of `n` points past the office's sensors with G = I, as a
/// trajectory capture, and the localizer that fits it. `point` gives each
/// point's noise for [`observations`] (empty for none) and its reference,
/// in the points' order.
pub fn office_walk(
    n: u32,
    mut point: impl FnMut(&Pose) -> (Vec<CVector3>, Option<Reference>),
) -> (Capture, Localizer) {
    let positions = office_sensor_positions();
    let addresses: Vec<SensorAddress> = (1..=8).map(SensorAddress).collect();
    let header = CaptureHeader::new(
        CaptureKind::Trajectory,
        125e3,
        addresses
            .iter()
            .zip(&positions)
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
            let obs = observations(&positions, &pose, office_moment_am2(), &[0.4; 8], &noise);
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
            .zip(&positions)
            .map(|(a, p)| Sensor {
                address: *a,
                position_m: *p,
                rotation: Rotation3::identity(),
                g: CMatrix3::identity(),
                adc: None,
            })
            .collect(),
        moment_am2: office_moment_am2(),
        sigma_a_per_m: office_sigma(),
        options: Default::default(),
        search_box_m: (Vector3::zeros(), Vector3::new(7.0, 5.0, 3.0)),
        consistency_p: 1e-6,
        room: None,
    };
    (Capture { header, records }, localizer)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_office_is_read_from_its_scenario() {
        let o = office();
        assert_eq!(o.sensor_positions_m.len(), 8);
        assert_eq!(o.sensor_rotations_deg.len(), 8);
        // The paper's TX: 0.422 A through 20 turns of 0.1 m radius.
        let m = 0.422 * 20.0 * PI * 0.01;
        assert!((o.moment_am2 - m).abs() < 1e-15);
        assert!((o.sigma_a_per_m - m / (4.0 * PI * 64.0) / 1000.0).abs() < 1e-18);
        assert_eq!(o.room_m, Vector3::new(7.0, 5.0, 3.0));
        assert_eq!(o.sensor_positions_m[1], Vector3::new(3.5, 0.3, 2.7));
        assert_eq!(o.waypoints.len(), 5);
    }

    #[test]
    fn a_broken_file_is_an_error() {
        assert!(Office::parse("[room]\nsize_m = [1.0]\n").is_err());
    }
}
