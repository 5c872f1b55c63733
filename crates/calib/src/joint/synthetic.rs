//! Synthetic calibration data from the dipole model (eq. 1, 30-32), for the
//! tests, benchmarks and demonstrations of the calibration: the office's
//! eight sensors, true G some tens of per cent off the nominal, random
//! calibration poses with roll, the tachymeter's prisms with noise, and the
//! office trajectory; and seeded random rooms ([`SyntheticSetup::random_room`])
//! for the sweep of the self-calibration across rooms it was not tuned on.
//!
//! It uses its own small generator (SplitMix64 and Box-Muller), so that it
//! needs no dependency outside tests and a seed gives the same data
//! everywhere. It stands in for `fixtures::simulate` where the signal chain
//! (ADC, paths) is not the point.

use super::problem::PoseState;
use crate::paper::{CalibrationPoint, SensorStart};
use localize::capture::{
    Capture, CaptureHeader, CaptureKind, CaptureRecord, HeaderSensor, Reference, SensorReading,
    SignalPath,
};
use localize::dipole::field;
use localize::prisms::fit_reference;
use localize::rotation::{sensor_rotation_from_deg, tx_body_rotation};
use localize::sensor_model::{Coil, SensorElectronics, g_from_model};
use localize::solver::{FitProblem, Observation, SolverOptions, fit_pose};
use localize::{CMatrix3, CVector3, Complex64, Pose, SensorAddress};
use nalgebra::{Rotation3, Vector3};
use std::f64::consts::PI;

/// Noise-free calibration points of one sensor at `sensor_m` whose true G
/// is `g_true`: `n` TX poses spread through the office by a fixed rule, each
/// with a phase of its own, as the paper's calibration (eq. 36) sees them.
pub fn noise_free_points(
    sensor_m: &Vector3<f64>,
    g_true: &CMatrix3,
    n: u32,
    moment_am2: f64,
) -> Vec<CalibrationPoint> {
    let inv = g_true.try_inverse().expect("an invertible G");
    (0..n)
        .map(|k| {
            let f = f64::from(k);
            let pose = Pose::from_angles(
                Vector3::new(
                    1.0 + (f * 0.37) % 5.0,
                    1.0 + (f * 0.61) % 3.0,
                    0.5 + (f * 0.23) % 2.0,
                ),
                (f * 0.9) % 3.1,
                (f * 2.3) % 6.2 - 3.1,
            );
            let h = field(sensor_m, &pose, moment_am2);
            let v = inv * h.map(|x| Complex64::new(x, 0.0)) * Complex64::from_polar(1.0, f * 1.7);
            CalibrationPoint {
                k,
                h,
                v_rx: v,
                floor_v: Vector3::zeros(),
            }
        })
        .collect()
}

/// SplitMix64: small, fast, and good enough for test data.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed ^ 0x5851_f42d_4c95_7f2d)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
    }

    /// A complex 3-vector with `E|w_i|² = σ²` (real and imaginary parts
    /// each N(0, σ²/2)), as model.md's `w`.
    pub fn field_noise(&mut self, sigma: f64) -> CVector3 {
        let s = sigma / 2f64.sqrt();
        CVector3::from_fn(|_, _| Complex64::new(s * self.normal(), s * self.normal()))
    }
}

/// One sensor of the synthetic room.
#[derive(Debug, Clone, PartialEq)]
pub struct SyntheticSensor {
    pub address: SensorAddress,
    pub position_m: Vector3<f64>,
    pub rotation_deg: [f64; 3],
    pub g_true: CMatrix3,
    /// `(M_ideal·R_bn)⁻¹`, eq. (28).
    pub g_start: CMatrix3,
}

impl SyntheticSensor {
    /// The `i`-th sensor (address `i + 1`) at `position_m` turned by
    /// `rotation_deg`: its nominal G from the `ideal` model matrix, its true
    /// G drawn `relative_offset` off it.
    fn mounted(
        i: usize,
        position_m: Vector3<f64>,
        rotation_deg: [f64; 3],
        ideal: &CMatrix3,
        relative_offset: f64,
        rng: &mut Rng,
    ) -> Self {
        let g_start = g_from_model(ideal, &sensor_rotation_from_deg(rotation_deg))
            .unwrap_or_else(CMatrix3::identity);
        Self {
            address: SensorAddress(i as u8 + 1),
            position_m,
            rotation_deg,
            g_true: perturbed(&g_start, relative_offset, rng),
            g_start,
        }
    }
}

/// A true calibration pose with the roll the prisms see.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruePose {
    pub position_m: Vector3<f64>,
    pub rotation: Rotation3<f64>,
}

impl TruePose {
    pub fn pose(&self) -> Pose {
        Pose::new(self.position_m, self.rotation * Vector3::z())
    }

    /// The pose as the joint solver holds it, roll included.
    pub fn state(&self) -> PoseState {
        PoseState::at(self.position_m, &self.rotation)
    }
}

/// The room, the sensors and the instruments.
#[derive(Debug, Clone, PartialEq)]
pub struct SyntheticSetup {
    pub sensors: Vec<SyntheticSensor>,
    pub moment_am2: f64,
    pub sigma_a_per_m: f64,
    pub prism_offsets_m: [[f64; 3]; 3],
    pub prism_sigma_m: f64,
    pub room_m: Vector3<f64>,
}

/// A calibration capture and what produced it.
#[derive(Debug, Clone, PartialEq)]
pub struct SyntheticCalibration {
    pub capture: Capture,
    pub poses: Vec<TruePose>,
}

/// A G that is `relative_offset` off `g_start` (Frobenius, relative): per
/// coil a gain and phase error (detuning times the coil Q) and some
/// cross-coupling, `G = G_start·(I + E)`.
fn perturbed(g_start: &CMatrix3, relative_offset: f64, rng: &mut Rng) -> CMatrix3 {
    loop {
        let e = CMatrix3::from_fn(|r, c| {
            if r == c {
                Complex64::from_polar(1.0 + rng.range(-0.3, 0.3), rng.range(-0.6, 0.6)) - 1.0
            } else {
                Complex64::new(0.15 * rng.normal(), 0.15 * rng.normal())
            }
        });
        let e = e * Complex64::new(relative_offset * 3f64.sqrt() / e.norm(), 0.0);
        let m = CMatrix3::identity() + e;
        // Keep the sensor invertible with margin (a real sensor is).
        let sv = m.singular_values();
        if sv.min() > 0.3 {
            return g_start * m;
        }
    }
}

impl SyntheticSetup {
    /// The office (office.toml): eight sensors, TX moment and σ of
    /// `fixtures::testkit`, tachymeter σ = 3 mm; each true G drawn
    /// `relative_offset` off its nominal.
    pub fn office(seed: u64, relative_offset: f64) -> Self {
        let mut rng = Rng::new(seed);
        let ideal = SensorElectronics::ideal(office_coil()).ideal_model_matrix();
        let office = fixtures::testkit::office();
        let sensors = office
            .sensor_positions_m
            .iter()
            .copied()
            .zip(office.sensor_rotations_deg.iter().copied())
            .enumerate()
            .map(|(i, (position_m, rotation_deg))| {
                SyntheticSensor::mounted(
                    i,
                    position_m,
                    rotation_deg,
                    &ideal,
                    relative_offset,
                    &mut rng,
                )
            })
            .collect();
        Self {
            sensors,
            moment_am2: office.moment_am2,
            sigma_a_per_m: office.sigma_a_per_m,
            prism_offsets_m: office.prisms_m,
            prism_sigma_m: office.tachymeter_sigma_m,
            room_m: office.room_m,
        }
    }

    pub fn prism_offsets(&self) -> [Vector3<f64>; 3] {
        self.prism_offsets_m.map(Vector3::from)
    }

    /// The sensors as the calibration starts from them.
    pub fn sensor_starts(&self) -> Vec<SensorStart> {
        self.sensors
            .iter()
            .map(|s| SensorStart {
                address: s.address,
                position_m: s.position_m,
                g_start: s.g_start,
                adc: None,
            })
            .collect()
    }

    /// Random calibration poses as office.toml describes them: position
    /// uniform in the room shrunk by 0.4 m and at least 1 m from every
    /// sensor, normal uniform on the sphere, roll uniform.
    pub fn random_poses(&self, n: usize, rng: &mut Rng) -> Vec<TruePose> {
        let margin = 0.4;
        let mut out = Vec::with_capacity(n);
        while out.len() < n {
            let p = Vector3::from_fn(|i, _| rng.range(margin, self.room_m[i] - margin));
            if self.sensors.iter().any(|s| (s.position_m - p).norm() < 1.0) {
                continue;
            }
            let elevation = rng.range(-1.0, 1.0).acos();
            let azimuth = rng.range(-PI, PI);
            let roll = rng.range(-PI, PI);
            out.push(TruePose {
                position_m: p,
                rotation: tx_body_rotation(elevation, azimuth, roll),
            });
        }
        out
    }

    /// The coil voltages of every sensor at `pose`: `V = G_true⁻¹(H + w)e^{jα}`.
    pub fn voltages(&self, pose: &Pose, rng: &mut Rng, noise: bool) -> Vec<CVector3> {
        self.sensors
            .iter()
            .map(|s| {
                let h = field(&s.position_m, pose, self.moment_am2).map(|x| Complex64::new(x, 0.0));
                let alpha = rng.range(-PI, PI);
                let w = if noise {
                    rng.field_noise(self.sigma_a_per_m)
                } else {
                    CVector3::zeros()
                };
                s.g_true.try_inverse().unwrap_or_else(CMatrix3::zeros)
                    * (h + w)
                    * Complex64::from_polar(1.0, alpha)
            })
            .collect()
    }

    /// A calibration capture at `poses`: field noise σ and prism noise σ_p
    /// when `noise`, the reference pose fitted from the measured prisms.
    pub fn calibration_capture(
        &self,
        poses: &[TruePose],
        rng: &mut Rng,
        noise: bool,
    ) -> SyntheticCalibration {
        let header = CaptureHeader::new(
            CaptureKind::Calibration,
            125e3,
            self.sensors
                .iter()
                .map(|s| HeaderSensor {
                    address: s.address,
                    position_m: s.position_m.into(),
                    rotation_deg: s.rotation_deg,
                })
                .collect(),
        );
        let offsets = self.prism_offsets();
        let records = poses
            .iter()
            .enumerate()
            .map(|(k, tp)| {
                let pose = tp.pose();
                let prisms: [Vector3<f64>; 3] = std::array::from_fn(|i| {
                    let e = if noise {
                        Vector3::from_fn(|_, _| self.prism_sigma_m * rng.normal())
                    } else {
                        Vector3::zeros()
                    };
                    tp.position_m + tp.rotation * offsets[i] + e
                });
                let readings = self
                    .voltages(&pose, rng, noise)
                    .into_iter()
                    .zip(&self.sensors)
                    .map(|(v, s)| SensorReading {
                        address: s.address,
                        v_rx: std::array::from_fn(|i| [v[i].re, v[i].im]),
                        path: [SignalPath::Amp; 3],
                        saturated: [false; 3],
                    })
                    .collect();
                CaptureRecord {
                    k: k as u32,
                    reference: Some(self.reference(&prisms)),
                    sensors: readings,
                    extra: Default::default(),
                }
            })
            .collect();
        SyntheticCalibration {
            capture: Capture { header, records },
            poses: poses.to_vec(),
        }
    }

    /// The reference of a record from measured prisms (the tachymeter's
    /// rigid fit), the pose it reports and the prisms it keeps.
    pub fn reference(&self, prisms: &[Vector3<f64>; 3]) -> Reference {
        let fit = fit_reference(&self.prism_offsets(), prisms);
        let pose = fit
            .map(|f| f.pose)
            .unwrap_or(Pose::new(prisms[0], Vector3::z()));
        Reference {
            position_m: pose.position_m.into(),
            elevation_rad: pose.elevation_rad(),
            azimuth_rad: pose.azimuth_rad(),
            prisms_m: prisms.map(Into::into),
        }
    }

    /// Move the measured prisms of a record by `offsets_m` (a mis-sighted
    /// prism, or a bumped TX) and refit its reference from them.
    pub fn disturb_prisms(&self, record: &mut CaptureRecord, offsets_m: [[f64; 3]; 3]) {
        if let Some(reference) = &record.reference {
            let prisms: [Vector3<f64>; 3] = std::array::from_fn(|i| {
                Vector3::from(reference.prisms_m[i]) + Vector3::from(offsets_m[i])
            });
            record.reference = Some(self.reference(&prisms));
        }
    }

    /// The office trajectory: `n` poses evenly spaced by arc length along the
    /// waypoints, both ends included, the normal interpolated by slerp.
    pub fn trajectory(&self, n: usize) -> Vec<Pose> {
        let wp: Vec<(Vector3<f64>, Vector3<f64>)> = fixtures::testkit::office()
            .waypoints
            .iter()
            .map(|w| {
                (
                    Vector3::new(w[0], w[1], w[2]),
                    localize::pose::normal_from_angles(w[3].to_radians(), w[4].to_radians()),
                )
            })
            .collect();
        let lengths: Vec<f64> = wp.windows(2).map(|s| (s[1].0 - s[0].0).norm()).collect();
        let total: f64 = lengths.iter().sum();
        (0..n)
            .map(|i| {
                let mut d = total * i as f64 / (n.max(2) - 1) as f64;
                let mut seg = 0;
                while seg + 1 < lengths.len() && d > lengths[seg] {
                    d -= lengths[seg];
                    seg += 1;
                }
                let t = (d / lengths[seg]).clamp(0.0, 1.0);
                let (p0, n0) = wp[seg];
                let (p1, n1) = wp[seg + 1];
                let angle = n0.dot(&n1).clamp(-1.0, 1.0).acos();
                let normal = if angle < 1e-9 {
                    n0
                } else {
                    (n0 * ((1.0 - t) * angle).sin() + n1 * (t * angle).sin()) / angle.sin()
                };
                Pose::new(p0 + (p1 - p0) * t, normal)
            })
            .collect()
    }

    /// The error of the pose fit of eq. (38) from the voltages `v` (of
    /// [`Self::voltages`]) with the G estimates `g`, started at the true
    /// `pose`: `(position m, angle rad)`, the normal's sign being free.
    pub fn localization_error(&self, g: &[CMatrix3], v: &[CVector3], pose: &Pose) -> (f64, f64) {
        let obs: Vec<Observation> = v
            .iter()
            .zip(self.sensors.iter().zip(g))
            .map(|(v, (s, g))| Observation::new(s.position_m, g * v))
            .collect();
        let problem = FitProblem {
            observations: &obs,
            moment_am2: self.moment_am2,
            sigma_a_per_m: self.sigma_a_per_m,
        };
        let est = fit_pose(&problem, pose, &SolverOptions::default())
            .pose
            .in_hemisphere_of(&pose.normal);
        (
            (est.position_m - pose.position_m).norm(),
            est.normal.dot(&pose.normal).clamp(-1.0, 1.0).acos(),
        )
    }

    /// What the localization sees at `pose` with the G estimates `g`:
    /// `Ĝ·V` of every sensor, `V` from the true G.
    pub fn observations(
        &self,
        g: &[CMatrix3],
        pose: &Pose,
        rng: &mut Rng,
        noise: bool,
    ) -> Vec<Observation> {
        self.voltages(pose, rng, noise)
            .into_iter()
            .zip(self.sensors.iter().zip(g))
            .map(|(v, (s, g))| Observation::new(s.position_m, g * v))
            .collect()
    }
}

/// How a random room's calibration poses are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseList {
    /// Uniform in the room, as [`SyntheticSetup::random_poses`].
    Random,
    /// A list an operator would write down: a lattice through the room,
    /// the TX turned through a few fixed directions in turn.
    Listed,
}

/// What a seed of [`SyntheticSetup::random_room`] drew, for the record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoomDraw {
    pub seed: u64,
    pub room_m: Vector3<f64>,
    pub sensors: usize,
    pub poses: usize,
    pub pose_list: PoseList,
    /// The SNR at 4 m on the equator (model.md's "Noise level").
    pub snr_db: f64,
    /// How far each true G is from its nominal (Frobenius, relative).
    pub g_offset: f64,
}

impl std::fmt::Display for RoomDraw {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "room {}: {:.1} m × {:.1} m × {:.1} m, {} sensors, {} {} poses, {:.1} dB, G {:.0} % off",
            self.seed,
            self.room_m.x,
            self.room_m.y,
            self.room_m.z,
            self.sensors,
            self.poses,
            match self.pose_list {
                PoseList::Random => "random",
                PoseList::Listed => "listed",
            },
            self.snr_db,
            100.0 * self.g_offset
        )
    }
}

/// The sensor coil of the office (office.toml `[node]`), also the random rooms'.
pub fn office_coil() -> Coil {
    fixtures::testkit::office().node.nominal_coil()
}

/// Distance of a mounted sensor's centre from its wall, floor or ceiling, m.
const MOUNT_DEPTH_M: f64 = 0.3;

impl SyntheticSetup {
    /// A random room of seed `seed`: 5-12 m × 4-8 m × 2.5-4 m, 6-8 sensors
    /// each mounted on a wall, the floor or the ceiling (0.3 m from it, at
    /// least 0.3 m from the edges, turned about the surface's normal at
    /// random and tilted by up to 15°), the office's TX moment, an SNR of
    /// 50-60 dB at 4 m, each true G 55-95 % off its nominal; with 24-40
    /// calibration poses, random or listed, drawn from the same seed.
    pub fn random_room(seed: u64) -> (Self, Vec<TruePose>, RoomDraw) {
        let mut rng = Rng::new(seed.wrapping_mul(0x9e37_79b9) ^ 0x726f_6f6d);
        let room_m = Vector3::new(
            rng.range(5.0, 12.0),
            rng.range(4.0, 8.0),
            rng.range(2.5, 4.0),
        );
        let n_sensors = 6 + (rng.next_u64() % 3) as usize;
        let n_poses = 24 + (rng.next_u64() % 17) as usize;
        let pose_list = if rng.uniform() < 0.5 {
            PoseList::Random
        } else {
            PoseList::Listed
        };
        let snr_db = rng.range(50.0, 60.0);
        let g_offset = rng.range(0.55, 0.95);
        let ideal = SensorElectronics::ideal(office_coil()).ideal_model_matrix();
        let edge = 0.3;
        let sensors = (0..n_sensors)
            .map(|i| {
                // Surface 0-3: the walls y = 0, x = X, y = Y, x = 0; 4 the
                // floor, 5 the ceiling. The sensor's z axis faces into the
                // room from a floor or ceiling, its x axis from a wall.
                let surface = rng.next_u64() % 6;
                let along = |rng: &mut Rng, len: f64| rng.range(edge, len - edge);
                let (x, y, z) = (room_m.x, room_m.y, room_m.z);
                let (position_m, yaw) = match surface {
                    0 => (
                        Vector3::new(along(&mut rng, x), MOUNT_DEPTH_M, along(&mut rng, z)),
                        90.0,
                    ),
                    1 => (
                        Vector3::new(x - MOUNT_DEPTH_M, along(&mut rng, y), along(&mut rng, z)),
                        180.0,
                    ),
                    2 => (
                        Vector3::new(along(&mut rng, x), y - MOUNT_DEPTH_M, along(&mut rng, z)),
                        -90.0,
                    ),
                    3 => (
                        Vector3::new(MOUNT_DEPTH_M, along(&mut rng, y), along(&mut rng, z)),
                        0.0,
                    ),
                    4 => (
                        Vector3::new(along(&mut rng, x), along(&mut rng, y), MOUNT_DEPTH_M),
                        rng.range(-180.0, 180.0),
                    ),
                    _ => (
                        Vector3::new(along(&mut rng, x), along(&mut rng, y), z - MOUNT_DEPTH_M),
                        rng.range(-180.0, 180.0),
                    ),
                };
                let rotation_deg = [
                    yaw + rng.range(-30.0, 30.0),
                    rng.range(-15.0, 15.0),
                    rng.range(-15.0, 15.0),
                ];
                SyntheticSensor::mounted(i, position_m, rotation_deg, &ideal, g_offset, &mut rng)
            })
            .collect();
        let moment_am2 = fixtures::testkit::office_moment_am2();
        let setup = Self {
            sensors,
            moment_am2,
            sigma_a_per_m: moment_am2 / (4.0 * PI * 64.0) / 10f64.powf(snr_db / 20.0),
            prism_offsets_m: fixtures::testkit::office().prisms_m,
            prism_sigma_m: 0.003,
            room_m,
        };
        let poses = match pose_list {
            PoseList::Random => setup.random_poses(n_poses, &mut rng),
            PoseList::Listed => setup.listed_poses(n_poses),
        };
        let draw = RoomDraw {
            seed,
            room_m,
            sensors: n_sensors,
            poses: n_poses,
            pose_list,
            snr_db,
            g_offset,
        };
        (setup, poses, draw)
    }

    /// `n` poses as an operator would list them: a lattice of positions
    /// filling the room (0.5 m from the walls, at least 1 m from every
    /// sensor, two or more along each axis), the TX normal turned through ±x, ±y, ±z and four diagonals
    /// in turn, the roll in steps of 40°.
    pub fn listed_poses(&self, n: usize) -> Vec<TruePose> {
        const DIRECTIONS: [[f64; 3]; 10] = [
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [-1.0, 0.0, 0.0],
            [0.0, -1.0, 0.0],
            [0.0, 0.0, -1.0],
            [1.0, 1.0, 1.0],
            [-1.0, 1.0, 1.0],
            [1.0, -1.0, 1.0],
            [-1.0, -1.0, 1.0],
        ];
        let margin = 0.5;
        let inner = self.room_m - Vector3::repeat(2.0 * margin);
        // About 2n lattice points in proportion to the room, denser where
        // too few of them are clear of the sensors.
        let mut lattice = Vec::new();
        let mut per_pose = 2.0;
        while lattice.len() < n && per_pose < 1e3 {
            let cell = (inner.x * inner.y * inner.z / (per_pose * n as f64)).cbrt();
            // Two layers at least: an operator lists more than one height.
            let counts = inner.map(|l| ((l / cell).round() as usize).max(2));
            lattice.clear();
            for iz in 0..counts.z {
                for iy in 0..counts.y {
                    for ix in 0..counts.x {
                        let f = Vector3::new(
                            (ix as f64 + 0.5) / counts.x as f64,
                            (iy as f64 + 0.5) / counts.y as f64,
                            (iz as f64 + 0.5) / counts.z as f64,
                        );
                        let p = Vector3::repeat(margin) + inner.component_mul(&f);
                        if self
                            .sensors
                            .iter()
                            .all(|s| (s.position_m - p).norm() >= 1.0)
                        {
                            lattice.push(p);
                        }
                    }
                }
            }
            per_pose *= 2.0;
        }
        // Every m-th lattice point, so that the list spans the room.
        let step = (lattice.len() as f64 / n as f64).max(1.0);
        (0..n.min(lattice.len()))
            .map(|i| {
                let p = lattice[((i as f64 * step) as usize).min(lattice.len() - 1)];
                let d = Vector3::from(DIRECTIONS[i % DIRECTIONS.len()]).normalize();
                let elevation = d.z.clamp(-1.0, 1.0).acos();
                let azimuth = d.y.atan2(d.x);
                let roll = (40.0 * i as f64).to_radians() % (2.0 * PI) - PI;
                TruePose {
                    position_m: p,
                    rotation: tx_body_rotation(elevation, azimuth, roll),
                }
            })
            .collect()
    }
}

/// The synthetic office in a room (room.md): a floor of 4 S/m 5 cm below
/// z = 0, each sensor's survey off by N(0, `survey_m`) per coordinate and
/// its coils off centre by up to `offset_m` (point dipole TX and point
/// coils, so that it is cheap). The calibration capture's field is the
/// room's with the same noise model as [`SyntheticSetup::calibration_capture`];
/// `terms` are the room as the host knows it (the floor's plane, not its
/// depth; every geometry unknown).
#[derive(Debug, Clone)]
pub struct SyntheticRoom {
    pub setup: SyntheticSetup,
    pub calibration: SyntheticCalibration,
    pub floor: localize::room::Conductor,
    pub truth: Vec<localize::room::SensorGeometry>,
    pub terms: super::room::RoomTerms,
}

impl SyntheticRoom {
    pub fn office(seed: u64, survey_m: f64, offset_m: f64) -> Self {
        use localize::room::{Conductor, RoomModel, SensorGeometry, Side};
        let setup = SyntheticSetup::office(seed, 0.7);
        let mut rng = Rng::new(seed * 17 + 1);
        let poses = setup.random_poses(40, &mut rng);
        let mut calibration = setup.calibration_capture(&poses, &mut rng, true);
        let floor = Conductor::from_conductivity(-0.05, Side::Below, 4.0, 125e3);
        let truth_model = RoomModel {
            conductors: vec![floor],
            ..RoomModel::point_dipole()
        };
        let rotations: Vec<Rotation3<f64>> = setup
            .sensors
            .iter()
            .map(|s| sensor_rotation_from_deg(s.rotation_deg))
            .collect();
        let truth: Vec<SensorGeometry> = setup
            .sensors
            .iter()
            .zip(&rotations)
            .map(|(s, r)| SensorGeometry {
                position_m: s.position_m + Vector3::from_fn(|_, _| survey_m * rng.normal()),
                rotation: *r,
                coil_offsets_m: std::array::from_fn(|_| {
                    Vector3::from_fn(|_, _| rng.range(-offset_m, offset_m))
                }),
            })
            .collect();
        for (record, tp) in calibration.capture.records.iter_mut().zip(&poses) {
            for (reading, (s, geometry)) in record
                .sensors
                .iter_mut()
                .zip(setup.sensors.iter().zip(&truth))
            {
                let h = truth_model.sensor_field(geometry, &tp.pose(), setup.moment_am2);
                let v = s.g_true.try_inverse().unwrap_or_else(CMatrix3::identity)
                    * (h + rng.field_noise(setup.sigma_a_per_m))
                    * Complex64::from_polar(1.0, rng.range(-3.0, 3.0));
                reading.v_rx = std::array::from_fn(|i| [v[i].re, v[i].im]);
            }
        }
        let terms = super::room::RoomTerms {
            model: RoomModel {
                conductors: vec![Conductor {
                    p_m: Complex64::new(0.0, 0.0),
                    ..floor
                }],
                ..RoomModel::point_dipole()
            },
            rotations,
            survey_sigma_m: super::room::DEFAULT_SURVEY_SIGMA_M,
            offset_sigma_m: super::room::DEFAULT_OFFSET_SIGMA_M,
            geometry: super::room::GeometryUnknowns::All,
        };
        Self {
            setup,
            calibration,
            floor,
            truth,
            terms,
        }
    }
}
