//! The paper's office for tests and benchmarks, read from the office
//! scenario itself (`crates/fixtures/scenarios/office.toml`), and synthetic
//! observations `z = (H + w)·e^{jα}` (eq. 25) with noise-free or noisy
//! fields and random phases.
//!
//! Only the figures a phasor-level test needs are read (sensor positions and
//! rotations, the TX coil, the noise rule, the prisms, the trajectory's
//! waypoints and the node coil); the scenario loader of `fixtures` reads the
//! whole file. Behind the `test-support` feature, so that no product build
//! carries it.

use crate::dipole::field;
use crate::solver::Observation;
use crate::{CVector3, Complex64, Pose};
use nalgebra::Vector3;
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
